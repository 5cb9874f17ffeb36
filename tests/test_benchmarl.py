"""The BenchMARL tasks of navenv (``train.benchmarl``, issue 20): specs, configs, the four
algorithms for two tiny iterations each, the trained policy under ``train.evaluate``."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

pytest.importorskip("benchmarl")
torch = pytest.importorskip("torch")

from benchmarl.experiment import Callback  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from navenv.errors import ArgumentTypeError, InvalidArgumentError  # noqa: E402
from train.benchmarl.cli import ALGORITHMS, build_experiment, main, train  # noqa: E402
from train.benchmarl.policy import BenchMARLPolicy  # noqa: E402
from train.benchmarl.task import (  # noqa: E402
    CONF_DIR,
    NavenvTask,
    NavenvTaskConfig,
    get_task,
    register,
)
from train.evaluate import evaluate  # noqa: E402

#: Two iterations of 200 frames from 4 copies, 10-decision episodes: about 2 s per algorithm.
TINY = {"frames": 400, "frames_per_batch": 200, "n_envs": 4, "eval_episodes": 2,
        "minibatch_size": 100, "minibatch_iters": 2, "off_policy_steps": 4,
        "off_policy_batch": 64, "hidden": (16, 16)}  # fmt: skip
SHORT = {"max_cycles": 10}


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread (as the CLI's default): tiny MLPs on a busy machine run much faster."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# -- the task --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper", "consensus"])
@pytest.mark.parametrize("continuous", [True, False], ids=["threshold", "broadcast"])
def test_task_env_passes_check_env_specs(name, continuous):
    task = get_task(name, SHORT)
    env = task.get_env_fun(num_envs=3, continuous_actions=continuous, seed=0, device="cpu")()
    check_env_specs(env, seed=1)
    core = env.core
    assert env.batch_size == (3,)  # the batched env itself: no SerialEnv
    assert core.cfg.action_mode == ("threshold" if continuous else "broadcast")
    assert task.max_steps(env) == 10 == core.cfg.max_cycles
    assert task.group_map(env) == {"agents": [f"agent_{i}" for i in range(core.N)]}
    assert core.N == (4 if name == "paper" else 10)
    obs = task.observation_spec(env)
    assert list(obs.keys(True, True)) == [("agents", "observation")]
    assert obs["agents", "observation"].shape == (core.N, core.obs_dim)
    state = task.state_spec(env)
    assert list(state.keys()) == ["state"] and state["state"].shape == (core.state_dim,)
    info = task.info_spec(env)
    assert {"broadcasts", "nav_ideal_error"} <= set(info["agents", "info"].keys())
    assert "observation" not in info["agents"].keys()
    act = task.action_spec(env)["agents", "action"]
    if continuous:
        assert act.shape == (core.N, 1) and act.dtype == torch.float32
    else:
        assert act.shape == (core.N,) and act.dtype == torch.int64 and act.space.n == 2
    assert task.action_mask_spec(env) is None and not task.has_render(env)


def test_task_config_from_yaml_and_overrides():
    paper = NavenvTask.PAPER.get_from_yaml()
    assert paper.config["scenario"] == "paper" and paper.config["action_mode"] == "auto"
    assert paper.supports_continuous_actions() and paper.supports_discrete_actions()
    cons = NavenvTask.CONSENSUS.get_task({"max_cycles": 7, "return_state": False})
    assert cons.config["scenario_kwargs"] == {"num_agents": 10, "graph": "ring"}
    env = cons.get_env_fun(2, True, 0, "cpu")()
    assert cons.max_steps(env) == 7 and cons.state_spec(env) is None
    broadcast = get_task("navenv/paper", {"action_mode": "broadcast"})
    assert not broadcast.supports_continuous_actions() and broadcast.supports_discrete_actions()
    with pytest.raises(InvalidArgumentError, match="action_mode: the task is in 'broadcast'"):
        broadcast.get_env_fun(2, True, 0, "cpu")
    # comm_cost as a YAML list is the per-reset range; other keywords pass through env_kwargs.
    ranged = get_task("paper", {"comm_cost": [0.1, 1.0], "env_kwargs": {"observe_age": True}})
    env = ranged.get_env_fun(2, True, 0, "cpu")()
    assert env.core.cfg.comm_cost_range == (0.1, 1.0) and env.core.cfg.observe_age


@pytest.mark.parametrize("config, error, match", [
    ({"action_mode": "both"}, InvalidArgumentError, "action_mode: expected one of"),
    ({"max_steps": 5}, ArgumentTypeError, r"unknown field\(s\) \['max_steps'\]"),
    ({"env_kwargs": {"comm_cost": 1.0}}, InvalidArgumentError, "env_kwargs: \\['comm_cost'\\]"),
    ({"return_state": "yes"}, ArgumentTypeError, "return_state: expected a bool"),
])  # fmt: skip
def test_task_config_errors(config, error, match):
    with pytest.raises(error, match=match):
        get_task("paper", config)


def test_unknown_task_names_the_argument():
    with pytest.raises(InvalidArgumentError, match=r"task: expected one of \['paper', "):
        get_task("formation")


def test_register_and_hydra_schema():
    from benchmarl.environments import task_config_registry
    from benchmarl.hydra_config import load_task_config_from_hydra
    from benchmarl.utils import _read_yaml_config
    from omegaconf import OmegaConf

    register()
    assert task_config_registry["navenv/paper"] is NavenvTask.PAPER
    yaml = _read_yaml_config(str(CONF_DIR / "task" / "navenv" / "consensus.yaml"))
    cfg = OmegaConf.merge(OmegaConf.structured(NavenvTaskConfig), yaml)
    with warnings.catch_warnings():
        # BenchMARL looks for the dataclass among its own modules only; ours checks the config.
        warnings.filterwarnings("ignore", "TaskConfig python dataclass not found")
        task = load_task_config_from_hydra(cfg, "navenv/consensus")
    assert task == NavenvTask.CONSENSUS.get_from_yaml()


def test_hydra_entry_point(tmp_path, monkeypatch):
    """``python -m train.benchmarl.run algorithm=... task=navenv/paper``: BenchMARL's Hydra
    config with the navenv tasks (the YAML's schema default resolves)."""
    from benchmarl.experiment import Experiment

    from train.benchmarl import run

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("sys.argv", ["run"])
    seen = []
    monkeypatch.setattr(Experiment, "run", lambda self: seen.append(self))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "TaskConfig python dataclass not found")
        run.main(["algorithm=qmix", "task=navenv/paper", "task.max_cycles=12",
                  "experiment.loggers=[]", "experiment.max_n_frames=400",
                  "experiment.off_policy_collected_frames_per_batch=200",
                  "experiment.off_policy_n_envs_per_worker=4", "experiment.render=false",
                  "experiment.evaluation_interval=200", f"hydra.run.dir={tmp_path}/hydra"])
    (exp,) = seen
    assert exp.task.name == "PAPER" and exp.task.config["max_cycles"] == 12
    assert exp.max_steps == 12 and not exp.continuous_actions
    assert exp.test_env.batch_size == (exp.config.evaluation_episodes,)


