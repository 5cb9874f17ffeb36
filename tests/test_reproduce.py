"""The Section VI reproduction (navenv.reproduce) and the plotting helpers (navenv.render)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

import navenv
from navenv import render, reproduce, scenarios, triggers

pytest.importorskip("matplotlib")

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = [
    "exp1_navigators.png",
    "exp1_real_nav_error.png",
    "exp1_error_vs_omega.png",
    "exp2_navigators.png",
    "exp2_real_nav_error.png",
]
ROW_KEYS = {
    "experiment", "trigger", "uncertainty", "omega", "broadcasts", "nav_ideal_error_max",
    "nav_ideal_error_mean", "real_nav_error_max", "real_nav_error_mean", "bound", "bound_text",
    "bound_reason", "diverged", "wall_s",
}  # fmt: skip
# (experiment, trigger, uncertainty, omega) of every row.
EXPECTED_ROWS = {
    ("exp1", "Periodic(0.5)", "quadratic", 30.0),
    ("exp1", "Event(0.4)", "quadratic", 30.0),
    ("exp1", "Centralized(0.2)", "quadratic", 30.0),
    ("exp1", "Event(0.4)", "quadratic", 5.0),
    ("exp1", "Event(0.4)", "quadratic", 10.0),
    ("exp1", "Event(0.4)", "quadratic", 100.0),
    ("exp2", "Event(0.2)", "paper_I", 30.0),
    ("exp2", "Event(0.2)", "paper_II", 30.0),
}


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    result = reproduce.main(["--out", str(out), "--t-final", "2"])
    return out, result


def test_figures_are_valid_pngs(reproduced):
    out, result = reproduced
    for name in FIGURES:
        path = out / name
        assert path.is_file(), name
        data = path.read_bytes()
        assert data[:8] == PNG_MAGIC, name
        assert len(data) > 10_000, f"{name}: only {len(data)} bytes"
    assert sorted(result["figures"]) == sorted(str(out / name) for name in FIGURES)


def test_table_json_rows_and_keys(reproduced):
    out, result = reproduced
    table = json.loads((out / "table.json").read_text(encoding="utf-8"))
    rows = table["rows"]
    assert len(rows) == len(EXPECTED_ROWS)
    got = {(r["experiment"], r["trigger"], r["uncertainty"], r["omega"]) for r in rows}
    assert got == EXPECTED_ROWS
    for r in rows:
        assert ROW_KEYS <= set(r), sorted(ROW_KEYS - set(r))
        assert r["broadcasts"] >= 4  # every agent broadcasts at t = 0
        assert r["wall_s"] > 0
        if r["bound"] is None:
            assert r["bound_text"].startswith("inf (") and r["bound_reason"]
        else:
            assert np.isfinite(r["bound"]) and r["bound_reason"] == ""
    assert table["rows"] == json.loads(json.dumps(result["rows"]))
    md = (out / "table.md").read_text(encoding="utf-8")
    assert md.count("| exp") == 1 + len(EXPECTED_ROWS)  # header + rows


def test_decoupling_flag(reproduced):
    out, result = reproduced
    table = json.loads((out / "table.json").read_text(encoding="utf-8"))
    assert table["decoupling"] == {
        "navigators_identical": True,
        "broadcasts_identical": True,
        "decoupled": True,
    }
    assert result["decoupling"]["decoupled"] is True
    exp2 = [r for r in table["rows"] if r["experiment"] == "exp2"]
    assert exp2[0]["broadcasts"] == exp2[1]["broadcasts"]
    assert exp2[0]["nav_ideal_error_max"] == exp2[1]["nav_ideal_error_max"]


def test_experiment_1_does_not_diverge_and_bound_holds(reproduced):
    _, result = reproduced
    exp1 = [r for r in result["rows"] if r["experiment"] == "exp1"]
    assert exp1 and not any(r["diverged"] for r in exp1)
    for r in exp1:
        if r["bound"] is not None:
            assert r["real_nav_error_max"] <= r["bound"]
    sweep = result["omega_sweep"]
    assert sweep["omegas"] == list(reproduce.OMEGAS)
    errors = sweep["real_nav_error_max"]
    assert all(a > b for a, b in itertools.pairwise(errors))  # smaller as omega grows
    assert sweep["slope"] < 0


def test_trajectory_image_is_rgb():
    traj = navenv.simulate(scenarios.paper(), triggers.Event(0.4), [1.0, -2.0, 3.0, -4.0], 0.5)
    img = render.trajectory_image(traj, figsize=(4, 3), dpi=50)
    assert img.dtype == np.uint8
    assert img.ndim == 3 and img.shape == (150, 200, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 1


def test_plot_helpers_return_axes():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    traj = navenv.simulate(scenarios.paper(), triggers.Periodic(0.5), [1.0, -2.0, 3.0, -4.0], 1.0)
    fig = Figure()
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    assert render.plot_trajectories(traj, ax=ax1) is ax1
    assert len(ax1.get_lines()) == 3 * 4  # three layers, four agents
    assert render.plot_error(traj, ax=ax2, which=("navigator", "ideal"), label="e") is ax2
    assert ax2.get_lines()[0].get_label() == "e"
    with pytest.raises(ValueError, match="layer"):
        render.plot_trajectories(traj, ax=ax1, layers=("bogus",))


def test_missing_matplotlib_gives_install_hint(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes `import matplotlib` fail
    with pytest.raises(ImportError, match=r'pip install "navenv\[plot\]"'):
        render.trajectory_image(object())
