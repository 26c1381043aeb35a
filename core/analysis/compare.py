"""Comparing simulators: one scenario, one controller, several backends; and open-loop sim-to-sim.

Closed loop
-----------
:func:`compare_backends` runs the scenario on each backend with the same plugins and the same
initial state (``flatslip run``'s :func:`~flatslip.core.runtime.session.run_scenario`) and
:func:`timing_differences` pairs their contact events:

* **Stances** are those of :func:`flatslip.core.analysis.metrics.stances` (bounces shorter than 30 ms
  bridged), from the contact flags each simulator reports (normal force above 1 N), after
  dropping *scuffs*: contact runs shorter than ``min_contact`` (10 ms, 5 control ticks). A
  scuff is not a stance but, bridged, it would move a lift-off: measured on ``fixed-speed``,
  MuJoCo's foot, which sinks 0.4 mm into its soft floor under load, rises by that much as the
  leg unloads and touches again for one tick 14 ms after lift-off, which made the first
  stance 16 ms longer than PyBullet's (rigid contact, no scuff). The report counts them. Stance
  ``i`` of one run is paired with stance ``i`` of the other when both use the same foot; the
  first pair whose feet differ ends the pairing (the gaits have stopped being comparable, and
  the report says from which stance on).
* **Touchdown/lift-off differences** are ``t_B − t_A`` of each paired event, s; **stance
  duration differences** likewise of ``t_end − t_start``. A stance still going on when either
  run ends has no lift-off: it counts for touchdowns only.
* **Mean forward speed** is the mean CoM forward velocity over ``[settle, end]`` (default
  ``settle`` 1 s: the first strides from the flight start are transients shared by both).

Open loop
---------
:func:`open_loop_replay` replays the joint torques a closed-loop run logged (one value per
control tick, 2 ms, held over the physics steps of the tick exactly as the runner holds them)
from the run's initial state on another backend, with the run's pushes at the same ticks, and
:func:`divergence` measures how far the replayed base and CoM get from the recorded ones:
base position error ‖p_B − p_A‖ (m), base orientation error (the angle of q_A⁻¹ q_B, rad),
CoM position and velocity errors (m, m/s), over time. Without feedback a running robot falls
within strides, so the replay stops at flatslip's fall criterion (or when the replayed state
leaves it) and the report gives the time to fall and the times at which the base error first
exceeds 1, 5 and 10 cm. The same replay on the *recording* backend is the baseline: it must
reproduce the run (deterministic backends give errors at rounding level), which shows that
what the cross-backend replay measures is the simulators, not the replay.

The initial state is not in ``log.npz`` (the base's linear velocity is not logged): it is
rebuilt with :func:`flatslip.core.runtime.session.initial_state` from the scenario's first command,
the state every ``flatslip run`` starts from.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flatslip.core.errors import InvalidInputError, UnknownComponentError
from flatslip.core.runtime.outputs import json_default, pyplot

#: Base-position error thresholds reported for the open-loop replay, m.
DIVERGENCE_THRESHOLDS_M: tuple[float, ...] = (0.01, 0.05, 0.10)
#: Times at which the open-loop errors are reported, s after the start.
DIVERGENCE_TIMES_S: tuple[float, ...] = (0.05, 0.1, 0.2, 0.5, 1.0)


@dataclass
class BackendRun:
    """One closed-loop run of the comparison.

    Attributes:
        backend: Backend name.
        status: ``flatslip run`` exit status (0 ok, 1 fell, 3 failure).
        metrics: Its metrics dict (as in ``metrics.json``).
        log: Its arrays (as in ``log.npz``).
    """

    backend: str
    status: int
    metrics: dict
    log: dict


@dataclass
class StancePair:
    """A stance seen on two backends: foot (0 left, 1 right) and its bounds on each, s.

    ``truncated``: it was still going on at the end of either run, so its lift-off and
    duration are unknown (they are left out of those statistics).
    """

    foot: int
    start_a: float
    end_a: float
    start_b: float
    end_b: float
    truncated: bool = False

    @property
    def touchdown_diff(self) -> float:
        """Touchdown instant on B minus on A, s."""
        return self.start_b - self.start_a

    @property
    def liftoff_diff(self) -> float:
        """Lift-off instant on B minus on A, s."""
        return self.end_b - self.end_a

    @property
    def duration_diff(self) -> float:
        """Stance duration on B minus on A, s."""
        return (self.end_b - self.start_b) - (self.end_a - self.start_a)


@dataclass
class TimingDifferences:
    """Contact timing and speed differences between two runs (B minus A).

    Attributes:
        pairs: The paired stances in order.
        n_stances_a, n_stances_b: Stances of each run.
        first_mismatch: Index of the first stance whose feet differ (None: none did).
        scuffs_a, scuffs_b: Contact runs shorter than ``min_contact`` dropped in each run.
        mean_speed_a, mean_speed_b: Mean forward CoM speed over [settle, end], m/s.
        settle: Start of the speed window, s.
    """

    pairs: list[StancePair]
    n_stances_a: int
    n_stances_b: int
    first_mismatch: int | None
    mean_speed_a: float
    mean_speed_b: float
    settle: float
    scuffs_a: int = 0
    scuffs_b: int = 0

    def _abs(self, attr: str) -> np.ndarray:
        pairs = self.pairs if attr == "touchdown_diff" else [p for p in self.pairs if not p.truncated]
        return np.abs([getattr(p, attr) for p in pairs]) if pairs else np.zeros(0)

    def summary(self) -> dict:
        """JSON-friendly numbers: max and mean |difference| per kind of event, s; speeds, m/s."""
        out: dict = {"n_pairs": len(self.pairs), "n_stances": [self.n_stances_a, self.n_stances_b],
                     "first_mismatch": self.first_mismatch}
        for key, attr in (("touchdown", "touchdown_diff"), ("liftoff", "liftoff_diff"),
                          ("stance_duration", "duration_diff")):
            a = self._abs(attr)
            out[f"{key}_max_abs_s"] = float(a.max()) if a.size else None
            out[f"{key}_mean_abs_s"] = float(a.mean()) if a.size else None
        out["mean_speed_mps"] = [self.mean_speed_a, self.mean_speed_b]
        out["mean_speed_diff_mps"] = self.mean_speed_b - self.mean_speed_a
        out["speed_window_s"] = self.settle
        out["scuffs_dropped"] = [self.scuffs_a, self.scuffs_b]
        return out


def mean_forward_speed(log: dict, settle: float = 1.0) -> float:
    """Mean CoM forward velocity over ``[t0 + settle, end]``, m/s (nan if the window is empty)."""
    t = np.asarray(log["t"], float)
    sel = t >= t[0] + settle if t.size else np.zeros(0, bool)
    return float(np.mean(np.asarray(log["com_vel"])[sel, 0])) if sel.any() else float("nan")


def drop_scuffs(log: dict, min_contact: float = 0.01) -> tuple[dict, int]:
    """A copy of ``log`` whose ``contact`` (T, 2) has no contact run shorter than
    ``min_contact`` s (a run of n samples lasts n sample periods), and how many were dropped."""
    t = np.asarray(log["t"], float)
    contact = np.array(log["contact"], dtype=bool)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    dropped = 0
    for foot in range(contact.shape[1]):
        edges = np.diff(np.concatenate([[0], contact[:, foot].astype(int), [0]]))
        for i, j in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            if (j - i) * period < min_contact - 1e-9:
                contact[i:j, foot] = False
                dropped += 1
    return {**log, "contact": contact}, dropped


def timing_differences(log_a: dict, log_b: dict, settle: float = 1.0, min_flight: float = 0.03,
                       min_contact: float = 0.01) -> TimingDifferences:
    """Pair the stances of two runs and difference their contact events (module docstring)."""
    from flatslip.core.analysis.metrics import stances

    clean_a, scuffs_a = drop_scuffs(log_a, min_contact)
    clean_b, scuffs_b = drop_scuffs(log_b, min_contact)
    sa, sb = stances(clean_a, min_flight), stances(clean_b, min_flight)
    pairs, mismatch = [], None
    for i, (a, b) in enumerate(zip(sa, sb)):
        if a.foot != b.foot:
            mismatch = i
            break
        truncated = a.t_end >= float(log_a["t"][-1]) - 1e-9 or b.t_end >= float(log_b["t"][-1]) - 1e-9
        pairs.append(StancePair(a.foot, a.t_start, a.t_end, b.t_start, b.t_end, truncated))
    return TimingDifferences(pairs, len(sa), len(sb), mismatch, mean_forward_speed(log_a, settle),
                             mean_forward_speed(log_b, settle), settle, scuffs_a, scuffs_b)


# -- open loop ------------------------------------------------------------------------------

@dataclass
class ReplayResult:
    """An open-loop torque replay.

    Attributes:
        source, target: Backend that recorded the torques, backend that replayed them.
        log: The replayed trajectory: ``t``, ``base_pos``, ``base_quat``, ``com_pos``,
            ``com_vel``, ``q`` sampled at the control ticks (same instants as the source log).
        fell_at: Time the replayed robot met the fall criterion, s (None: it did not).
        errors: Filled by :func:`compare_backends`: :func:`divergence_summary`'s numbers and,
            under ``"series"``, the :func:`divergence` arrays.
    """

    source: str
    target: str
    log: dict
    fell_at: float | None
    errors: dict = field(default_factory=dict)


def _create_backend(name: str, robot, registry=None, terrain=None):
    from flatslip.core.registry import get_registry

    registry = registry or get_registry()
    try:
        if terrain is not None:
            return registry.create("backend", name, robot, terrain=terrain)
        return registry.create("backend", name, robot)
    except UnknownComponentError as exc:
        raise InvalidInputError(str(exc)) from None


def open_loop_replay(source_log: dict, initial_state, target: str, robot=None, source: str = "?",
                     control_period: float = 0.002, registry=None, stop_on_fall: bool = True) -> ReplayResult:
    """Replay ``source_log['tau']`` open loop on backend ``target`` from ``initial_state``.

    Each logged torque (6,) N·m is held for one control period (rounded to whole physics steps,
    as :func:`flatslip.core.runtime.runner.simulate` does); the log's pushes (rows ``t, Jx, Jy, Jz``)
    are applied at the tick logged at their time, after the state is read, as in the runner.
    A log with a terrain (``terrain_json``) is replayed on that terrain, falls judged above it.
    """
    from flatslip.core.runtime.runner import detect_fall
    from flatslip.core.terrain import TerrainHeightMap, terrain_of_log

    terrain = terrain_of_log(source_log)
    ground = None if terrain is None else TerrainHeightMap(terrain)

    if robot is None:
        from flatslip.models import load_robot

        robot = load_robot()
    tau = np.asarray(source_log["tau"], float)
    t_src = np.asarray(source_log["t"], float)
    if tau.ndim != 2 or tau.shape[1] != 6 or tau.shape[0] != t_src.shape[0]:
        raise InvalidInputError(f"open_loop_replay: log 'tau' must have shape (T, 6) with T = {t_src.shape[0]}, "
                                f"got {tau.shape}")
    pushes = np.asarray(source_log.get("pushes", np.zeros((0, 4))), float).reshape(-1, 4)
    backend = _create_backend(target, robot, registry, terrain)
    out = {k: [] for k in ("t", "base_pos", "base_quat", "com_pos", "com_vel", "q")}
    fell_at = None
    try:
        steps = max(1, int(round(control_period / backend.dt)))
        backend.reset(initial_state)
        backend.contacts()
        for k in range(len(t_src)):
            s = backend.get_state()
            com, vel = backend.com()
            for key, v in (("t", s.t), ("base_pos", s.base_pos), ("base_quat", s.base_quat), ("com_pos", com),
                           ("com_vel", vel), ("q", s.q)):
                out[key].append(np.array(v, dtype=float))
            other = backend.contacts().other_ground_contact
            com_z = float(com[2]) - (0.0 if ground is None else float(ground.height(com[0], com[1])))
            if fell_at is None and detect_fall(com_z, s.base_quat, other) is not None:
                fell_at = float(s.t)
                if stop_on_fall:
                    break
            for p in pushes:
                if abs(p[0] - t_src[k]) < 1e-9:
                    backend.apply_base_impulse(p[1:])
            backend.step(tau[k], steps)
    finally:
        backend.close()
    return ReplayResult(source, target, {k: np.asarray(v) for k, v in out.items()}, fell_at)


def _quat_angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    dot = np.abs(np.sum(qa * qb, axis=1) / (np.linalg.norm(qa, axis=1) * np.linalg.norm(qb, axis=1)))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def divergence(reference: dict, replay: dict) -> dict[str, np.ndarray]:
    """Errors of ``replay`` against ``reference`` over their common samples.

    Returns arrays (N,): ``t`` s, ``base_pos`` m, ``base_angle`` rad, ``com_pos`` m,
    ``com_vel`` m/s, ``joint_pos`` rad (max over joints).
    """
    n = min(len(reference["t"]), len(replay["t"]))
    if n == 0:
        return {k: np.zeros(0) for k in ("t", "base_pos", "base_angle", "com_pos", "com_vel", "joint_pos")}
    r = {k: np.asarray(reference[k][:n], float) for k in ("t", "base_pos", "base_quat", "com_pos", "com_vel", "q")}
    p = {k: np.asarray(replay[k][:n], float) for k in ("t", "base_pos", "base_quat", "com_pos", "com_vel", "q")}
    if np.max(np.abs(r["t"] - p["t"])) > 1e-6:
        raise InvalidInputError("divergence: the replay's sample times differ from the reference's")
    return {
        "t": r["t"] - r["t"][0],
        "base_pos": np.linalg.norm(p["base_pos"] - r["base_pos"], axis=1),
        "base_angle": _quat_angle(r["base_quat"], p["base_quat"]),
        "com_pos": np.linalg.norm(p["com_pos"] - r["com_pos"], axis=1),
        "com_vel": np.linalg.norm(p["com_vel"] - r["com_vel"], axis=1),
        "joint_pos": np.max(np.abs(p["q"] - r["q"]), axis=1),
    }


def divergence_summary(err: dict[str, np.ndarray], fell_at: float | None, t0: float = 0.0) -> dict:
    """Numbers of a divergence: errors at :data:`DIVERGENCE_TIMES_S`, first times the base error
    exceeds :data:`DIVERGENCE_THRESHOLDS_M`, time to fall (all times from the start, s)."""
    t = err["t"]
    at = {}
    for ts in DIVERGENCE_TIMES_S:
        i = int(np.searchsorted(t, ts - 1e-9))
        at[f"{ts:g}"] = None if i >= len(t) else {k: float(err[k][i]) for k in
                                                  ("base_pos", "base_angle", "com_pos", "com_vel")}
    exceed = {}
    for thr in DIVERGENCE_THRESHOLDS_M:
        idx = np.nonzero(err["base_pos"] > thr)[0]
        exceed[f"{thr:g}"] = float(t[idx[0]]) if idx.size else None
    return {
        "replayed_s": float(t[-1]) if len(t) else 0.0,
        "fell_after_s": None if fell_at is None else float(fell_at - t0),
        "errors_at_s": at,
        "base_pos_exceeds_m_after_s": exceed,
        "max_until_end": {k: float(err[k].max()) if len(t) else None for k in ("base_pos", "base_angle", "com_pos", "com_vel")},
    }


# -- the comparison -------------------------------------------------------------------------

@dataclass
class Comparison:
    """Everything the report shows."""

    scenario: object
    runs: dict[str, BackendRun]
    differences: dict[tuple[str, str], TimingDifferences]
    replays: list[ReplayResult]

    def as_dict(self) -> dict:
        """The report's JSON."""
        return {
            "scenario": self.scenario.name,
            "scenario_definition": self.scenario.as_dict(),
            "backends": list(self.runs),
            "metrics": {b: _table_row(r.metrics) | {"status": r.status} for b, r in self.runs.items()},
            "differences": {f"{a} vs {b}": d.summary() for (a, b), d in self.differences.items()},
            "stance_pairs": {f"{a} vs {b}": [
                {"foot": p.foot, "touchdown_s": [p.start_a, p.start_b], "liftoff_s": [p.end_a, p.end_b],
                 "truncated": p.truncated} for p in d.pairs]
                for (a, b), d in self.differences.items()},
            "open_loop": [{"source": r.source, "target": r.target, **r.errors} for r in self.replays],
        }


