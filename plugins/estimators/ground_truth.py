"""The ground-truth state estimator: passes the simulator's state through.

It is the default estimator. Contact flags come from the measured foot normal forces
(the maximum since the previous reading, so single-step impacts are not missed).
"""

from __future__ import annotations

import numpy as np

from flatslip.core.errors import InvalidInputError
from flatslip.core.hookspecs import hookimpl
from flatslip.core.interfaces import StateEstimator
from flatslip.core.types import EstimatedState, Measurement, foot_flags, maker

_new_estimate = maker(EstimatedState)


class GroundTruthEstimator(StateEstimator):
    """Ground truth: the simulator's state and contact flags, unchanged."""

    capabilities = frozenset({"deterministic"})
    #: It reads true_state, contact and t only: the runner skips the sensor noise for it.
    reads_sensors = False

    def __init__(self, robot=None, contact_threshold: float = 1.0):
        self.robot = robot
        self.contact_threshold = float(contact_threshold)

    def update(self, measurement: Measurement) -> EstimatedState:
        if not isinstance(measurement, Measurement):
            raise InvalidInputError(
                f"ground_truth: update() needs a flatslip.core.types.Measurement (from Backend.measure()), "
                f"got {type(measurement).__name__}"
            )
        if measurement.true_state is None or measurement.contact is None:
            raise InvalidInputError(
                "ground_truth: the measurement has no true_state/contact (a sensor-only stream); "
                "ground_truth passes the simulator's state through, so it needs Backend.measure()'s "
                "full Measurement; use an estimator that reads the sensors, e.g. kinematic_kf"
            )
        threshold, max_normal = self.contact_threshold, measurement.contact.max_normal_force
        if type(max_normal) is np.ndarray and max_normal.shape == (2,):
            # The comparison on Python floats (the same verdicts, NaN none) and one of the four
            # flag arrays copied (foot_flags): a third of numpy's compare with a scalar (every tick).
            left, right = max_normal.tolist()
            contact = foot_flags(left > threshold, right > threshold)
        else:
            contact = np.asarray(max_normal) > threshold
        # maker(): the constructor's object without its frozen per-field __init__ (every tick).
        return _new_estimate(t=measurement.t, state=measurement.true_state, contact=contact)


@hookimpl
def flatslip_register_components(register):
    register("estimator", "ground_truth", GroundTruthEstimator)
