"""The rows of the benchmark table (issue 3). Each ``row_*`` returns a :class:`RowResult`.

Every comparison is made in the same process, in the same run, with interleaved repeats, and
keeps the best time of each side (:func:`benchmarks._util.best_of`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import pickle
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmarks._util import Entry, best_of, calibrate, timed

__all__ = ["ROWS", "RowResult", "Settings"]

ROOT = Path(__file__).resolve().parent.parent
TESTS = ROOT / "tests"


@dataclass(frozen=True)
class Settings:
    """How long to measure: ``quick`` is the ~30 s version the smoke test runs."""

    quick: bool = False

    @property
    def repeats(self) -> int:
        return 2 if self.quick else 5

    @property
    def target_s(self) -> float:
        """Seconds of work per repeat for throughput figures."""
        return 0.05 if self.quick else 0.4


@dataclass
class RowResult:
    entries: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    data: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------
# 1. env steps/s through the PettingZoo API
# ------------------------------------------------------------------------------------------


def _env_case(env, pool: list, count: int):
    """A case for :func:`best_of`: ``count`` steps with actions from ``pool``, resets included."""

    def run(n: int = count) -> float:
        L = len(pool)

        def go():
            for k in range(n):
                if not env.agents:
                    env.reset()
                env.step(pool[k % L])

        return timed(go)

    return run


def _action_pool(env, kind: str, rng: np.random.Generator, size: int = 512) -> list:
    agents = list(env.possible_agents)
    if kind == "box":
        return [{a: rng.uniform(-1, 1, (1,)).astype(np.float32) for a in agents}
                for _ in range(size)]  # fmt: skip
    high = {a: int(env.action_space(a).n) for a in agents}
    return [{a: int(rng.integers(high[a])) for a in agents} for _ in range(size)]


def row_env_api(s: Settings) -> RowResult:
    from mpe2 import simple_spread_v3

    import navenv
    from benchmarks.bare import BareParallelEnv

    rng = np.random.default_rng(0)
    envs = {
        "ncs threshold": (navenv.ncs_v0.parallel_env(action_mode="threshold"), "box"),
        "ncs broadcast": (navenv.ncs_v0.parallel_env(action_mode="broadcast"), "discrete"),
        "mpe2 simple_spread_v3 N=3": (simple_spread_v3.parallel_env(N=3), "discrete"),
    }
    envs["bare (threshold spaces)"] = (BareParallelEnv.like(envs["ncs threshold"][0]), "box")
    envs["bare (broadcast spaces)"] = (BareParallelEnv.like(envs["ncs broadcast"][0]), "discrete")
    cases = {}
    for name, (env, kind) in envs.items():
        env.reset(seed=0)
        pool = _action_pool(env, kind, rng)
        probe = _env_case(env, pool, 0)
        count = calibrate(lambda n, probe=probe: probe(n), s.target_s)
        cases[name] = _env_case(env, pool, count)
        cases[name].count = count
    # The physics alone: one integrator call per decision period, no env around it.
    probe = _kernel_case(envs["ncs broadcast"][0], 0)
    count = calibrate(lambda n: probe(n), s.target_s)
    cases["kernel"] = _kernel_case(envs["ncs broadcast"][0], count)
    cases["kernel"].count = count
    best = best_of(cases, s.repeats)
    rate = {name: cases[name].count / best[name] for name in cases}
    res = RowResult()
    for mode in ("threshold", "broadcast"):
        ours = rate[f"ncs {mode}"]
        bare = rate[f"bare ({mode} spaces)"]
        # An env that added nothing to the bare env's dict work but the integrator call.
        ceiling = (1 / bare) / (1 / bare + 1 / rate["kernel"])
        res.entries.append(Entry(
            "env_api", f"ncs_v0 {mode} (paper, N=4) vs MPE2", ours=ours, unit="steps/s",
            peer="MPE2 simple_spread_v3 N=3", peer_value=rate["mpe2 simple_spread_v3 N=3"],
            target=">= 5x", target_ratio=5.0, ratio_label="ours/peer",
        ))  # fmt: skip
        res.entries.append(Entry(
            "env_api", f"ncs_v0 {mode} (paper, N=4) vs bare env", ours=ours, unit="steps/s",
            peer=f"bare ParallelEnv ({mode} spaces, obs = zeros)",
            peer_value=bare, target=">= 0.5x", target_ratio=0.5,
            ratio_label="ours/peer", ceiling=ceiling,
            note=f"ceiling {ceiling:.2f}x: bare step + the integrator call alone "
                 f"({1e6 / rate['kernel']:.3g} us per decision period)",
        ))  # fmt: skip
    res.data = {"steps_per_s": rate, "steps_per_repeat": {k: c.count for k, c in cases.items()}}
    res.notes.append(
        "One step = one ParallelEnv.step of every agent; actions are pre-drawn valid random "
        "actions (threshold: uniform in [-1, 1]; broadcast: 0/1 with p = 1/2), resets at the "
        "end of each episode are inside the timed loop (ncs_v0: 200 steps, MPE2: 25). "
        "The bare rows' ceiling is the ratio an env would reach that did the bare env's dict "
        "work plus only the integrator call for one decision period (navenv.simulator.advance, "
        "50 substeps of the paper scenario, Never, one copy, timed in the same rounds): the "
        "0.5x target is out of reach when the ceiling is below it."
    )
    return res


def _kernel_case(env, count: int):
    """A case for :func:`best_of`: ``count`` integrator calls of one decision period each on a
    copy of ``env``'s state, without the env (the physics an env step cannot avoid)."""
    import copy

    from navenv.simulator import advance
    from navenv.triggers import Never

    core = env.core
    net, cfg = core.network, core.cfg
    start = copy.deepcopy(core.state)
    trigger = Never()

    def run(n: int = count) -> float:
        state = copy.deepcopy(start)  # every repeat from the same state (untimed)

        def go():
            for _ in range(n):
                advance(net, state, cfg.substeps_per_decision, cfg.substep, trigger)

        return timed(go)

    return run


