"""The one implementation of the dynamics: a batched RK4 integrator with event location.

Everything here works on plain arrays with the batch axis (environment copies) innermost, so the
inner loops over copies vectorise. The module is loaded twice (see ``navenv._build``): compiled by
numba (``cache=True``, no fastmath, so no reassociation and no fused multiply-add) and as plain
Python, which is the same source and runs only when a user-supplied Python callable has to be
called from inside the integration. Do not import this module directly; use ``navenv._build``.

Layout (rows x copies), N agents with n states, m outputs/inputs, p controller states, E links:

``X``: continuous state, agent-major: agent ``i`` owns rows ``i d .. i d + d - 1`` holding its
    stacked state ``[x_id | z_id | x_s | z_s | xhat | zeta | eta | x]`` (ideal model, navigator,
    DOB predictor and filter states, real plant; ``local_offsets``).
``H``: discrete state ``[own (N m) | agg (N m) | tlast (N) | cvec (N d) | held (E m) |
    acked (N)]`` (``held_offsets``, ``acked_row``): the value each agent sent last, the weighted
    sum of held neighbour values per receiver, the last broadcast time, each agent's constant
    input from those values, the value held on each directed link, and (a channel with
    acknowledgements) when the agent's latest value will be acknowledged on all its out-links.
``Q``: per-copy parameters: the trigger's rows first (its parameters per agent, and the dynamic
    trigger's internal variable), then the uncertainty's draws.
``CF``, ``CI``: the channel's per-copy state (``channel_offsets``), zero rows for the ideal
    channel: packets in flight on each link (value, arrival and send time, a ring buffer per
    link), the send time of each held value, the next arrival, and the counters.
"""

import math
from collections import namedtuple

import numpy as np

_PURE = globals().get("_PURE_PYTHON", False)
if not _PURE:
    import numba

    # NUMBA_DISABLE_JIT=1 (debugging): numba's decorators return plain functions, and the
    # intrinsics below cannot run as Python: the compiled build is then the plain one too.
    _PURE = bool(numba.config.DISABLE_JIT)

if _PURE:

    def jit(**_kw):
        return lambda f: f

    def _step_at(address):  # the plain build never calls a generated step
        return None

    _batch_step_at = _step_at

    def _rule_at(address):
        """A plug-in's Python form (the plain build calls it where the compiled build calls
        the C address): a trigger rule, or an uncertainty term (``_unc_at``)."""
        from navenv._callbacks import python_form_at

        return python_form_at(address)

    _unc_at = _rule_at

    def _borrowed(a):
        return a

    def _ptr(a):  # the plain build's rules take the arrays themselves
        return a

else:
    import numba
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    from navenv import _numba_inline

    # Before anything here compiles: numba's inliner copies a callee's IR in quadratic time.
    _numba_inline.apply()

    def jit(**kw):
        return numba.njit(**{"cache": True, **kw})

    _F64P = types.CPointer(types.float64)
    _I64P = types.CPointer(types.int64)
    # A generated single-copy step (navenv._codegen): step(t0, h, X, Xout, H, Q, q_rows, W,
    # terms, dims, indptr, src, w), Xout = one RK4 step of one copy.
    STEP_SIGNATURE = types.void(types.float64, types.float64, _F64P, _F64P, _F64P, _F64P,
                                types.int64, _F64P, _I64P, _I64P, _I64P, _I64P, _F64P)
    # A generated batched step: step(t (B), h, X, Xout, H, Q, q_rows, B, terms, scratch, b0,
    # nb), Xout[:, b0:b0 + nb] = one RK4 step of those copies; scratch: block_rows x BLOCK.
    BATCH_STEP_SIGNATURE = types.void(_F64P, types.float64, _F64P, _F64P, _F64P, _F64P,
                                      types.int64, types.int64, _I64P, _F64P, types.int64,
                                      types.int64)

    def _function_at(signature):
        @intrinsic
        def at(typingctx, address):
            fty = types.FunctionType(signature)

            def codegen(context, builder, sig, args):
                fn = cgutils.create_struct_proxy(fty)(context, builder)
                vp = context.get_value_type(types.voidptr)
                fn.c_addr = builder.inttoptr(args[0], vp)
                fn.py_addr = cgutils.get_null_value(vp)
                fn.jit_addr = cgutils.get_null_value(vp)
                return fn._getvalue()

            return fty(types.int64), codegen

        return at

    # The generated step at a C address, as a callable. The kernel takes the address (an
    # integer) rather than the cfunc object, whose typing costs ~40 µs of Python per call.
    _step_at = _function_at(STEP_SIGNATURE)
    _batch_step_at = _function_at(BATCH_STEP_SIGNATURE)
    # A plug-in trigger's rule or derivative (navenv.triggers.Plugin): f(signals, params), the
    # N_SIGNALS signals of one agent and its PLUGIN_PARAMS parameters.
    RULE_SIGNATURE = types.float64(_F64P, _F64P)
    _rule_at = _function_at(RULE_SIGNATURE)
    # A compiled uncertainty term (navenv.uncertainty.Compiled): term(t, y (N m), params,
    # out (N n)) writes Delta_i(t, y)_r of one copy into out.
    UNC_SIGNATURE = types.void(types.float64, _F64P, _F64P, _F64P)
    _unc_at = _function_at(UNC_SIGNATURE)

    @numba.njit(inline="always")
    def _ptr(a):
        # The data pointer of a contiguous array, for a C callback.
        return a.ctypes

    @intrinsic
    def _borrowed(typingctx, arr):
        """``arr`` without its reference count (a view whose memory the caller keeps alive).

        Every array a kernel function receives or takes from a tuple is incref'd and decref'd,
        an atomic operation each; for one copy (B = 1) those outnumber the arithmetic (about half
        of ``trigger_phi``'s cost). ``advance``'s arguments live in the caller for the whole
        call, so the kernel works on borrowed views of them."""

        def codegen(context, builder, sig, args):
            ary = context.make_array(sig.args[0])(context, builder, value=args[0])
            ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
            ary.parent = cgutils.get_null_value(ary.parent.type)
            return ary._getvalue()

        return arr(arr), codegen


#: The network as the kernel reads it (``Network.packed.net``), every field an array:
#: ``M_*`` and ``P_*`` the nonzeros (row, column, value) of each agent's own loop ``M_i`` and of
#: its coupling to the neighbour sums ``P_i``; ``c_out``, ``c_base``, ``c_val`` the nonzeros of
#: the output maps (output row, state row, value) and ``C`` (N, m, n) the maps themselves;
#: ``indptr``, ``src``, ``w`` the in-links of each receiver (CSR: sender and weight);
#: ``out_ptr``, ``out_link`` the out-links of each sender (CSR over the link index); ``R``, ``k``
#: the affine map from held values to each agent's constant input (``_refresh_constant``);
#: ``plant_rows`` the rows of the real plants in X. A named tuple has the layout of the
#: positional tuple it replaces, so the kernel's code does not change (the entry points take it
#: as a plain tuple: see below).
KernelNet = namedtuple("KernelNet", "M_row M_col M_val P_row P_col P_val c_out c_base C indptr src w out_ptr out_link R k c_val plant_rows")

# The other groups of the integrator's arguments. The compiled entry points take each (and the
# network) as a plain tuple in its field order, and ``_borrow`` names it: numba types a named
# tuple argument in Python, about 3 µs per argument and call, a plain one in C (an env step calls
# the integrator once).

#: The copies' state (layout above): ``X``, ``H``, ``Q``, and per copy ``kstep`` (substeps since
#: t = 0) and ``status`` (ST_RUNNING or ST_DIVERGED).
State = namedtuple("State", "X H Q kstep status")
#: What a call writes besides the state (``advance``): ``bcount`` the broadcasts, ``acc`` and
#: ``acc_agent`` the errors' integrals, maxima and last values, ``rec`` the recorded states and
#: ``ev`` the events, ``ev_count`` (1,) their count.
Outputs = namedtuple("Outputs", "bcount acc acc_agent rec ev ev_count")
#: The channel: its tables ``chan`` = (component table, per-link parameters, [buffer capacity,
#: acknowledgements, reverse link of each link]) and its per-copy state ``CF``, ``CI``
#: (``channel_offsets``; zero rows: the ideal channel).
Channel = namedtuple("Channel", "chan CF CI")
#: The work arrays of a call (``_setup``): ``Xn`` a stepped state, ``K`` its RK4 stages, ``Xs``,
#: ``W``, ``ts`` and ``tb`` rk4's stage state, workspace and times and the pieces' start times,
#: ``scr`` the generated batched step's block; for the trigger and the event locator ``PHI``
#: (N, B) the trigger functions, ``G`` (7, B) scratch, ``tt`` (B) the instants they are taken
#: at, ``ok`` (B) the finite check, ``cand`` (N) the candidate agents, ``every`` = arange(N)
#: and ``Kn`` (5, n + p) a navigator's stages.
Scratch = namedtuple("Scratch", "Xn K Xs W ts tb scr PHI G tt ok cand every Kn")
#: The network's generated steps as callables (single-copy and batched) and ``fast_on``, which
#: one runs (``advance``).
Steps = namedtuple("Steps", "fast batch fast_on")


# Trigger kinds (navenv.triggers maps its classes onto these).
TRIG_NONE = 0
TRIG_PERIODIC = 1
TRIG_EVENT = 2
TRIG_DECAYING = 3
TRIG_STATE = 4
TRIG_CENTRAL = 5
TRIG_COMBINED = 6
TRIG_DYNAMIC = 7
# A compiled rule called through its C address (trig[3]); with an internal state, its
# derivative's address is trig[4] (0: none). Rows of Q per agent: PLUGIN_PARAMS parameters, then
# the state at the start of the current piece and at the end of the piece being tried (as the
# dynamic trigger's eta).
TRIG_PLUGIN = 8
PLUGIN_PARAMS = 6
PLUGIN_STATE = 6
PLUGIN_TRIAL = 7
PLUGIN_ROWS = 8
# The signals a plug-in's rule and derivative read, by index (``navenv.triggers.PLUGIN_SIGNALS``
# names them): time, the gap's inf-norm, the time since the broadcast, ||(Lap yhat)_i||_inf, the
# gap's squared 2-norm, the held spread sum_j a_ij ||yhat_i - yhat_(j->i)||_2^2, the weighted
# degree, 1 if the latest value is acknowledged on every out-link by now (always, without
# acknowledgements) else 0, and the internal state.
SIG_T = 0
SIG_GAP = 1
SIG_SINCE = 2
SIG_LAP = 3
SIG_GAP_SQ = 4
SIG_SPREAD = 5
SIG_DEGREE = 6
SIG_ACKED = 7
SIG_STATE = 8
N_SIGNALS = 9
# The event rule with re-sending: rows eps, timeout, sigma per agent (threshold
# eps + sigma ||(Lap yhat)_i||_inf); it reads the acknowledgements.
TRIG_RESEND = 9
RESEND_ROWS = 3

# Rows of Q per agent for TRIG_DYNAMIC: the parameters c0, sigma, theta, beta, delta, eta0, then
# the internal variable eta at the start of the current piece and at the end of the piece being
# tried (``_dynamic_eta`` writes the latter, ``_accept_state`` makes it the former), then a
# cache of the five exponentials of a piece, which depend only on beta h: the beta h they were
# taken at (DYN_BEH; -1 for none yet), exp(-beta h (1 - x_k)) at the four Gauss-Legendre nodes
# and exp(-beta h). Pieces are whole substeps nearly always, so the cache spares five exp calls
# per agent and substep (a quarter of the rule's time, its loops vectorised) and gives the same
# numbers.
DYN_ROWS = 14
DYN_ETA = 6
DYN_TRIAL = 7
DYN_BEH = 8
DYN_EXP = 9
# Gauss-Legendre nodes and weights on [0, 1] (four points) for the integral of eta's forcing.
_GL_T1 = math.sqrt(3.0 / 7.0 - 2.0 / 7.0 * math.sqrt(6.0 / 5.0))
_GL_T2 = math.sqrt(3.0 / 7.0 + 2.0 / 7.0 * math.sqrt(6.0 / 5.0))
_GL_W1 = (18.0 + math.sqrt(30.0)) / 72.0
_GL_W2 = (18.0 - math.sqrt(30.0)) / 72.0
GL_NODES = (0.5 * (1.0 - _GL_T2), 0.5 * (1.0 - _GL_T1), 0.5 * (1.0 + _GL_T1), 0.5 * (1.0 + _GL_T2))
GL_WEIGHTS = (_GL_W2, _GL_W1, _GL_W1, _GL_W2)

