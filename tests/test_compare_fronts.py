"""``train.compare_fronts``: one front file's envelope against another's."""

from __future__ import annotations

import copy
import json

import pytest

from train import front as F
from train.compare_fronts import main, relative_change


@pytest.fixture(scope="module")
def shipped():
    return json.loads(F.default_front_path({"scenario": "paper"}).read_text())


def test_a_front_against_itself_and_against_a_lowered_copy(shipped):
    assert all(r["change"] == 0.0 for r in relative_change(shipped, shipped))
    lower = copy.deepcopy(shipped)
    for e in lower["curves"]["tuned"]:
        e["train"]["error"] *= 0.9
    assert all(r["change"] == pytest.approx(-0.1) for r in relative_change(shipped, lower))
    # The held-out numbers are another curve: untouched by the change above.
    assert all(r["change"] == 0.0 for r in relative_change(shipped, lower, "heldout"))


def test_cli(tmp_path, shipped, capsys):
    path = F.default_front_path({"scenario": "paper"})
    rows = main([str(path), str(path), "--numbers", "heldout"])
    assert len(rows) == 64 and "lowest  +0.00 %" in capsys.readouterr().out
