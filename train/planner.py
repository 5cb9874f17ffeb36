"""``python -m train.planner``: a full-information rollout planner, a lower bound on how much
better than the tuned analytic envelope any broadcast policy can do.

The planner is centralized and reads the whole state of every copy. At each decision instant it
tries every candidate joint action (per agent: *follow* the base trigger, *broadcast now*, with
``--hold`` also *hold*: no base broadcast of that agent until the next decision, see
:func:`hold_rows`, and with ``--broadcast-hold`` *broadcast now, then hold*) on a copy of
the whole state (integrator state, held values, the trigger's internal variables), follows the
base trigger from there **to the episode's end**, and takes the candidate with the lowest
``error + lam * rate`` over the episode (the time mean of ``max_i ||y_i^s - y_i^id||`` and the
broadcasts per agent per second). Following the base everywhere is always a candidate, and the
system is deterministic, so the rollout is never worse than its base on that cost (the classic
cost-improvement property of rollout; ``tests/test_planner.py``). The base for each ``lam`` is
the tuned front's native point with the lowest training ``error + lam * rate``.

All candidates of all episodes run as one batch of copies on the batched core. It is restricted
to the ideal channel: under a random channel a copied state would carry the future channel
draws, and the planner would be clairvoyant.

It is a reference point, not a deployable policy: it needs every agent's state and a model of
the whole network, and it looks ahead to the horizon. Its improvement over the envelope at its
rate is a lower bound on the headroom a policy could have.

``lam`` relates to the env's reward weights: the return is
``-(comm_cost * (rate * horizon - 1) + error_weight * horizon / decision_period * error)``, so
``lam = comm_cost * decision_period / error_weight`` ranks episodes as the return does (0.025 at
the defaults).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
import warnings

import numpy as np

from agents.base import NativeBase, Policy
from navenv.errors import InvalidArgumentError
from navenv.simulator import BatchState, Counters, advance
from train.evaluate import EVAL_SEED, add_env_arguments, env_kwargs_from_args, evaluate
from train.families import FAMILIES
from train.files import atomic_write_text, json_default
from train.front import default_front_path, env_key, front_digest, load_front

__all__ = ["RolloutPlanner", "base_for", "candidates", "hold_rows", "lam_for_rate", "main",
           "planner_name"]

#: What a candidate does with one agent for one decision period.
FOLLOW, BROADCAST, HOLD, BROADCAST_HOLD = 0, 1, 2, 3
#: The threshold level a held agent's gap-threshold rule gets for one decision period (it
#: cannot fire), and the dynamic rule's offset ``c0`` (its static term out of reach).
_HOLD_LEVEL = 1e12
_HOLD_C0 = 1e6


def hold_rows(trigger) -> tuple[tuple[int, float], ...]:
    """What a hold writes into one agent's parameter rows for one decision period, as (row
    within the agent's block, value) pairs; the rows are restored afterwards.

    A gap-threshold rule gets its level (the first parameter) out of reach. The dynamic rule
    (``navenv.triggers.Dynamic``: fires when ``theta (d ||e||^2 - sigma q / 4 - d c0^2) >= eta``,
    ``eta' = -beta eta + delta S``) gets ``c0`` out of reach *and* ``delta = 0``: with the
    forcing off, ``c0`` does not enter ``eta``, which decays freely over the hold (a mute
    cannot leave ``eta`` as it would have been: its forcing is the gap the mute lets grow).
    Raising ``c0`` alone would feed ``d c0^2`` into ``eta``, and ``theta = 0`` alone would
    still fire once ``eta`` reached 0."""
    from navenv.triggers import Dynamic

    if trigger.kind == Dynamic.kind:
        return ((Dynamic.PARAMS.index("c0"), _HOLD_C0), (Dynamic.PARAMS.index("delta"), 0.0))
    if trigger.gap_threshold:
        return ((0, _HOLD_LEVEL),)
    raise InvalidArgumentError(
        f"hold: needs a gap-threshold or the dynamic base trigger (a hold puts its threshold "
        f"out of reach for one period), got {trigger!r}"
    )


def candidates(N: int, hold: bool = False, max_changed: int | None = None,
               broadcast_hold: bool = False) -> np.ndarray:
    """Joint actions (C, N): every combination of follow / broadcast (/ hold) (/ broadcast then
    hold) per agent with at most ``max_changed`` agents off the base; row 0 is *follow* for
    every agent."""
    choices = (FOLLOW, BROADCAST) + ((HOLD,) if hold else ()) + (
        (BROADCAST_HOLD,) if broadcast_hold else ())
    rows = [c for c in itertools.product(choices, repeat=N)
            if max_changed is None or sum(v != FOLLOW for v in c) <= max_changed]  # fmt: skip
    return np.array(rows, dtype=np.int64)


class RolloutPlanner(NativeBase, Policy):
    """The rollout planner over the base trigger ``base`` (a native ``navenv.triggers``
    trigger) with cost ``error + lam * rate`` (see the module docstring). Bound to a core that
    runs ``base`` natively (``native_env_kwargs``), as ``train.evaluate`` does."""

    family = "planner"
    params = ()
    modes = ("native",)
    preferred_mode = "native"
    #: Reads the core's whole integrator state (not only ``state()``).
    privileged = True

    def __init__(self, base, lam: float, *, hold: bool = False, max_changed: int | None = None,
                 broadcast_hold: bool = False, threads: int = 2, name: str | None = None) -> None:
        from navenv.triggers import make_trigger

        self.base = make_trigger(base)
        self._hold_rows = hold_rows(self.base) if hold or broadcast_hold else ()
        self.lam = float(lam)
        self.hold = bool(hold)
        self.broadcast_hold = bool(broadcast_hold)
        self.max_changed = max_changed
        self.threads = int(threads)
        self.name = name or planner_name(self.lam, hold, broadcast_hold)
        self._held = None
        self.decisions = 0

    def bind(self, env):
        """Bind to ``env`` (ideal channel only) and build the candidates; returns ``self``."""
        super().bind(env)
        core = self._core
        if core.cfg.channel is not None:
            raise InvalidArgumentError(
                "planner: restricted to the ideal channel (a copied state would carry the "
                "channel's future draws)"
            )
        self.cands = candidates(core.N, self.hold, self.max_changed, self.broadcast_hold)
        trig_rows = core._trig_rows
        self._rows_per_agent = trig_rows // core.N
        return self

    def reset(self, seed=None) -> None:
        """Start a new episode batch (no held threshold to restore)."""
        self._held = None

    def _act(self, obs, state):
        idx, cost = self.candidate_costs()
        return self.decide(idx, cost)

    def candidate_costs(self) -> tuple[np.ndarray, np.ndarray]:
        """The live copies ``idx`` of the bound core and, for each, the cost ``error + lam *
        rate`` over the episode of every candidate (len(idx), C): the candidate for one decision
        period, then the base to the horizon (``inf`` where the rollout diverged)."""
        core = self._core
        st = core.state
        self._restore_held(st)
        cfg = core.cfg
        N = core.N
        C = len(self.cands)
        nsub = cfg.substeps_per_decision
        steps_left = cfg.max_cycles - core._step_count  # (B,)
        live = ~(core._diverged | core._truncated)
        idx = np.flatnonzero(live)
        if not idx.size:
            return idx, np.zeros((0, C))
        # Episodes are in step: all live copies have the same number of steps left.
        left = int(steps_left[live].max())
        tiled = _tile(st, idx, C)
        cand = np.tile(self.cands, (len(idx), 1))  # (len(idx) C, N), episode-major
        force = np.ascontiguousarray(_broadcasts(cand).T)
        saved = self._apply_hold(tiled, _holds(cand))
        c1 = Counters.zeros(N, tiled.B)
        advance(core.network, tiled, nsub, cfg.substep, self.base, force=force, counters=c1,
                xmax=cfg.divergence_bound, threads=self.threads)  # fmt: skip
        if saved is not None:
            tiled.Q[saved[0]] = saved[1]
        c2 = Counters.zeros(N, tiled.B)
        if left > 1:
            advance(core.network, tiled, (left - 1) * nsub, cfg.substep, self.base,
                    counters=c2, xmax=cfg.divergence_bound, threads=self.threads)  # fmt: skip
        T = cfg.horizon
        err = (c1.acc[0] + c2.acc[0]) / T
        rate = (c1.bcount.sum(axis=0) + c2.bcount.sum(axis=0)) / (N * T)
        cost = err + self.lam * rate
        return idx, np.where(tiled.status == 0, cost, np.inf).reshape(len(idx), C)

    def decide(self, idx: np.ndarray, cost: np.ndarray) -> np.ndarray:
        """The broadcast actions (B, N) of the lowest-cost candidates ``cost`` of the copies
        ``idx`` (:meth:`candidate_costs`); a chosen hold takes effect for one period."""
        core = self._core
        actions = np.zeros((core.B, core.N), dtype=np.int64)
        if not idx.size:
            return actions
        best = np.argmin(cost, axis=1)  # ties: the lowest index, following the base first
        chosen = self.cands[best]  # (len(idx), N)
        actions[idx] = _broadcasts(chosen).astype(np.int64)
        self._hold_now(core.state, idx, _holds(chosen))
        self.decisions += len(idx)
        return actions

    # -- hold: the agent's threshold is out of reach for one decision period -----------------
    def _apply_hold(self, state: BatchState, held: np.ndarray):
        """Write :func:`hold_rows` into the rows of held agents (copies x agents); returns what
        to restore."""
        if not held.any():
            return None
        k = self._rows_per_agent
        b_idx, i_idx = np.nonzero(held)
        offs = np.array([o for o, _ in self._hold_rows])
        vals = np.array([v for _, v in self._hold_rows])
        rows = (i_idx[:, None] * k + offs).ravel()  # the base's rows come first in Q
        cols = np.repeat(b_idx, len(offs))
        saved = (rows, cols), state.Q[rows, cols].copy()
        state.Q[rows, cols] = np.tile(vals, len(b_idx))
        return saved

    def _hold_now(self, st: BatchState, idx: np.ndarray, held: np.ndarray) -> None:
        full = np.zeros((st.B, held.shape[1]), dtype=bool)
        full[idx] = held
        saved = self._apply_hold(st, full)
        self._held = saved

    def _restore_held(self, st: BatchState) -> None:
        if self._held is not None:
            (rows, cols), vals = self._held
            st.Q[rows, cols] = vals
            self._held = None


def _broadcasts(cand: np.ndarray) -> np.ndarray:
    """Where a candidate broadcasts at the decision instant."""
    return (cand == BROADCAST) | (cand == BROADCAST_HOLD)


def _holds(cand: np.ndarray) -> np.ndarray:
    """Where a candidate holds the base for the period (after its broadcast, if any)."""
    return (cand == HOLD) | (cand == BROADCAST_HOLD)


def planner_name(lam: float, hold: bool = False, broadcast_hold: bool = False) -> str:
    """The planner's policy name at price ``lam`` with its extra candidates."""
    return f"planner:{lam:.4g}" + ("+hold" if hold else "") + (
        "+bhold" if broadcast_hold else "")


def _tile(st: BatchState, idx: np.ndarray, C: int) -> BatchState:
    """Copies ``idx`` of ``st``, each repeated C times (episode-major), as a new state."""
    rep = np.repeat(idx, C)
    return BatchState(
        np.ascontiguousarray(st.X[:, rep]), np.ascontiguousarray(st.H[:, rep]),
        np.ascontiguousarray(st.Q[:, rep]), st.kstep[rep].copy(), st.status[rep].copy(),
        st.trig_rows, st.terms,
    )


# -- bases and prices --------------------------------------------------------------------------
def base_for(data: dict, lam: float) -> dict:
    """The tuned front's native point with the lowest training ``error + lam * rate``."""
    pts = [e for e in data["curves"]["tuned"] if e["policy"].endswith("@native")]
    if not pts:
        raise InvalidArgumentError("planner: the front file has no native point to roll out")
    return min(pts, key=lambda e: e["train"]["error"] + lam * e["train"]["rate"])


def lam_for_rate(data: dict, rate: float) -> float:
    """The price at which the tuned front (training numbers) is tangent near ``rate``: minus
    the slope of error against rate over [rate / 1.25, rate * 1.25]."""
    pts = sorted((e["train"]["rate"], e["train"]["error"]) for e in data["curves"]["tuned"])
    r = np.array([p[0] for p in pts])
    e = np.array([p[1] for p in pts])
    lo, hi = rate / 1.25, rate * 1.25
    e_lo = float(np.interp(math.log(lo), np.log(r), e))
    e_hi = float(np.interp(math.log(hi), np.log(r), e))
    return max((e_lo - e_hi) / (hi - lo), 1e-6)


def _trigger_of(entry: dict):
    fam = FAMILIES[entry["space"].split("/")[0]]
    return fam.trigger(np.asarray(entry["params"]))


def run(env_kwargs: dict, data: dict, lams, *, episodes: int = 50, seed: int = EVAL_SEED,
        hold: bool = False, max_changed=None, broadcast_hold: bool = False, threads: int = 2,
        progress=None) -> dict:
    """The planner at each price of ``lams`` and the tuned envelope, evaluated on the same
    episodes; per price: the planner's metrics, its base's, and the paired difference to the
    envelope at the planner's rate."""
    from train.tune import front_results

    planners, bases = [], []
    for lam in lams:
        b = base_for(data, lam)
        bases.append(b["policy"])
        planners.append(RolloutPlanner(_trigger_of(b), lam, hold=hold, max_changed=max_changed,
                                       broadcast_hold=broadcast_hold, threads=threads))
    t0 = time.perf_counter()
    res, env = front_results(data, episodes, seed, extra=list(dict.fromkeys(bases)),
                             threads=threads, env_kwargs=env_kwargs)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pres = {}
        for p in planners:
            t1 = time.perf_counter()
            pres.update(evaluate([p], episodes, seed, threads=1, **env_kwargs))
            if progress:
                r = pres[p.name]
                progress(f"{p.name}: rate {r['broadcast_rate']:.4g}, error "
                         f"{r['nav_ideal_error_mean']:.5g} ({time.perf_counter() - t1:.0f} s)")
    rows = []
    for lam, p, bname in zip(lams, planners, bases, strict=True):
        r, rb = pres[p.name], res[bname]
        d = env.paired_difference(r)
        rows.append({
            "lam": lam, "planner": p.name, "base": bname, "candidates": len(p.cands),
            "rate": r["broadcast_rate"], "error": r["nav_ideal_error_mean"],
            "return": r["return_mean"], "base_rate": rb["broadcast_rate"],
            "base_error": rb["nav_ideal_error_mean"], "base_return": rb["return_mean"],
            "cost": float(np.mean(_cost(r, lam))), "base_cost": float(np.mean(_cost(rb, lam))),
            "envelope_difference": d,
            "per_episode": {"nav_ideal_error_mean": r["per_episode"]["nav_ideal_error_mean"],
                            "broadcast_rate": r["per_episode"]["broadcast_rate"]},
        })  # fmt: skip
    return {"episodes": episodes, "seed": seed, "hold": hold,
            "broadcast_hold": broadcast_hold, "rows": rows,
            "seconds": time.perf_counter() - t0}  # fmt: skip


def _cost(r: dict, lam: float) -> np.ndarray:
    pe = r["per_episode"]
    return np.asarray(pe["nav_ideal_error_mean"]) + lam * np.asarray(pe["broadcast_rate"])


def format_rows(out: dict) -> str:
    lines = [f"{'planner':<22}{'base':<52}{'rate':>7}{'error':>9}{'vs envelope':>22}"]
    for row in out["rows"]:
        d = row["envelope_difference"]
        rel = "-" if d.get("mean") is None else (
            f"{100 * d['relative']:+.1f}% [{100 * d['ci95'][0] / d['envelope_error']:+.1f}, "
            f"{100 * d['ci95'][1] / d['envelope_error']:+.1f}]")
        lines.append(f"{row['planner']:<22}{row['base'][:50]:<52}{row['rate']:7.3f}"
                     f"{row['error']:9.5f}{rel:>22}")  # fmt: skip
    return "\n".join(lines)


def main(argv=None) -> dict:
    """Run the planner at the prices of the CLI arguments, print and write the rows."""
    ap = argparse.ArgumentParser(prog="python -m train.planner", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add_env_arguments(ap)
    ap.add_argument("--front", help="front file (default train/fronts/<scenario>.json)")
    ap.add_argument("--rates", type=float, nargs="+", default=[0.8, 1.2, 2.0, 5.0],
                    help="prices are chosen where the front is tangent at these rates")
    ap.add_argument("--lams", type=float, nargs="+", help="prices (instead of --rates)")
    ap.add_argument("--episodes", type=int, default=50, help=f"held-out episodes from {EVAL_SEED}")
    ap.add_argument("--hold", action="store_true", help="add the hold candidate per agent")
    ap.add_argument("--broadcast-hold", action="store_true",
                    help="add the candidate 'broadcast now, then hold' per agent")
    ap.add_argument("--max-changed", type=int, help="at most this many agents off the base")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", metavar="PATH", help="write the rows as JSON")
    ap.add_argument("--write", nargs="?", const="", metavar="PATH",
                    help="write the planner's front file read by the main job (default "
                    "train/fronts/<scenario>_planner.json)")
    args = ap.parse_args(argv)
    env_kwargs = env_kwargs_from_args(args)
    if env_kwargs.get("channel"):
        ap.error("--channel: the planner runs on the ideal channel only")
    data = load_front(args.front or default_front_path(env_kwargs), env_kwargs)
    lams = args.lams or [lam_for_rate(data, r) for r in args.rates]
    out = run(env_kwargs, data, lams, episodes=args.episodes, hold=args.hold,
              max_changed=args.max_changed, broadcast_hold=args.broadcast_hold,
              threads=args.threads,
              progress=lambda m: print(m, file=sys.stderr, flush=True))  # fmt: skip
    print(format_rows(out))
    print(f"{len(lams)} prices x {args.episodes} episodes in {out['seconds']:.0f} s")
    out["key"] = env_key(env_kwargs)
    out["front_sha256"] = front_digest(data)
    out["command"] = "python -m train.planner " + " ".join(argv if argv is not None else
                                                           sys.argv[1:])  # fmt: skip
    text = json.dumps(out, indent=1, default=json_default)
    if args.json:
        atomic_write_text(args.json, text)
    if args.write is not None:
        path = args.write or str(default_front_path(env_kwargs)).replace(".json", "_planner.json")
        atomic_write_text(path, text)
    return out


if __name__ == "__main__":
    from navenv._warmup import command

    command(("batch",))  # the compile notice and a cold cache's compile side by side
    main()
