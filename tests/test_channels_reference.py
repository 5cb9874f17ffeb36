"""The simulator under communication channels against the independent reference.

``tests/reference.py`` models a channel on its own (scipy ``solve_ivp``, no ``navenv``): every
directed link holds its own value, a packet sent at ``t_s`` on link ``j -> i`` is scheduled to
arrive at ``t_s + D``, and the integration is restarted at every broadcast (terminal events) and
at every arrival (a scheduled segment end). Here ``navenv.simulate(..., channel=Delay(D))`` is
compared with it on the paper scenario (line graph 1-2-3-4, ``x0_paper``, own-broadcast
consensus), ``t_final = 5``: broadcast instants and agents, every delivery (arrival and send
instant, sender, receiver, value), the value each receiver holds (``receiver_gap``) and the
ideal, navigator and real outputs on the substep grid.

Delays: ``D = 0.0137`` (not a multiple of the substep dt = 1e-3: under ``Periodic(0.5)`` every
arrival falls inside a substep, which the kernel must split there), ``0.05`` and ``0.2``
(multiples of dt: periodic arrivals fall on grid points), each under ``Event(0.4)`` (arrivals
off the grid, since event instants are) and ``Periodic(0.5)``; ``paper_I`` under both triggers;
the delay-tolerant ``Event(0.4, eps_low=0.2)`` (it fires at 0.2: the reference's ``("event",
0.2)``); the ideal consensus form ``u_i = sum_j (yhat_{j->i} - y_i^s)``; and a per-link delay
(one link with zero delay) combined with a link that loses every packet after ``t = 0``.

Tolerances: those of ``tests/test_simulator.py`` for the ideal channel, for the same reasons. A
constant delay adds no new error source: the own-broadcast input ``u^s = sum_j (yhat_{j->i} -
yhat_i)`` is still piecewise constant (it changes at broadcasts and at arrivals only), so the
navigator is piecewise linear and both integrators reproduce it to rounding as long as they
restart exactly at each arrival; an arrival instant is the send instant plus ``D`` in both, so it
inherits the broadcast instant's error. Hence 1e-8 (absolute, states of size 5) for instants,
delivered values, held values, ideal and navigator, 1e-7 for the real plant on the smooth
``quadratic`` uncertainty and 1e-3 on ``paper_I`` (``sign(x)|x|^0.3`` is not smooth at 0, RK4
loses its order there). A missed split at an arrival would show as an O(dt) = 1e-3 error in the
navigator, a wrong arrival instant as an error of its size.

Measured maximum differences (navenv RK4, dt = 1e-3, vs solve_ivp RK45, rtol 1e-10), over all
cases: broadcast, arrival and send instants <= 1.0e-12 s (the simulator fires a periodic round
TIME_TOL_REL dt = 1e-12 s before k T, with or without a channel; event instants <= 4.6e-13);
delivered values <= 5.6e-12; held values (receiver gap) <= 7.3e-12; ideal <= 1.8e-13;
navigator <= 5.7e-12; real <= 3.1e-10 (quadratic) and <= 1.7e-6 (paper_I, 1.5e-5 for other
delays at t_final = 5). Each comparison is also run against the simulator under a delay 10% off,
which it must reject (the comparison can fail).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import reference as R

import navenv
from navenv import channels as C
from navenv import triggers as T
from navenv.scenarios import paper

A_LINE = R.line_graph(4)
T_FINAL = 5.0
DT = 1e-3
GRID = np.arange(round(T_FINAL / DT) + 1) * DT  # navenv's substep grid, t = k dt

TOL_INSTANT = 1e-8  # broadcast, arrival and send instants (s)
TOL_NAV = 1e-8  # ideal, navigator, delivered and held values
TOL_REAL = {"quadratic": 1e-7, "paper_I": 1e-3}

REF_UNCERTAINTY = {"quadratic": R.quadratic(A_LINE), "paper_I": R.paper_I}


def _key(delay):
    """A hashable form of a delay (a number or a per-link dict) for the cache."""
    return tuple(sorted(delay.items())) if isinstance(delay, dict) else delay


@functools.cache
def _reference(x0: tuple, unc: str, trigger: tuple, delay_key, lost: tuple | None = None,
               t_final: float = T_FINAL, form: str = "own") -> dict:
    delay = dict(delay_key) if isinstance(delay_key, tuple) else delay_key
    grid = np.arange(round(t_final / DT) + 1) * DT
    return R.reference_simulate(A_LINE, np.array(x0), t_final=t_final,
                                uncertainty=REF_UNCERTAINTY[unc], trigger=trigger, t_eval=grid,
                                delay=delay, lost=lost, consensus_form=form)


def _by_time(events, width):
    """Sort events by (time rounded to 1e-6, the rest): simultaneous ones in either order."""
    return sorted(events, key=lambda e: (round(e[0], 6), *e[1:width]))


def compare(traj, ref, real_tol: float) -> dict:
    """Assert that ``traj`` matches ``ref``; returns the maximum differences."""
    assert np.array_equal(traj.t, ref["t"])
    out = {}
    ours = _by_time(traj.broadcasts, 2)
    theirs = _by_time(ref["broadcasts"], 2)
    assert [a for _, a in ours] == [a for _, a in theirs], "broadcasting agents differ"
    out["broadcast"] = np.max(np.abs(np.subtract([t for t, _ in ours], [t for t, _ in theirs])))
    assert out["broadcast"] <= TOL_INSTANT, out

    ours_d = _by_time([(d[0], d[1], d[2], d[3], float(d[4][0])) for d in traj.deliveries], 3)
    theirs_d = _by_time(ref["deliveries"], 3)
    assert [d[1:3] for d in ours_d] == [d[1:3] for d in theirs_d], "deliveries differ"
    if ours_d:
        diff = np.abs(np.subtract([d[:1] + d[3:] for d in ours_d],
                                  [d[:1] + d[3:] for d in theirs_d]))
        out["arrival"], out["send"], out["value"] = diff.max(axis=0)
        assert max(out["arrival"], out["send"]) <= TOL_INSTANT, out
        assert out["value"] <= TOL_NAV, out

    assert C.links(traj.network) == ref["links"]
    senders = [s for s, _ in ref["links"]]
    ref_gap = np.abs(ref["navigator"][:, senders] - ref["held_links"])
    # At a grid point within rounding of an arrival the two may sit on either side of it.
    arrivals = np.array([d[0] for d in ref["deliveries"]] or [-1.0])
    near = np.abs(ref["t"][:, None] - arrivals[None, :]).min(axis=1) < 1e-9
    out["held"] = np.abs(traj.receiver_gap() - ref_gap)[~near].max()
    assert out["held"] <= TOL_NAV, out

    for layer, tol in (("ideal", TOL_NAV), ("navigator", TOL_NAV), ("real", real_tol)):
        out[layer] = np.abs(getattr(traj, layer).y[:, :, 0] - ref[layer]).max()
        assert out[layer] <= tol, out
    return out


def _check_case(net, trigger, x0, ref, channel, perturbed, real_tol):
    traj = navenv.simulate(net, trigger, x0, T_FINAL, channel=channel)
    diffs = compare(traj, ref, real_tol)
    # The comparison has power: a delay 10% off is rejected.
    wrong = navenv.simulate(net, trigger, x0, T_FINAL, channel=perturbed)
    with pytest.raises(AssertionError):
        compare(wrong, ref, real_tol)
    return traj, diffs


CASES = [
    # (uncertainty, trigger, reference trigger, D); Event(0.4, eps_low=0.2) fires at 0.2
    ("quadratic", T.Event(0.4), ("event", 0.4), 0.0137),
    ("quadratic", T.Event(0.4), ("event", 0.4), 0.05),
    ("quadratic", T.Event(0.4), ("event", 0.4), 0.2),
    ("quadratic", T.Periodic(0.5), ("periodic", 0.5), 0.0137),
    ("quadratic", T.Periodic(0.5), ("periodic", 0.5), 0.05),
    ("quadratic", T.Periodic(0.5), ("periodic", 0.5), 0.2),
    ("paper_I", T.Event(0.4), ("event", 0.4), 0.05),
    ("paper_I", T.Periodic(0.5), ("periodic", 0.5), 0.0137),
    ("quadratic", T.Event(0.4, eps_low=0.2), ("event", 0.2), 0.05),
]


@pytest.mark.parametrize(("unc", "trigger", "ref_trigger", "delay"), CASES,
                         ids=[f"{c[0]}-{c[1]!r}-D{c[3]}".replace(" ", "") for c in CASES])
# D = 0.05 exceeds the 0.036 s Event(0.4, eps_low=0.2) tolerates here: warned, and fine for this
# comparison of trajectories.
@pytest.mark.filterwarnings("ignore::navenv.channels.DelayToleranceWarning")
def test_constant_delay_matches_reference(unc, trigger, ref_trigger, delay, x0_paper):
    ref = _reference(tuple(x0_paper), unc, ref_trigger, delay)
    traj, _ = _check_case(paper(unc), trigger, x0_paper, ref, C.Delay(delay),
                          C.Delay(1.1 * delay), TOL_REAL[unc])
    # Every packet after t = 0 arrives D after it was sent, on every link.
    assert len(traj.deliveries) == len(ref["deliveries"]) > 0
    for t_arr, _, _, t_send, _ in traj.deliveries:
        assert t_arr == pytest.approx(t_send + delay, abs=1e-12)


def test_ideal_consensus_form_under_delay_matches_reference(x0_paper):
    # u_i = sum_j (yhat_{j->i} - y_i^s): the receiver's own navigator instead of its broadcast.
    ref = _reference(tuple(x0_paper), "quadratic", ("event", 0.4), 0.05, form="ideal")
    net = paper("quadratic", form="ideal")
    _check_case(net, T.Event(0.4), x0_paper, ref, C.Delay(0.05), C.Delay(0.055),
                TOL_REAL["quadratic"])


# Links not named have no delay: (3, 2) delivers at once, (2, 3) is dead.
PER_LINK = {(0, 1): 0.03, (1, 0): 0.07, (2, 1): 0.0137, (1, 2): 0.2}
INSTANT = (3, 2)
DEAD = (2, 3)  # every packet of agent 2 to agent 3 after t = 0 is lost


def test_per_link_delay_and_dead_link_match_reference(x0_paper):
    ref = _reference(tuple(x0_paper), "quadratic", ("event", 0.4), _key(PER_LINK), (DEAD,))
    lossy = C.BernoulliLoss({DEAD: 1.0})
    channel = C.Delay(PER_LINK) + lossy
    perturbed = C.Delay({k: 1.1 * v for k, v in PER_LINK.items()}) + lossy
    traj, _ = _check_case(paper("quadratic"), T.Event(0.4), x0_paper, ref, channel, perturbed,
                          TOL_REAL["quadratic"])
    by_link = {}
    for t_arr, s, r, t_send, _ in traj.deliveries:
        by_link.setdefault((s, r), []).append(t_arr - t_send)
    assert DEAD not in by_link
    assert by_link[INSTANT] and all(d == 0.0 for d in by_link[INSTANT])
    for pair, d in PER_LINK.items():
        np.testing.assert_allclose(by_link[pair], d, rtol=0, atol=1e-12)
    # Agent 3 holds agent 2's initial value throughout, in both.
    np.testing.assert_array_equal(ref["held_links"][:, ref["links"].index(DEAD)], x0_paper[2])
    assert traj.metrics()["packets_lost"] == sum(1 for t, a in traj.broadcasts if a == 2 and t > 0)


def test_reference_zero_delay_reproduces_ideal_channel(x0_paper):
    # The reference's channel path with D = 0 on every link is its original oracle.
    degree = A_LINE.sum(axis=1)
    for trigger in (("event", 0.4), ("periodic", 0.5)):
        ideal = _reference(tuple(x0_paper), "quadratic", trigger, None, None, 1.0)
        zero = _reference(tuple(x0_paper), "quadratic", trigger, 0.0, None, 1.0)
        assert zero["broadcasts"] == ideal["broadcasts"]
        assert ideal["deliveries"] == []
        assert len(zero["deliveries"]) == sum(degree[a] for t, a in zero["broadcasts"] if t > 0)
        assert all(d[0] == d[3] for d in zero["deliveries"])
        for key in ("ideal", "navigator", "real", "held", "held_links"):
            np.testing.assert_allclose(zero[key], ideal[key], rtol=0, atol=1e-12)


def report() -> None:
    """Print the largest differences of every case (the README's agreement figures):
    ``python tests/test_channels_reference.py``."""
    import warnings

    x0 = np.random.default_rng(2024).uniform(-5, 5, 4)  # conftest's x0_paper
    for unc, trigger, ref_trigger, delay in CASES:
        ref = _reference(tuple(x0), unc, ref_trigger, delay)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", C.DelayToleranceWarning)
            traj = navenv.simulate(paper(unc), trigger, x0, T_FINAL, channel=C.Delay(delay))
        diffs = compare(traj, ref, TOL_REAL[unc])
        cells = ", ".join(f"{k} {v:.1e}" for k, v in diffs.items())
        print(f"{unc:9s} {trigger!r:28s} D={delay:<7g} {cells}")


if __name__ == "__main__":
    report()