# Uncertainty term codes (navenv.uncertainty maps its classes onto these).
UNC_BIAS = 0
UNC_SINE = 1
UNC_LINEAR = 2
UNC_COUPLING = 3
UNC_PAPER_I = 4
UNC_PAPER_II = 5
# A compiled term of the user's (navenv.uncertainty.Compiled): its C callback's address in the
# table's third column, its parameter count in the fourth.
UNC_PLUGIN = 6

ACT_IDENTITY = 0
ACT_SQUARE = 1
ACT_TANH = 2
ACT_SIN = 3

# Channel component codes (navenv.channels maps its classes onto these).
CH_DELAY = 0
CH_UNIFORM = 1
CH_EXPONENTIAL = 2
CH_BERNOULLI = 3
CH_GILBERT = 4
# Acknowledgements draw from streams of their own: component s uses ACK_STREAM + 2 s (+ 1).
ACK_STREAM = 1 << 20

# nb = 1 (np.int64(b0), np.int64(-1) likewise) in calls of compiled helpers: numba compiles a
# callee once per literal argument value, so a literal at one call site compiled one more copy of
# it (of rk4 too, which inlines rhs: the largest body here), only to fold loops over one copy
# that the generated steps (navenv._codegen) run after a warm-up anyway.
ONE = np.int64(1)

# Status codes per copy.
ST_RUNNING = 0
ST_DIVERGED = 1

# Event location: stop when the bracket is below EVENT_TOL_REL * h or the trigger function at
# the right end of the bracket is within EVENT_FTOL of zero.
EVENT_TOL_REL = 1e-10
EVENT_FTOL = 1e-13
EVENT_MAXIT = 80
# Time-based triggers fire within this fraction of a substep of their due time, so that a period
# that is a multiple of the substep fires on the grid despite rounding of t = k * dt.
TIME_TOL_REL = 1e-9


@jit()
def local_offsets(n, m, p):
    """Offsets inside one agent's block: x_id, z_id, x_s, z_s, xhat, zeta, eta, x, size d."""
    o_xid = 0
    o_zid = o_xid + n
    o_xs = o_zid + p
    o_zs = o_xs + n
    o_xh = o_zs + p
    o_ze = o_xh + n
    o_et = o_ze + n
    o_x = o_et + m
    d = o_x + n
    return o_xid, o_zid, o_xs, o_zs, o_xh, o_ze, o_et, o_x, d


@jit()
def held_offsets(N, m, d):
    """Rows of H: own (N m), agg (N m), tlast (N), cvec (N d), held (E m)."""
    o_own = 0
    o_agg = N * m
    o_tl = 2 * N * m
    o_cv = o_tl + N
    o_held = o_cv + N * d
    return o_own, o_agg, o_tl, o_cv, o_held


@jit()
def acked_row(N, m, d, E):
    """First row of H's ``acked`` block: per agent, the instant at which an acknowledgement of
    its latest value has reached it from every out-link (inf: not yet, or lost; 0 without
    acknowledgements, so that nothing waits for one)."""
    return held_offsets(N, m, d)[4] + E * m


@jit(inline="always")
def _activation(act, v):
    if act == ACT_IDENTITY:
        return v
    if act == ACT_SQUARE:
        return v * v
    if act == ACT_TANH:
        return math.tanh(v)
    return math.sin(v)


@jit(inline="always")
def _signed_pow(v, e):
    if v > 0.0:
        return v**e
    if v < 0.0:
        return -((-v) ** e)
    return 0.0


@jit(inline="always")
def uncertainty(ts, Y, D, oD, Q, terms, dims, indptr, src, w, b0, nb, callback):
    """D[oD + i n + r, b] = Delta_i(t_b, y_b)_r for the real outputs Y (rows i m + c)."""
    N, n, m = dims[0], dims[1], dims[2]
    for r in range(N * n):
        for b in range(b0, b0 + nb):
            D[oD + r, b] = 0.0
    for k in range(terms.shape[0]):
        code = terms[k, 0]
        qo = terms[k, 1]
        if code == UNC_BIAS:
            for r in range(N * n):
                for b in range(b0, b0 + nb):
                    D[oD + r, b] += Q[qo + r, b]
        elif code == UNC_SINE:
            for r in range(N * n):
                for b in range(b0, b0 + nb):
                    amp = Q[qo + 3 * r, b]
                    D[oD + r, b] += amp * math.sin(Q[qo + 3 * r + 1, b] * ts[b] + Q[qo + 3 * r + 2, b])
        elif code == UNC_LINEAR:
            for i in range(N):
                for r in range(n):
                    for c in range(m):
                        for b in range(b0, b0 + nb):
                            D[oD + i * n + r, b] += Q[qo + (i * n + r) * m + c, b] * Y[i * m + c, b]
        elif code == UNC_COUPLING:
            act = terms[k, 2]
            relative = terms[k, 3]
            for i in range(N):
                for e in range(indptr[i], indptr[i + 1]):
                    j = src[e]
                    we = w[e]
                    for c in range(m):
                        for b in range(b0, b0 + nb):
                            v = Y[j * m + c, b]
                            if relative:
                                v = v - Y[i * m + c, b]
                            a = we * _activation(act, v)
                            for r in range(n):
                                D[oD + i * n + r, b] += Q[qo + (i * n + r) * m + c, b] * a
        elif code == UNC_PAPER_I:
            for b in range(b0, b0 + nb):
                x1 = Y[0, b]
                x2 = Y[1, b]
                x3 = Y[2, b]
                x4 = Y[3, b]
                t = ts[b]
                D[oD + 0, b] += math.sin(t) * x1 * x1 + 0.1 * math.exp(0.2 * x2) - x3
                D[oD + 1, b] += math.cos(30.0 * t) * x1 + x2 - _signed_pow(x4, 0.3)
                D[oD + 2, b] += x2 * x2 + x3 * x3 + x4
                D[oD + 3, b] += 0.2 - 3.0 * x3 + x4
        elif code == UNC_PAPER_II:
            for b in range(b0, b0 + nb):
                x1 = Y[0, b]
                x2 = Y[1, b]
                x3 = Y[2, b]
                x4 = Y[3, b]
                D[oD + 0, b] += x1 * x1 - x2
                D[oD + 1, b] += x2 + x3 * x3 - x4 * x4 * x4
                D[oD + 2, b] += x2 * x2 + x3 * x3 + x4 * x4
                D[oD + 3, b] += x3 + x4
        elif code == UNC_PLUGIN:
            # A call, not inlined: the uncertainty is inlined wherever the dynamics are.
            _plugin_uncertainty(ts, Y, D, oD, Q, terms[k, 2], qo, terms[k, 3], dims, b0, nb)
    if callback is not None:
        # Pure-Python build only (numba prunes this branch when callback is None).
        for b in range(b0, b0 + nb):
            y = np.empty((N, m))
            for i in range(N):
                for c in range(m):
                    y[i, c] = Y[i * m + c, b]
            extra = callback(ts[b], y, b)
            for i in range(N):
                for r in range(n):
                    D[oD + i * n + r, b] += extra[i, r]


@jit()
def _plugin_uncertainty(ts, Y, D, oD, Q, address, qo, size, dims, b0, nb):
    # D += a compiled user term, copy by copy: its outputs and parameters gathered into
    # contiguous arrays for the callback.
    N, n, m = dims[0], dims[1], dims[2]
    term = _unc_at(address)
    y = np.empty(N * m)
    par = np.empty(max(size, 1))
    out = np.empty(N * n)
    for b in range(b0, b0 + nb):
        for r in range(N * m):
            y[r] = Y[r, b]
        for r in range(size):
            par[r] = Q[qo + r, b]
        term(ts[b], _ptr(y), _ptr(par), _ptr(out))
        for r in range(N * n):
            D[oD + r, b] += out[r]


@jit(inline="always")
def _outputs(X, o, c_out, c_base, c_val, Y, oy, nm, b0, nb):
    # Y[oy + i m + c, b] = sum_k C[i, c, k] X[i d + o + k, b], over C's nonzeros.
    for r in range(nm):
        for b in range(b0, b0 + nb):
            Y[oy + r, b] = 0.0
    for q in range(c_out.shape[0]):
        a = c_val[q]
        yr = oy + c_out[q]
        xr = c_base[q] + o
        for b in range(b0, b0 + nb):
            Y[yr, b] += a * X[xr, b]


@jit(inline="always")
def rhs(ts, X, dX, H, Q, W, net, dims, terms, b0, nb, callback):
    """dX = F(t, X) for copies b0 .. b0 + nb - 1, with the held broadcasts H constant.

    Per agent, ``ds_i = M_i s_i + P_i a_i + c_i + E Delta_i``: a sparse linear part (the ideal
    model, navigator, DOB and plant equations, built once by ``navenv.dynamics``), the ideal
    model's neighbour sum ``a_i = sum_j a_ij y_id_j``, a constant from the held broadcasts
    (updated at each broadcast) and the uncertainty on the plant rows. Every loop is flat over
    precomputed nonzeros, in a fixed order.
    """
    M_row, M_col, M_val = net.M_row, net.M_col, net.M_val
    P_row, P_col, P_val = net.P_row, net.P_col, net.P_val
    c_out, c_base, c_val = net.c_out, net.c_base, net.c_val
    indptr, src, w = net.indptr, net.src, net.w
    plant_rows = net.plant_rows
    N, n, m, p, d = dims[0], dims[1], dims[2], dims[3], dims[5]
    lo = local_offsets(n, m, p)
    o_cv = held_offsets(N, m, d)[3]
    nm = N * m
    w_yid = 0
    w_y = nm
    w_aid = 2 * nm
    w_D = 3 * nm
    _outputs(X, lo[0], c_out, c_base, c_val, W, w_yid, nm, b0, nb)
    _outputs(X, lo[7], c_out, c_base, c_val, W, w_y, nm, b0, nb)
    # Ideal model: perfect communication, neighbours' current outputs, fixed link order.
    for i in range(N):
        for c in range(m):
            for b in range(b0, b0 + nb):
                W[w_aid + i * m + c, b] = 0.0
        for e in range(indptr[i], indptr[i + 1]):
            j = src[e]
            we = w[e]
            for c in range(m):
                for b in range(b0, b0 + nb):
                    W[w_aid + i * m + c, b] += we * W[w_yid + j * m + c, b]
    uncertainty(ts, W[w_y:w_y + nm], W, w_D, Q, terms, dims, indptr, src, w, b0, nb, callback)
    for r in range(N * d):
        for b in range(b0, b0 + nb):
            dX[r, b] = H[o_cv + r, b]
    for q in range(M_row.shape[0]):
        a = M_val[q]
        rr = M_row[q]
        cc = M_col[q]
        for b in range(b0, b0 + nb):
            dX[rr, b] += a * X[cc, b]
    for q in range(P_row.shape[0]):
        a = P_val[q]
        rr = P_row[q]
        cc = w_aid + P_col[q]
        for b in range(b0, b0 + nb):
            dX[rr, b] += a * W[cc, b]
    for r in range(N * n):
        rr = plant_rows[r]
        for b in range(b0, b0 + nb):
            dX[rr, b] += W[w_D + r, b]


@jit()
def workspace_rows(N, n, m):
    """Rows of the workspace ``W`` that ``rhs`` needs."""
    return 3 * N * m + N * n