# ------------------------------------------------------------------------------------------
# 2. batched core vs a bare RK4 kernel
# ------------------------------------------------------------------------------------------


def row_core(s: Settings) -> RowResult:
    from benchmarks.bare import bare_rk4, bare_rk4_parallel
    from navenv import _kernel as K
    from navenv import triggers as T
    from navenv.scenarios import paper
    from navenv.simulator import advance, initial_state, set_trigger

    net = paper()
    N, dt, B = net.N, 1e-3, 1024
    nsub = 50 if s.quick else 500
    rng = np.random.default_rng(0)
    x0 = rng.uniform(-5, 5, (B, N, net.n))
    unc = np.stack([net.sample_uncertainty(np.random.default_rng(b)) for b in range(B)])
    force = np.ones((N, B), dtype=np.bool_)

    def fresh(trigger):
        st = initial_state(net, x0, unc, trigger.params(N).size)
        set_trigger(st, trigger, N)
        advance(net, st, 0, dt, trigger, force=force)  # the t = 0 broadcasts, untimed
        return st

    def core_case(trigger, threads, n=nsub):
        def run():
            st = fresh(trigger)
            return timed(lambda: advance(net, st, n, dt, trigger, threads=threads))

        return run

    st0 = fresh(T.Never())
    S = st0.X.shape[0]
    o_cv = int(K.held_offsets(N, net.m, net.local_size)[3])
    c = np.ascontiguousarray(st0.H[o_cv : o_cv + S])
    rows, cols, vals = net.packed.net[0:3]

    def bare_case(threads, n=nsub):
        def run():
            X = st0.X.copy()
            if threads == 1:
                return timed(lambda: bare_rk4(n, dt, X, c, rows, cols, vals))
            return timed(lambda: bare_rk4_parallel(threads, n, dt, X, c, rows, cols, vals))

        return run

    triggers = {"Never": T.Never(), "Event(0.4)": T.Event(0.4)}
    cases = {}
    for threads in (1, 2):
        for tname, trig in triggers.items():
            cases[f"core {tname} threads={threads}"] = core_case(trig, threads)
        cases[f"bare threads={threads}"] = bare_case(threads)
    # Warm up: compile (or load from the cache) every kernel before anything is timed. The
    # network's batched step is compiled at once here (a long run would compile it by itself).
    from navenv import _codegen

    t0 = time.perf_counter()
    generated = _codegen.step_function(net, force=True, batched=True) is not None
    step_s = time.perf_counter() - t0
    for threads in (1, 2):
        core_case(T.Event(0.4), threads, 1)()
        bare_case(threads, 1)()
    warm = time.perf_counter() - t0
    best = best_of(cases, s.repeats)
    work = B * N * nsub
    rate = {k: work / v for k, v in best.items()}
    res = RowResult()
    for threads in (1, 2):
        bare = rate[f"bare threads={threads}"]
        for tname in triggers:
            res.entries.append(Entry(
                "core", f"B={B}, paper (N=4, scalar), {tname}, threads={threads}",
                ours=rate[f"core {tname} threads={threads}"], unit="agent-substeps/s",
                peer=f"bare RK4 kernel (M nonzeros), threads={threads}", peer_value=bare,
                target=">= 2e7 agent-substeps/s (fraction of bare: reported)",
                target_value=2e7, ratio_label="fraction of bare",
            ))  # fmt: skip
    res.data = {"agent_substeps_per_s": rate, "B": B, "N": N, "substeps": nsub,
                "state_rows": S, "M_nonzeros": len(rows), "warmup_s": warm,
                "generated_step": generated, "generated_step_s": step_s}  # fmt: skip
    how = f"built or loaded in {step_s:.1f} s" if generated else "not available: generic kernel"
    res.notes.append(
        f"{nsub} substeps of dt = 1e-3 from t = 0 (x0 uniform in [-5, 5], quadratic "
        f"uncertainty), B = {B} copies of {S} state rows; the bare kernel applies the "
        f"{len(rows)} nonzeros of the packed M plus a constant, with the same RK4 and loops, "
        "and none of the neighbour sums, uncertainty, trigger, divergence check or error "
        "accounting; with threads > 1 each thread integrates its own contiguous block of "
        "copies (bit-identical to the serial kernel). The ratio column is the fraction of the "
        "bare kernel reached. The RK4 step is the network's generated batched step "
        f"(navenv._codegen, bit-identical to the generic kernel; {how})."
    )
    return res


