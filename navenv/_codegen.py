"""Network-specialised RK4 steps (one copy, or a batch of copies), generated from the packed
network.

The generic kernel (``navenv._kernel.rk4``) walks index arrays: for one copy (B = 1, the
PettingZoo env and ``simulate``) its loops, not its arithmetic, set the pace (≈ 1.5 µs per
substep for the paper's four agents, against ≈ 0.55 µs for a bare loop over the same nonzeros);
for a batch, its pass over the (rows, B) arrays per nonzero is memory traffic. Here the same
sums are written out once per network as straight-line code with every index and coefficient a
literal, compiled by numba as a C callback (``cfunc``) that the kernel calls through a function
pointer. The kernel itself is compiled once; only these small functions are compiled per
network, and cached on disk. The batched step runs that body over blocks of copies in a
scratch block, where the compiler vectorises it across copies (``generate``).

It is not a second copy of the physics: it is emitted from the arrays that the generic ``rhs``
reads (``Network.packed``), term by term in the order ``rhs`` adds them, with the uncertainty
delegated to the kernel's own ``uncertainty`` (inlined, with the network's tables as constants).
Without fastmath every operation is the same IEEE operation (vectorised or not), so the result
is bit-identical to ``rk4`` (``tests/test_codegen.py`` checks both steps on the paper's scenario
and a general network, and that a changed coefficient would fail).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import pathlib
import sys
import tempfile
import threading
import time
import warnings

from navenv import _kernel

__all__ = ["MAX_BATCH_ROWS", "MAX_ROWS", "generate", "on_disk", "signature", "step_function"]

# Above this many state rows the generated code takes long to compile (24 rows: 3-7 s; 192
# rows: 35-57 s measured), and the generic kernel's per-row work, not its loops, dominates.
MAX_ROWS = 96
# A network's step is compiled once its single-copy substeps in this process reach this count
# per 24 state rows (the compile time grows with the rows; at 24 rows it saves ≈ 1 µs per
# substep), or at once when it is on disk.
AMORTISE_SUBSTEPS = 100_000
# The batched step: its straight-line body is vectorised across copies, and compiles slower
# (≈ 30 s at 24 rows with an uncertainty), so fewer rows, and it waits for this many
# copy-substeps per 24 rows (≈ 10 s of the generic batched kernel at 24 rows).
MAX_BATCH_ROWS = 48
AMORTISE_COPY_SUBSTEPS = 20_000_000

_lock = threading.Lock()
_loaded: dict[str, object] = {}
_usage: dict[str, int] = {}
_failed: set[str] = set()


_KERNEL_TAG = "# kernel source sha256 "


@functools.cache
def _kernel_sha() -> str:
    # In every step's source (so in its key): a kernel edit makes new steps.
    return hashlib.sha256(pathlib.Path(_kernel.__file__).read_bytes()).hexdigest()


# Steps of another kernel source unused for this long are deleted (another installed version
# sharing the folder keeps its own while it is in use: loading a step touches its marker).
PRUNE_AFTER_S = 7 * 24 * 3600


def _prune(folder: pathlib.Path) -> None:
    """Delete the steps (and numba's cache of them in ``folder/__pycache__``) generated for
    another kernel source and unused for ``PRUNE_AFTER_S``: a few hundred KB each add up. Best
    effort: any error leaves the rest."""
    current = (_KERNEL_TAG + _kernel_sha()).encode()
    now = time.time()
    for path in folder.glob("step_*.py"):
        try:
            with path.open("rb") as f:
                f.readline()
                if f.readline().strip() == current:
                    continue
            marker = path.with_suffix(".ok")
            used = marker.stat().st_mtime if marker.exists() else path.stat().st_mtime
            if now - used < PRUNE_AFTER_S:
                continue
            for stale in [path, marker, *(folder / "__pycache__").glob(f"{path.stem}.*")]:
                stale.unlink(missing_ok=True)
        except Exception:  # another process may be pruning too
            continue


def _lit(v) -> str:
    return repr(float(v))


def _ints(a) -> str:
    return "np.array([" + ", ".join(str(int(v)) for v in a.ravel()) + "], dtype=np.int64)"


def generate(network, batched: bool = False) -> str:
    """The Python source of the specialised step for ``network`` (see the module docstring).

    ``batched``: the step of any range of copies of a (rows, B) batch instead of one copy. It
    copies ``_kernel.BLOCK`` copies at a time into one scratch block (``_kernel.block_offsets``)
    and runs the same straight-line body over the block's columns: with every access a fixed
    row of one array of known row stride, the compiler vectorises the loop across copies (on
    the batch arrays themselves, their runtime row stride defeats it and a power-of-two B makes
    the rows of one copy collide in the cache).
    """
    pk = network.packed
    net = pk.net
    N, n, m, p, E, d = (int(v) for v in pk.dims)
    M_row, M_col, M_val = net.M_row, net.M_col, net.M_val
    P_row, P_col, P_val = net.P_row, net.P_col, net.P_val
    c_out, c_base, c_val = net.c_out, net.c_base, net.c_val
    indptr, src, w = net.indptr, net.src, net.w
    plant_rows = net.plant_rows
    S = N * d
    nm = N * m
    lo = _kernel.local_offsets(n, m, p)
    o_cv = _kernel.held_offsets(N, m, d)[3]
    has_unc = pk.terms.shape[0] > 0
    out: list[str] = []
    ind = "            " if batched else "    "
    def cell(array: str, offset: int, column: str):
        # The source of one entry: row offset + r of ``array`` (in column ``column``).
        return lambda r: f"{array}[{offset + r}{column}]"

    if batched:
        oX, oH, oT, oW, oO, oQ = (int(v) for v in _kernel.block_offsets(N, n, m, d))
        held, work, load, store = (cell("SCR", oH, ", j"), cell("WB", 0, ", j"),
                                   cell("SCR", oX, ", j"), cell("SCR", oO, ", j"))
        unc_call = "uncertainty(WB, QB, j)"
    else:
        held, work, load, store = (cell("H", o_cv, ""), cell("W", 0, ", 0"), cell("X", 0, ""),
                                   cell("XO", 0, ""))
        unc_call = "uncertainty(W, Q)"

    def emit(line: str) -> None:
        out.append(ind + line)

    def rhs(xv: str, kv: str) -> None:
        # The sums of _kernel.rhs, in its order; parenthesised so that each "+" is the
        # generic loop's "+=".
        for tag, o in (("yid", lo[0]), ("yr", lo[7])):
            acc = ["0.0"] * nm
            for q in range(c_out.shape[0]):
                r = int(c_out[q])
                acc[r] = f"({acc[r]} + {_lit(c_val[q])} * {xv}{int(c_base[q]) + o})"
            for r in range(nm):
                emit(f"{tag}{r} = {acc[r]}")
        for i in range(N):
            for c in range(m):
                s = "0.0"
                for e in range(indptr[i], indptr[i + 1]):
                    s = f"({s} + {_lit(w[e])} * yid{int(src[e]) * m + c})"
                emit(f"aid{i * m + c} = {s}")
        if has_unc:
            for r in range(nm):
                emit(f"{work(r)} = yr{r}")
            emit(f"{work(nm + N * n)} = t")
            emit(unc_call)
        acc = [held(r) for r in range(S)]
        for q in range(M_row.shape[0]):
            r = int(M_row[q])
            acc[r] = f"({acc[r]} + {_lit(M_val[q])} * {xv}{int(M_col[q])})"
        for q in range(P_row.shape[0]):
            r = int(P_row[q])
            acc[r] = f"({acc[r]} + {_lit(P_val[q])} * aid{int(P_col[q])})"
        for r in range(N * n):
            rr = int(plant_rows[r])
            term = work(nm + r) if has_unc else "0.0"
            acc[rr] = f"({acc[rr]} + {term})"
        for r in range(S):
            emit(f"{kv}{r} = {acc[r]}")

    def head(line: str) -> None:
        out.append(line)

    head(f"# Generated by navenv._codegen: N={N}, n={n}, m={m}, p={p}, links={E}"
         f"{', batched' if batched else ''}.")
    head(f"{_KERNEL_TAG}{_kernel_sha()}")
    head("import numpy as np")
    head("from numba import carray, cfunc, njit")
    head("")
    head("from navenv._build import compiled")
    head("from navenv._codegen import signature")
    head("")
    if has_unc:
        # The uncertainty is the kernel's own function, inlined with this network's tables as
        # constants (which lets the compiler drop its dispatch over term kinds).
        args, first = ("W, Q, b", "b") if batched else ("W, Q", "0")
        head(f"TERMS = {_ints(pk.terms)}.reshape({pk.terms.shape[0]}, 4)")
        head(f"DIMS = {_ints(pk.dims)}")
        head(f"INDPTR = {_ints(indptr)}")
        head(f"SRC = {_ints(src)}")
        head("WEIGHT = np.array([" + ", ".join(_lit(v) for v in w) + "])")
        head("")
        head("")
        head("@njit(cache=True)" if not batched else "@njit(inline=\"always\")")
        head(f"def uncertainty({args}):")
        head(f"    compiled.uncertainty(W[{nm + N * n}], W[:{nm}], W, {nm}, Q, TERMS, DIMS, "
             f"INDPTR, SRC, WEIGHT, {first}, 1, None)")
    head("")
    head("")
    head(f"@cfunc(signature({batched}), cache=True)")
    if batched:
        L = _kernel.BLOCK
        head("def step(tp, h, xp, xop, hp, qp, q_rows, B, terms_p, sp, b0, nb):")
        head("    T = carray(tp, (B,))")
        head(f"    X = carray(xp, ({S}, B))")
        head(f"    XO = carray(xop, ({S}, B))")
        head(f"    H = carray(hp, ({o_cv + S}, B))")
        if has_unc:
            head("    Q = carray(qp, (q_rows, B))[carray(terms_p, (4,))[1]:]")
            head("    nq = Q.shape[0]")
        else:
            head("    nq = 0")
        # One scratch block with a literal row stride: [X | cvec | t | W | X out | Q].
        head(f"    SCR = carray(sp, ({oQ} + nq, {L}))")
        head(f"    WB = SCR[{oW}:{oO}]")
        head(f"    QB = SCR[{oQ}:]")
        head(f"    for k0 in range(b0, b0 + nb, {L}):")
        head(f"        nk = min({L}, b0 + nb - k0)")
        head(f"        for r in range({S}):")
        head("            for j in range(nk):")
        head(f"                SCR[{oX} + r, j] = X[r, k0 + j]")
        head(f"                SCR[{oH} + r, j] = H[{o_cv} + r, k0 + j]")
        if has_unc:
            head("        for r in range(nq):")
            head("            for j in range(nk):")
            head(f"                SCR[{oQ} + r, j] = Q[r, k0 + j]")
        head("        for j in range(nk):")
        head(f"            SCR[{oT}, j] = T[k0 + j]")
        head("        for j in range(nk):")
    else:
        head("def step(t0, h, xp, xop, hp, qp, q_rows, wp, tp, dp, ip, sp, gp):")
        head(f"    X = carray(xp, ({S},))")
        head(f"    XO = carray(xop, ({S},))")
        head(f"    H = carray(hp, ({o_cv + S},))")
        if has_unc:
            # The kernel's table starts the uncertainty's rows of Q after the trigger's.
            head("    Q = carray(qp, (q_rows, 1))[carray(tp, (4,))[1]:]")
            head(f"    W = carray(wp, ({nm + N * n + 1}, 1))")
    for r in range(S):
        emit(f"x{r} = {load(r)}")
    if batched:
        emit(f"t0 = SCR[{oT}, j]")
    emit("t = t0")
    rhs("x", "ka")
    for s, (prev, kv) in enumerate((("ka", "kb"), ("kb", "kc"), ("kc", "kd")), start=1):
        emit(f"c = {'0.5 * h' if s < 3 else 'h'}")
        for r in range(S):
            emit(f"s{r} = x{r} + c * {prev}{r}")
        emit("t = t0 + c")
        rhs("s", kv)
    emit("h6 = h / 6.0")
    for r in range(S):
        emit(f"{store(r)} = x{r} + h6 * (ka{r} + 2.0 * kb{r} + 2.0 * kc{r} + kd{r})")
    if batched:
        head(f"        for r in range({S}):")
        head("            for j in range(nk):")
        head(f"                XO[r, k0 + j] = SCR[{oO} + r, j]")
    return "\n".join(out) + "\n"


def signature(batched: bool = False):
    """The numba signature of the generated steps (``_kernel.STEP_SIGNATURE``, or
    ``_kernel.BATCH_STEP_SIGNATURE`` for ``batched``)."""
    return _kernel.BATCH_STEP_SIGNATURE if batched else _kernel.STEP_SIGNATURE


def _cache_dirs() -> list[pathlib.Path]:
    """Where steps live: ``$NAVENV_CACHE_DIR/steps`` or ``~/.cache/navenv/steps``, then a
    private per-user folder in the temporary directory (when the first is not writable)."""
    root = os.environ.get("NAVENV_CACHE_DIR")
    if root:
        first = pathlib.Path(root) / "steps"
    else:
        home = pathlib.Path(os.environ.get("XDG_CACHE_HOME", pathlib.Path.home() / ".cache"))
        first = home / "navenv" / "steps"
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return [first, pathlib.Path(tempfile.gettempdir()) / f"navenv-steps-{uid}"]


def _usable(path: pathlib.Path, private: bool) -> bool:
    # A folder we can write to; the temporary one must be ours alone, since what is in it is
    # imported (and numba's cache next to it unpickled).
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        if private:
            st = path.stat()
            if (hasattr(os, "getuid") and st.st_uid != os.getuid()) or st.st_mode & 0o077:
                return False
        return os.access(path, os.W_OK)
    except OSError:
        return False


def _import(name: str, path: pathlib.Path):
    # Registered under its own name: numba's disk cache re-imports the defining module.
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module.step


def _key(network, batched: bool) -> tuple[str, str]:
    source = generate(network, batched)
    return hashlib.sha256(source.encode()).hexdigest()[:20], source


def on_disk(network, batched: bool = False) -> bool:
    """Whether the generated step of ``network`` would load without a compile: loaded in this
    process, marked compiled in a cache folder, or never made (too many rows, or the fast path
    off)."""
    if os.environ.get("NAVENV_SPECIALISE", "auto") == "0":
        return True
    if network.N * network.local_size > (MAX_BATCH_ROWS if batched else MAX_ROWS):
        return True
    key = _key(network, batched)[0]
    return key in _loaded or any((f / f"step_{key}.ok").exists() for f in _cache_dirs())


def step_function(network, substeps: int = 0, *, force: bool = False, batched: bool = False):
    """The compiled specialised step of ``network``, or None (too large, or not yet worth it).

    ``substeps``: single-copy substeps (``batched``: copy-substeps) about to be run; once a
    network's count in this process reaches ``AMORTISE_SUBSTEPS`` (``AMORTISE_COPY_SUBSTEPS``)
    per 24 state rows (or ``force``) its step is compiled. A step already on disk is loaded at
    once. ``NAVENV_SPECIALISE=0`` turns the fast path off, ``=1`` compiles at once. Any failure
    (no writable cache folder, a failed compile) is reported once as a warning and the generic
    kernel is used.
    """
    mode = os.environ.get("NAVENV_SPECIALISE", "auto")
    if mode == "0" or _kernel._PURE or (network.packed.terms[:, 0] == _kernel.UNC_PLUGIN).any():
        return None  # a compiled user term is called at its address, never inlined
    # The key is content (the source's hash), so it may travel with a pickled network; the
    # compiled function (an address in this process) stays in this module.
    memos = network.__dict__.get("_navenv_step_key")
    if not isinstance(memos, dict):
        memos = {}
        object.__setattr__(network, "_navenv_step_key", memos)
    # Keyed by the kernel source too: a network pickled under another kernel regenerates.
    slot = (batched, _kernel_sha())
    memo = memos.get(slot)
    if memo is None:
        rows = network.N * network.local_size
        limit = MAX_BATCH_ROWS if batched else MAX_ROWS
        memo = memos[slot] = ((*_key(network, batched), rows) if rows <= limit
                              else (None, None, rows))
    key, source, rows = memo
    if key is None or key in _failed:
        return None
    fn = _loaded.get(key)
    if fn is not None:
        return fn
    threshold = AMORTISE_COPY_SUBSTEPS if batched else AMORTISE_SUBSTEPS
    with _lock:
        fn = _loaded.get(key)
        if fn is not None:
            return fn
        before = _usage.get(key)
        _usage[key] = (before or 0) + int(substeps)
        due = _usage[key] >= threshold * max(1.0, rows / 24)
        if before is not None and not (due or force or mode == "1"):
            return None  # the disk was looked at on the first call
        folders = _cache_dirs()
        # Written after a compile succeeded: numba's cache of it is then on disk (wherever
        # NUMBA_CACHE_DIR puts it), so loading costs no compile.
        ready = [f for f in folders if (f / f"step_{key}.ok").exists()]
        if not (ready or due or force or mode == "1"):
            return None
        try:
            folder = next((f for f in ready + folders
                           if _usable(f, private=f is folders[-1])), None)
            if folder is None:
                raise OSError(f"no writable private folder among {[str(f) for f in folders]}")
            path = folder / f"step_{key}.py"
            if not path.exists() or path.read_text() != source:
                tmp = path.with_suffix(f".tmp{os.getpid()}")
                tmp.write_text(source)
                os.replace(tmp, path)
            fn = _import(f"navenv_steps.step_{key}", path)
            path.with_suffix(".ok").touch()
        except Exception as exc:  # any failure falls back to the generic kernel
            _failed.add(key)
            warnings.warn(f"navenv: the generated step could not be built ({exc!r}); using "
                          "the generic kernel (NAVENV_SPECIALISE=0 silences this)",
                          RuntimeWarning, stacklevel=3)
            return None
        _loaded[key] = fn
        if not ready:  # a new step: the time to forget those of other kernels
            _prune(folder)
        return fn
