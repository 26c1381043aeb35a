"""Tests of the sensor noise model (flatslip.core.runtime.sensors).

The statistics are checked on many samples against the configuration: the mean of a
reading minus the truth is the drawn bias, its standard deviation the noise density over
√Δt (or the per-reading σ), with tolerances of a few standard errors of the estimate.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.sensors import SensorModel, SensorNoise
from flatslip.core.types import Measurement

TRUE_GYRO = np.array([0.3, -0.2, 0.1])
TRUE_ACCEL = np.array([0.5, -0.4, 9.81])
TRUE_Q = np.array([0.01, -0.723, 1.427, -0.02, -0.7, 1.4])
TRUE_QD = np.array([1.0, -2.0, 3.0, -0.5, 0.25, 0.0])


def reading(t: float, **kw) -> Measurement:
    fields = {"t": t, "true_state": None, "contact": None, "imu_delta_velocity": np.array([0.1, 0.2, 0.3]),
              "imu_interval": 1e-3, "imu_gyro": TRUE_GYRO, "imu_accel": TRUE_ACCEL, "joint_pos": TRUE_Q,
              "joint_vel": TRUE_QD, "expected_contact": np.array([True, False])}
    fields.update(kw)
    return Measurement(**fields)


def stream(model: SensorModel, n: int, dt: float = 1e-3, t0: float = 0.0) -> dict[str, np.ndarray]:
    out = {k: [] for k in ("imu_gyro", "imu_accel", "joint_pos", "joint_vel")}
    for k in range(n):
        m = model.apply(reading(t0 + k * dt))
        for key, values in out.items():
            values.append(getattr(m, key))
    return {k: np.array(v) for k, v in out.items()}


def test_same_seed_same_stream_and_reset_replays_it():
    a = stream(SensorModel(SensorNoise.default(), seed=7), 50)
    model = SensorModel(SensorNoise.default(), seed=7)
    b = stream(model, 50)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    model.reset()
    c = stream(model, 50)
    for key in a:
        np.testing.assert_array_equal(a[key], c[key])


def test_different_seeds_differ():
    a = SensorModel(SensorNoise.default(), seed=1)
    b = SensorModel(SensorNoise.default(), seed=2)
    assert not np.allclose(a.gyro_bias, b.gyro_bias)
    sa, sb = stream(a, 20), stream(b, 20)
    for key in ("imu_gyro", "imu_accel", "joint_vel"):
        assert not np.allclose(sa[key], sb[key]), key
    b.reset(seed=1)
    np.testing.assert_array_equal(b.gyro_bias, SensorModel(SensorNoise.default(), seed=1).gyro_bias)


def test_off_is_the_identity_and_other_fields_pass_through():
    m = reading(0.25)
    model = SensorModel(SensorNoise.off(), seed=3)
    for k in range(3):
        out = model.apply(dataclasses.replace(m, t=0.25 + k * 1e-3))
        for key in ("imu_gyro", "imu_accel", "joint_pos", "joint_vel", "imu_delta_velocity", "expected_contact"):
            np.testing.assert_array_equal(getattr(out, key), getattr(m, key), err_msg=key)
    assert SensorNoise.off().is_off and not SensorNoise.default().is_off
    # With noise on, only the four sensor fields change; the input object is untouched.
    noisy = SensorModel(SensorNoise.default(), seed=3).apply(m)
    assert noisy is not m
    assert noisy.imu_delta_velocity is m.imu_delta_velocity and noisy.imu_interval == m.imu_interval
    assert noisy.expected_contact is m.expected_contact and noisy.t == m.t
    np.testing.assert_array_equal(m.imu_gyro, TRUE_GYRO)
    assert not np.array_equal(noisy.imu_gyro, TRUE_GYRO)


def test_missing_sensor_fields_stay_none():
    m = reading(0.0, imu_gyro=None, imu_accel=None, joint_pos=None, joint_vel=None)
    out = SensorModel(SensorNoise.default()).apply(m)
    assert out.imu_gyro is None and out.imu_accel is None and out.joint_pos is None and out.joint_vel is None


@pytest.mark.parametrize("dt", [1e-3, 4e-3])
def test_imu_noise_statistics_match_the_configuration(dt):
    noise = SensorNoise.default()
    model = SensorModel(noise, seed=11, dt=dt)
    n = 20000
    s = stream(model, n, dt=dt)
    for key, truth, bias, density in (
        ("imu_gyro", TRUE_GYRO, model.gyro_bias, noise.gyro_noise_density),
        ("imu_accel", TRUE_ACCEL, model.accel_bias, noise.accel_noise_density),
    ):
        err = s[key] - truth
        sigma = density / math.sqrt(dt)
        # Mean within 4 standard errors of the drawn bias; std within 3 % (its standard error is 0.5 %).
        np.testing.assert_allclose(err.mean(axis=0), bias, atol=4 * sigma / math.sqrt(n), err_msg=key)
        np.testing.assert_allclose(err.std(axis=0), sigma, rtol=0.03, err_msg=key)
        # The bias is not negligible against the checks above: they would see a missing bias.
        assert np.abs(bias).max() > 10 * sigma / math.sqrt(n)


def test_bias_is_drawn_with_the_configured_sigma():
    noise = SensorNoise.default()
    biases = np.array([SensorModel(noise, seed=s).gyro_bias for s in range(1500)])
    accel = np.array([SensorModel(noise, seed=s).accel_bias for s in range(1500)])
    np.testing.assert_allclose(biases.std(axis=0), noise.gyro_bias_sigma, rtol=0.08)
    np.testing.assert_allclose(accel.std(axis=0), noise.accel_bias_sigma, rtol=0.08)
    np.testing.assert_allclose(biases.mean(axis=0), 0.0, atol=4 * noise.gyro_bias_sigma / math.sqrt(1500))


def test_joint_velocity_and_encoder_noise_statistics():
    noise = dataclasses.replace(SensorNoise.default(), encoder_counts_per_rev=0)
    s = stream(SensorModel(noise, seed=5), 20000)
    np.testing.assert_allclose((s["joint_vel"] - TRUE_QD).std(axis=0), noise.joint_vel_noise, rtol=0.03)
    np.testing.assert_allclose((s["joint_vel"] - TRUE_QD).mean(axis=0), 0.0, atol=4 * noise.joint_vel_noise / math.sqrt(20000))
    np.testing.assert_allclose((s["joint_pos"] - TRUE_Q).std(axis=0), noise.encoder_noise, rtol=0.03)


def test_encoder_quantization_step():
    noise = SensorNoise(encoder_counts_per_rev=4096)
    step = 2 * math.pi / 4096
    assert noise.encoder_step == pytest.approx(step)
    model = SensorModel(noise)
    qs = np.linspace(-2.0, 2.0, 6 * 500).reshape(500, 6)
    out = np.array([model.apply(reading(k * 1e-3, joint_pos=q)).joint_pos for k, q in enumerate(qs)])
    counts = out / step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)  # multiples of the step
    assert np.abs(out - qs).max() <= step / 2 + 1e-12  # rounding to the nearest count
    assert np.abs(out - qs).max() > 0.4 * step  # and it does quantize
    assert len(np.unique(np.round(counts))) > 1000
    # The default encoder: 14 bits.
    assert SensorNoise.default().encoder_step == pytest.approx(2 * math.pi / 16384)


def test_noise_is_sampled_over_the_time_between_measurements():
    """An irregular stream: σ follows each interval, the first reading uses the model's dt."""
    noise = SensorNoise(gyro_noise_density=1e-3)
    n = 4000
    times = np.cumsum(np.tile([1e-3, 9e-3], n // 2))
    model = SensorModel(noise, seed=2, dt=0.25)
    first = model.apply(reading(0.0)).imu_gyro - TRUE_GYRO
    errs = np.array([model.apply(reading(t)).imu_gyro - TRUE_GYRO for t in times])
    np.testing.assert_allclose(errs[0::2].std(), 1e-3 / math.sqrt(1e-3), rtol=0.05)
    np.testing.assert_allclose(errs[1::2].std(), 1e-3 / math.sqrt(9e-3), rtol=0.05)
    assert np.abs(first).max() < 5 * 1e-3 / math.sqrt(0.25)
    # A time that goes back (a backend reset) falls back to dt instead of a negative interval.
    back = model.apply(reading(0.0)).imu_gyro
    assert np.all(np.isfinite(back))


def test_scaled_scales_every_sample_for_the_same_seed():
    base, k = SensorNoise.default(), 2.5
    a = stream(SensorModel(base, seed=9), 30)
    b = stream(SensorModel(base.scaled(k), seed=9), 30)
    np.testing.assert_allclose(b["imu_gyro"] - TRUE_GYRO, k * (a["imu_gyro"] - TRUE_GYRO), rtol=1e-9)
    np.testing.assert_allclose(b["imu_accel"] - TRUE_ACCEL, k * (a["imu_accel"] - TRUE_ACCEL), rtol=1e-9)
    np.testing.assert_allclose(b["joint_vel"] - TRUE_QD, k * (a["joint_vel"] - TRUE_QD), rtol=1e-9)
    assert base.scaled(2.0).encoder_counts_per_rev == 8192
    assert base.scaled(0.0).is_off
    assert base.scaled(1.0) == base
    with pytest.raises(InvalidInputError, match="k"):
        base.scaled(-1.0)


def test_default_values_are_the_documented_datasheet_figures():
    d = SensorNoise.default()
    assert d.gyro_noise_density == pytest.approx(0.014 * math.pi / 180)  # BMI088: 0.014 °/s/√Hz
    assert d.accel_noise_density == pytest.approx(175e-6 * 9.80665)  # BMI088: 175 µg/√Hz
    assert d.gyro_bias_sigma == pytest.approx(0.075 * math.pi / 180)
    assert d.accel_bias_sigma == pytest.approx(1e-3 * 9.80665)
    assert d.encoder_counts_per_rev == 2**14


def test_from_dict_presets_fields_and_scale():
    assert SensorNoise.from_dict({}) == SensorNoise.default()
    assert SensorNoise.from_dict({"preset": "off"}) == SensorNoise.off()
    n = SensorNoise.from_dict({"preset": "off", "gyro_noise_density": 1e-3, "encoder_counts_per_rev": 1024})
    assert n == SensorNoise(gyro_noise_density=1e-3, encoder_counts_per_rev=1024)
    assert SensorNoise.from_dict({"scale": 0.5}) == SensorNoise.default().scaled(0.5)
    assert SensorNoise.from_dict(SensorNoise.default().to_dict()) == SensorNoise.default()


@pytest.mark.parametrize(
    ("config", "pattern"),
    [
        ({"gyro_noise_densty": 1e-3}, r"unknown field.*gyro_noise_densty.*valid fields.*gyro_noise_density"),
        ({"gyro_noise_density": -1e-3}, r"gyro_noise_density must be a finite number >= 0"),
        ({"accel_bias_sigma": "0.01"}, r"accel_bias_sigma must be a number >= 0.*str"),
        ({"joint_vel_noise": float("nan")}, r"joint_vel_noise must be a finite number"),
        ({"encoder_noise": True}, r"encoder_noise must be a number"),
        ({"encoder_counts_per_rev": 4096.5}, r"encoder_counts_per_rev must be an integer >= 0"),
        ({"encoder_counts_per_rev": -1}, r"encoder_counts_per_rev must be an integer >= 0"),
        ({"preset": "noisy"}, r"preset must be one of \['default', 'off'\]"),
        ({"scale": -2}, r"scale must be a finite number >= 0"),
    ],
)
def test_bad_config_errors_name_the_field(config, pattern):
    with pytest.raises(InvalidInputError, match=pattern):
        SensorNoise.from_dict(config)


def test_bad_constructor_arguments():
    with pytest.raises(InvalidInputError, match="gyro_bias_sigma"):
        SensorNoise(gyro_bias_sigma=-1.0)
    with pytest.raises(InvalidInputError, match="noise must be a SensorNoise"):
        SensorModel({"gyro_noise_density": 1.0})
    with pytest.raises(InvalidInputError, match="seed"):
        SensorModel(SensorNoise.off(), seed=-3)
    with pytest.raises(InvalidInputError, match="dt"):
        SensorModel(SensorNoise.off(), dt=0.0)
    with pytest.raises(InvalidInputError, match="mapping"):
        SensorNoise.from_dict([("gyro_noise_density", 1.0)])
    with pytest.raises(InvalidInputError, match=r"imu_gyro must have shape \(3,\)"):
        SensorModel(SensorNoise.default()).apply(reading(0.0, imu_gyro=np.zeros(4)))
    with pytest.raises(InvalidInputError, match="expected a Measurement"):
        SensorModel(SensorNoise.default()).apply({"t": 0.0})


def test_from_toml(tmp_path):
    good = tmp_path / "noise.toml"
    good.write_text('[sensor_noise]\npreset = "off"\naccel_noise_density = 2e-3\n')
    assert SensorNoise.from_toml(good) == SensorNoise(accel_noise_density=2e-3)
    top = tmp_path / "top.toml"
    top.write_text("gyro_bias_sigma = 0.0\n")
    assert SensorNoise.from_toml(top) == dataclasses.replace(SensorNoise.default(), gyro_bias_sigma=0.0)
    bad = tmp_path / "bad.toml"
    bad.write_text('[sensor_noise]\nencoder_counts_per_rev = "14 bit"\n')
    with pytest.raises(InvalidInputError, match=r"bad.toml.*encoder_counts_per_rev must be an integer"):
        SensorNoise.from_toml(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("[sensor_noise\n")
    with pytest.raises(InvalidInputError, match="cannot read"):
        SensorNoise.from_toml(broken)
    with pytest.raises(InvalidInputError, match="cannot read"):
        SensorNoise.from_toml(tmp_path / "missing.toml")
