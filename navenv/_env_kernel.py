"""Compiled per-step work of the environment core around the integrator.

:class:`navenv.env_core.NCSCore` calls :func:`finish_step` once per step, after
``navenv.simulator.advance``: the episode bookkeeping, rewards, observations and per-step info
arrays of every copy in one pass over the core's arrays. In numpy, one copy's step would be a
few hundred calls on tiny arrays, each costing far more in call overhead than in arithmetic.
This module is the implementation of those pieces (observation fields, reward, episode flags);
there is no numpy version beside it.

The arithmetic is that of the numpy expressions it replaced, operation for operation (numba
without fastmath: no reassociation, no fused multiply-add), so results are the same bit for
bit. Sums of products run in index order from 0.0, which is what ``np.einsum`` does over a
batch axis (with one copy, einsum summed contractions of length >= 3 in a SIMD order instead,
so for such networks a single env differed from copy 0 of a batched one in the last bit; now
every batch size sums alike). Two things stay in numpy because their bits are numpy's: the
thresholds (``np.exp``, ``NCSCore.eps_from_action``) and the neighbourhood reward's matrix
products (BLAS, ``NCSCore._hood_costs``).

Arrays have the batch axis (copies) last, as in ``navenv._kernel``. Outputs are (rows, B, N)
blocks with the rows listed below. The constant arguments are packed into five arrays
(``coef``, ``nb``, ``bounds``, ``ip``, ``fp``, built by ``NCSCore._compiled_args``) and passed
as one tuple ``consts``, and :func:`finish_step` takes its other arrays in tuples too: every
argument costs dispatch time on every call, and numba types a plain tuple of arrays faster
than the same arrays one by one (a named tuple slower: it is typed in Python).
"""

import math

import numba
import numpy as np

from navenv.observation import FIELDS

# Rows of the output blocks: floats (B, N) ...
FL_REWARD = 0
FL_NAV = 1  # step mean of max_i ||y_s - y_id||, capped
FL_REAL = 2  # step mean of max_i ||y - y_s||
FL_NAV_MAX = 3
FL_REAL_MAX = 4
FL_NAV_AGENT = 5  # step mean of the agent's own ||y_s - y_id||, capped
FL_TIME = 6
FL_ROWS = 7
# ... integers ...
IT_BROADCASTS = 0
IT_TOTAL = 1
IT_ROWS = 2
# ... and flags.
FG_TERMINATED = 0
FG_TRUNCATED = 1
FG_DIVERGED = 2
FG_ROWS = 3

# ``coef`` (6, N, m, W): each agent's matrices, zero-padded to W columns (sums run over the
# true sizes only); h0 is column 0 of its slot.
K_C, K_HY, K_HO, K_HN, K_HZ, K_H0 = range(6)

# ``bounds`` (2, D): the lower and upper bound of each observation entry (float64).

# ``nb`` (N, max_deg): the link of each in-neighbour slot, -1 for padding.

# Entries of ``ip``: sizes, row offsets into X (inside an agent's block) and H, episode length,
# reward settings, status codes, then the start of each observation field.
I_n = 0
I_m = 1
I_p = 2
I_D = 3  # rows of one agent's block of X
I_XS = 4  # x_s inside the block
I_ZS = 5  # z_s inside the block
I_X = 6  # x inside the block
I_OWN = 7  # rows of H
I_AGG = 8
I_TL = 9
I_HELD = 10
I_SUBSTEPS_TOTAL = 11  # max_cycles * substeps_per_decision
I_MAX_CYCLES = 12
I_BCAST_CAP = 13  # broadcasts of one agent counted in one step's reward
I_TEAM = 14  # 1: team reward, 0: neighbourhood (``hood`` given)
I_THRESHOLD = 15  # 1: threshold mode (eps_prev is recorded), 0: broadcast mode
I_ST_DIVERGED = 16
I_ST_FINISHED = 17
I_LAY = 18  # ip[I_LAY + L_*]: start of the field (ObservationLayout), -1 when absent
LAY_NAMES = tuple(f.name for f in FIELDS if f.compiled)
# The writer's slots of the fields, as compile-time constants.
(L_YS, L_US, L_LAST, L_GAP, L_TSB, L_TIME, L_TOGO, L_EPS, L_NB, L_MASK, L_YREAL) = (
    LAY_NAMES.index(n)
    for n in ("y_s", "u_s", "last_broadcast", "gap", "time_since_broadcast", "time",
              "time_to_go", "eps_prev", "neighbours", "neighbour_mask", "y_real")
)  # fmt: skip
I_SIZE = I_LAY + len(LAY_NAMES)

