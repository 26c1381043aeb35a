"""Fault injection on the full stack (MuJoCo): broken plugins at every layer, forced QP
failures, a corrupted or diverging simulator, and kills mid-run.

Each test asserts what the run did (stopped or fell back), the recorded events (time, layer,
kind), the exit status, and that metrics.json and log.npz on disk are complete and readable
up to the fault.
"""

from __future__ import annotations

import functools
import json
import math
import os
import signal
import subprocess
import sys
import time
import types
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flatslip.core.errors import SimulationError, SolverError
from flatslip.core.hookspecs import hookimpl
from flatslip.core.registry import Registry
from flatslip.core.runtime.scenarios import load_scenario
from flatslip.core.runtime.session import run_scenario

PER_TICK = ("t", "com_pos", "com_vel", "base_pos", "base_quat", "base_omega", "q", "qd", "tau", "contact",
            "foot_pos", "cmd_vx", "phase", "est_base_pos", "est_base_quat", "est_base_lin_vel",
            "est_base_ang_vel", "est_q", "est_qd", "est_contact")
TICK = 0.002

# -- broken plugins -------------------------------------------------------------------------
#: layer -> (reference plugin, method to break, how to corrupt its output).
NAN = float("nan")
CORRUPT = {
    "stance_planner": ("flat_slip", "plan", {
        "nan": lambda p: replace(p, duration=NAN),
        "shape": lambda p: replace(p, x=p.x[:-1])}),
    "foothold_planner": ("flat_slip_value", "foothold", {
        "nan": lambda f: replace(f, position=np.array([NAN, 0.0, 0.0])),
        "shape": lambda f: replace(f, position=np.asarray(f.position)[:2])}),
    "mpc": ("srb_convex", "solve", {
        "nan": lambda s: replace(s, forces=s.forces * NAN),
        "shape": lambda s: replace(s, forces=s.forces[:-1])}),
    "wbc": ("tsc_qp", "compute", {
        "nan": lambda o: replace(o, tau=np.full(6, NAN)),
        "shape": lambda o: replace(o, tau=o.tau[:5])}),
    "estimator": ("ground_truth", "update", {
        "nan": lambda e: replace(e, state=replace(e.state, base_pos=np.array([0.0, NAN, 0.4]))),
        "shape": lambda e: replace(e, state=replace(e.state, q=e.state.q[:5]))}),
}
#: Calls that work before the fault (so that it comes after a few tenths of a second).
GOOD_CALLS = {"stance_planner": 12, "foothold_planner": 6, "mpc": 8, "wbc": 120, "estimator": 120}
KIND_OF_MODE = {"raise": "exception", "nan": "non_finite", "shape": "bad_shape"}


def _broken_factory(registry_ref, layer: str, mode: str, window: int | None = None):
    """A factory of the reference plugin of ``layer`` whose method breaks after GOOD_CALLS
    calls: it raises (``raise``: RuntimeError, ``solver_error``: SolverError) or corrupts its
    output (``nan``, ``shape``); with ``window`` only that many calls break."""
    base, method, corrupt = CORRUPT[layer]

    def factory(robot, **options):
        inner = registry_ref[0].create(layer, base, robot, **options)
        original = getattr(inner, method)
        calls = [0]

        @functools.wraps(original)  # keeps the signature (the stack inspects the foothold planner's)
        def broken(*args, **kwargs):
            calls[0] += 1
            n = calls[0] - GOOD_CALLS[layer]
            if n <= 0 or (window is not None and n > window):
                return original(*args, **kwargs)
            if mode == "raise":
                raise RuntimeError(f"injected fault in {layer}")
            if mode == "solver_error":
                raise SolverError(f"injected solver failure in {layer}")
            return corrupt[mode](original(*args, **kwargs))

        setattr(inner, method, broken)
        return inner

    return factory


class _CorruptBackend:
    """Wraps the MuJoCo backend: from ``at`` s on, its state reads NaN (``nan``), the base
    flies off at 60 m/s (``blowup``), or ``step`` raises (``raise``)."""

    def __init__(self, inner, mode: str, at: float = 0.3):
        self.inner, self.mode, self.at = inner, mode, at

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, tau, n=1):
        if self.mode == "raise" and self.inner.time >= self.at - 1e-9:
            raise SimulationError(f"injected simulator failure at t = {self.inner.time:.3f} s")
        return self.inner.step(tau, n)

    def measure(self):
        m = self.inner.measure()
        if m.t < self.at - 1e-9 or self.mode == "raise":
            return m
        s = m.true_state
        bad = (replace(s, q=np.full(6, NAN)) if self.mode == "nan"
               else replace(s, base_lin_vel=np.array([60.0, 0.0, 0.0])))
        return replace(m, true_state=bad)


