"""A thin layer over dense quadratic-program solvers.

Every QP in flatslip has the form::

    minimise    ½ xᵀ P x + qᵀ x
    subject to  G x ≤ h,   A x = b,   lb ≤ x ≤ ub

with x of size n. Two entry points:

* :class:`DenseQP` holds preallocated problem arrays of a fixed size. A controller that
  solves a QP of the same shape at every tick fills the arrays in place (``qp.P[...] = ...``)
  and calls :meth:`DenseQP.solve`; with the default solver ``"daqp"`` nothing is allocated
  per call except the solution returned by daqp itself.
* :func:`solve_qp` solves a one-off problem given as arrays (it builds a :class:`DenseQP`).

Solvers: ``"daqp"`` (the default) is called through daqp's native API: its constraint format
``blower ≤ [x_bounded; C x] ≤ bupper`` with per-row ``sense`` flags lets the equalities, the
inequalities and the bounds share one buffer, so no stacking is needed at solve time. With the
daqp release whose C structures this module declares (:data:`DAQP_DIRECT_VERSIONS`), a
:class:`DenseQP` calls daqp's C entry point ``daqp_quadprog`` itself (ctypes), with structures
built once that point at its buffers: the call ``daqp.solve`` makes, with the same arguments
and the same settings, without its per-call argument conversion (about a third of a WBC
solve). Any other daqp version, or settings that are not plain solver parameters, go through
``daqp.solve``; both give the same bits (tests/test_qp.py). Any other solver name is passed to
:func:`qpsolvers.solve_problem` (any *dense* solver installed, e.g. ``"quadprog"``); see
:func:`available_solvers`.

Row layout of the daqp buffers (also what :class:`DenseQP` exposes as views)::

    bupper/blower = [ ub/lb (n) | b (n_eq) | h / -inf (n_ineq) ]
    C             =           [ A (n_eq, n) ; G (n_ineq, n) ]

Infinite entries of ``h``, ``lb`` or ``ub`` mean "no constraint" (daqp never activates them),
so a row can be switched off at run time by setting its bound to ``inf`` instead of
reshaping the problem.

Failures: :meth:`DenseQP.solve` returns a :class:`QPResult` whose ``ok`` is False and whose
``status`` says why (``x`` is then zeros, never NaN or a partial iterate), or raises
:class:`~flatslip.core.errors.SolverError` when called with ``raise_on_failure=True``.
"""

from __future__ import annotations

import ctypes
import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from flatslip.core.errors import InvalidInputError, SolverError
from flatslip.core.numerics.jit import compiled, timed_import

#: Meaning of daqp's exit flags (daqp >= 0.5). Positive flags are successes.
DAQP_EXITFLAGS: dict[int, str] = {
    1: "optimal",
    2: "optimal (soft constraints violated)",
    -1: "primal infeasible",
    -2: "cycling detected",
    -3: "unbounded",
    -4: "iteration limit reached",
    -5: "nonconvex problem",
    -6: "initial active set overdetermined",
    -7: "time limit reached",
}


def daqp_status(flag: int) -> str:
    """:class:`QPResult`'s status for daqp's exit flag ``flag`` (its meaning, or the number)."""
    return DAQP_EXITFLAGS.get(flag) or f"daqp exit flag {flag}"


_DAQP_EQUALITY = 5  # daqp "sense" flag of an equality row
_new = object.__new__


with timed_import(__name__):

    @compiled("void(float64[:], float64[:], float64[:], float64[:], int32[:], int32)")
    def _daqp_rows(b, b_lower, lb, ub, sense, equality):  # pragma: no cover - compiled
        """``b_lower[:] = b`` and ``sense[i] = equality if lb[i] == ub[i] else 0`` (copies and
        comparisons only: what np.copyto, np.equal and np.multiply did, in one call)."""
        for i in range(b.shape[0]):
            b_lower[i] = b[i]
        for i in range(lb.shape[0]):
            sense[i] = equality if lb[i] == ub[i] else 0

    @compiled("boolean(float64[:])")
    def _all_finite(x):  # pragma: no cover - compiled
        """Whether every entry of ``x`` is finite."""
        for i in range(x.shape[0]):
            if not math.isfinite(x[i]):
                return False
        return True


@functools.cache
def _daqp():
    """The daqp module, imported once (an import statement per solve costs a dictionary lookup
    and a lock)."""
    import daqp

    return daqp