# Entries of ``fp``.
F_SUBSTEP = 0
F_SPAN = 1  # the decision period
F_COMM_COST = 2
F_ERROR_WEIGHT = 3
F_ERROR_CAP = 4
F_PENALTY = 5  # what the diverging step pays on top: max_cycles * worst step cost
F_SIZE = 6


def jit(**kw):
    return numba.njit(cache=True, **kw)


# Loops over agents and copies call only small helpers that take at most two arrays and return
# a scalar (a few ns a call); a helper with many array arguments, or one that writes into an
# array argument, costs 100-300 ns a call in argument passing and reference counting. So the
# (N, m, B) intermediates are computed once per call, each by its own loop.


@jit()
def _dot(A, i, k, V, row, b, size):
    """``sum_j A[i, k, j] * V[row + j, b]`` from 0.0 in index order (einsum's order)."""
    s = 0.0
    for j in range(size):
        s += A[i, k, j] * V[row + j, b]
    return s


@jit()
def outputs(X, coef, ip, block):
    """``C x`` (N, m, B) for the states at offset ``block`` of each agent's block of X
    (``ip[I_XS]``: the navigator outputs ``y_s``, ``ip[I_X]``: the real outputs ``y``)."""
    C = coef[K_C]
    N, n, m, d, B = C.shape[0], ip[I_n], ip[I_m], ip[I_D], X.shape[1]
    out = np.empty((N, m, B))
    for i in range(N):
        for k in range(m):
            for b in range(B):
                out[i, k, b] = _dot(C, i, k, X, i * d + block, b, n)
    return out


@jit()
def navigator_input(X, H, ys, coef, ip):
    """``u_s = Hy y_s + Ho own + Hn agg + h0 (+ Hz z_s)`` (N, m, B) from ``ys`` (N, m, B)."""
    Hy, Ho, Hn, Hz, h0 = coef[K_HY], coef[K_HO], coef[K_HN], coef[K_HZ], coef[K_H0]
    N, m, p, d, B = ys.shape[0], ip[I_m], ip[I_p], ip[I_D], X.shape[1]
    ys_rows = ys.reshape((N * m, B))
    out = np.empty((N, m, B))
    for i in range(N):
        own, agg, zs = ip[I_OWN] + i * m, ip[I_AGG] + i * m, i * d + ip[I_ZS]
        for k in range(m):
            for b in range(B):
                u = (_dot(Hy, i, k, ys_rows, i * m, b, m) + _dot(Ho, i, k, H, own, b, m)
                     + _dot(Hn, i, k, H, agg, b, m) + h0[i, k, 0])  # fmt: skip
                if p:
                    u = u + _dot(Hz, i, k, X, zs, b, p)
                out[i, k, b] = u
    return out


@jit()
def _clip(v, lo, hi):
    """``np.clip(v, lo, hi)`` (NaN stays NaN)."""
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


@jit()
def _bounded(v, lo, hi):
    """``np.clip(np.nan_to_num(v), lo, hi)``: the state is finite, but no NaN may ever reach an
    observation."""
    if v != v:
        return 0.0
    return _clip(v, lo, hi)


@jit()
def _write_observations(obs, copies, ys, us, y, H, kstep, eps_prev, consts):
    _, nb, bounds, ip, fp = consts
    N, m = ys.shape[0], ip[I_m]
    max_deg = nb.shape[1]
    dt = fp[F_SUBSTEP]
    lay = ip[I_LAY:]
    row = np.empty(obs.shape[2])  # one agent's observation in float64, before the bounds
    for b in copies:
        t = kstep[b] * dt
        # Time to go from the substep count, so that it is exactly 0 at the horizon.
        to_go = (ip[I_SUBSTEPS_TOTAL] - kstep[b]) * dt
        for i in range(N):
            own = ip[I_OWN] + i * m
            for k in range(m):
                row[lay[L_YS] + k] = ys[i, k, b]
                row[lay[L_US] + k] = us[i, k, b]
                row[lay[L_LAST] + k] = H[own + k, b]
                row[lay[L_GAP] + k] = ys[i, k, b] - H[own + k, b]
            row[lay[L_TSB]] = t - H[ip[I_TL] + i, b]
            row[lay[L_TIME]] = t
            row[lay[L_TOGO]] = to_go
            row[lay[L_EPS]] = eps_prev[i, b]
            for s in range(max_deg):
                real = nb[i, s] >= 0
                held = ip[I_HELD] + nb[i, s] * m
                for k in range(m):
                    # Held neighbour value minus y_s; padding slots are 0.
                    row[lay[L_NB] + s * m + k] = H[held + k, b] - ys[i, k, b] if real else 0.0
                row[lay[L_MASK] + s] = 1.0 if real else 0.0
            if lay[L_YREAL] >= 0:
                for k in range(m):
                    row[lay[L_YREAL] + k] = y[i, k, b]
            # The bounds apply in float64; the float32 cast of a value inside them stays inside.
            for c in range(row.shape[0]):
                obs[b, i, c] = _bounded(row[c], bounds[0, c], bounds[1, c])


