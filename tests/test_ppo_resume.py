"""``train.ppo``: resuming from a checkpoint (issue 8).

The main claim, a run stopped just after a checkpoint and resumed in place ends bit-identical
to one never stopped, is ``tests/test_reliability_determinism.py::
test_training_resumed_from_a_checkpoint_ends_bit_identical``. Here: resuming into another
folder and from the command line, that the comparison can fail (a perturbed random state or
env statistic gives other parameters), and the errors for a missing, damaged or mismatched
checkpoint.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pickle

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from stable_baselines3 import PPO  # noqa: E402
from test_reliability_determinism import (  # noqa: E402
    RESUME_CFG,
    Crash,
    assert_same_training,
    crash_after_first_checkpoint,
)

import train.ppo as ppo  # noqa: E402
import train.ppo_checkpoint as ppo_checkpoint  # noqa: E402
from navenv.errors import InvalidArgumentError, NavenvError  # noqa: E402
from train.ppo import (  # noqa: E402
    CheckpointError,
    CheckpointNotFoundError,
    PPOConfig,
    load_checkpoint,
    main,
    parse_config,
    resume,
    train,
)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """An uninterrupted run (checkpoints at 48 and 96 of 144 timesteps)."""
    return train(PPOConfig(**RESUME_CFG, run_dir=str(tmp_path_factory.mktemp("full") / "run")))


def ckpt48(run):
    return run / "checkpoints" / "resume_48_steps.pkl"


def params(run):
    return PPO.load(run / "model.zip", device="cpu").policy.state_dict()


# ---------------------------------------------------------------------------------------------
# Resuming elsewhere; the comparison is not vacuous
# ---------------------------------------------------------------------------------------------
def test_resume_into_another_folder_ends_bit_identical(full, tmp_path):
    d = resume(ckpt48(full), run_dir=str(tmp_path / "elsewhere"))
    assert d == tmp_path / "elsewhere"
    assert_same_training(full, d)
    assert (d / "tb" / "ppo_1").is_dir()  # the log continues in SB3's usual folder
    assert not list(d.rglob(".*tmp*"))  # atomic writes left no temporary files
    # The uninterrupted run's checkpoint is untouched by a resume elsewhere.
    assert load_checkpoint(ckpt48(full))["num_timesteps"] == 48


def test_broadcast_mode_without_normalisation_resumes_bit_identical(tmp_path, monkeypatch):
    kw = {**RESUME_CFG, "action_mode": "broadcast", "normalize": False}
    full = train(PPOConfig(**kw, run_dir=str(tmp_path / "full")))
    with monkeypatch.context() as m:
        crash_after_first_checkpoint(m)
        with pytest.raises(Crash):
            train(PPOConfig(**kw, run_dir=str(tmp_path / "stopped")))
    state = load_checkpoint(tmp_path / "stopped")
    assert [n for n, _ in state["env"]] == ["VecMonitor", "NCSVecEnv"]
    d = resume(tmp_path / "stopped")  # the run folder: its newest checkpoint, in place
    assert d == tmp_path / "stopped" and not (d / "vecnormalize.pkl").exists()
    assert_same_training(full, d)


def _perturb(state: dict, what: str) -> None:
    if what == "torch_rng":
        state["rng"]["torch"] = torch.Generator().manual_seed(12345).get_state()
    elif what == "numpy_rng":
        state["rng"]["numpy"] = np.random.RandomState(12345).get_state()
    elif what == "vecnormalize_returns":  # the running returns a pickled VecNormalize lacks
        layers = dict(state["env"])
        layers["VecNormalize"]["returns"] = layers["VecNormalize"]["returns"] + 1.0
    elif what == "core_rng":  # the copies' generators (the next episodes' draws)
        core = dict(state["env"])["NCSVecEnv"]["core"]
        core._rngs = [np.random.default_rng(12345 + b) for b in range(core.B)]
    else:  # pragma: no cover
        raise AssertionError(what)


@pytest.mark.parametrize("what", ["torch_rng", "numpy_rng", "vecnormalize_returns", "core_rng"])
def test_a_perturbed_checkpoint_gives_other_parameters(full, tmp_path, what):
    state = load_checkpoint(ckpt48(full))
    _perturb(state, what)
    folder = tmp_path / "perturbed" / "checkpoints"
    folder.mkdir(parents=True)
    ppo._write_checkpoint(folder / "resume_48_steps.pkl", state)
    d = resume(folder / "resume_48_steps.pkl")
    assert d == tmp_path / "perturbed"  # by default, the checkpoint's run folder
    p, q = params(full), params(d)
    assert not all(torch.equal(p[k], q[k]) for k in p), what


# ---------------------------------------------------------------------------------------------
# Command line and path forms
# ---------------------------------------------------------------------------------------------
def test_cli_resume_defaults_to_the_checkpoints_configuration(full, tmp_path):
    cfg = parse_config(["--resume-from", str(ckpt48(full))])
    saved = json.loads((full / "config.json").read_text())
    assert cfg.resume_from == str(ckpt48(full)) and cfg.run_dir is None
    assert {**cfg.to_dict(), "resume_from": None, "run_dir": None} == {**saved, "run_dir": None}
    # Flags still override (and a field that shapes training is then refused by train).
    assert parse_config(["--resume-from", str(ckpt48(full)), "--no-progress-bar"]).seed == 3
    # A run folder means its newest checkpoint; a model zip its resumable sibling.
    assert load_checkpoint(full)["num_timesteps"] == 96
    assert load_checkpoint(full / "checkpoints")["num_timesteps"] == 96
    assert load_checkpoint(full / "checkpoints" / "model_48_steps.zip")["num_timesteps"] == 48
    d = main(["--resume-from", str(full), "--run-dir", str(tmp_path / "cli")])
    assert_same_training(full, d)


def test_toml_resume(full, tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text(f"resume_from = {json.dumps(str(ckpt48(full)))}\nprogress_bar = false\n")
    cfg = parse_config(["--config", str(toml)])
    assert cfg.resume_from == str(ckpt48(full)) and cfg.total_timesteps == 144


# ---------------------------------------------------------------------------------------------
# Errors: missing, damaged, mismatched
# ---------------------------------------------------------------------------------------------
def _expect(exc_type, target, match, tmp_path):
    """Resuming from ``target`` raises ``exc_type`` naming the path, before the run folder
    is touched."""
    out = tmp_path / "out"
    with pytest.raises(exc_type, match=match) as info:
        train(PPOConfig(**RESUME_CFG, run_dir=str(out), resume_from=str(target)))
    assert str(target) in str(info.value)
    assert isinstance(info.value, CheckpointError | InvalidArgumentError | NavenvError | ValueError)
    assert not out.exists()
    return info.value


def test_missing_checkpoint(tmp_path, full):
    err = _expect(CheckpointNotFoundError, tmp_path / "nope.pkl", "no such checkpoint", tmp_path)
    assert isinstance(err, FileNotFoundError)
    empty = tmp_path / "empty"
    empty.mkdir()
    _expect(CheckpointNotFoundError, empty, "no resumable checkpoint", tmp_path)
    weights = tmp_path / "w" / "model_48_steps.zip"
    weights.parent.mkdir()
    weights.write_bytes((full / "checkpoints" / "model_48_steps.zip").read_bytes())
    _expect(CheckpointNotFoundError, weights, "holds only the weights", tmp_path)


def _damaged(raw: bytes) -> dict[str, tuple[bytes, str]]:
    magic = ppo_checkpoint._CHECKPOINT_MAGIC
    header = raw[: raw.index(b"\n", len(magic)) + 1]
    flipped = bytearray(raw)
    flipped[(len(header) + len(raw)) // 2] ^= 0x01
    junk = pickle.dumps(["not", "a", "checkpoint"])
    forged = magic + hashlib.sha256(junk).hexdigest().encode() + b"\n" + junk
    return {"truncated": (raw[: len(raw) // 2], "damaged"),
            "flipped": (bytes(flipped), "damaged"),
            "header only": (header, "damaged"),
            "empty": (b"", "not a resumable"),
            "garbage": (b"\x00garbage" * 10, "not a resumable"),
            "forged": (forged, "incomplete")}  # fmt: skip


def test_damaged_checkpoint(tmp_path, full):
    raw = ckpt48(full).read_bytes()
    for name, (data, match) in _damaged(raw).items():
        bad = tmp_path / f"bad_{name.replace(' ', '_')}.pkl"
        bad.write_bytes(data)
        _expect(CheckpointError, bad, match, tmp_path)
    # A model zip under the checkpoint's name says what it is.
    zipped = tmp_path / "model.pkl"
    zipped.write_bytes((full / "checkpoints" / "model_48_steps.zip").read_bytes())
    _expect(CheckpointError, zipped, "holds only the weights", tmp_path)


def test_cli_reports_a_bad_checkpoint(tmp_path, capsys):
    with pytest.raises(SystemExit):
        parse_config(["--resume-from", str(tmp_path / "nope.pkl")])
    err = capsys.readouterr().err
    assert "nope.pkl" in err and "no such checkpoint" in err


def test_a_different_configuration_is_refused(full, tmp_path):
    base = PPOConfig(**RESUME_CFG, run_dir=str(tmp_path / "out"), resume_from=str(ckpt48(full)))
    for change in ({"learning_rate": 1e-3}, {"total_timesteps": 192}, {"eval_every": 24}):
        with pytest.raises(CheckpointError, match=str(next(iter(change)))) as info:
            train(dataclasses.replace(base, **change))
        assert str(ckpt48(full)) in str(info.value)
        assert not (tmp_path / "out").exists()
    with pytest.raises(SystemExit, match="learning_rate"):
        main(["--resume-from", str(ckpt48(full)), "--learning-rate", "0.001",
              "--run-dir", str(tmp_path / "out")])  # fmt: skip


def test_checkpoint_layout(full):
    """Taken at a rollout boundary (after the update), self-contained, the weights apart."""
    state = load_checkpoint(ckpt48(full))
    assert state["num_timesteps"] == 48 and state["algo"]["num_timesteps"] == 48
    assert state["algo"]["_n_updates"] == RESUME_CFG["n_epochs"]  # one update done
    assert state["config"] == json.loads((full / "config.json").read_text())
    # The weights-only model zip is the model inside the resumable checkpoint.
    assert (full / "checkpoints" / "model_48_steps.zip").read_bytes() == state["model_zip"]
    w = PPO.load(full / "checkpoints" / "model_48_steps.zip", device="cpu")
    assert w.num_timesteps == 48
    assert [n for n, _ in state["env"]] == ["VecNormalize", "VecMonitor", "NCSVecEnv"]
    assert set(state["rng"]) >= {"python", "numpy", "torch"}
    names = {p.name for p in (full / "checkpoints").iterdir()}
    kinds = (("model", "zip"), ("resume", "pkl"), ("vecnormalize", "pkl"))
    assert names == {f"{k}_{n}_steps.{e}" for n in (48, 96) for k, e in kinds}
    evals = json.loads((full / "evaluations.json").read_text())  # NaN written as null
    assert ppo._nan_to_none(state["callbacks"]["eval_history"]) == evals[:2]


def test_vec_env_state_round_trip_continues_bit_identically():
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from train.vecenv import NCSVecEnv, set_vec_env_state, vec_env_state

    def stack():
        return VecNormalize(VecMonitor(NCSVecEnv(2, max_cycles=8)))

    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (8, 1)).astype(np.float32) for _ in range(14)]
    a = stack()
    a.seed(0)
    a.reset()
    for x in acts[:5]:  # mid-episode
        a.step(x)
    snap = pickle.loads(pickle.dumps(vec_env_state(a)))
    b = stack()  # a fresh stack, never reset
    set_vec_env_state(b, snap)
    for x in acts[5:]:  # across the autoreset at step 8
        oa, ra, da, ia = a.step(x)
        ob, rb, db, ib = b.step(x)
        assert np.array_equal(oa, ob) and np.array_equal(ra, rb) and np.array_equal(da, db)
        assert np.array_equal(a.get_original_reward(), b.get_original_reward())
        assert [i.get("episode", {}).get("r") for i in ia] == [
            i.get("episode", {}).get("r") for i in ib]  # fmt: skip
    with pytest.raises(ValueError, match="stack"):
        set_vec_env_state(VecMonitor(NCSVecEnv(2, max_cycles=8)), snap)