# ------------------------------------------------------------------------------------------
# 3. scale: N = 100 .. 10,000 on sparse graphs
# ------------------------------------------------------------------------------------------


def _cache_dir() -> Path:
    base = os.environ.get("NAVENV_BENCH_CACHE")
    if base:
        return Path(base)
    return Path(tempfile.gettempdir()) / "navenv-benchmarks-cache"


#: The navenv modules a built network depends on (its pickle is rebuilt when one changes).
_NETWORK_SOURCES = ("algorithms.py", "dynamics.py", "graph.py", "model.py", "network.py",
                    "scenarios.py", "uncertainty.py", "_kernel.py", "_checks.py", "errors.py")


def _source_key() -> str:
    import navenv

    h = hashlib.sha256()
    folder = Path(navenv.__file__).parent
    for path in (folder / name for name in _NETWORK_SOURCES):
        h.update(path.name.encode())
        if path.exists():
            h.update(path.read_bytes())
    h.update(np.__version__.encode())
    return h.hexdigest()[:16]


def _network(graph: str, N: int) -> tuple:
    """The consensus network (built once per navenv source version, then loaded from a
    pickle: building a 10,000-agent network takes far longer than measuring it). Returns
    ``(network, build_seconds, cached)``; ``build_seconds`` is that of the build that made it.
    """
    import navenv

    path = _cache_dir() / f"{_source_key()}-{graph}-{N}.pkl"
    with contextlib.suppress(Exception):
        with path.open("rb") as fh:
            net, build_s = pickle.load(fh)
        return net, build_s, True
    t0 = time.perf_counter()
    spec = navenv.graph.grid(25, 40) if (graph == "grid" and N == 1000) else graph
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a random geometric graph may be disconnected
        net = navenv.scenarios.consensus(N, spec, seed=0)
        _ = net.packed
    build_s = time.perf_counter() - t0
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        for stale in path.parent.glob(f"*-{graph}-{N}.pkl"):  # built by older sources
            if stale != path:
                stale.unlink(missing_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        with tmp.open("wb") as fh:
            pickle.dump((net, build_s), fh, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    return net, build_s, False


def _scale_run(net, trigger, nsub: int, budget_s: float) -> dict:
    """Advance one copy from t = 0 in growing chunks until ``nsub`` substeps or the budget
    (a chunk never runs past the budget at the pace of the last one)."""
    from navenv.simulator import Counters, advance, initial_state, set_trigger

    N, dt = net.N, 1e-3
    rng = np.random.default_rng(1)
    x0 = rng.uniform(-5, 5, (1, N, net.n))
    st = initial_state(net, x0, net.sample_uncertainty(rng)[None], trigger.params(N).size)
    set_trigger(st, trigger, N)
    advance(net, st, 0, dt, trigger, force=np.ones((N, 1), dtype=np.bool_))
    counters = Counters.zeros(N, 1)
    done, chunk, elapsed, pace = 0, 1, 0.0, 0.0
    while done < nsub and elapsed < budget_s:
        k = min(chunk, nsub - done)
        if pace > 0:  # the last chunk's pace: events make later substeps far dearer
            k = max(1, min(k, int((budget_s - elapsed) / pace)))
        dt_chunk = timed(lambda k=k: advance(net, st, k, dt, trigger, counters=counters))
        elapsed += dt_chunk
        done += k
        pace = dt_chunk / k
        # Substeps dearer than 0.2 ms go one at a time (the call overhead is then negligible)
        # so that the onset of events cannot overrun the budget by a whole chunk.
        chunk = 1 if pace > 2e-4 else chunk * 2
    return {"substeps": done, "seconds": elapsed, "broadcasts": int(counters.bcount.sum()),
            "ns_per_agent_substep": elapsed / (N * done) * 1e9}  # fmt: skip


def row_scale(s: Settings, out_dir: Path | None = None) -> RowResult:
    from navenv import triggers as T

    sizes = (100, 1000, 10000)
    graphs = ("ring", "grid", "random_geometric")
    nsub = 200
    budget = 0.4 if s.quick else 2.0
    table = []
    for graph in graphs:
        for N in sizes:
            net, build_s, cached = _network(graph, N)
            runs = {}
            for tname, trig in (("Event(0.2)", T.Event(0.2)), ("Never", T.Never())):
                best = None
                steps = nsub if (tname != "Never" or not s.quick) else 50
                for _ in range(1 if s.quick else 3):
                    r = _scale_run(net, trig, steps, budget)
                    if best is None or r["ns_per_agent_substep"] < best["ns_per_agent_substep"]:
                        best = r
                    if r["seconds"] > 0.5 * budget:
                        break  # a long run is its own repeat
                runs[tname] = best
            E = int(net.graph.num_links)
            ev, nv = runs["Event(0.2)"], runs["Never"]
            # What the events add, per broadcast: the Event run minus the Never run's pace.
            extra = ev["seconds"] - nv["seconds"] / nv["substeps"] * ev["substeps"]
            table.append({
                "graph": graph, "N": N, "links": E, "build_s": build_s, "build_cached": cached,
                "event": runs["Event(0.2)"], "never": runs["Never"],
                "event_ns_per_agent_plus_link_substep":
                    runs["Event(0.2)"]["seconds"] / ((N + E) * runs["Event(0.2)"]["substeps"])
                    * 1e9,
                "event_extra_us_per_broadcast":
                    extra / ev["broadcasts"] * 1e6 if ev["broadcasts"] else None,
                # The same in units of a whole Never substep of this network: exact event
                # semantics on one step size cannot go below one whole-copy step per instant.
                "broadcast_in_substeps":
                    extra / ev["broadcasts"] / (nv["seconds"] / nv["substeps"])
                    if ev["broadcasts"] else None,
            })  # fmt: skip
    res = RowResult()
    for graph in graphs:
        rows = [r for r in table if r["graph"] == graph]
        for key, tname in (("event", "Event(0.2)"), ("never", "Never")):
            cost = [r[key]["ns_per_agent_substep"] for r in rows]
            spread = max(cost) / min(cost)
            res.entries.append(Entry(
                "scale", f"{graph}, {tname}: cost/agent-substep at N=10^4 vs N=100",
                ours=cost[-1], unit="ns/agent-substep", peer="same graph at N=100",
                peer_value=cost[0], higher_is_better=False,
                target="roughly constant: max/min over N <= 2", note=f"max/min = {spread:.3g}",
                ratio_label="N=100 cost / N=10^4 cost", spread=spread,
            ))  # fmt: skip
            res.entries[-1]["passed"] = bool(spread <= 2.0)
    res.data = {"table": table, "substeps_max": nsub, "budget_s": budget}
    res.notes.append(
        f"One copy (B = 1), consensus of scalar agents, x0 uniform in [-5, 5], from t = 0 for "
        f"{nsub} substeps of 1e-3 or until {budget} s of measured time (chunks 1, 2, 4, ..., "
        "one at a time once a substep costs over 0.2 ms; the substeps actually run are in the "
        "scale table; Never runs 50 in --quick). "
        "'extra us per broadcast' is the Event run's time minus the Never run's pace, divided "
        "by the broadcasts: what locating and applying one broadcast costs; 'in substeps' is "
        "that cost over the Never run's cost of a whole substep. Each located instant steps the "
        "whole copy once (every agent's RK4 step is split there: the plant's input jumps at a "
        "broadcast), so a broadcast costs at least about one substep and the cost per "
        "agent-substep grows with the broadcasts per substep, i.e. with N at a fixed "
        "per-agent rate. "
        "grid at N = 1000 is 25 x 40. "
        "Networks are built once per navenv source version and then loaded from a pickle "
        f"cache ({_cache_dir()}); build_s is the time of that build."
    )
    if out_dir is not None:
        res.data["plot"] = _scale_plot(table, out_dir)
    return res


def _scale_plot(table: list, out_dir: Path) -> str | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception:  # no matplotlib: no plot, the table still has the data
        return None
    from benchmarks._util import atomic_write_bytes

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 4.2))
    styles = {"ring": ("o", "C0"), "grid": ("s", "C1"), "random_geometric": ("^", "C2")}
    for graph, (marker, color) in styles.items():
        rows = [r for r in table if r["graph"] == graph]
        Ns = [r["N"] for r in rows]
        ax.plot(Ns, [r["event"]["ns_per_agent_substep"] for r in rows], "-" + marker,
                color=color, label=f"{graph}, Event(0.2)")  # fmt: skip
        ax.plot(Ns, [r["never"]["ns_per_agent_substep"] for r in rows], "--" + marker,
                color=color, alpha=0.6, label=f"{graph}, Never")  # fmt: skip
        per = [(r["N"], r["event_extra_us_per_broadcast"]) for r in rows
               if r["event_extra_us_per_broadcast"] and r["event_extra_us_per_broadcast"] > 0]
        if per:
            bx.plot(*zip(*per, strict=True), "-" + marker, color=color, label=graph)
    ax.set_ylabel("ns per agent-substep (B = 1)")
    ax.set_title("cost per agent-substep (flat = linear in N)")
    bx.set_ylabel("extra us per broadcast (Event - Never pace)")
    bx.set_title("cost of one broadcast (flat = local)")
    for a in (ax, bx):
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel("agents N")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = Path(out_dir) / "scale.png"
    atomic_write_bytes(path, buf.getvalue())
    return str(path)


