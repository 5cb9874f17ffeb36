"""Reproduce the paper's Section VI (MODEL.md section 7): figures and a table of metrics.

Run as::

    python -m navenv.reproduce [--out DIR] [--seed S] [--t-final T] [--dt DT]

The initial state ``x0`` is drawn uniformly in [-5, 5] from ``numpy.random.default_rng(seed)``.

* Experiment 1 (uncertainty ``quadratic``, omega = 30): periodic (T = 0.5 s), distributed event
  (eps = 0.4) and centralized (sigma = 0.2) triggers; then the event trigger for omega in
  {5, 10, 30, 100}, against the bound (19).
* Experiment 2 (event trigger eps = 0.2, uncertainties ``paper_I`` and ``paper_II``, omega = 30):
  the navigators and broadcasts should be bit-identical (decoupling of control and
  communication), while the real plants differ.

Figures (PNG, in ``DIR``): ``exp1_navigators``, ``exp1_real_nav_error``, ``exp1_error_vs_omega``,
``exp2_navigators``, ``exp2_real_nav_error``. The table is printed and written to
``DIR/table.md`` and ``DIR/table.json``.

The bound (19) is evaluated a posteriori for the scalar agent: :math:`\\rho_y = \\max|y|` over the
run (real outputs), :math:`f_{\\max} = \\max|y^s|` (since :math:`f_i = y_i^s`), :math:`L_\\Delta` on
:math:`\\|y\\|_\\infty \\le \\rho_y`, and :math:`B_\\Delta` from the uncertainty.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from navenv import analysis, render, scenarios, triggers
from navenv.simulator import simulate

__all__ = ["OMEGAS", "build_parser", "main"]

#: Bandwidths of the error-versus-omega sweep (Experiment 1, event trigger).
OMEGAS = (5.0, 10.0, 30.0, 100.0)
#: The paper's bandwidth.
OMEGA = 30.0
#: The level the paper's Fig. 4 stays under (for its unpublished x0).
PAPER_LEVEL = 0.5

_TRIGGER_TEXT = {
    "Periodic": "periodic, T = {} s",
    "Event": "distributed event, ε = {}",
    "Centralized": "centralized, σ = {}",
}


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``python -m navenv.reproduce``."""
    p = argparse.ArgumentParser(
        prog="python -m navenv.reproduce",
        description="Reproduce Section VI of the paper: figures, table.md and table.json.",
    )
    p.add_argument("--out", default="results/paper", help="output folder (default results/paper)")
    p.add_argument("--seed", type=int, default=0, help="seed of x0 ~ U[-5, 5] (default 0)")
    p.add_argument("--t-final", type=float, default=10.0, help="horizon in seconds (default 10)")
    p.add_argument("--dt", type=float, default=1e-3, help="RK4 substep in seconds (default 1e-3)")
    return p


def _trigger_text(trigger) -> str:
    name = type(trigger).__name__
    value = {"Periodic": "period", "Event": "eps", "Centralized": "sigma"}[name]
    return _TRIGGER_TEXT[name].format(getattr(trigger, value))


def _bound(network, traj) -> analysis.BoundResult:
    rho_y = float(np.abs(traj.real.y).max())
    f_max = float(np.abs(traj.navigator.y).max())
    lip = network.lipschitz(rho_y) if math.isfinite(rho_y) else math.inf
    return analysis.error_bound(
        network.models, network.omega, lipschitz=lip, rho_y=rho_y, f_max=f_max,
        b_delta=network.uncertainty.bias_bound(),
    )  # fmt: skip


def _short_reason(b: analysis.BoundResult) -> str:
    if b.finite:
        return ""
    if math.isinf(b.margin):
        return "no Lipschitz constant"
    return f"(17) fails, margin {b.margin:.3g}"