#: Metrics shown in the table, with their units.
TABLE_METRICS: tuple[tuple[str, str], ...] = (
    ("passed", ""), ("fell", ""), ("fall_time_s", "s"), ("n_stances", ""), ("flight_vx_error_mps", "m/s"),
    ("apex_error_m", "m"), ("path_error_max_m", "m"), ("max_lateral_drift_m", "m"), ("max_yaw_drift_rad", "rad"),
    ("realtime_factor", "x"),
    ("wbc_failures", ""), ("mpc_failures", ""),
)


def _table_row(metrics: dict) -> dict:
    return {k: metrics.get(k) for k, _ in TABLE_METRICS} | {"simulator": (metrics.get("versions") or {}).get("simulator")}


def compare_backends(scenario, backends: list[str], names: dict | None = None, out: Path | None = None,
                     open_loop: bool = True, progress=None, registry=None, settle: float = 1.0,
                     options: dict | None = None) -> Comparison:
    """Run ``scenario`` on each of ``backends`` (closed loop, same plugins), then the open-loop
    torque replays between every ordered pair and on each recording backend itself.

    Args:
        scenario: A :class:`~flatslip.core.runtime.scenarios.Scenario`.
        backends: At least one backend name (two or more for differences).
        names: Plugins (kind -> name) other than the backend; defaults as in ``flatslip run``.
        out: When given, each run's outputs go to ``out/<backend>/`` (as ``flatslip run``).
        open_loop: Run the open-loop replays.
        progress: Callback ``(backend, t, duration)`` during the closed-loop runs.
        settle: Start of the mean-speed window, s.
        options: Component options by kind (``{kind: {option: value}}``), the same on every backend.
    """
    from flatslip.core.registry import get_registry
    from flatslip.core.runtime.session import initial_state, run_scenario
    from flatslip.models import load_robot

    if not backends:
        raise InvalidInputError("compare: give at least one backend, e.g. mujoco,pybullet")
    if len(set(backends)) != len(backends):
        raise InvalidInputError(f"compare: backends must be distinct, got {backends}")
    registry = registry or get_registry()
    available = registry.names("backend")
    unknown = [b for b in backends if b not in available]
    if unknown:
        raise InvalidInputError(f"compare: unknown backend(s) {unknown}; available: {available}")
    names = {k: v for k, v in (names or {}).items() if k != "backend"}
    runs = {}
    for b in backends:
        cb = None if progress is None else (lambda t, d, b=b: progress(b, t, d))
        status, metrics, log = run_scenario(scenario, {**names, "backend": b}, None if out is None else Path(out) / b,
                                            cb, plots=out is not None, registry=registry, options=options)
        runs[b] = BackendRun(b, status, metrics, log)
    diffs = {}
    for i, a in enumerate(backends):
        for b in backends[i + 1:]:
            if len(runs[a].log["t"]) > 1 and len(runs[b].log["t"]) > 1:
                diffs[(a, b)] = timing_differences(runs[a].log, runs[b].log, settle)
    replays = []
    if open_loop:
        robot = load_robot()
        state0 = initial_state(robot, scenario.command(0.0))
        for src in backends:
            log = runs[src].log
            if len(log["t"]) < 2:
                continue
            for tgt in [src] + [b for b in backends if b != src]:
                res = open_loop_replay(log, state0, tgt, robot, source=src, registry=registry)
                err = divergence(log, res.log)
                res.errors = divergence_summary(err, res.fell_at, float(log["t"][0]))
                res.errors["series"] = err
                replays.append(res)
    return Comparison(scenario, runs, diffs, replays)