@pytest.fixture(scope="module")
def registry():
    ref = [None]
    reg = Registry()
    ref[0] = reg
    components = []
    for layer in CORRUPT:
        for mode in ("raise", "nan", "shape"):
            components.append((layer, f"broken_{mode}", _broken_factory(ref, layer, mode)))
        components.append((layer, "broken_solver_error", _broken_factory(ref, layer, "solver_error", window=3)))
    for mode in ("nan", "blowup", "raise"):
        components.append(("backend", f"corrupt_{mode}",
                           functools.partial(lambda robot, mode, **o: _CorruptBackend(
                               ref[0].create("backend", "mujoco", robot, **o), mode), mode=mode)))
    def unbuildable(robot, **options):
        raise RuntimeError("injected constructor fault")

    components.append(("mpc", "unbuildable", unbuildable))
    # A backend without the perturbation options (friction, payload_mass).
    components.append(("backend", "no_options", lambda robot: ref[0].create("backend", "mujoco", robot)))
    module = types.ModuleType("flatslip_test_faults")

    @hookimpl
    def flatslip_register_components(register):
        for kind, name, factory in components:
            register(kind, name, factory)

    module.flatslip_register_components = flatslip_register_components
    reg.register_plugin(module, name="flatslip_test_faults", distribution="tests")
    return reg


def short(duration=0.8):
    return load_scenario("fixed-speed").with_overrides(duration=duration)


def read_outputs(out: Path, log_ahead: float = 0.0) -> tuple[dict, dict]:
    """metrics.json and log.npz as written, checked for completeness.

    ``log_ahead``: a flush writes log.npz, then metrics.json (each atomically), so a SIGKILL
    between the two leaves a log up to this much (one flush interval) longer than the metrics.
    """
    metrics = json.loads((out / "metrics.json").read_text())
    with np.load(out / "log.npz") as data:
        log = {k: data[k] for k in data.files}
    n = len(log["t"])
    for key in PER_TICK:
        assert key in log and len(log[key]) == n, key
    if n > 1:
        np.testing.assert_allclose(np.diff(log["t"]), TICK, atol=1e-9)
    assert np.all(np.isfinite(log["com_pos"])) and np.all(np.isfinite(log["q"]))
    logged = log["t"][-1] - log["t"][0] if n > 1 else 0.0
    assert metrics["duration_s"] - 1e-9 <= logged <= metrics["duration_s"] + log_ahead + 1e-9
    return metrics, log


def assert_stopped_at_fault(metrics: dict, log: dict, layer: str, kind: str, status: int) -> dict:
    fatal = [e for e in metrics["events"] if e["fatal"]]
    assert len(fatal) == 1, metrics["events"]
    event = fatal[0]
    assert (event["layer"], event["kind"]) == (layer, kind), event
    assert metrics["status"] == status and metrics["complete"] is False and metrics["partial"] is False
    assert metrics["error"] and layer in metrics["error"] and metrics["passed"] is False
    # The log holds every tick up to the fault: the last logged tick is at most one tick before it.
    assert len(log["t"]) > 50
    assert 0.0 <= event["t"] - log["t"][-1] <= TICK + 1e-9
    return event


@pytest.mark.parametrize("layer", list(CORRUPT))
@pytest.mark.parametrize("mode", ["raise", "nan", "shape"])
def test_broken_plugin_stops_the_run_with_its_layer_and_the_log_up_to_the_fault(registry, tmp_path, layer, mode):
    out = tmp_path / "run"
    status, _, log = run_scenario(short(), {layer: f"broken_{mode}"}, out, plots=False, registry=registry)
    assert status == 3
    written, wlog = read_outputs(out)
    event = assert_stopped_at_fault(written, wlog, layer, KIND_OF_MODE[mode], 3)
    assert ("injected" in event["message"]) == (mode == "raise")
    np.testing.assert_array_equal(wlog["t"], log["t"])
    # The robot was running normally until the fault.
    assert not written["fell"] and np.all(wlog["com_pos"][:, 2] > 0.3)


