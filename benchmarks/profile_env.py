"""Profile the env step (``python -m benchmarks.profile_env [--mode M] [--steps N]``).

Runs ``N`` PettingZoo steps of ``ncs_v0`` (paper scenario) under ``cProfile`` after a warm-up
and prints the headline: the share of the time spent inside the compiled integrator
(``navenv._kernel.advance_one``) against everything around it, then the top functions by own time.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats

import numpy as np

__all__ = ["main", "profile_env"]


def profile_env(mode: str = "threshold", steps: int = 2000, top: int = 15) -> str:
    import navenv

    env = navenv.ncs_v0.parallel_env(action_mode=mode)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    if mode == "threshold":
        pool = [{a: rng.uniform(-1, 1, (1,)).astype(np.float32) for a in env.possible_agents}
                for _ in range(256)]  # fmt: skip
    else:
        pool = [{a: int(rng.integers(2)) for a in env.possible_agents} for _ in range(256)]

    def run(n):
        for k in range(n):
            if not env.agents:
                env.reset()
            env.step(pool[k % len(pool)])

    run(50)  # warm-up
    prof = cProfile.Profile()
    prof.enable()
    run(steps)
    prof.disable()
    stats = pstats.Stats(prof)
    total = stats.total_tt
    entries = ("advance_one", "advance_many")
    kernel = sum(v[2] for k, v in stats.stats.items()
                 if k[0].endswith("_kernel.py") and k[2] in entries)  # fmt: skip
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    head = (f"ncs_v0 {mode}: {steps} steps, {total / steps * 1e6:.0f} us/step under cProfile; "
            f"compiled integrator (navenv._kernel.advance_one) {kernel / total:.0%}, Python and "
            f"numpy around it {1 - kernel / total:.0%}")  # fmt: skip
    return head + "\n" + buf.getvalue()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.profile_env")
    p.add_argument("--mode", choices=("threshold", "broadcast"), default="threshold")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--top", type=int, default=15)
    args = p.parse_args(argv)
    print(profile_env(args.mode, args.steps, args.top))
    return 0


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    raise SystemExit(main())
