"""Compiled hot paths: numba, with its on-disk cache, for the controller's scalar loops.

flatslip's 500 Hz loop and its planners spend their time in short loops over a few floats (the
SLIP integrator, small matrix assembly), where the Python interpreter, not the arithmetic, is
the cost. Those loops are compiled with numba (a wheel on every platform flatslip supports; no
compiler is needed on the user's machine).

* Kernels are compiled **eagerly**, with explicit signatures, when the module defining them is
  imported: the first call in a run never compiles, so a run's timings do not depend on whether
  the cache was warm. :func:`warm_up_time` reports what the imports cost.
* ``cache=True`` keeps the machine code in ``__pycache__`` next to the source (or numba's user
  cache directory when that is read-only; ``NUMBA_CACHE_DIR`` overrides both), so only the
  first import on a machine compiles.
* No ``fastmath``: the kernels do the IEEE operations of the Python code they replace, in the
  same order, so their results are bit-identical to it (tests/test_fast_paths.py checks that).

Numba is a hard dependency (``pyproject.toml``): without it this module raises an ImportError
that says how to install it, rather than falling back silently to slow code.
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np

try:
    import numba as _numba
except ImportError as exc:  # pragma: no cover - numba is a declared dependency
    raise ImportError(
        "flatslip needs numba for its compiled control loop (flatslip.core.numerics.jit); it is a declared "
        "dependency: install it with `pip install 'numba>=0.60'` (a wheel, no compiler needed)"
    ) from exc

#: Seconds spent importing (compiling or loading from the cache) each module of kernels, by name.
_IMPORT_SECONDS: dict[str, float] = {}


def compiled(signature):
    """Decorator: ``numba.njit(signature, cache=True)``, compiled at import (module docstring)."""
    return _numba.njit(signature, cache=True, nogil=True)


class timed_import:
    """Context manager recording how long a module's kernels took to compile or load.

    Use as ``with timed_import(__name__): ...`` around the ``@compiled`` definitions.
    """

    def __init__(self, name: str):
        self.name = name

    def __enter__(self) -> timed_import:
        self._t0 = time.perf_counter()
        _notice.start()
        return self

    def __exit__(self, *exc) -> None:
        _notice.stop()
        _IMPORT_SECONDS[self.name] = _IMPORT_SECONDS.get(self.name, 0.0) + time.perf_counter() - self._t0


class _CompileNotice:
    """One line on stderr when importing kernels takes longer than :data:`NOTICE_AFTER` s.

    Why: with an empty cache the first import compiles for tens of seconds (README, "Compiled
    kernels") before a command prints anything, which looks like a hang. A warm import (about
    1 s) stays silent. The line is printed once per process, from a timer thread, so that it
    appears while the compilation runs.
    """

    def __init__(self) -> None:
        self._timer: threading.Timer | None = None
        self._depth = 0
        self.printed = False

    def start(self) -> None:
        self._depth += 1
        if self._depth == 1 and not self.printed and self._timer is None:
            self._timer = threading.Timer(NOTICE_AFTER, self._print)
            self._timer.daemon = True
            self._timer.start()

    def stop(self) -> None:
        self._depth = max(0, self._depth - 1)
        if self._depth == 0 and self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _print(self) -> None:
        self.printed = True
        print("flatslip: compiling the controller's numba kernels (the first import on this machine takes "
              "up to a minute; they are cached for later runs)...", file=sys.stderr, flush=True)


#: Seconds of kernel import after which :class:`_CompileNotice` says that kernels are compiling.
NOTICE_AFTER: float = 3.0
_notice = _CompileNotice()


def warm_up_time() -> dict[str, float]:
    """Seconds each imported module of kernels took to compile (cold cache) or load (warm), s."""
    return dict(_IMPORT_SECONDS)


def _lapack_potrf():
    """LAPACK's ``dpotrf`` for compiled code (numba's own binding to scipy's LAPACK, the library
    ``scipy.linalg.lapack`` calls). ``np.linalg.cholesky`` inside numba factors the upper
    triangle; numpy's factors the lower one, and the two round differently, so kernels that must
    give numpy's bits call ``dpotrf`` with ``uplo='L'`` through this."""
    from numba import types
    from numba.np.linalg import ensure_lapack

    ensure_lapack()
    return types.ExternalFunction(
        "numba_xxpotrf", types.intc(types.char, types.char, types.intp, types.CPointer(types.float64), types.intp))