#: daqp releases whose C structures ``DAQPProblem``, ``DAQPSettings`` and ``DAQPResult``
#: (daqp's types.h and api.h) are the ones declared below: only these are called directly.
DAQP_DIRECT_VERSIONS = ("0.11.0",)

_c_int, _c_double, _c_ptr = ctypes.c_int, ctypes.c_double, ctypes.c_void_p


class _DAQPProblem(ctypes.Structure):
    """daqp 0.11's ``DAQPProblem``: sizes n, m (bounds + rows), ms (bounds), the data pointers."""

    _fields_ = [("n", _c_int), ("m", _c_int), ("ms", _c_int), ("H", _c_ptr), ("f", _c_ptr), ("A", _c_ptr),
                ("bupper", _c_ptr), ("blower", _c_ptr), ("sense", _c_ptr), ("break_points", _c_ptr),
                ("nh", _c_int), ("problem_type", _c_int)]


#: daqp 0.11's ``DAQPSettings``, in its order; the defaults are read from ``daqp.solve``'s
#: signature (what that function passes when a keyword is not given).
_DAQP_SETTINGS = (("primal_tol", _c_double), ("dual_tol", _c_double), ("zero_tol", _c_double),
                  ("pivot_tol", _c_double), ("progress_tol", _c_double), ("cycle_tol", _c_int),
                  ("iter_limit", _c_int), ("fval_bound", _c_double), ("eps_prox", _c_double),
                  ("eta_prox", _c_double), ("rho_soft", _c_double), ("rel_subopt", _c_double),
                  ("abs_subopt", _c_double), ("sing_tol", _c_double), ("refactor_tol", _c_double),
                  ("time_limit", _c_double), ("w_soft", _c_double), ("eq_reduction", _c_int),
                  ("presolve", _c_int))


class _DAQPSettings(ctypes.Structure):
    _fields_ = list(_DAQP_SETTINGS)


class _DAQPResult(ctypes.Structure):
    """daqp 0.11's ``DAQPResult``: x and lam point at caller-owned buffers daqp fills."""

    _fields_ = [("x", _c_ptr), ("lam", _c_ptr), ("fval", _c_double), ("soft_slack", _c_double),
                ("exitflag", _c_int), ("iter", _c_int), ("nodes", _c_int), ("solve_time", _c_double),
                ("setup_time", _c_double)]


@functools.cache
def _daqp_direct():
    """(daqp's ``daqp_quadprog`` as a ctypes function, the default settings as a dict) when the
    installed daqp is one of :data:`DAQP_DIRECT_VERSIONS` and a test problem solved both ways
    gives the same bits, else None (then every solve goes through ``daqp.solve``)."""
    import inspect
    from importlib import metadata

    daqp = _daqp()
    try:
        if metadata.version("daqp") not in DAQP_DIRECT_VERSIONS:
            return None
        params = inspect.signature(daqp.solve).parameters
        defaults = {name: params[name].default for name, _ in _DAQP_SETTINGS}
        # The extension module is already loaded: this maps the same library, the GIL held (a
        # solve of these sizes takes microseconds).
        fn = ctypes.PyDLL(daqp.__file__).daqp_quadprog
    except (metadata.PackageNotFoundError, KeyError, ValueError, TypeError, AttributeError, OSError):
        return None
    fn.restype = None
    fn.argtypes = [_c_ptr, _c_ptr, _c_ptr]
    direct = (fn, defaults, _DAQPSettings(**defaults))
    # One small problem with an equality, a bound, an active and an inactive inequality.
    qp = DenseQP(3, 1, 2)
    qp.P[:] = [[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]]
    qp.q[:] = [1.0, -2.0, 0.5]
    qp.A[:] = [[1.0, 1.0, 1.0]]
    qp.b[:] = [0.3]
    qp.G[:] = [[1.0, -1.0, 0.0], [0.0, 1.0, 2.0]]
    qp.h[:] = [-0.2, 5.0]
    qp.lb[:] = [-1.0, -np.inf, 0.0]
    qp.ub[:] = [1.0, np.inf, 0.0]
    _daqp_rows(qp.b, qp._b_lower, qp.lb, qp.ub, qp._sense_vars, _DAQP_EQUALITY)
    x, fval, exitflag, info = daqp.solve(*qp.daqp_buffers)
    _, args, res, x_direct, _ = qp._direct_call(direct)
    fn(*args)
    same = (np.array_equal(x, x_direct) and fval == res.fval and exitflag == res.exitflag == 1
            and info["iterations"] == res.iter)
    return direct if same else None