# -- report ---------------------------------------------------------------------------------

def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.{digits}f}"
    return str(v)


def markdown_report(comp: Comparison) -> str:
    """The report as Markdown."""
    runs = comp.runs
    names = list(runs)
    lines = [f"# flatslip compare: {comp.scenario.name} on {', '.join(names)}", ""]
    first = next(iter(runs.values())).metrics
    lines += [f"Same controller on every backend: {', '.join(f'{k} `{v}`' for k, v in first.get('plugins', {}).items())}. "
              f"Duration {comp.scenario.duration:g} s.", "", "## Metrics", ""]
    lines.append("| metric | " + " | ".join(names) + " |")
    lines.append("|---|" + "---|" * len(names))
    simulators = [(r.metrics.get("versions") or {}).get("simulator") for r in runs.values()]
    lines.append("| simulator | " + " | ".join(_fmt(s) for s in simulators) + " |")
    lines.append("| exit status | " + " | ".join(str(r.status) for r in runs.values()) + " |")
    for key, unit in TABLE_METRICS:
        label = f"{key} [{unit}]" if unit else key
        lines.append(f"| {label} | " + " | ".join(_fmt(r.metrics.get(key)) for r in runs.values()) + " |")
    for (a, b), d in comp.differences.items():
        s = d.summary()
        lines += ["", f"## Differences: {b} minus {a}", ""]
        lines.append(f"{s['n_pairs']} stances paired ({a}: {d.n_stances_a}, {b}: {d.n_stances_b})"
                     + ("" if d.first_mismatch is None else f"; the feet differ from stance {d.first_mismatch} on")
                     + f". Scuffs (contacts shorter than 10 ms) dropped: {a} {d.scuffs_a}, {b} {d.scuffs_b}.")
        lines += ["", "| quantity | max abs | mean abs |", "|---|---|---|"]
        for key, label in (("touchdown", "touchdown instant"), ("liftoff", "lift-off instant"),
                           ("stance_duration", "stance duration")):
            lines.append(f"| {label} [ms] | {_fmt(_ms(s[key + '_max_abs_s']), 1)} | "
                         f"{_fmt(_ms(s[key + '_mean_abs_s']), 1)} |")
        lines.append(f"| mean forward speed [m/s], t ≥ {d.settle:g} s | {a} {_fmt(d.mean_speed_a)}, {b} "
                     f"{_fmt(d.mean_speed_b)} | diff {_fmt(s['mean_speed_diff_mps'])} |")
        if d.pairs:
            lines += ["", "| # | foot | touchdown A [s] | Δ [ms] | lift-off A [s] | Δ [ms] | Δ duration [ms] |",
                      "|---|---|---|---|---|---|---|"]
            for i, p in enumerate(d.pairs):
                lift = "(run ended)" if p.truncated else f"{1e3 * p.liftoff_diff:+.1f}"
                dur = "(run ended)" if p.truncated else f"{1e3 * p.duration_diff:+.1f}"
                lines.append(f"| {i} | {'LR'[p.foot]} | {p.start_a:.3f} | {1e3 * p.touchdown_diff:+.1f} | {p.end_a:.3f} | "
                             f"{lift} | {dur} |")
    if comp.replays:
        lines += ["", "## Open-loop sim-to-sim", "",
                  "Torques logged in the closed loop on the source backend (one per 2 ms tick, held over its physics "
                  "steps) replayed from the same initial state, no feedback. Errors against the source run; the "
                  "replay on the source backend itself is the baseline (it must reproduce the run).", "",
                  "| source → target | base err 0.1 s [mm] | 0.2 s [mm] | 0.5 s [mm] | base > 1 cm after [s] | "
                  "> 5 cm after [s] | angle 0.2 s [deg] | CoM vel 0.2 s [m/s] | fell after [s] |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in comp.replays:
            e = r.errors
            at = e["errors_at_s"]

            def g(ts, key, scale=1.0, at=at):
                return None if at.get(ts) is None else at[ts][key] * scale

            lines.append(f"| {r.source} → {r.target} | {_fmt(g('0.1', 'base_pos', 1e3), 2)} | "
                         f"{_fmt(g('0.2', 'base_pos', 1e3), 2)} | {_fmt(g('0.5', 'base_pos', 1e3), 1)} | "
                         f"{_fmt(e['base_pos_exceeds_m_after_s']['0.01'])} | {_fmt(e['base_pos_exceeds_m_after_s']['0.05'])} | "
                         f"{_fmt(g('0.2', 'base_angle', 180 / math.pi), 2)} | {_fmt(g('0.2', 'com_vel'))} | "
                         f"{_fmt(e['fell_after_s'])} |")
    lines += ["", "Figures: `traces.png` (forward velocity, CoM height, lateral position), `contact_timing.png`, "
              "`open_loop_divergence.png`. Each run's own outputs are in its backend's folder.", ""]
    return "\n".join(lines)


def _ms(v):
    return None if v is None else 1e3 * v


def plot_traces(comp: Comparison, path: Path) -> Path:
    """Forward CoM velocity, CoM height and lateral CoM position of every run, overlaid."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    for b, r in comp.runs.items():
        t, c, v = r.log["t"], r.log["com_pos"], r.log["com_vel"]
        if len(t) < 2:
            continue
        axes[0].plot(t, v[:, 0], lw=1, label=b)
        axes[1].plot(t, c[:, 2], lw=1, label=b)
        axes[2].plot(t, c[:, 1], lw=1, label=b)
    first = next(iter(comp.runs.values())).log
    if len(first["t"]):
        axes[0].plot(first["t"], first["cmd_vx"], "k--", lw=0.8, label="command")
    axes[0].set_ylabel("CoM v_x [m/s]")
    axes[1].set_ylabel("CoM z [m]")
    axes[2].set_ylabel("CoM y [m]")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(loc="lower right", ncol=3)
    axes[0].set_title(f"{comp.scenario.name}: closed loop on {', '.join(comp.runs)}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_contact_timing(comp: Comparison, path: Path) -> Path:
    """Stance intervals of each foot on each backend (one row per backend and foot)."""
    from flatslip.core.analysis.metrics import stances

    plt = pyplot()
    names = list(comp.runs)
    fig, ax = plt.subplots(figsize=(9, 1.0 + 0.6 * 2 * len(names)))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, b in enumerate(names):
        log = comp.runs[b].log
        if len(log["t"]) < 2:
            continue
        for s in stances(log):
            row = s.foot * len(names) + k  # same foot of every backend on adjacent rows
            ax.broken_barh([(s.t_start, s.t_end - s.t_start)], (row - 0.35, 0.7), color=colours[k % len(colours)])
    labels = [f"{b} {side}" for side in ("left", "right") for b in names]
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("t [s]")
    ax.set_title("stance intervals (contact as each simulator reports it, bounces < 30 ms bridged)")
    ax.invert_yaxis()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_divergence(comp: Comparison, path: Path) -> Path:
    """Open-loop errors against the recorded run over time (log scale, exact zeros at 1e-9)."""
    from flatslip.core.analysis.metrics import stances

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, sharex=True, figsize=(10, 6))
    keys = (("base_pos", "base position error [m]"), ("base_angle", "base orientation error [rad]"),
            ("com_pos", "CoM position error [m]"), ("com_vel", "CoM velocity error [m/s]"))
    for r in comp.replays:
        err = r.errors["series"]
        style = "--" if r.source == r.target else "-"
        for ax, (key, label) in zip(axes.flat, keys):
            ax.semilogy(err["t"], np.maximum(err[key], 1e-9), style, lw=1, label=f"{r.source} → {r.target}")
            ax.set_ylabel(label)
    cross = [r.errors["series"]["t"][-1] for r in comp.replays if r.source != r.target and len(r.errors["series"]["t"])]
    if cross:
        for ax in axes.flat:
            ax.set_xlim(0.0, max(0.5, 1.25 * max(cross)))
    first = next(iter(comp.runs.values())).log
    st = stances(first) if len(first["t"]) > 1 else []
    if st:
        for ax in axes.flat:
            ax.axvline(st[0].t_start - first["t"][0], color="0.5", lw=0.8, ls=":")
        axes[0, 0].text(st[0].t_start - first["t"][0], 1e-8, " first touchdown", fontsize=8, color="0.4")
    for ax in axes[1]:
        ax.set_xlabel("t since start [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("open-loop torque replay (dashed: same backend, the baseline; zeros drawn at 1e-9)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(comp: Comparison, out: Path) -> dict[str, Path]:
    """``report.md``, ``compare.json`` and the PNGs into ``out``; returns the paths by name."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"report": out / "report.md", "json": out / "compare.json"}
    paths["report"].write_text(markdown_report(comp))
    data = comp.as_dict()
    for item in data["open_loop"]:
        item.pop("series", None)
    paths["json"].write_text(json.dumps(data, indent=2, default=json_default) + "\n")
    if any(len(r.log["t"]) > 1 for r in comp.runs.values()):
        paths["traces"] = plot_traces(comp, out / "traces.png")
        paths["contact_timing"] = plot_contact_timing(comp, out / "contact_timing.png")
    if comp.replays:
        paths["open_loop"] = plot_divergence(comp, out / "open_loop_divergence.png")
        series = {f"{r.source}_to_{r.target}__{k}": v for r in comp.replays for k, v in r.errors["series"].items()}
        np.savez_compressed(out / "open_loop.npz", **series)
        paths["open_loop_npz"] = out / "open_loop.npz"
    return paths
