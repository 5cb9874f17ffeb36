"""``python -m benchmarks.torchrl_rows [--quick]``: the batched TorchRL env vs the wrapper path.

Agent-steps/s of ``navenv.torchrl.NCSTorchRLEnv`` (B = 64 copies in one env) against
``torchrl.envs.PettingZooWrapper(navenv.parallel_env())`` (one copy), in both action modes,
in the same run with interleaved repeats (:func:`benchmarks._util.best_of`). Both sides run the
loop of TorchRL's collectors, ``step_and_maybe_reset`` with actions from a pre-drawn pool, so
the TensorDict work (building, ``step_mdp``, resets at the end of episodes) counts on both.
Target (issue 20): at least 20x in both modes.

``row_torchrl`` has the signature of the rows of :mod:`benchmarks.rows` for the suite.
"""

from __future__ import annotations

import argparse
import warnings

import torch

from benchmarks._util import Entry, best_of, calibrate, timed
from benchmarks.rows import RowResult, Settings

__all__ = ["row_torchrl"]

NUM_ENVS = 64
TARGET = 20.0


def _case(env, pool: list, agents_per_step: int, count: int):
    """A case for :func:`best_of`: ``count`` collector steps; ``.count`` holds agent-steps."""
    key = env.action_keys[0]

    def run(n: int = count) -> float:
        td = env.reset()  # untimed: every repeat starts an episode
        L = len(pool)

        def go():
            nonlocal td
            for k in range(n):
                td.set(key, pool[k % L])
                _, td = env.step_and_maybe_reset(td)

        return timed(go)

    run.agent_steps = count * agents_per_step
    return run


def _pool(env, size: int = 256) -> list:
    """Valid random actions from the env's own spec (drawn once, untimed)."""
    spec = env.full_action_spec[env.action_keys[0]]
    return [spec.rand() for _ in range(size)]


def _envs(mode: str) -> dict:
    import navenv
    from navenv.torchrl import NCSTorchRLEnv
    from torchrl.envs import PettingZooWrapper

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the wrapper's "tested with PettingZoo 1.24.3"
        wrapper = PettingZooWrapper(navenv.parallel_env(action_mode=mode), seed=0)
    batched = NCSTorchRLEnv(NUM_ENVS, action_mode=mode, seed=0)
    return {"wrapper": wrapper, "batched": batched}


def row_torchrl(s: Settings) -> RowResult:
    torch.manual_seed(0)
    cases, envs = {}, {}
    for mode in ("threshold", "broadcast"):
        for side, env in _envs(mode).items():
            name = f"{side} {mode}"
            envs[name] = env
            per_step = env.batch_size.numel() * sum(len(a) for a in _group_map(env).values())
            pool = _pool(env)
            probe = _case(env, pool, per_step, 0)
            count = calibrate(lambda n, probe=probe: probe(n), s.target_s)
            cases[name] = _case(env, pool, per_step, count)
    best = best_of(cases, s.repeats)
    rate = {name: cases[name].agent_steps / best[name] for name in cases}
    res = RowResult()
    for mode in ("threshold", "broadcast"):
        res.entries.append(Entry(
            "torchrl", f"NCSTorchRLEnv B={NUM_ENVS} {mode} vs PettingZooWrapper",
            ours=rate[f"batched {mode}"], unit="agent-steps/s",
            peer=f"PettingZooWrapper(parallel_env(action_mode={mode!r}))",
            peer_value=rate[f"wrapper {mode}"], target=f">= {TARGET:g}x", target_ratio=TARGET,
            ratio_label="ours/peer",
        ))  # fmt: skip
    res.data = {"agent_steps_per_s": rate, "num_envs": NUM_ENVS}
    res.notes.append(
        "Both sides: env.step_and_maybe_reset (the collectors' loop) with actions from a pool "
        "drawn from the env's action spec, resets at the end of episodes (200 steps) inside the "
        "timed loop; one agent-step = one agent of one copy advanced one decision period (paper "
        f"scenario, N = 4). The batched env steps {NUM_ENVS} copies per call."
    )
    for env in envs.values():
        env.close()
    return res


def _group_map(env) -> dict:
    gm = env.group_map
    return gm if isinstance(gm, dict) else dict(gm)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.torchrl_rows",
                                description=__doc__.splitlines()[0])  # fmt: skip
    p.add_argument("--quick", action="store_true", help="fewer repeats, shorter work")
    args = p.parse_args(argv)
    res = row_torchrl(Settings(quick=args.quick))
    for e in res.entries:
        print(
            f"{e['case']}: {e['ours']:.3g} vs {e['peer_value']:.3g} {e['unit']} -> "
            f"{e['ratio']:.1f}x (target {e['target']}: {'pass' if e['passed'] else 'FAIL'})"
        )
    for note in res.notes:
        print(note)
    return 0


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    raise SystemExit(main())