@pytest.mark.parametrize("layer", ["stance_planner", "foothold_planner", "mpc", "wbc"])
def test_declared_solver_errors_fall_back_and_the_run_goes_on(registry, layer):
    status, metrics, log = run_scenario(short(1.0), {layer: "broken_solver_error"}, plots=False,
                                        registry=registry)
    injected = [e for e in metrics["events"] if "injected" in e["message"]]
    assert len(injected) == 3 and all(not e["fatal"] and e["layer"] == layer for e in injected)
    assert all(e["kind"] == ("qp_failure" if layer in ("mpc", "wbc") else "solver_failure") for e in injected)
    # The fallback carries the run through: it completes its whole second without a fall.
    assert metrics["error"] is None and status == 0 and metrics["complete"] and not metrics["fell"]
    assert len(log["t"]) == 500
    if layer == "wbc":
        # The previous tick's torques are held over the failed ticks.
        assert metrics["wbc_failures"] == 3
        i = int(np.searchsorted(log["t"], injected[0]["t"] - 1e-9))
        np.testing.assert_array_equal(log["tau"][i:i + 3], np.tile(log["tau"][i - 1], (3, 1)))
    if layer == "mpc":
        assert metrics["mpc_failures"] == 3


@pytest.mark.parametrize("layer", ["mpc", "wbc"])
def test_forced_qp_failures_are_fallback_events(monkeypatch, layer):
    """The layer's dense QP (daqp) fails on 6 consecutive solves: the MPC shifts its previous
    solution, the WBC holds the previous torques; each failure is an event and counted."""
    from flatslip.core.numerics.qp import DenseQP, QPResult

    module = "flatslip.plugins.mpc.srb_convex" if layer == "mpc" else "flatslip.plugins.wbc.tsc_qp"
    first = 15 if layer == "mpc" else 300

    class FailingQP(DenseQP):
        calls = 0

        def solve(self, raise_on_failure=False):
            FailingQP.calls += 1
            if first <= FailingQP.calls < first + 6:
                return QPResult(np.zeros(self.n), False, "forced failure (test)", "daqp", math.nan, -1, 0.0, -1)
            return super().solve(raise_on_failure)

    monkeypatch.setattr(f"{module}.DenseQP", FailingQP)
    status, metrics, log = run_scenario(short(1.0), {}, plots=False)
    events = [e for e in metrics["events"] if e["kind"] == "qp_failure"]
    assert events and all(e["layer"] == layer and not e["fatal"] for e in events)
    assert all("forced failure" in e["message"] for e in events)
    assert metrics[f"{layer}_failures"] == len(events)
    assert metrics["error"] is None and status == 0 and metrics["complete"] and len(log["t"]) == 500
    if layer == "wbc":
        # tsc_qp retries without joint limits, so 6 failed solves are 3 failed ticks.
        assert len(events) == 3
        i = int(np.searchsorted(log["t"], events[0]["t"] - 1e-9))
        np.testing.assert_array_equal(log["tau"][i:i + 3], np.tile(log["tau"][i - 1], (3, 1)))
    else:
        # srb_convex stops at the first failed QP of a solve: 6 failed solves.
        assert len(events) == 6


def test_a_genuinely_infeasible_mpc_qp_falls_back_and_the_run_goes_on(monkeypatch):
    """No patched solver: for three MPC updates the force floor is raised above the force
    ceiling (fz_min > fz_max), so DAQP really finds the QP infeasible. The MPC shifts its
    previous solution, each failure is an event naming the infeasibility, and the run goes on."""
    from flatslip.plugins.mpc.srb_convex import SRBConvexMPC

    calls = [0]
    original = SRBConvexMPC.solve

    def solve(self, problem):
        calls[0] += 1
        saved = self.fz_min
        if 10 <= calls[0] < 13:
            self.fz_min = 1e4
        try:
            return original(self, problem)
        finally:
            self.fz_min = saved

    monkeypatch.setattr(SRBConvexMPC, "solve", solve)
    status, metrics, log = run_scenario(short(1.0), {}, plots=False)
    events = [e for e in metrics["events"] if e["layer"] == "mpc"]
    assert len(events) == 3 and all(e["kind"] == "qp_failure" and not e["fatal"] for e in events)
    assert all("infeasible" in e["message"] for e in events), events
    assert metrics["mpc_failures"] == 3 and metrics["error"] is None
    assert status == 0 and metrics["complete"] and len(log["t"]) == 500


@pytest.mark.parametrize("mode, message", [("nan", "non-finite"), ("blowup", "energy blow-up"),
                                           ("raise", "injected simulator failure")])
def test_a_diverging_simulator_stops_the_run_with_status_4(registry, tmp_path, mode, message):
    out = tmp_path / "run"
    status, _, _ = run_scenario(short(), {"backend": f"corrupt_{mode}"}, out, plots=False, registry=registry)
    assert status == 4
    metrics, log = read_outputs(out)
    event = assert_stopped_at_fault(metrics, log, "backend", "diverged", 4)
    assert message in event["message"]
    assert event["t"] == pytest.approx(0.3, abs=TICK + 1e-9)