def _run(experiment, uncertainty, omega, trigger, x0, t_final, dt):
    """One simulation and its table row."""
    network = scenarios.paper(uncertainty, omega=omega)
    start = time.perf_counter()
    traj = simulate(network, trigger, x0, t_final, dt)
    wall = time.perf_counter() - start
    b = _bound(network, traj)
    m = traj.metrics()
    rho_y = float(np.abs(traj.real.y).max())
    lip = network.lipschitz(rho_y) if math.isfinite(rho_y) else math.inf
    row = {
        "experiment": experiment,
        "trigger": repr(trigger),
        "uncertainty": uncertainty,
        "omega": float(omega),
        "broadcasts": m["broadcasts"],
        "nav_ideal_error_max": m["nav_ideal_error_max"],
        "nav_ideal_error_mean": m["nav_ideal_error_mean"],
        "real_nav_error_max": m["real_nav_error_max"],
        "real_nav_error_mean": m["real_nav_error_mean"],
        "bound": b.value if b.finite else None,
        "bound_text": f"{b.value:.4g}" if b.finite else f"inf ({_short_reason(b)})",
        "bound_reason": b.reason,
        "margin_17": b.margin if math.isfinite(b.margin) else None,
        "rho_y": rho_y,
        "lipschitz": lip if math.isfinite(lip) else None,
        "diverged": m["diverged"],
        "t_end": m["t_end"],
        "wall_s": wall,
    }
    return traj, row


# -- figures ----------------------------------------------------------------------------------
def _figure(plt, ncols=1, width=8.0, height=4.5, **kw):
    return plt.subplots(1, ncols, figsize=(width, height), layout="constrained", **kw)


def _save(fig, plt, path: Path) -> str:
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def _fig_exp1_navigators(plt, runs, path):
    fig, axes = _figure(plt, ncols=len(runs), width=16.0, height=5.0, sharey=True)
    for ax, (trigger, traj) in zip(axes, runs, strict=True):
        render.plot_trajectories(traj, ax=ax, layers=("navigator",))
        ax.set_title(f"{_trigger_text(trigger)}: {len(traj.broadcasts)} broadcasts")
    for ax in axes[1:]:
        ax.set_ylabel("")
    fig.suptitle("Experiment 1: navigator outputs $y_i^s$ per trigger (ticks: broadcasts), "
                 f"quadratic uncertainty, ω = {OMEGA:g}")  # fmt: skip
    return _save(fig, plt, path)


def _fig_exp1_error(plt, runs, bound_text, path):
    fig, ax = _figure(plt)
    for (trigger, traj), ls in zip(runs, ("-", "--", ":"), strict=True):
        render.plot_error(traj, ax=ax, label=_trigger_text(trigger), linestyle=ls, linewidth=1.5)
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel(r"$\|x(t) - x^s(t)\|_\infty$")
    ax.set_title(f"Experiment 1: real-navigator error, quadratic uncertainty, ω = {OMEGA:g} "
                 f"(bound (19): {bound_text})")  # fmt: skip
    return _save(fig, plt, path)


