"""``python -m benchmarks.shared_cores``: ``train.evaluate`` with shared cores against one core
per policy, in the same run.

The workload is what the main job's comparison evaluates: every policy of the shipped front's
curves and the main job's baselines, on ``--episodes`` held-out episodes. The peer is the same
call with ``share_cores=False`` (each policy on a core of its own, as before 2026-12-24); the two
alternate ``--pairs`` times (A B A B ...), so a burst of load on this shared machine hits both.
Printed: each pair's seconds, the ratio of the medians, and whether every per-episode array of
every policy is the same bit for bit (it must be).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np

__all__ = ["main"]


def _policies(env_kwargs: dict) -> list[str]:
    from train.front import default_front_path, load_front
    from train.main import BASELINES

    data = load_front(default_front_path(env_kwargs), env_kwargs)
    front = (p["policy"] for pts in data["curves"].values() for p in pts)
    return list(dict.fromkeys([*front, *BASELINES]))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.shared_cores",
                                 description=__doc__.splitlines()[0])  # fmt: skip
    ap.add_argument("--episodes", type=int, default=3, help="held-out episodes per policy (3)")
    ap.add_argument("--pairs", type=int, default=2, help="A B pairs (2)")
    ap.add_argument("--threads", type=int, default=1, help="integrator threads (1)")
    args = ap.parse_args(argv)
    from train.evaluate import EVAL_SEED, evaluate

    env_kwargs = {"scenario": "paper"}
    names = _policies(env_kwargs)
    warnings.simplefilter("ignore")  # held thresholds of front points may clip: expected
    evaluate(names[:2], 1, EVAL_SEED, **env_kwargs)  # compile or load once, outside the timing
    times: dict[bool, list[float]] = {False: [], True: []}
    results = {}
    for k in range(args.pairs):
        for share in (False, True):
            t0 = time.perf_counter()
            results[share] = evaluate(names, args.episodes, EVAL_SEED, threads=args.threads,
                                      share_cores=share, **env_kwargs)  # fmt: skip
            times[share].append(time.perf_counter() - t0)
        print(f"pair {k + 1}: a core per policy {times[False][-1]:.1f} s, shared cores "
              f"{times[True][-1]:.1f} s", flush=True)  # fmt: skip
    same = all(np.array_equal(a, results[True][n]["per_episode"][key], equal_nan=True)
               for n in names for key, a in results[False][n]["per_episode"].items())
    ratio = statistics.median(times[False]) / statistics.median(times[True])
    print(f"{len(names)} policies x {args.episodes} episodes: shared cores {ratio:.2f}x faster "
          f"(medians {statistics.median(times[False]):.1f} s against "
          f"{statistics.median(times[True]):.1f} s); per-episode numbers "
          + ("the same bit for bit" if same else "DIFFERENT"))  # fmt: skip
    return {"policies": len(names), "episodes": args.episodes, "seconds": times,
            "ratio": ratio, "bit_identical": same}


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    main()