def _lapack_gesv():
    """LAPACK's ``dgesv`` for compiled code, through numba's binding (see :func:`_lapack_potrf`).
    ``np.linalg.solve`` in numba calls the same routine, but its generic checks and copies took
    6 s of the first compilation here, against well under one for the bare call."""
    from numba import types
    from numba.np.linalg import F_INT_nbtype, F_INT_nptype, ensure_lapack

    ensure_lapack()
    sig = types.intc(types.char, types.intp, types.intp, types.CPointer(types.float64), types.intp,
                     types.CPointer(F_INT_nbtype), types.CPointer(types.float64), types.intp)
    return types.ExternalFunction("numba_xgesv", sig), F_INT_nptype


def _lapack_qr():
    """LAPACK's ``dgeqrf`` and ``dorgqr`` for compiled code, through numba's bindings (the calls
    numba's ``np.linalg.qr`` makes, without its generic code, which took 1.5 s to compile)."""
    from numba import types
    from numba.np.linalg import ensure_lapack

    ensure_lapack()
    p = types.CPointer(types.float64)
    geqrf = types.ExternalFunction("numba_ez_geqrf", types.intc(types.char, types.intp, types.intp, p, types.intp, p))
    orgqr = types.ExternalFunction("numba_ez_xxgqr",
                                   types.intc(types.char, types.intp, types.intp, types.intp, p, types.intp, p))
    return geqrf, orgqr


def _blas():
    """BLAS's ``dgemm``, ``dgemv`` and ``ddot`` for compiled code, through numba's bindings (the
    calls numba's ``@`` makes: scipy's OpenBLAS, the routines numpy's ``@`` calls too). Why not
    ``@`` itself: its generic typing, checks and copies cost about a second of the first
    compilation per operand layout (the planner and MPC kernels took 30 s to compile with it),
    and the bare calls give the same bits (:func:`matmul_into`).

    A cached kernel embeds the helpers below that it calls, and numba's cache checks only the
    kernel's own source file: after editing them, delete the callers' ``__pycache__`` caches."""
    from numba import types
    from numba.np.linalg import ensure_blas

    ensure_blas()
    p = types.CPointer(types.float64)
    c, i = types.char, types.intp
    gemm = types.ExternalFunction("numba_xxgemm", types.intc(c, c, c, i, i, i, p, p, i, p, i, p, p, i))
    gemv = types.ExternalFunction("numba_xxgemv", types.intc(c, c, i, i, p, p, i, p, p, p))
    dot = types.ExternalFunction("numba_xxdot", types.intc(c, c, i, p, p, p))
    return gemm, gemv, dot


_blas_gemm, _blas_gemv, _blas_dot = _blas()


_M = "float64[:, ::1]"
_V = "float64[::1]"


