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


#: ``dpotrf(kind, uplo, n, a, lda) -> info`` callable from compiled code (see :func:`_lapack_potrf`).
lapack_potrf = _lapack_potrf()
#: ``dgesv(kind, n, nrhs, a, lda, ipiv, b, ldb) -> info`` callable from compiled code, and the
#: numpy integer type of its pivots (``ipiv``) (see :func:`_lapack_gesv`).
lapack_gesv, lapack_int = _lapack_gesv()
#: ``dgeqrf(kind, m, n, a, lda, tau) -> info`` and ``dorgqr(kind, m, n, k, a, lda, tau) -> info``
#: callable from compiled code (see :func:`_lapack_qr`).
lapack_geqrf, lapack_orgqr = _lapack_qr()

__all__ = ["compiled", "lapack_geqrf", "lapack_gesv", "lapack_int", "lapack_orgqr", "lapack_potrf", "timed_import",
           "warm_up_time"]
