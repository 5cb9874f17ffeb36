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

All candidates of all episodes run as one batch of copies on the batched core.

Under a random channel (``navenv.channels``) a copied state would carry the episode's own future
channel draws (every draw is a hash of the copy's channel seed and a packet counter), and a
planner that read them would be clairvoyant. So each rollout gets a fresh channel seed from the
planner's own stream: ``samples`` futures per candidate, the same ``samples`` seeds for every
candidate of an episode (common random numbers, so that candidates differ by their actions, not
by their luck). A forced packet is numbered apart from the base's (:meth:`RolloutPlanner.
_number_apart`), so that it does not shift the fates of the packets after it. The kernel decides
a packet's loss when it is sent, so the state would also tell a lost packet from one in flight,
which no observer can until it fails to arrive; with ``causal`` (the default) each rollout
re-draws the fate of every link's latest packet still in flight (:meth:`RolloutPlanner.
_redraw_in_flight`; channels of constant delays and Bernoulli losses). The candidate with the
lowest mean cost is taken where its paired improvement over *follow* clears ``z`` standard
errors (:meth:`RolloutPlanner.screen`). The sampled mean is an estimate, so under a channel the
rollout is no longer guaranteed to beat its base. What the planner knows beyond a causal
full-state observer is the fate of acknowledgements in flight, which only the acknowledgement
fields and a re-sending base read.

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
from dataclasses import dataclass

import numpy as np

from agents.base import NativeBase, Policy
from navenv.errors import InvalidArgumentError
from navenv import _build
from navenv.simulator import BatchState, Counters, advance, channel_rows
from train.evaluate import EVAL_SEED, add_env_arguments, env_kwargs_from_args, evaluate
from train.families import FAMILIES
from train.files import atomic_write_text, json_default
from train.front import default_front_path, env_key, front_digest, load_front

__all__ = ["RolloutPlanner", "base_for", "candidates", "hold_rows", "lam_for_rate", "main",
           "planner_name"]

#: What a candidate does with one agent for one decision period.
FOLLOW, BROADCAST, HOLD, BROADCAST_HOLD = 0, 1, 2, 3
#: What the receivers of a forced broadcast's agent held (:meth:`RolloutPlanner._tally_forced`).
FORCED_KINDS = ("current", "in_flight", "lost", "lost_recent")
#: Keys the planner's stream of rollout channel seeds apart from every other stream.
_STREAM = 0x504C414E
#: Where the packet numbers of forced broadcasts start in a rollout (the kernel hashes a
#: packet's number modulo 2**32; no run sends 2**31 packets on a link).
_APART = 2**31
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
                 broadcast_hold: bool = False, samples: int = 1, z: float = 0.0,
                 causal: bool = True, threads: int = 2, name: str | None = None) -> None:
        from navenv.triggers import make_trigger

        if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
            raise InvalidArgumentError(
                f"samples: expected a positive int (channel futures per candidate), got "
                f"{samples!r}")

        self.base = make_trigger(base)
        self._hold_rows = hold_rows(self.base) if hold or broadcast_hold else ()
        self.lam = float(lam)
        self.hold = bool(hold)
        self.broadcast_hold = bool(broadcast_hold)
        self.max_changed = max_changed
        self.threads = int(threads)
        if not (isinstance(z, int | float | np.floating) and math.isfinite(z) and z >= 0) or (
                isinstance(z, bool)):
            raise InvalidArgumentError(
                f"z: expected a finite number >= 0 (standard errors of the paired improvement "
                f"a candidate must clear), got {z!r}")
        if z > 0 and samples < 2:
            raise InvalidArgumentError(
                f"z: a standard error needs samples >= 2 (channel futures), got samples="
                f"{samples}")
        self.samples = int(samples)
        self.z = float(z)
        self.causal = bool(causal)
        self.name = name or planner_name(self.lam, hold, broadcast_hold, self.samples, self.z)
        self._held = None
        self._rng = np.random.default_rng([_STREAM, 0])
        self.decisions = 0
        #: Under a channel, the forced broadcasts by what their agent's receivers held at the
        #: decision instant (:meth:`_tally_forced`).
        self.forced = dict.fromkeys(FORCED_KINDS, 0)

    def bind(self, env):
        """Bind to ``env`` and build the candidates; returns ``self``."""
        super().bind(env)
        core = self._core
        if core.cfg.channel is None and self.samples > 1:
            raise InvalidArgumentError(
                f"samples: the ideal channel is deterministic, so every future of a candidate "
                f"is the same; use samples=1 there, got {self.samples}")
        self._in_flight = None
        if core.cfg.channel is not None and self.causal:
            self._in_flight = _in_flight_model(core.cfg.channel.tables(core.network))
        self.cands = candidates(core.N, self.hold, self.max_changed, self.broadcast_hold)
        trig_rows = core._trig_rows
        self._rows_per_agent = trig_rows // core.N
        return self

    def reset(self, seed=None) -> None:
        """Start a new episode batch (no held threshold to restore); ``seed`` reseeds the
        stream of the rollouts' channel seeds."""
        self._held = None
        if seed is not None:
            self._rng = np.random.default_rng([_STREAM, int(seed)])

    def _act(self, obs, state):
        idx, cost = self.sample_costs()
        return self.decide(idx, self.screen(cost))

    def screen(self, cost: np.ndarray) -> np.ndarray:
        """Mean costs (copies, C) from sampled ones (copies, C, samples), with ``inf`` for
        every candidate but *follow* whose paired improvement over *follow* (the same futures)
        does not clear ``z`` standard errors: the minimum of many noisy means is biased low,
        and without the screen the planner takes whichever candidate met the luckiest
        futures."""
        mean = cost.mean(axis=2)
        if self.z <= 0:
            return mean
        with np.errstate(invalid="ignore"):
            d = cost - cost[:, :1]
            se = d.std(axis=2, ddof=1) / math.sqrt(cost.shape[2])
            keep = d.mean(axis=2) < -self.z * se
        keep[:, 0] = True
        return np.where(keep, mean, np.inf)

    def candidate_costs(self) -> tuple[np.ndarray, np.ndarray]:
        """The live copies ``idx`` of the bound core and, for each, the cost ``error + lam *
        rate`` over the episode of every candidate (len(idx), C): the candidate for one decision
        period, then the base to the horizon (``inf`` where the rollout diverged); under a
        channel the mean over the sampled futures (:meth:`sample_costs`)."""
        idx, cost = self.sample_costs()
        return idx, cost.mean(axis=2)

    def sample_costs(self) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`candidate_costs`, one cost per sampled future: (len(idx), C, samples)."""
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
            return idx, np.zeros((0, C, self.samples))
        # Episodes are in step: all live copies have the same number of steps left.
        left = int(steps_left[live].max())
        K = self.samples
        tiled = _tile(st, idx, C * K)
        if tiled.CI is not None:
            # Fresh channel futures, shared by the candidates of an episode.
            seeds = self._rng.integers(0, 2**32, size=(len(idx), 1, K))
            tiled.CI[0] = np.broadcast_to(seeds, (len(idx), C, K)).ravel()
            if self._in_flight is not None:
                self._redraw_in_flight(tiled, len(idx), C, K)
        # (len(idx) C K, N): episode-major, then candidate, then sample
        cand = np.tile(np.repeat(self.cands, K, axis=0), (len(idx), 1))
        force = np.ascontiguousarray(_broadcasts(cand).T)
        saved = self._apply_hold(tiled, _holds(cand))
        shifted = self._number_apart(tiled, force)
        c1 = Counters.zeros(N, tiled.B)
        advance(core.network, tiled, nsub, cfg.substep, self.base, force=force, counters=c1,
                xmax=cfg.divergence_bound, threads=self.threads)  # fmt: skip
        if saved is not None:
            tiled.Q[saved[0]] = saved[1]
        _number_back(tiled, shifted)
        c2 = Counters.zeros(N, tiled.B)
        if left > 1:
            advance(core.network, tiled, (left - 1) * nsub, cfg.substep, self.base,
                    counters=c2, xmax=cfg.divergence_bound, threads=self.threads)  # fmt: skip
        T = cfg.horizon
        err = (c1.acc[0] + c2.acc[0]) / T
        rate = (c1.bcount.sum(axis=0) + c2.bcount.sum(axis=0)) / (N * T)
        cost = np.where(tiled.status == 0, err + self.lam * rate, np.inf)
        return idx, cost.reshape(len(idx), C, K)

    def _redraw_in_flight(self, tiled: BatchState, n: int, C: int, K: int) -> None:
        """Give the latest packet of every link that is still in flight a fate of each
        rollout's own (its ``n`` episodes x ``C`` candidates x ``K`` futures, a draw shared by
        the candidates of an episode and future).

        The kernel decides a packet's loss when it is sent: a lost packet is never queued, so
        the state tells a lost packet from one in flight before any receiver could. A causal
        observer knows only that the packet was sent. So, in each rollout, the link's latest
        packet, if it is due after the instant (:meth:`_Latest.unsettled`), is queued (arriving
        one delay after it was sent, with the sender's value) with probability ``1 - p`` and
        absent otherwise, whatever became of it in the episode. Only the latest packet: an
        earlier one still on its way on the same link (two sends within one delay) keeps the
        episode's fate, since a lost one's value is nowhere in the state."""
        delay, p = self._in_flight
        L = _latest_packets(tiled, self._core.network, self._core.cfg.substep)
        E, cap, B = L.rows.E, L.rows.cap, tiled.B
        hd, ln, tl, queued = L.head, L.length, L.last_sent, L.queued
        arrival, sent, value = L.arrival, L.sent, L.value
        window = L.unsettled(delay[:, None]) & (queued | L.stale)
        u = self._rng.random((n, 1, K, E))
        lost = (np.broadcast_to(u, (n, C, K, E)).reshape(B, E).T < p[:, None])
        drop = window & queued & lost
        add = window & ~queued & ~lost & (ln < cap)
        e_add, b_add = np.nonzero(add)
        slot = (hd + ln)[e_add, b_add] % cap
        arrival[e_add, slot, b_add] = tl[e_add, b_add] + delay[e_add]
        sent[e_add, slot, b_add] = tl[e_add, b_add]
        value[e_add, slot, :, b_add] = L.own[e_add, :, b_add]
        ln = ln - drop + add
        tiled.CI[L.rows.ints("length")] = ln
        head = np.take_along_axis(arrival, hd[:, None], axis=1)[:, 0]
        tiled.CF[L.rows.floats("next")] = np.where(ln > 0, head, np.inf).min(axis=0)

    def _number_apart(self, tiled: BatchState, force: np.ndarray):
        """Under a channel, number each forced packet apart from the packets the base sends.

        A packet's fate is drawn by its number on its link, so without this a forced packet
        would take the fate of the base's next packet and shift every later one: candidates
        that force a broadcast would meet other futures than *follow* from then on, and the
        choice would go by luck. Numbered apart (``+ _APART`` for the decision period, then
        back), the packets after it meet the fates their numbers meet in the other candidates.
        Acknowledgements are numbered as they come: a delivered forced packet shifts the fates
        of the later acks on its link, which only bases that read acks feel.
        Returns the count rows and the forced links (E, copies) to shift back, or None."""
        if tiled.CI is None or not force.any():
            return None
        rows = channel_rows(tiled, self._core.network).ints("count")
        forced = force[self._core.network.graph.src].astype(np.int64)  # (E, copies)
        tiled.CI[rows] += _APART * forced
        return rows, forced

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
        if core.state.CI is not None:
            self._tally_forced(actions)
        self._hold_now(core.state, idx, _holds(chosen))
        self.decisions += len(idx)
        return actions

    def _tally_forced(self, actions: np.ndarray) -> None:
        """Count the forced broadcasts ``actions`` (B, N) by what the agent's receivers held:
        some latest packet was lost (``lost``; ``lost_recent`` of those would still have been
        on their way at the channel's largest delay, so no observer could know yet), else some
        wait for a packet in flight (``in_flight``), else all hold its latest value
        (``current``)."""
        core = self._core
        net = core.network
        L = _latest_packets(core.state, net, core.cfg.substep)
        src = np.asarray(net.graph.src)
        lost_link = L.stale & ~L.queued
        recent_link = lost_link & L.unsettled(core.cfg.channel.max_delay)
        per_agent = np.zeros((3, core.N, core.B), dtype=bool)
        for k, links in enumerate((lost_link, recent_link, L.queued)):
            np.logical_or.at(per_agent[k], src, links)
        lost, recent, fly = per_agent
        forced = actions.T.astype(bool)
        self.forced["lost"] += int((forced & lost).sum())
        self.forced["lost_recent"] += int((forced & recent).sum())
        self.forced["in_flight"] += int((forced & fly & ~lost).sum())
        self.forced["current"] += int((forced & ~fly & ~lost).sum())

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


@dataclass
class _Latest:
    """Each link's latest packet in a state with a channel, (E, B) unless said."""

    rows: object  # simulator.ChannelRows
    t: np.ndarray  # (B,) the copies' time
    last_sent: np.ndarray  # when the link's sender last broadcast
    own: np.ndarray  # (E, m, B) that broadcast's value
    stale: np.ndarray  # the receiver holds another value
    queued: np.ndarray  # the latest packet is in flight (the last one queued)
    head: np.ndarray
    length: np.ndarray
    sent: np.ndarray  # (E, cap, B) the queue's send times
    arrival: np.ndarray  # (E, cap, B) and arrival times
    value: np.ndarray  # (E, cap, m, B) and values
    tol: float = 0.0  # the kernel's time tolerance: a packet due by t + tol has been delivered

    def unsettled(self, delay) -> np.ndarray:
        """Where the latest packet, sent ``delay`` ago or later, would still be on its way: due
        after the instant by the kernel's own test (it delivers what is due by ``t + tol``, so
        a packet sent one decision period ago with a delay of one period is settled)."""
        return self.last_sent + delay > self.t[None] + self.tol


def _latest_packets(st: BatchState, net, substep: float) -> _Latest:
    """Where each link's latest packet is: delivered, in flight or lost. The queue arrays are
    views into ``st`` (its channel rows are C-contiguous, as :func:`_tile` makes them), so a
    write to them is a write to the state."""
    rows = channel_rows(st, net)
    E, cap, m, B = rows.E, rows.cap, rows.m, st.B
    src = np.asarray(net.graph.src)
    o_own, _, o_tl, _, o_held = _build.pure.held_offsets(net.N, m, net.local_size)
    tl = st.H[o_tl + src]
    own = st.H[o_own:o_own + net.N * m].reshape(net.N, m, B)[src]
    stale = (st.H[o_held:o_held + E * m].reshape(E, m, B) != own).any(axis=1)
    hd, ln = st.CI[rows.ints("head")], st.CI[rows.ints("length")]
    sent = st.CF[rows.floats("sent")].reshape(E, cap, B)
    last = (hd + ln - 1) % cap
    queued = (ln > 0) & (np.take_along_axis(sent, last[:, None], axis=1)[:, 0] == tl)
    return _Latest(rows, st.kstep * substep, tl, own, stale, queued, hd, ln, sent,
                   st.CF[rows.floats("arrival")].reshape(E, cap, B),
                   st.CF[rows.floats("value")].reshape(E, cap, m, B),
                   _build.pure.TIME_TOL_REL * substep)  # fmt: skip


def _number_back(tiled: BatchState, shifted) -> None:
    """Undo :meth:`RolloutPlanner._number_apart` after the decision period: the forced packet
    took one number of its own range, so the link's next packet takes the number it would have
    taken without it."""
    if shifted is not None:
        tiled.CI[shifted[0]] -= (_APART + 1) * shifted[1]


def _in_flight_model(tables: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Per link, the constant delay and the loss probability of a channel made of constant
    delays and Bernoulli losses (its ``Channel.tables``), what
    :meth:`RolloutPlanner._redraw_in_flight` needs."""
    from navenv._kernel import CH_BERNOULLI, CH_DELAY

    table, cpar = tables
    delay = np.zeros(cpar.shape[1])
    keep = np.ones(cpar.shape[1])
    for code, r, _ in table:
        if code == CH_DELAY:
            delay = delay + cpar[r]
        elif code == CH_BERNOULLI:
            keep = keep * (1.0 - cpar[r])
        else:
            raise InvalidArgumentError(
                "causal: re-drawing the fate of the packets in flight needs a channel of "
                "constant delays and Bernoulli losses (delay:D+bernoulli:P); pass causal=False "
                "(python -m train.planner --known-in-flight) to let the planner know their fate")
    return delay, 1.0 - keep


def _broadcasts(cand: np.ndarray) -> np.ndarray:
    """Where a candidate broadcasts at the decision instant."""
    return (cand == BROADCAST) | (cand == BROADCAST_HOLD)


def _holds(cand: np.ndarray) -> np.ndarray:
    """Where a candidate holds the base for the period (after its broadcast, if any)."""
    return (cand == HOLD) | (cand == BROADCAST_HOLD)


def planner_name(lam: float, hold: bool = False, broadcast_hold: bool = False,
                 samples: int = 1, z: float = 0.0) -> str:
    """The planner's policy name at price ``lam`` with its extra candidates (and its channel
    futures per candidate and their screen)."""
    return f"planner:{lam:.4g}" + ("+hold" if hold else "") + (
        "+bhold" if broadcast_hold else "") + (f"x{samples}" if samples > 1 else "") + (
        f"z{z:g}" if z > 0 else "")


def _tile(st: BatchState, idx: np.ndarray, C: int) -> BatchState:
    """Copies ``idx`` of ``st``, each repeated C times (episode-major), as a new state."""
    rep = np.repeat(idx, C)
    chan = {} if st.chan is None else {
        "chan": st.chan, "CF": np.ascontiguousarray(st.CF[:, rep]),
        "CI": np.ascontiguousarray(st.CI[:, rep])}  # fmt: skip
    return BatchState(
        np.ascontiguousarray(st.X[:, rep]), np.ascontiguousarray(st.H[:, rep]),
        np.ascontiguousarray(st.Q[:, rep]), st.kstep[rep].copy(), st.status[rep].copy(),
        st.trig_rows, st.terms, **chan,
    )


# -- bases and prices --------------------------------------------------------------------------
def base_for(data: dict, lam: float) -> dict:
    """The tuned front's native point with the lowest training ``error + lam * rate``."""
    pts = [e for e in data["curves"]["tuned"] if e["policy"].endswith("@native")]
    if not pts:
        raise InvalidArgumentError(
            "planner: the front file has no native point to roll out (its rules are all "
            "held at decision instants, such as the gated re-sender); give --front a front "
            "with native points, e.g. the lossy front before the gated rule: git show "
            "1b85111:train/fronts/paper_channel.json > native.json")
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
        hold: bool = False, max_changed=None, broadcast_hold: bool = False, samples: int = 1,
        z: float = 0.0, causal: bool = True, threads: int = 2, progress=None) -> dict:
    """The planner at each price of ``lams`` and the tuned envelope, evaluated on the same
    episodes; per price: the planner's metrics, its base's, and the paired difference to the
    envelope at the planner's rate."""
    from train.tune import front_results

    planners, bases = [], []
    for lam in lams:
        b = base_for(data, lam)
        bases.append(b["policy"])
        planners.append(RolloutPlanner(_trigger_of(b), lam, hold=hold, max_changed=max_changed,
                                       broadcast_hold=broadcast_hold, samples=samples,
                                       z=z, causal=causal, threads=threads))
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
            "agent_decisions": p.decisions * p.binding.N, "forced": dict(p.forced),
            "rate": r["broadcast_rate"], "error": r["nav_ideal_error_mean"],
            "return": r["return_mean"], "base_rate": rb["broadcast_rate"],
            "base_error": rb["nav_ideal_error_mean"], "base_return": rb["return_mean"],
            "cost": float(np.mean(_cost(r, lam))), "base_cost": float(np.mean(_cost(rb, lam))),
            "envelope_difference": d,
            "per_episode": {"nav_ideal_error_mean": r["per_episode"]["nav_ideal_error_mean"],
                            "broadcast_rate": r["per_episode"]["broadcast_rate"]},
        })  # fmt: skip
    return {"episodes": episodes, "seed": seed, "hold": hold,
            "broadcast_hold": broadcast_hold, "samples": samples, "z": z,
            "causal": causal, "rows": rows,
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
    for row in out["rows"]:
        f = row.get("forced", {})
        if sum(f.values()):
            n = f["current"] + f["in_flight"] + f["lost"]
            lines.append(
                f"{row['planner']}: {n} forced broadcasts in {row['agent_decisions']} "
                f"agent-decisions; "
                f"their receivers held the latest value {f['current']}, waited for a packet in "
                f"flight {f['in_flight']}, had lost the latest packet {f['lost']} (of which "
                f"sent less than the largest delay ago: {f['lost_recent']})")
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
    ap.add_argument("--samples", type=int, default=None,
                    help="channel futures per candidate, each from a fresh channel seed "
                    "(default 1 on the ideal channel, 16 under --channel)")
    ap.add_argument("--z", type=float, default=None,
                    help="under --channel, take a candidate other than following the base only "
                    "where its paired improvement clears this many standard errors (default 2)")
    ap.add_argument("--known-in-flight", action="store_true",
                    help="under --channel, let the rollouts keep the episode's own fate of the "
                    "packets in flight (default: each rollout re-draws it, as a causal observer "
                    "would have to)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", metavar="PATH", help="write the rows as JSON")
    ap.add_argument("--write", nargs="?", const="", metavar="PATH",
                    help="write the planner's front file read by the main job (default "
                    "train/fronts/<scenario>_planner.json)")
    args = ap.parse_args(argv)
    env_kwargs = env_kwargs_from_args(args)
    if not env_kwargs.get("channel"):
        extra = [flag for flag, given in (("--samples", args.samples not in (None, 1)),
                                          ("--z", bool(args.z)),
                                          ("--known-in-flight", args.known_in_flight)) if given]
        if extra:
            ap.error(f"{', '.join(extra)}: only under --channel (the ideal channel has one "
                     f"future per candidate)")
    samples = args.samples if args.samples is not None else (
        16 if env_kwargs.get("channel") else 1)
    z = args.z if args.z is not None else (2.0 if samples > 1 else 0.0)
    data = load_front(args.front or default_front_path(env_kwargs), env_kwargs)
    lams = args.lams or [lam_for_rate(data, r) for r in args.rates]
    out = run(env_kwargs, data, lams, episodes=args.episodes, hold=args.hold,
              max_changed=args.max_changed, broadcast_hold=args.broadcast_hold,
              samples=samples, z=z, causal=not args.known_in_flight, threads=args.threads,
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
