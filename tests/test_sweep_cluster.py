"""``python -m train.sweep`` on a real Ray cluster: ``ray start --head`` on 127.0.0.1 with 2 CPUs,
started and stopped by this module; sweeps submitted by address from driver processes, a
trial's worker killed by its pid while it runs, and a driver killed mid-sweep then resumed.
Tiny budgets: the numbers mean nothing, their equality across runs does (trials are seeded)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("ray.tune")
psutil = pytest.importorskip("psutil")

from test_sweep import TINY, _lines, _metrics  # noqa: E402
from train import sweep as S  # noqa: E402

pytestmark = pytest.mark.slow
ROOT = Path(S.__file__).resolve().parents[1]
EXAMPLE = ["--seeds", "0", "1", "--comm-cost", "0.25", "0.5", *TINY]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cluster_processes(temp_dir: str) -> list:
    """The processes of the cluster whose session lives under ``temp_dir`` (never another
    Ray on this machine: ``ray stop`` would stop them all)."""
    procs = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if any(temp_dir in part for part in p.info["cmdline"] or ()):
                procs.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):  # pragma: no cover
            pass
    return procs


@pytest.fixture(scope="module")
def cluster():
    """A head node with 2 CPUs on 127.0.0.1; its address. Stopped (its own processes only)."""
    ray_cli = Path(sys.executable).with_name("ray")
    temp_dir = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # short: Ray's socket paths are bounded
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.run(
        [str(ray_cli), "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
         "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats",
         f"--temp-dir={temp_dir}"],
        capture_output=True, text=True, timeout=180, env=env,
    )  # fmt: skip
    try:
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        yield f"127.0.0.1:{port}"
    finally:
        procs = _cluster_processes(temp_dir)
        for p in procs:
            try:
                p.kill()
            except psutil.NoSuchProcess:  # pragma: no cover
                pass
        psutil.wait_procs(procs, timeout=30)
        assert not _cluster_processes(temp_dir)


def _driver(args: list[str], address: str, env_extra: dict | None = None) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(env_extra or {})
    return subprocess.Popen(
        [sys.executable, "-m", "train.sweep", *args, "--address", address, "--verbose", "0"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _finish(proc: subprocess.Popen, timeout: float = 900) -> None:
    _, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err[-3000:]


def _with_references(out: Path, src: Path) -> Path:
    """``out`` holding ``src``'s cached references (the same env configuration), so that a
    sweep does not evaluate the tuned front again."""
    import shutil

    out.mkdir(parents=True)
    shutil.copytree(src / "references", out / "references")
    return out


def _rows(out: Path) -> dict:
    return {r["key"]: r for r in json.loads((out / "results.json").read_text())["trials"]}


def _wait_for(predicate, timeout: float = 300, what: str = "") -> None:
    t0 = time.monotonic()
    while not predicate():
        assert time.monotonic() - t0 < timeout, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def undisturbed(cluster, tmp_path_factory):
    """The 4-trial sweep submitted to the cluster by address, undisturbed: its folder."""
    out = tmp_path_factory.mktemp("cluster") / "out"
    _finish(_driver([*EXAMPLE, "--out", str(out)], cluster))
    return out


def test_sweep_on_a_cluster_gives_every_row(undisturbed):
    data = json.loads((undisturbed / "results.json").read_text())
    rows = data["trials"]
    assert sorted((r["comm_cost"], r["seed"]) for r in rows) == [
        (0.25, 0), (0.25, 1), (0.5, 0), (0.5, 1)]  # fmt: skip
    assert data["failed"] == [] and data["missing"] == []
    for r in rows:
        assert r["agent_steps"] == 256 and r["episodes"] == 3 and r["broadcast_rate"] > 0
        d = r["envelope_difference"]
        assert d["mean"] is not None and d["ci95"][0] <= d["mean"] <= d["ci95"][1]
        assert (undisturbed / "trials" / f"{r['key']}.json").exists()
    assert len(data["aggregate"]) == 2


def test_worker_killed_by_pid_while_running(cluster, undisturbed, tmp_path):
    """The first attempt holds (a test hook) until this test kills its worker with SIGKILL;
    Tune retries the trial, and every row equals the undisturbed sweep's."""
    out = _with_references(tmp_path / "out", undisturbed)
    attempts, hold = tmp_path / "attempts.log", tmp_path / "hold"
    half = ["--seeds", "0", "1", "--comm-cost", "0.25", *TINY]  # 2 of the 4 trials
    proc = _driver([*half, "--out", str(out), "--max-failures", "2"], cluster,
                   {S.ATTEMPT_LOG_ENV: str(attempts), S.HOLD_ONCE_ENV: str(hold)})  # fmt: skip
    pid_file = tmp_path / "hold.pid"
    _wait_for(pid_file.exists, what="the held trial")
    key, pid = pid_file.read_text().split()
    assert psutil.Process(int(pid)).is_running()
    os.kill(int(pid), signal.SIGKILL)
    _finish(proc)
    assert _lines(attempts).count(key) == 2  # killed once, retried once
    rows, ref = _rows(out), _rows(undisturbed)
    assert len(rows) == 2 and set(rows) <= set(ref)
    for k, r in rows.items():
        assert _metrics(r) == _metrics(ref[k]), k


def test_driver_killed_mid_sweep_then_resumed(cluster, undisturbed, tmp_path):
    """The driver dies (SIGKILL) once its first row is written; ``--resume`` runs only the
    trials without a row, and the results equal the undisturbed sweep's."""
    out = _with_references(tmp_path / "out", undisturbed)
    first, second = tmp_path / "attempts1.log", tmp_path / "attempts2.log"
    half = ["--seeds", "0", "1", "--comm-cost", "0.5", *TINY]  # the other 2 trials
    proc = _driver([*half, "--out", str(out), "--max-concurrent", "1"], cluster,
                   {S.ATTEMPT_LOG_ENV: str(first)})  # fmt: skip
    trials = out / "trials"
    _wait_for(lambda: trials.is_dir() and any(trials.glob("*.json")), what="a first row")
    proc.kill()
    proc.communicate(timeout=60)
    done = {p.stem for p in trials.glob("*.json")}
    assert len(done) == 1 and not (out / "results.json").exists()
    _finish(_driver(["--resume", str(out)], cluster, {S.ATTEMPT_LOG_ENV: str(second)}))
    rows, ref = _rows(out), _rows(undisturbed)
    assert len(rows) == 2 and set(rows) <= set(ref)
    for k, r in rows.items():
        assert _metrics(r) == _metrics(ref[k]), k
    assert set(_lines(second)) == set(rows) - done  # only the trial without a row ran again