# Copies per block of a generated batched step (navenv._codegen), and its scratch layout.
BLOCK = 64


@jit()
def block_offsets(N, n, m, d):
    """Rows of a batched step's scratch block: X, cvec, t, W (outputs, Delta, t), X out, Q."""
    S = N * d
    o_x = 0
    o_h = S
    o_t = 2 * S
    o_w = 2 * S + 1
    o_out = o_w + N * m + N * n + 1
    o_q = o_out + S
    return o_x, o_h, o_t, o_w, o_out, o_q


@jit()
def rk4(t0, h, X, Xout, K, Xs, ts, H, Q, W, net, dims, terms, b0, nb, callback):
    """Xout = one classical RK4 step of size h from X at times t0 (per copy)."""
    S = X.shape[0]
    # One call site of rhs for the four stages: it is inlined (with the uncertainty), the
    # largest body of the kernel, and a second copy doubled rk4's compile for nothing.
    for s in range(4):
        Y = X
        if s == 0:
            for b in range(b0, b0 + nb):
                ts[b] = t0[b]
        else:
            c = 0.5 * h if s < 3 else h
            k = K[s - 1]
            for r in range(S):
                for b in range(b0, b0 + nb):
                    Xs[r, b] = X[r, b] + c * k[r, b]
            for b in range(b0, b0 + nb):
                ts[b] = t0[b] + c
            Y = Xs
        rhs(ts, Y, K[s], H, Q, W, net, dims, terms, b0, nb, callback)
    h6 = h / 6.0
    k1, k2, k3, k4 = K[0], K[1], K[2], K[3]
    for r in range(S):
        for b in range(b0, b0 + nb):
            Xout[r, b] = X[r, b] + h6 * (k1[r, b] + 2.0 * k2[r, b] + 2.0 * k3[r, b] + k4[r, b])


@jit()
def _ys(X, Cm, i, c, d, o_xs, n, b):
    # Navigator output component c of agent i, copy b.
    y = 0.0
    for k in range(n):
        y += Cm[i, c, k] * X[i * d + o_xs + k, b]
    return y


@jit(inline="always")
def _ys_range(X, Cm, i, c, d, o_xs, n, b0, nb, G, row):
    # G[row, b] = _ys(X, Cm, i, c, d, o_xs, n, b) for copies b0 .. b0 + nb - 1, the same
    # operations, with the loops over copies innermost and free of branches (they vectorise).
    for b in range(b0, b0 + nb):
        G[row, b] = 0.0
    for k in range(n):
        cc = Cm[i, c, k]
        x = i * d + o_xs + k
        for b in range(b0, b0 + nb):
            G[row, b] += cc * X[x, b]


@jit(inline="always")
def _gap_range(X, H, Cm, i, n, m, d, o_xs, b0, nb, G):
    # G[0, b] = ||y_s,i - own_i||_inf for copies b0 .. b0 + nb - 1 (G[1] is scratch). The
    # loops over copies are innermost and free of branches, so that they vectorise.
    for b in range(b0, b0 + nb):
        G[0, b] = 0.0
    for c in range(m):
        _ys_range(X, Cm, i, c, d, o_xs, n, b0, nb, G, 1)
        for b in range(b0, b0 + nb):
            v = abs(G[1, b] - H[i * m + c, b])
            g = G[0, b]
            G[0, b] = v if v > g else g


@jit(inline="always")
def _degree(indptr, w, i):
    """Agent i's weighted in-degree d_i, summed in link order."""
    deg = 0.0
    for e in range(indptr[i], indptr[i + 1]):
        deg += w[e]
    return deg


@jit(inline="always")
def _lap_hat_inf(H, i, b, deg, m, o_own, o_agg):
    """||(Lap yhat)_i||_inf = ||d_i yhat_i - sum_j a_ij yhat_j||_inf of copy b, from the values
    agent i holds (its own broadcast and the sum of its neighbours')."""
    lv = 0.0
    for c in range(m):
        v = abs(deg * H[o_own + i * m + c, b] - H[o_agg + i * m + c, b])
        if v > lv:
            lv = v
    return lv


@jit(inline="always")
def _exp_cache_clear(G, b0, nb):
    # G[2, b], G[3, b] = the alpha and exp(-alpha t) of copy b's last agent (NaN: none yet).
    for b in range(b0, b0 + nb):
        G[2, b] = math.nan


@jit(inline="always")
def _exp_cached(G, b, al, t):
    """exp(-al t) of copy b, reused from the last agent when its alpha was the same: the agents
    of a copy share t, and mostly alpha, and the exponential is the decaying rules' main cost.
    The same value either way (one expression of the same operands)."""
    if al != G[2, b]:
        G[2, b] = al
        G[3, b] = math.exp(-al * t)
    return G[3, b]


@jit(inline="always")
def trigger_phi(tt, X, H, Q, b0, nb, net, dims, trig, lapnorm, dt, PHI, G, agents, na):
    """PHI[i, b] = trigger function of agent i for copy b at time tt[b]; fires when >= 0.

    Vectorised over the copies b0 .. b0 + nb - 1 (the event locator calls it for one copy), for
    the agents ``agents[:na]`` (every rule but the centralized one is local: the locator asks
    only for the agents that can cross; the centralized rule always sets every agent's row).
    ``G`` is scratch of shape (4, B) or more (rows 2-3: the decaying rules' exponential).
    Inlined where it is used: a call passes its arguments (the 18 arrays of ``net`` among them)
    by value, ~120 ns for one copy, more than the check.
    """
    Cm, indptr, src, w = net.C, net.indptr, net.src, net.w
    N, n, m, p, d = dims[0], dims[1], dims[2], dims[3], dims[5]
    o_xs = local_offsets(n, m, p)[2]
    o_own, o_agg, o_tl = held_offsets(N, m, d)[:3]
    kind = trig[0]
    qo = trig[1]
    if kind == TRIG_NONE:
        for j in range(na):
            i = agents[j]
            for b in range(b0, b0 + nb):
                PHI[i, b] = -1.0
    elif kind == TRIG_PERIODIC:
        for j in range(na):
            i = agents[j]
            for b in range(b0, b0 + nb):
                # Due at the next multiple of the period after the last broadcast, so that
                # rounding of the located instants never accumulates.
                T = Q[qo + i, b]
                due = (math.floor(H[o_tl + i, b] / T + 0.5) + 1.0) * T
                PHI[i, b] = tt[b] - due + TIME_TOL_REL * dt
    elif kind == TRIG_EVENT:
        for j in range(na):
            i = agents[j]
            _gap_range(X, H, Cm, i, n, m, d, o_xs, b0, nb, G)
            for b in range(b0, b0 + nb):
                PHI[i, b] = G[0, b] - Q[qo + i, b]
    elif kind == TRIG_DECAYING:
        _exp_cache_clear(G, b0, nb)
        for j in range(na):
            i = agents[j]
            _gap_range(X, H, Cm, i, n, m, d, o_xs, b0, nb, G)
            for b in range(b0, b0 + nb):
                c0 = Q[qo + 3 * i, b]
                c1 = Q[qo + 3 * i + 1, b]
                ex = _exp_cached(G, b, Q[qo + 3 * i + 2, b], tt[b])
                PHI[i, b] = G[0, b] - (c0 + c1 * ex)
    elif kind == TRIG_STATE:
        for j in range(na):
            i = agents[j]
            deg = _degree(indptr, w, i)
            _gap_range(X, H, Cm, i, n, m, d, o_xs, b0, nb, G)
            for b in range(b0, b0 + nb):
                lv = _lap_hat_inf(H, i, b, deg, m, o_own, o_agg)
                thr = Q[qo + 2 * i, b] + Q[qo + 2 * i + 1, b] * lv
                PHI[i, b] = G[0, b] - thr
    elif kind == TRIG_COMBINED:
        _exp_cache_clear(G, b0, nb)
        for j in range(na):
            i = agents[j]
            deg = _degree(indptr, w, i)
            _gap_range(X, H, Cm, i, n, m, d, o_xs, b0, nb, G)
            for b in range(b0, b0 + nb):
                lv = _lap_hat_inf(H, i, b, deg, m, o_own, o_agg)
                r = qo + 4 * i
                ex = _exp_cached(G, b, Q[r + 2, b], tt[b])
                thr = Q[r, b] + Q[r + 1, b] * ex + Q[r + 3, b] * lv
                PHI[i, b] = G[0, b] - thr
    elif kind == TRIG_DYNAMIC:
        # A call, not inlined, as the plug-in's (one body, not three inlined copies).
        _dynamic_phi(X, H, Q, np.int64(b0), np.int64(nb), Cm, indptr, w, dims, qo, PHI, G,
                     agents, na)
    elif kind == TRIG_PLUGIN:
        # A call, not inlined: the branch would add its body to each of the three inlined
        # copies of this function (about 10 s of cold compile) for the triggers that use it.
        # (Typed copies of b0 and nb: a literal would compile one more copy of the callee.)
        _plugin_phi(tt, X, H, Q, np.int64(b0), np.int64(nb), Cm, indptr, w, dims, trig, PHI, G,
                    agents, na)
    elif kind == TRIG_RESEND:
        # A call, not inlined, as the plug-in's (one body, not three inlined copies).
        _resend_phi(tt, X, H, Q, np.int64(b0), np.int64(nb), Cm, indptr, w, dims, trig, PHI, G,
                    agents, na)
    else:  # TRIG_CENTRAL: ||yhat - y_s||_2 >= sigma ||Lap y_s||_2 / ||Lap||_2, all agents at once
        for b in range(b0, b0 + nb):
            gap2 = 0.0
            lap2 = 0.0
            for i in range(N):
                for c in range(m):
                    yi = _ys(X, Cm, i, c, d, o_xs, n, b)
                    g = yi - H[o_own + i * m + c, b]
                    gap2 += g * g
                    acc = 0.0
                    for e in range(indptr[i], indptr[i + 1]):
                        acc += w[e] * (yi - _ys(X, Cm, src[e], c, d, o_xs, n, b))
                    lap2 += acc * acc
            val = -1.0
            if gap2 > 0.0:
                val = math.sqrt(gap2) - Q[qo, b] * math.sqrt(lap2) / lapnorm
            for i in range(N):
                PHI[i, b] = val




@jit()
def _dynamic_phi(X, H, Q, b0, nb, Cm, indptr, w, dims, qo, PHI, G, agents, na):
    """``trigger_phi`` of TRIG_DYNAMIC: theta (d ||e||^2 - sigma q / 4 - d c0^2) - eta, eta at
    the end of the piece (its trial slot)."""
    N, n, m, p, d = dims[0], dims[1], dims[2], dims[3], dims[5]
    o_xs = local_offsets(n, m, p)[2]
    o_own, o_held = held_offsets(N, m, d)[0], held_offsets(N, m, d)[4]
    for j in range(na):
        i = agents[j]
        deg = _degree(indptr, w, i)
        r = qo + DYN_ROWS * i
        _spread_range(H, indptr, w, i, m, o_own, o_held, b0, nb, G, 2)
        _gap_sq_range(X, H, Cm, i, n, m, d, o_xs, o_own, b0, nb, G, 0)
        for b in range(b0, b0 + nb):
            c0 = Q[r, b]
            PHI[i, b] = (Q[r + 2, b] * (deg * G[0, b] - 0.25 * Q[r + 1, b] * G[2, b]
                                        - deg * c0 * c0) - Q[r + DYN_TRIAL, b])


