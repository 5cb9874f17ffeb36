"""Built-in rules written again as plug-ins: templates for your own, and the proof (in
``tests/test_plugin_state.py`` and ``tests/test_uncertainty_compiled.py``) that the plug-in
interfaces reach what the built-ins need.

- :func:`event_plugin`: ``Event(eps)``;
- :func:`dynamic_plugin`: ``Dynamic(c0, sigma, theta, beta, delta, eta0)``, an internal state;
- :func:`resend_plugin`: ``Resend(eps, timeout, sigma)``, the acknowledgements;
- :func:`paper_ii_term`: ``uncertainty.PaperII()`` as an ``uncertainty.Compiled`` term.
"""

from __future__ import annotations

import numba
import numpy as np

from navenv import triggers as T
from navenv import uncertainty as U

__all__ = ["dynamic_plugin", "event_plugin", "paper_ii_term", "resend_plugin"]

#: What the dynamic rule reads (``Plugin(signals=...)``).
DYNAMIC_SIGNALS = ("gap_sq", "held_spread", "degree", "state")
#: What the re-sending rule reads.
RESEND_SIGNALS = ("gap_inf", "since", "lap_hat_inf", "acked")


@numba.njit
def event_rule(t, gap, since, lap, p):
    """``Event``: the gap reaches ``p[0]``."""
    return gap - p[0]


@numba.njit
def static_condition(gap_sq, spread, degree, p):
    """Yi et al.'s static condition with the offset ``c0 = p[0]``, ``sigma = p[1]``."""
    return 0.25 * p[1] * spread + degree * p[0] * p[0] - degree * gap_sq


@numba.njit
def dynamic_rule(gap_sq, spread, degree, eta, p):
    """``Dynamic``'s trigger function ``-theta S - eta`` (``theta = p[2]``)."""
    return -p[2] * static_condition(gap_sq, spread, degree, p) - eta


@numba.njit
def dynamic_rate(gap_sq, spread, degree, eta, p):
    """``Dynamic``'s ``eta' = -beta eta + delta S`` (``beta = p[3]``, ``delta = p[4]``)."""
    return -p[3] * eta + p[4] * static_condition(gap_sq, spread, degree, p)


@numba.njit
def resend_rule(gap, since, lap, acked, p):
    """``Resend``: the gap reaches ``p[0] + p[2] lap``, or the latest value is still
    unacknowledged ``p[1]`` s after it was sent."""
    phi = gap - (p[0] + p[2] * lap)
    if acked < 0.5 and since - p[1] > phi:
        phi = since - p[1]
    return phi


@numba.njit
def paper_ii(t, y, p):
    """The paper's Experiment 2 uncertainty II on four scalar agents, (4, 1)."""
    x1, x2, x3, x4 = y[0, 0], y[1, 0], y[2, 0], y[3, 0]
    out = np.empty((4, 1))
    out[0, 0] = x1 * x1 - x2
    out[1, 0] = x2 + x3 * x3 - x4 * x4 * x4
    out[2, 0] = x2 * x2 + x3 * x3 + x4 * x4
    out[3, 0] = x3 + x4
    return out


def event_plugin(eps) -> T.Plugin:
    """``Event(eps)`` as a plug-in (``eps`` a number or one per agent)."""
    return T.Plugin(event_rule, np.asarray(eps, dtype=np.float64)[..., None], name="event")


def dynamic_plugin(c0, sigma, theta, beta, delta, eta0=0.0) -> T.Plugin:
    """``Dynamic(c0, sigma, theta, beta, delta, eta0)`` as a plug-in with an internal state
    (each a number or one value per agent)."""
    cols = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64)
                                 for v in (c0, sigma, theta, beta, delta)))  # fmt: skip
    return T.Plugin(dynamic_rule, np.stack(cols, axis=-1), signals=DYNAMIC_SIGNALS,
                    derivative=dynamic_rate, initial=eta0, name="dynamic")  # fmt: skip


def resend_plugin(eps, timeout, sigma=0.0) -> T.Plugin:
    """``Resend(eps, timeout, sigma)`` as a plug-in that reads the acknowledgements."""
    cols = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (eps, timeout, sigma)))
    return T.Plugin(resend_rule, np.stack(cols, axis=-1), signals=RESEND_SIGNALS, name="resend")


def paper_ii_term() -> U.Compiled:
    """``uncertainty.PaperII()`` as a compiled term of your own."""
    return U.Compiled(paper_ii)
