"""Swing-foot references: endpoints, clearance and derivatives checked by finite differences."""

import numpy as np

from flatslip.core.swing import SwingTrajectory


def _traj():
    return SwingTrajectory(start=np.array([0.0, 0.1, 0.02]), t_start=1.0, t_end=1.3,
                           target=np.array([0.25, 0.05, 0.02]), clearance=0.08)


def test_endpoints_and_clearance():
    tr = _traj()
    p0, v0, _ = tr.sample(1.0)
    p1, v1, _ = tr.sample(1.3)
    np.testing.assert_allclose(p0, tr.start, atol=1e-12)
    np.testing.assert_allclose(p1, tr.target, atol=1e-12)
    np.testing.assert_allclose(v0, 0.0, atol=1e-12)
    np.testing.assert_allclose(v1, 0.0, atol=1e-12)
    zs = [tr.sample(t)[0][2] for t in np.linspace(1.0, 1.3, 61)]
    assert max(zs) - 0.02 > 0.08 * 0.99
    assert min(zs) >= 0.02 - 1e-12


def test_derivatives_match_finite_differences():
    tr = _traj()
    h = 1e-6
    for t in np.linspace(1.01, 1.29, 15):
        p_m, v_m, _ = tr.sample(t - h)
        p_p, v_p, _ = tr.sample(t + h)
        _, v, a = tr.sample(t)
        np.testing.assert_allclose((p_p - p_m) / (2 * h), v, atol=1e-5)
        np.testing.assert_allclose((v_p - v_m) / (2 * h), a, atol=1e-3)


def test_late_touchdown_keeps_descending():
    tr = _traj()
    p, v, _ = tr.sample(1.4)
    assert p[2] < tr.target[2] and v[2] < 0
    np.testing.assert_allclose(p[:2], tr.target[:2])
