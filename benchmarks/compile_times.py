"""``python -m benchmarks.compile_times``: where the cold numba compile goes, function by function.

Run it with empty caches to see a first run's compile (the numbers are meaningless on a warm
cache, which loads instead of compiling)::

    NUMBA_CACHE_DIR=$(mktemp -d) NAVENV_CACHE_DIR=$(mktemp -d) python -m benchmarks.compile_times

It records numba's own ``numba:compile`` events (``numba.core.event``) while it runs what a
first ``python -m train`` runs (an env step of the batched core, a simulate call, the
generated step of the paper scenario) and prints each compiled function's own time (its
nested compiles excluded), its signature count and the total, with the process CPU time.
``--timeline`` adds each compile's span, in start order under its caller: when a caller's
typing reached which callee, and how long its own lowering took after the last one.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict

__all__ = ["main", "profile"]


def _first_run(what: str) -> None:
    import numpy as np

    import navenv
    from navenv.env_core import NCSCore

    if what in ("env", "all"):
        core = NCSCore(4, autoreset=False, action_mode="threshold")
        core.reset(seed=0)
        core.step(np.zeros((4, core.N)))
    if what in ("simulate", "all"):
        navenv.simulate(navenv.scenarios.paper(), navenv.triggers.Event(0.4), np.zeros(4), 0.01)
    if what == "warmup":
        from navenv._warmup import compile_all

        compile_all()


def _differing(sigs: list[list[str]]) -> dict[int, list[str]]:
    """Argument position -> its types, where a function's signatures differ."""
    if len(sigs) < 2:
        return {}
    return {k: sorted({s[k] for s in sigs}) for k in range(len(sigs[0]))
            if len({s[k] for s in sigs if k < len(s)}) > 1}  # fmt: skip


def _spans(buffer) -> tuple[dict, dict, dict, list[dict]]:
    """Numba's compile events (``(timestamp, event)`` pairs, a caller's span enclosing its
    callees') as each function's own time (its span less its children's), its compile count,
    its signatures, and every span in start order: function, depth, start and end in seconds
    from the first event."""
    own: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    sigs: dict[str, list] = defaultdict(list)
    spans: list[dict] = []
    stack: list[list] = []
    t0 = buffer[0][0] if buffer else 0.0
    for ts, ev in buffer:
        name = str(ev.data["dispatcher"].py_func.__qualname__)
        if ev.is_start:
            sigs[name].append([str(a) for a in ev.data.get("args", ())])
            spans.append({"function": name, "depth": len(stack), "start_s": ts - t0})
            stack.append([name, ts, 0.0, spans[-1]])
        else:
            nm, start, child, span = stack.pop()
            own[nm] += ts - start - child
            count[nm] += 1
            span["end_s"] = ts - t0
            if stack:
                stack[-1][2] += ts - start
    return own, count, sigs, spans


def profile(what: str = "env") -> dict:
    """Compile what ``what`` needs and return per-function own times (seconds) and the spans
    of the compiles (``_spans``)."""
    from numba.core import event

    cpu0, wall0 = time.process_time(), time.perf_counter()
    with event.install_recorder("numba:compile") as rec:
        _first_run(what)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    own, count, sigs, spans = _spans(rec.buffer)
    rows = sorted(({"function": k, "own_s": v, "signatures": count[k],
                   "differing_arguments": _differing(sigs[k])} for k, v in own.items()),
                  key=lambda r: -r["own_s"])  # fmt: skip
    return {"what": what, "wall_s": wall, "cpu_s": cpu, "compile_s": sum(own.values()),
            "functions": rows, "spans": spans}  # fmt: skip


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.compile_times",
                                 description=__doc__.split("\n\n")[0])  # fmt: skip
    ap.add_argument("--what", choices=("env", "simulate", "all", "warmup"), default="env",
                    help="what to run: the batched env step (env), simulate, both, or the "
                         "whole warm-up (env)")  # fmt: skip
    ap.add_argument("--top", type=int, default=25, help="rows printed (25)")
    ap.add_argument("--json", metavar="PATH", help="write every row as JSON")
    ap.add_argument("--timeline", type=float, nargs="?", const=0.3, metavar="S",
                    help="also print, in start order, each compile that took S seconds or more "
                         "(0.3), indented under its caller: what a caller's typing reached "
                         "when")  # fmt: skip
    args = ap.parse_args(argv)
    out = profile(args.what)
    print(f"{args.what}: {out['wall_s']:.1f} s wall, {out['cpu_s']:.1f} s CPU, of which numba "
          f"compile {out['compile_s']:.1f} s")  # fmt: skip
    print(f"{'own s':>8}  {'sigs':>4}  function")
    for r in out["functions"][: args.top]:
        print(f"{r['own_s']:8.2f}  {r['signatures']:4d}  {r['function']}")
        for k, types in r["differing_arguments"].items():
            print(f"{'':16}argument {k}: " + " | ".join(t[:70] for t in types))
    if args.timeline is not None:
        print(f"{'from s':>8}  {'to s':>7}  function")
        for sp in out["spans"]:
            if sp["end_s"] - sp["start_s"] >= args.timeline:
                print(f"{sp['start_s']:8.2f}  {sp['end_s']:7.2f}  {'  ' * sp['depth']}"
                      f"{sp['function']}")  # fmt: skip
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    from navenv import log_to_stderr

    log_to_stderr()  # the one-off compile notice, and the library's log lines
    sys.exit(0 if main() else 1)
