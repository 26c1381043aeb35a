"""The minimum-jerk blend of the swing references: endpoints and derivatives by finite differences."""

import numpy as np
import pytest

from flatslip.core.control.swing import min_jerk


def test_endpoints_are_at_rest():
    assert min_jerk(0.0) == (0.0, 0.0, 0.0)
    assert min_jerk(1.0) == (1.0, 0.0, 0.0)
    assert min_jerk(-0.5) == min_jerk(0.0) and min_jerk(2.0) == min_jerk(1.0)
    assert min_jerk(0.5)[0] == pytest.approx(0.5)


def test_derivatives_match_finite_differences():
    h = 1e-6
    for s in np.linspace(0.02, 0.98, 25):
        _, dh, ddh = min_jerk(s)
        assert (min_jerk(s + h)[0] - min_jerk(s - h)[0]) / (2 * h) == pytest.approx(dh, abs=1e-6)
        assert (min_jerk(s + h)[1] - min_jerk(s - h)[1]) / (2 * h) == pytest.approx(ddh, abs=1e-4)


def test_the_fraction_alone_is_min_jerks_first_value():
    from flatslip.core.control.swing import min_jerk_fraction

    rng = np.random.default_rng(5)
    for s in [*rng.uniform(-0.2, 1.2, 5000).tolist(), 0.0, -0.0, 1.0, 0.5]:
        assert min_jerk_fraction(s) == min_jerk(s)[0]