@jit()
def _resend_phi(tt, X, H, Q, b0, nb, Cm, indptr, w, dims, trig, PHI, G, agents, na):
    """``trigger_phi`` of TRIG_RESEND: the state-dependent rule ``||y_s - yhat||_inf >= eps +
    sigma ||(Lap yhat)_i||_inf``, or the timeout: the latest broadcast not acknowledged on every out-link by ``tlast + timeout``
    re-sends it at that instant. The ack instant is known once the packet is delivered, and
    deliveries split the substep, so phi is the larger of two functions linear or smooth in
    time on every piece."""
    N, n, m, p, d, E = dims[0], dims[1], dims[2], dims[3], dims[5], dims[4]
    o_xs = local_offsets(n, m, p)[2]
    o_own, o_agg, o_tl = held_offsets(N, m, d)[:3]
    o_ak = acked_row(N, m, d, E)
    qo = trig[1]
    for j in range(na):
        i = agents[j]
        deg = _degree(indptr, w, i)
        _gap_range(X, H, Cm, i, n, m, d, o_xs, b0, nb, G)
        for b in range(b0, b0 + nb):
            r = qo + RESEND_ROWS * i
            thr = Q[r, b] + Q[r + 2, b] * _lap_hat_inf(H, i, b, deg, m, o_own, o_agg)
            phi = G[0, b] - thr
            due = H[o_tl + i, b] + Q[r + 1, b]
            if H[o_ak + i, b] > due:
                late = tt[b] - due
                if late > phi:
                    phi = late
            PHI[i, b] = phi


@jit(inline="always")
def _plugin_signals(t, X, H, Q, b, i, deg, Cm, indptr, w, dims, r, S):
    """S[:N_SIGNALS] = agent i's signals in copy b at time t with the navigators of X (the
    state signal: the trial slot, the state at the end of the piece being tried)."""
    N, n, m, p, d, E = dims[0], dims[1], dims[2], dims[3], dims[5], dims[4]
    o_xs = local_offsets(n, m, p)[2]
    o_own, o_agg, o_tl, _, o_held = held_offsets(N, m, d)
    gi = 0.0
    g2 = 0.0
    for c in range(m):
        g = _ys(X, Cm, i, c, d, o_xs, n, b) - H[o_own + i * m + c, b]
        gi = max(gi, abs(g))
        g2 += g * g
    _plugin_common(t, H, Q, b, i, deg, indptr, w, m, o_own, o_agg, o_tl, o_held,
                   acked_row(N, m, d, E), r, S)
    S[SIG_GAP] = gi
    S[SIG_GAP_SQ] = g2
    S[SIG_STATE] = Q[r + PLUGIN_TRIAL, b]


@jit(inline="always")
def _plugin_common(t, H, Q, b, i, deg, indptr, w, m, o_own, o_agg, o_tl, o_held, o_ak, r, S):
    # The signals that are constant on a piece but for the time (and the acknowledgement,
    # which arrives at a known instant), and the parameters into S[N_SIGNALS:].
    S[SIG_T] = t
    S[SIG_SINCE] = t - H[o_tl + i, b]
    S[SIG_LAP] = _lap_hat_inf(H, i, b, deg, m, o_own, o_agg)
    S[SIG_SPREAD] = _held_spread(i, b, H, indptr, w, m, o_own, o_held)
    S[SIG_DEGREE] = deg
    S[SIG_ACKED] = 1.0 if H[o_ak + i, b] <= t else 0.0
    for k in range(PLUGIN_PARAMS):
        S[N_SIGNALS + k] = Q[r + k, b]


@jit()
def _plugin_phi(tt, X, H, Q, b0, nb, Cm, indptr, w, dims, trig, PHI, G, agents, na):
    """``trigger_phi`` of a plug-in rule (TRIG_PLUGIN): its C callback at ``trig[3]`` with the
    agent's signals and its PLUGIN_PARAMS rows of Q."""
    qo = trig[1]
    rule = _rule_at(trig[3])
    S = np.empty(N_SIGNALS + PLUGIN_PARAMS)
    sig, par = S[:N_SIGNALS], S[N_SIGNALS:]
    for j in range(na):
        i = agents[j]
        deg = _degree(indptr, w, i)
        for b in range(b0, b0 + nb):
            r = qo + PLUGIN_ROWS * i
            _plugin_signals(tt[b], X, H, Q, b, i, deg, Cm, indptr, w, dims, r, S)
            PHI[i, b] = rule(_ptr(sig), _ptr(par))


@jit()
def _plugin_state(tb, X0, X1, h, H, Q, b0, nb, net, dims, trig, agents, na):
    """The trial slot of a plug-in's internal state after a piece of length h from X0 (time
    tb[b]) to X1, for the agents ``agents[:na]``: one classical RK4 step of
    ``state' = derivative(signals, params)``. Along the piece the navigator outputs are taken
    linear in time between their values in X0 and X1 (exact for single-integrator navigators,
    whose input is constant between broadcasts; second order otherwise), the held values are
    constant (they change only at a piece's ends) and the acknowledgement flag is read at each
    stage's time."""
    Cm, indptr, w = net.C, net.indptr, net.w
    N, n, m, p, d, E = dims[0], dims[1], dims[2], dims[3], dims[5], dims[4]
    o_xs = local_offsets(n, m, p)[2]
    o_own, o_agg, o_tl, _, o_held = held_offsets(N, m, d)
    o_ak = acked_row(N, m, d, E)
    qo = trig[1]
    deriv = _rule_at(trig[4])
    S = np.empty(N_SIGNALS + PLUGIN_PARAMS)
    sig, par = S[:N_SIGNALS], S[N_SIGNALS:]
    g0 = np.empty(m)
    dg = np.empty(m)
    for j in range(na):
        i = agents[j]
        deg = _degree(indptr, w, i)
        for b in range(b0, b0 + nb):
            r = qo + PLUGIN_ROWS * i
            y = Q[r + PLUGIN_STATE, b]
            if h == 0.0:
                Q[r + PLUGIN_TRIAL, b] = y
                continue
            for c in range(m):
                own = H[o_own + i * m + c, b]
                g0[c] = _ys(X0, Cm, i, c, d, o_xs, n, b) - own
                dg[c] = _ys(X1, Cm, i, c, d, o_xs, n, b) - own - g0[c]
            k_sum = 0.0
            k = 0.0
            for stage in range(4):
                x = 0.0 if stage == 0 else (1.0 if stage == 3 else 0.5)
                _plugin_common(tb[b] + x * h, H, Q, b, i, deg, indptr, w, m, o_own, o_agg, o_tl,
                               o_held, o_ak, r, S)
                gi = 0.0
                g2 = 0.0
                for c in range(m):
                    g = g0[c] + x * dg[c]
                    gi = max(gi, abs(g))
                    g2 += g * g
                S[SIG_GAP] = gi
                S[SIG_GAP_SQ] = g2
                S[SIG_STATE] = y + x * h * k
                k = deriv(_ptr(sig), _ptr(par))
                k_sum += k if stage == 0 or stage == 3 else 2.0 * k
            Q[r + PLUGIN_TRIAL, b] = y + h / 6.0 * k_sum


@jit()
def _held_spread(i, b, H, indptr, w, m, o_own, o_held):
    # q_i = sum_j a_ij ||yhat_i - yhat_{j->i}||_2^2 from the held values (dynamic trigger).
    q = 0.0
    for e in range(indptr[i], indptr[i + 1]):
        s = 0.0
        for c in range(m):
            g = H[o_own + i * m + c, b] - H[o_held + e * m + c, b]
            s += g * g
        q += w[e] * s
    return q


@jit(inline="always")
def _spread_range(H, indptr, w, i, m, o_own, o_held, b0, nb, G, row):
    # G[row, b] = _held_spread(i, b, ...) for copies b0 .. b0 + nb - 1, the same operations in
    # the same order (G[row + 1] is scratch), with the loops over copies innermost so that they
    # vectorise.
    for b in range(b0, b0 + nb):
        G[row, b] = 0.0
    for e in range(indptr[i], indptr[i + 1]):
        for b in range(b0, b0 + nb):
            G[row + 1, b] = 0.0
        for c in range(m):
            for b in range(b0, b0 + nb):
                g = H[o_own + i * m + c, b] - H[o_held + e * m + c, b]
                G[row + 1, b] += g * g
        for b in range(b0, b0 + nb):
            G[row, b] += w[e] * G[row + 1, b]


@jit(inline="always")
def _gap_sq_range(X, H, Cm, i, n, m, d, o_xs, o_own, b0, nb, G, row):
    # G[row, b] = ||y_s,i - own_i||_2^2 for copies b0 .. b0 + nb - 1 (G[row + 1] is scratch),
    # each component by ``_ys_range``.
    for b in range(b0, b0 + nb):
        G[row, b] = 0.0
    for c in range(m):
        _ys_range(X, Cm, i, c, d, o_xs, n, b0, nb, G, row + 1)
        for b in range(b0, b0 + nb):
            g = G[row + 1, b] - H[o_own + i * m + c, b]
            G[row, b] += g * g


@jit()
def _dynamic_eta(X0, X1, h, H, Q, G, b0, nb, net, dims, qo, agents, na):
    """Q[eta trial of agent i, b] = the dynamic trigger's eta_i after a piece of length h that
    goes from X0 (where eta_i is Q[eta]) to X1, for the agents ``agents[:na]``.

    eta' = -beta eta + delta S with S = sigma q / 4 + d c0^2 - d ||e||^2; q is constant on a
    piece (held values change only at its ends) and the gap e = y_s - yhat is linear in time on
    it (``navenv.triggers.Dynamic.check`` admits single-integrator navigators only, whose input
    is constant between broadcasts), so
    eta(h) = exp(-beta h) eta(0) + delta h int_0^1 exp(-beta h (1 - x)) S(x h) dx, the integral
    by four-point Gauss-Legendre (its error is of order (beta h)^8 / 8!: none at double precision
    for beta h << 1)."""
    Cm, indptr, w = net.C, net.indptr, net.w
    N, n, m, p, d = dims[0], dims[1], dims[2], dims[3], dims[5]
    o_xs = local_offsets(n, m, p)[2]
    o_own, o_held = held_offsets(N, m, d)[0], held_offsets(N, m, d)[4]
    # G's rows: 0-2 the coefficients a0, a1, a2 below, 3-4 the two navigator outputs, 5-6 the
    # held spread (and its scratch). Each copy's numbers are those of the scalar loop, which the
    # loops over copies only reorder across copies.
    for j in range(na):
        i = agents[j]
        r = qo + DYN_ROWS * i
        if h == 0.0:
            for b in range(b0, b0 + nb):
                Q[r + DYN_TRIAL, b] = Q[r + DYN_ETA, b]
            continue
        deg = _degree(indptr, w, i)
        # ||e(x)||^2 = a0 + 2 a1 x + a2 x^2 along the piece, x in [0, 1].
        for b in range(b0, b0 + nb):
            G[0, b] = 0.0
            G[1, b] = 0.0
            G[2, b] = 0.0
        for c in range(m):
            _ys_range(X0, Cm, i, c, d, o_xs, n, b0, nb, G, 3)
            _ys_range(X1, Cm, i, c, d, o_xs, n, b0, nb, G, 4)
            for b in range(b0, b0 + nb):
                own = H[o_own + i * m + c, b]
                g0 = G[3, b] - own
                dg = G[4, b] - own - g0
                G[0, b] += g0 * g0
                G[1, b] += g0 * dg
                G[2, b] += dg * dg
        _spread_range(H, indptr, w, i, m, o_own, o_held, b0, nb, G, 5)
        for b in range(b0, b0 + nb):
            c0 = Q[r, b]
            base = 0.25 * Q[r + 1, b] * G[5, b]
            base += deg * c0 * c0
            beh = Q[r + 3, b] * h
            if beh != Q[r + DYN_BEH, b]:
                Q[r + DYN_BEH, b] = beh
                for k in range(4):
                    Q[r + DYN_EXP + k, b] = math.exp(-beh * (1.0 - GL_NODES[k]))
                Q[r + DYN_EXP + 4, b] = math.exp(-beh)
            a0 = G[0, b]
            a1 = G[1, b]
            a2 = G[2, b]
            acc = 0.0
            for k in range(4):
                x = GL_NODES[k]
                S = base - deg * (a0 + x * (2.0 * a1 + x * a2))
                acc += GL_WEIGHTS[k] * Q[r + DYN_EXP + k, b] * S
            Q[r + DYN_TRIAL, b] = (Q[r + DYN_EXP + 4, b] * Q[r + DYN_ETA, b]
                                   + Q[r + 4, b] * h * acc)