# One eager signature per helper: called from kernels with constant flags, numba would otherwise
# compile one specialisation per flag value (a literal type), each costing a few tenths of a
# second of the first import.
@_numba.njit(f"void({_M}, boolean, {_M}, boolean, {_M})", cache=True, nogil=True)
def matmul_into(a, ta, b, tb, out):  # pragma: no cover - compiled
    """``out = op(a) @ op(b)`` for C-contiguous float64 matrices, ``op(x) = x.T`` when its flag
    (``ta``, ``tb``) is True: numba's ``a @ b`` (``a.T`` a transposed view), the same BLAS call
    with the same arguments, so the same bits, without its compile cost (:func:`_blas`): ``dgemm``,
    or, as numba (and numpy) do for a one-row or one-column factor, ``dgemv`` or ``ddot``.
    ``out`` (m, n) C-contiguous, not aliasing the operands; shapes are the caller's to check."""
    m = out.shape[0]
    n = out.shape[1]
    k = a.shape[0] if ta else a.shape[1]
    if m == 0 or n == 0:
        return
    if k == 0:
        out[:, :] = 0.0
        return
    ab = np.empty(2)
    ab[0] = 1.0
    ab[1] = 0.0
    if n == 1 and m == 1:
        _blas_dot(ord("d"), 0, k, a.ctypes, b.ctypes, out.ctypes)
    elif n == 1:  # matrix times vector: b's k entries are contiguous in either orientation
        _blas_gemv(ord("d"), ord("n") if ta else ord("t"), a.shape[1], a.shape[0], ab.ctypes, a.ctypes, a.shape[1],
                   b.ctypes, ab[1:].ctypes, out.ctypes)
    elif m == 1:  # vector times matrix: op(b)ᵀ a
        _blas_gemv(ord("d"), ord("t") if tb else ord("n"), b.shape[1], b.shape[0], ab.ctypes, b.ctypes, b.shape[1],
                   a.ctypes, ab[1:].ctypes, out.ctypes)
    else:
        # Column-major BLAS sees each C array transposed: outᵀ = op(b)ᵀ op(a)ᵀ.
        _blas_gemm(ord("d"), ord("t") if tb else ord("n"), ord("t") if ta else ord("n"), n, m, k, ab.ctypes,
                   b.ctypes, b.shape[1], a.ctypes, a.shape[1], ab[1:].ctypes, out.ctypes, n)


@_numba.njit(f"void({_M}, boolean, {_V}, {_V})", cache=True, nogil=True)
def matvec_into(a, ta, x, out):  # pragma: no cover - compiled
    """``out = op(a) @ x`` for a C-contiguous float64 matrix ``a`` (``op(a) = a.T`` when ``ta``)
    and contiguous vectors: numba's ``@`` (the same ``dgemv`` call, the same bits)."""
    if out.shape[0] == 0:
        return
    if x.shape[0] == 0:
        out[:] = 0.0
        return
    ab = np.empty(2)
    ab[0] = 1.0
    ab[1] = 0.0
    _blas_gemv(ord("d"), ord("n") if ta else ord("t"), a.shape[1], a.shape[0], ab.ctypes, a.ctypes, a.shape[1],
               x.ctypes, ab[1:].ctypes, out.ctypes)


@_numba.njit(f"float64({_V}, {_V})", cache=True, nogil=True)
def dot(x, y):  # pragma: no cover - compiled
    """``x @ y`` of two contiguous float64 vectors: numba's ``@`` (the same ``ddot``, the same bits)."""
    r = np.empty(1)
    if x.shape[0] == 0:
        return 0.0
    _blas_dot(ord("d"), 0, x.shape[0], x.ctypes, y.ctypes, r.ctypes)
    return r[0]


#: ``dpotrf(kind, uplo, n, a, lda) -> info`` callable from compiled code (see :func:`_lapack_potrf`).
lapack_potrf = _lapack_potrf()
#: ``dgesv(kind, n, nrhs, a, lda, ipiv, b, ldb) -> info`` callable from compiled code, and the
#: numpy integer type of its pivots (``ipiv``) (see :func:`_lapack_gesv`).
lapack_gesv, lapack_int = _lapack_gesv()
#: ``dgeqrf(kind, m, n, a, lda, tau) -> info`` and ``dorgqr(kind, m, n, k, a, lda, tau) -> info``
#: callable from compiled code (see :func:`_lapack_qr`).
lapack_geqrf, lapack_orgqr = _lapack_qr()

__all__ = ["compiled", "dot", "lapack_geqrf", "lapack_gesv", "lapack_int", "lapack_orgqr", "lapack_potrf",
           "matmul_into", "matvec_into", "timed_import", "warm_up_time"]
