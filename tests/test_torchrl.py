"""The batched TorchRL env (``navenv.torchrl``, issue 20): specs, resets, seeding, collectors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402

try:  # torchrl >= 0.15 names it Collector; 0.10 to 0.14 SyncDataCollector
    from torchrl.collectors import Collector as SyncDataCollector
except ImportError:
    from torchrl.collectors import SyncDataCollector
from torchrl.envs.utils import check_env_specs, step_mdp  # noqa: E402

import navenv  # noqa: E402
from navenv.env_core import NCSCore  # noqa: E402
from navenv.errors import ArgumentTypeError, InvalidArgumentError  # noqa: E402
from navenv.torchrl import GROUP, NCSTorchRLEnv, torchrl_env  # noqa: E402

B = 4
SHORT = {"max_cycles": 6}  # episodes of 6 decisions: resets happen inside short rollouts
CHANNEL = "delay:0.05+bernoulli:0.3"
ACT = (GROUP, "action")
OBS = (GROUP, "observation")


def _actions(env, steps: int, seed: int = 0) -> list:
    """Valid actions for ``steps`` steps, drawn from a fixed numpy stream."""
    rng = np.random.default_rng(seed)
    shape = env.full_action_spec[ACT].shape
    if env.core.cfg.action_mode == "threshold":
        return [torch.from_numpy(rng.uniform(-1, 1, shape).astype(np.float32))
                for _ in range(steps)]  # fmt: skip
    cat = [torch.from_numpy(rng.integers(0, 2, shape[:2])) for _ in range(steps)]
    if env.categorical_actions:
        return cat
    return [torch.nn.functional.one_hot(a, 2) for a in cat]


def _run(env, actions: list) -> TensorDict:
    """A rollout with the given actions, resets included (the collectors' loop)."""
    td = env.reset()
    out = []
    for a in actions:
        td.set(ACT, a)
        full, td = env.step_and_maybe_reset(td)
        out.append(full.clone())
    return torch.stack(out)


@pytest.mark.parametrize("kwargs", [
    {},
    {"action_mode": "broadcast"},
    {"action_mode": "broadcast", "categorical_actions": False},
    {"return_state": True, "channel": CHANNEL, "comm_cost": (0.1, 1.0),
     "observe_comm_cost": True, "observe_age": True},
    {"action_mode": "broadcast", "return_state": True, "channel": CHANNEL},
], ids=["threshold", "broadcast", "broadcast-onehot", "threshold-state-channel",
        "broadcast-state-channel"])  # fmt: skip
def test_check_env_specs(kwargs):
    env = NCSTorchRLEnv(B, seed=0, **SHORT, **kwargs)
    check_env_specs(env, seed=1)
    td = env.rollout(8, break_when_any_done=False)  # across an episode end
    assert td.batch_size == (B, 8)
    assert td["next", GROUP, "reward"].shape == (B, 8, env.n_agents, 1)
    assert td["next", "done"][:, 5].all() and not td["next", "done"][:, :5].any()
    # The step after the episode end starts the next episode (time field back near 0).
    t = env.core.layout["time"]
    assert (td[OBS][:, 6, :, t] == 0).all()
    assert ("state" in td.keys()) == bool(kwargs.get("return_state"))
    spec = env.full_action_spec[ACT]
    if env.core.cfg.action_mode == "threshold":
        assert spec.shape == (B, env.n_agents, 1) and spec.dtype == torch.float32
    elif env.categorical_actions:
        assert spec.shape == (B, env.n_agents) and spec.dtype == torch.int64
    else:
        assert spec.shape == (B, env.n_agents, 2)
    if kwargs.get("channel"):
        assert (GROUP, "info", "packets_lost") in td.keys(True)


@pytest.mark.parametrize("mode", ["threshold", "broadcast"])
def test_the_wrapper_path_passes_check_env_specs(mode):
    from torchrl.envs import PettingZooWrapper

    par = navenv.parallel_env(action_mode=mode, channel=CHANNEL, max_cycles=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "tested with PettingZoo 1.24.3"
        env = PettingZooWrapper(par, return_state=True, seed=0)
    check_env_specs(env)


@pytest.mark.parametrize("mode", ["threshold", "broadcast"])
def test_same_seed_same_rollout_bit_for_bit_and_another_seed_differs(mode):
    env = NCSTorchRLEnv(B, action_mode=mode, return_state=True, **SHORT)
    acts = _actions(env, 9)
    env.set_seed(5)
    first = _run(env, acts)
    env.set_seed(5)
    again = _run(env, acts)
    other = NCSTorchRLEnv(B, action_mode=mode, return_state=True, seed=5, **SHORT)
    third = _run(other, acts)
    for td in (again, third):
        assert (first == td).all(), "same seed, same actions: another rollout"
    env.set_seed(6)
    different = _run(env, acts)
    assert not torch.equal(first[OBS], different[OBS])
    # torchrl's own rollout with its random policy, reseeded alike.
    rolls = []
    for _ in range(2):
        env.set_seed(1)
        torch.manual_seed(0)
        rolls.append(env.rollout(9, break_when_any_done=False))
    assert (rolls[0] == rolls[1]).all()


@pytest.mark.parametrize("mode", ["threshold", "broadcast"])
def test_numbers_equal_the_core_and_the_pettingzoo_env(mode):
    env = NCSTorchRLEnv(B, action_mode=mode, return_state=True, channel=CHANNEL, seed=11,
                        **SHORT)  # fmt: skip
    core = NCSCore(B, autoreset=False, action_mode=mode, channel=CHANNEL, **SHORT)
    par = navenv.parallel_env(action_mode=mode, channel=CHANNEL, **SHORT)
    b = 2  # copy b of seed s is the PettingZoo env with seed s + b
    td = env.reset()
    obs, info = core.reset(seed=11)
    pobs, pinfo = par.reset(seed=11 + b)
    np.testing.assert_array_equal(td[OBS].numpy(), obs)
    np.testing.assert_array_equal(td["state"].numpy(), core.state_array())
    np.testing.assert_array_equal(td[OBS][b].numpy(), np.stack(list(pobs.values())))
    for key, arr in info.items():
        np.testing.assert_array_equal(td[GROUP, "info", key].numpy(), arr.astype(np.float32))
    for a in _actions(env, 6, seed=3):
        td.set(ACT, a)
        td = env.step(td)
        obs, rew, term, trunc, info = core.step(a.numpy())
        pobs, prew, _, _, pinfo = par.step(
            {
                name: a[b, i].numpy() if mode == "threshold" else int(a[b, i])
                for i, name in enumerate(par.possible_agents)
            }
        )
        nxt = td["next"]
        np.testing.assert_array_equal(nxt[OBS].numpy(), obs)
        np.testing.assert_array_equal(nxt[GROUP, "reward"][..., 0].numpy(), rew.astype(np.float32))
        np.testing.assert_array_equal(nxt[GROUP, "terminated"][..., 0].numpy(), term)
        np.testing.assert_array_equal(nxt[GROUP, "truncated"][..., 0].numpy(), trunc)
        np.testing.assert_array_equal(nxt["done"][:, 0].numpy(), (term | trunc).any(1))
        np.testing.assert_array_equal(nxt["state"].numpy(), core.state_array())
        for key, arr in info.items():
            np.testing.assert_array_equal(nxt[GROUP, "info", key].numpy(), arr.astype(np.float32))
        np.testing.assert_array_equal(nxt[OBS][b].numpy(), np.stack(list(pobs.values())))
        np.testing.assert_array_equal(nxt[GROUP, "reward"][b, :, 0].numpy(),
                                      np.float32(list(prew.values())))  # fmt: skip
        assert nxt[GROUP, "info", "packets_lost"][b].tolist() == [
            pinfo[a_]["packets_lost"] for a_ in par.possible_agents
        ]
        td = step_mdp(td)
    assert td["done"].all()  # the 6th step ended every copy


def test_partial_reset_redraws_only_the_masked_copies():
    kwargs = {"channel": CHANNEL, "action_mode": "broadcast"}
    env = NCSTorchRLEnv(B, return_state=True, seed=3, **kwargs)
    ref = NCSTorchRLEnv(B, return_state=True, seed=3, **kwargs)  # never partially reset
    core = NCSCore(B, autoreset=False, **kwargs)  # the core's own partial reset
    acts = _actions(env, 8, seed=1)
    td, td_ref = env.reset(), ref.reset()
    core.reset(seed=3)
    for a in acts[:4]:
        td = step_mdp(env.step(td.set(ACT, a)))
        td_ref = step_mdp(ref.step(td_ref.set(ACT, a)))
        core.step(a.numpy())
    mask = torch.tensor([False, True, False, True])
    before = td.clone()
    td.set("_reset", mask[:, None])
    td = env.reset(td)
    t = env.core.layout["time"]
    assert (td[OBS][mask][..., t] == 0).all()
    assert (td[OBS][~mask][..., t] > 0).all()
    keep = ~mask
    assert (td[keep] == before[keep]).all()
    core_obs, core_info = core.reset_copies(mask.numpy())
    np.testing.assert_array_equal(td[OBS][mask].numpy(), core_obs)
    np.testing.assert_array_equal(td[GROUP, "info", "broadcasts"][mask].numpy(),
                                  core_info["broadcasts"].astype(np.float32))  # fmt: skip
    # The copies that were not reset go on exactly as in an env that was never reset; the
    # reset ones as the core's partial reset.
    for a in acts[4:]:
        td = step_mdp(env.step(td.set(ACT, a)))
        td_ref = step_mdp(ref.step(td_ref.set(ACT, a)))
        obs, *_ = core.step(a.numpy())
        assert (td[keep] == td_ref[keep]).all()
        np.testing.assert_array_equal(td[OBS][mask].numpy(), obs[mask.numpy()])
    assert not torch.equal(td[OBS][mask], td_ref[OBS][mask])


def test_agent_level_reset_mask_resets_the_whole_copy():
    env = NCSTorchRLEnv(B, seed=0)
    td = env.reset()
    td = step_mdp(env.step(td.set(ACT, _actions(env, 1)[0])))
    agent_reset = torch.zeros(B, env.n_agents, 1, dtype=torch.bool)
    agent_reset[2, 1] = True
    out = env._reset(TensorDict({GROUP: TensorDict({"_reset": agent_reset},
                                                   batch_size=[B, env.n_agents])},
                                batch_size=[B]))  # fmt: skip
    t = env.core.layout["time"]
    assert (out[OBS][2, :, t] == 0).all() and (out[OBS][[0, 1, 3], :, t] > 0).all()
    # _reset's own output: the other copies' rows are their current values, not padding.
    keep = [0, 1, 3]
    np.testing.assert_array_equal(out[OBS][keep].numpy(), td[OBS][keep].numpy())
    assert (out[GROUP, "info"][keep] == td[GROUP, "info"][keep]).all()


def test_core_reset_copies_checks_its_argument():
    core = NCSCore(B, autoreset=False)
    with pytest.raises(InvalidArgumentError, match="before reset"):
        core.reset_copies([0])
    core.reset(seed=0)
    with pytest.raises(InvalidArgumentError, match="copies"):
        core.reset_copies([B])
    with pytest.raises(InvalidArgumentError, match="copies"):
        core.reset_copies(np.ones(B + 1, dtype=bool))
    with pytest.raises(ArgumentTypeError, match="copies"):
        core.reset_copies([0.5])
    obs, info = core.reset_copies([])
    assert obs.shape == (0, core.N, core.obs_dim) and info["time"].shape == (0, core.N)


@pytest.mark.parametrize("mode", ["threshold", "broadcast"])
def test_sync_collector(mode):
    env = torchrl_env(B, action_mode=mode, seed=0, **SHORT)
    collector = SyncDataCollector(env, policy=None, frames_per_batch=4 * B, total_frames=12 * B)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 3
    data = torch.cat([b.reshape(-1) for b in batches]) if batches[0].ndim > 1 else batches
    assert data.numel() == 12 * B
    # 12 steps of 6-decision episodes: two episode ends per copy, each followed by a reset.
    assert int(data["next", "done"].sum()) == 2 * B
    assert torch.isfinite(data["next", GROUP, "reward"]).all()


@pytest.mark.parametrize(("kwargs", "match", "error"), [
    ({"num_envs": 0}, "num_envs", ArgumentTypeError),
    ({"categorical_actions": "yes"}, "categorical_actions", ArgumentTypeError),
    ({"return_state": 1}, "return_state", ArgumentTypeError),
    ({"device": "cuda"}, "device", InvalidArgumentError),
    ({"autoreset": True}, r"unknown keyword argument\(s\) \['autoreset'\]", ArgumentTypeError),
    ({"action_mode": "often"}, "action_mode", InvalidArgumentError),
    ({"seed": -1}, "seed", ArgumentTypeError),
], ids=lambda v: str(v) if isinstance(v, dict) else None)  # fmt: skip
def test_bad_arguments_name_the_argument(kwargs, match, error):
    with pytest.raises(error, match=match):
        NCSTorchRLEnv(**{"num_envs": B, **kwargs})


def test_bad_reset_arguments():
    env = NCSTorchRLEnv(B, seed=0)
    with pytest.raises(ArgumentTypeError, match="seed"):
        env.reset(seed=3)
    td = env.reset()
    td.set("_reset", torch.tensor([True, False, False, False])[:, None])
    with pytest.raises(InvalidArgumentError, match="options"):
        env.reset(td, options={"comm_cost": 0.2})
    td = env.reset(options={"comm_cost": 0.25})
    assert (env.core.comm_cost == 0.25).all()
