"""Sensor noise, bias and quantization on top of a backend's ideal readings.

A backend's :meth:`~flatslip.core.interfaces.Backend.measure` gives the readings an ideal
robot of this kind has (IMU gyroscope and accelerometer on the base, joint encoders and joint
velocities). :class:`SensorModel` turns them into what real sensors would report:

* gyroscope and accelerometer: a constant bias per axis (drawn once per run from
  N(0, σ_bias²) with the seed, the residual after a standstill calibration) plus white noise
  of density N, sampled as σ = N / √Δt with Δt the time since the previous measurement (the
  discrete-time equivalent of a continuous white noise of density N averaged over Δt, the
  convention of Kalibr and of most IMU-aided estimators);
* joint encoders: white noise of σ_q (rad) then quantization to the encoder's counts per
  revolution (round to the nearest count, as an absolute encoder reports it);
* joint velocities: white noise of σ_qd (rad/s) per reading.

Only ``imu_gyro``, ``imu_accel``, ``joint_pos`` and ``joint_vel`` change; every other field of
the :class:`~flatslip.core.types.Measurement` (ground truth, contact reading, the IMU's delta
velocity, times) is passed through unchanged. A field the backend left as None stays None.

The random stream is drawn in a fixed order (biases at :meth:`SensorModel.reset`, then per
measurement 3 gyro, 3 accelerometer, 6 encoder and 6 velocity standard normals, whatever the
configuration; ideal sensors owe theirs and draw them before the next noisy measurement's),
so one seed gives the same underlying draws for every noise level:
``SensorNoise.scaled(k)`` with the same seed scales each noise sample by exactly k.

Example::

    model = SensorModel(SensorNoise.default(), seed=3)
    noisy = model.apply(backend.measure())
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flatslip.core.errors import InvalidInputError
from flatslip.core.types import Measurement, replaced

_DEG = math.pi / 180.0
_G0 = 9.80665  # m/s² per g, the datasheets' unit

#: Fields of :class:`SensorNoise` that are non-negative floats (everything but the counts).
_FLOAT_FIELDS = (
    "gyro_noise_density",
    "gyro_bias_sigma",
    "accel_noise_density",
    "accel_bias_sigma",
    "encoder_noise",
    "joint_vel_noise",
)


@dataclass(frozen=True)
class SensorNoise:
    """Noise, bias and resolution of the robot's sensors (SI units).

    Attributes:
        gyro_noise_density: Gyroscope white-noise (angle random walk) density, rad/s/√Hz.
        gyro_bias_sigma: Standard deviation of the gyroscope's constant bias, rad/s, per
            axis; the bias is drawn once per run (per :meth:`SensorModel.reset`).
        accel_noise_density: Accelerometer white-noise (velocity random walk) density,
            m/s²/√Hz.
        accel_bias_sigma: Standard deviation of the accelerometer's constant bias, m/s², per
            axis, drawn once per run.
        encoder_counts_per_rev: Joint encoder resolution in counts per revolution; positions
            are quantized to steps of 2π / counts rad. 0 means no quantization.
        encoder_noise: Standard deviation of the encoder's white noise before quantization, rad.
        joint_vel_noise: Standard deviation of the white noise on each joint-velocity reading,
            rad/s (per reading, not a density: the velocity comes from the drive's filtered
            differentiation of its encoder, whose noise does not scale with the read rate).

    Build with :meth:`default`, :meth:`off`, :meth:`from_dict` or :meth:`from_toml`.
    """

    gyro_noise_density: float = 0.0
    gyro_bias_sigma: float = 0.0
    accel_noise_density: float = 0.0
    accel_bias_sigma: float = 0.0
    encoder_counts_per_rev: int = 0
    encoder_noise: float = 0.0
    joint_vel_noise: float = 0.0

    def __post_init__(self) -> None:
        for name in _FLOAT_FIELDS:
            object.__setattr__(self, name, _check_float(name, getattr(self, name)))
        object.__setattr__(self, "encoder_counts_per_rev",
                           _check_counts("encoder_counts_per_rev", self.encoder_counts_per_rev))

    # -- presets ---------------------------------------------------------------------------
    @classmethod
    def default(cls) -> SensorNoise:
        """A Bosch BMI088 IMU and 14-bit magnetic joint encoders (AS5048A class).

        IMU, Bosch BMI088 data sheet (BST-BMI088-DS001):

        * gyroscope noise density 0.014 °/s/√Hz (typical) = 2.44e-4 rad/s/√Hz;
        * gyroscope bias: the zero-rate offset is ±1 °/s out of the box, but a robot
          calibrates it standing still before it runs; what remains is the drift with
          temperature, 0.015 °/s/K (typical TCO). We assume 5 K of warming since the
          calibration: σ = 0.075 °/s = 1.31e-3 rad/s per axis;
        * accelerometer noise density 175 µg/√Hz (typical, ±3 g range) = 1.72e-3 m/s²/√Hz;
        * accelerometer bias: ±20 mg zero-g offset before calibration; after a standstill
          calibration the residual is the temperature drift, 0.2 mg/K typical, over the same
          5 K: σ = 1 mg = 9.8e-3 m/s² per axis.

        Joint encoders, a 14-bit absolute magnetic encoder (ams AS5048A): 16384 counts/rev
        (0.022°, 3.8e-4 rad per count) and a transition noise of 0.03° rms = 5.2e-4 rad (the
        figure ams gives for its AS504x family's absolute output in slow mode).

        Joint velocity: the drive differentiates its encoder over a 10 ms window (a common
        choice for a 1 kHz servo loop); two independent readings of σ 5.2e-4 rad 10 ms apart
        give σ = √2 · 5.2e-4 / 0.01 = 0.074 rad/s, taken as white per reading.
        """
        return cls(
            gyro_noise_density=0.014 * _DEG,
            gyro_bias_sigma=0.015 * 5.0 * _DEG,
            accel_noise_density=175e-6 * _G0,
            accel_bias_sigma=0.2e-3 * 5.0 * _G0,
            encoder_counts_per_rev=2**14,
            encoder_noise=0.03 * _DEG,
            joint_vel_noise=math.sqrt(2.0) * 0.03 * _DEG / 0.01,
        )

    @classmethod
    def off(cls) -> SensorNoise:
        """Ideal sensors: no noise, no bias, no quantization (:meth:`SensorModel.apply` is the identity)."""
        return cls()

    @property
    def is_off(self) -> bool:
        """True when every noise, bias and quantization is zero."""
        return self.encoder_counts_per_rev == 0 and all(getattr(self, n) == 0.0 for n in _FLOAT_FIELDS)

    @property
    def encoder_step(self) -> float:
        """Encoder quantization step in rad (0 when positions are not quantized)."""
        return 0.0 if self.encoder_counts_per_rev == 0 else 2.0 * math.pi / self.encoder_counts_per_rev

    def scaled(self, k: float) -> SensorNoise:
        """Every noise and bias σ times ``k`` and the encoder step times ``k``.

        The encoder's counts per revolution become ``round(counts / k)`` (at least 1), so the
        step scales by ``k`` up to that rounding; ``k = 0`` gives :meth:`off`.

        Raises:
            InvalidInputError: When ``k`` is negative or not finite.
        """
        k = _check_float("scaled: k", k)
        counts = 0 if k == 0.0 or self.encoder_counts_per_rev == 0 else max(1, round(self.encoder_counts_per_rev / k))
        return dataclasses.replace(self, encoder_counts_per_rev=counts,
                                   **{n: getattr(self, n) * k for n in _FLOAT_FIELDS})

    # -- configuration files ---------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SensorNoise:
        """Build from a mapping of field names (as in :class:`SensorNoise`) to values.

        An optional ``preset`` key (``"default"`` or ``"off"``, default ``"default"``) gives the
        values of the fields not listed, and an optional ``scale`` (float >= 0) is applied last
        with :meth:`scaled`. Example (TOML)::

            [sensor_noise]
            preset = "default"
            gyro_bias_sigma = 0.0     # a perfectly calibrated gyroscope
            scale = 2.0

        Raises:
            InvalidInputError: Naming the field, what it got and what it accepts, for unknown
                keys, wrong types and negative or non-finite values.
        """
        if not isinstance(d, Mapping):
            raise InvalidInputError(f"SensorNoise.from_dict: expected a mapping of field names to values, "
                                    f"got {type(d).__name__}")
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(fields) - {"preset", "scale"})
        if unknown:
            raise InvalidInputError(f"SensorNoise: unknown field(s) {unknown}; valid fields: "
                                    f"{fields + ['preset', 'scale']}")
        presets = {"default": cls.default, "off": cls.off}
        preset = d.get("preset", "default")
        if preset not in presets:
            raise InvalidInputError(f"SensorNoise: preset must be one of {sorted(presets)}, got {preset!r}")
        base = presets[preset]()
        values = {}
        for name in fields:
            if name in d:
                check = _check_counts if name == "encoder_counts_per_rev" else _check_float
                values[name] = check(name, d[name])
        noise = dataclasses.replace(base, **values)
        if "scale" in d:
            noise = noise.scaled(_check_float("scale", d["scale"]))
        return noise

    @classmethod
    def from_toml(cls, path: str | Path, table: str = "sensor_noise") -> SensorNoise:
        """Read a TOML file: its ``[sensor_noise]`` table if it has one, else its top level.

        Raises:
            InvalidInputError: When the file cannot be read or parsed, or a value is invalid
                (see :meth:`from_dict`).
        """
        try:
            import tomllib
        except ModuleNotFoundError:  # pragma: no cover - Python 3.10
            import tomli as tomllib
        try:
            with open(path, "rb") as fh:
                doc = tomllib.load(fh)
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise InvalidInputError(f"SensorNoise.from_toml: cannot read {path}: {exc}") from exc
        section = doc.get(table, doc)
        try:
            return cls.from_dict(section)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{path}: {exc}") from exc

    def to_dict(self) -> dict[str, float | int]:
        """The fields as plain numbers (for metrics and logs); ``from_dict`` reads it back."""
        return dataclasses.asdict(self)


def _check_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidInputError(f"SensorNoise: {name} must be a number >= 0 (SI units), got {value!r} "
                                f"({type(value).__name__})")
    value = float(value)
    if not (math.isfinite(value) and value >= 0.0):
        raise InvalidInputError(f"SensorNoise: {name} must be a finite number >= 0, got {value!r}")
    return value


def _check_counts(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InvalidInputError(f"SensorNoise: {name} must be an integer >= 0 (counts per revolution, "
                                f"0 for no quantization), got {value!r}")
    return int(value)


class SensorModel:
    """Applies a :class:`SensorNoise` to a stream of measurements, reproducibly.

    Args:
        noise: The sensors' noise configuration.
        seed: Seed of the random stream (biases and noise); the same seed and the same
            measurement times give the same noisy stream.
        dt: Sampling interval in s assumed for the white IMU noise when the interval is
            unknown: the first measurement after construction or :meth:`reset`, a measurement
            whose time does not advance, or one that goes back in time (a backend reset).
            Otherwise Δt is the difference between consecutive measurement times.

    Attributes:
        gyro_bias: This run's gyroscope bias, rad/s, (3,), base frame.
        accel_bias: This run's accelerometer bias, m/s², (3,), base frame.
    """

    def __init__(self, noise: SensorNoise, seed: int = 0, dt: float = 1e-3):
        if not isinstance(noise, SensorNoise):
            raise InvalidInputError(f"SensorModel: noise must be a SensorNoise, got {type(noise).__name__} "
                                    f"(SensorNoise.default(), .off() or .from_dict())")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0.0):
            raise InvalidInputError(f"SensorModel: dt must be a positive time in s, got {dt!r}")
        self.noise = noise
        self.dt = float(dt)
        self.seed = _check_seed(seed)
        self._derived_for: SensorNoise | None = None  # the noise _is_off/_encoder_step belong to
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start a new run: re-seed (``None`` keeps the current seed), draw new biases and
        forget the previous measurement time."""
        if seed is not None:
            self.seed = _check_seed(seed)
        self._rng = np.random.default_rng(self.seed)
        n = self.noise
        self.gyro_bias = n.gyro_bias_sigma * self._rng.standard_normal(3)
        self.accel_bias = n.accel_bias_sigma * self._rng.standard_normal(3)
        self._t_prev: float | None = None
        self._owed = 0  # normals of ideal measurements not drawn yet (apply)

    def apply(self, measurement: Measurement) -> Measurement:
        """The measurement as the noisy sensors report it (a new object; the input is untouched).

        Raises:
            InvalidInputError: When ``measurement`` is not a Measurement or a sensor field has
                the wrong shape.
        """
        if not isinstance(measurement, Measurement):
            raise InvalidInputError(f"SensorModel.apply: expected a Measurement, got {type(measurement).__name__}")
        t = float(measurement.t)
        dt = self.dt if self._t_prev is None or not t > self._t_prev else t - self._t_prev
        self._t_prev = t
        n, rng = self.noise, self._rng
        if n is not self._derived_for:
            # SensorNoise is frozen: its derived values change only with the object (is_off
            # walks all fields, ~2 µs, and apply runs every control tick).
            self._derived_for, self._is_off, self._encoder_step = n, n.is_off, n.encoder_step
        if self._is_off:
            # The 18 normals of this measurement are owed, not drawn (a quarter of an ideal
            # tick's cost): they are drawn, all at once, before the next noisy measurement's,
            # which sees the stream it would have seen (one call drawing k values consumes the
            # generator exactly as k calls drawing one each).
            self._owed += 18
            return replaced(measurement)
        if self._owed:
            rng.standard_normal(self._owed)
            self._owed = 0
        # Always draw all 18 normals, so the stream does not depend on which fields exist.
        xi = rng.standard_normal(18)
        root_dt = math.sqrt(dt)
        changes: dict[str, np.ndarray] = {}
        if measurement.imu_gyro is not None:
            gyro = _vector(measurement.imu_gyro, 3, "imu_gyro")
            changes["imu_gyro"] = gyro + self.gyro_bias + (n.gyro_noise_density / root_dt) * xi[0:3]
        if measurement.imu_accel is not None:
            accel = _vector(measurement.imu_accel, 3, "imu_accel")
            changes["imu_accel"] = accel + self.accel_bias + (n.accel_noise_density / root_dt) * xi[3:6]
        if measurement.joint_pos is not None:
            q = _vector(measurement.joint_pos, 6, "joint_pos") + n.encoder_noise * xi[6:12]
            step = self._encoder_step
            # np.rint is what np.round(x) (decimals=0) computes, without its dispatch.
            changes["joint_pos"] = q if step == 0.0 else step * np.rint(q / step)
        if measurement.joint_vel is not None:
            changes["joint_vel"] = _vector(measurement.joint_vel, 6, "joint_vel") + n.joint_vel_noise * xi[12:18]
        return replaced(measurement, **changes)


def _vector(value, size: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise InvalidInputError(f"SensorModel.apply: Measurement.{name} must have shape ({size},), got {arr.shape}")
    return arr


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"SensorModel: seed must be an integer >= 0, got {seed!r}")
    return int(seed)
