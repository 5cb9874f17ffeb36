"""The fields of an agent's observation, declared once.

:data:`FIELDS` is the only list of them. It drives the layout
(:class:`navenv.env_core.ObservationLayout`), the bounds of the observation space
(``NCSCore.obs_bounds``), the slots of the compiled writer (``navenv._env_kernel.LAY_NAMES``:
the ``compiled`` fields, in this order) and the table in ``navenv.ncs_v0``'s docs
(:func:`table`).

A new field is one :class:`Field` here plus its writer: a line of
``_env_kernel._write_observations`` for a compiled field (the kernel computes it from the
integrator state), or an entry of ``NCSCore._python_fields`` for one written by numpy after the
compiled writer (``age``, ``comm_cost``, ``acked`` and ``ack_gap``, which need state the kernel
does not take).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BOUNDS", "FIELDS", "OBS_CLIP", "Field", "field_size", "table"]

#: Output-like fields are clipped to ``[-OBS_CLIP, OBS_CLIP]``.
OBS_CLIP = 1e3
#: A field's bounds by kind: ``(lo, hi)`` as text for the docs; ``NCSCore.obs_bounds`` gives
#: each kind its numbers (``horizon`` and ``eps_max`` are the configuration's).
BOUNDS = {
    "output": ("-1000", "1000"),
    "time": ("0", "horizon"),
    "threshold": ("0", "eps_max"),
    "unit": ("0", "1"),
    "price": ("0", "1000"),
}


@dataclass(frozen=True)
class Field:
    """One observation field."""

    name: str
    #: Its length in the units of the docs table: ``"m"`` (outputs), ``"1"``, ``"D"`` (one per
    #: neighbour slot, D = max in-degree) or ``"D m"``.
    size: str
    meaning: str
    #: A key of :data:`BOUNDS`.
    bounds: str
    #: The configuration flag that adds it (``observe_real`` ...), None: always there.
    option: str | None = None
    #: Written by the compiled writer (a slot of ``_env_kernel.LAY_NAMES``), else by numpy.
    compiled: bool = True


FIELDS = (
    Field("y_s", "m", "navigator output", "output"),
    Field("u_s", "m", "navigator input", "output"),
    Field("last_broadcast", "m", "value the agent sent last", "output"),
    Field("gap", "m", "``y_s - last_broadcast`` (the event trigger's signal)", "output"),
    Field("time_since_broadcast", "1", "seconds since the agent's last broadcast", "time"),
    Field("time", "1", "seconds since the episode began", "time"),
    Field("time_to_go", "1", "seconds until the horizon", "time"),
    Field("eps_prev", "1", "threshold in force during the last step (0: broadcast mode)",
          "threshold"),
    Field("neighbours", "D m", "held neighbour values minus ``y_s``, zero-padded", "output"),
    Field("neighbour_mask", "D", "1 for a real neighbour, 0 for padding", "unit"),
    Field("y_real", "m", "the agent's real output", "output", option="observe_real"),
    Field("age", "D", "seconds since each held neighbour value was sent, zero-padded", "time",
          option="observe_age", compiled=False),
    Field("comm_cost", "1", "the copy's price of a broadcast", "price",
          option="observe_comm_cost", compiled=False),
    Field("acked", "D", "1 where the neighbour has acknowledged the agent's latest value, "
          "zero-padded", "unit", option="observe_acks", compiled=False),
    Field("ack_gap", "D m", "``y_s`` minus the agent's newest value known (at a decision instant) "
          "to be acknowledged by the neighbour, zero-padded", "output", option="observe_ack_gap",
          compiled=False),
)  # fmt: skip


def field_size(f: Field, m: int, max_deg: int) -> int:
    """The length of field ``f`` for ``m`` outputs and ``max_deg`` neighbour slots."""
    return {"m": m, "1": 1, "D": max_deg, "D m": max_deg * m}[f.size]


def table(indent: str = "") -> str:
    """The docs table of :data:`FIELDS` (reStructuredText), each line prefixed by ``indent``."""
    rows = []
    for f in FIELDS:
        meaning = f.meaning + (f" (only with ``{f.option}=True``)" if f.option else "")
        lo, hi = BOUNDS[f.bounds]
        rows.append((f.name, f.size, f"[{lo}, {hi}]", meaning))
    widths = [max(len(r[k]) for r in [*rows, ("field", "size", "bounds", "")]) for k in range(3)]
    rule = "  ".join("=" * w for w in widths) + "  " + "=" * max(len(r[3]) for r in rows)
    head = "  ".join(h.ljust(w) for h, w in zip(("field", "size", "bounds"), widths, strict=True))
    lines = [rule, head + "  meaning", rule]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r[:3], widths, strict=True)) + "  " + r[3]
              for r in rows]  # fmt: skip
    lines.append(rule)
    return "\n".join(indent + ln for ln in lines)