#: The symbol under which compiled code calls daqp's ``daqp_quadprog`` (:func:`daqp_quadprog`).
_DAQP_SYMBOL = "flatslip_daqp_quadprog"
#: A C function of that signature that does nothing: the symbol's target without daqp's library
#: (kernel_buffers() then gives None, so compiled code never calls it; a kernel that names the
#: symbol still compiles and loads from the cache).
_DAQP_STUB = ctypes.CFUNCTYPE(None, ctypes.c_int64, ctypes.c_int64, ctypes.c_int64)(lambda *_: None)


def _register_daqp_symbol() -> None:
    """Make daqp's C entry point callable from compiled code: LLVM's symbol table, where numba
    resolves an external function when it compiles a kernel or loads one from its cache, so this
    runs at import. Whether compiled code may call it (the installed daqp's structures are the
    ones declared here) is :func:`_daqp_direct`'s to say, at the first solve
    (:meth:`DenseQP.kernel_buffers`); without daqp's library the symbol is the stub."""
    try:
        target = ctypes.PyDLL(_daqp().__file__).daqp_quadprog
    except (ImportError, OSError, AttributeError):  # pragma: no cover - daqp is a declared dependency
        target = _DAQP_STUB
    import llvmlite.binding

    llvmlite.binding.add_symbol(_DAQP_SYMBOL, ctypes.cast(target, ctypes.c_void_p).value)


def available_solvers() -> list[str]:
    """Names accepted by ``solver=``: ``"daqp"`` plus every dense solver qpsolvers finds."""
    names = ["daqp"]
    try:
        import qpsolvers

        names += [s for s in qpsolvers.dense_solvers if s != "daqp"]
    except ImportError:  # pragma: no cover - qpsolvers is a declared dependency
        pass
    return names


@dataclass(frozen=True)
class QPResult:
    """Outcome of one QP solve.

    Attributes:
        x: Solution, shape (n,). Zeros when ``ok`` is False (never NaN).
        ok: True when the solver reports an optimal solution.
        status: Human-readable status (``"optimal"`` or the failure reason).
        solver: Name of the solver that ran.
        objective: ½ xᵀPx + qᵀx at ``x`` (``nan`` when ``ok`` is False).
        iterations: Solver iterations (-1 when the backend does not report them).
        solve_time: Wall time of the solver call in s (assembly excluded).
        exitflag: Backend's raw status code (daqp's exit flag; 1/0 for qpsolvers backends).
    """

    x: np.ndarray
    ok: bool
    status: str
    solver: str
    objective: float
    iterations: int = -1
    solve_time: float = 0.0
    exitflag: int = 0