def _fig_exp1_omega(plt, omegas, errors, bounds, slope, slope_10_100, path):
    fig, ax = _figure(plt, width=7.0, height=5.0)
    w = np.asarray(omegas)
    e = np.asarray(errors)
    ax.loglog(w, e, "o-", color="C0",
              label=f"measured max $\\|x - x^s\\|_\\infty$ (fitted slope {slope:.2f}; "
                    f"{slope_10_100:.2f} for ω ≥ 10)")  # fmt: skip
    finite = [(wk, bk) for wk, bk in zip(w, bounds, strict=True) if bk is not None]
    if finite:
        bw, bv = np.asarray(finite).T
        ax.loglog(bw, bv, "s--", color="C3", label="bound (19), where (17) holds")
    infinite = [float(wk) for wk, bk in zip(w, bounds, strict=True) if bk is None]
    if infinite:
        where = ", ".join(f"{v:g}" for v in infinite)
        ax.plot([], [], " ", label=f"no bound: (17) fails at ω = {where}")
    guide = e[-1] * w[-1] / w
    ax.loglog(w, guide, ":", color="gray", label="reference slope −1 (∝ 1/ω)")
    ax.set_xlabel("filter bandwidth ω [rad/s]")
    ax.set_ylabel(r"$\max_t \|x(t) - x^s(t)\|_\infty$")
    ax.set_title("Experiment 1: error vs ω (event trigger ε = 0.4)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    return _save(fig, plt, path)


def _fig_exp2_navigators(plt, trajs, identical, path):
    fig, axes = _figure(plt, ncols=2, width=15.0, height=5.0)
    (ax_nav, ax_real) = axes
    tI, tII = trajs["paper_I"], trajs["paper_II"]
    render.plot_trajectories(tI, ax=ax_nav, layers=("navigator",), label_suffix=" (I)",
                             linewidth=3.0)  # fmt: skip
    render.plot_trajectories(tII, ax=ax_nav, layers=("navigator",), styles={"navigator": "--"},
                             show_broadcasts=False, agent_labels=False, label_suffix=" (II)",
                             linewidth=1.2)  # fmt: skip
    ax_nav.set_title("navigators $y_i^s$ under I (thick) and II (dashed): "
                     f"{'bit-identical' if identical else 'DIFFERENT'}")  # fmt: skip
    render.plot_trajectories(tI, ax=ax_real, layers=("real",), show_broadcasts=False,
                             styles={"real": "-"}, label_suffix=" (I)")  # fmt: skip
    render.plot_trajectories(tII, ax=ax_real, layers=("real",), show_broadcasts=False,
                             styles={"real": "--"}, agent_labels=False,
                             label_suffix=" (II)")  # fmt: skip
    ax_real.set_title("real outputs $y_i$ under I (solid) and II (dashed)")
    fig.suptitle("Experiment 2: distributed event trigger ε = 0.2, ω = 30: same navigators and "
                 f"broadcasts ({len(tI.broadcasts)}), different plants")  # fmt: skip
    return _save(fig, plt, path)


def _fig_exp2_error(plt, trajs, path):
    fig, ax = _figure(plt)
    for (name, traj), ls in zip(trajs.items(), ("-", "--"), strict=True):
        label = "uncertainty " + name.replace("paper_", "")
        render.plot_error(traj, ax=ax, label=label, linestyle=ls, linewidth=1.5)
    ax.axhline(PAPER_LEVEL, color="gray", linestyle=":", label="0.5 (the paper's Fig. 4 level)")
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel(r"$\|x(t) - x^s(t)\|_\infty$")
    ax.set_title("Experiment 2: real-navigator error, event trigger ε = 0.2, ω = 30 "
                 "(no bound (19): (17) fails)")  # fmt: skip
    ax.legend(fontsize="small")
    return _save(fig, plt, path)


# -- table ------------------------------------------------------------------------------------
_COLUMNS = [
    ("experiment", "exp", "{}"),
    ("trigger", "trigger", "{}"),
    ("uncertainty", "uncertainty", "{}"),
    ("omega", "ω", "{:g}"),
    ("broadcasts", "broadcasts", "{}"),
    ("nav_ideal_error_max", "nav-ideal max", "{:.4f}"),
    ("nav_ideal_error_mean", "nav-ideal mean", "{:.4f}"),
    ("real_nav_error_max", "real-nav max", "{:.4f}"),
    ("real_nav_error_mean", "real-nav mean", "{:.4f}"),
    ("bound_text", "bound (19)", "{}"),
    ("diverged", "diverged", "{}"),
    ("wall_s", "wall [s]", "{:.3f}"),
]


def _markdown(rows) -> str:
    head = "| " + " | ".join(title for _, title, _ in _COLUMNS) + " |"
    rule = "|" + "|".join("---" for _ in _COLUMNS) + "|"
    body = ["| " + " | ".join(fmt.format(r[key]) for key, _, fmt in _COLUMNS) + " |"
            for r in rows]  # fmt: skip
    return "\n".join([head, rule, *body])


def _slope(omegas, errors) -> float:
    return float(np.polyfit(np.log(omegas), np.log(errors), 1)[0])


def main(argv=None) -> dict:
    """Run both experiments, write the figures and the table, and return the results.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (``sys.argv[1:]`` when None).

    Returns
    -------
    dict
        ``rows`` (one dict per (experiment, trigger, uncertainty, omega)), ``decoupling``
        (``navigators_identical``, ``broadcasts_identical``, ``decoupled``), ``omega_sweep``
        (omegas, errors, bounds, fitted slopes), ``x0``, ``compile_s``, ``figures`` and the
        paths of ``table.md`` / ``table.json``.
    """
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_final, dt = float(args.t_final), float(args.dt)
    x0 = np.random.default_rng(args.seed).uniform(-5.0, 5.0, 4)
    plt = render._pyplot()
    total = time.perf_counter()

    # Warm-up: the first call compiles the numba kernel (or loads it from the cache).
    start = time.perf_counter()
    simulate(scenarios.paper("quadratic", omega=OMEGA), triggers.Event(0.4), x0, 10 * dt, dt)
    compile_s = time.perf_counter() - start
    print(f"x0 = {np.array2string(x0, precision=4)} (seed {args.seed}); "
          f"t_final = {t_final:g} s, dt = {dt:g} s")  # fmt: skip
    print(f"warm-up (numba compile or cache load, not counted): {compile_s:.2f} s")

    rows = []
    # Experiment 1: three triggers at omega = 30.
    exp1 = []
    for trigger in (triggers.Periodic(0.5), triggers.Event(0.4), triggers.Centralized(0.2)):
        traj, row = _run("exp1", "quadratic", OMEGA, trigger, x0, t_final, dt)
        exp1.append((trigger, traj))
        rows.append(row)
    event_row = rows[1]
    # Experiment 1: the event trigger against omega.
    sweep_rows = {}
    for omega in OMEGAS:
        if omega == OMEGA:
            sweep_rows[omega] = event_row
            continue
        _, row = _run("exp1", "quadratic", omega, triggers.Event(0.4), x0, t_final, dt)
        sweep_rows[omega] = row
        rows.append(row)
    errors = [sweep_rows[w]["real_nav_error_max"] for w in OMEGAS]
    bounds = [sweep_rows[w]["bound"] for w in OMEGAS]
    slope = _slope(OMEGAS, errors)
    hi = [k for k, w in enumerate(OMEGAS) if w >= 10.0]
    slope_10_100 = _slope([OMEGAS[k] for k in hi], [errors[k] for k in hi])
    # Experiment 2: the event trigger eps = 0.2 under uncertainties I and II.
    exp2 = {}
    for unc in ("paper_I", "paper_II"):
        traj, row = _run("exp2", unc, OMEGA, triggers.Event(0.2), x0, t_final, dt)
        exp2[unc] = traj
        rows.append(row)
    tI, tII = exp2["paper_I"], exp2["paper_II"]
    nav_same = bool(np.array_equal(tI.navigator.x, tII.navigator.x))
    bc_same = bool(tI.broadcasts == tII.broadcasts)
    decoupling = {
        "navigators_identical": nav_same,
        "broadcasts_identical": bc_same,
        "decoupled": nav_same and bc_same,
    }

    figures = [
        _fig_exp1_navigators(plt, exp1, out / "exp1_navigators.png"),
        _fig_exp1_error(plt, exp1, event_row["bound_text"], out / "exp1_real_nav_error.png"),
        _fig_exp1_omega(
            plt, OMEGAS, errors, bounds, slope, slope_10_100, out / "exp1_error_vs_omega.png"
        ),
        _fig_exp2_navigators(plt, exp2, decoupling["decoupled"], out / "exp2_navigators.png"),
        _fig_exp2_error(plt, exp2, out / "exp2_real_nav_error.png"),
    ]
    total_s = time.perf_counter() - total

    table = _markdown(rows)
    lines = [
        table,
        "",
        f"x0 = {x0.tolist()} (seed {args.seed}), t_final = {t_final:g} s, dt = {dt:g} s.",
        f"Experiment 2 decoupling: navigator x bit-identical under I and II: {nav_same}; "
        f"broadcast lists identical: {bc_same}.",
        f"Experiment 1, event trigger: log-log slope of max real-nav error vs omega "
        f"{slope:.3f} over omega in {list(OMEGAS)} ({slope_10_100:.3f} for omega >= 10).",
        f"Warm-up (compile) {compile_s:.2f} s; simulations and figures {total_s:.2f} s.",
    ]
    text = "\n".join(lines)
    print(text)
    md_path = out / "table.md"
    md_path.write_text(text + "\n", encoding="utf-8")
    result = {
        "rows": rows,
        "decoupling": decoupling,
        "omega_sweep": {
            "omegas": list(OMEGAS),
            "real_nav_error_max": errors,
            "bound": bounds,
            "slope": slope,
            "slope_omega_ge_10": slope_10_100,
        },
        "x0": x0.tolist(),
        "seed": args.seed,
        "t_final": t_final,
        "dt": dt,
        "compile_s": compile_s,
        "total_s": total_s,
        "figures": figures,
    }
    json_path = out / "table.json"
    json_path.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    result["table_md"] = str(md_path)
    result["table_json"] = str(json_path)
    return result


if __name__ == "__main__":  # pragma: no cover
    from navenv._warmup import command

    command(("one",))  # the compile notice and a cold cache's compile side by side
    main(sys.argv[1:])