# ------------------------------------------------------------------------------------------
# 4. the paper's 10 s experiment vs the reference integration
# ------------------------------------------------------------------------------------------


def _reference_module():
    if str(TESTS) not in sys.path:
        sys.path.insert(0, str(TESTS))
    import reference

    return reference


def row_reference(s: Settings) -> RowResult:
    import navenv
    from navenv import triggers as T

    R = _reference_module()
    t_final = 2.0 if s.quick else 10.0
    x0 = np.random.default_rng(2024).uniform(-5, 5, 4)  # tests/conftest.py's x0_paper
    A = R.line_graph(4)
    ref_kw = {"rtol": 1e-9, "atol": 1e-11, "max_step": 1e-3, "method": "RK45"}
    net = navenv.scenarios.paper("quadratic")
    out = {}

    def ours():
        def go():
            out["traj"] = navenv.simulate(net, T.Event(0.4), x0, t_final, 1e-3)

        return timed(go)

    def theirs():
        t_eval = np.arange(round(t_final / 1e-3) + 1) * 1e-3

        def go():
            out["ref"] = R.reference_simulate(A, x0, t_final=t_final,
                                              uncertainty=R.quadratic(A), trigger=("event", 0.4),
                                              t_eval=t_eval, **ref_kw)  # fmt: skip

        return timed(go)

    ours()  # warm-up (kernel from the cache, network's cached properties)
    best = {"ours": math.inf, "reference": math.inf}
    for _ in range(1 if s.quick else 2):
        best["reference"] = min(best["reference"], theirs())
        for _ in range(3):  # ours is short: a few repeats around each reference run
            best["ours"] = min(best["ours"], ours())
    traj, ref = out["traj"], out["ref"]
    nav = float(np.abs(traj.navigator.y[:, :, 0] - ref["navigator"]).max())
    real = float(np.abs(traj.real.y[:, :, 0] - ref["real"]).max())
    ideal = float(np.abs(traj.ideal.y[:, :, 0] - ref["ideal"]).max())
    ob, rb = traj.broadcasts, ref["broadcasts"]
    same_count = len(ob) == len(rb)
    dt_max = (float(np.abs(np.sort([t for t, _ in ob]) - np.sort([t for t, _ in rb])).max())
              if same_count else math.nan)  # fmt: skip
    res = RowResult()
    agreement = (f"max |nav diff| = {nav:.2e}, max |real diff| = {real:.2e}, max |ideal diff| "
                 f"= {ideal:.2e}, broadcasts {len(ob)} vs {len(rb)} "
                 f"({'equal' if same_count else 'DIFFERENT'}), max instant diff = {dt_max:.2e} s")
    res.entries.append(Entry(
        "reference", f"paper {t_final:g} s, Event(0.4), quadratic, dt=1e-3", ours=best["ours"],
        unit="s", peer="reference solve_ivp RK45 rtol 1e-9 atol 1e-11 max_step 1e-3",
        peer_value=best["reference"], higher_is_better=False, target=">= 500x faster",
        target_ratio=500.0, ratio_label="speed-up", note=agreement,
    ))  # fmt: skip
    res.data = {"t_final": t_final, "ours_s": best["ours"], "reference_s": best["reference"],
                "max_abs_diff_navigator": nav, "max_abs_diff_real": real,
                "max_abs_diff_ideal": ideal, "broadcasts_ours": len(ob),
                "broadcasts_reference": len(rb), "broadcast_count_equal": same_count,
                "max_broadcast_instant_diff_s": None if math.isnan(dt_max) else dt_max,
                "reference_segments": int(ref["n_segments"])}  # fmt: skip
    res.notes.append(
        "Same x0 (uniform in [-5, 5], seed 2024); ours is navenv.simulate (the whole call: "
        "checks, integration, Trajectory); the reference (tests/reference.py) uses solve_ivp "
        "with terminal events, restarted at each broadcast, and dense output on the same grid. "
        + ("Quick mode: 2 s horizon. " if s.quick else "")
        + "Agreement: " + agreement + "."
    )
    return res


