"""``navenv.observation.FIELDS`` is the one declaration of the observation fields: the layout,
the bounds, the compiled writer's slots and the docs table all follow it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import navenv.ncs_v0
from navenv import _env_kernel as EK
from navenv import observation as O
from navenv.env_core import NCSCore, ObservationLayout

ALL = {"observe_real": True, "observe_age": True, "observe_comm_cost": True, "observe_acks": True,
       "observe_ack_gap": True, "channel": "delay:0.05+bernoulli:0.3+acks"}


def test_the_layout_is_the_declaration_in_order():
    core = NCSCore(2, **ALL)
    L = core.layout
    assert L.names == [f.name for f in O.FIELDS]
    for f in O.FIELDS:
        assert L[f.name].stop - L[f.name].start == O.field_size(f, core.m, core.max_deg)
    assert L.size == sum(O.field_size(f, core.m, core.max_deg) for f in O.FIELDS)
    bare = ObservationLayout.build(core.m, core.max_deg, False)
    assert bare.names == [f.name for f in O.FIELDS if f.option is None]


def test_every_field_has_one_writer():
    assert EK.LAY_NAMES == tuple(f.name for f in O.FIELDS if f.compiled)
    assert EK.I_SIZE == EK.I_LAY + len(EK.LAY_NAMES)
    python = {f.name for f in O.FIELDS if not f.compiled}
    assert set(NCSCore(1, **ALL)._python_fields()) == python
    # Every option a field names is a configuration flag.
    assert {f.option for f in O.FIELDS if f.option} <= set(ALL) - {"channel"}


def test_the_bounds_follow_each_fields_kind():
    core = NCSCore(2, eps_max=1.5, **ALL)
    lo, hi = core.obs_bounds()
    numbers = {"-1000": -O.OBS_CLIP, "1000": O.OBS_CLIP, "0": 0.0, "1": 1.0,
               "horizon": core.cfg.horizon, "eps_max": 1.5}  # fmt: skip
    for f in O.FIELDS:
        want = [numbers[x] for x in O.BOUNDS[f.bounds]]
        sl = core.layout[f.name]
        assert np.all(lo[sl] == np.float32(want[0])) and np.all(hi[sl] == np.float32(want[1]))
    core.reset(seed=3)
    obs = core._observe()
    assert np.all(obs >= lo) and np.all(obs <= hi)  # every field written within its bounds


def test_the_docs_table_is_the_declarations():
    doc = navenv.ncs_v0.NCSParallelEnv.__doc__
    assert "{observation_fields}" not in doc
    lines = O.table().splitlines()
    assert len(lines) == len(O.FIELDS) + 4
    for f, line in zip(O.FIELDS, lines[3:-1], strict=True):
        assert line.split()[0] == f.name and line.strip() in doc
        assert (f"``{f.option}=True``" in line) == (f.option is not None)


def test_a_declared_field_without_a_writer_is_refused(monkeypatch):
    extra = dataclasses.replace(O.FIELDS[-1], name="y_s_squared", option=None)
    monkeypatch.setattr("navenv.env_core.FIELDS", (*O.FIELDS, extra))
    with pytest.raises(NotImplementedError, match=r"y_s_squared.*_python_fields"):
        NCSCore(1)