def test_partial_files_are_flushed_during_the_run(tmp_path, monkeypatch):
    """While the run goes on, the files on disk are complete and describe the run so far."""
    from flatslip.core.runtime import session
    seen = []
    original = session.write_outputs

    def spy(out, metrics, log, scenario, plots=True, **kwargs):
        original(out, metrics, log, scenario, plots, **kwargs)
        m, lg = read_outputs(out)
        seen.append((m["partial"], m["status"], lg["t"][-1]))

    monkeypatch.setattr(session, "write_outputs", spy)
    status, _, _ = run_scenario(short(1.0), {}, tmp_path / "run", plots=False, flush_interval=0.25)
    assert status == 0
    assert [s[0] for s in seen] == [True, True, True, True, False]
    assert [s[2] for s in seen] == pytest.approx([0.248, 0.498, 0.748, 0.998, 0.998], abs=1e-9)
    assert seen[-1][1] == 0 and seen[0][1] is None
    assert not [p for p in (tmp_path / "run").iterdir() if p.name.startswith(".")]  # no temp files left


def _start_run(out: Path, *extra) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-P", "-m", "flatslip.core.cli", "run", "--duration", "60",
                             "--no-plots", "--quiet", "--flush-interval", "0.2", "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "MUJOCO_GL": "egl"}, preexec_fn=_default_sigint)


def _default_sigint() -> None:
    # A job started in the background of a non-interactive shell inherits SIGINT ignored, and a
    # Python started so never installs its KeyboardInterrupt handler: the run under test is
    # given the disposition a user's terminal gives it.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for_flush(proc: subprocess.Popen, out: Path, t_min: float, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        try:
            if json.loads((out / "metrics.json").read_text())["duration_s"] >= t_min:
                return
        except (OSError, ValueError, KeyError):
            pass  # not written yet (never half-written: the write is atomic)
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("no flush seen")


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_mid_run_writes_the_log_up_to_the_signal(tmp_path, sig, status):
    out = tmp_path / "run"
    proc = _start_run(out)
    _wait_for_flush(proc, out, 0.6)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == status, stdout + stderr
    assert f"exit status {status}" in stdout
    metrics, log = read_outputs(out)
    event = assert_stopped_at_fault(metrics, log, "runner", "interrupted", status)
    assert ("SIGTERM" in event["message"]) == (sig == signal.SIGTERM)
    assert 0.6 <= log["t"][-1] < 60.0 and metrics["partial"] is False


def test_a_killed_run_leaves_the_last_flush_readable(tmp_path):
    """SIGKILL cannot be handled: what is on disk is the last (atomic) flush, complete."""
    out = tmp_path / "run"
    proc = _start_run(out)
    _wait_for_flush(proc, out, 0.4)
    proc.kill()
    proc.communicate(timeout=60)
    metrics, log = read_outputs(out, log_ahead=0.2 + TICK)  # one --flush-interval
    assert metrics["partial"] is True and metrics["status"] is None and log["t"][-1] >= 0.398
    assert metrics["events"] == [e for e in metrics["events"] if not e["fatal"]]


@pytest.mark.parametrize("perturbation, option", [({"friction": 0.4}, "friction"), ({"payload_mass": 1.0}, "payload_mass")])
def test_a_backend_without_the_perturbation_option_is_bad_input(registry, tmp_path, perturbation, option):
    from flatslip.core.errors import InvalidInputError
    from flatslip.core.runtime.runner import Perturbations

    with pytest.raises(InvalidInputError, match=f"no_options.*{option}"):
        run_scenario(short(), {"backend": "no_options"}, tmp_path / "x", plots=False, registry=registry,
                     perturbations=Perturbations(**perturbation))
    assert not (tmp_path / "x").exists()
    # Without the option the same backend runs.
    status, _, _ = run_scenario(short(0.1), {"backend": "no_options"}, plots=False, registry=registry)
    assert status == 0


def test_a_plugin_that_cannot_be_built_is_a_plugin_error_before_anything_runs(registry, tmp_path):
    from flatslip.core.errors import PluginError

    with pytest.raises(PluginError, match="mpc 'unbuildable' could not be created.*injected") as exc:
        run_scenario(short(), {"mpc": "unbuildable"}, tmp_path / "x", plots=False, registry=registry)
    assert exc.value.layer == "mpc"
    assert not (tmp_path / "x").exists()