# ------------------------------------------------------------------------------------------
# 5. compile time
# ------------------------------------------------------------------------------------------

_CHILD = r"""
import json, time
t0 = time.perf_counter(); c0 = time.process_time()
import numpy as np
import navenv
from navenv import triggers as T
t1 = time.perf_counter(); c1 = time.process_time()
net = navenv.scenarios.paper()
x0 = np.array([1.0, -2.0, 3.0, -4.0])
navenv.simulate(net, T.Event(0.4), x0, 0.01)
t2 = time.perf_counter(); c2 = time.process_time()
navenv.simulate(net, T.Event(0.4), x0, 0.01)
t3 = time.perf_counter()
print("RESULT " + json.dumps({"import_s": t1 - t0, "first_call_s": t2 - t1,
      "first_call_cpu_s": c2 - c1, "second_call_s": t3 - t2, "import_cpu_s": c1 - c0}))
"""


def _child(env: dict, timeout: float) -> dict:
    proc = subprocess.run([sys.executable, "-c", _CHILD], env=env, cwd=str(ROOT),
                          capture_output=True, text=True, timeout=timeout, check=False)  # fmt: skip
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    raise RuntimeError(f"compile child failed (rc {proc.returncode}): {proc.stderr[-2000:]}")


def row_compile(s: Settings) -> RowResult:
    base = dict(os.environ)
    res = RowResult()
    warm = [_child(base, 300) for _ in range(2 if s.quick else 3)]
    best_warm = min(warm, key=lambda r: r["import_s"] + r["first_call_s"])
    total_warm = best_warm["import_s"] + best_warm["first_call_s"]
    if s.quick:
        res.entries.append(Entry(
            "compile", "first call, cold cache (fresh NUMBA_CACHE_DIR)", ours=None, unit="s",
            target="reported", skipped="not measured in --quick (it takes minutes)",
        ))  # fmt: skip
        cold = None
    else:
        with tempfile.TemporaryDirectory(prefix="navenv-numba-cold-") as tmp:
            env = dict(base, NUMBA_CACHE_DIR=tmp)
            cold = _child(env, 900)
        res.entries.append(Entry(
            "compile", "first call, cold cache (fresh NUMBA_CACHE_DIR)",
            ours=cold["first_call_s"], unit="s", target="reported",
            note=f"CPU time {cold['first_call_cpu_s']:.1f} s; import {cold['import_s']:.2f} s",
        ))  # fmt: skip
    res.entries.append(Entry(
        "compile", "warm cache: import navenv + first call", ours=total_warm, unit="s",
        target="reported",
        note=f"import {best_warm['import_s']:.2f} s + first call {best_warm['first_call_s']:.3f} s",
    ))  # fmt: skip
    for e in res.entries:
        e["passed"] = e.get("ours") is not None and math.isfinite(e["ours"])
    res.data = {"cold": cold, "warm": warm}
    res.notes.append(
        "Each figure comes from a fresh Python subprocess: import navenv, then "
        "navenv.simulate(paper(), Event(0.4), x0, 0.01) (which compiles or loads "
        "navenv._kernel.advance_one, the one-copy entry point). The cold run points "
        "NUMBA_CACHE_DIR at an empty temporary folder; wall time on a shared machine, CPU "
        "time beside it. The batched kernel (advance_many, which threads > 1 runs in Python "
        "threads) compiles separately on its first use."
    )
    return res