@jit(inline="always")
def _stateful(trig):
    # The trigger has an internal state that the integrator carries along each piece.
    return trig[0] == TRIG_DYNAMIC or (trig[0] == TRIG_PLUGIN and trig[4] != 0)


@jit(inline="always")
def _trial_state(tb, X0, X1, h, H, Q, G, b0, nb, net, dims, trig, agents, na):
    # The internal state's trial slot after a piece of length h from X0 (at time tb[b], where
    # the state is its current slot) to X1. ``G``: scratch of 7 rows.
    if trig[0] == TRIG_DYNAMIC:
        _dynamic_eta(X0, X1, h, H, Q, G, b0, nb, net, dims, trig[1], agents, na)
    else:
        _plugin_state(tb, X0, X1, h, H, Q, b0, nb, net, dims, trig, agents, na)


@jit()
def _accept_state(Q, b, trig, N):
    # The piece that ends at the trial state is taken: its internal state becomes the current
    # one.
    qo = trig[1]
    rows, cur, trial = DYN_ROWS, DYN_ETA, DYN_TRIAL
    if trig[0] == TRIG_PLUGIN:
        rows, cur, trial = PLUGIN_ROWS, PLUGIN_STATE, PLUGIN_TRIAL
    for i in range(N):
        r = qo + rows * i
        Q[r + cur, b] = Q[r + trial, b]


@jit()
def _refresh_constant(i, b, H, net, dims):
    # c_i = R_i [own_i; agg_i] + k_i: the navigator's and DOB's input from held values.
    R, kvec = net.R, net.k
    N, m, d = dims[0], dims[2], dims[5]
    o_own, o_agg, _, o_cv, _ = held_offsets(N, m, d)
    for r in range(d):
        v = kvec[i, r]
        for c in range(m):
            v += R[i, r, c] * H[o_own + i * m + c, b]
        for c in range(m):
            v += R[i, r, m + c] * H[o_agg + i * m + c, b]
        H[o_cv + i * d + r, b] = v


@jit()
def channel_offsets(E, cap, m):
    """Rows of the channel state.

    ``CF``: values in flight (E cap m), their arrival times (E cap) and send times (E cap), the
    send time of each link's held value (E), the next arrival of the copy (1), and when the
    acknowledgement of the link's latest packet reaches its sender (E; inf: not yet scheduled,
    or lost).
    ``CI``: the copy's seed (1), ring-buffer head (E) and length (E) per link, packets sent (E),
    Gilbert-Elliott state (E), delivered (E), lost (E), dropped as overtaken or overflowed (E),
    then for the acknowledgements: the reverse link's Gilbert-Elliott state (E), acks sent (E)
    and acks lost (E), counted on the link of the packet they acknowledge.
    """
    o_qv = 0
    o_qa = E * cap * m
    o_qs = o_qa + E * cap
    o_hs = o_qs + E * cap
    o_tn = o_hs + E
    o_ak = o_tn + 1
    n_f = o_ak + E
    i_hd = 1
    i_ln = i_hd + E
    i_ct = i_ln + E
    i_gs = i_ct + E
    i_dv = i_gs + E
    i_ls = i_dv + E
    i_dr = i_ls + E
    i_ag = i_dr + E
    i_as = i_ag + E
    i_al = i_as + E
    n_i = i_al + E
    return (o_qv, o_qa, o_qs, o_hs, o_tn, n_f, i_hd, i_ln, i_ct, i_gs, i_dv, i_ls, i_dr, n_i,
            o_ak, i_ag, i_as, i_al)


@jit(inline="always")
def _mix32(x):
    # An integer hash on [0, 2^32) whose products stay below 2^63: the same numbers in the
    # compiled and the plain build, without unsigned arithmetic.
    x = (((x >> 16) ^ x) * 0x45D9F3B) & 0xFFFFFFFF
    x = (((x >> 16) ^ x) * 0x45D9F3B) & 0xFFFFFFFF
    return (x >> 16) ^ x


@jit()
def channel_uniform(seed, e, k, stream):
    """A uniform number in [0, 1) for packet k on link e: counter based, so a copy's draws do
    not depend on the order in which copies, links or threads are processed."""
    h = _mix32((seed ^ 0x9E3779B9) & 0xFFFFFFFF)
    h = _mix32(h ^ (e & 0xFFFFFFFF))
    h = _mix32(h ^ (k & 0xFFFFFFFF))
    h = _mix32(h ^ ((stream * 0x27D4EB2F + 0x165667B1) & 0xFFFFFFFF))
    return h / 4294967296.0


@jit()
def _draw(e, k, stream0, gs_row, b, chan, CI):
    """Loss and delay of packet k on link e: the channel's components in order, each drawing
    from streams ``stream0 + 2 s`` and ``+ 1`` (a Gilbert-Elliott chain's state in row
    ``gs_row + e`` of CI). Returns (lost, delay)."""
    cterms, cpar = chan[0], chan[1]
    seed = CI[0, b]
    delay = 0.0
    lost = False
    for s in range(cterms.shape[0]):
        code = cterms[s, 0]
        r = cterms[s, 1]
        if code == CH_DELAY:
            delay += cpar[r, e]
        elif code == CH_UNIFORM:
            lo = cpar[r, e]
            delay += lo + (cpar[r + 1, e] - lo) * channel_uniform(seed, e, k, stream0 + 2 * s)
        elif code == CH_EXPONENTIAL:
            # Inverse CDF of an exponential of mean cpar[r] truncated to [0, cpar[r + 1]].
            mean = cpar[r, e]
            u = channel_uniform(seed, e, k, stream0 + 2 * s)
            delay += -mean * math.log1p(-u * -math.expm1(-cpar[r + 1, e] / mean))
        elif code == CH_BERNOULLI:
            if channel_uniform(seed, e, k, stream0 + 2 * s) < cpar[r, e]:
                lost = True
        else:  # CH_GILBERT: the link's chain moves once per packet, then the packet is judged
            st = CI[gs_row + e, b]
            u = channel_uniform(seed, e, k, stream0 + 2 * s)
            if st == 0:
                if u < cpar[r, e]:
                    st = 1
            elif u < cpar[r + 1, e]:
                st = 0
            CI[gs_row + e, b] = st
            if channel_uniform(seed, e, k, stream0 + 2 * s + 1) < cpar[r + 2 + st, e]:
                lost = True
    return lost, delay


@jit()
def _transmit(e, i, b, t, H, dims, chan, CF, CI):
    """Send agent i's value on link e through the channel: 0 = arrives now, 1 = lost,
    2 = queued for a later arrival."""
    ccap = chan[2]
    N, m, E, d = dims[0], dims[2], dims[4], dims[5]
    cap = ccap[0]
    co = channel_offsets(E, cap, m)
    o_qv, o_qa, o_qs, o_tn = co[0], co[1], co[2], co[4]
    i_hd, i_ln, i_ct, i_gs, i_ls, i_dr = co[6], co[7], co[8], co[9], co[11], co[12]
    k = CI[i_ct + e, b]
    CI[i_ct + e, b] = k + 1
    lost, delay = _draw(e, k, 0, i_gs, b, chan, CI)
    if lost:
        CI[i_ls + e, b] += 1
        return 1
    hd = CI[i_hd + e, b]
    ln = CI[i_ln + e, b]
    if delay <= 0.0:
        # Every packet still in flight was sent earlier and would arrive later.
        CI[i_dr + e, b] += ln
        CI[i_ln + e, b] = 0
        return 0
    t_arr = t + delay
    # Order is preserved per link: an earlier packet arriving after this one is dropped.
    while ln > 0 and CF[o_qa + e * cap + (hd + ln - 1) % cap, b] >= t_arr:
        ln -= 1
        CI[i_dr + e, b] += 1
    if ln == cap:
        # Buffer full: the newest pending packet gives way to this newer one.
        ln -= 1
        CI[i_dr + e, b] += 1
    slot = e * cap + (hd + ln) % cap
    CF[o_qa + slot, b] = t_arr
    CF[o_qs + slot, b] = t
    o_own = held_offsets(N, m, d)[0]
    for c in range(m):
        CF[o_qv + slot * m + c, b] = H[o_own + i * m + c, b]
    CI[i_ln + e, b] = ln + 1
    if t_arr < CF[o_tn, b]:
        CF[o_tn, b] = t_arr
    return 2


@jit()
def _ack(e, b, t, latest, H, net, dims, chan, CF, CI):
    """The receiver of link e acknowledges, at time t, a packet it got: the ack travels on the
    reverse link (``chan[2][2 + e]``) with that link's delay and loss, drawn from streams of its
    own. Only the ack of the link's latest packet (``latest``) can mark the sender's value
    acknowledged; every ack is counted."""
    E, m = dims[4], dims[2]
    co = channel_offsets(E, chan[2][0], m)
    o_ak, i_ag, i_as, i_al = co[14], co[15], co[16], co[17]
    k = CI[i_as + e, b]
    CI[i_as + e, b] = k + 1
    lost, delay = _draw(chan[2][2 + e], k, ACK_STREAM, i_ag, b, chan, CI)
    if lost:
        CI[i_al + e, b] += 1
    elif latest:
        CF[o_ak + e, b] = t + delay
        _acked_all(net.src[e], b, H, net, dims, chan, CF)


@jit()
def _acked_all(i, b, H, net, dims, chan, CF):
    # H's acked row of agent i: the latest of its out-links' acknowledgement instants.
    out_ptr, out_link = net.out_ptr, net.out_link
    N, m, E, d = dims[0], dims[2], dims[4], dims[5]
    o_ak = channel_offsets(E, chan[2][0], m)[14]
    last = 0.0
    for q in range(out_ptr[i], out_ptr[i + 1]):
        v = CF[o_ak + out_link[q], b]
        if v > last:
            last = v
    H[acked_row(N, m, d, E) + i, b] = last


@jit()
def _resum(rcv, b, H, net, dims):
    # Receivers re-sum their held values in link order, so the sum never depends on history.
    indptr, w = net.indptr, net.w
    N, m, d = dims[0], dims[2], dims[5]
    o_agg, o_held = held_offsets(N, m, d)[1], held_offsets(N, m, d)[4]
    for c in range(m):
        s = 0.0
        for f in range(indptr[rcv], indptr[rcv + 1]):
            s += w[f] * H[o_held + f * m + c, b]
        H[o_agg + rcv * m + c, b] = s
    _refresh_constant(rcv, b, H, net, dims)


@jit()
def broadcast(i, b, t, X, H, net, dims, chan, CF, CI, ev, ev_count):
    """Agent i of copy b sends its navigator output at time t.

    The own value (own-broadcast form) is the value as sent. Each out-link gets it now (ideal
    channel, and every broadcast at t = 0: the initial state is common knowledge) or through
    the channel model."""
    Cm, indptr, out_ptr, out_link = net.C, net.indptr, net.out_ptr, net.out_link
    N, n, m, p, d = dims[0], dims[1], dims[2], dims[3], dims[5]
    o_xs = local_offsets(n, m, p)[2]
    o_own, _, o_tl, _, o_held = held_offsets(N, m, d)
    for c in range(m):
        H[o_own + i * m + c, b] = _ys(X, Cm, i, c, d, o_xs, n, b)
    H[o_tl + i, b] = t
    _refresh_constant(i, b, H, net, dims)
    channel = CF.shape[0] > 0
    co = channel_offsets(dims[4], chan[2][0], m)
    acks = channel and chan[2][1] != 0 and t > 0.0
    for q in range(out_ptr[i], out_ptr[i + 1]):
        e = out_link[q]
        if channel:
            if t > 0.0:
                if acks:
                    CF[co[14] + e, b] = math.inf
                sent = _transmit(e, i, b, t, H, dims, chan, CF, CI)
                if sent == 0 and acks:
                    _ack(e, b, t, True, H, net, dims, chan, CF, CI)
                if sent != 0:
                    continue
            else:
                CI[co[8] + e, b] += 1
            CF[co[3] + e, b] = t
            CI[co[10] + e, b] += 1
            if t > 0.0:
                _record_event(ev, ev_count, t, i, b, e, t, H, o_own + i * m)
        for c in range(m):
            H[o_held + e * m + c, b] = H[o_own + i * m + c, b]
        _resum(_receiver(indptr, e, N), b, H, net, dims)
    if acks:
        _acked_all(i, b, H, net, dims, chan, CF)


