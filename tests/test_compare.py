"""Simulator comparison: cross-backend conformance of the closed loop, the open-loop torque
replay, the report, and the difference arithmetic on logs built by hand.

Cross-backend tolerances (3 s of ``fixed-speed``, the reference stack, MuJoCo against
PyBullet; contact flags at the 2 ms control tick, so every timing is a multiple of 2 ms).
Measured on this machine when the test was written, then a margin for the controller tuning
still under way and for the tick quantisation:

=================================  ==============================  ==========
quantity                           measured: 3 s runs / 10 s runs  tolerance
=================================  ==============================  ==========
touchdown instants, max |diff|     4-8 ms / 4-12 ms                20 ms
lift-off instants, max |diff|      4-8 ms / 4-12 ms                20 ms
stance durations, max |diff|       2 ms / 2 ms                     10 ms
mean forward speed, t >= 1 s       0.001-0.002 m/s / <= 0.0015 m/s 0.02 m/s
=================================  ==============================  ==========

(Two or three versions of the controller while it was being tuned; the 10 s differences
grow slowly with time, the reason the test runs 3 s; timings after dropping the
scuffs, see :mod:`flatslip.core.analysis.compare`, without which MuJoCo's one-tick re-touch after the
first lift-off made that lift-off differ by 16 ms.)

The two simulators also agree on the number of stances and their feet. Open loop: replayed
on the recording backend the torques reproduce the run exactly (both backends are
deterministic); on the other backend the flight before the first touchdown (0.1 s) agrees to
1e-9 m (the same rigid-body dynamics, integrated the same way: measured 1e-17 m), the base
error passes 1 cm 0.42-0.50 s after the start and the replayed robot falls after 0.56-0.86 s
(measured): the closed loop, not the simulators' agreement, keeps the robot running on both.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from flatslip.core.analysis import compare as C
from flatslip.core.cli import main as cli_main
from flatslip.core.errors import InvalidInputError
from flatslip.core.registry import Registry
from flatslip.core.runtime.scenarios import load_scenario

TOUCHDOWN_TOL = 0.020
LIFTOFF_TOL = 0.020
DURATION_TOL = 0.010
SPEED_TOL = 0.02
BACKENDS = ["mujoco", "pybullet"]
try:
    import pydrake  # noqa: F401

    HAVE_DRAKE = True
except ImportError:  # the optional third engine: pip install 'flatslip[drake]'
    HAVE_DRAKE = False


def registry() -> Registry:
    reg = Registry()
    modules = ["flatslip.backends.mujoco_backend", "flatslip.backends.pybullet_backend"]
    if HAVE_DRAKE:
        modules.append("flatslip.backends.drake_backend")
    for name in modules:
        if name.rsplit(".", 1)[1].split("_")[0] not in reg.names("backend"):
            reg.register_plugin(name)
    return reg


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    scenario = load_scenario("fixed-speed").with_overrides(duration=3.0)
    out = tmp_path_factory.mktemp("compare")
    comp = C.compare_backends(scenario, BACKENDS, out=out, registry=registry())
    return comp, C.write_report(comp, out)


def test_both_backends_run_the_scenario(comparison):
    comp, _ = comparison
    for b in BACKENDS:
        run = comp.runs[b]
        assert run.status == 0 and not run.metrics["fell"], f"{b} fell: {run.metrics.get('fall_reason')}"
        assert run.metrics["n_stances"] >= 8


def test_contact_timing_agrees_across_backends(comparison):
    comp, _ = comparison
    d = comp.differences[("mujoco", "pybullet")]
    s = d.summary()
    assert d.first_mismatch is None, f"the feet differ from stance {d.first_mismatch} on"
    assert abs(d.n_stances_a - d.n_stances_b) <= 1 and s["n_pairs"] >= 8
    assert s["touchdown_max_abs_s"] <= TOUCHDOWN_TOL, s
    assert s["liftoff_max_abs_s"] <= LIFTOFF_TOL, s
    assert s["stance_duration_max_abs_s"] <= DURATION_TOL, s


def test_mean_forward_speed_agrees_across_backends(comparison):
    comp, _ = comparison
    d = comp.differences[("mujoco", "pybullet")]
    assert abs(d.mean_speed_b - d.mean_speed_a) <= SPEED_TOL
    # Independent of compare.py: the mean speed from the CoM displacement over the window.
    for b, v in (("mujoco", d.mean_speed_a), ("pybullet", d.mean_speed_b)):
        log = comp.runs[b].log
        sel = log["t"] >= 1.0
        x, t = log["com_pos"][sel, 0], log["t"][sel]
        assert v == pytest.approx((x[-1] - x[0]) / (t[-1] - t[0]), abs=0.01)


def test_open_loop_replay_reproduces_the_run_on_its_own_backend(comparison):
    comp, _ = comparison
    for r in comp.replays:
        if r.source != r.target:
            continue
        err = r.errors["series"]
        assert r.fell_at is None and len(err["t"]) == len(comp.runs[r.source].log["t"])
        assert max(err[k].max() for k in ("base_pos", "base_angle", "com_pos", "com_vel")) < 1e-9, r.source


def test_open_loop_replay_across_backends(comparison):
    comp, _ = comparison
    cross = [r for r in comp.replays if r.source != r.target]
    assert {(r.source, r.target) for r in cross} == {("mujoco", "pybullet"), ("pybullet", "mujoco")}
    for r in cross:
        log = comp.runs[r.source].log
        err = r.errors["series"]
        first_touchdown = log["t"][np.argmax(log["contact"].any(axis=1))] - log["t"][0]
        flight = err["t"] < first_touchdown - 0.01
        assert flight.sum() > 10
        assert err["base_pos"][flight].max() < 1e-9 and err["com_vel"][flight].max() < 1e-8
        # Without feedback the two simulators part after contact: the report's numbers say when.
        after = r.errors["base_pos_exceeds_m_after_s"]["0.01"]
        assert after is not None and after > first_touchdown
        assert r.errors["errors_at_s"]["0.05"]["base_pos"] < 1e-9


def test_report_files(comparison):
    comp, paths = comparison
    for key in ("report", "json", "traces", "contact_timing", "open_loop", "open_loop_npz"):
        assert paths[key].exists() and paths[key].stat().st_size > 0, key
    data = json.loads(paths["json"].read_text())
    assert set(data["metrics"]) == set(BACKENDS)
    assert data["differences"]["mujoco vs pybullet"]["n_pairs"] >= 8
    assert len(data["open_loop"]) == 4 and all("series" not in e for e in data["open_loop"])
    md = paths["report"].read_text()
    assert "| metric | mujoco | pybullet |" in md and "Open-loop sim-to-sim" in md
    for b in BACKENDS:
        assert (paths["report"].parent / b / "log.npz").exists()
    with np.load(paths["open_loop_npz"]) as npz:
        assert "mujoco_to_pybullet__base_pos" in npz.files


# -- the arithmetic, on hand-made logs ------------------------------------------------------

def hand_log(stance_times, rate=500.0, duration=2.0, vx=0.5):
    """A log whose contacts are the given (foot, start, end) intervals, s."""
    t = np.arange(0.0, duration, 1.0 / rate)
    contact = np.zeros((len(t), 2), bool)
    for foot, a, b in stance_times:
        contact[(t >= a - 1e-9) & (t <= b + 1e-9), foot] = True
    com_vel = np.zeros((len(t), 3))
    com_vel[:, 0] = vx
    com_pos = np.zeros((len(t), 3))
    com_pos[:, 0] = vx * t
    com_pos[:, 2] = 0.4
    return {"t": t, "contact": contact, "com_pos": com_pos, "com_vel": com_vel, "cmd_vx": np.full(len(t), vx)}


def test_differences_of_known_shifts():
    a = hand_log([(0, 0.1, 0.3), (1, 0.5, 0.7), (0, 0.9, 1.1)], vx=0.5)
    b = hand_log([(0, 0.104, 0.3), (1, 0.5, 0.71), (0, 0.89, 1.1)], vx=0.53)
    d = C.timing_differences(a, b)
    assert [p.foot for p in d.pairs] == [0, 1, 0] and d.first_mismatch is None
    np.testing.assert_allclose([p.touchdown_diff for p in d.pairs], [0.004, 0.0, -0.01], atol=1e-9)
    np.testing.assert_allclose([p.liftoff_diff for p in d.pairs], [0.0, 0.01, 0.0], atol=1e-9)
    np.testing.assert_allclose([p.duration_diff for p in d.pairs], [-0.004, 0.01, 0.01], atol=1e-9)
    assert d.summary()["mean_speed_diff_mps"] == pytest.approx(0.03)


def test_a_stance_cut_by_the_end_of_the_run_has_no_liftoff():
    a = hand_log([(0, 0.1, 0.3), (1, 0.5, 2.0)], duration=1.0)
    b = hand_log([(0, 0.1, 0.31), (1, 0.52, 2.0)], duration=1.0)
    d = C.timing_differences(a, b)
    assert [p.truncated for p in d.pairs] == [False, True]
    s = d.summary()
    assert s["touchdown_max_abs_s"] == pytest.approx(0.02)
    assert s["liftoff_max_abs_s"] == pytest.approx(0.01) and s["stance_duration_max_abs_s"] == pytest.approx(0.01)


def test_scuffs_are_dropped_and_foot_mismatch_stops_pairing():
    # A one-tick touch 14 ms after the first lift-off, as MuJoCo's soft floor gives.
    a = hand_log([(0, 0.1, 0.3), (0, 0.314, 0.314), (1, 0.5, 0.7), (0, 0.9, 1.1)])
    b = hand_log([(0, 0.1, 0.3), (0, 0.5, 0.7), (1, 0.9, 1.1)])
    d = C.timing_differences(a, b)
    assert d.scuffs_a == 1 and d.scuffs_b == 0
    assert d.pairs[0].liftoff_diff == pytest.approx(0.0)
    assert d.first_mismatch == 1 and len(d.pairs) == 1
    kept, n = C.drop_scuffs(a, min_contact=0.0)
    assert n == 0 and kept["contact"].sum() == a["contact"].sum()


def test_divergence_of_known_offsets():
    n = 50
    t = np.arange(n) * 0.002
    ref = {"t": t, "base_pos": np.zeros((n, 3)), "base_quat": np.tile([1.0, 0, 0, 0], (n, 1)),
           "com_pos": np.zeros((n, 3)), "com_vel": np.zeros((n, 3)), "q": np.zeros((n, 6))}
    half = 0.1  # rad: a rotation of 0.2 rad about z
    rep = {**ref, "base_pos": np.tile([0.03, 0.04, 0.0], (n, 1)),
           "base_quat": np.tile([np.cos(half), 0, 0, np.sin(half)], (n, 1))}
    err = C.divergence(ref, rep)
    np.testing.assert_allclose(err["base_pos"], 0.05)
    np.testing.assert_allclose(err["base_angle"], 0.2)
    assert np.all(err["com_pos"] == 0)
    with pytest.raises(InvalidInputError, match="sample times"):
        C.divergence(ref, {**rep, "t": t + 0.001})


def test_bad_backends_are_named(tmp_path, capsys):
    scenario = load_scenario("fixed-speed").with_overrides(duration=0.2)
    with pytest.raises(InvalidInputError, match="available"):
        C.compare_backends(scenario, ["mujoco", "no_such_sim"], registry=registry())
    assert cli_main(["compare", "--backends", "mujoco", "--out", str(tmp_path / "x")]) == 2
    assert "at least two" in capsys.readouterr().err


def test_cli_compare_writes_the_report(tmp_path, capsys):
    out = tmp_path / "cmp"
    status = cli_main(["compare", "--backends", "mujoco,pybullet", "--scenario", "fixed-speed", "--duration", "0.6",
                       "--out", str(out), "--quiet"])
    assert status == 0
    text = capsys.readouterr().out
    assert "open loop mujoco -> pybullet" in text
    assert (out / "report.md").exists() and (out / "open_loop_divergence.png").exists()


@pytest.mark.skipif(not HAVE_DRAKE, reason="needs the drake extra (pip install 'flatslip[drake]')")
def test_compare_three_backends_writes_every_pair(tmp_path):
    """``flatslip compare --backends mujoco,pybullet,drake``: one report with the three runs side by
    side, the timing differences of the three pairs and the six cross-backend open-loop replays
    plus each engine's baseline (0.6 s: the report's machinery, not the gait; the gaits are
    compared over 3 s above and in the README)."""
    backends = ["mujoco", "pybullet", "drake"]
    scenario = load_scenario("fixed-speed").with_overrides(duration=0.6)
    comp = C.compare_backends(scenario, backends, out=tmp_path, registry=registry())
    paths = C.write_report(comp, tmp_path)
    assert all(comp.runs[b].status == 0 for b in backends)
    assert set(comp.differences) == {("mujoco", "pybullet"), ("mujoco", "drake"), ("pybullet", "drake")}
    pairs = {(r.source, r.target) for r in comp.replays}
    assert pairs == {(a, b) for a in backends for b in backends}
    for r in comp.replays:
        err = r.errors["series"]
        if r.source == r.target:  # every engine is deterministic: the baseline is the run
            assert max(err[k].max() for k in ("base_pos", "base_angle", "com_pos", "com_vel")) < 1e-9, r.source
            continue
        log = comp.runs[r.source].log
        first_touchdown = log["t"][np.argmax(log["contact"].any(axis=1))] - log["t"][0]
        flight = err["t"] < first_touchdown - 0.01
        # The same rigid-body dynamics before any contact (measured with Drake: 2e-14 m and
        # 2e-12 m/s; between MuJoCo and PyBullet 1e-17 m).
        assert flight.sum() > 10, (r.source, r.target)
        assert err["base_pos"][flight].max() < 1e-9 and err["com_vel"][flight].max() < 1e-8, (r.source, r.target)
    md = paths["report"].read_text()
    assert "| metric | mujoco | pybullet | drake |" in md
    for a, b in comp.differences:
        assert f"## Differences: {b} minus {a}" in md
    for a in backends:
        for b in backends:
            assert f"| {a} → {b} |" in md
    with np.load(paths["open_loop_npz"]) as npz:
        assert {"mujoco_to_drake__base_pos", "drake_to_pybullet__base_pos"} <= set(npz.files)
    assert paths["open_loop"].stat().st_size > 0
