"""Swing-foot reference trajectories (the paper's section II.C, on the full robot).

The swing leg leaves the ground at lift-off of its own stance and must be at the planned
foothold when the robot touches down. The target moves: during the other leg's stance it is
the nominal foothold, during flight the online-adjusted one. The horizontal path is a
minimum-jerk blend from the lift-off point to the *current* target, so a changing target
moves the reference smoothly in proportion to how far the swing has progressed; the vertical
path rises to a clearance height and comes down to the ground at the predicted touchdown
time, then keeps descending slowly so that a late touchdown still happens (a point foot on
a rigid ground cannot "wait" above it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def min_jerk(s: float) -> tuple[float, float, float]:
    """h(s), h'(s), h''(s) of the minimum-jerk profile 10s³ - 15s⁴ + 6s⁵ on s in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    h = s**3 * (10 - 15 * s + 6 * s**2)
    dh = 30 * s**2 * (1 - s) ** 2
    ddh = 60 * s * (1 - s) * (1 - 2 * s)
    return h, dh, ddh


@dataclass
class SwingTrajectory:
    """Reference for one swing foot, in the world frame.

    Attributes:
        start: Foot position at lift-off (the swing's start), m, shape (3,).
        t_start: Lift-off time in s.
        t_end: Predicted touchdown time in s (update it as predictions improve).
        target: Touchdown position, m, shape (3,) (update it online).
        clearance: Apex height of the foot above the straight start-target line, m.
        descent_speed: Downward reference speed after ``t_end`` until contact, m/s.
    """

    start: np.ndarray
    t_start: float
    t_end: float
    target: np.ndarray
    clearance: float = 0.08
    descent_speed: float = 0.3

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (m), velocity (m/s) and acceleration (m/s²) references at ``t``, each (3,)."""
        duration = max(self.t_end - self.t_start, 1e-3)
        s = (t - self.t_start) / duration
        h, dh, ddh = min_jerk(s)
        delta = self.target - self.start
        pos = self.start + delta * h
        vel = delta * dh / duration
        acc = delta * ddh / duration**2
        # Vertical bump 16 s²(1-s)² peaks at the clearance at mid-swing, with zero slope at both ends.
        sc = min(max(s, 0.0), 1.0)
        bump = 16 * sc**2 * (1 - sc) ** 2
        dbump = 32 * sc * (1 - sc) * (1 - 2 * sc)
        ddbump = 32 * (1 - 6 * sc + 6 * sc**2)
        pos = pos + np.array([0.0, 0.0, self.clearance * bump])
        vel = vel + np.array([0.0, 0.0, self.clearance * dbump / duration])
        acc = acc + np.array([0.0, 0.0, self.clearance * ddbump / duration**2]) * (0.0 < s < 1.0)
        if s > 1.0:
            late = t - self.t_end
            pos = self.target + np.array([0.0, 0.0, -self.descent_speed * late])
            vel = np.array([0.0, 0.0, -self.descent_speed])
            acc = np.zeros(3)
        return pos, vel, acc