class DenseQP:
    """A dense QP of fixed size with preallocated arrays, filled in place and re-solved.

    Args:
        n: Number of decision variables.
        n_eq: Number of equality rows (``A``, ``b``).
        n_ineq: Number of inequality rows (``G``, ``h``); an inequality row may also carry a
            lower bound through :attr:`h_lower` (``h_lower ≤ G x ≤ h``), which costs one
            row instead of two.
        solver: ``"daqp"`` (native API) or the name of a dense qpsolvers backend.
        settings: Solver settings passed through as keyword arguments (daqp: e.g.
            ``iter_limit``, ``primal_tol``; qpsolvers: backend options).

    Attributes (all preallocated; write into them, do not rebind):
        P: Cost Hessian (n, n), symmetric positive (semi)definite.
        q: Cost gradient (n,).
        A: Equality matrix (n_eq, n), a view into the shared constraint buffer.
        b: Equality right-hand side (n_eq,).
        G: Inequality matrix (n_ineq, n), a view into the shared constraint buffer.
        h: Inequality upper bounds (n_ineq,), ``inf`` disables a row.
        h_lower: Inequality lower bounds (n_ineq,), ``-inf`` by default.
        lb, ub: Variable bounds (n,), ``∓inf`` by default.
        flat: Every float buffer above in one array, [P (n·n, row-major) | q (n) | C = [A; G]
            (m·n, row-major) | upper = [ub | b | h] (n + m) | lower = [lb | b | h_lower] (n + m)],
            m = n_eq + n_ineq (daqp's layout, module docstring).
        daqp_buffers: (P, q, C, upper, lower, sense), the arrays daqp is called with.
    """

    def __init__(self, n: int, n_eq: int = 0, n_ineq: int = 0, solver: str = "daqp", **settings):
        if n <= 0 or n_eq < 0 or n_ineq < 0:
            raise InvalidInputError(
                f"DenseQP: sizes must be n > 0, n_eq >= 0, n_ineq >= 0, got n={n}, n_eq={n_eq}, n_ineq={n_ineq}"
            )
        if solver not in available_solvers():
            raise InvalidInputError(
                f"DenseQP: unknown QP solver {solver!r}; available dense solvers: {', '.join(available_solvers())}"
            )
        self.n, self.n_eq, self.n_ineq = int(n), int(n_eq), int(n_ineq)
        self.solver = solver
        self.settings = dict(settings)
        m = self.n_eq + self.n_ineq
        # All float buffers are contiguous views of one array (daqp reads them in place; compiled
        # code that fills the whole problem gets one argument: flat, layout in the class docstring).
        sizes = np.cumsum([0, n * n, n, m * n, n + m, n + m])
        self.flat = np.zeros(int(sizes[-1]))
        self.P = self.flat[sizes[0] : sizes[1]].reshape(n, n)
        self.q = self.flat[sizes[1] : sizes[2]]
        self._C = self.flat[sizes[2] : sizes[3]].reshape(m, n)
        self.A = self._C[: self.n_eq]
        self.G = self._C[self.n_eq :]
        self._upper = self.flat[sizes[3] : sizes[4]]
        self._lower = self.flat[sizes[4] : sizes[5]]
        self._upper[:] = np.inf
        self._lower[:] = -np.inf
        self.ub = self._upper[:n]
        self.lb = self._lower[:n]
        self.b = self._upper[n : n + self.n_eq]
        self._b_lower = self._lower[n : n + self.n_eq]
        self.h = self._upper[n + self.n_eq :]
        self.h_lower = self._lower[n + self.n_eq :]
        self.b[:] = 0.0
        self.h[:] = 0.0
        self._sense = np.zeros(n + m, dtype=np.int32)
        self._sense[n : n + self.n_eq] = _DAQP_EQUALITY
        self._sense_vars = self._sense[:n]
        #: The daqp-layout buffers (P, q, C, upper, lower, sense) (module docstring), for code that
        #: fills the whole problem at once (a compiled assembly); the named views above share them.
        self.daqp_buffers = (self.P, self.q, self._C, self._upper, self._lower, self._sense)
        #: Set by code that has already written ``b`` into daqp's lower bounds and the variables'
        #: equality flags (what :meth:`solve` would do first); :meth:`solve` clears it.
        self.rows_prepared = False
        # daqp's C call on these buffers (_direct_call), built at the second solve (a QP solved
        # once costs what daqp.solve costs); None: not solved yet, True: solved once, False:
        # through daqp.solve.
        self._direct = None

    def __getstate__(self):
        # The C structures hold this object's buffer addresses: a copy builds its own.
        state = self.__dict__.copy()
        state["_direct"] = None
        return state

    def _direct_call(self, direct):
        """(the ``daqp_quadprog`` function, its (result, problem, settings) addresses, the result
        structure, the solution buffer (n,), what must outlive the call), or False when a setting
        is not a plain daqp parameter of the declared type."""
        fn, defaults, default_settings = direct
        if not set(self.settings) <= set(defaults):
            return False  # e.g. warm starts: daqp.solve handles them
        if self.settings:
            try:
                settings = _DAQPSettings(**{**defaults, **self.settings})
            except TypeError:  # e.g. a float iteration limit: daqp.solve converts it
                return False
        else:
            # This QP's own copy: daqp_quadprog changes settings during a solve (branch and bound,
            # AVI iterations) and restores them after, and compiled callers (kernel_buffers) call
            # it without the GIL, so two QPs solved at once must not share one structure.
            settings = _DAQPSettings.from_buffer_copy(default_settings)
        n, m, rows = self.n, self.n + self.n_eq + self.n_ineq, self.n_eq + self.n_ineq
        # x (n) | lam (m), which daqp fills: a ctypes buffer (its address is free), seen by numpy.
        out_c = (ctypes.c_double * (n + m))()
        out = np.frombuffer(out_c)
        arrays = (self.P, self.q, self._C, self._upper, self._lower)
        if all(a.base is self.flat for a in arrays):
            # Offsets into self.flat (its layout: the class docstring): one address lookup instead
            # of five (an ndarray's .ctypes costs microseconds).
            a0 = self.flat.ctypes.data
            a1 = a0 + 8 * n * n
            a2 = a1 + 8 * n
            a3 = a2 + 8 * rows * n
            addr = (a0, a1, a2, a3, a3 + 8 * m)
        else:  # views made independent (a deep copy copies each view on its own)
            addr = tuple(a.ctypes.data for a in arrays)
        # daqp.solve's own call: no break points, a QP (not an AVI), the n bounds first (ms = n).
        problem = _DAQPProblem(n, m, n, addr[0], addr[1], addr[2] if rows else None, addr[3], addr[4],
                               self._sense.ctypes.data, None, 0, 0)
        out_base = ctypes.addressof(out_c)
        result = _DAQPResult(out_base, out_base + 8 * n)
        addresses = (ctypes.addressof(result), ctypes.addressof(problem), ctypes.addressof(settings))
        return fn, addresses, result, out[:n], (problem, settings, out_c)

    def kernel_buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """What compiled code needs to solve this QP itself with :func:`daqp_quadprog` (one call
        from the kernel that assembles the problem, no Python in between): (``call`` (3,) int64,
        the addresses of daqp's result, problem and settings structures for this QP's buffers,
        ``x`` (n,) the solution buffer daqp fills, ``info`` the result structure as int32
        entries), or None when this QP is not solved through daqp's C entry point (another solver
        or daqp release than :data:`DAQP_DIRECT_VERSIONS`; settings that are not plain daqp parameters; a
        ``solve`` other than :data:`DENSE_QP_SOLVE`, e.g. a subclass's or a recording's, which
        must then be called: a compiled caller checks that at every solve).

        The kernel must have written ``b`` into the lower bounds and the variables' equality
        flags (:attr:`rows_prepared`'s work). Read the outcome with :meth:`kernel_result`.
        The addresses are this object's: a copy (pickle, deepcopy) must ask again."""
        if self.solver != "daqp" or type(self).solve is not DENSE_QP_SOLVE:
            return None
        if self._direct is None or self._direct is True:
            found = _daqp_direct()
            self._direct = self._direct_call(found) if found is not None else False
        if not self._direct:
            return None
        _, addresses, result, x, _ = self._direct
        return np.array(addresses, dtype=np.int64), x, np.frombuffer(result, dtype=np.int32)

    def kernel_result(self) -> QPResult:
        """The :class:`QPResult` of the last solve compiled code made through :meth:`kernel_buffers`
        (what :meth:`solve` returns for it: ``x`` a copy, zeros on failure). ``solve_time`` is
        daqp's own measure of its setup and solve."""
        _, _, res, x_buf, _ = self._direct
        exitflag = res.exitflag
        x = x_buf.copy()
        ok = exitflag > 0 and _all_finite(x)
        status = daqp_status(exitflag)
        elapsed = res.setup_time + res.solve_time
        if not ok:
            return QPResult(np.zeros(self.n), False, status, "daqp", float("nan"), res.iter, elapsed, exitflag)
        result = _new(QPResult)
        result.__dict__.update(x=x, ok=True, status=status, solver="daqp", objective=float(res.fval),
                               iterations=res.iter, solve_time=elapsed, exitflag=exitflag)
        return result

    def solve(self, raise_on_failure: bool = False) -> QPResult:
        """Solve the problem currently held in the arrays.

        Args:
            raise_on_failure: Raise :class:`SolverError` instead of returning ``ok=False``.

        Returns:
            The result; ``x`` is zeros (not NaN) on failure.
        """
        if self.solver == "daqp":
            result = self._solve_daqp()
        else:
            result = self._solve_qpsolvers()
        if raise_on_failure and not result.ok:
            raise SolverError(f"QP solver {result.solver!r} failed: {result.status} (n={self.n}, "
                              f"n_eq={self.n_eq}, n_ineq={self.n_ineq})")
        return result

    def _solve_daqp(self) -> QPResult:
        daqp = _daqp()
        # b into daqp's lower bounds of the equalities, and a variable with lb == ub flagged as
        # an equality (as two active inequalities it would make the active set degenerate).
        if self.rows_prepared:
            self.rows_prepared = False
        else:
            _daqp_rows(self.b, self._b_lower, self.lb, self.ub, self._sense_vars, _DAQP_EQUALITY)
        direct = self._direct
        if direct is None:  # the first solve: through daqp.solve, so a one-off QP builds no C structures
            self._direct = True  # built at the second
            direct = False
        elif direct is True:
            found = _daqp_direct()
            direct = self._direct = self._direct_call(found) if found is not None else False
        if direct:
            fn, args, res, x_buf, _ = direct
            t0 = time.perf_counter()
            fn(*args)
            elapsed = time.perf_counter() - t0
            # daqp.solve returns a fresh x; the buffer is refilled by the next solve.
            x, fval, exitflag, iterations = x_buf.copy(), res.fval, res.exitflag, res.iter
        else:
            t0 = time.perf_counter()
            if self.settings:
                x, fval, exitflag, info = daqp.solve(self.P, self.q, self._C, self._upper, self._lower, self._sense,
                                                     **self.settings)
            else:  # the same call without an empty **{} (a solve per 2 ms tick)
                x, fval, exitflag, info = daqp.solve(self.P, self.q, self._C, self._upper, self._lower, self._sense)
            elapsed = time.perf_counter() - t0
            exitflag = int(exitflag)
            iterations = int(info.get("iterations", -1))
            if type(x) is not np.ndarray or x.dtype != np.float64:  # pragma: no cover - daqp returns float64 arrays
                x = np.asarray(x, dtype=np.float64)
        ok = exitflag > 0 and _all_finite(x)
        status = daqp_status(exitflag)
        if not ok:
            return QPResult(np.zeros(self.n), False, status, "daqp", float("nan"), iterations, elapsed, exitflag)
        # The object QPResult(...) builds, without the frozen constructor's per-field
        # object.__setattr__ (1 µs of a 2 ms tick's solve; tests/test_fast_paths_wbc.py compares them).
        result = _new(QPResult)
        result.__dict__.update(x=x, ok=True, status=status, solver="daqp", objective=float(fval),
                               iterations=iterations, solve_time=elapsed, exitflag=exitflag)
        return result

    def _solve_qpsolvers(self) -> QPResult:
        import qpsolvers

        G_rows, h_rows = self._qpsolvers_inequalities()
        problem = qpsolvers.Problem(
            self.P,
            self.q,
            G_rows if len(h_rows) else None,
            h_rows if len(h_rows) else None,
            self.A.copy() if self.n_eq else None,
            self.b.copy() if self.n_eq else None,
        )
        t0 = time.perf_counter()
        try:
            solution = qpsolvers.solve_problem(problem, solver=self.solver, **self.settings)
        except Exception as exc:  # noqa: BLE001 - backend errors must not leak (see core.errors)
            return QPResult(np.zeros(self.n), False, f"{type(exc).__name__}: {exc}", self.solver, float("nan"),
                            solve_time=time.perf_counter() - t0)
        elapsed = time.perf_counter() - t0
        x = solution.x
        ok = bool(solution.found) and x is not None and bool(np.all(np.isfinite(x)))
        if not ok:
            return QPResult(np.zeros(self.n), False, "no solution found", self.solver, float("nan"),
                            solve_time=elapsed)
        obj = float(0.5 * x @ self.P @ x + self.q @ x)
        return QPResult(np.asarray(x, dtype=float), True, "optimal", self.solver, obj, solve_time=elapsed, exitflag=1)

    def _qpsolvers_inequalities(self) -> tuple[np.ndarray, np.ndarray]:
        """One-sided rows G' x ≤ h' for qpsolvers: two-sided rows and finite bounds unfolded,
        infinite ones dropped (some backends mishandle infinite bounds)."""
        upper = np.isfinite(self.h)
        lower = np.isfinite(self.h_lower)
        eye = np.eye(self.n)
        has_ub = np.isfinite(self.ub)
        has_lb = np.isfinite(self.lb)
        G_rows = np.vstack([self.G[upper], -self.G[lower], eye[has_ub], -eye[has_lb]])
        h_rows = np.concatenate([self.h[upper], -self.h_lower[lower], self.ub[has_ub], -self.lb[has_lb]])
        return G_rows, h_rows


