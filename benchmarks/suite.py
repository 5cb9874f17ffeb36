"""Command line of the suite: ``python -m benchmarks [--quick] [--only ROW ...] [--out DIR]``.

Runs the rows (:mod:`benchmarks.rows`), prints the table (markdown) with the machine it ran on,
and writes ``latest.md``, ``latest.json`` and ``scale.png`` to ``--out`` (default
``benchmarks/results``), each atomically (a temporary file, then ``os.replace``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import traceback
from pathlib import Path


from benchmarks import ROW_NAMES
from benchmarks._util import atomic_write_json, atomic_write_text, clean_json, machine_info

__all__ = ["main", "render_markdown"]

DEFAULT_OUT = Path(__file__).resolve().parent / "results"
#: Order in which rows run: the compile row's minutes-long cold compile goes last.
RUN_ORDER = ("env_api", "core", "scale", "reference", "ppo", "torchrl", "plugins", "compile")


def _parse_rows(values: list[str] | None) -> list[str]:
    if not values:
        return list(ROW_NAMES)
    names = [v for item in values for v in item.replace(",", " ").split() if v]
    unknown = [n for n in names if n not in ROW_NAMES]
    if unknown:
        raise SystemExit(f"--only: unknown row(s) {unknown}; valid are {list(ROW_NAMES)}")
    return [n for n in ROW_NAMES if n in names]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true",
                   help="short version (~30 s): fewer repeats, smaller work, no cold compile")
    p.add_argument("--only", nargs="+", metavar="ROW",
                   help=f"rows to run (space or comma separated) among {', '.join(ROW_NAMES)}")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help=f"folder for latest.md, latest.json and scale.png (default {DEFAULT_OUT})")
    return p



def _fmt(v, unit: str = "") -> str:
    if v is None:
        return "—"
    if isinstance(v, float) and not math.isfinite(v):
        return "—"
    a = abs(v)
    text = f"{v:.3g}" if (a == 0 or 1e-3 <= a < 1e5) else f"{v:.2e}"
    return f"{text} {unit}".strip()


def _pass(e: dict) -> str:
    if e.get("skipped"):
        return "skipped"
    p = e.get("passed")
    return "—" if p is None else ("pass" if p else "FAIL")


def render_markdown(report: dict) -> str:
    m = report["machine"]
    lines = ["# navenv benchmarks", ""]
    lines.append(
        f"Machine: {m['cpu_model']} (platform.processor(): {m['processor']!r}), "
        f"os.cpu_count() = {m['cpu_count']}, {m['platform']}; load average at start "
        f"{m.get('load_average_start')}, at end {m.get('load_average_end')}."
    )
    versions = ", ".join(f"{k} {m[k]}" for k in ("python", "numpy", "numba", "scipy", "navenv",
                                                   "pettingzoo", "mpe2", "stable_baselines3",
                                                   "torch") if m.get(k))  # fmt: skip
    lines.append(f"Versions: {versions}.")
    mode = "quick (--quick)" if report["quick"] else "full"
    lines.append(f"Date: {m['date']}. Mode: {mode}. Rows: {', '.join(report['rows_run'])}. "
                 f"Suite time: {report['total_s']:.0f} s.")  # fmt: skip
    lines += ["", "Figures are the best of interleaved repeats; every ratio compares with a peer "
              "measured in the same run.", ""]  # fmt: skip
    lines.append("| row | case | ours | peer | peer's figure | ratio | target | result |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for name in ROW_NAMES:
        row = report["rows"].get(name)
        if row is None:
            continue
        if row.get("error"):
            lines.append(f"| {name} | ERROR: {row['error'].splitlines()[-1]} | | | | | | FAIL |")
            continue
        for e in row["entries"]:
            ours = e["skipped"] if e.get("skipped") else _fmt(e["ours"], e["unit"])
            peer_value = _fmt(e.get("peer_value"), e["unit"]) if e.get("peer") else "—"
            ratio = "—"
            if e.get("ratio") is not None:
                ratio = f"{e['ratio']:.3g}x" + (f" ({e['ratio_label']})" if e["ratio_label"]
                                                else "")  # fmt: skip
            case = e["case"] + (f" — {e['note']}" if e.get("note") else "")
            lines.append(f"| {name} | {case} | {ours} | {e.get('peer') or '—'} | {peer_value} "
                         f"| {ratio} | {e.get('target') or '—'} | {_pass(e)} |")  # fmt: skip
    scale = report["rows"].get("scale")
    if scale and not scale.get("error"):
        lines += ["", "## Scale (B = 1, cost per agent-substep)", ""]
        lines.append("| graph | N | links | Event(0.2) ns/agent-substep | substeps run | "
                     "broadcasts | Event(0.2) ns/(agent+link)-substep | Never ns/agent-substep "
                     "| extra us per broadcast | in substeps | build s |")  # fmt: skip
        lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
        for r in scale["data"]["table"]:
            ev, nv = r["event"], r["never"]
            built = _fmt(r["build_s"]) + (" (cached)" if r["build_cached"] else "")
            lines.append(
                f"| {r['graph']} | {r['N']} | {r['links']} | {_fmt(ev['ns_per_agent_substep'])} "
                f"| {ev['substeps']} | {ev['broadcasts']} "
                f"| {_fmt(r['event_ns_per_agent_plus_link_substep'])} "
                f"| {_fmt(nv['ns_per_agent_substep'])} "
                f"| {_fmt(r['event_extra_us_per_broadcast'])} "
                f"| {_fmt(r.get('broadcast_in_substeps'))} | {built} |"
            )
        if scale["data"].get("plot"):
            lines += ["", "![scale](scale.png)"]
    notes = [(n, t) for n in ROW_NAMES if n in report["rows"]
             for t in report["rows"][n].get("notes", [])]  # fmt: skip
    if notes:
        lines += ["", "## Notes", ""]
        lines += [f"- **{n}**: {t}" for n, t in notes]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    rows = _parse_rows(args.only)
    from benchmarks.rows import ROWS, Settings

    settings = Settings(quick=args.quick)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine = machine_info()
    t_start = time.perf_counter()
    results: dict[str, dict] = {}
    failed = False
    for name in (r for r in RUN_ORDER if r in rows):
        t0 = time.perf_counter()
        print(f"[benchmarks] {name} ...", file=sys.stderr, flush=True)
        try:
            fn = ROWS[name]
            res = fn(settings, out) if name == "scale" else fn(settings)
            results[name] = {"entries": res.entries, "notes": res.notes, "data": res.data}
        except Exception:  # one failing row must not lose the others
            failed = True
            results[name] = {"error": traceback.format_exc(), "entries": [], "notes": []}
            print(results[name]["error"], file=sys.stderr)
        results[name]["elapsed_s"] = time.perf_counter() - t0
        print(f"[benchmarks] {name} done in {results[name]['elapsed_s']:.1f} s", file=sys.stderr,
              flush=True)  # fmt: skip
    try:
        machine["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        machine["load_average_end"] = None
    report = clean_json({
        "suite": "navenv benchmarks (issue 3)", "quick": bool(args.quick), "machine": machine,
        "rows_run": [n for n in ROW_NAMES if n in results],
        "rows": {n: results[n] for n in ROW_NAMES if n in results},
        "total_s": time.perf_counter() - t_start,
    })  # fmt: skip
    text = render_markdown(report)
    atomic_write_json(out / "latest.json", report)
    atomic_write_text(out / "latest.md", text)
    print(text)
    return 1 if failed else 0
