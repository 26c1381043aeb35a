"""Compiled kernels of the 500 Hz controller tick: the numbers of :meth:`LocomotionStack._command
<flatslip.core.control.locomotion.LocomotionStack>` (the interpolated MPC state and forces, the
CoM acceleration, the reference quaternion and the SRB angular acceleration's 3x3 system), and
the swing-foot references of :class:`~flatslip.core.control.controller.RunningController`
(:func:`swing_references`).

In numpy they took about 20 µs a tick, nearly all of it call overhead on 3-vectors: small
arrays, a rotation matrix, two 3x3 matrix products, a matrix-vector product and a 3x3 solve. Here they are
one compiled call with the same IEEE operations in the same order as the numpy expressions they
replace, so that the closed loop is bit for bit what it was:

* element-wise operations round each element alone (no ``fastmath``: LLVM fuses nothing);
* the matrix products are OpenBLAS's for 3x3 float64 on x86-64 with FMA (what numpy's matmul
  calls): ``R @ A`` sums each entry as ``0 + fma(a2, b2, fma(a1, b1, fma(a0, b0, 0)))`` and the
  matrix-vector product ``A @ v`` as ``0 + fma(a2, v2, fma(a0, v0, a1 v1))``, written here with
  LLVM's ``fma`` (the instruction where the CPU has it, else libm's exact ``fma``);
  tests/test_fast_paths.py checks both against numpy on this machine's OpenBLAS;
* cos and sin are libm's, which numpy's float64 cos and sin also call on x86 without AVX-512
  (the machines that measured this); with AVX-512 numpy's own SIMD versions may differ by an ulp.

* the 3x3 solve is LAPACK's dgesv as ``np.linalg.solve`` calls it, through numba's binding to
  scipy's OpenBLAS (:data:`flatslip.core.numerics.jit.lapack_gesv`; the same OpenBLAS version
  as numpy's here, as for the 30 Hz layers' kernels).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

from flatslip.core.numerics.jit import compiled, lapack_gesv, lapack_int, timed_import

helper = numba.njit(cache=True, nogil=True)

#: numba's name of LAPACK's pivot integer type (for the kernel's signature).
_PIVOTS = str(numba.from_dtype(np.dtype(lapack_int)))


@intrinsic
def _fma(typingctx, a, b, c):  # pragma: no cover - compiled
    """fma(a, b, c) = a b + c rounded once (LLVM's llvm.fma.f64)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


with timed_import(__name__):

    @helper
    def command_numbers(states, forces, k, w, stance0, stance1, stance_pos, inertia, mass, gravity, x, f, acc, quat,
                        I_world, rhs, ang_acc, lu, ipiv):  # pragma: no cover - compiled
        """The numbers of one stack command (:meth:`LocomotionStack._command`), into the outputs.

        Args:
            states, forces: The MPC solution's states (n + 1, 12) and forces (n, 2, 3).
            k, w: The step that holds the current instant, and the fraction of it passed.
            stance0, stance1: Whether each foot is in stance (a swing foot's force is zero).
            stance_pos: The stance contact points c_i (2, 3), m.
            inertia: SRB body inertia I about the CoM (3, 3), kg·m². mass, gravity: kg, m/s².
            x: Out: the predicted SRB state (1 - w) states[k] + w states[k + 1] (12,): Euler
                angles (roll, pitch, yaw), CoM position p, world angular velocity ω, CoM velocity.
            f: Out: the forces f_i of step k, swing feet zeroed (2, 3), N.
            acc: Out: Σ f_i / m - (0, 0, g) (3,), m/s².
            quat: Out: quat_from_euler_zyx(x[0:3]) (4,), (w, x, y, z).
            I_world, rhs: Out: R I Rᵀ (3, 3) and Σ (c_i - p) × f_i - ω × (I_world ω) (3,): the
                system whose solution is the SRB's world angular acceleration (6c).
            ang_acc: Out: that solution (3,), rad/s², by LAPACK's dgesv as ``np.linalg.solve``
                calls it (the matrix in Fortran order, one right-hand side).
            lu, ipiv: Scratch (3, 3) and (3,) of :data:`~flatslip.core.numerics.jit.lapack_int`
                for dgesv (passed in: a numpy dtype made inside the kernel is unpickled at
                every call).

        Returns:
            dgesv's ``info``: 0, or > 0 for a singular I_world (``ang_acc`` is then not set).
        """
        u = 1.0 - w
        for j in range(12):
            x[j] = u * states[k, j] + w * states[k + 1, j]
        for a in range(3):
            f[0, a] = forces[k, 0, a] if stance0 else 0.0
            f[1, a] = forces[k, 1, a] if stance1 else 0.0
        acc[0] = (f[0, 0] + f[1, 0]) / mass - 0.0
        acc[1] = (f[0, 1] + f[1, 1]) / mass - 0.0
        acc[2] = (f[0, 2] + f[1, 2]) / mass - gravity
        # quat_from_euler_zyx(x[0:3])
        hr, hp, hy = x[0] / 2.0, x[1] / 2.0, x[2] / 2.0
        cr, cp, cy = math.cos(hr), math.cos(hp), math.cos(hy)
        sr, sp, sy = math.sin(hr), math.sin(hp), math.sin(hy)
        quat[0] = cr * cp * cy + sr * sp * sy
        quat[1] = sr * cp * cy - cr * sp * sy
        quat[2] = cr * sp * cy + sr * cp * sy
        quat[3] = cr * cp * sy - sr * sp * cy
        # rotation_zyx_one(x[0:3])
        cr, cp, cy = math.cos(x[0]), math.cos(x[1]), math.cos(x[2])
        sr, sp, sy = math.sin(x[0]), math.sin(x[1]), math.sin(x[2])
        r00, r01, r02 = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
        r10, r11, r12 = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
        r20, r21, r22 = -sp, cp * sr, cp * cr
        # (R @ inertia) @ R.T, two BLAS dgemm (module docstring): R @ inertia column by column
        # into I_world, then each row of it times R.T in place.
        for j in range(3):
            a0, a1, a2 = inertia[0, j], inertia[1, j], inertia[2, j]
            I_world[0, j] = 0.0 + _fma(r02, a2, _fma(r01, a1, _fma(r00, a0, 0.0)))
            I_world[1, j] = 0.0 + _fma(r12, a2, _fma(r11, a1, _fma(r10, a0, 0.0)))
            I_world[2, j] = 0.0 + _fma(r22, a2, _fma(r21, a1, _fma(r20, a0, 0.0)))
        for i in range(3):
            b0, b1, b2 = I_world[i, 0], I_world[i, 1], I_world[i, 2]
            I_world[i, 0] = 0.0 + _fma(b2, r02, _fma(b1, r01, _fma(b0, r00, 0.0)))
            I_world[i, 1] = 0.0 + _fma(b2, r12, _fma(b1, r11, _fma(b0, r10, 0.0)))
            I_world[i, 2] = 0.0 + _fma(b2, r22, _fma(b1, r21, _fma(b0, r20, 0.0)))
        wx, wy, wz = x[6], x[7], x[8]
        # I_world @ ω, a BLAS dgemv (module docstring)
        hx = 0.0 + _fma(I_world[0, 2], wz, _fma(I_world[0, 0], wx, I_world[0, 1] * wy))
        hy = 0.0 + _fma(I_world[1, 2], wz, _fma(I_world[1, 0], wx, I_world[1, 1] * wy))
        hz = 0.0 + _fma(I_world[2, 2], wz, _fma(I_world[2, 0], wx, I_world[2, 1] * wy))
        # The cross products as np.cross computes them, summed over the feet, minus ω × h.
        px, py, pz = x[3], x[4], x[5]
        ax, ay, az = stance_pos[0, 0] - px, stance_pos[0, 1] - py, stance_pos[0, 2] - pz
        bx, by, bz = stance_pos[1, 0] - px, stance_pos[1, 1] - py, stance_pos[1, 2] - pz
        fx, fy, fz = f[0, 0], f[0, 1], f[0, 2]
        gx, gy, gz = f[1, 0], f[1, 1], f[1, 2]
        rhs[0] = ((ay * fz - az * fy) + (by * gz - bz * gy)) - (wy * hz - wz * hy)
        rhs[1] = ((az * fx - ax * fz) + (bz * gx - bx * gz)) - (wz * hx - wx * hz)
        rhs[2] = ((ax * fy - ay * fx) + (bx * gy - by * gx)) - (wx * hy - wy * hx)
        # np.linalg.solve(I_world, rhs): dgesv on the matrix's Fortran copy, the solution in place
        # of the right-hand side (numba's binding to scipy's OpenBLAS, the version numpy bundles).
        for i in range(3):
            for j in range(3):
                lu[j, i] = I_world[i, j]
            ang_acc[i] = rhs[i]
        return lapack_gesv(ord("d"), 3, 1, lu.ctypes, 3, ipiv.ctypes, ang_acc.ctypes, 3)


    @helper
    def swing_references(swing0, swing1, h0, h1, rate0, rate1, start, pos, vel, acc, hip0, hip1, reach, radius, dt,
                         max_speed, max_acc, prev, out):  # pragma: no cover - compiled
        """The swing-foot references of one tick (``RunningController._shape_swing``), into ``out``.

        The stack's references ``pos``, ``vel``, ``acc`` (2, 3; m, m/s, m/s²; foot 0 left, 1 right)
        are copied to ``out[0]``, ``out[1]``, ``out[2]``; then for each swing foot (``swing0``,
        ``swing1``):

        * blend: with ``h`` (``h0``/``h1``: the minimum-jerk fraction of the blend; NaN: none), x
          and y go from the lift-off point ``start[i]`` (m) toward the target by ``h``;
        * reach: with ``reach`` > 0 (m), a reference whose foot-sphere centre (the point plus
          ``radius`` m up) lies farther than ``reach`` from its hip flexion axis (``hip0``/``hip1``
          (3,), world, m) is pulled back onto that sphere;
        * rates: with ``rate0``/``rate1``, the velocity is the reference's change since ``prev[0]``
          over ``dt`` (s), and the acceleration the new velocity's change since ``prev[1]``, each
          scaled down to a norm of at most ``max_speed`` (m/s) / ``max_acc`` (m/s²).

        ``prev`` (2, 2, 3) then holds this tick's positions and velocities. The arithmetic is that
        of the Python floats it replaced, in the same order (no FMA; the norms summed left to
        right, as numpy's three-element dot; min and max as Python's), so the bits are the same.
        """
        for i in range(2):
            for a in range(3):
                out[0, i, a] = pos[i, a]
                out[1, i, a] = vel[i, a]
                out[2, i, a] = acc[i, a]
        for i in range(2):
            if not (swing0 if i == 0 else swing1):
                continue
            h = h0 if i == 0 else h1
            if h == h:
                sx, sy = start[i, 0], start[i, 1]
                out[0, i, 0] = sx + h * (out[0, i, 0] - sx)
                out[0, i, 1] = sy + h * (out[0, i, 1] - sy)
            if reach > 0.0:
                hip = hip0 if i == 0 else hip1
                hx, hy, hz = hip[0], hip[1], hip[2]
                # To the sphere centre; the + 0.0 of the Python code kept (it makes -0.0 0.0).
                dx = (out[0, i, 0] + 0.0) - hx
                dy = (out[0, i, 1] + 0.0) - hy
                dz = (out[0, i, 2] + radius) - hz
                n = math.sqrt((dx * dx + dy * dy) + dz * dz)
                if n > reach:
                    k = reach / n
                    out[0, i, 0] = (hx + dx * k) - 0.0
                    out[0, i, 1] = (hy + dy * k) - 0.0
                    out[0, i, 2] = (hz + dz * k) - radius
            if rate0 if i == 0 else rate1:
                # Row 1 from the positions' change, then row 2 from the (new) velocities'.
                for row in range(1, 3):
                    limit = max_speed if row == 1 else max_acc
                    x = (out[row - 1, i, 0] - prev[row - 1, i, 0]) / dt
                    y = (out[row - 1, i, 1] - prev[row - 1, i, 1]) / dt
                    z = (out[row - 1, i, 2] - prev[row - 1, i, 2]) / dt
                    norm = math.sqrt((x * x + y * y) + z * z)
                    q = limit / (1e-12 if 1e-12 > norm else norm)  # Python's max(norm, 1e-12)
                    k = q if q < 1.0 else 1.0  # Python's min(1.0, q)
                    out[row, i, 0] = x * k
                    out[row, i, 1] = y * k
                    out[row, i, 2] = z * k
        for i in range(2):
            for a in range(3):
                prev[0, i, a] = out[0, i, a]
                prev[1, i, a] = out[1, i, a]


    @compiled("intc(float64[:, ::1], float64[:, :, ::1], float64[::1], float64, boolean, boolean, boolean, boolean, "
              "boolean, float64[:, ::1], float64[:, ::1], float64, float64, float64[::1], float64[::1], float64[:, ::1], "
              "boolean, float64[::1], float64, int64, boolean, boolean, boolean, float64, float64, float64, boolean, "
              "float64, boolean, float64, float64, float64, "
              "boolean, boolean, boolean, float64[::1], float64[::1], int64, int64, float64[::1], float64, float64, "
              "float64[::1], float64, float64, float64, float64, float64, float64[:, ::1], float64[::1], float64[::1], "
              "float64, float64, float64, float64, float64[:, :, ::1], boolean[::1], "
              "float64[::1], float64[:, ::1], float64[::1], float64[::1], float64[::1], float64[:, :, ::1], "
              f"float64[:, ::1], float64[::1], float64[:, ::1], {_PIVOTS}[::1])")
    def command_references(states, forces, grid, t, stance0, stance1, final0, final1, given, stance_pos, inertia, mass,
                           gravity, com, com_vel, feet_now, has_fh, fh_pos, td_height, next_foot, same_foot, flight,
                           stance_over, heading, clearance, ground, late_on, late, pass_on, pass_margin, pass_ahead,
                           wait_margin, shape, decide, release_on, q, qd, knee0, knee1, lower, deceleration,
                           release_margin, swing_state, blend_time, blend_fraction, time_to_touchdown, p2, p3, start,
                           hip0, hip1, reach, radius, max_speed, max_acc, prev, flags, x, f, acc, quat, ang_acc, rows,
                           I_world, rhs, lu,
                           ipiv):  # pragma: no cover - compiled
        """The whole per-tick command of the planning stack, with the controller's early release and swing
        shaping, in one call: :meth:`LocomotionStack._command
        <flatslip.core.control.locomotion.LocomotionStack>`'s numbers and foot targets on blind ground
        (``ground`` the level assumed, m), then, for a foot the controller released (``stance_i`` and not
        ``final_i``), its force zeroed and its target lifted (``RunningController`` "early lift-off"), then
        :func:`swing_references` on those targets. The same IEEE operations in the same order as the Python
        floats of those methods (min and max as Python's), so the same bits (tests/test_fast_paths_tick.py).

        Args:
            states, forces, grid: The MPC solution (n + 1, 12), (n, 2, 3) and its node times (n + 1,), s.
            t: Now, s. stance0, stance1: The stack's stance flags; final0, final1: after the release.
            given: The foot targets are already in ``rows[0]`` (known terrain: the stack computes
                them in Python, with the release's; only the rest is done here).
            stance_pos, inertia, mass, gravity: As :func:`command_numbers`.
            com, com_vel, feet_now: The estimated CoM (3,), m, its velocity (3,), m/s, and the feet's
                contact points (2, 3), m, world.
            has_fh, fh_pos, td_height: Whether there is a foothold, its position (3,), m, and the
                touchdown height l0 cos(α) of its angle, m.
            next_foot, same_foot: The foot that steps next; whether the other one steps twice.
            flight, stance_over: The organizer is in flight; the stance has outlasted its plan.
            heading: The reference heading, rad (the axes e, n of the running frame).
            clearance: ``swing_clearance``, m. late_on, late: ``late_touchdown_margin`` (not None), m.
            pass_on, pass_margin, pass_ahead: ``swing_pass_margin`` (not None) and ``swing_pass_ahead``, m.
            wait_margin: ``waiting_foot_margin``, m.
            shape: The controller's early release and swing shaping (``RunningController``); False:
                the stack's targets as they are, with zero velocities and accelerations (``final``
                is then ``stance``, and ``prev`` scratch).
            decide: Decide the release here (blind): a stance foot whose knee ``q[knee_i]`` (rad) is
                closer to its ``lower`` stop than it needs to stop at ``deceleration`` (rad/s²) from
                its closing rate ``qd[knee_i]`` plus ``release_margin`` (rad), once the CoM rises
                (``ExtensionRelease``; ``release_on``: the model has the knees). Else ``final0``,
                ``final1`` are the controller's decision (known terrain).
            swing_state: (8,) the controller's swing bookkeeping, updated here: the last tick's
                stance flags (2, 0/1), each foot's lift-off time (2, s) and blend time (2, s),
                whether there is a last tick (0/1) and its time (s).
            blend_time, blend_fraction, time_to_touchdown: ``SwingConfig``'s blend and the
                foothold's predicted time to touchdown (s, NaN: none): a foot lifting off to
                step next blends over min(blend_time, max(blend_fraction ttd, 0.02)).
            p2, p3: 2.0 and 3.0, the minimum-jerk profile's exponents, passed in so that the
                powers stay libm's ``pow`` as in Python (LLVM turns a constant ``x ** 2.0`` into
                ``x * x``, which differs from glibc's pow in the last bit for 0.08 % of x).
            start, hip0 ... prev: :func:`swing_references`'s (``start`` is set here at a
                lift-off, from ``feet_now``; the blend fractions, rates and time step from
                ``swing_state``).
            flags: Out (4,): the final stance flags and whether each foot was released here
                (with ``decide``).
            x, f, acc, quat, ang_acc: Out: :func:`command_numbers`'s (``f`` with released feet zeroed
                after ``acc`` and ``ang_acc`` are computed from it, as the controller did).
            rows: Out: the foot position, velocity and acceleration references (3, 2, 3).
            I_world, rhs, lu, ipiv: :func:`command_numbers`'s scratch.

        Returns:
            0; -1 when an array has a shape the kernel does not take (nothing is written); or
            dgesv's ``info`` > 0 for a singular inertia (``ang_acc`` is then not set; the rest is).
        """
        ng = grid.shape[0]
        bad = ((ng < 2) | (states.shape[0] < ng) | (states.shape[1] != 12) | (forces.shape[0] < ng - 1)
               | (forces.shape[1] != 2) | (forces.shape[2] != 3) | (stance_pos.shape[0] != 2)
               | (stance_pos.shape[1] != 3) | (inertia.shape[0] != 3) | (inertia.shape[1] != 3) | (com.shape[0] != 3)
               | (com_vel.shape[0] != 3) | (feet_now.shape[0] != 2) | (feet_now.shape[1] != 3) | (fh_pos.shape[0] != 3)
               | (start.shape[0] != 2) | (start.shape[1] != 3) | (hip0.shape[0] != 3) | (hip1.shape[0] != 3)
               | (prev.shape[0] != 2) | (prev.shape[1] != 2) | (prev.shape[2] != 3) | (x.shape[0] != 12)
               | (f.shape[0] != 2) | (f.shape[1] != 3) | (acc.shape[0] != 3) | (quat.shape[0] != 4)
               | (ang_acc.shape[0] != 3) | (rows.shape[0] != 3) | (rows.shape[1] != 2) | (rows.shape[2] != 3)
               | (I_world.shape[0] != 3) | (I_world.shape[1] != 3) | (rhs.shape[0] != 3) | (lu.shape[0] != 3)
               | (lu.shape[1] != 3) | (ipiv.shape[0] != 3) | (next_foot < 0) | (next_foot > 1)
               | (swing_state.shape[0] != 8) | (flags.shape[0] != 4))
        if release_on and shape and decide:
            for j in (knee0, knee1):
                bad = bad | (j < 0) | (j >= q.shape[0]) | (j >= qd.shape[0]) | (j >= lower.shape[0])
        if bad:
            return -1
        # bisect_right(grid, t) - 1 clipped to [0, n - 1], and the fraction of that step (Python's
        # min and max: the first argument unless the second is strictly beyond it).
        j = 0
        while j < ng and not t < grid[j]:
            j += 1
        k = j - 1
        if k < 0:
            k = 0
        if ng - 2 < k:
            k = ng - 2
        span = grid[k + 1] - grid[k]
        if 1e-9 > span:
            span = 1e-9
        w = (t - grid[k]) / span
        if 0.0 > w:
            w = 0.0
        if 1.0 < w:
            w = 1.0
        info = command_numbers(states, forces, k, w, stance0, stance1, stance_pos, inertia, mass, gravity, x, f, acc,
                               quat, I_world, rhs, ang_acc, lu, ipiv)
        # The early release (RunningController._released's floats and comparisons).
        rel0 = rel1 = False
        if not shape:
            final0, final1 = stance0, stance1
        elif decide:
            final0, final1 = stance0, stance1
            if release_on and not com_vel[2] <= 0.0 and (stance0 or stance1):
                for i in range(2):
                    if not (stance0 if i == 0 else stance1):
                        continue
                    j = knee0 if i == 0 else knee1
                    closing = 0.0 if 0.0 < qd[j] else qd[j]  # Python's min(qd, 0.0)
                    if q[j] - lower[j] < closing * closing / (2.0 * deceleration) + release_margin:
                        if i == 0:
                            final0, rel0 = False, True
                        else:
                            final1, rel1 = False, True
        flags[0], flags[1], flags[2], flags[3] = final0, final1, rel0, rel1
        # The running frame's axes (_running_axes: e = (cos, sin, 0), n = (-e1, e0, 0)).
        e0, e1, e2 = math.cos(heading), math.sin(heading), 0.0
        n0, n1, n2 = -e1, e0, 0.0
        vz = com_vel[2]
        for i in range(2):
            if given:
                pass
            elif stance0 if i == 0 else stance1:
                rows[0, i, 0], rows[0, i, 1], rows[0, i, 2] = stance_pos[i, 0], stance_pos[i, 1], stance_pos[i, 2]
            else:
                side = 1.0 if i == 0 else -1.0
                if i == next_foot and has_fh:
                    t0, t1, t2 = fh_pos[0], fh_pos[1], fh_pos[2]
                    gap = com[2] - td_height
                    if (flight or stance_over) and not vz >= 0.0:
                        # Down to meet the ground (in flight, or past the stance plan's end).
                        t2 = gap
                        if late_on and flight:
                            # LocomotionStack._late_touchdown, the ground the blind level.
                            h_late = (td_height + ground) - late
                            z = com[2]
                            if not (vz >= 0.0 or z >= h_late):
                                disc = vz * vz - 2.0 * gravity * (h_late - z)
                                if 0.0 > disc:
                                    disc = 0.0
                                tau = (-vz - math.sqrt(disc)) / gravity
                                t0 += com_vel[0] * tau
                                t1 += com_vel[1] * tau
                    else:
                        # clearance + max(ground under the target, ground under the foot): blind, both the level.
                        up = clearance + ground
                        t2 = up if up > gap else gap
                    other_stance = stance1 if i == 0 else stance0
                    if pass_on and other_stance:
                        # Pass the stance leg on this foot's own side (LocomotionStack._command).
                        o = 1 - i
                        s0, s1, s2 = stance_pos[o, 0], stance_pos[o, 1], stance_pos[o, 2]
                        y_st = (s0 * n0 + s1 * n1) + s2 * n2
                        y_t = (t0 * n0 + t1 * n1) + t2 * n2
                        ahead = ((feet_now[i, 0] - s0) * e0 + (feet_now[i, 1] - s1) * e1) + (feet_now[i, 2] - s2) * e2
                        if ahead < pass_ahead and side * (y_t - y_st) < 0.0:
                            d = (y_st + side * pass_margin) - y_t
                            t0, t1, t2 = t0 + d * n0, t1 + d * n1, t2 + d * n2
                else:
                    t0, t1, t2 = stance_pos[i, 0] + 0.0, stance_pos[i, 1] + 0.0, stance_pos[i, 2] + clearance
                    if same_foot:
                        t0, t1 = com[0], com[1]
                    if has_fh:
                        # The waiting foot keeps to its own side of the next foothold.
                        y_i = (t0 * n0 + t1 * n1) + t2 * n2
                        y_next = (fh_pos[0] * n0 + fh_pos[1] * n1) + fh_pos[2] * n2
                        own = side * y_i
                        kept = side * y_next + wait_margin
                        d = side * (kept if kept > own else own) - y_i
                        t0, t1, t2 = t0 + d * n0, t1 + d * n1, t2 + d * n2
                rows[0, i, 0], rows[0, i, 1], rows[0, i, 2] = t0, t1, t2
            # A stance foot released by the controller: no force, up off the ground, toward the
            # foothold when it steps next.
            if (stance0 if i == 0 else stance1) and not (final0 if i == 0 else final1):
                f[i, 0], f[i, 1], f[i, 2] = 0.0, 0.0, 0.0
                if not given:
                    if i == next_foot and has_fh:
                        rows[0, i, 0], rows[0, i, 1] = fh_pos[0], fh_pos[1]
                    rows[0, i, 2] = clearance + ground
            for c in range(3):
                rows[1, i, c] = 0.0
                rows[2, i, c] = 0.0
        # The swing bookkeeping (RunningController.swing_inputs' floats): lift-offs, blend fractions,
        # the time step and which feet get rates.
        h0 = h1 = math.nan
        rate0 = rate1 = False
        dt = 0.0
        if shape:
            was0, was1 = swing_state[0] != 0.0, swing_state[1] != 0.0
            swing_state[0], swing_state[1] = 1.0 if final0 else 0.0, 1.0 if final1 else 0.0
            for i in range(2):
                if final0 if i == 0 else final1:
                    continue
                if was0 if i == 0 else was1:  # lift-off
                    start[i, 0], start[i, 1], start[i, 2] = feet_now[i, 0], feet_now[i, 1], feet_now[i, 2]
                    swing_state[2 + i] = t
                    T = blend_time
                    if i == next_foot and has_fh and math.isfinite(time_to_touchdown):
                        m = blend_fraction * time_to_touchdown
                        if 0.02 > m:
                            m = 0.02
                        if m < T:
                            T = m
                    swing_state[4 + i] = T
                s = (t - swing_state[2 + i]) / swing_state[4 + i]
                if s < 1.0:
                    # swing.min_jerk_fraction: s clipped to [0, 1], s³ (10 - 15 s + 6 s²) with libm's pow.
                    if 0.0 > s:
                        s = 0.0
                    if 1.0 < s:
                        s = 1.0
                    hs = s**p3 * ((10.0 - 15.0 * s) + 6.0 * s**p2)
                    if i == 0:
                        h0 = hs
                    else:
                        h1 = hs
            dt = t - swing_state[7]
            rates = swing_state[6] != 0.0 and dt > 0
            rate0 = rates and not (final0 or was0)
            rate1 = rates and not (final1 or was1)
            swing_state[6], swing_state[7] = 1.0, t
        swing_references(not final0 and shape, not final1 and shape, h0, h1, rate0, rate1, start, rows[0], rows[1],
                         rows[2], hip0, hip1, reach, radius, dt, max_speed, max_acc, prev, rows)
        return info


__all__ = ["command_numbers", "command_references", "swing_references"]
