"""``srb_convex``: the convex MPC of the paper's section II.D on the single-rigid-body model.

Problem (8) over an n-step horizon of possibly unequal steps (an event-aligned grid)::

    min  Σ_k ‖x_{k+1} − x_{k+1}^ref‖²_Q + ‖u_k‖²_R
    s.t. x_{k+1} = A_k x_k + B_k u_k + g_k                      (7), see flatslip.core.numerics.srb
         |f_x|, |f_y| ≤ μ f_z,  f_z_min ≤ f_z ≤ f_z_max         (8c) for feet in stance
         F_i,k = 0                                              (8d) for feet in swing

Decisions (the paper is silent or ambiguous):

* **Units of R_k.** Table II gives R = diag(0.1, 0.1, 0.5) per foot. Read in N⁻² it swamps the
  state cost (0.5·(200 N)² against 20·(1 cm)²): in the SRB loop the body falls 0.21 s into
  the first stance (tests/test_srb_loop.py). We read R in **kN⁻²** (forces in kilonewtons):
  R_SI = R · 1e-6 N⁻² (``force_unit=1000``, the default). Measured in the SRB loop at 0.6 m/s:
  kN⁻² tracks the flight speed within 0.003 m/s; R per (body weight)² (``force_unit=m g``,
  ≈ 1.6e-4 N⁻² on f_z) still runs but leaves a 0.025 m/s steady speed error; 1e-5 N⁻²
  (``force_unit≈316``) also recovers from the 6.5 N·s lateral push. Q is used as printed, in
  SI (rad, m, rad/s, m/s).
* **(8d) by elimination.** Swing-leg forces are not decision variables at all, so they are zero
  exactly, and the QP shrinks to the stance forces only (3 per stance foot per step).
* **Condensed, vectorised.** States are eliminated (x = S_x x_0 + S_u U + s_g); because
  A_c² = 0 the transition products are sums (see :mod:`flatslip.core.numerics.srb`), so S_u is built by
  two ``einsum`` calls and a mask, without Python loops over step pairs.
* **Lever arms from the predicted path.** A first solve uses lever arms about the reference
  CoM path; the problem is then re-linearised about the predicted CoM path and orientation of
  that solution and solved again, twice (``relinearize=2``, 3 QPs, ≈0.83 ms per update). One
  re-linearisation (≈0.56 ms) left the linearisation points up to 4 cm behind the predicted
  lateral path after the lateral push, and the prediction then rolled 0.57 rad away from the
  nonlinear SRB under the same forces (the conformance kit's check_mpc_prediction_is_physical
  fails with 1 and passes with 2). With a
  constant lateral reference, lever arms about the reference are wrong by the lateral CoM
  excursion (several cm after a push); the re-linearisation removes that error. (On the
  prototype, without it, the lateral-push case fell; in flatslip's loop the stack's lateral
  reference is the CoM's current lateral position, which keeps that error small, and the push
  is recovered either way: the re-linearisation is kept for exactness of (7) about the path
  actually predicted.)
* **Horizon and grid** are the caller's (:class:`flatslip.core.control.locomotion.LocomotionStack`:
  0.4 s, event-aligned steps of at most 0.025 s, solved at 30 Hz and at every contact event).
* **Scaling.** The QP variables are forces in units of body weight (m g), so the Hessian is
  well conditioned for DAQP; this changes nothing in the solution.
* **Failure.** On a solver failure the previous solution is resampled onto the new grid
  (by absolute time, :attr:`MPCProblem.t0`), zeroed on swing feet, projected onto the friction
  pyramid and propagated through (7); ``ok=False`` and the status says why. Before any
  successful solve the fallback shares the body weight between the stance feet. Never NaN.

The QP is solved through :mod:`flatslip.core.numerics.qp` (daqp native by default; any dense
qpsolvers backend by name with ``solver=``). With daqp, an update runs in one compiled call
(:meth:`SRBConvexMPC._solve_compiled`: the passes and their daqp solves in the kernel, the bits
of the Python passes, which stay as the reference with ``compiled = False``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from flatslip.core.errors import InvalidInputError, check_shape
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import MPC
from flatslip.core.numerics.jit import compiled, matvec_into, timed_import
from flatslip.core.numerics.qp import DenseQP, available_solvers, daqp_quadprog, daqp_status
from flatslip.core.numerics.srb import NX, SRBParams, discretize, linearize
from flatslip.core.types import MPCProblem, MPCSolution

#: Table II state weights for x = [Θ, p, ω, ṗ], SI units.
Q_TABLE_II = np.array([5, 10, 20, 20, 20, 40, 0.1, 0.1, 0.3, 1, 1, 2], dtype=float)
#: The default state weights: Table II with the yaw-rate weight raised from 0.3 to 10
#: (decision, issue 16; the paper never turns). A point-foot runner changes its yaw only through
#: the stance forces' moment, in stance; with 0.3 the yaw loop was underdamped: after a 45°
#: heading step (a 1 rad/s, 2 rad/s² turn of the reference) the base turned at up to 1.46 rad/s
#: and overshot by 0.22-0.45 rad (MuJoCo); with 10 it overshoots by 0.06 rad and is within
#: 0.1 rad 1.5 s after the step. In straight running the yaw rate stays near 0, where the
#: weight changes nothing.
Q_DEFAULT = Q_TABLE_II.copy()
Q_DEFAULT[8] = 10.0
#: Table II force weights (f_x, f_y, f_z) per foot, read in kN⁻² (see the module docstring).
R_TABLE_II = np.array([0.1, 0.1, 0.5], dtype=float)
#: The gravity of condense()'s SRB model (SRBParams' default), m/s².
_GRAVITY = SRBParams().gravity


def _is_finite_float(a, shape) -> bool:
    """True when ``a`` is a float64 ndarray (of ``shape`` unless None) with only finite entries
    (a NaN or infinity anywhere makes the sum non-finite; a finite array whose sum overflows
    takes the slow path, which accepts it)."""
    return (type(a) is np.ndarray and a.dtype == np.float64 and (shape is None or a.shape == shape)
            and math.isfinite(a.sum()))


# -- compiled condensing and QP assembly ---------------------------------------------------------
# One MPC update is three condense + assemble passes of ~40 numpy calls on arrays of 3-18 rows
# each: the interpreter, not the arithmetic, was the cost. _condense_kernel does what
# linearize, discretize, SRBConvexMPC.condense and the cost assembly of _solve_once do, with
# the element-wise IEEE operations of numpy (no fastmath; dt**2 as numpy's square, dt * dt;
# Python's ``**`` through libm's pow; rotation_zyx and euler_rate_inverse from libm's cos and
# sin), but NOT bit for bit (decision, issue 15): the matrix products are plain loops that
# skip the structural zeros of the SRB model (A_c and the sums D_k of its steps are nonzero
# only in rows 0-5, columns 6-11; S is block lower-triangular and its rows 6-11 repeat B_a),
# where numpy calls BLAS on the dense arrays. The products' summation order differs, so the
# last bits do; the pass costs 41 µs against 77 µs with the dense BLAS calls (most of which
# was per-call overhead on 3 x 3 and 12 x 12 operands, and the (3m x 12n)(12n x 3m) product
# P = Ssᵀ Q Ss). tests/test_fast_paths_planning.py checks free, S, P and q against condense()
# and the numpy assembly, which stay as the reference, to 1e-12 relative (measured: below
# 1e-15) and the solved forces and states to 1e-9 (measured: below 3e-13).
_F1 = "float64[::1]"
_F2 = "float64[:, ::1]"
_F3 = "float64[:, :, ::1]"
_I1 = "int64[::1]"

with timed_import(__name__):

    @compiled(f"void({_F2}, boolean, {_F2}, {_F2})")
    def _mul3(a, tb, b, out):  # pragma: no cover - compiled
        """out = a op(b) for 3 x 3 matrices (op(b) = bᵀ when ``tb``), plain loops: a BLAS
        call's overhead is most of the cost at this size."""
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for ll in range(3):
                    acc += a[i, ll] * (b[j, ll] if tb else b[ll, j])
                out[i, j] = acc

    @compiled(f"float64({_F2}, int64, {_F2}, int64)")
    def _dot_top(a, i, b, j):  # pragma: no cover - compiled
        """(a b)[i, j] for 12 x 12 ``a`` of the SRB structure (nonzero only in rows 0-5,
        columns 6-11: A_c and the D_k sums of its steps) and 12-row ``b``."""
        if i >= 6:
            return 0.0
        acc = 0.0
        for ll in range(6, NX):
            acc += a[i, ll] * b[ll, j]
        return acc

    @compiled(f"float64({_F2}, int64, {_F1})")
    def _dot_top_vec(a, i, x):  # pragma: no cover - compiled
        """(a x)[i] for 12 x 12 ``a`` of the structure of :func:`_dot_top`."""
        if i >= 6:
            return 0.0
        acc = 0.0
        for ll in range(6, NX):
            acc += a[i, ll] * x[ll]
        return acc

    @compiled(f"Tuple(({_F2}, {_F2}))({_F2}, {_F2}, {_F3}, {_F1}, {_F1}, {_F2}, {_I1}, {_I1}, {_F2}, "
              f"float64, float64, {_F1}, {_F1}, float64, float64, float64, {_F2}, {_F1}, int64, {_F1}, {_F1}, "
              f"int32[::1], int64[::1], {_F1}, int32[::1], {_F3}, {_F2}, int64[::1])")
    def _condense_kernel(lin_euler, lin_pos, feet, dt, x0, x_ref, steps, feet_of, inertia_inv, mass, gravity,
                         Q, R, weight, force_unit, two, P, q, passes, qp_upper, qp_lower, qp_sense, qp_call,
                         qp_x, qp_info, forces, path, info):  # pragma: no cover - compiled
        """Condensed prediction and QP cost of one pass (see above).

        Args: lin_euler (n, 3), lin_pos (n, 3): the linearisation points (R(Θ) and E(Θ)⁻¹ as
        rotation_zyx and euler_rate_inverse make them: libm's cos and sin, numpy's here too);
        feet (n, 2, 3); dt (n,); x0 (12,); x_ref (n, 12); steps, feet_of: the (step, foot) of
        each stance-force block (m,); inertia_inv: the body inertia's inverse (3, 3); Q (12,),
        R (3,): the weights; weight: m g (the QP's force unit); force_unit: R's force unit;
        two: 2.0 at run time (Python's ``**`` through libm's pow). P (3m, 3m), q (3m,): written.

        Returns (free (n, 12), S (12 n, 3 m)), S in N⁻¹ (unscaled forces).

        With ``passes`` > 0, the whole update of SRBConvexMPC.solve in one call (m > 0): the first
        linearisation about the reference's midpoints, then ``passes`` condense + QP passes, each
        re-linearised about the midpoints of the path predicted by the one before (``lin_euler``,
        ``lin_pos`` are written: the last pass's points), the QP solved by daqp's C call on a
        DenseQP (``P``, ``q`` its P and q; ``qp_upper``, ``qp_lower``, ``qp_sense`` its daqp buffers;
        ``qp_call``, ``qp_x``, ``qp_info`` what DenseQP.kernel_buffers gives), as
        DenseQP.solve makes it (the equality flag of a variable whose bounds are equal, then
        ``daqp_quadprog``), so the same bits as the Python passes. Writes ``forces`` (n, 2, 3), N,
        and ``path`` (n + 1, 12) = [x0; predicted states] of the last successful pass, and ``info``
        = (passes solved, daqp's exit flag of the last, 1 if that pass succeeded else 0).
        """
        n_pass = max(passes, 1)
        if passes > 0:
            # The first linearisation: step k at the midpoint of [x0; x_ref] (x0 for k = 0).
            for k in range(dt.shape[0]):
                for i in range(3):
                    lin_euler[k, i] = 0.5 * ((x0[i] if k == 0 else x_ref[k - 1, i]) + x_ref[k, i])
                    lin_pos[k, i] = 0.5 * ((x0[3 + i] if k == 0 else x_ref[k - 1, 3 + i]) + x_ref[k, 3 + i])
            info[0], info[1], info[2] = 0, 0, 0
        free = np.empty((0, NX))
        S = np.empty((0, 0))
        for it in range(n_pass):
            n = dt.shape[0]
            m = steps.shape[0]
            # linearize
            A = np.zeros((n, NX, NX))
            B = np.zeros((n, NX, 6))
            inv_mass = 1.0 / mass
            Rk = np.empty((3, 3))
            RI = np.empty((3, 3))
            iw_inv = np.empty((3, 3))
            blk = np.empty((3, 3))
            for k in range(n):
                cr, sr = math.cos(lin_euler[k, 0]), math.sin(lin_euler[k, 0])
                cp, sp = math.cos(lin_euler[k, 1]), math.sin(lin_euler[k, 1])
                cy, sy = math.cos(lin_euler[k, 2]), math.sin(lin_euler[k, 2])
                # euler_rate_inverse
                A[k, 0, 6] = cy / cp
                A[k, 0, 7] = sy / cp
                A[k, 1, 6] = -sy
                A[k, 1, 7] = cy
                A[k, 2, 6] = cy * sp / cp
                A[k, 2, 7] = sy * sp / cp
                A[k, 2, 8] = 1.0
                A[k, 3, 9] = 1.0
                A[k, 4, 10] = 1.0
                A[k, 5, 11] = 1.0
                # rotation_zyx
                Rk[0, 0] = cy * cp
                Rk[0, 1] = cy * sp * sr - sy * cr
                Rk[0, 2] = cy * sp * cr + sy * sr
                Rk[1, 0] = sy * cp
                Rk[1, 1] = sy * sp * sr + cy * cr
                Rk[1, 2] = sy * sp * cr - cy * sr
                Rk[2, 0] = -sp
                Rk[2, 1] = cp * sr
                Rk[2, 2] = cp * cr
                _mul3(Rk, False, inertia_inv, RI)
                _mul3(RI, True, Rk, iw_inv)  # (R I⁻¹) Rᵀ
                sk = np.zeros((3, 3))
                for foot in range(2):
                    lx = feet[k, foot, 0] - lin_pos[k, 0]
                    ly = feet[k, foot, 1] - lin_pos[k, 1]
                    lz = feet[k, foot, 2] - lin_pos[k, 2]
                    sk[0, 1] = -lz
                    sk[0, 2] = ly
                    sk[1, 0] = lz
                    sk[1, 2] = -lx
                    sk[2, 0] = -ly
                    sk[2, 1] = lx
                    _mul3(iw_inv, False, sk, blk)
                    for i in range(3):
                        for j in range(3):
                            B[k, 6 + i, 3 * foot + j] = blk[i, j]
                    B[k, 9, 3 * foot] = inv_mass
                    B[k, 10, 3 * foot + 1] = inv_mass
                    B[k, 11, 3 * foot + 2] = inv_mass
            g_c = np.zeros(NX)
            g_c[11] = -gravity
            # discretize
            A_d = np.empty((n, NX, NX))
            B_d = np.empty((n, NX, 6))
            g_d = np.empty((n, NX))
            AB = np.empty((NX, 6))
            Ag = np.empty(NX)
            for k in range(n):
                h = dt[k]
                hh = 0.5 * (h * h)
                for i in range(NX):
                    for j in range(NX):
                        A_d[k, i, j] = (1.0 if i == j else 0.0) + A[k, i, j] * h
                for i in range(NX):
                    for j in range(6):
                        AB[i, j] = _dot_top(A[k], i, B[k], j)
                for i in range(NX):
                    for j in range(6):
                        B_d[k, i, j] = B[k, i, j] * h + AB[i, j] * hh
                for i in range(NX):
                    Ag[i] = _dot_top_vec(A[k], i, g_c)
                for i in range(NX):
                    g_d[k, i] = g_c[i] * h + Ag[i] * hh
            # condense: D_k = Σ_{i<=k} (A_d,i − I), free = x0 + D x0 + G + D G − Σ D g_d
            D = np.empty((n, NX, NX))
            G = np.empty((n, NX))
            DG = np.empty((n, NX))
            free = np.empty((n, NX))
            Dg = np.empty(NX)
            for k in range(n):
                for i in range(NX):
                    for j in range(NX):
                        d = A_d[k, i, j] - (1.0 if i == j else 0.0)
                        D[k, i, j] = d if k == 0 else D[k - 1, i, j] + d
                    G[k, i] = g_d[k, i] if k == 0 else G[k - 1, i] + g_d[k, i]
                for i in range(NX):
                    Dg[i] = _dot_top_vec(D[k], i, g_d[k])
                for i in range(NX):
                    DG[k, i] = Dg[i] if k == 0 else DG[k - 1, i] + Dg[i]
            Dx = np.empty(NX)
            DGk = np.empty(NX)
            for k in range(n):
                for i in range(NX):
                    Dx[i] = _dot_top_vec(D[k], i, x0)
                    DGk[i] = _dot_top_vec(D[k], i, G[k])
                for i in range(NX):
                    free[k, i] = x0[i] + Dx[i] + G[k, i] + DGk[i] - DG[k, i]
            S = np.zeros((n * NX, 3 * m))
            if m == 0 and it >= passes:  # no stance force (only one pass: the update is then Python's)
                return free, S
            # From here on the kernel exploits the structure of the condensed prediction and is no
            # longer bit-identical to condense() and the numpy assembly (decision, issue 15: the
            # blockwise sums below cost several times less than the dense BLAS products they replace,
            # and change only the summation order, the last bits; tests/test_fast_paths_planning.py
            # bounds S, P and q against the numpy reference at 1e-12 relative, the solved forces at
            # 1e-9). The structure: D_k = Σ (A_d,i − I) = Σ A_i h_i is zero outside rows 0-5, columns
            # 6-11 (A_c's only nonzeros), so block (k, a) of S, (I + D_k − D_j(a)) B_a, has rows 6-11
            # equal to B_a's for every k >= j(a) (and is zero for k < j(a)).
            djb = np.empty(6)
            for a in range(m):
                j = steps[a]
                f = feet_of[a]
                for c in range(3):
                    col = 3 * a + c
                    for i in range(6):
                        acc = 0.0
                        for ll in range(6, NX):
                            acc += D[j, i, ll] * B_d[j, ll, 3 * f + c]
                        djb[i] = acc
                    for k in range(j, n):
                        for i in range(6):
                            acc = 0.0
                            for ll in range(6, NX):
                                acc += D[k, i, ll] * B_d[j, ll, 3 * f + c]
                            S[k * NX + i, col] = B_d[j, i, 3 * f + c] + acc - djb[i]
                        for i in range(6, NX):
                            S[k * NX + i, col] = B_d[j, i, 3 * f + c]
            # The cost of _solve_once, forces in body weights: P = Ssᵀ Q Ss + R, q = (Q Ss)ᵀ e0 with
            # Ss = S m g, summed only over the rows where both columns' blocks are nonzero
            # (k >= j of the later block), rows 6-11 of a column once, times their count.
            w2 = weight * weight
            e0 = np.empty(n * NX)
            for k in range(n):
                for i in range(NX):
                    e0[k * NX + i] = free[k, i] - x_ref[k, i]
            for r in range(3 * m):
                kr = steps[r // 3]
                for c in range(r + 1):
                    kk = max(kr, steps[c // 3])  # the first step where both blocks are nonzero
                    acc = 0.0
                    for k in range(kk, n):
                        base = k * NX
                        for i in range(6):
                            acc += Q[i] * S[base + i, r] * S[base + i, c]
                    bot = 0.0
                    base = kk * NX
                    for i in range(6, NX):
                        bot += Q[i] * S[base + i, r] * S[base + i, c]
                    v = (acc + bot * (n - kk)) * w2
                    P[r, c] = v
                    P[c, r] = v
                accq = 0.0
                for k in range(kr, n):
                    base = k * NX
                    for i in range(NX):
                        accq += Q[i] * S[base + i, r] * e0[base + i]
                q[r] = accq * weight
            scale = math.pow(weight / force_unit, two)
            for a in range(m):
                for c in range(3):
                    P[3 * a + c, 3 * a + c] += R[c] * scale

            if it >= passes:  # passes = 0: the one pass of the Python update (a test on ``it``, not on
                return free, S  # ``passes`` alone, which LLVM would hoist, cloning the whole loop body)
            # DenseQP.solve: a variable whose bounds are equal is an equality (daqp's flag 5).
            nv = 3 * m
            for i in range(nv):
                qp_sense[i] = 5 if qp_lower[i] == qp_upper[i] else 0
            flag = daqp_quadprog(qp_call, qp_info)
            info[0], info[1] = it + 1, flag
            ok = flag > 0
            for i in range(nv):
                if not math.isfinite(qp_x[i]):
                    ok = False
            if not ok:
                info[2] = 0
                return free, S
            # U = x m g; the forces; states = free + S U (matvec_into: numpy's dgemv, its bits).
            U = np.empty(nv)
            for i in range(nv):
                U[i] = qp_x[i] * weight
            SU = np.empty(n * NX)
            matvec_into(S, False, U, SU)
            for k in range(n):
                for c in range(2):
                    for j in range(3):
                        forces[k, c, j] = 0.0
            for a in range(m):
                for j in range(3):
                    forces[steps[a], feet_of[a], j] = U[3 * a + j]
            for i in range(NX):
                path[0, i] = x0[i]
            for k in range(n):
                for i in range(NX):
                    path[k + 1, i] = free[k, i] + SU[k * NX + i]
            info[2] = 1
            if it < passes - 1:
                for k in range(n):
                    for i in range(3):
                        lin_euler[k, i] = 0.5 * (path[k, i] + path[k + 1, i])
                        lin_pos[k, i] = 0.5 * (path[k, 3 + i] + path[k + 1, 3 + i])
        return free, S


def _no_update() -> tuple:
    """The arguments of _condense_kernel's whole update when it makes one pass (passes = 0)."""
    return (np.zeros(1), np.zeros(1), np.zeros(1, dtype=np.int32), np.zeros(3, dtype=np.int64), np.zeros(1),
            np.zeros(1, dtype=np.int32), np.zeros((1, 2, 3)), np.zeros((1, NX)), np.zeros(3, dtype=np.int64))


_NO_UPDATE = _no_update()


class SRBConvexMPC(MPC):
    """Convex MPC on the linearised SRB model (paper's eq. 7-8), condensed and solved by DAQP.

    Args:
        robot: Unused except for the documented factory signature.
        state_weights: Diagonal of Q_k, (12,), SI units (default :data:`Q_DEFAULT`: Table II
            with a larger yaw-rate weight).
        force_weights: Diagonal of R_k for one foot (f_x, f_y, f_z), (3,), per ``force_unit``².
        force_unit: Force unit in N in which ``force_weights`` are read (1000: kN, the default;
            1.0 reads R in SI N⁻²).
        fz_min: Lower bound on a stance foot's normal force, N.
        relinearize: Number of re-linearisations about the predicted path (0 or more).
        solver: QP solver name (``"daqp"`` or any dense qpsolvers backend).
    """

    capabilities = frozenset({"deterministic"})

    def __init__(self, robot=None, state_weights=Q_DEFAULT, force_weights=R_TABLE_II,
                 force_unit: float = 1000.0, fz_min: float = 0.0, relinearize: int = 2,
                 solver: str = "daqp"):
        self.robot = robot
        self.Q = check_shape("state_weights", state_weights, (NX,), "srb_convex")
        self.R = check_shape("force_weights", force_weights, (3,), "srb_convex")
        if np.any(self.Q < 0) or np.any(self.R <= 0):
            raise InvalidInputError("srb_convex: state_weights must be >= 0 and force_weights > 0")
        if force_unit <= 0:
            raise InvalidInputError(f"srb_convex: force_unit must be a positive force in N, got {force_unit}")
        if solver not in available_solvers():
            raise InvalidInputError(f"srb_convex: unknown QP solver {solver!r}; available: {', '.join(available_solvers())}")
        self.force_unit = float(force_unit)
        self.fz_min = float(fz_min)
        self.relinearize = int(relinearize)
        self.solver = solver
        self._qps: dict[int, DenseQP] = {}
        self._bounds_key: dict[int, tuple] = {}  # per QP size: (mu, fz_max, weight, fz_min) last written
        self._inertia_cache: tuple[bytes, np.ndarray] | None = None
        self._Q = np.ascontiguousarray(self.Q, dtype=float)
        self._R = np.ascontiguousarray(self.R, dtype=float)
        self._previous: tuple[np.ndarray, np.ndarray] | None = None  # (step start times, forces)
        #: Linearisation points (euler (n, 3), p (n, 3)) of the last solve, for inspection.
        self.last_linearization: tuple[np.ndarray, np.ndarray] | None = None
        #: Number of QP solves of the last update.
        self.last_qp_count = 0
        #: Solve each update in one compiled call (:meth:`_solve_compiled`, the same bits);
        #: False: the Python passes (:meth:`_pass`), the reference.
        self.compiled = True

    # -- validation ----------------------------------------------------------------------------
    @staticmethod
    def _check(problem: MPCProblem) -> int:
        x_ref = problem.x_ref
        if _is_finite_float(x_ref, None) and _is_finite_float(problem.x0, (NX,)) and _is_finite_float(problem.dt, None) \
                and _is_finite_float(problem.foot_pos, None) and _is_finite_float(problem.inertia, (3, 3)):
            # The normal case, float64 arrays (the stack's): the checks below without their
            # conversions (a third of an update's Python time went to them).
            n = x_ref.shape[0] if x_ref.ndim == 2 and x_ref.shape[1] == NX else -1
            c = problem.contact
            if (n >= 1 and problem.dt.shape == (n,) and problem.foot_pos.shape == (n, 2, 3)
                    and type(c) is np.ndarray and c.shape == (n, 2) and float(problem.dt.min()) > 0.0
                    and problem.mass > 0 and problem.mu > 0 and problem.fz_max > 0):
                return n
        x_ref = np.asarray(problem.x_ref, dtype=float)
        if x_ref.ndim != 2 or x_ref.shape[1] != NX or x_ref.shape[0] < 1:
            raise InvalidInputError(f"srb_convex: x_ref must have shape (n, 12) with n >= 1, got {x_ref.shape}")
        n = x_ref.shape[0]
        check_shape("x0", problem.x0, (NX,), "srb_convex")
        check_shape("x_ref", x_ref, (n, NX), "srb_convex")
        dt = check_shape("dt", problem.dt, (n,), "srb_convex")
        if np.any(dt <= 0):
            raise InvalidInputError(f"srb_convex: every step length dt must be positive (s), got {dt}")
        if np.shape(problem.contact) != (n, 2):
            raise InvalidInputError(f"srb_convex: contact must have shape ({n}, 2), got {np.shape(problem.contact)}")
        check_shape("foot_pos", problem.foot_pos, (n, 2, 3), "srb_convex")
        check_shape("inertia", problem.inertia, (3, 3), "srb_convex")
        if problem.mass <= 0 or problem.mu <= 0 or problem.fz_max <= 0:
            raise InvalidInputError("srb_convex: mass, mu and fz_max must be positive")
        return n

    # -- condensing ------------------------------------------------------------------------------
    def condense(self, problem: MPCProblem, lin_euler: np.ndarray, lin_pos: np.ndarray):
        """Condensed prediction X = free + S U for the stance forces U.

        Args:
            problem: The MPC problem.
            lin_euler, lin_pos: Linearisation point of each step, (n, 3) each.

        Returns:
            (free (n, 12), S (n*12, 3*m), active (m, 2) int array of (step, foot)) with S in
            N⁻¹ units (unscaled forces).
        """
        params = SRBParams(mass=float(problem.mass), inertia=np.asarray(problem.inertia, float))
        dt = np.asarray(problem.dt, dtype=float)
        n = dt.shape[0]
        A_c, B_c, g_c = linearize(lin_euler, lin_pos, problem.foot_pos, params)
        A_d, B_d, g_d = discretize(A_c, B_c, g_c, dt)
        # D_k = Σ_{i<=k} (A_d,i − I): Φ(k+1, j+1) = I + D_k − D_j (module docstring of srb).
        D = np.cumsum(A_d - np.eye(NX), axis=0)
        x0 = np.asarray(problem.x0, dtype=float)
        G = np.cumsum(g_d, axis=0)
        DG = np.cumsum((D @ g_d[:, :, None])[:, :, 0], axis=0)
        free = x0[None, :] + D @ x0 + G + (D @ G[:, :, None])[:, :, 0] - DG
        contact = np.asarray(problem.contact, dtype=bool)
        steps, feet = np.nonzero(contact)
        m = steps.shape[0]
        if m == 0:
            return free, np.zeros((n * NX, 0)), np.zeros((0, 2), dtype=int)
        B_act = B_d.reshape(n, NX, 2, 3)[steps, :, feet, :]  # (m, 12, 3)
        # Block (k, a) of S is (I + D_k − D_j(a)) B_a for j(a) <= k: with the blocks side by
        # side, (12, 3m), row k of S is (I + D_k) B_cat − (D_j B)_cat, one batched matmul.
        B_cat = B_act.transpose(1, 0, 2).reshape(NX, 3 * m)
        DjB_cat = (D[steps] @ B_act).transpose(1, 0, 2).reshape(NX, 3 * m)
        S = B_cat[None] + D @ B_cat - DjB_cat[None]  # (n, 12, 3m)
        S *= np.repeat(steps[None, :] <= np.arange(n)[:, None], 3, axis=1)[:, None, :]
        S = S.reshape(n * NX, 3 * m)
        return free, S, np.stack([steps, feet], axis=1)

    def _qp(self, m: int) -> DenseQP:
        qp = self._qps.get(m)
        if qp is None:
            qp = DenseQP(3 * m, 0, 4 * m, solver=self.solver)
            qp.G[:] = np.kron(np.eye(m), np.array([[1, 0, -1], [-1, 0, -1], [0, 1, -1], [0, -1, -1]], float))
            qp.h[:] = 0.0
            self._qps[m] = qp
        return qp

    def _solve_once(self, problem: MPCProblem, lin_euler, lin_pos):
        """One condense + QP pass about the linearisation points (compiled: :func:`_condense_kernel`,
        the bits of :meth:`_solve_once_reference`)."""
        return self._pass(self._prepare(problem), lin_euler, lin_pos)

    def _prepare(self, problem: MPCProblem) -> tuple:
        """What every pass of one update reads from the problem, as the kernel takes it."""
        c = np.ascontiguousarray
        dt = c(problem.dt, dtype=float)
        n = dt.shape[0]
        steps, feet = np.nonzero(np.asarray(problem.contact, dtype=bool))
        weight = problem.mass * 9.81
        return (problem, n, steps, feet, c(problem.foot_pos, dtype=float).reshape(n, 2, 3), dt,
                c(problem.x0, dtype=float), c(problem.x_ref, dtype=float), steps.astype(np.int64),
                feet.astype(np.int64), self._inertia_inv(problem.inertia), float(problem.mass), weight)

    def _pass(self, prep: tuple, lin_euler, lin_pos):
        """:meth:`_solve_once` on a problem prepared by :meth:`_prepare`."""
        problem, n, steps, feet, foot_pos, dt, x0, x_ref, steps64, feet64, inertia_inv, mass, weight = prep
        m = steps.shape[0]
        forces = np.zeros((n, 2, 3))
        if m == 0:
            free, _, _ = self.condense(problem, lin_euler, lin_pos)
            return forces, free, True, "optimal (no stance in horizon)"
        qp = self._qp(m)
        c = np.ascontiguousarray
        free, S = _condense_kernel(c(lin_euler, dtype=float), c(lin_pos, dtype=float), foot_pos, dt, x0, x_ref,
                                   steps64, feet64, inertia_inv, mass, _GRAVITY, self._Q, self._R, weight,
                                   self.force_unit, 2.0, qp.P, qp.q, 0, *_NO_UPDATE)
        self._fill_bounds(qp, m, float(problem.mu), problem.fz_max / weight, weight)
        result = qp.solve()
        if not result.ok:
            return None, None, False, f"{result.solver}: {result.status}"
        U = result.x * weight
        forces[steps, feet] = U.reshape(m, 3)
        states = free + (S @ U).reshape(n, NX)
        return forces, states, True, result.status

    def _inertia_inv(self, inertia) -> np.ndarray:
        """np.linalg.inv of the body inertia (3, 3), kept for the last inertia seen."""
        inertia = np.asarray(inertia, dtype=float)
        key = inertia.tobytes()
        if self._inertia_cache is None or self._inertia_cache[0] != key:
            self._inertia_cache = (key, np.ascontiguousarray(np.linalg.inv(inertia)))
        return self._inertia_cache[1]

    def _fill_bounds(self, qp: DenseQP, m: int, mu: float, fz_max: float, weight: float) -> None:
        """The friction-pyramid rows' μ and the force bounds (in body weights) of the QP for m
        stance-force blocks; written again only when μ, f_z,max or the weight change."""
        key = (mu, fz_max, weight, self.fz_min)
        if self._bounds_key.get(m) == key:
            return
        # Friction pyramid rows carry μ in the f_z column.
        qp.G[np.arange(4 * m), np.repeat(3 * np.arange(m) + 2, 4)] = -mu
        qp.lb[:] = np.tile([-mu * fz_max, -mu * fz_max, max(self.fz_min, 0.0) / weight], m)
        qp.ub[:] = np.tile([mu * fz_max, mu * fz_max, fz_max], m)
        self._bounds_key[m] = key

    def _solve_once_reference(self, problem: MPCProblem, lin_euler, lin_pos):
        """:meth:`_solve_once` in numpy (the reference the compiled path is checked against)."""
        free, S, active = self.condense(problem, lin_euler, lin_pos)
        n = free.shape[0]
        m = active.shape[0]
        forces = np.zeros((n, 2, 3))
        if m == 0:
            return forces, free, True, "optimal (no stance in horizon)"
        weight = problem.mass * 9.81
        Ss = S * weight  # variables in body weights
        Qbar = np.tile(self.Q, n)
        e0 = (free - np.asarray(problem.x_ref, dtype=float)).reshape(-1)
        QS = Qbar[:, None] * Ss
        qp = self._qp(m)
        Rs = np.tile(self.R, m) * (weight / self.force_unit) ** 2
        np.matmul(Ss.T, QS, out=qp.P)
        qp.P[np.diag_indices(3 * m)] += Rs
        np.matmul(QS.T, e0, out=qp.q)
        # Friction pyramid rows carry μ in the f_z column.
        mu = float(problem.mu)
        qp.G[np.arange(4 * m), np.repeat(3 * np.arange(m) + 2, 4)] = -mu
        fz_max = problem.fz_max / weight
        qp.lb[:] = np.tile([-mu * fz_max, -mu * fz_max, max(self.fz_min, 0.0) / weight], m)
        qp.ub[:] = np.tile([mu * fz_max, mu * fz_max, fz_max], m)
        self._bounds_key.pop(m, None)
        result = qp.solve()
        if not result.ok:
            return None, None, False, f"{result.solver}: {result.status}"
        U = result.x * weight
        forces[active[:, 0], active[:, 1]] = U.reshape(m, 3)
        states = free + (S @ U).reshape(n, NX)
        return forces, states, True, result.status

    # -- public API ------------------------------------------------------------------------------
    def solve(self, problem: MPCProblem) -> MPCSolution:
        t_start = time.perf_counter()
        self._check(problem)
        prep = self._prepare(problem)  # the problem's arrays, once for all passes
        x0, x_ref = prep[6], prep[7]
        # The compiled update solves its QPs itself; while DenseQP.solve is replaced (flatslip bench's
        # recorder, record_qps), the Python passes run, so that every QP goes through it.
        if self.compiled and self.solver == "daqp" and prep[2].shape[0] > 0:
            done = self._solve_compiled(prep, t_start)
            if done is not None:
                return done
        # First pass: step k linearised at the midpoint of the reference (x_0 for k = 0).
        path = np.concatenate((x0[None, :], x_ref))
        lin = 0.5 * (path[:-1] + path[1:])
        forces = None
        ok, status = False, ""
        self.last_qp_count = 0
        for it in range(1 + max(self.relinearize, 0)):
            f_it, s_it, ok_it, status_it = self._pass(prep, lin[:, 0:3], lin[:, 3:6])
            self.last_qp_count += 1
            if not ok_it:
                ok, status = False, status_it
                break
            forces, ok, status = f_it, True, status_it
            path = np.concatenate((x0[None, :], s_it))  # [x_0, predicted states]
            if it < self.relinearize:
                lin = 0.5 * (path[:-1] + path[1:])
        if ok:
            self.last_linearization = (lin[:, 0:3].copy(), lin[:, 3:6].copy())
            t_grid = problem.t0 + np.concatenate(([0.0], np.cumsum(prep[5])[:-1]))
            self._previous = (t_grid, forces.copy())
            return MPCSolution(forces=forces, states=path, ok=True, status=status,
                               solve_time=time.perf_counter() - t_start)
        forces, states = self._fallback(problem, lin)
        return MPCSolution(forces=forces, states=states, ok=False,
                           status=f"solver failed ({status}); previous solution shifted",
                           solve_time=time.perf_counter() - t_start)

    def _solve_compiled(self, prep: tuple, t_start: float) -> MPCSolution | None:
        """:meth:`solve`'s update (1 + ``relinearize`` passes) in one compiled call
        (:func:`_condense_kernel` with ``passes``), its QPs solved by the kernel on the pass's
        :class:`DenseQP` (:meth:`DenseQP.kernel_buffers`, daqp's C call :meth:`DenseQP.solve`
        makes): the bits of the Python passes (tests/test_fast_paths_planning.py). None when the
        QP is not solved through daqp's C entry point (another daqp release, or a replaced
        ``solve``: flatslip bench's recorder): the Python passes then run.

        Why (issue 15): an update was three Python passes around the kernel, each a dozen numpy
        calls and a DenseQP solve (about 45 % of the update's 0.35 ms on recorded problems)."""
        problem, n, steps, feet, foot_pos, dt, x0, x_ref, steps64, feet64, inertia_inv, mass, weight = prep
        m = steps.shape[0]
        qp = self._qp(m)
        self._fill_bounds(qp, m, float(problem.mu), problem.fz_max / weight, weight)
        kernel = qp.kernel_buffers()
        if kernel is None:  # not daqp's C entry point, or DenseQP.solve replaced (a recording)
            return None
        call, x, info_qp = kernel
        _, _, _, upper, lower, sense = qp.daqp_buffers
        lin_euler, lin_pos = np.empty((n, 3)), np.empty((n, 3))
        forces, path, info = np.zeros((n, 2, 3)), np.empty((n + 1, NX)), np.zeros(3, dtype=np.int64)
        passes = 1 + max(self.relinearize, 0)
        _condense_kernel(lin_euler, lin_pos, foot_pos, dt, x0, x_ref, steps64, feet64, inertia_inv, mass, _GRAVITY,
                         self._Q, self._R, weight, self.force_unit, 2.0, qp.P, qp.q, passes, upper, lower, sense,
                         call, x, info_qp, forces, path, info)
        count, flag, ok = (int(v) for v in info)
        self.last_qp_count = count
        status = daqp_status(flag)
        if ok:
            self.last_linearization = (lin_euler, lin_pos)
            t_grid = problem.t0 + np.concatenate(([0.0], np.cumsum(dt)[:-1]))
            self._previous = (t_grid, forces.copy())
            return MPCSolution(forces=forces, states=path, ok=True, status=status,
                               solve_time=time.perf_counter() - t_start)
        lin = np.concatenate((lin_euler, lin_pos), axis=1)
        forces, states = self._fallback(problem, lin)
        return MPCSolution(forces=forces, states=states, ok=False,
                           status=f"solver failed (daqp: {status}); previous solution shifted",
                           solve_time=time.perf_counter() - t_start)

    def _fallback(self, problem: MPCProblem, lin: np.ndarray):
        n = np.asarray(problem.dt).shape[0]
        contact = np.asarray(problem.contact, dtype=bool)
        mid = problem.t0 + np.cumsum(problem.dt) - 0.5 * np.asarray(problem.dt)
        if self._previous is not None:
            t_prev, f_prev = self._previous
            idx = np.clip(np.searchsorted(t_prev, mid, side="right") - 1, 0, len(t_prev) - 1)
            forces = f_prev[idx].copy()
        else:
            forces = np.zeros((n, 2, 3))
            n_stance = np.maximum(contact.sum(axis=1), 1)
            forces[:, :, 2] = problem.mass * 9.81 / n_stance[:, None]
        forces[~contact] = 0.0
        forces[..., 2] = np.clip(forces[..., 2], 0.0, problem.fz_max)
        lim = problem.mu * forces[..., 2]
        forces[..., 0] = np.clip(forces[..., 0], -lim, lim)
        forces[..., 1] = np.clip(forces[..., 1], -lim, lim)
        free, S, active = self.condense(problem, lin[:, 0:3], lin[:, 3:6])
        U = forces[active[:, 0], active[:, 1]].reshape(-1)
        states = free + (S @ U).reshape(n, NX) if U.size else free
        return forces, np.vstack([np.asarray(problem.x0, float), states])


@hookimpl
def flatslip_register_components(register):
    register("mpc", "srb_convex", SRBConvexMPC,
             description="Convex MPC on the single-rigid-body model (paper II.D), condensed, DAQP")
