"""``python -m train.sweep``: trials on a local Ray (2 CPUs, started once for the module), rows,
resuming, a worker that dies, and the grid's errors. Tiny budgets: the numbers mean nothing."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import shutil

import pytest

pytest.importorskip("ray")
pytest.importorskip("ray.tune")

from train import sweep as S

#: PPO small enough for one rollout per trial (2 copies x 4 agents x 32 steps = 256 agent-steps).
TINY = [
    "--timesteps",
    "256",
    "--episodes",
    "3",
    "--grid",
    "num_envs=2",
    "--grid",
    "n_steps=32",
    "--grid",
    "batch_size=64",
    "--grid",
    "n_epochs=1",
    "--grid",
    "eval_episodes=2",
    "--grid",
    "net_arch=8",
    "--verbose",
    "0",
]
EXAMPLE = ["--seeds", "0", "1", "--comm-cost", "0.25", "0.5", *TINY]


def main_with_own_ray(args: list[str]) -> dict:
    """``train.sweep.main(args)`` with the local Ray it starts itself, never left running."""
    import ray

    try:
        return S.main(args)
    finally:
        if ray.is_initialized():  # pragma: no cover - sweep() shuts down what it started
            ray.shutdown()


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray with 2 CPUs for the module (started only by the tests that run trials)."""
    import ray

    if ray.is_initialized():  # pragma: no cover - another module left one running
        ray.shutdown()
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def finished(request, tmp_path_factory):
    """The issue's example (tiny budgets), run once for the session, even under pytest-xdist
    (the first worker runs it under a file lock, the others read its folder): the folder and
    its attempt log."""
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # this session's, shared by its xdist workers
    base = root / "sweep-example"
    out, log = base / "out", base / "attempts.log"
    with FileLock(str(root / "sweep-example.lock")):
        if not (out / "results.json").exists():
            request.getfixturevalue("ray_local")
            base.mkdir(exist_ok=True)
            old = os.environ.get(S.ATTEMPT_LOG_ENV)
            os.environ[S.ATTEMPT_LOG_ENV] = str(log)
            try:
                S.main([*EXAMPLE, "--out", str(out)])
            finally:
                if old is None:
                    os.environ.pop(S.ATTEMPT_LOG_ENV, None)
                else:  # pragma: no cover
                    os.environ[S.ATTEMPT_LOG_ENV] = old
    return {"out": out, "log": log, "lock": FileLock(str(root / "sweep-example.lock"))}


def _lines(path) -> list[str]:
    return path.read_text().split() if path.exists() else []


def _metrics(row: dict) -> tuple:
    d = row["envelope_difference"]
    return (
        row["broadcast_rate"],
        row["nav_ideal_error_mean"],
        row["return_mean"],
        d["mean"],
        tuple(d["ci95"]),
    )