# ------------------------------------------------------------------------------------------
# 6. PPO env steps/s on this env vs CartPole-v1
# ------------------------------------------------------------------------------------------


def row_ppo(s: Settings) -> RowResult:
    res = RowResult()
    try:
        from train.vecenv import NCSVecEnv
    except ImportError as exc:
        res.entries.append(Entry("ppo", "PPO env steps/s vs CartPole-v1", ours=None,
                                 unit="steps/s", target=">= 0.8x",
                                 skipped=f"train.vecenv not available ({exc})"))  # fmt: skip
        res.notes.append("train.vecenv not available: row skipped")
        return res
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecMonitor

    torch.set_num_threads(1)
    copies = 4 if s.quick else 16
    agents = 4
    n_envs = copies * agents
    n_steps = 64
    rollout = n_envs * n_steps
    rollouts = 1 if s.quick else 2
    ppo_kw = {"n_steps": n_steps, "batch_size": 1024, "n_epochs": 10, "learning_rate": 3e-4,
              "policy_kwargs": {"net_arch": [64, 64]}, "device": "cpu", "seed": 0,
              "verbose": 0}  # fmt: skip
    models = {
        f"ncs {mode}": PPO("MlpPolicy", VecMonitor(NCSVecEnv(copies, action_mode=mode)),
                           **ppo_kw)
        for mode in ("threshold", "broadcast")
    }  # fmt: skip
    models["CartPole-v1"] = PPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=n_envs, seed=0),
                                **ppo_kw)  # fmt: skip
    for model in models.values():  # warm-up: first reset, rollout and update
        model.learn(total_timesteps=rollout)

    def case(model):
        return lambda: timed(lambda: model.learn(total_timesteps=rollouts * rollout,
                                                 reset_num_timesteps=False))

    best = best_of({k: case(m) for k, m in models.items()}, 1 if s.quick else 2)
    results = {k: rollouts * rollout / v for k, v in best.items()}
    for mode in ("threshold", "broadcast"):
        res.entries.append(Entry(
            "ppo", f"PPO on ncs_v0 {mode} ({copies} copies x {agents} agents)",
            ours=results[f"ncs {mode}"], unit="env steps/s",
            peer=f"PPO on CartPole-v1 ({n_envs} sub-envs)", peer_value=results["CartPole-v1"],
            target=">= 0.8x", target_ratio=0.8, ratio_label="ours/peer",
        ))  # fmt: skip
    res.data = {"steps_per_s": results, "sub_envs": n_envs, "rollout": rollout,
                "rollouts_timed": rollouts, "n_steps": n_steps, "batch_size": 1024,
                "n_epochs": 10, "net_arch": [64, 64]}  # fmt: skip
    res.notes.append(
        f"train.vecenv.NCSVecEnv ({copies} copies x {agents} agents = {n_envs} SB3 sub-envs, "
        f"in VecMonitor) vs make_vec_env('CartPole-v1', n_envs={n_envs}) (DummyVecEnv with "
        f"Monitor); same PPO settings (MlpPolicy, n_steps {n_steps}, batch 1024, 10 epochs, "
        "net_arch [64, 64], cpu, 1 torch thread); env steps = SB3 timesteps (one per sub-env "
        f"per step); {rollouts} rollout(s) with their updates timed after a warm-up rollout."
    )
    return res