# -- the algorithms ----------------------------------------------------------------------------
class _Snapshot(Callback):
    """The policy's parameters before training (to check that training moved them); at module
    level, as BenchMARL pickles its callbacks."""

    before: list | None = None

    def on_setup(self):
        self.before = [p.detach().clone() for p in self.experiment.policy.parameters()]


@pytest.mark.parametrize("algorithm, mode", [
    ("mappo", "threshold"), ("ippo", "threshold"), ("maddpg", "threshold"),
    ("qmix", "broadcast"), ("mappo", "broadcast"), ("ippo", "broadcast"),
])  # fmt: skip
def test_algorithm_two_iterations(algorithm, mode, tmp_path):
    snap = _Snapshot()
    config = {**SHORT, **({"action_mode": "broadcast"} if mode == "broadcast" else {})}
    s = train(algorithm, "paper", out=tmp_path, task_config=config, seed=3, log=None,
              callbacks=[snap], **TINY)  # fmt: skip
    assert s["action_mode"] == mode and s["iterations"] == 2 and s["frames"] == 400
    assert s["agent_steps"] == 400 * 4
    # BenchMARL evaluates after the first iteration and after the last (interval = budget).
    assert [e["frames"] for e in s["evaluations"]] == [200, 400]
    for e in s["evaluations"]:
        assert e["episodes"] == 2
        for key in ("return", "broadcast_rate_steps", "nav_ideal_error"):
            assert math.isfinite(e[key]), (key, e)
        assert e["return"] < 0 and e["broadcast_rate_steps"] >= 0
    # The reported return is BenchMARL's own (its json file of the run).
    folder = tmp_path / s["folder"].split("/")[-1]
    bm = json.loads((folder / f"{folder.name}.json").read_text())
    step = bm["navenv"]["paper"][algorithm]["seed_3"]["step_1"]
    assert s["eval_return"] == pytest.approx(float(np.mean(step["return"])), rel=1e-5)
    assert json.loads((folder / "summary.json").read_text())["eval_return"] == s["eval_return"]
    # Training moved the policy's parameters (every one is finite).
    after = list(BenchMARLPolicy.load(folder).module.parameters())
    assert len(after) == len(snap.before) > 0
    assert all(torch.isfinite(p).all() for p in after)
    assert any(not torch.equal(a, b) for a, b in zip(after, snap.before, strict=True))