def test_example_gives_four_rows(finished):
    out = finished["out"]
    data = json.loads((out / "results.json").read_text())
    rows = data["trials"]
    assert len(rows) == 4
    assert sorted((r["comm_cost"], r["seed"]) for r in rows) == [
        (0.25, 0),
        (0.25, 1),
        (0.5, 0),
        (0.5, 1),
    ]
    for r in rows:
        assert r["timesteps"] == r["agent_steps"] == 256 and r["episodes"] == 3
        assert r["torch_threads"] == 1 and r["trainer"] == "sb3"
        assert r["broadcast_rate"] > 0 and r["nav_ideal_error_mean"] > 0
        lo, hi = r["nav_ideal_error_mean_ci95"]
        assert lo <= r["nav_ideal_error_mean"] <= hi
        d = r["envelope_difference"]  # the paper scenario has a shipped front
        assert d["mean"] is not None and d["ci95"][0] <= d["mean"] <= d["ci95"][1]
        assert d["sweep"] == "tuned" and d["envelope_error"] > 0
        assert os.path.exists(r["model"])
        assert (out / "trials" / f"{r['key']}.json").exists()
    # One reference for the one env configuration (both prices share the front).
    assert len(data["references"]) == 1 and next(iter(data["references"].values()))["available"]
    assert len({r["reference"] for r in rows}) == 1
    agg = data["aggregate"]
    assert len(agg) == 2 and all(a["n"] == 2 and a["seeds"] == [0, 1] for a in agg)
    for a in agg:
        mine = [r for r in rows if r["group"] == a["group"]]
        assert a["return_mean"] == pytest.approx(sum(r["return_mean"] for r in mine) / 2)
        assert a["envelope_difference"] == pytest.approx(
            sum(r["envelope_difference"]["mean"] for r in mine) / 2
        )
    with open(out / "results.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 4 and {t["key"] for t in table} == {r["key"] for r in rows}
    assert all(t["envelope_difference_lo"] for t in table)
    with open(out / "aggregate.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 2
    if importlib.util.find_spec("matplotlib"):
        assert (out / "pareto.png").stat().st_size > 0
    assert data["failed"] == [] and data["missing"] == []
    assert sorted(_lines(finished["log"])) == sorted(r["key"] for r in rows)  # one attempt each


def test_resume_of_a_finished_sweep_runs_nothing(finished, monkeypatch):
    out, log = finished["out"], finished["log"]
    with finished["lock"]:
        before = json.loads((out / "results.json").read_text())
        experiments = sorted(p.name for p in (out / "ray").iterdir())
        monkeypatch.setenv(S.ATTEMPT_LOG_ENV, str(log))
        result = S.main(["--resume", str(out), "--verbose", "0"])
        assert len(_lines(log)) == 4  # no trial attempted again
        assert sorted(p.name for p in (out / "ray").iterdir()) == experiments  # Tune never ran
        assert result["trials"] == before["trials"]
        assert json.loads((out / "results.json").read_text())["trials"] == before["trials"]


def test_dead_worker_is_retried_and_resume_completes(finished, ray_local, tmp_path, monkeypatch):
    """An interrupted sweep (two of its rows missing) resumed while one worker dies once: the
    trial is retried, both rows appear, equal to the undisturbed run's (the trials are
    seeded)."""
    src = finished["out"]
    out = tmp_path / "out"
    out.mkdir()
    for name in ("sweep.json", "references", "trials"):
        (shutil.copytree if (src / name).is_dir() else shutil.copy)(src / name, out / name)
    rows = {r["key"]: r for r in json.loads((src / "results.json").read_text())["trials"]}
    gone = [k for k, r in rows.items() if r["comm_cost"] == 0.5]
    for k in gone:
        (out / "trials" / f"{k}.json").unlink()
    log, crash = tmp_path / "attempts.log", tmp_path / "crashed"
    monkeypatch.setenv(S.ATTEMPT_LOG_ENV, str(log))
    monkeypatch.setenv(S.CRASH_ONCE_ENV, str(crash))
    result = S.main(["--resume", str(out), "--verbose", "0", "--max-failures", "2"])
    assert crash.exists()  # a worker process died
    attempts = _lines(log)
    assert sorted(set(attempts)) == sorted(gone)  # only the missing trials ran
    assert len(attempts) == 3  # one of them twice: its worker died, Tune retried it
    assert result["failed"] == [] and result["missing"] == []
    assert len(result["trials"]) == 4
    for r in result["trials"]:
        assert _metrics(r) == _metrics(rows[r["key"]]), r["label"]


def test_bad_grid_is_a_clear_error(tmp_path, capsys):
    cases = {
        "learning_rat=1e-3": ["'learning_rat' is not a PPOConfig field", "learning_rate"],
        "n_steps=32,abc": ["n_steps is an integer", "'abc'"],
        "normalize=maybe": ["normalize is a boolean"],
        "seed=1,2": ["seed is set by --seeds"],
        "gamma": ["expected FIELD=V1,V2"],
        "gamma=0.9,0.9": ["given twice"],
    }
    for item, words in cases.items():
        with pytest.raises(SystemExit) as exc:
            S.main(["--grid", item, "--out", str(tmp_path / "x")])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "--grid" in err and all(w in err for w in words), (item, err)
    # A grid value PPOConfig refuses is named with its trial, before Ray starts.
    with pytest.raises(SystemExit):
        S.main(["--grid", "batch_size=0,64", "--out", str(tmp_path / "x")])
    assert "batch_size" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_parse_grid_types():
    g = S.parse_grid(
        [
            "learning-rate=1e-4,3e-4",
            "normalize=true,false",
            "net_arch=64x64,128",
            "channel=none,delay:0.05",
            "max_cycles=[50, null]",
        ]
    )
    assert g == {
        "learning_rate": [1e-4, 3e-4],
        "normalize": [True, False],
        "net_arch": [[64, 64], [128]],
        "channel": [None, "delay:0.05"],
        "max_cycles": [50, None],
    }
    assert S.parse_grid(["n_epochs=1e1"]) == {"n_epochs": [10]}
    with pytest.raises(S.GridError, match="env_kwargs is set by --env-kwargs"):
        S.parse_grid(["env_kwargs=[{}]"])


def test_resume_refuses_other_trial_flags(finished, capsys):
    with pytest.raises(SystemExit):
        S.main(["--resume", str(finished["out"]), "--seeds", "5"])
    assert "leave those flags out" in capsys.readouterr().err


def test_same_out_with_another_sweep_is_refused(finished, capsys):
    with pytest.raises(SystemExit):
        S.main([*EXAMPLE[:3], "7", *EXAMPLE[3:], "--out", str(finished["out"])])
    assert "holds another sweep" in capsys.readouterr().err


def test_configuration_without_shipped_front_says_so():
    ref = S.compute_reference({"scenario": "consensus"}, 2)
    assert ref["available"] is False
    assert "no tuned front" in ref["reason"] and "python -m train.tune" in ref["reason"]
    # A trial of it has no envelope difference and names why (no weaker reference instead).
    spec = {**S._DEFAULTS, "env_kwargs": {"scenario": "consensus"}, "timesteps": 256, "episodes": 2}
    (trial,) = S.trial_specs(spec)
    assert S.reference_env(trial["eval_env"]) == {"scenario": "consensus"}


def test_rows_without_reference_say_why():
    row = {
        "group": "g",
        "label": "seed=0",
        "trainer": "sb3",
        "grid": {},
        "comm_cost": None,
        "seed": 0,
        "reference": "r",
        "broadcast_rate": 1.0,
        "nav_ideal_error_mean": 0.1,
        "return_mean": -1.0,
        "diverged_fraction": 0.0,
        "envelope_difference": None,
        "reference_reason": "no tuned front at train/fronts/consensus.json; write it with: "
        "python -m train.tune --scenario consensus",
    }
    (agg,) = S.aggregate([row, {**row, "seed": 1, "label": "seed=1"}])
    assert agg["n"] == 2 and agg["envelope_difference"] is None
    assert "no tuned front" in agg["reference_reason"]
    assert "no tuned front" in S.format_aggregate([agg])


def test_sweep_submitted_to_a_running_cluster_by_address(finished, ray_local, tmp_path):
    """Another driver process joins the module's Ray by its address (as a cluster's head
    node); its trial's row equals the same trial's row of the local sweep."""
    import subprocess
    import sys

    address = ray_local.get_runtime_context().gcs_address
    out = tmp_path / "out"
    out.mkdir()
    shutil.copytree(finished["out"] / "references", out / "references")  # the same reference
    cmd = [
        sys.executable,
        "-m",
        "train.sweep",
        "--seeds",
        "0",
        "--comm-cost",
        "0.25",
        *TINY,
        "--out",
        str(out),
        "--address",
        address,
    ]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(S.__file__))),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (row,) = json.loads((out / "results.json").read_text())["trials"]
    rows = {
        r["key"]: r for r in json.loads((finished["out"] / "results.json").read_text())["trials"]
    }
    assert row["key"] in rows and _metrics(row) == _metrics(rows[row["key"]])