#: :meth:`DenseQP.solve` as defined here: compiled code solves a QP itself only while its class's
#: ``solve`` is this one (a subclass's, or one patched in to record the problems
#: (``flatslip bench``) or to make solves fail (tests), must see every solve).
DENSE_QP_SOLVE = DenseQP.solve

_register_daqp_symbol()



def _daqp_external():
    """The symbol as a function compiled code can call. daqp's C function takes three structure
    pointers (result, problem, settings); declared here with 64-bit integer arguments, passed in
    the same registers as pointers on every 64-bit ABI numba targets, so that a kernel passes the
    addresses kernel_buffers gives."""
    from numba import types

    return types.ExternalFunction(_DAQP_SYMBOL, types.void(types.int64, types.int64, types.int64))


_daqp_c = _daqp_external()
_EXITFLAG = _DAQPResult.exitflag.offset // 4

with timed_import(__name__):

    @compiled("int32(int64[:], int32[:])")
    def daqp_quadprog(call, info):  # pragma: no cover - compiled
        """daqp's ``daqp_quadprog`` on the structures at ``call`` = (result, problem, settings)
        addresses (:meth:`DenseQP.kernel_buffers`), from compiled code: the call
        :meth:`DenseQP.solve` makes through ctypes. Returns daqp's exit flag (read from ``info``,
        the result structure's int32 entries). Only with the addresses kernel_buffers gives."""
        _daqp_c(call[0], call[1], call[2])
        return info[_EXITFLAG]