def test_policy_under_train_evaluate(tmp_path):
    for algorithm, mode in (("ippo", "threshold"), ("qmix", "broadcast")):
        cfg = {**SHORT, "action_mode": mode}
        s = train(algorithm, out=tmp_path / algorithm, task_config=cfg, log=None, **TINY)
        pol = BenchMARLPolicy.load(s["policy"])
        assert pol.modes == (mode,) and pol.meta["algorithm"] == algorithm
        res = evaluate([pol], episodes=3, max_cycles=10)[pol.name]
        assert res["action_mode"] == mode
        # The policy grammar names the same file: the same episodes, the same numbers.
        named = f"benchmarl:{s['policy']}"
        by_name = evaluate([named], episodes=3, max_cycles=10)[named]
        assert by_name["family"] == "benchmarl"
        assert by_name["return_mean"] == res["return_mean"]
        for key in ("broadcast_rate", "nav_ideal_error_mean", "return_mean"):
            assert math.isfinite(res[key])
        # Valid actions of the mode, deterministic (the same twice).
        from navenv.env_core import NCSCore

        core = NCSCore(3, action_mode=mode, max_cycles=10)
        obs, _ = core.reset(seed=0)
        a = pol.bind(core).act(obs)
        assert a.shape == (3, 4) and np.array_equal(a, pol.act(obs))
        if mode == "threshold":
            assert a.dtype == np.float32 and np.all(np.abs(a) <= 1)
        else:
            assert a.dtype == np.int64 and set(np.unique(a)) <= {0, 1}
    with pytest.raises(Exception, match="trained on 4 agents"):
        pol.bind(NCSCore(2, action_mode="broadcast", scenario="consensus"))


def test_same_seed_same_run(tmp_path):
    runs = [train("mappo", out=tmp_path / str(k), task_config=SHORT, seed=5, log=None, **TINY)
            for k in range(2)]  # fmt: skip
    assert runs[0]["evaluations"] == runs[1]["evaluations"]


# -- the CLI and its errors --------------------------------------------------------------------
def test_cli_runs(tmp_path, capsys):
    s = main(["--algorithm", "qmix", "--frames", "400", "--frames-per-batch", "200",
              "--n-envs", "4", "--eval-episodes", "2", "--max-cycles", "10", "--hidden", "16",
              "--out", str(tmp_path)])  # fmt: skip
    assert s["algorithm"] == "qmix" and s["action_mode"] == "broadcast"
    assert math.isfinite(s["eval_return"])
    assert "qmix on navenv/paper (broadcast mode, 4 agents)" in capsys.readouterr().out


def test_wrong_algorithm_names_the_argument(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--algorithm", "sac"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument --algorithm: invalid choice: 'sac'" in err and "mappo" in err
    with pytest.raises(InvalidArgumentError, match=r"algorithm: expected one of \['ippo', "):
        build_experiment("sac")
    assert sorted(ALGORITHMS) == ["ippo", "maddpg", "mappo", "qmix"]


@pytest.mark.parametrize("algorithm, mode", [("maddpg", "broadcast"), ("qmix", "threshold")])
def test_algorithm_outside_its_action_space(algorithm, mode, tmp_path, capsys):
    message = f"algorithm: {algorithm} cannot act in '{mode}' mode"
    with pytest.raises(InvalidArgumentError, match=message):
        build_experiment(algorithm, out=tmp_path, task_config={"action_mode": mode})
    with pytest.raises(SystemExit) as exc:  # the CLI: a usage error, before anything is built
        main(["--algorithm", algorithm, "--action-mode", mode, "--out", str(tmp_path)])
    assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_experiment_argument_errors(tmp_path):
    with pytest.raises(InvalidArgumentError, match="frames_per_batch: a multiple of n_envs"):
        build_experiment("mappo", out=tmp_path, frames_per_batch=201, n_envs=4)
    with pytest.raises(ArgumentTypeError, match="frames: expected a positive int"):
        build_experiment("mappo", out=tmp_path, frames=0)