@jit()
def deliver_due(b, t, H, net, dims, chan, CF, CI, ev, ev_count):
    """Every packet of copy b whose arrival time is <= t reaches its receiver (the newest one
    per link is held); records each delivery in ``ev``."""
    E, m = dims[4], dims[2]
    cap = chan[2][0]
    co = channel_offsets(E, cap, m)
    o_qv, o_qa, o_qs, o_hs, o_tn = co[0], co[1], co[2], co[3], co[4]
    i_hd, i_ln, i_dv = co[6], co[7], co[10]
    if CF[o_tn, b] > t:
        return
    indptr, src = net.indptr, net.src
    N, d = dims[0], dims[5]
    o_tl, o_held = held_offsets(N, m, d)[2], held_offsets(N, m, d)[4]
    acks = chan[2][1] != 0
    tnext = math.inf
    for e in range(E):
        hd = CI[i_hd + e, b]
        ln = CI[i_ln + e, b]
        got = -1
        while ln > 0 and CF[o_qa + e * cap + hd, b] <= t:
            got = hd
            _record_event(ev, ev_count, CF[o_qa + e * cap + hd, b], src[e], b, e,
                          CF[o_qs + e * cap + hd, b], CF, o_qv + (e * cap + hd) * m)
            CI[i_dv + e, b] += 1
            if acks:
                # The latest packet of the link carries the sender's last broadcast time.
                _ack(e, b, CF[o_qa + e * cap + hd, b], CF[o_qs + e * cap + hd, b]
                     == H[o_tl + src[e], b], H, net, dims, chan, CF, CI)
            hd = (hd + 1) % cap
            ln -= 1
        CI[i_hd + e, b] = hd
        CI[i_ln + e, b] = ln
        if got >= 0:
            for c in range(m):
                H[o_held + e * m + c, b] = CF[o_qv + (e * cap + got) * m + c, b]
            CF[o_hs + e, b] = CF[o_qs + e * cap + got, b]
            _resum(_receiver(indptr, e, N), b, H, net, dims)
        if ln > 0 and CF[o_qa + e * cap + hd, b] < tnext:
            tnext = CF[o_qa + e * cap + hd, b]
    CF[o_tn, b] = tnext


@jit()
def _receiver(indptr, e, N):
    # Links are sorted by receiver: binary search for the row that holds link e.
    lo = 0
    hi = N
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if indptr[mid] <= e:
            lo = mid
        else:
            hi = mid
    return lo


@jit(inline="always")
def _errors(X, b0, nb, dims, Cm, E, G):
    """Per copy: E[0, b] = max_i ||y_s - y_id||_inf, E[1, b] = max_i ||y - y_s||_inf, and the
    per-agent values in E[2 + i, b] and E[2 + N + i, b]. ``G`` (3+, B) is scratch: the outputs
    are summed there so that every loop over copies is innermost and branch-free."""
    N, n, m, p, d = dims[0], dims[1], dims[2], dims[3], dims[5]
    lo = local_offsets(n, m, p)
    o_xid, o_xs, o_x = lo[0], lo[2], lo[7]
    for r in range(2 + 2 * N):
        for b in range(b0, b0 + nb):
            E[r, b] = 0.0
    for i in range(N):
        base = i * d
        for c in range(m):
            for b in range(b0, b0 + nb):
                G[0, b] = 0.0
                G[1, b] = 0.0
                G[2, b] = 0.0
            for k in range(n):
                cc = Cm[i, c, k]
                for b in range(b0, b0 + nb):
                    G[0, b] += cc * X[base + o_xid + k, b]
                    G[1, b] += cc * X[base + o_xs + k, b]
                    G[2, b] += cc * X[base + o_x + k, b]
            for b in range(b0, b0 + nb):
                d1 = abs(G[1, b] - G[0, b])
                d2 = abs(G[2, b] - G[1, b])
                e1 = E[2 + i, b]
                e2 = E[2 + N + i, b]
                E[2 + i, b] = d1 if d1 > e1 else e1
                E[2 + N + i, b] = d2 if d2 > e2 else e2
        for b in range(b0, b0 + nb):
            e1 = E[2 + i, b]
            e2 = E[2 + N + i, b]
            E[0, b] = e1 if e1 > E[0, b] else E[0, b]
            E[1, b] = e2 if e2 > E[1, b] else E[1, b]


@jit(inline="always")
def _finite(X, xmax, b0, nb, ok):
    # ok[b] = every state of copy b finite and within |x| <= xmax (NaN fails the comparison).
    # A select, not a branch, so that the loop over copies vectorises.
    for b in range(b0, b0 + nb):
        ok[b] = 1
    for r in range(X.shape[0]):
        for b in range(b0, b0 + nb):
            ok[b] = ok[b] if abs(X[r, b]) <= xmax else 0


@jit()
def _record_event(ev, ev_count, t, i, b, link, t_send, V, vrow):
    # Rows (time, sender, copy, link, send time, value (m)): link -1 for a broadcast, e for a
    # delivery on link e; the value is read from rows vrow.. of V.
    if ev.shape[0] == 0:
        return
    k = ev_count[0]
    if k < ev.shape[0]:
        ev[k, 0] = t
        ev[k, 1] = i
        ev[k, 2] = b
        ev[k, 3] = link
        ev[k, 4] = t_send
        for c in range(ev.shape[1] - 5):
            ev[k, 5 + c] = V[vrow + c, b]
    ev_count[0] = k + 1


@jit()
def _send(i, b, t, X, H, net, dims, bcount, ev, ev_count, chan, CF, CI):
    broadcast(i, b, t, X, H, net, dims, chan, CF, CI, ev, ev_count)
    bcount[i, b] += 1
    o_own = held_offsets(dims[0], dims[2], dims[5])[0]
    _record_event(ev, ev_count, t, i, b, np.int64(-1), t, H, o_own + i * dims[2])


@jit()
def _fire(PHI, t, b, X, H, net, dims, bcount, ev, ev_count, chan, CF, CI):
    for i in range(dims[0]):
        if PHI[i, b] >= 0.0:
            _send(i, b, t, X, H, net, dims, bcount, ev, ev_count, chan, CF, CI)


@jit()
def _phi_at(t, X, H, Q, b, net, dims, trig, lapnorm, dt, PHI, G, tt, agents, na):
    # The largest trigger function of agents[:na] in copy b at time t.
    tt[b] = t
    trigger_phi(tt, X, H, Q, b, 1, net, dims, trig, lapnorm, dt, PHI, G, agents, na)
    return _max_over(PHI, b, agents, na)