def solve_qp(
    P,
    q,
    G=None,
    h=None,
    A=None,
    b=None,
    lb=None,
    ub=None,
    solver: str = "daqp",
    raise_on_failure: bool = False,
    **settings,
) -> QPResult:
    """Solve min ½xᵀPx + qᵀx s.t. Gx ≤ h, Ax = b, lb ≤ x ≤ ub once.

    Args:
        P: Cost Hessian (n, n). q: Cost gradient (n,).
        G, h: Inequalities (m, n), (m,) or None.
        A, b: Equalities (p, n), (p,) or None.
        lb, ub: Bounds (n,) or None (``±inf`` entries allowed).
        solver: ``"daqp"`` or any dense qpsolvers backend name.
        raise_on_failure: Raise :class:`SolverError` instead of returning ``ok=False``.
        settings: Passed to the solver.

    For repeated solves of one shape, use :class:`DenseQP` to avoid the allocations here.
    """
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise InvalidInputError(f"solve_qp: P must be a square matrix (n, n), got shape {P.shape}")
    n = P.shape[0]
    q = _vector("q", q, n)
    G = np.zeros((0, n)) if G is None else np.atleast_2d(np.asarray(G, dtype=float))
    A = np.zeros((0, n)) if A is None else np.atleast_2d(np.asarray(A, dtype=float))
    if G.shape[1] != n or A.shape[1] != n:
        raise InvalidInputError(f"solve_qp: G and A must have n={n} columns, got G {G.shape}, A {A.shape}")
    qp = DenseQP(n, A.shape[0], G.shape[0], solver=solver, **settings)
    qp.P[:] = P
    qp.q[:] = q
    if G.shape[0]:
        if h is None:
            raise InvalidInputError("solve_qp: G is given but h is None")
        qp.G[:] = G
        qp.h[:] = _vector("h", h, G.shape[0])
    if A.shape[0]:
        if b is None:
            raise InvalidInputError("solve_qp: A is given but b is None")
        qp.A[:] = A
        qp.b[:] = _vector("b", b, A.shape[0])
    if lb is not None:
        qp.lb[:] = _vector("lb", lb, n, allow_inf=True)
    if ub is not None:
        qp.ub[:] = _vector("ub", ub, n, allow_inf=True)
    return qp.solve(raise_on_failure=raise_on_failure)


def _vector(name: str, value, n: int, allow_inf: bool = False) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise InvalidInputError(f"solve_qp: {name} must have shape ({n},), got {np.shape(value)}")
    if np.any(np.isnan(arr)) or (not allow_inf and not np.all(np.isfinite(arr))):
        raise InvalidInputError(f"solve_qp: {name} must be finite{' or ±inf' if allow_inf else ''}, got {arr}")
    return arr
