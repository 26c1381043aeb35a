"""Swing-foot shaping helpers (the paper's section II.C, on the full robot).

The swing references themselves are built by :class:`flatslip.core.control.controller.RunningController`
from the planning stack's foot targets: the horizontal part blends from the lift-off point to
the (moving) foothold with the minimum-jerk profile below, so a re-planned target moves the
reference in proportion to how far the swing has progressed.
"""

from __future__ import annotations


def min_jerk(s: float) -> tuple[float, float, float]:
    """h(s), h'(s), h''(s) of the minimum-jerk profile 10s³ - 15s⁴ + 6s⁵, s clipped to [0, 1].

    h goes from 0 to 1 with zero velocity and acceleration at both ends.
    """
    s = min(max(s, 0.0), 1.0)
    h = min_jerk_fraction(s)
    dh = 30 * s**2 * (1 - s) ** 2
    ddh = 60 * s * (1 - s) * (1 - 2 * s)
    return h, dh, ddh


def min_jerk_fraction(s: float) -> float:
    """h(s) of :func:`min_jerk` alone (its first value, the same floats), s clipped to [0, 1]:
    the controller's swing blend reads only the position fraction, every tick of a blend."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)