@jit()
def _lower_bound(arr, v, lo):
    # First index q >= lo with arr[q] >= v (arr sorted ascending, and lo not past the answer):
    # a gallop from lo, then bisection, so that a sweep over agents in order costs O(log gap)
    # per agent rather than O(log size).
    size = arr.shape[0]
    hi = lo
    step = 1
    while hi < size and arr[hi] < v:
        lo = hi + 1
        hi += step
        step *= 2
    if hi > size:
        hi = size
    while lo < hi:
        mid = (lo + hi) // 2
        if arr[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@jit(inline="always")
def _navigator_step(i, b, s, X, Xn, H, net, dims, Kn, q):
    """Xn[navigator rows of agent i, b] = one RK4 step of size s of agent i's navigator alone.

    Its nonzeros of M are searched from index ``q`` (0, or what this returned for an earlier
    agent); returns the index past them.

    The navigator's derivative (x_s, z_s) depends only on its own states and the held
    broadcasts (``cvec``), and ``navenv.dynamics`` puts no other term on its rows, so this is
    ``rk4`` restricted to those rows: the same operations in the same order, the same numbers.
    The event locator uses it to find an agent's crossing without integrating the whole copy.
    """
    M_row, M_col, M_val = net.M_row, net.M_col, net.M_val
    N, n, m, p, d = dims[0], dims[1], dims[2], dims[3], dims[5]
    o_cv = held_offsets(N, m, d)[3]
    r0 = i * d + local_offsets(n, m, p)[2]
    w = n + p
    q0 = _lower_bound(M_row, r0, q)
    q1 = _lower_bound(M_row, r0 + w, q0)
    for r in range(w):
        Kn[4, r] = X[r0 + r, b]
    for st in range(4):
        for r in range(w):
            Kn[st, r] = H[o_cv + r0 + r, b]
        for q in range(q0, q1):
            Kn[st, M_row[q] - r0] += M_val[q] * Kn[4, M_col[q] - r0]
        if st < 3:
            c = 0.5 * s if st < 2 else s
            for r in range(w):
                Kn[4, r] = X[r0 + r, b] + c * Kn[st, r]
    h6 = s / 6.0
    for r in range(w):
        Xn[r0 + r, b] = X[r0 + r, b] + h6 * (Kn[0, r] + 2.0 * Kn[1, r] + 2.0 * Kn[2, r] + Kn[3, r])
    return q1


@jit()
def _max_over(PHI, b, agents, na):
    # max of PHI[agents[:na], b] (na >= 1), NaN where the first is NaN, as the kernel has always
    # taken it.
    g = PHI[agents[0], b]
    for j in range(1, na):
        if PHI[agents[j], b] > g:
            g = PHI[agents[j], b]
    return g


@jit(inline="always")
def _navigators_step(b, s, X, Xn, H, net, dims, agents, na, Kn):
    # _navigator_step for agents[:na] (ascending) of copy b.
    q = np.int64(0)
    for j in range(na):
        q = _navigator_step(agents[j], b, s, X, Xn, H, net, dims, Kn, q)


@jit()
def _locate_and_step(b, t0, dt, have_full, continuous, state, net, dims, terms, trig, lapnorm,
                     xmax, out, channel, scratch, steps, callback):
    """Advance copy b over one substep [t0, t0 + dt] in pieces: each event inside it is located
    and fired exactly, and the substep is split at each packet arrival.

    ``have_full``: on entry Xn[:, b] holds the full step of dt from X[:, b] (1), or only its
    navigators' rows (2: ``_navigators_step``; the whole copy is not stepped), or nothing
    (0). Either way the first piece sees the numbers of the full step. ``continuous``: the
    trigger is checked inside the substep. Returns False when the state diverged (X[:, b] then
    holds the last finite state). ``scratch`` and ``steps``: ``_setup``'s.

    The trigger reads only the navigators (and the held values), whose rows of a whole-copy
    step are those of ``_navigator_step`` bit for bit: after an event the rest of the substep is
    searched with the navigators alone, and the whole copy is stepped only to the next event or
    to the end, so k event instants cost k + 1 whole-copy steps here, besides the step or sweep
    that found the first (a whole-copy look-ahead after each event made it 2k; at N = 10^4 a
    whole step is the whole cost of an event). A copy that diverges inside the substep is
    caught at the first whole step that leaves the bound; the events before it fire."""
    X, H, Q = state.X, state.H, state.Q
    bcount, ev, ev_count = out.bcount, out.ev, out.ev_count
    chan, CF, CI = channel
    Xn, K, Xs, W, ts, tb, scr, PHI, G, tt, ok, cand, every, Kn = scratch
    fast, batch, fast_on = steps
    N = dims[0]
    has_channel = CF.shape[0] > 0
    o_tn = channel_offsets(dims[4], chan[2][0], dims[2])[4]
    t = t0
    t_end = t0 + dt
    tol = EVENT_TOL_REL * dt
    ttol = TIME_TOL_REL * dt
    # Every rule but the periodic one reads the navigators; every rule but the centralized one
    # is local (an agent's function depends on its own navigator and held values only).
    reads_x = trig[0] != TRIG_PERIODIC
    local = trig[0] != TRIG_CENTRAL
    # A trigger's internal state is integrated along each piece (``_trial_state``).
    stateful = _stateful(trig)
    full = have_full
    for _piece in range(1000000):
        if has_channel and CF[o_tn, b] <= t + ttol:
            deliver_due(b, t + ttol, H, net, dims, chan, CF, CI, ev, ev_count)
            full = 0
        h = t_end - t
        if h <= tol:
            break
        if has_channel and CF[o_tn, b] < t_end - ttol:
            h = CF[o_tn, b] - t
        gc = -1.0
        if continuous:
            if full == 0 and reads_x:
                _navigators_step(b, h, X, Xn, H, net, dims, every, N, Kn)
            if stateful:
                tb[b] = t  # the piece's start, for a plug-in's state
                _trial_state(tb, X, Xn, h, H, Q, G, b, ONE, net, dims, trig, every, N)
            gc = _phi_at(t + h, Xn, H, Q, b, net, dims, trig, lapnorm, dt, PHI, G, tt, every, N)
            if gc != gc:
                return False  # only a non-finite navigator makes a trigger function NaN
        if gc < 0.0:
            # full is 0 or 1 here: with 2 the caller found phi >= 0 on the same navigator rows
            # at the same instant (t_end - t0 is exact, so t0 + h == t_end), i.e. gc >= 0.
            if full != 1:
                tb[b] = t
                if fast_on == 1:
                    # The generated step of this network (navenv._codegen): rk4's numbers.
                    # Called here, not through a helper, so that no array changes hands
                    # (refcounts).
                    fast(t, h, X.ctypes, Xn.ctypes, H.ctypes, Q.ctypes, Q.shape[0], W.ctypes,
                         terms.ctypes, dims.ctypes, net.indptr.ctypes, net.src.ctypes,
                         net.w.ctypes)
                elif fast_on == 2:
                    batch(tb.ctypes, h, X.ctypes, Xn.ctypes, H.ctypes, Q.ctypes, Q.shape[0],
                          X.shape[1], terms.ctypes, scr.ctypes, b, 1)
                else:
                    rk4(tb, h, X, Xn, K, Xs, ts, H, Q, W, net, dims, terms, b, ONE, callback)
                _finite(Xn, xmax, b, 1, ok)
                if not ok[b]:
                    return False
            if stateful:
                _trial_state(tb, X, Xn, h, H, Q, G, b, ONE, net, dims, trig, every, N)
                _accept_state(Q, b, trig, N)
            for r in range(X.shape[0]):
                X[r, b] = Xn[r, b]
            t = t + h
            full = 0
            if t >= t_end - tol:
                break
            continue
        full = 0
        # Illinois (modified regula falsi) on g(tau) = max_i phi_i(navigators at t + tau),
        # g(0) < 0, with the navigators integrated alone. A local rule: only the agents whose
        # phi >= 0 at t + h can cross, and only their navigators decide where.
        nc = N
        agents = every
        if local:
            nc = 0
            for i in range(N):
                if PHI[i, b] >= 0.0:
                    cand[nc] = i
                    nc += 1
            agents = cand
        if stateful:
            _trial_state(tb, X, X, 0.0, H, Q, G, b, ONE, net, dims, trig, agents, nc)
        ga = _phi_at(t, X, H, Q, b, net, dims, trig, lapnorm, dt, PHI, G, tt, agents, nc)
        a = 0.0
        c = h
        side = 0
        for _it in range(EVENT_MAXIT):
            if c - a <= tol or gc <= EVENT_FTOL:
                break
            # ga >= 0 too when a new threshold (an env action) is already below the gap at the
            # piece's start; then the two can be equal (a navigator at rest) and the secant is
            # undefined: bisect, which walks to the start, where the agent fires.
            den = gc - ga
            s = a - ga * (c - a) / den if den > 0.0 else 0.5 * (a + c)
            if not (s > a and s < c):
                s = 0.5 * (a + c)
            # Only the agents' navigator rows of Xn are meaningful here (none for a time rule).
            if reads_x:
                _navigators_step(b, s, X, Xn, H, net, dims, agents, nc, Kn)
            if stateful:
                _trial_state(tb, X, Xn, s, H, Q, G, b, ONE, net, dims, trig, agents, nc)
            # _phi_at rather than trigger_phi inlined here: one copy of its body fewer, for a
            # call per iteration.
            gs = _phi_at(t + s, Xn, H, Q, b, net, dims, trig, lapnorm, dt, PHI, G, tt, agents, nc)
            if gs >= 0.0:
                c = s
                gc = gs
                if side == 1:
                    ga *= 0.5
                side = 1
            else:
                a = s
                ga = gs
                if side == -1:
                    gc *= 0.5
                side = -1
        # Step exactly to the event instant t + c and fire every agent whose phi >= 0 there.
        tb[b] = t
        if fast_on == 1:
            fast(t, c, X.ctypes, Xn.ctypes, H.ctypes, Q.ctypes, Q.shape[0], W.ctypes,
                 terms.ctypes, dims.ctypes, net.indptr.ctypes, net.src.ctypes, net.w.ctypes)
        elif fast_on == 2:
            batch(tb.ctypes, c, X.ctypes, Xn.ctypes, H.ctypes, Q.ctypes, Q.shape[0], X.shape[1],
                  terms.ctypes, scr.ctypes, b, 1)
        else:
            rk4(tb, c, X, Xn, K, Xs, ts, H, Q, W, net, dims, terms, b, ONE, callback)
        _finite(Xn, xmax, b, 1, ok)
        if not ok[b]:
            return False
        if stateful:
            # eta at the instant; the trial then equals it, as _phi_at at h = 0 needs.
            _trial_state(tb, X, Xn, c, H, Q, G, b, ONE, net, dims, trig, every, N)
            _accept_state(Q, b, trig, N)
        for r in range(X.shape[0]):
            X[r, b] = Xn[r, b]
        t = t + c
        best = _phi_at(t, X, H, Q, b, net, dims, trig, lapnorm, dt, PHI, G, tt, every, N)
        if best < 0.0:
            # Rounding put the located instant a hair before the crossing: fire the closest.
            for i in range(N):
                if PHI[i, b] == best:
                    PHI[i, b] = 0.0
        _fire(PHI, t, b, X, H, net, dims, bcount, ev, ev_count, chan, CF, CI)
    if has_channel:
        deliver_due(b, t_end + ttol, H, net, dims, chan, CF, CI, ev, ev_count)
    return True


def _advance_chunk(b0, nb, nsub, dt, state, force, net, dims, terms, trig, lapnorm, xmax, out,
                   channel, scratch, steps, callback):
    """Advance copies b0 .. b0 + nb - 1 by nsub substeps of dt (see ``advance``; ``scratch``
    and ``steps``: ``_setup``'s)."""
    X, H, Q, kstep, status = state
    bcount, acc, acc_agent, rec, ev, ev_count = out
    chan, CF, CI = channel
    Xn, K, Xs, W, ts, tb, scr, PHI, G, tt, ok, _, every, Kn = scratch
    fast, batch, fast_on = steps
    N = dims[0]
    S = X.shape[0]
    B = X.shape[1]
    kind = trig[0]
    stateful = _stateful(trig)
    sample_every = trig[2]
    continuous = kind != TRIG_NONE and sample_every == 0
    has_channel = CF.shape[0] > 0
    o_tn = channel_offsets(dims[4], chan[2][0], dims[2])[4]
    ttol = TIME_TOL_REL * dt
    Cm = net.C
    E = np.empty((2 + 2 * N, B))
    fired = np.zeros(B, dtype=np.int64)
    stepped = np.zeros(B, dtype=np.int64)
    take = np.zeros(B, dtype=np.bool_)
    # Broadcasts requested at the start of the call (t = 0, or the env's broadcast actions).
    for b in range(b0, b0 + nb):
        if status[b] != ST_RUNNING:
            continue
        t = kstep[b] * dt
        for i in range(N):
            if force[i, b]:
                _send(i, b, t, X, H, net, dims, bcount, ev, ev_count, chan, CF, CI)
    record = rec.shape[0] > 0
    if record:
        for r in range(S):
            for b in range(b0, b0 + nb):
                rec[0, r, b] = X[r, b]
    # e at the start of the call, for the trapezoid rule.
    _errors(X, b0, nb, dims, Cm, E, G)
    for b in range(b0, b0 + nb):
        acc[4, b] = E[0, b]
        acc[5, b] = E[1, b]
    for i in range(2 * N):
        for b in range(b0, b0 + nb):
            acc_agent[2 * N + i, b] = E[2 + i, b]
    # One copy right after a substep with an event (events come in runs where broadcasts are
    # frequent, as in a large network): the navigators alone (their rows of a whole step, bit
    # for bit) tell whether the trigger fires in the substep, and the whole step is taken only
    # if it does not, since with an event the locator steps the copy in pieces and would throw
    # it away. Elsewhere that look costs more than it saves (about 200 ns per substep of the
    # paper's four agents, with about one event per 250 substeps), and many copies share one
    # batched whole step that costs little per copy.
    busy = False
    for k in range(nsub):
        ahead = nb == 1 and continuous and busy
        for b in range(b0, b0 + nb):
            tb[b] = kstep[b] * dt
            fired[b] = 0
            tt[b] = tb[b] + dt
        if ahead:
            if kind != TRIG_PERIODIC:
                _navigators_step(b0, dt, X, Xn, H, net, dims, every, N, Kn)
            if stateful:
                _trial_state(tb, X, Xn, dt, H, Q, G, np.int64(b0), ONE, net, dims, trig, every,
                             N)
            # _phi_at, not trigger_phi inlined here: one copy of its body fewer.
            top = _phi_at(tt[b0], Xn, H, Q, np.int64(b0), net, dims, trig, lapnorm, dt, PHI, G,
                          tt, every, N)
            fired[b0] = 1 if top >= 0.0 else 0
            ok[b0] = 1
        if not ahead or fired[b0] == 0:
            if fast_on == 1:
                fast(tb[b0], dt, X.ctypes, Xn.ctypes, H.ctypes, Q.ctypes, Q.shape[0],
                     W.ctypes, terms.ctypes, dims.ctypes, net.indptr.ctypes, net.src.ctypes,
                     net.w.ctypes)
            elif fast_on == 2:
                batch(tb.ctypes, dt, X.ctypes, Xn.ctypes, H.ctypes, Q.ctypes, Q.shape[0], B,
                      terms.ctypes, scr.ctypes, b0, nb)
            else:
                rk4(tb, dt, X, Xn, K, Xs, ts, H, Q, W, net, dims, terms, np.int64(b0),
                    np.int64(nb), callback)
            _finite(Xn, xmax, b0, nb, ok)
            if stateful and not ahead:
                _trial_state(tb, X, Xn, dt, H, Q, G, np.int64(b0), np.int64(nb), net, dims, trig,
                             every, N)
        if continuous and not ahead:
            trigger_phi(tt, Xn, H, Q, b0, nb, net, dims, trig, lapnorm, dt, PHI, G, every, N)
            for b in range(b0, b0 + nb):
                fired[b] = 1 if _max_over(PHI, b, every, N) >= 0.0 else 0
        if has_channel:
            # A packet arriving inside the substep changes the held values there: the full
            # step is not valid for that copy.
            for b in range(b0, b0 + nb):
                if CF[o_tn, b] < tb[b] + dt - ttol:
                    fired[b] = 2
        # Copies without an event take the full step (vectorised: a select, not a branch);
        # the others go in pieces.
        for b in range(b0, b0 + nb):
            take[b] = ok[b] == 1 and fired[b] == 0 and status[b] == ST_RUNNING
        for r in range(S):
            for b in range(b0, b0 + nb):
                X[r, b] = Xn[r, b] if take[b] else X[r, b]
        if stateful:
            for b in range(b0, b0 + nb):
                if take[b]:
                    _accept_state(Q, b, trig, N)
        for b in range(b0, b0 + nb):
            stepped[b] = 0
            if status[b] != ST_RUNNING:
                continue
            # A copy whose whole step diverged in a substep with an event goes through the
            # locator as one copy that never took that step does (the step's navigator rows are
            # valid): the events before the divergence fire, and one copy and a batch agree.
            good = ok[b] == 1 or fired[b] != 0
            if good and fired[b] != 0:
                full = 0 if fired[b] == 2 else (2 if ahead or ok[b] == 0 else 1)
                good = _locate_and_step(b, tb[b], dt, full, continuous, state, net, dims, terms,
                                        trig, lapnorm, xmax, out, channel, scratch, steps,
                                        callback)
            elif good and has_channel and CF[o_tn, b] <= tb[b] + dt + ttol:
                deliver_due(b, tb[b] + dt + ttol, H, net, dims, chan, CF, CI, ev, ev_count)
            busy = fired[b] == 1
            if not good:
                status[b] = ST_DIVERGED
                continue
            kstep[b] += 1
            stepped[b] = 1
            if kind != TRIG_NONE and sample_every > 0 and kstep[b] % sample_every == 0:
                t1 = kstep[b] * dt
                if stateful:
                    _trial_state(tb, X, X, 0.0, H, Q, G, b, ONE, net, dims, trig, every, N)
                _phi_at(t1, X, H, Q, b, net, dims, trig, lapnorm, dt, PHI, G, tt, every, N)
                _fire(PHI, t1, b, X, H, net, dims, bcount, ev, ev_count, chan, CF, CI)
        _errors(X, b0, nb, dims, Cm, E, G)
        # Selects rather than branches, so that the loops over copies vectorise.
        for b in range(b0, b0 + nb):
            on = stepped[b] == 1
            e0 = E[0, b]
            e1 = E[1, b]
            acc[0, b] = acc[0, b] + 0.5 * dt * (acc[4, b] + e0) if on else acc[0, b]
            acc[1, b] = acc[1, b] + 0.5 * dt * (acc[5, b] + e1) if on else acc[1, b]
            acc[4, b] = e0 if on else acc[4, b]
            acc[5, b] = e1 if on else acc[5, b]
            acc[2, b] = e0 if on and e0 > acc[2, b] else acc[2, b]
            acc[3, b] = e1 if on and e1 > acc[3, b] else acc[3, b]
        for i in range(2 * N):
            for b in range(b0, b0 + nb):
                on = stepped[b] == 1
                a = acc_agent[i, b] + 0.5 * dt * (acc_agent[2 * N + i, b] + E[2 + i, b])
                acc_agent[i, b] = a if on else acc_agent[i, b]
                acc_agent[2 * N + i, b] = E[2 + i, b] if on else acc_agent[2 * N + i, b]
        if record:
            for r in range(S):
                for b in range(b0, b0 + nb):
                    rec[k + 1, r, b] = X[r, b]


# Inlined into both entry points. In ``advance_one`` b0 = 0 and nb = 1 are constants, so every
# loop over copies folds away (a call would run each of those loops' runtime checks once per
# substep). In ``advance_many`` inlining costs nothing at run time and saves a compile: a called
# ``advance_chunk`` would be a library of its own, optimised and turned into machine code once for
# itself and again inside ``advance_many``'s (about 12 s of CPU, a tenth of the cold compile).
_advance_inlined = jit(inline="always")(_advance_chunk)


@jit()
def _scratch(N, n, m, p, B):
    S = N * local_offsets(n, m, p)[8]
    Xn = np.empty((S, B))
    K = np.empty((4, S, B))
    Xs = np.empty((S, B))
    W = np.empty((workspace_rows(N, n, m), B))
    ts = np.empty(B)
    tb = np.empty(B)
    return Xn, K, Xs, W, ts, tb


def advance(nsub, dt, state, force, net, dims, terms, trig, lapnorm, xmax, out, channel,
            fast_addr, fast_on, callback):
    """Advance every copy by nsub substeps of dt, firing the trigger's events exactly.

    ``state``, ``net``, ``out`` and ``channel``: a ``State``, ``KernelNet``, ``Outputs`` and
    ``Channel``, or plain tuples in their field order. ``force[i, b]`` makes agent i of copy b
    broadcast at the start. ``out``: ``bcount`` (N, B) counts broadcasts, ``acc`` (6, B)
    accumulates [integral of e_nav, integral of e_real, max e_nav, max e_real, last e_nav, last
    e_real] (trapezoid on the substep grid), ``acc_agent`` (4N, B) the per-agent integrals and
    last values; ``rec`` (nsub + 1, S, B) records X when it has rows and ``ev`` (cap, 5 + m)
    records each broadcast and delivery (``_record_event``) when it has rows (``ev_count[0]``
    counts them all, so ``ev_count[0] > cap`` means the buffer was too small). ``channel``: the
    channel's tables and state (zero rows of ``CF`` and ``CI``: the ideal channel). Copies whose
    state leaves |x| <= xmax or turns non-finite stop with status ST_DIVERGED, keeping their
    last finite state. ``fast_on``: 1 = ``fast_addr`` is the network's generated single-copy
    step (used for one copy only), 2 = its generated batched step (any B), 0 = the generic rk4.

    Plain Python, in both builds: it picks ``advance_one`` (one copy) or ``advance_many``, two
    compiled entry points, so that a run compiles only the one it uses (each holds a whole copy
    of ``_advance_chunk``, the larger part of the kernel's cold compile).
    """
    entry = advance_one if state[0].shape[1] == 1 else advance_many
    # Plain tuples, as the simulator passes them: one compile of each entry point.
    entry(nsub, dt, tuple(state), force, tuple(net), dims, terms, trig, lapnorm, xmax, tuple(out),
          tuple(channel), fast_addr, fast_on, callback)


@jit(inline="always")
def _setup(X, Q, dims, fast_addr, fast_on):
    # The work arrays of ``_advance_chunk`` and the generated steps as callables.
    N, n, m, p = dims[0], dims[1], dims[2], dims[3]
    B = X.shape[1]
    Xn, K, Xs, W, ts, tb = _scratch(N, n, m, p, B)
    d = local_offsets(n, m, p)[8]
    scr = np.empty((block_offsets(N, n, m, d)[5] + Q.shape[0]) * BLOCK if fast_on == 2 else 0)
    scratch = Scratch(Xn, K, Xs, W, ts, tb, scr, np.empty((N, B)), np.empty((7, B)), np.empty(B),
                      np.empty(B, dtype=np.int64), np.empty(N, dtype=np.int64), np.arange(N),
                      np.empty((5, n + p)))
    return scratch, Steps(_step_at(fast_addr), _batch_step_at(fast_addr), fast_on)


@jit(inline="always")
def _borrow(state, force, dims, terms, trig, out, channel):
    # The entry point's arguments as borrowed views, the groups named.
    X, H, Q, kstep, status = state
    bcount, acc, acc_agent, rec, ev, ev_count = out
    chan, CF, CI = channel
    return (State(_borrowed(X), _borrowed(H), _borrowed(Q), _borrowed(kstep), _borrowed(status)),
            _borrowed(force), _borrowed(dims), _borrowed(terms), _borrowed(trig),
            Outputs(_borrowed(bcount), _borrowed(acc), _borrowed(acc_agent), _borrowed(rec),
                    _borrowed(ev), _borrowed(ev_count)),
            Channel(chan, _borrowed(CF), _borrowed(CI)))


@jit(inline="always")
def _borrow_net(net):
    net = KernelNet(*net)
    return KernelNet(
        _borrowed(net.M_row), _borrowed(net.M_col), _borrowed(net.M_val), _borrowed(net.P_row),
        _borrowed(net.P_col), _borrowed(net.P_val), _borrowed(net.c_out), _borrowed(net.c_base),
        _borrowed(net.C), _borrowed(net.indptr), _borrowed(net.src), _borrowed(net.w),
        _borrowed(net.out_ptr), _borrowed(net.out_link), _borrowed(net.R), _borrowed(net.k),
        _borrowed(net.c_val), _borrowed(net.plant_rows))


@jit(nogil=True)
def advance_one(nsub, dt, state, force, net, dims, terms, trig, lapnorm, xmax, out, channel,
                fast_addr, fast_on, callback):
    """``advance`` for one copy (X has one column)."""
    state, force, dims, terms, trig, out, channel = _borrow(state, force, dims, terms, trig, out,
                                                            channel)
    net = _borrow_net(net)
    scratch, steps = _setup(state.X, state.Q, dims, fast_addr, fast_on)
    _advance_inlined(0, 1, nsub, dt, state, force, net, dims, terms, trig, lapnorm, xmax, out,
                     channel, scratch, steps, callback)


@jit(nogil=True)
def advance_many(nsub, dt, state, force, net, dims, terms, trig, lapnorm, xmax, out, channel,
                 fast_addr, fast_on, callback):
    """``advance`` for any number of copies."""
    state, force, dims, terms, trig, out, channel = _borrow(state, force, dims, terms, trig, out,
                                                            channel)
    net = _borrow_net(net)
    if fast_on == 1 and state.X.shape[1] != 1:
        fast_on = 0
    scratch, steps = _setup(state.X, state.Q, dims, fast_addr, fast_on)
    _advance_inlined(0, state.X.shape[1], nsub, dt, state, force, net, dims, terms, trig,
                     lapnorm, xmax, out, channel, scratch, steps, callback)


#: The callees of both entry points that ``type_callees`` compiles ahead: those their typing
#: reaches last (about 40 % of the callees' compile), so that another process has them cached
#: by the time it gets there (``navenv._warmup``'s "callees" part).
TYPED_AHEAD = ("_phi_at", "rk4", "deliver_due", "_fire")


@jit(cache=False)  # typed afresh at each use, so that a test sees what it types
def type_callees(nsub, dt, state, force, net, dims, terms, trig, lapnorm, xmax, out, channel,
                 fast_addr, fast_on, callback):
    """Compile (into the cache) the callees of :data:`TYPED_AHEAD` with the types the entry
    points give them, and run nothing: a call returns at once, but its typing compiles every
    callee below it.

    Numba compiles a callee when its caller's typing reaches the call, one after the other in
    one process. Run in a second process while the first compiles an entry point, this takes
    the callees that the entry point's typing reaches last; the entry point then loads them
    from the cache. Each call mirrors one in ``_advance_chunk``: a call whose argument types
    differ from the kernel's compiles a second signature, which the kernel does not use
    (``tests/test_warmup.py`` checks that each callee's cache holds one signature)."""
    state, force, dims, terms, trig, out, channel = _borrow(state, force, dims, terms, trig, out,
                                                            channel)
    net = _borrow_net(net)
    sc = _setup(state.X, state.Q, dims, fast_addr, fast_on)[0]
    if nsub >= 0:
        return
    X, H, Q = state.X, state.H, state.Q
    chan, CF, CI = channel
    ev, ev_count = out.ev, out.ev_count
    N = dims[0]
    b = state.kstep[0]
    _phi_at(sc.tt[0], sc.Xn, H, Q, np.int64(0), net, dims, trig, lapnorm, dt, sc.PHI, sc.G, sc.tt,
            sc.every, N)
    rk4(sc.tb, dt, X, sc.Xn, sc.K, sc.Xs, sc.ts, H, Q, sc.W, net, dims, terms, np.int64(0),
        np.int64(1), callback)
    deliver_due(b, sc.tb[b] + dt, H, net, dims, chan, CF, CI, ev, ev_count)
    _fire(sc.PHI, sc.tb[b], b, X, H, net, dims, out.bcount, ev, ev_count, chan, CF, CI)
