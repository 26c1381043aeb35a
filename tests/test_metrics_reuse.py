"""The metrics that skip repeated work (issue 15) give the bits of the straightforward per-row
computation: rows where the estimate is the simulator's state are copied, not recomputed, and
the fixed-speed criteria read the yaw drift without computing every metric again.

The reference here is the per-row computation written out (a pinocchio CoM and an Euler
conversion per row), on a synthetic log whose estimate equals the truth in some rows, differs
in others, and in one row differs only by the sign of a zero (the same number, other angles).
"""

from __future__ import annotations

import numpy as np

from flatslip.core.analysis import criteria as C
from flatslip.core.analysis import metrics as M
from flatslip.core.conventions import euler_zyx_from_quat
from flatslip.core.numerics.robot_dynamics import RobotDynamics
from flatslip.core.runtime.scenarios import load_scenario
from flatslip.core.types import RobotState
from flatslip.models import load_robot


def _bits(a) -> bytes:
    return np.ascontiguousarray(a, dtype=float).tobytes()


def _log(T: int = 60, seed: int = 3) -> dict:
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=(T, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    quat[5] = [0.0, 0.0, 0.0, -1.0]  # yaw ±π: the row whose -0.0 twin has other angles
    log = {"t": np.arange(T) * 0.002, "base_pos": rng.normal(size=(T, 3)) + [0, 0, 0.5], "base_quat": quat,
           "base_vel": rng.normal(size=(T, 3)), "base_omega": rng.normal(size=(T, 3)),
           "q": rng.normal(size=(T, 6)) * 0.3, "qd": rng.normal(size=(T, 6)),
           "contact": rng.random((T, 2)) < 0.5, "cmd_vx": np.full(T, 0.6)}
    log["com_pos"], log["com_vel"] = log["base_pos"] + 0.01, log["base_vel"] + 0.01
    est = {"est_base_pos": log["base_pos"].copy(), "est_base_quat": quat.copy(),
           "est_base_lin_vel": log["base_vel"].copy(), "est_base_ang_vel": log["base_omega"].copy(),
           "est_q": log["q"].copy(), "est_qd": log["qd"].copy(), "est_contact": log["contact"].copy()}
    est["est_base_pos"][10:20] += 1e-3
    est["est_base_quat"][30] = -quat[30]  # the same rotation, other bits
    est["est_base_quat"][5] = [0.0, -0.0, 0.0, -1.0]
    est["est_qd"][40, 2] += 0.1
    return {**log, **est}


def _reference_estimation_error(log, robot) -> dict:
    """estimation_error as the plain per-row computation (every row, no reuse)."""
    dyn = RobotDynamics(robot)

    def com_rows(pos, quat, vel, omega, q, qd):
        rows = [dyn.com_state(RobotState(t=0.0, base_pos=pos[k], base_quat=quat[k], base_lin_vel=vel[k],
                                         base_ang_vel=omega[k], q=q[k], qd=qd[k])) for k in range(len(pos))]
        return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])

    com_t, vel_t = com_rows(log["base_pos"], log["base_quat"], log["base_vel"], log["base_omega"], log["q"], log["qd"])
    com_e, vel_e = com_rows(*(log[k] for k in M.EST_KEYS))
    e_est = np.array([euler_zyx_from_quat(q) for q in log["est_base_quat"]])
    e_true = np.array([euler_zyx_from_quat(q) for q in log["base_quat"]])
    return {"com_vel": np.linalg.norm(vel_e - vel_t, axis=1), "dz": np.abs(com_e[:, 2] - com_t[:, 2]),
            "de": np.abs((e_est - e_true + np.pi) % (2 * np.pi) - np.pi)}


def test_estimation_error_with_reused_rows_is_the_per_row_computation():
    robot = load_robot()
    log = _log()
    ref = _reference_estimation_error(log, robot)
    err = M.estimation_error(log, robot)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    assert err["com_velocity_rms_mps"] == rms(ref["com_vel"]) and err["com_velocity_max_mps"] == ref["com_vel"].max()
    assert err["com_height_rms_m"] == rms(ref["dz"]) and err["com_height_max_m"] == ref["dz"].max()
    assert err["roll_rms_rad"] == rms(ref["de"][:, 0]) and err["pitch_max_rad"] == ref["de"][:, 1].max()
    assert err["yaw_max_rad"] == ref["de"][:, 2].max()
    assert M.compute_metrics(log, apex=0.41, robot=robot)["estimation_error"] == err
    # Without the yaw drift (a sweep's summary) the estimation error still has the base's angles.
    no_yaw = M.compute_metrics(log, apex=0.41, robot=robot, yaw=False)
    assert no_yaw["estimation_error"] == err and no_yaw["max_yaw_drift_rad"] is None


def test_rows_are_reused_only_where_every_input_has_the_same_bits():
    log = _log()
    same = M._bitwise_equal_rows([(log[k], log[t]) for k, t in (("est_base_pos", "base_pos"),
                                                              ("est_base_quat", "base_quat"), ("est_qd", "qd"))])
    assert not same[10:20].any() and not same[30] and not same[5] and not same[40]
    assert same[[0, 4, 6, 9, 20, 29, 31, 39, 41, 59]].all()
    dyn = RobotDynamics(load_robot())
    truth = (log["base_pos"], log["base_quat"], log["base_vel"], log["base_omega"], log["q"], log["qd"])
    com, vel = M._com_rows(dyn, *truth)
    est = tuple(log[k] for k in M.EST_KEYS)
    rows = M._bitwise_equal_rows(zip(est, truth))
    reused = M._com_rows(dyn, *est, reuse=(rows, com, vel))
    full = M._com_rows(dyn, *est)
    assert _bits(reused[0]) == _bits(full[0]) and _bits(reused[1]) == _bits(full[1])
    e_true = M.euler_rows(log["base_quat"])
    e = M.euler_rows(log["est_base_quat"], reuse=(M._bitwise_equal_rows([(log["est_base_quat"], log["base_quat"])]),
                                                  e_true))
    per_row = np.array([euler_zyx_from_quat(q) for q in log["est_base_quat"]])
    assert _bits(e) == _bits(per_row)
    assert per_row[5, 2] == -e_true[5, 2] != 0.0  # -π against π: a signed zero is not the same input


def test_the_yaw_drift_criterion_is_the_metric():
    log = _log()
    yaw = np.unwrap([euler_zyx_from_quat(q)[2] for q in log["base_quat"]])
    assert M.yaw_drift(log) == float(np.max(np.abs(yaw - yaw[0]))) > 0.5
    assert M.compute_metrics(log, apex=0.41)["max_yaw_drift_rad"] == M.yaw_drift(log)
    sc = load_scenario("fixed-speed")
    (crit,) = [c for c in C.evaluate(sc, log, False) if c.name == "yaw drift"]
    assert crit.value == M.yaw_drift(log) and not crit.passed
    assert M.yaw_drift({k: v for k, v in log.items() if k != "base_quat"}) is None