@jit()
def observe(obs, copies, X, H, kstep, eps_prev, consts):
    """Write the observations (B, N, D) float32 of the copies listed in ``copies``."""
    coef, ip = consts[0], consts[3]
    ys = outputs(X, coef, ip, ip[I_XS])
    us = navigator_input(X, H, ys, coef, ip)
    y = outputs(X, coef, ip, ip[I_X])
    _write_observations(obs, copies, ys, us, y, H, kstep, eps_prev, consts)


@jit()
def _max(a, b):
    """``np.maximum``: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@jit()
def _grow_maxima(copies, y, ys, rho, ys_max):
    N, m = y.shape[0], y.shape[1]
    for b in copies:
        for i in range(N):
            for k in range(m):
                rho[b] = _max(rho[b], abs(y[i, k, b]))
                ys_max[b] = _max(ys_max[b], abs(ys[i, k, b]))


@jit()
def grow_maxima(copies, X, coef, ip, rho, ys_max):
    """``rho[b]`` and ``ys_max[b]`` grow to the largest |y| and |y_s| of copy ``b`` now."""
    y, ys = outputs(X, coef, ip, ip[I_X]), outputs(X, coef, ip, ip[I_XS])
    _grow_maxima(copies, y, ys, rho, ys_max)


@jit()
def _capped(e, cap):
    """``min(e, cap)``, with anything non-finite counted as ``cap``."""
    return min(e, cap) if math.isfinite(e) else cap


@jit()
def agent_costs(bcount, acc_agent, ip, fp):
    """Per agent and copy (2, N, B): capped broadcasts (float) and capped own error."""
    N, B = bcount.shape
    out = np.empty((2, N, B))
    for i in range(N):
        for b in range(B):
            out[0, i, b] = float(min(bcount[i, b], ip[I_BCAST_CAP]))
            out[1, i, b] = _capped(acc_agent[i, b] / fp[F_SPAN], fp[F_ERROR_CAP])
    return out


@jit()
def log_scale_exponent(a, out, log_lo, log_hi):
    """``log_lo + (clip(a, -1, 1) + 1) / 2 * (log_hi - log_lo)`` of ``a`` (1-D) into ``out``:
    the exponent of ``NCSCore.eps_from_action`` (numpy's expression, operation for
    operation)."""
    for j in range(a.shape[0]):
        out[j] = log_lo + (_clip(a[j], -1.0, 1.0) + 1.0) * 0.5 * (log_hi - log_lo)


@jit()
def clip_in_place(x, lo, hi):
    for j in range(x.shape[0]):
        x[j] = _clip(x[j], lo, hi)


@jit()
def first_bad_action(a, threshold):
    """``(b, i, 0)`` for the first non-finite action of ``a`` (N, B) in copy-major order, else
    ``(b, i, 1)`` for the first outside the mode's set ([-1, 1] with 1e-6 of slack, or
    {0, 1}), else ``(-1, -1, -1)``."""
    N, B = a.shape
    for b in range(B):
        for i in range(N):
            if not math.isfinite(a[i, b]):
                return b, i, 0
    for b in range(B):
        for i in range(N):
            v = a[i, b]
            if threshold:
                bad = v < -1.0 - 1e-6 or v > 1.0 + 1e-6
            else:
                bad = v != 0.0 and v != 1.0
            if bad:
                return b, i, 1
    return -1, -1, -1


@jit()
def finish_step(state, counters, eps, hood, comm, episode, out, consts):
    """Everything of one step after the integrator, for every copy; returns how many ended.

    Inputs: ``state`` = (X, H, kstep, status) and ``counters`` = (bcount, acc, acc_agent), the
    state and the counters ``advance`` filled, the step's thresholds ``eps`` (N, B) (threshold
    mode), ``hood`` (2, N, B), the neighbourhood averages of :func:`agent_costs`
    (neighbourhood reward only), and ``comm`` (B,), each copy's price of a broadcast. Updated in
    place: the bookkeeping ``episode`` = (eps_prev, step_count, total_bcast, diverged,
    truncated, rho, ys_max) and ``status`` (a copy reaching the horizon is finished). Written:
    ``out`` = (obs (B, N, D) float32, the blocks fl, it, fg (rows above), done (B,): the copies
    that ended in this step). ``consts`` = (coef, nb, bounds, ip, fp).
    """
    X, H, kstep, status = state
    bcount, acc, acc_agent = counters
    eps_prev, step_count, total_bcast, diverged, truncated, rho, ys_max = episode
    obs, fl, it, fg, done = out
    coef, ip, fp = consts[0], consts[3], consts[4]
    N, B = bcount.shape
    span, cap = fp[F_SPAN], fp[F_ERROR_CAP]
    ew = fp[F_ERROR_WEIGHT]
    ended = 0
    for b in range(B):
        cc = comm[b]
        live = not (diverged[b] or truncated[b])  # the copy took this step
        if live:
            step_count[b] += 1
            if ip[I_THRESHOLD]:
                for i in range(N):
                    eps_prev[i, b] = eps[i, b]
        diverged_now = live and status[b] == ip[I_ST_DIVERGED]
        if diverged_now:
            diverged[b] = True
        # Step means of max_i ||y_s - y_id|| and of max_i ||y - y_s||; the kernel keeps them
        # finite, the cap keeps the reward bounded.
        e_nav = _capped(acc[0, b] / span, cap)
        e_real = acc[1, b] / span
        team_cost = 0.0
        if ip[I_TEAM]:
            # Broadcast counts are whole numbers, so this sum is exact in any order.
            total = 0.0
            for i in range(N):
                total += float(min(bcount[i, b], ip[I_BCAST_CAP]))
            team_cost = cc * (total / N) + ew * e_nav
        for i in range(N):
            total_bcast[i, b] += bcount[i, b]
            if ip[I_TEAM]:
                r = -team_cost
            else:
                r = -(cc * hood[0, i, b] + ew * hood[1, i, b])
            # A diverged episode pays a full episode at the worst step cost on top of what it
            # paid, so its return is below that of any episode that runs to the horizon.
            if diverged_now:
                r = r - fp[F_PENALTY]
            if not live:
                r = 0.0
            fl[FL_REWARD, b, i] = r
            fl[FL_NAV, b, i] = e_nav
            fl[FL_REAL, b, i] = e_real
            # Maxima over the step's substep grid (the means above are trapezoid averages).
            fl[FL_NAV_MAX, b, i] = acc[2, b]
            fl[FL_REAL_MAX, b, i] = acc[3, b]
            fl[FL_NAV_AGENT, b, i] = _capped(acc_agent[i, b] / span, cap)
            fl[FL_TIME, b, i] = kstep[b] * fp[F_SUBSTEP]
            it[IT_BROADCASTS, b, i] = bcount[i, b]
            it[IT_TOTAL, b, i] = total_bcast[i, b]
        truncated_now = live and not diverged_now and step_count[b] >= ip[I_MAX_CYCLES]
        if truncated_now:
            truncated[b] = True
            status[b] = ip[I_ST_FINISHED]
        for i in range(N):
            fg[FG_TERMINATED, b, i] = diverged[b]
            fg[FG_TRUNCATED, b, i] = truncated[b]
            fg[FG_DIVERGED, b, i] = diverged[b]
        done[b] = diverged_now or truncated_now
        ended += done[b]
    copies = np.arange(B)
    ys, y = outputs(X, coef, ip, ip[I_XS]), outputs(X, coef, ip, ip[I_X])
    us = navigator_input(X, H, ys, coef, ip)
    _write_observations(obs, copies, ys, us, y, H, kstep, eps_prev, consts)
    # The a-posteriori bound uses the largest |y| and |y_s| seen in the episode.
    _grow_maxima(copies, y, ys, rho, ys_max)
    return ended