def row_torchrl(s: Settings) -> RowResult:
    # Imported here: torchrl is an optional extra (the row is skipped without it), and its
    # module imports this one.
    try:
        import tensordict  # noqa: F401  (navenv.torchrl's dependency besides torchrl)
        import torchrl  # noqa: F401
    except ImportError as exc:
        res = RowResult()
        res.entries.append(Entry("torchrl", "NCSTorchRLEnv vs PettingZooWrapper", ours=None,
                                 unit="agent-steps/s", target="reported",
                                 skipped=f"torchrl not installed ({exc}): pip install -e "
                                         "'.[torchrl]'"))  # fmt: skip
        res.notes.append("torchrl not installed: row skipped")
        return res
    from benchmarks.torchrl_rows import row_torchrl as row

    return row(s)


# ------------------------------------------------------------------------------------------
# plugins: a user's compiled trigger rule and uncertainty term against the built-ins
# ------------------------------------------------------------------------------------------
def row_plugins(s: Settings) -> RowResult:
    from navenv import plugin_builtins as PB
    from navenv import simulate
    from navenv import triggers as T
    from navenv import uncertainty as U
    from navenv.scenarios import consensus, paper

    def paper_ii_python(t, y):
        return PB.paper_ii(t, y, np.zeros(0))

    horizon = 2.0 if s.quick else 10.0
    x0 = np.array([0.8, -1.2, 0.3, 1.5])
    ring = consensus(6, "ring")
    x6 = np.array([1.5, -2.0, 0.3, 2.2, -0.7, 0.9])
    dyn = (0.02, 0.5, 1.0, 2.0, 0.5)
    runs = {
        "Event(0.1)": (paper(), T.Event(0.1), x0, horizon),
        "Plugin event rule": (paper(), PB.event_plugin(0.1), x0, horizon),
        "Dynamic": (ring, T.Dynamic(*dyn, 0.1), x6, horizon),
        "Plugin dynamic rule": (ring, PB.dynamic_plugin(*dyn, 0.1), x6, horizon),
        "PaperII": (paper("paper_II"), T.Event(0.1), x0, horizon),
        "Compiled PaperII": (paper(PB.paper_ii_term()), T.Event(0.1), x0, horizon),
        # The plain-Python integrator: a tenth of the horizon, scaled.
        "Callback PaperII": (paper(U.Callback(paper_ii_python)), T.Event(0.1), x0,
                             horizon / 10),
    }

    runs["PaperII, generic kernel"] = runs["PaperII"] + ("0",)

    def case(args):
        def run():
            # NAVENV_SPECIALISE=0: the built-in term without the network's generated step.
            before = os.environ.get("NAVENV_SPECIALISE")
            if len(args) > 4:
                os.environ["NAVENV_SPECIALISE"] = args[4]
            try:
                return timed(lambda: simulate(*args[:4])) * horizon / args[3]
            finally:
                if before is None:
                    os.environ.pop("NAVENV_SPECIALISE", None)
                else:
                    os.environ["NAVENV_SPECIALISE"] = before

        return run

    for args in runs.values():  # compile or load every kernel and callback first
        simulate(*args[:3], 0.1)
    best = best_of({k: case(v) for k, v in runs.items()}, max(1, s.repeats))
    res = RowResult()
    # A call through an address costs something against an inlined built-in: a trigger rule
    # is called at every check (0.3x the built-in's speed is the bar), an uncertainty term at
    # every stage of the generic kernel (0.5x on that kernel; against the generated step,
    # which inlines the built-in term with the network's constants, 0.1x). The compiled term
    # must beat the plain-Python integrator by 10x or more.
    for ours, peer, what, bar in (
            ("Plugin event rule", "Event(0.1)", "paper, one copy", 0.3),
            ("Plugin dynamic rule", "Dynamic", "ring of 6, one copy", 0.3),
            ("Compiled PaperII", "PaperII, generic kernel", "paper, one copy", 0.5),
            ("Compiled PaperII", "PaperII", "paper, one copy, peer's generated step", 0.1),
            ("Compiled PaperII", "Callback PaperII", "paper, one copy", 10.0)):  # fmt: skip
        res.entries.append(Entry(
            "plugins", f"{ours} vs {peer}, {what}", ours=best[ours], unit="s per simulate",
            peer=peer, peer_value=best[peer], higher_is_better=False,
            target=f">= {bar:g}x the peer's speed", target_ratio=bar,
            ratio_label="peer time / ours",
        ))  # fmt: skip
    res.data = {"seconds": best, "horizon_s": horizon}
    res.notes.append(
        f"navenv.simulate over {horizon:g} s at dt = 1e-3 (Event(0.1) unless named), best of "
        "several interleaved runs. A plug-in rule is called through its C address where a "
        "built-in is inlined; a Compiled uncertainty term runs the generic compiled "
        "integrator where the built-in one is inlined into the network's generated step; a "
        "Callback runs the plain-Python integrator (timed over a tenth of the horizon and "
        "scaled). The plug-ins give the built-ins' broadcasts (tests/test_plugin_state.py, "
        "tests/test_uncertainty_compiled.py)."
    )
    return res


ROWS = {
    "env_api": row_env_api,
    "core": row_core,
    "scale": row_scale,
    "reference": row_reference,
    "compile": row_compile,
    "ppo": row_ppo,
    "torchrl": row_torchrl,
    "plugins": row_plugins,
}
