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

    @compiled("intc(float64[:, ::1], float64[:, :, ::1], int64, float64, boolean, boolean, float64[:, ::1], "
              "float64[:, ::1], float64, float64, float64[::1], float64[:, ::1], float64[::1], float64[::1], "
              f"float64[:, ::1], float64[::1], float64[::1], float64[:, ::1], {_PIVOTS}[::1])")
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


    @compiled("void(boolean, boolean, float64, float64, boolean, boolean, float64[:, ::1], float64[:, ::1], "
              "float64[:, ::1], float64[:, ::1], float64[::1], float64[::1], float64, float64, float64, float64, "
              "float64, float64[:, :, ::1], float64[:, :, ::1])")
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


__all__ = ["command_numbers", "swing_references"]
