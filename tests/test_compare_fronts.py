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


def test_fresh_episodes_undo_a_lowering_that_only_the_choosing_numbers_show(shipped, capsys):
    # The copy's validation numbers are 10 % lower, its points the same: measured again on
    # episodes where neither curve was chosen, the two envelopes are one.
    path = F.default_front_path({"scenario": "paper"})
    lower = copy.deepcopy(shipped)
    for e in lower["curves"]["tuned"]:
        e["train"]["error"] *= 0.9
    from train.compare_fronts import fresh_change

    c = fresh_change(shipped, lower, 1)
    assert c["selection"]["max_lowering"] == pytest.approx(0.1)
    assert c["max_lowering"] == 0.0 and all(r["ci95"] == [0.0, 0.0] for r in c["table"])
    first = shipped["training"]["validation_seeds"][1]
    assert c["episodes"] == [first, first + 1]
    out = main([str(path), str(path), "--fresh-episodes", "1", "--workers", "1"])
    assert out["fresh"]["max_lowering"] == 0.0 and "lowered +0.00 %" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([str(path), str(path), "--fresh-episodes", "0"])
