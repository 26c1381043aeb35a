"""The planning stack shared by the reduced-order SRB loop and the full-body controller.

:class:`LocomotionStack` runs the paper's planning layers (Fig. 2) on *estimated* centroidal
data (:class:`~flatslip.core.types.CentroidalState`), never on simulator internals, and
returns a :class:`~flatslip.core.types.WBCCommand` at every control tick. In the SRB loop an
ideal force source (:class:`flatslip.core.numerics.srb.SRBSimulator`) executes that command; on the
full robot the whole-body controller does.

Scheduling
----------
* :class:`ModeOrganizer`: lift-off (9) when both feet are off the ground and ṗ_z > 0;
  touchdown (10) when a swing foot is on the ground and ṗ_z < 0. Requiring a falling CoM is
  what prevents a spurious second touchdown right after lift-off (the prototype saw one 26 ms
  after lift-off without it). A foot counts as on the ground when its contact flag is set or
  its contact point is within ``ground_tol`` of the ground.
* The stance planner runs at touchdown (and for the predicted next stance of the horizon).
  When the foot meets the ground while the sagittal leg is still longer than l0 (0.6-0.8 mm
  at some first touchdowns after a lateral push; the stance planner rejects such a state and
  the previous plan used to stand in), the stance is planned from where the CoM, flying on,
  is l0 from the foot, and that instant is the plan's time origin (a SLIP leg carries no
  force before; about 1 ms later).
* The foothold planner runs at touchdown (nominal target for the swing leg) and at
  ``planner_rate`` (30 Hz): in flight from the instantaneous state, in stance from the
  predicted lift-off state (see "Lateral balance").
* The MPC runs at ``mpc_rate`` (30 Hz) and at every touchdown and lift-off.

MPC references (the paper's section II.D)
-----------------------------------------
The horizon (``horizon`` = 0.4 s: one stance plus one flight) is a sequence of predicted
phases: the rest of the current stance (from its stance plan), the ballistic flight from the
plan's lift-off state to the next touchdown, the next stance (planned from the predicted
touchdown state at the planned foothold, so the reference is the stance planner's, not a copy
of the last one), then ballistic flight to the end of the horizon.
The predicted touchdown is the instant the falling CoM comes within l0 of the planned foothold
in the sagittal plane (the stance planner's leg, :func:`time_to_leg_length`), not the instant it
descends to the foothold planner's height l0 cos(α) (α its touchdown angle): the two agree only
when this flight is exactly the one the foothold planner predicted. They differ by the stance
foot's measured height (the contact point is measured up to about 1 mm above or below the
ground, where the foothold planner starts its flight from the stance plan's lift-off) and by
the foot's slip in stance (4 mm in the first stance on MuJoCo), and at the height the leg was
up to 0.6 mm longer than l0: the stance planner rejected that state (11 times in a 10 s
fixed-speed run on MuJoCo) and the current plan stood in for the predicted one; a shorter leg
was planned as an already compressed stance. The leg-length instant differs from the height
one by at most about 1 ms (0.2 ms typical) in the built-in scenarios. With no such instant (the
foothold out of reach, or the leg already shorter than l0 when the CoM starts falling) the
height is used.
The grid is **event-aligned**: each predicted phase is split into equal steps no longer than
``mpc_dt`` (0.025 s), so contact switches fall on step boundaries. The sagittal CoM reference
comes from the stance plans and the ballistic flights; the lateral CoM reference and the
orientation reference (level, yaw = commanded heading, zero angular velocity) are constant over
the horizon, as in the paper. The contact schedule comes from the planned stance time and the
ballistic flight time.

Which constant for the lateral reference (decision): by default (``lateral_reference=
"current"``) the CoM's lateral position when the MPC is solved, so the MPC damps lateral
velocity but does not fight for lateral position; bringing the CoM back to the running line
is left to foot placement (below), the only lever a point-foot runner has. With the running
line as reference (``"line"``: the CoM's lateral position at reset, moved by the lateral speed
command) the MPC trades roll for lateral position (Q_y = 20 > Q_roll = 5) through the stance
force; both recover from the 6.5 N·s push in the SRB loop (speed error 0.005 vs 0.007 m/s over
the last 5 s).

Horizon and rates (decision): 0.4 s covers the rest of a stance, a flight and most of the next
stance at 0.6 m/s (stance ≈ 0.19 s, flight ≈ 0.11 s); in the SRB loop the lateral push is
also recovered with a 0.6 s horizon, δt = 0.03 s or a 100 Hz MPC, so the choice is not on
a knife edge. The MPC update costs ≈ 0.83 ms (``python -m flatslip.core.benchmark.mpc``).

If the stance has outlasted its plan while the CoM still moves down, the stance is extended
by ``stance_extension`` (the lift-off criterion (9) needs ṗ_z > 0).

Lateral balance (decision; the paper is silent)
-----------------------------------------------
With point feet the lateral dynamics is an inverted pendulum that only foot placement
controls. Lateral placement is the foothold planner's job (both reference planners default
to the CoM-line rule y_foot = y_td + v_y,cmd T_s/2 + 0.25 (v_y − v_y,cmd) + 0.1 (y_td − y_line)
(v_y,cmd the commanded lateral speed, T_s the nominal stance time), its offset bounded by
friction (0.42 of the CoM height), see
:class:`flatslip.plugins.planners.flat_slip_value.LateralRule`); the stack uses the planner's
foothold unchanged. Measured in the SRB loop: with that rule the 6.5 N·s lateral push is
recovered (also with a 2 cm step width); with the hip-offset rule (feet at ±0.08 m) the SRB
runs 10 s at 0.6 m/s but falls 0.17 s after the lateral push.

**Two stances on one foot** (decision; the paper is silent, issue 13 allows it). A push toward
the stance foot's side early in a stance carries the CoM over and past that foot: after 6.5 N·s
at 0.1 of a left stance the CoM left the stance at 1.0-1.1 m/s to the left, and the capture
foothold lay 0.16-0.3 m left of the CoM. The right foot could reach it only by crossing over,
about 0.11 m past the CoM at its ab/ad stop (0.6 rad), and fell there. So when the next foot's
foothold lies more than ``crossover_limit`` (0.09 m) past the CoM's predicted touchdown position
toward the other foot's side, the other foot (the stance foot, or the one that just lifted off)
steps again instead; the foot that waits meanwhile waits under the CoM. The decision holds
until the next touchdown; alternation resumes after it. With 0.05 m the robot kept hopping on
one foot while the position term brought it back to the running line at 0.3 m/s.

When a stance outlasts its plan while the CoM falls (the stance foot, at the end of its reach,
could not leave the ground), the next foot descends as in flight, and its landing is a
touchdown (:meth:`ModeOrganizer.update`, ``stance_over``): after 6.5 N·s to the right at 0.1 of
a left stance the left foot dragged on the ground while the right foot hovered at clearance
waiting for a flight that never came, and the robot fell 0.45 s after the push.

The foothold matters to the MPC before touchdown too: the next stance in the horizon is
planned at it. While the other leg is in stance, the nominal foothold extrapolates the
*current* lateral velocity over the rest of the stance, which the stance itself is about to
change (that is what the foot was placed for); an MPC planning the next stance at such a
foothold (0.4 m off the CoM line after the lateral push) saturated the normal force and rolled
the body by 30°. So, in stance, the stack re-evaluates the foothold at ``planner_rate`` from
the **predicted lift-off state**: sagittal and vertical from the stance plan, lateral state and
orientation from the last MPC prediction at the planned lift-off. At touchdown the nominal
foothold comes from planners that accept ``stance_plan`` and ``time_to_liftoff`` with the new
plan; in flight from the measured state.

What a tick returns
-------------------
The :class:`WBCCommand` carries: the stance flags (the stance foot until its plan is over and
the CoM rises), the MPC's forces for the current instant (the step of the last solution that
contains it, zero for swing feet), the MPC's predicted CoM position and velocity interpolated
at the current instant, the feedforward CoM acceleration ΣF/m − g, the MPC's predicted
orientation and angular velocity with the SRB angular acceleration its forces produce (a level
reference instead made the WBC correct pitch in stance with forces the MPC had not planned, and
the pitch rate carried into the flight), and foot targets: the contact point for a stance foot,
the foothold for a swing foot (at ``swing_clearance`` while the CoM rises, descending so that it
meets the ground when the CoM reaches the touchdown height), and for the foot that waits for its
turn its lift-off point, kept ``waiting_foot_margin`` to its own side of the next foothold.

Heading and lateral speed (decisions; the paper runs straight ahead)
--------------------------------------------------------------------
Everything runs in the frame of the **heading reference** ψ_ref (e = (cos ψ, sin ψ, 0) forward,
n = (-sin ψ, cos ψ, 0) lateral; :meth:`LocomotionStack.reference`): it moves with the command's
yaw rate (a feed-forward; a yaw-rate scenario's heading is that rate's integral) and closes any
remaining gap to the commanded heading on a trapezoidal profile of at most
``max_heading_rate`` (1 rad/s) and ``max_heading_acceleration`` (2 rad/s²): a 45° step is turned
through in 1.3 s. A point foot turns the body only through the stance forces' moment; a step
handed on unfiltered asked for a yaw the stances could not make and the MPC then overshot.

* The stance planner plans in the touchdown's sagittal plane (along e at touchdown).
* The foothold planner is asked in the frame of the heading the reference will have at the
  predicted touchdown (the last foothold's time to touchdown): while turning at 0.5 rad/s that
  is 0.05-0.15 rad ahead of now, and with the frame of now the flight velocity lagged the
  heading by 0.04 rad on average (MuJoCo, measured across the heading, -0.023 m/s at 0.6 m/s).
  The lateral rule puts the foot half a stance sweep ahead for the commanded lateral speed and
  keeps its reference line through heading changes (its docstring).
* The MPC tracks the yaw ψ_ref + ψ̇ (t - t0) (unwrapped to within π of the measured yaw) and the
  yaw rate ψ̇, and the lateral velocity command; while turning its CoM references curve: a node
  reached after turning by Δψ lies along the chord, Δψ/2 off the heading, and its velocity is
  turned by Δψ, so the stance forces carry the centripetal acceleration v ψ̇ (0.3 m/s² in the
  1.2 m circle at 0.6 m/s).
* The running line (``lateral_reference="line"``) moves sideways at the lateral speed and pivots
  with the heading about the point abreast of the CoM.
* **Running sideways crosses the legs.** A constant lateral speed v_y needs each foot under the
  middle of its stance's lateral sweep, so successive footholds lie v_y (T_stance + T_flight)
  apart along n, 0.09 m at 0.3 m/s: the trailing foot lands 0.07-0.09 m *past* the stance
  foot, toward the side it moves to. Cutting straight across, its leg hit the stance leg (the
  legs collide in both engines): the foot came down late, the CoM 2.5 cm below the planned
  touchdown height at -0.98 m/s instead of -0.70 m/s, the leg vertical instead of 0.11 rad ahead,
  and the forward flight speed alternated 0.59/0.75 m/s (the lateral one 0.25/0.34 m/s). So a
  swing foot whose foothold lies past the stance foot's line (toward the stance foot's side)
  keeps ``swing_pass_margin`` (0.04 m) to its own side of the stance foot until it is
  ``swing_pass_ahead`` (0.03 m) ahead of it, then crosses in front: every flight 1.5 s after a
  ±0.3 m/s step was then within 0.03 m/s of both commands on both backends. In straight
  running each foothold lies on its own side of the other foot (about 0.03 m apart) and the
  rule does not act. (Acting already within 0.04 m of the stance foot's line, it also moved
  straight-running swings and cost the blind ±3 cm steps on PyBullet 0.003 m/s, past 0.1 m/s.)

Disturbances
------------
In flight only gravity acts on the CoM: a measured velocity jump of more than
``disturbance_threshold`` (0.1 m/s) is a push, and the foothold planner and the MPC run at once
instead of at their next 30 Hz slot (after the 6.5 N·s lateral push the touchdown comes 0.1 s
later, and up to 33 ms of waiting decided whether the foot could reach far enough).

Failures
--------
A plugin that *declares* a failure is worked around and recorded in :attr:`LocomotionStack.faults`
(the runner turns each into a non-fatal :class:`~flatslip.core.events.RunEvent`): a stance or
foothold planner raising :class:`~flatslip.core.errors.FlatslipError` (e.g. ``SolverError``)
keeps the previous plan or foothold; an MPC returning ``ok=False`` has its own fallback used
(``srb_convex``: the previous solution shifted), one raising ``SolverError`` keeps the previous
solution (fatal on the very first solve, when there is none). A plugin that breaks its contract
(any other exception, non-finite values, wrong shapes or types) raises
:class:`~flatslip.core.errors.PluginError` naming its layer, and the runner stops the run.
"""

from __future__ import annotations

import functools
import math
import struct
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.linalg import lapack as _lapack

from flatslip.core.control.kernels import command_references
from flatslip.core.errors import FlatslipError, InvalidInputError, PluginError, SolverError, check_output
from flatslip.core.events import Phase, RunEvent
from flatslip.core.interfaces import MPC, FootholdPlanner, StancePlanner
from flatslip.core.numerics.jit import lapack_int
from flatslip.core.numerics.so3 import dot3
from flatslip.core.numerics.srb import NX, SRBParams, reference_rows
from flatslip.core.terrain import LevelGround
from flatslip.core.types import (
    COMMAND_APEX_RANGE,
    CentroidalState,
    Foothold,
    GaitCommand,
    MPCProblem,
    MPCSolution,
    SagittalState,
    StancePlan,
    WBCCommand,
    maker,
    replaced,
)

FLIGHT, LEFT_STANCE, RIGHT_STANCE = Phase.FLIGHT, Phase.LEFT_STANCE, Phase.RIGHT_STANCE

#: ``WBCCommand(...)`` with every field named (flatslip.core.types.maker; every tick).
_wbc_command = maker(WBCCommand)

#: command_references' arguments that _command converts to float64 C-contiguous arrays when the
#: kernel does not take them as they are: the solution, its grid, the stance points, the
#: inertia, the CoM, its velocity, the feet, the foothold and the estimate's joint q and qd.
_CONVERTED = (0, 1, 2, 9, 10, 13, 14, 15, 17, 35, 36)

#: A zero 3-vector for command_references' foothold without one and its hips without a reach
#: limit (the kernel only reads them; writable, as its signature takes).
_ZERO3 = np.zeros(3)


class SwingShaper(Protocol):
    """What :meth:`LocomotionStack.tick` asks of the full-body controller that shapes its swing
    feet (:class:`~flatslip.core.control.controller.RunningController`; internal, not a plugin
    interface): its early release and swing shaping run in the compiled call that makes the
    stack's command (:func:`~flatslip.core.control.kernels.command_references`), so the command
    is built once per tick with its final rows."""

    def swing_args(self) -> tuple:
        """This tick's arguments of ``command_references`` from ``release_on`` to ``flags`` (the
        controller's arrays, which the kernel updates: its swing bookkeeping, the lift-off
        points, the last references, the final flags)."""
        ...

    def release_flags(self, state: CentroidalState, stance: list[bool]) -> list[bool]:
        """The stance flags (left, right) after the early release, decided in Python (known
        terrain, where the stack computes the targets itself); records each release."""
        ...

    def record_release(self, t: float, flags: np.ndarray) -> None:
        """Record the releases the kernel decided at ``t`` (s): ``flags[2 + foot]``."""
        ...


#: Blind: a touchdown's contact height within this of z = 0 is flat ground, m (the contact
#: point is measured up to about 1 mm above or below the flat floor; a step is centimetres).
BLIND_LEVEL_DEADBAND = 0.005

@dataclass
class LocomotionConfig:
    """Parameters of the planning stack (SI units).

    Attributes:
        horizon: MPC horizon in s.
        mpc_dt: Longest MPC step in s (phases are split into equal steps no longer than it).
        mpc_rate: MPC re-solve rate in Hz (plus every contact event).
        planner_rate: Foothold re-evaluation rate in flight, Hz.
        ground_tol: Contact point height counted as touching the ground, m.
        min_phase: Shortest stance or flight before the next event is accepted, s (debounce).
        stance_extension: Stance added to the MPC schedule when the plan is over but the CoM
            still descends, s.
        swing_clearance: Swing-foot height while the CoM rises, m.
        fz_max: Upper bound of a foot's normal force in the MPC, N.
        mu: Friction coefficient used by the MPC.
        rest_length: Leg length at touchdown in m; None takes the stance planner's l0.
        waiting_foot_margin: Least lateral distance, m, by which the foot that waits for its
            turn (it has just lifted off) keeps to its own side of the next foothold.
        disturbance_threshold: CoM velocity change in flight beyond the ballistic one, m/s, that
            triggers the foothold planner and the MPC at once (a push).
        lateral_reference: The MPC's constant lateral CoM reference: ``"current"`` (the CoM's
            lateral position when the MPC is solved) or ``"line"`` (the running line).
        crossover_limit: How far past the CoM's predicted touchdown position, m, toward the
            other foot's side, the next foot may be asked to land before the foot on that side
            steps instead (two stances on one foot; module docstring, "Lateral balance").
            None always alternates.
        touchdown_compression_tol: Sagittal leg shortfall at touchdown, m, beyond which a
            touchdown with the whole (3D) leg at l0 or longer is planned from the sagittal leg
            at l0 (``LocomotionStack._touchdown``).
        stance_disturbance_threshold: CoM velocity change in stance beyond the one the
            commanded forces explain, m/s, that replans the rest of the stance from the
            measured state (a push; :meth:`LocomotionStack._replan_stance`).
        max_heading_rate: Fastest the heading reference turns toward a commanded heading
            beyond the command's own yaw rate, rad/s (module docstring, "Heading and lateral
            speed"); None follows a heading step at once.
        max_heading_acceleration: Largest change of that extra turning rate, rad/s².
        swing_pass_margin: Least lateral distance, m, by which a swing foot whose foothold lies
            past the stance foot keeps to its own side of the stance foot until it is
            ``swing_pass_ahead`` ahead of it (module docstring, "Heading and lateral speed");
            None lets it cut straight across.
        swing_pass_ahead: How far ahead of the stance foot, m, along the heading, the swing
            foot may cross to its foothold.
        rise_lookahead: Known terrain: how far beyond one nominal step ahead of a stance foot,
            m, a step up makes that stance the one that jumps onto it
            (:meth:`LocomotionStack._stance_command_at`; the foothold planner's clearance
            behind a step's face); None looks one nominal step ahead only.
        late_touchdown_margin: How far below the planned touchdown height, m, the falling CoM
            may come in flight before the swing foot moves on with it (a late touchdown: the
            ground is lower than assumed; :meth:`LocomotionStack._late_touchdown`); None holds
            the foot at its foothold.
        rise_edge: How much higher the ground there must be than one nominal step ahead, m,
            to count as a step (a 10° slope rises 1.8 cm over 0.1 m).
    """

    horizon: float = 0.4
    mpc_dt: float = 0.025
    mpc_rate: float = 30.0
    planner_rate: float = 30.0
    ground_tol: float = 0.001
    min_phase: float = 0.03
    stance_extension: float = 0.05
    swing_clearance: float = 0.05
    fz_max: float = 400.0
    mu: float = 0.6
    rest_length: float | None = None
    lateral_reference: str = "current"
    waiting_foot_margin: float = 0.07
    disturbance_threshold: float = 0.1
    crossover_limit: float | None = 0.09
    touchdown_compression_tol: float = 0.003
    stance_disturbance_threshold: float = 0.3
    max_heading_rate: float | None = 1.0
    max_heading_acceleration: float = 2.0
    swing_pass_margin: float | None = 0.04
    swing_pass_ahead: float = 0.03
    rise_lookahead: float | None = 0.10
    late_touchdown_margin: float | None = 0.015
    rise_edge: float = 0.025


class ModeOrganizer:
    """Phase sequencing with the paper's lift-off (9) and touchdown (10) criteria.

    Attributes:
        phase: ``FLIGHT`` (0), ``LEFT_STANCE`` (1) or ``RIGHT_STANCE`` (2).
        t_event: Time of the last transition, s.
    """

    def __init__(self, ground_tol: float = 0.001, min_phase: float = 0.03):
        self.ground_tol = float(ground_tol)
        self.min_phase = float(min_phase)
        self.phase = FLIGHT
        self.t_event = -math.inf
        #: The known ground (a :class:`~flatslip.core.terrain.HeightMap`), or None: z = 0.
        self.terrain = None

    @property
    def stance_foot(self) -> int | None:
        """The foot in stance (0 left, 1 right) or None in flight."""
        return None if self.phase == FLIGHT else self.phase - 1

    def on_ground(self, state: CentroidalState) -> np.ndarray:
        """Which feet touch the ground, (2,) bool: the contact flag, or the contact point within
        ``ground_tol`` of the ground (z = 0 blind, the known ground's height with a terrain)."""
        feet = np.asarray(state.foot_pos)
        if self.terrain is None:
            return np.asarray(state.contact, bool) | (feet[:, 2] <= self.ground_tol)
        ground = self.terrain.height(feet[:, 0], feet[:, 1])
        return np.asarray(state.contact, bool) | (feet[:, 2] <= ground + self.ground_tol)

    def _ground_flags(self, state: CentroidalState) -> list[bool]:
        """:meth:`on_ground` as two Python bools (every tick: the same comparisons on the same
        floats, without four numpy calls on two elements)."""
        if self.terrain is not None:
            return self.on_ground(state).tolist()
        c0, c1 = np.asarray(state.contact, bool).tolist()
        (_, _, z0), (_, _, z1) = np.asarray(state.foot_pos).tolist()
        tol = self.ground_tol
        return [c0 or z0 <= tol, c1 or z1 <= tol]

    def reset(self, state: CentroidalState) -> None:
        """Initial phase from the state: stance of a foot on the ground, else flight."""
        ground = self.on_ground(state)
        self.phase = FLIGHT if not ground.any() else (LEFT_STANCE if ground[0] else RIGHT_STANCE)
        self.t_event = state.t

    def update(self, state: CentroidalState, stance_over: bool = False) -> tuple[str, int] | None:
        """Advance the phase; returns ``("touchdown", foot)``, ``("liftoff", foot)`` or None.

        ``stance_over``: the current stance has outlasted its plan. Then the other foot
        landing while the CoM falls is a touchdown even though the stance foot has not left
        the ground (after a sideways push the stance foot, at the end of its reach, dragged
        on the ground while the CoM fell past it: without this the stance never ended and the
        other foot, kept at clearance for a flight that never came, never caught the fall).
        """
        if state.t - self.t_event < self.min_phase:
            return None
        ground = self._ground_flags(state)
        vz = float(state.com_vel[2])
        if self.phase == FLIGHT:
            if vz < 0.0 and (ground[0] or ground[1]):
                foot = 0 if ground[0] else 1  # np.argmax: the first foot on the ground
                self.phase, self.t_event = foot + 1, state.t
                return ("touchdown", foot)
        elif stance_over and vz < 0.0 and ground[2 - self.phase]:
            foot = 2 - self.phase
            self.phase, self.t_event = foot + 1, state.t
            return ("touchdown", foot)
        elif not (ground[0] or ground[1]) and vz > 0.0:
            foot = self.phase - 1
            self.phase, self.t_event = FLIGHT, state.t
            return ("liftoff", foot)
        return None


@dataclass
class _Segment:
    """A predicted phase of the horizon: [t0, t1) in absolute time."""

    t0: float
    t1: float
    foot: int | None  # stance foot, None in flight
    foot_pos: np.ndarray | None = None  # world contact point of the stance foot
    plan: StancePlan | None = None
    t_td: float = 0.0  # touchdown time of that stance (plan time origin)
    start: np.ndarray | None = None  # flight: world CoM state (p (3,), v (3,)) at t0


@dataclass
class StackTimings:
    """Compute time per layer in s, one entry per call."""

    stance_planner: list = field(default_factory=list)
    foothold_planner: list = field(default_factory=list)
    mpc: list = field(default_factory=list)
    tick: list = field(default_factory=list)

    def as_dict(self) -> dict[str, list[float]]:
        return {"stance_planner": self.stance_planner, "foothold_planner": self.foothold_planner,
                "mpc": self.mpc, "tick": self.tick}


class LocomotionStack:
    """Mode organizer, stance and foothold planning, MPC references and the MPC (Fig. 2).

    Args:
        stance_planner: A :class:`StancePlanner` (``flat_slip``).
        foothold_planner: A :class:`FootholdPlanner` (``flat_slip_value`` or ``raibert``).
        mpc: An :class:`MPC` (``srb_convex``).
        srb: Mass properties for the MPC problem.
        config: Stack parameters.
    """

    def __init__(self, stance_planner: StancePlanner, foothold_planner: FootholdPlanner, mpc: MPC,
                 srb: SRBParams | None = None, config: LocomotionConfig | None = None):
        self.stance_planner = stance_planner
        self.foothold_planner = foothold_planner
        self.mpc = mpc
        self.srb = srb or SRBParams()
        self.config = config or LocomotionConfig()
        l0 = self.config.rest_length
        self.rest_length = float(l0 if l0 is not None else stance_planner.params.rest_length)
        self.organizer = ModeOrganizer(self.config.ground_tol, self.config.min_phase)
        self.timings = StackTimings()
        self.events: list[tuple[float, str, int]] = []
        self.mpc_failures = 0
        self.planner_failures = 0
        #: Declared plugin failures worked around (module docstring, "Failures"), as
        #: :class:`~flatslip.core.events.RunEvent` s; :meth:`drain_faults` empties it.
        self.faults: list[RunEvent] = []
        # _command's scratch (command_references): the 3x3 system, and dgesv's matrix and pivots.
        self._I_world, self._rhs, self._lu = np.empty((3, 3)), np.empty(3), np.empty((3, 3))
        self._pivots = np.empty(3, dtype=lapack_int)
        # command_references' shaping arguments without a SwingShaper (none is read but the final
        # flags it writes; the arrays are scratch of the right shapes).
        self._no_swing = (False, np.zeros(1), np.zeros(1), 0, 0, np.zeros(1), 1.0, 0.0, np.zeros(8), 0.0, 0.0, math.nan,
                          2.0, 3.0, np.zeros((2, 3)), _ZERO3, _ZERO3, -1.0, 0.0, 0.0, 0.0, np.zeros((2, 2, 3)),
                          np.zeros(4, bool))
        self._reset_fields()

    #: The known ground (:meth:`set_terrain`), or None: blind.
    terrain = None
    #: Blind: the height of the level ground assumed, m (the last touchdown's, see
    #: :meth:`_level_blind_ground`).
    blind_level = 0.0

    def set_terrain(self, terrain) -> None:
        """Plan on known ground: a :class:`~flatslip.core.terrain.HeightMap`, or None (blind).

        With a terrain the organizer's contact height, the touchdown height of the swing foot
        and the MPC's flight are measured from the ground under the foothold, the swing
        clearance from the higher of the ground under the foot and under its foothold, and
        the foothold planner is told the terrain (:meth:`FootholdPlanner.set_terrain`).

        Blind, the planning takes the ground as level at the last touchdown's height
        (:meth:`_level_blind_ground`); on flat ground that is z = 0 and every figure is the
        flat-ground one, exactly. The organizer's contact height stays z = 0 blind: a level
        from a raised touchdown would declare the next touchdown while a foot stepping down
        is still in the air."""
        self.terrain = terrain
        self.blind_level = 0.0
        self.organizer.terrain = terrain
        self.foothold_planner.set_terrain(terrain)

    def ground_under(self, point) -> float:
        """Ground height under world ``point`` (x, y, ...) the planning assumes, m: the known
        terrain's, or blind the level of the last touchdown (0.0 on flat ground)."""
        if self.terrain is None:
            return self.blind_level
        return float(self.terrain.height(float(point[0]), float(point[1])))

    def _level_blind_ground(self, contact_z: float) -> None:
        """Blind: take the ground as level at ``contact_z`` (the touchdown's contact height, m)
        from now on, or at z = 0 within :data:`BLIND_LEVEL_DEADBAND` of it (the scatter of the
        contact height on flat ground), which keeps flat-ground runs exactly as they were.

        Why (measured, 0.6 m/s over +3 cm steps, MuJoCo): planning a raised stretch as if the
        ground were at z = 0 put every flight there 0.1 m/s slow (0.48-0.52 m/s), the foothold
        planner's flight being 3 cm higher above the ground than it is."""
        if self.terrain is not None:
            return
        level = float(contact_z) if abs(contact_z) > BLIND_LEVEL_DEADBAND else 0.0
        if level != self.blind_level:
            self.blind_level = level
            self.foothold_planner.set_terrain(None if level == 0.0 else LevelGround(level))

    def _over_known_ground(self, foot: np.ndarray, target: np.ndarray) -> np.ndarray:
        """A swing target that clears the known ground between ``foot`` and ``target`` (world,
        m): while the foot is below the highest ground on the straight path to the target plus
        half the swing clearance, it rises where it is instead of moving toward the target.

        Measured (0.6 m/s, +8 cm steps, MuJoCo): a foot swinging from 8 cm before a step's
        face to its foothold on top rose from 6 to 12 cm while it moved 23 cm forward and hit
        the step's corner."""
        s = np.linspace(0.0, 1.0, 11)
        path = foot[None, :2] + s[:, None] * (target[None, :2] - foot[None, :2])
        highest = float(np.max(self.terrain.height(path[:, 0], path[:, 1])))
        ground_here = self.ground_under(foot)
        if highest - ground_here > self.config.ground_tol and foot[2] < highest + 0.5 * self.config.swing_clearance:
            target = target.copy()
            target[:2] = foot[:2]
            target[2] = max(target[2], highest + self.config.swing_clearance)
        return target

    def _late_touchdown(self, state: CentroidalState, target: np.ndarray, margin: float) -> np.ndarray:
        """The swing target of a touchdown that is late: once the falling CoM is more than
        ``margin`` (m) below the planned touchdown height over the ground assumed at the
        foothold, the ground is lower than assumed, and the foot moves on with the CoM's
        horizontal velocity from that instant, so that it lands at the planned touchdown angle
        instead of under the CoM (decision; the paper is flat-ground only).

        Measured (0.6 m/s blind over -3 cm steps): with the foot held at its foothold the CoM
        fell 3 cm further, 2 cm forward, and landed with the leg nearly vertical; the stance
        braked too little and the flight after it was 0.69-0.70 m/s."""
        h_late = self._touchdown_height() + self._foothold_ground() - margin
        z, vz = float(state.com_pos[2]), float(state.com_vel[2])
        if vz >= 0.0 or z >= h_late:
            return target
        g = self.srb.gravity
        # Ballistic back in time to the instant the CoM was at h_late.
        dt = (-vz - math.sqrt(max(vz * vz - 2.0 * g * (h_late - z), 0.0))) / g
        target = target.copy()
        target[0] += float(state.com_vel[0]) * dt
        target[1] += float(state.com_vel[1]) * dt
        return target

    def _stance_command(self, command: GaitCommand, foot: int) -> GaitCommand:
        """The command a stance of ``foot`` is planned for (:meth:`_stance_command_at` its
        contact point)."""
        return self._stance_command_at(command, self.stance_pos[foot])

    def _stance_command_at(self, command: GaitCommand, here: np.ndarray) -> GaitCommand:
        """The command a stance with its foot at world ``here`` (m) is planned for: on known
        ground rising ahead (by the ground one nominal step ahead of the stance foot), the apex
        raised by the rise, so that the flight's apex above the next foothold's ground is the
        commanded one (within ``COMMAND_APEX_RANGE``).

        Measured (0.6 m/s, +8 cm steps, MuJoCo): with the apex kept over the stance foot, the
        flight onto the step was 8 cm short of height, its touchdown came early and short, and
        the foothold past the step's edge needed a stride twice the nominal one: flights of
        1.1, 0.08 and 1.0 m/s around each step. Blind, the command is unchanged.

        **The stance before a step up** (decision; the paper is flat-ground only): when the
        ground ``rise_lookahead`` beyond that nominal step lies higher than at the step by
        more than ``rise_edge`` (an edge, not a slope), this stance is the one that jumps:
        its apex is raised by the ground there. Otherwise the next foothold would land within
        the foothold planner's clearance behind the step's face (10 cm, kept for the shin)
        and be moved back, and the stance there, with the CoM already ahead of the foot,
        turned its raised thrust forward: measured (0.6 m/s, +8 cm steps with the map, 10 s)
        the flight onto each step was 0.95-1.18 m/s, the worst 0.573 (MuJoCo) and 0.583 m/s
        (PyBullet) off the command; jumping one stance earlier, 0.091 and 0.093 m/s."""
        if self.terrain is None:
            return command
        e, _ = self._axes(command)
        lo = self.stance_planner.target(command)
        step_time = self.stance_planner.nominal_stance_time(command) + 2.0 * max(lo.zd, 0.0) / self.srb.gravity
        stride = command.speed * step_time
        rise = self.ground_under(here + stride * e) - self.ground_under(here)
        ahead = self.config.rise_lookahead
        if ahead is not None:
            # A step up just beyond the next foothold: jump now (docstring).
            far = self.ground_under(here + (stride + ahead) * e) - self.ground_under(here)
            if far - rise > self.config.rise_edge:
                rise = far
        if rise <= 0.0:
            return command
        return replaced(command, apex_height=min(command.apex_height + rise, COMMAND_APEX_RANGE[1]))

    def _foothold_ground(self) -> float:
        return self.blind_level if self.foothold is None else self.ground_under(self.foothold.position)

    def _reset_fields(self) -> None:
        self.plan: StancePlan | None = None
        self.t_touchdown = 0.0
        self.stance_pos = np.zeros((2, 3))
        self.foothold: Foothold | None = None
        self.next_foot = 0
        #: The running line: its lateral position along the heading frame's n, m (kept from tick
        #: to tick only with ``lateral_reference="line"``, its only reader; else where reset put it).
        self.y_line = 0.0
        self._y_ref = 0.0
        #: The heading reference the planners and the MPC follow, rad (module docstring,
        #: "Heading and lateral speed"), and its rate of change at the last tick, rad/s.
        self.heading_reference = 0.0
        self.heading_rate = 0.0
        self._catch_up_rate = 0.0  # the rate beyond the command's, rad/s
        self.solution: MPCSolution | None = None
        self.solution_grid = np.zeros(1)
        self.t_solution = -math.inf
        self.t_foothold = -math.inf
        self._next_plan: tuple[tuple, StancePlan] | None = None
        self._next_plan_exact: tuple[tuple, StancePlan] | None = None
        self._t_last_tick: float | None = None
        self._last_flight_velocity: tuple[float, list[float]] | None = None
        self._same_foot = False
        self._last_stance_velocity: tuple[float, list[float], list[float]] | None = None
        #: ΣF/m - g of the last command, m/s² (3 floats).
        self._last_forces_acc = [0.0, 0.0, -self.srb.gravity]
        self._ref_key: bytes | object | None = None  # reference(): the key and the command of the last tick
        self._ref: GaitCommand | None = None
        self._ref_src: tuple = (None, math.nan, math.nan)  # reference(): (command, heading, rate) of _ref
        self._fh_cache: tuple[Foothold, np.ndarray] | None = None  # _foothold_array(): the last one
        #: Times of the stance plans made again from the measured state after a push in stance.
        self.stance_replans: list[float] = []
        #: (t, foot) of every decision to step again with the foot that was last in stance.
        self.same_foot_steps: list[tuple[float, int]] = []

    # -- failures ---------------------------------------------------------------------------
    def _fault(self, t: float, layer: str, exc: BaseException | None, fallback: str,
               kind: str = "solver_failure") -> None:
        what = f"{type(exc).__name__}: {exc}; " if exc is not None else ""
        self.faults.append(RunEvent(float(t), layer, kind, f"{what}{fallback}", False))

    def drain_faults(self) -> list[RunEvent]:
        """The faults recorded since the last call (and forget them)."""
        out, self.faults = self.faults, []
        return out

    def _planner_call(self, layer: str, t: float, fallback: str, call, *args, count: bool = True):
        """``call(*args)``, a planner plugin's call with its output checks, under the stack's
        failure rules (module docstring, "Failures"): a :class:`PluginError` (a broken contract)
        propagates; a declared failure (a :class:`FlatslipError` such as ``SolverError``) is
        recorded as a fault at time ``t`` (s) saying what stands in (``fallback``), counted in
        ``planner_failures`` when ``count``, and returns None; any other exception becomes a
        :class:`PluginError` of ``layer``. Calls that succeed return the checked output (never
        None), at the cost of one Python call (these run at events and at 30 Hz)."""
        try:
            return call(*args)
        except PluginError:
            raise
        except FlatslipError as exc:
            if count:
                self.planner_failures += 1
            self._fault(t, layer, exc, fallback)
            return None
        except Exception as exc:
            raise _plugin_exception(layer, exc) from exc

    def _stance_plan(self, td: SagittalState, command: GaitCommand, foot: int | None = None) -> StancePlan:
        """The stance planner's checked plan from ``td``, for the command of a stance of ``foot``
        (:meth:`_stance_command`; None: ``command`` as it is)."""
        if foot is not None:
            command = self._stance_command(command, foot)
        return self._checked_plan(self.stance_planner.plan(td, command))

    def _checked_plan(self, plan) -> StancePlan:
        if not isinstance(plan, StancePlan):
            raise PluginError("stance_planner", "bad_shape",
                              f"plan() returned {type(plan).__name__}; expected a StancePlan")
        duration = check_output("stance_planner", "StancePlan.duration", plan.duration, ())
        if duration <= 0:
            raise PluginError("stance_planner", "non_finite", f"plan() returned a duration of {duration} s; expected > 0")
        lo = plan.liftoff
        if not all(type(v) is float and math.isfinite(v) for v in (lo.x, lo.z, lo.xd, lo.zd)):
            check_output("stance_planner", "StancePlan.liftoff", [lo.x, lo.z, lo.xd, lo.zd], (4,))
        k = np.asarray(plan.t).shape
        for name, value in (("t", plan.t), ("x", plan.x), ("z", plan.z), ("xd", plan.xd), ("zd", plan.zd)):
            checked_array("stance_planner", f"StancePlan.{name}", value, k)  # check_output, with a fast path
        return plan

    # -- helpers --------------------------------------------------------------------------
    @staticmethod
    def _axes(command: GaitCommand) -> tuple[np.ndarray, np.ndarray]:
        h = float(command.heading)
        # The sign of a zero heading is part of the key: sin(-0.0) is -0.0.
        return _running_axes(h, math.copysign(1.0, h))

    @property
    def phase(self) -> Phase:
        """The gait phase (flight, left or right stance)."""
        return self.organizer.phase

    def reference(self, state: CentroidalState, command: GaitCommand) -> GaitCommand:
        """The command the planners and the MPC follow at ``state``: ``command`` with the heading
        reference (module docstring, "Heading and lateral speed"); advances that reference and
        the running line to ``state.t``."""
        cfg = self.config
        dt = 0.0 if self._t_last_tick is None else max(state.t - self._t_last_tick, 0.0)
        previous = self.heading_reference
        if self._t_last_tick is None:
            self.heading_reference = float(command.heading)
        else:
            # Feed the command's own rate forward, and close the rest of the gap on a
            # trapezoidal profile: at most max_heading_rate, accelerating and braking at
            # max_heading_acceleration (a heading step becomes a turn the feet can follow, and
            # that ends without a jump in yaw rate the stance forces cannot stop at once).
            ahead = previous + command.yaw_rate * dt
            gap = float(command.heading) - ahead
            limit, acc = cfg.max_heading_rate, cfg.max_heading_acceleration
            if limit is None:
                step = gap
            else:
                wanted = math.copysign(min(limit, math.sqrt(2.0 * acc * abs(gap))), gap)
                rate = self._catch_up_rate
                rate += min(max(wanted - rate, -acc * dt), acc * dt)
                step = rate * dt
                if abs(step) > abs(gap) or step * gap < 0.0:
                    step, rate = gap, 0.0  # arrived (or overshot by one tick): hold the command
                self._catch_up_rate = rate
            self.heading_reference = ahead + step
        self.heading_rate = (self.heading_reference - previous) / dt if dt > 0 else float(command.yaw_rate)
        # The same command as the last tick's (bit for bit) reuses its reference: a frozen
        # GaitCommand, never changed, so sharing it is safe, and most ticks build none.
        href, hrate = self.heading_reference, self.heading_rate
        src = self._ref_src
        if (command is src[0] and href == src[1] and hrate == src[2] and self._ref is not None
                and (href != 0.0 or math.copysign(1.0, href) == math.copysign(1.0, src[1]))
                and (hrate != 0.0 or math.copysign(1.0, hrate) == math.copysign(1.0, src[2]))):
            ref = self._ref  # the same command object and floats: no key to pack
        else:
            self._ref_src = (command, href, hrate)
            key = command_key(command, href, hrate)
            if key == self._ref_key and type(command) is type(self._ref):
                ref = self._ref
            else:
                ref = replaced(command, heading=href, yaw_rate=hrate)
                self._ref_key, self._ref = key, ref
        if self._t_last_tick is not None and cfg.lateral_reference == "line":
            # The running line moves sideways at the lateral speed and pivots with the heading
            # about the point abreast of the CoM (as the lateral rule's line does). Only the
            # MPC's "line" reference reads it (build_problem): with "current" it is not kept.
            c = np.asarray(state.com_pos, float).tolist()
            _, n_old = _axes_floats(previous)
            _, n_new = _axes_floats(float(ref.heading))
            offset = dot3(c, n_old) - (self.y_line + command.lateral_speed * dt)
            self.y_line = dot3(c, n_new) - offset
        self._t_last_tick = state.t
        return ref

    def _foothold_command(self, state: CentroidalState, command: GaitCommand) -> GaitCommand:
        """The command for a foothold query: while turning, the heading the reference will have
        at the predicted touchdown (module docstring, "Heading and lateral speed")."""
        if command.yaw_rate == 0.0:
            return command
        lead = 0.0
        fh = self.foothold
        if fh is not None and math.isfinite(fh.time_to_touchdown):
            lead = min(max(fh.time_to_touchdown - (state.t - self.t_foothold), 0.0), 0.5)
        return replaced(command, heading=command.heading + command.yaw_rate * lead)

    def reset(self, state: CentroidalState, command: GaitCommand) -> None:
        """Start from ``state``: phase from the feet, running line through the CoM."""
        self._reset_fields()
        command = self.reference(state, command)
        self.foothold_planner.reset()
        if self.terrain is None and self.blind_level != 0.0:  # a new run starts on unknown ground
            self.blind_level = 0.0
            self.foothold_planner.set_terrain(None)
        self.organizer.reset(state)
        _, n = self._axes(command)
        self.y_line = float(np.dot(state.com_pos, n))
        foot = self.organizer.stance_foot
        if foot is None:
            self.next_foot = 0
            self._update_foothold(state, command)
        else:
            self._touchdown(state, command, foot)
        self._solve_mpc(state, command)

    def _sagittal(self, p, v, foot_pos, command) -> SagittalState:
        e, _ = self._axes(command)
        d = np.asarray(p) - np.asarray(foot_pos)
        return SagittalState(float(d @ e), float(d[2]), float(np.dot(v, e)), float(v[2]))

    def _touchdown(self, state: CentroidalState, command: GaitCommand, foot: int) -> None:
        self.t_touchdown = state.t
        self.stance_pos[foot] = np.asarray(state.foot_pos[foot], float)
        self._level_blind_ground(self.stance_pos[foot][2])
        self.next_foot = 1 - foot
        self._same_foot = False
        td = self._sagittal(state.com_pos, state.com_vel, self.stance_pos[foot], command)
        if math.hypot(td.x, td.z) > self.rest_length:
            # The foot met the ground while the sagittal leg was still longer than l0 (0.6 mm
            # at the first touchdown after some lateral pushes): not yet a stance state for the
            # stance planner. A SLIP leg carries no force until it is as short as l0, so the
            # stance starts where the CoM, flying on, gets there; that state is planned and the
            # plan's time origin is that instant (evaluate() holds the touchdown state before).
            start = np.concatenate([state.com_pos, state.com_vel]).astype(float)
            tau = time_to_leg_length(start, self.stance_pos[foot], self._axes(command)[0], self.rest_length,
                                     self.srb.gravity)
            if tau is not None:
                g = self.srb.gravity
                p = start[:3] + start[3:] * tau + np.array([0.0, 0.0, -0.5 * g * tau * tau])
                v = start[3:] + np.array([0.0, 0.0, -g * tau])
                td = self._sagittal(p, v, self.stance_pos[foot], command)
                self.t_touchdown = state.t + tau
        elif (math.hypot(td.x, td.z) < self.rest_length - self.config.touchdown_compression_tol
              and float(np.linalg.norm(np.asarray(state.com_pos) - self.stance_pos[foot])) >= self.rest_length):
            # The foot met the ground with the sagittal leg already shorter than l0. The SLIP
            # leg's spring is the whole leg, lateral offset included: after a sideways step
            # (0.18 m to the side after the lateral push) the foot lands with the 3D leg at
            # or beyond l0 while its sagittal projection is 1-2 cm short, and a plan from that
            # state starts with the spring compressed: a force step the robot cannot make
            # at touchdown (all three leg joints saturated, the base pitched 23 deg in 20 ms).
            # A contact carries no force when it begins, so when the whole leg is at least l0
            # the stance is planned from the sagittal leg at l0 (the CoM state scaled along
            # the leg, the velocity kept). Sagittal legs up to ``touchdown_compression_tol``
            # short are the contact height's measurement scatter and planned as they are.
            scale = self.rest_length / max(math.hypot(td.x, td.z), 1e-9)
            td = SagittalState(td.x * scale, td.z * scale, td.xd, td.zd)
        t0 = time.perf_counter()
        plan = self._planner_call("stance_planner", state.t, "the previous stance plan is kept", self._stance_plan,
                                  td, command, foot)
        if plan is not None:
            self.plan = plan
        self.timings.stance_planner.append(time.perf_counter() - t0)
        self._update_foothold(state, command)

    def _flight_disturbed(self, state: CentroidalState) -> bool:
        """True when, in flight, the CoM velocity left its ballistic course since the last tick.

        In flight nothing but gravity acts on the CoM, so a velocity change of more than
        ``disturbance_threshold`` is an external impulse (a push). The foothold planner and the
        MPC then run at once instead of at their next 30 Hz slot: after the paper's 6.5 N·s
        lateral push the first touchdown comes 0.1 s later, and up to 33 ms of waiting decided
        whether the swing foot could still reach far enough.
        """
        previous, self._last_flight_velocity = self._last_flight_velocity, None
        if self.organizer.phase != FLIGHT:
            return False
        v = np.asarray(state.com_vel, float).tolist()
        self._last_flight_velocity = (state.t, v)
        if previous is None:
            return False
        t0, (ax, ay, az) = previous
        # v - (v0 - (0, 0, g dt)) and np.linalg.norm's sqrt(x.dot(x)) on floats: the same
        # operations (numpy's three-element dot sums in order: dot3), every tick in flight.
        jump = (v[0] - (ax - 0.0), v[1] - (ay - 0.0), v[2] - (az - self.srb.gravity * (state.t - t0)))
        return math.sqrt(dot3(jump, jump)) > self.config.disturbance_threshold

    def _touchdown_due(self, state: CentroidalState) -> bool:
        """True in flight once the falling CoM is at or below the planned touchdown height.

        The touchdown is then due (the swing foot is late, by about 1 cm in height at 0.3 m/s),
        and a foothold re-planned from here is degenerate: the CoM is below l0 cos(θ) for the
        planned θ, so the planner can only choose a larger angle, and at 0.3 m/s it jumped from
        0.029 to 0.130 rad 14 ms before the touchdown; the foot followed it 4 cm forward and
        landed 0.012 rad ahead of the plan, which cost 0.05-0.1 m/s of flight speed per stride
        (the stance plan then needs a hip torque the robot does not realise). The foothold is
        kept; a push (:meth:`_flight_disturbed`) still re-plans.
        """
        return (self.organizer.phase == FLIGHT and self.foothold is not None and state.com_vel[2] < 0.0
                and state.com_pos[2] <= self._touchdown_height() + self._foothold_ground())

    def _stance_disturbed(self, state: CentroidalState) -> bool:
        """True when, in stance, the CoM velocity jumped by more than
        ``stance_disturbance_threshold`` beyond what the commanded forces explain since the
        last tick (a push). The leg forces change the velocity by at most
        fz_max / m · dt ≈ 0.1 m/s per 2 ms tick; the 8 N·s push changes it by 1 m/s at once."""
        previous, self._last_stance_velocity = self._last_stance_velocity, None
        foot = self.organizer.stance_foot
        if foot is None or self.plan is None:
            return False
        v = np.asarray(state.com_vel, float).tolist()
        self._last_stance_velocity = (state.t, v, self._last_forces_acc)
        if previous is None:
            return False
        t0, v0, acc = previous
        dt = state.t - t0
        # v - (v0 + acc dt) and its norm on floats (as in _flight_disturbed).
        jump = [a - (b + c * dt) for a, b, c in zip(v, v0, acc)]
        return math.sqrt(dot3(jump, jump)) > self.config.stance_disturbance_threshold

    def _replan_stance(self, state: CentroidalState, command: GaitCommand) -> None:
        """Plan the rest of the stance from the measured state (after a push in stance).

        The stance plan was made at touchdown for the state the robot then had; after a push
        its reference (and its lift-off time) no longer fit: after 8 N·s backward at 0.2 of
        a stance the CoM moved back at 0.4 m/s while the plan still carried it forward over
        the foot. ``flat_slip`` plans from any stance state; the plan's time origin is now."""
        foot = self.organizer.stance_foot
        td = self._sagittal(state.com_pos, state.com_vel, self.stance_pos[foot], command)
        if math.hypot(td.x, td.z) >= self.rest_length:
            return  # not a compressed leg: nothing for the stance planner to plan from
        t0 = time.perf_counter()
        plan = self._planner_call("stance_planner", state.t, "the stance plan from touchdown is kept",
                                  self._stance_plan, td, command, foot)
        self.timings.stance_planner.append(time.perf_counter() - t0)
        if plan is not None:
            self.plan, self.t_touchdown = plan, state.t
            self.stance_replans.append(float(state.t))
        self._update_foothold(state, command)

    def _touchdown_height(self) -> float:
        angle = self.foothold.touchdown_angle if self.foothold is not None else 0.0
        return self.rest_length * math.cos(angle)

    def _predicted_liftoff(self, state: CentroidalState, command: GaitCommand) -> CentroidalState | None:
        """The CoM state at the current stance's planned lift-off, as a flight state.

        Sagittal and vertical components come from the stance plan's lift-off; the lateral
        ones (and the orientation) from the last MPC prediction at that instant, because the
        stance changes the lateral velocity a lot (the foot is placed to do exactly that).
        """
        foot = self.organizer.stance_foot
        if foot is None or self.plan is None or self.solution is None:
            return None
        t_lo = self.t_touchdown + self.plan.duration
        if t_lo <= state.t:
            return None
        grid, X = self.solution_grid, self.solution.states
        x = np.array([np.interp(t_lo, grid, X[:, i]) for i in range(NX)])
        e, n = self._axes(command)
        lo = self.plan.liftoff
        c = self.stance_pos[foot]
        p = c + lo.x * e + np.array([0.0, 0.0, lo.z])
        p += (float(x[3:6] @ n) - float(p @ n)) * n
        v = lo.xd * e + np.array([0.0, 0.0, lo.zd]) + float(x[9:12] @ n) * n
        feet = np.asarray(state.foot_pos, float).copy()
        feet[foot, 2] = max(feet[foot, 2], self.config.swing_clearance)
        return CentroidalState(t=t_lo, com_pos=p, com_vel=v, euler=x[0:3], omega=x[6:9], foot_pos=feet,
                               contact=np.zeros(2, bool))

    def _update_foothold(self, state: CentroidalState, command: GaitCommand, predicted: bool = False) -> None:
        """Foothold of the next foot: from ``state`` (flight, or nominal with the stance plan),
        or with ``predicted`` from the predicted lift-off state of the current stance."""
        extra = {}
        query, t_offset = state, 0.0
        foot = self.organizer.stance_foot
        if predicted:
            lo_state = self._predicted_liftoff(state, command)
            if lo_state is not None:
                query, t_offset = lo_state, lo_state.t - state.t
        in_stance_query = query is state and foot is not None
        if in_stance_query:
            # The planners tell stance from flight by the contact flags; the organizer's phase
            # is what counts (at the touchdown tick the sensor flag may not be set yet, and the
            # planner would then predict a flight from a CoM that is about to land).
            contact = np.zeros(2, bool)
            contact[foot] = True
            query = replaced(state, contact=contact)
        if in_stance_query and self.plan is not None:
            extra = {"stance_plan": self.plan,
                     "time_to_liftoff": max(self.t_touchdown + self.plan.duration - state.t, 0.0)}
        t0 = time.perf_counter()
        fh_command = self._foothold_command(state, command)

        def ask(foot: int) -> Foothold:
            fh = _checked_foothold(self.foothold_planner.foothold(query, fh_command, foot, **extra))
            if t_offset:
                fh = Foothold(fh.position, fh.touchdown_angle, fh.time_to_touchdown + t_offset, fh.value)
            return fh

        fh = self._planner_call("foothold_planner", state.t, "the previous foothold is kept", ask, self.next_foot)
        if fh is None:
            fh = self.foothold
        self.timings.foothold_planner.append(time.perf_counter() - t0)
        if fh is None:
            return
        limit = self.config.crossover_limit
        if (limit is not None and not self._same_foot and fh is not self.foothold
                and self._crossover(query, fh, self.next_foot, t_offset, command) > limit):
            # The next foot would have to cross far over to the other side: the foot on that
            # side steps again instead (module docstring, "Lateral balance").
            other = 1 - self.next_foot
            alt = self._planner_call("foothold_planner", state.t, "the alternating foothold is kept", ask, other)
            if alt is not None:
                self.next_foot, self._same_foot, fh = other, True, alt
                self.same_foot_steps.append((float(state.t), other))
        self.foothold = fh
        self.t_foothold = state.t

    def _crossover(self, query: CentroidalState, fh: Foothold, foot: int, t_offset: float,
                   command: GaitCommand) -> float:
        """How far ``fh`` lies past the CoM's predicted touchdown position toward the side of
        the other foot, m (negative: on ``foot``'s own side). The CoM is extrapolated from
        ``query`` (``t_offset`` s after now) at its lateral velocity."""
        _, n = self._axes(command)
        tau = max(float(fh.time_to_touchdown) - t_offset, 0.0)
        if not math.isfinite(tau):
            tau = 0.0
        y_td = float(np.dot(query.com_pos, n)) + float(np.dot(query.com_vel, n)) * tau
        side = 1.0 if foot == 0 else -1.0
        return -side * (float(np.dot(fh.position, n)) - y_td)

    @staticmethod
    def _time_to_height(z: float, vz: float, h: float, g: float = 9.81) -> float:
        """Time until a ballistic CoM at (z, vz) descends to height h (0 if already below)."""
        disc = vz * vz + 2.0 * g * (z - h)
        if disc < 0:
            return 0.0
        return max((vz + math.sqrt(disc)) / g, 0.0)

    # -- horizon ----------------------------------------------------------------------------
    def _predicted_plan(self, p_td, v_td, foot_pos, command) -> StancePlan | None:
        key = (tuple(np.round(np.concatenate((foot_pos, p_td, v_td)), 4).tolist()), command.speed,
               command.apex_height)
        if self._next_plan is not None and self._next_plan[0] == key:
            return self._next_plan[1]
        sagittal = self._sagittal(p_td, v_td, foot_pos, command)
        # The plan depends on the sagittal touchdown state and the command only. In stance
        # the predicted touchdown moves only laterally between MPC solves (the key above
        # changes, the sagittal state does not): the last plan from exactly that state is what
        # planning again would return.
        exact = (sagittal, command.speed, command.apex_height)
        if self._next_plan_exact is not None and self._next_plan_exact[0] == exact:
            self._next_plan = (key, self._next_plan_exact[1])
            return self._next_plan[1]
        t0 = time.perf_counter()
        plan = self._planner_call("stance_planner", self._t_last_tick or 0.0,
                                  "the current stance plan stands in for the predicted one", self._stance_plan,
                                  sagittal, command, count=False)
        if plan is None:
            plan = self.plan
        else:
            self._next_plan_exact = (exact, plan)
        self.timings.stance_planner.append(time.perf_counter() - t0)
        self._next_plan = (key, plan)
        return plan

    def _world_liftoff(self, plan: StancePlan, foot_pos: np.ndarray, command: GaitCommand) -> np.ndarray:
        """World CoM state (p, v) (6,) at a plan's lift-off, on the running line laterally."""
        e, n = self._axes(command)
        lo = plan.liftoff
        p = foot_pos + lo.x * e + np.array([0.0, 0.0, lo.z])
        p = p - np.dot(p, n) * n + self._y_ref * n
        v = lo.xd * e + np.array([0.0, 0.0, lo.zd]) + command.lateral_speed * n
        return np.concatenate([p, v])

    def _segments(self, state: CentroidalState, command: GaitCommand) -> list[_Segment]:
        """Predicted phases covering [t, t + horizon]: (rest of stance,) flight, next stance, flight."""
        cfg = self.config
        t_end = state.t + cfg.horizon
        g = self.srb.gravity
        h_td = self._touchdown_height()
        _, n = self._axes(command)
        segs: list[_Segment] = []
        foot = self.organizer.stance_foot
        if foot is not None and self.plan is not None:
            t_lo = self.t_touchdown + self.plan.duration
            if t_lo <= state.t + 1e-3 and state.com_vel[2] <= 0.0:
                t_lo = state.t + cfg.stance_extension
            t_lo = max(t_lo, state.t + 1e-3)
            segs.append(_Segment(state.t, t_lo, foot, self.stance_pos[foot].copy(), self.plan, self.t_touchdown))
            start = self._world_liftoff(self.plan, self.stance_pos[foot], command)
            t_cursor = t_lo
        else:
            start = np.concatenate([state.com_pos, state.com_vel]).astype(float)
            start[:3] += (self._y_ref - np.dot(start[:3], n)) * n
            t_cursor = state.t
        if t_cursor >= t_end:
            return segs
        tau = self._time_to_height(start[2], start[5], h_td + self._foothold_ground(), g)
        if self.foothold is not None:
            # The next touchdown is where the sagittal leg from the planned foothold reaches l0
            # (module docstring, "MPC references"); the height l0 cos(α) is that instant only if
            # this flight is exactly the foothold planner's, and the stance foot's measured
            # height and slip make it differ (the leg there was up to 0.6 mm longer than l0).
            tau_leg = time_to_leg_length(start, np.asarray(self.foothold.position, float),
                                         self._axes(command)[0], self.rest_length, g)
            if tau_leg is not None:
                tau = tau_leg
        t_td = t_cursor + max(tau, 1e-3)
        segs.append(_Segment(t_cursor, max(t_td, t_end) if self.foothold is None else t_td, None, start=start))
        if t_td >= t_end or self.foothold is None:
            return segs
        tau = t_td - t_cursor
        p_td = start[:3] + start[3:] * tau + np.array([0.0, 0.0, -0.5 * g * tau * tau])
        v_td = start[3:] + np.array([0.0, 0.0, -g * tau])
        c = np.asarray(self.foothold.position, float)
        plan = self._predicted_plan(p_td, v_td, c, command)
        if plan is None:
            segs[-1].t1 = t_end
            return segs
        segs.append(_Segment(t_td, t_td + plan.duration, self.next_foot, c.copy(), plan, t_td))
        t_cursor = t_td + plan.duration
        if t_cursor < t_end:
            # A stance after that one would need the foothold after next: ballistic instead.
            segs.append(_Segment(t_cursor, t_end, None, start=self._world_liftoff(plan, c, command)))
        return segs

    def build_problem(self, state: CentroidalState, command: GaitCommand) -> MPCProblem:
        """The MPC problem at ``state`` (event-aligned grid, references, contact schedule)."""
        cfg = self.config
        _, nrm = self._axes(command)
        y_now = float(np.dot(state.com_pos, nrm))
        self._y_ref = self.y_line if cfg.lateral_reference == "line" else y_now
        segs = self._segments(state, command)
        t_end = state.t + cfg.horizon
        edges, seg_of = [], []
        # Per segment: stance or not, its foot (stance) or start state (flight), its t0.
        n_seg = len(segs)
        seg_stance = np.zeros(n_seg, bool)
        seg_data = np.zeros((n_seg, 6))
        seg_t0 = np.zeros(n_seg)
        mpc_dt = cfg.mpc_dt
        for i, s in enumerate(segs):
            a, b = s.t0, min(s.t1, t_end)
            if b - a <= 1e-6:
                continue
            k = max(1, int(math.ceil((b - a) / mpc_dt - 1e-9)))
            # np.linspace(a, b, k + 1)[1:] on floats: numpy's j * ((b - a) / k) + a, the last b.
            step = (b - a) / k
            edges.extend([j * step + a for j in range(1, k)])
            edges.append(b)
            seg_of.extend([i] * k)
            if s.foot is not None:
                seg_stance[i] = True
                seg_data[i, 0:3] = s.foot_pos
            else:
                seg_data[i] = s.start
                seg_t0[i] = s.t0
        t_nodes = np.array(edges, dtype=float)
        dt = np.diff(np.concatenate([[state.t], t_nodes]))
        n = dt.shape[0]
        e, nrm = self._axes(command)
        # The yaw reference unwrapped to within π of the measured yaw (the heading is not
        # wrapped; the estimate's yaw is in (-π, π]): the MPC linearises between the two.
        yaw0 = float(state.euler[2])
        yaw_now = yaw0 + math.remainder(float(command.heading) - yaw0, 2.0 * math.pi)
        x_ref = np.zeros((n, NX))
        contact = np.zeros((n, 2), bool)
        foot_pos = np.zeros((n, 2, 3))
        foot_pos[:] = np.asarray(state.foot_pos, float)
        pv = np.zeros((n, 4))  # the stance plans' (x, z, ẋ, ż) at their nodes
        k = 0
        for i, s in enumerate(segs):
            k1 = k
            while k1 < n and seg_of[k1] == i:
                k1 += 1
            if k1 == k:
                continue
            if s.foot is not None:
                # The stance's nodes in one evaluate_many call (StancePlanner's default asks
                # evaluate per time; flat_slip's gives the bits of evaluate at each time).
                t_td = s.t_td
                try:
                    pos2, vel2, _ = self.stance_planner.evaluate_many(s.plan, [t - t_td for t in edges[k:k1]])
                except Exception as exc:
                    raise _plugin_exception("stance_planner", exc) from exc
                pv[k:k1, 0:2] = checked_array("stance_planner", "evaluate_many() positions", pos2, (k1 - k, 2))
                pv[k:k1, 2:4] = checked_array("stance_planner", "evaluate_many() velocities", vel2, (k1 - k, 2))
                contact[k:k1, s.foot] = True
                foot_pos[k:k1, s.foot] = s.foot_pos
            k = k1
        # The references (reference_rows: the element-wise operations of the 3-vector numpy
        # expressions they replace, in the same order, so the same bits) in one compiled call.
        turns = np.empty(n)
        reference_rows(t_nodes, np.array(seg_of, dtype=np.int64), seg_stance, seg_data, seg_t0, pv, *e.tolist(),
                       *nrm.tolist(), float(command.lateral_speed), float(self._y_ref), float(state.t), yaw_now,
                       float(command.yaw_rate), float(self.srb.gravity), x_ref, turns)
        if command.yaw_rate != 0.0:
            c_now = np.asarray(state.com_pos, float)[:2]
            for k, turn in enumerate(turns.tolist()):
                if turn != 0.0:
                    # Turning: the path ahead curves. A point reached after turning by Δψ lies
                    # along the chord, Δψ/2 off the heading; the velocity there points Δψ off it.
                    x_ref[k, 3:5] = c_now + _rotate2(x_ref[k, 3:5] - c_now, 0.5 * turn)
                    x_ref[k, 9:11] = _rotate2(x_ref[k, 9:11], turn)
        x0 = np.concatenate([state.euler, state.com_pos, state.omega, state.com_vel])
        return MPCProblem(x0=x0, x_ref=x_ref, dt=dt, contact=contact, foot_pos=foot_pos, mass=self.srb.mass,
                          inertia=self.srb.inertia, mu=cfg.mu, fz_max=cfg.fz_max, t0=state.t)

    def _solve_mpc(self, state: CentroidalState, command: GaitCommand) -> None:
        problem = self.build_problem(state, command)
        t0 = time.perf_counter()
        try:
            sol = self.mpc.solve(problem)
        except SolverError as exc:
            # A declared solver failure: the previous solution stays (its last step holds).
            self.timings.mpc.append(time.perf_counter() - t0)
            self.mpc_failures += 1
            if self.solution is None:
                raise PluginError("mpc", "exception", f"the MPC failed on its first solve ({exc}); "
                                  "there is no previous solution to fall back on") from exc
            self._fault(state.t, "mpc", exc, "the previous solution is kept", kind="qp_failure")
            return
        except Exception as exc:
            raise _plugin_exception("mpc", exc) from exc
        self.timings.mpc.append(time.perf_counter() - t0)
        n = np.asarray(problem.dt).shape[0]
        if not isinstance(sol, MPCSolution):
            raise PluginError("mpc", "bad_shape", f"solve() returned {type(sol).__name__}; expected an MPCSolution")
        checked_array("mpc", "MPCSolution.forces", sol.forces, (n, 2, 3))
        checked_array("mpc", "MPCSolution.states", sol.states, (n + 1, NX))
        if not sol.ok:
            self.mpc_failures += 1
            self._fault(state.t, "mpc", None, f"{sol.status} (the MPC's own fallback is used)", kind="qp_failure")
        self.solution = sol
        self.solution_problem = problem
        self.solution_grid = state.t + np.concatenate([[0.0], np.cumsum(problem.dt)])
        self.t_solution = state.t

    # -- the control tick ---------------------------------------------------------------------
    def tick(self, state: CentroidalState, command: GaitCommand, shaper: SwingShaper | None = None) -> WBCCommand:
        """One control tick: events, planners and MPC when due, then the WBC command.

        ``shaper``: the full-body controller's early release and swing shaping
        (:class:`SwingShaper`), done in the same compiled call as the command; None: the
        command with the stack's own foot targets (zero foot velocities and accelerations)."""
        t_start = time.perf_counter()
        cfg = self.config
        command = self.reference(state, command)
        foot_now = self.organizer.stance_foot
        stance_over = (foot_now is not None and self.plan is not None
                       and state.t - self.t_touchdown >= self.plan.duration)
        event = self.organizer.update(state, stance_over and self.next_foot != foot_now)
        resolve = False
        disturbed = self._flight_disturbed(state)
        stance_disturbed = self._stance_disturbed(state)
        if event is not None:
            kind, foot = event
            self.events.append((state.t, kind, foot))
            if kind == "touchdown":
                self._touchdown(state, command, foot)
            else:
                self._update_foothold(state, command)
            resolve = True
        elif disturbed:
            self._update_foothold(state, command)
            resolve = True
        elif stance_disturbed:
            self._replan_stance(state, command)
            resolve = True
        elif state.t - self.t_foothold >= 1.0 / cfg.planner_rate - 1e-9 and not self._touchdown_due(state):
            # In flight from the measured state; in stance from the predicted lift-off.
            self._update_foothold(state, command, predicted=self.organizer.phase != FLIGHT)
        if resolve or state.t - self.t_solution >= 1.0 / cfg.mpc_rate - 1e-9:
            self._solve_mpc(state, command)
        out = self._command(state, command, shaper)
        self.timings.tick.append(time.perf_counter() - t_start)
        return out

    def _command(self, state: CentroidalState, command: GaitCommand, shaper: SwingShaper | None = None) -> WBCCommand:
        """The WBC command of this tick (module docstring, "What a tick returns"), with ``shaper``'s
        release and swing shaping (:meth:`tick`).

        One compiled call (:func:`flatslip.core.control.kernels.command_references`) does the
        numbers: the MPC solution interpolated at now, the forces, the CoM and angular
        accelerations, the foot targets (on known terrain computed here, by
        :meth:`_foot_targets`, whose ground queries stay in Python), a released foot's zeroed
        force and lifted target, and the swing references."""
        cfg = self.config
        t = state.t
        vz = float(state.com_vel[2])
        plan = self.plan
        phase = self.organizer.phase
        stance_over = plan is not None and t - self.t_touchdown >= plan.duration
        # The stance foot until its plan is over and the CoM rises (Python bools).
        flags = [False, False]
        if phase != FLIGHT:
            flags[phase - 1] = not ((plan is None or stance_over) and vz > 0.0)
        shaping = self._no_swing if shaper is None else shaper.swing_args()
        fh = self.foothold
        if fh is None:
            fh_pos, td_height = _ZERO3, 0.0
        else:
            cached = self._fh_cache
            fh_pos = cached[1] if cached is not None and cached[0] is fh else self._foothold_array(fh)
            td_height = self.rest_length * math.cos(fh.touchdown_angle)  # _touchdown_height()
        x, f, acc, quat, ang_acc, rows = np.empty(12), np.empty((2, 3)), np.empty(3), np.empty(4), np.empty(3), \
            np.empty((3, 2, 3))
        given = self.terrain is not None
        final = flags
        if given:
            # Known terrain: the targets' ground queries in Python, so the release decided first.
            if shaper is not None:
                final = shaper.release_flags(state, flags)
            rows[0] = self._foot_targets(state, command, flags, final, vz, stance_over)
        sol, srb = self.solution, self.srb
        late, passing = cfg.late_touchdown_margin, cfg.swing_pass_margin
        args = [sol.states, sol.forces, self.solution_grid, t, flags[0], flags[1], final[0], final[1], given,
                self.stance_pos, srb.inertia, srb.mass, srb.gravity, state.com_pos, state.com_vel, state.foot_pos,
                fh is not None, fh_pos, td_height, self.next_foot, self._same_foot, phase == FLIGHT, stance_over,
                float(command.heading), cfg.swing_clearance, self.blind_level, late is not None,
                0.0 if late is None else late, passing is not None, 0.0 if passing is None else passing,
                cfg.swing_pass_ahead, cfg.waiting_foot_margin, shaper is not None, not given, *shaping, x, f, acc,
                quat, ang_acc, rows, self._I_world, self._rhs, self._lu, self._pivots]
        try:
            info = command_references(*args)
        except TypeError:
            # Arrays the kernel does not take as they are (not C-contiguous float64, as a user's
            # SRBParams or a plugin's lists could give): their float64 C-contiguous copies.
            for k in _CONVERTED:
                args[k] = np.ascontiguousarray(args[k], dtype=float)
            info = command_references(*args)
        if info < 0:
            raise InvalidInputError(
                f"LocomotionStack: an array of the tick has the wrong shape: CentroidalState com_pos "
                f"{np.shape(state.com_pos)} and com_vel {np.shape(state.com_vel)} must be (3,), foot_pos "
                f"{np.shape(state.foot_pos)} (2, 3); the MPC solution's states {np.shape(sol.states)} (n + 1, 12) "
                f"and forces {np.shape(sol.forces)} (n, 2, 3) for its grid of {np.shape(self.solution_grid)} node "
                f"times; SRB inertia {np.shape(srb.inertia)} (3, 3)")
        if info > 0:
            ang_acc = _solve(self._I_world, self._rhs)  # a singular inertia (never the SRB's): numpy's answer
        self._last_forces_acc = acc.tolist()
        out_flags = shaping[-1]
        if shaper is not None and (out_flags[2] or out_flags[3]):
            shaper.record_release(t, out_flags)
        # The command's arrays are fresh every tick (views of this tick's outputs).
        return _wbc_command(
            stance=out_flags[0:2].copy(), com_pos=x[3:6], com_vel=x[9:12], com_acc=acc, base_quat=quat,
            base_ang_vel=x[6:9], base_ang_acc=ang_acc, foot_pos=rows[0], foot_vel=rows[1], foot_acc=rows[2], forces=f)

    def _foothold_array(self, fh: Foothold) -> np.ndarray:
        """The foothold's position as a float64 (3,) array, made once per foothold."""
        cached = self._fh_cache
        if cached is None or cached[0] is not fh:
            cached = self._fh_cache = (fh, np.ascontiguousarray(fh.position, dtype=float))
        return cached[1]

    def _foot_targets(self, state: CentroidalState, command: GaitCommand, in_stance: list[bool],
                      final: list[bool], vz: float, stance_over: bool) -> list[list[float]]:
        """The foot targets (2 x 3 floats, m, world) on known terrain, where the ground is queried
        (:func:`~flatslip.core.control.kernels.command_references` does the same blind, with the
        blind level): the contact point for a stance foot, the foothold for the next foot, the
        waiting foot's; then a foot released by the controller (``in_stance`` but not ``final``)
        lifted to the swing clearance over the ground, toward the foothold when it steps next."""
        cfg = self.config
        stance_pos = self.stance_pos.tolist()
        com = np.asarray(state.com_pos, float).tolist()
        foot_now = np.asarray(state.foot_pos, float).tolist()
        organizer = self.organizer
        fh = self.foothold
        fh_pos = None if fh is None else np.asarray(fh.position, float).tolist()
        rising = vz >= 0.0
        feet = [None, None]
        for i in range(2):
            if in_stance[i]:
                feet[i] = list(stance_pos[i])
                continue
            side = 1.0 if i == 0 else -1.0
            if i == self.next_foot and fh is not None:
                target = list(fh_pos)
                gap = com[2] - self._touchdown_height()
                if (organizer.phase == FLIGHT or stance_over) and not rising:
                    # In flight, or past the stance plan's end with the CoM falling (the stance
                    # foot could not leave the ground): come down to meet the ground.
                    target[2] = gap
                    late = cfg.late_touchdown_margin
                    if late is not None and organizer.phase == FLIGHT:
                        target = self._late_touchdown(state, target, late)
                else:
                    clearance = cfg.swing_clearance + max(self.ground_under(target),
                                                          self.ground_under(foot_now[i]))
                    target[2] = max(gap, clearance)
                other = 1 - i
                if cfg.swing_pass_margin is not None and in_stance[other]:
                    # A foothold across the stance foot (the trailing foot when running
                    # sideways): pass the stance leg on this foot's own side, and cross only
                    # once ahead of it (module docstring, "Heading and lateral speed").
                    e_ax, n_ax = _axes_floats(float(command.heading))
                    st = stance_pos[other]
                    y_st = dot3(st, n_ax)
                    y_t = dot3(target, n_ax)
                    fx, fy, fz = foot_now[i]
                    ahead = dot3((fx - st[0], fy - st[1], fz - st[2]), e_ax)
                    if ahead < cfg.swing_pass_ahead and side * (y_t - y_st) < 0.0:
                        # target + (y_st + side margin - y_t) n
                        s_ = y_st + side * cfg.swing_pass_margin - y_t
                        target = [target[0] + s_ * n_ax[0], target[1] + s_ * n_ax[1], target[2] + s_ * n_ax[2]]
                if self.terrain is not None:
                    target = self._over_known_ground(np.array(foot_now[i]), np.array(target)).tolist()
            else:
                # stance_pos[i] + (0, 0, swing_clearance)
                sx, sy, sz = stance_pos[i]
                target = [sx + 0.0, sy + 0.0, sz + cfg.swing_clearance]
                if self._same_foot:
                    # The other foot steps twice: this one waits through a stance and a flight
                    # (0.3 s, 0.3 m of lateral CoM travel after the lateral push), so it waits
                    # under the CoM rather than where it lifted off (reaching after that point
                    # straightened the leg into its knee stop in flight and pitched the base).
                    target[0], target[1] = com[0], com[1]
                if fh is not None:
                    # The foot waiting for its turn keeps to its own side of the next foothold,
                    # so that a crossover step after a lateral push does not hit it (the feet
                    # tangled and the swing foot never came down).
                    _, nrm = _axes_floats(float(command.heading))
                    y_i = dot3(target, nrm)
                    y_next = dot3(fh_pos, nrm)
                    y_new = side * max(side * y_i, side * y_next + cfg.waiting_foot_margin)
                    s_ = y_new - y_i  # target + (y_new - y_i) n
                    target = [target[0] + s_ * nrm[0], target[1] + s_ * nrm[1], target[2] + s_ * nrm[2]]
            feet[i] = target
        for foot in (0, 1):
            if in_stance[foot] and not final[foot]:
                if foot == self.next_foot and fh is not None:
                    feet[foot] = list(fh_pos)
                feet[foot][2] = cfg.swing_clearance + self.ground_under(feet[foot])
        return feet


try:
    # numpy's own gufunc behind np.linalg.solve for a vector right-hand side: the same LAPACK
    # call, so the same bits, without np.linalg.solve's conversions and errstate context (three
    # quarters of its cost on a 3x3 system, every tick). The SRB inertia is never singular.
    from numpy.linalg import _umath_linalg

    def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _umath_linalg.solve1(a, b, signature="dd->d")
except ImportError:  # pragma: no cover - a numpy that moved its private module
    _solve = np.linalg.solve


def _rotate2(v: np.ndarray, angle: float) -> np.ndarray:
    """A horizontal vector (2,) rotated by ``angle`` rad about z."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def build_locomotion_stack(robot, stance_planner: StancePlanner, foothold_planner: FootholdPlanner, mpc: MPC,
                           config: LocomotionConfig | None = None) -> LocomotionStack:
    """The planning stack for ``robot``: the one place it is assembled (run, template, bench and the
    conformance kit all call it), so the MPC always plans with the robot's own single rigid body
    (:func:`~flatslip.core.numerics.srb.srb_params_from_robot`; the paper's Table I without a
    robot model)."""
    from flatslip.core.numerics.srb import srb_params_from_robot

    return LocomotionStack(stance_planner, foothold_planner, mpc, srb=srb_params_from_robot(robot), config=config)


def time_to_leg_length(start: np.ndarray, foot: np.ndarray, forward: np.ndarray, length: float,
                       g: float = 9.81) -> float | None:
    """Time until a ballistic CoM, falling, reaches the sagittal leg length ``length`` from a foot.

    The sagittal leg is the one the stance planner plans (its state is the CoM relative to the
    foot along ``forward`` and vertically; the lateral offset is not part of it). Its squared
    length along the parabola is a quartic in time, solved exactly here.

    Args:
        start: World CoM state at τ = 0: position (3,) in m, then velocity (3,) in m/s; shape (6,).
        foot: World contact point of the foot, m, shape (3,).
        forward: Unit vector of the running direction (horizontal), shape (3,).
        length: Leg length to reach (the rest length l0), m.
        g: Gravity, m/s².

    Returns:
        The first τ > 0, in s, at which the leg shortens through ``length`` while the CoM falls
        (a touchdown), or None when there is none: the foot is out of reach of this flight, or
        the leg is already shorter than ``length`` when the CoM starts to fall.
    """
    s0, s1, s2, v0, v1, v2 = np.asarray(start, float).tolist()
    f0, f1, f2 = np.asarray(foot, float).tolist()
    e0, e1, e2 = np.asarray(forward, float).tolist()
    # The 3-vector dots of ``(start[:3] - foot) @ forward`` and ``start[3:] @ forward`` on floats
    # (a 3-element dot is the sequential sum of its products: the same bits).
    d0, d1, d2 = s0 - f0, s1 - f1, s2 - f2
    a0, a1 = d0 * e0 + d1 * e1 + d2 * e2, v0 * e0 + v1 * e1 + v2 * e2
    b0, b1 = d2, v2
    # x = a0 + a1 τ, z = b0 + b1 τ - g τ²/2; f(τ) = x² + z² - length².
    coeffs = [0.25 * g * g, -g * b1, a1 * a1 + b1 * b1 - g * b0, 2.0 * (a0 * a1 + b0 * b1),
              a0 * a0 + b0 * b0 - length * length]

    def f_df(tau: float) -> tuple[float, float]:
        x, z = a0 + a1 * tau, b0 + b1 * tau - 0.5 * g * tau * tau
        return x * x + z * z - length * length, 2.0 * (x * a1 + z * (b1 - g * tau))

    best = None
    for r_re, r_im in zip(*_polynomial_roots_parts(coeffs)):
        if abs(r_im) > 1e-6 * (1.0 + abs(r_re)):
            continue
        tau = r_re
        for _ in range(2):  # polish the eigenvalue root to the last digits of the leg length
            f, df = f_df(tau)
            if df == 0.0:
                break
            step = tau - f / df
            if abs(f_df(step)[0]) >= abs(f):
                break
            tau = step
        _, df = f_df(tau)
        z = b0 + b1 * tau - 0.5 * g * tau * tau
        if tau > 0.0 and df < 0.0 and b1 - g * tau < 0.0 and z > 0.0 and (best is None or tau < best):
            best = tau
    return best


def _polynomial_roots(coeffs: list[float]) -> np.ndarray:
    """``np.roots(coeffs)``: the eigenvalues of the same companion matrix through the same
    LAPACK routine (so the same roots, bit for bit), without np.roots' generic trimming, which
    cost twice the eigenvalue solve of this quartic. Leading or trailing zero coefficients
    (np.roots strips them) go to np.roots."""
    if coeffs[0] == 0.0 or coeffs[-1] == 0.0:
        return np.roots(coeffs)
    wr, wi = _polynomial_roots_parts(coeffs)
    return np.asarray(wr) + 1j * np.asarray(wi)


def _polynomial_roots_parts(coeffs: list[float]) -> tuple[list[float], list[float]]:
    """Real and imaginary parts of :func:`_polynomial_roots`, as lists of floats.

    ``np.linalg.eigvals`` of the companion matrix is LAPACK's ``dgeev`` without eigenvectors
    (balanced, Hessenberg QR; at this size independent of the workspace); scipy's binding of
    the same routine costs a third of numpy's generic wrapper (8 against 28 µs here), and gave
    numpy's bits on 20,000 random quartics (tests/test_fast_paths_planning.py checks it)."""
    if coeffs[0] == 0.0 or coeffs[-1] == 0.0:
        r = np.roots(coeffs).astype(complex)
        return r.real.tolist(), r.imag.tolist()
    p = np.asarray(coeffs, dtype=float)
    a = _companion_template(p.shape[0] - 1).copy()
    a[0, :] = -p[1:] / p[0]
    wr, wi, _, _, info = _lapack.dgeev(a, compute_vl=0, compute_vr=0)
    if info != 0:  # LAPACK did not converge: numpy's call reports it its own way
        r = np.linalg.eigvals(a).astype(complex)
        return r.real.tolist(), r.imag.tolist()
    return wr.tolist(), wi.tolist()


@functools.lru_cache(maxsize=8)
def _companion_template(n: int) -> np.ndarray:
    """``np.diag(np.ones(n - 1), -1)``, (n, n): the companion matrix's ones below the diagonal,
    made once per size (read-only; callers copy it)."""
    a = np.diag(np.ones(n - 1), -1)
    a.setflags(write=False)
    return a


def checked_array(layer: str, name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """:func:`~flatslip.core.errors.check_output` with a fast path for the normal case: a float64
    array of ``shape`` whose entries sum to a finite number (a NaN or an infinity anywhere makes
    the sum NaN or infinite) is returned as it is, which is what check_output returns for it;
    anything else goes through check_output for its checks and messages."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape and math.isfinite(value.sum()):
        return value
    return check_output(layer, name, value, shape)


@functools.lru_cache(maxsize=64)
def _running_axes(heading: float, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward and leftward unit vectors (3,) of a heading, rad; read-only and cached (the stack
    asks for them a few dozen times per tick with the same heading)."""
    e = np.array([math.cos(heading), math.sin(heading), 0.0])
    n = np.array([-e[1], e[0], 0.0])
    e.setflags(write=False)
    n.setflags(write=False)
    return e, n


def _axes_floats(heading: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """:func:`_running_axes` of ``heading`` (rad) as tuples of floats (the per-tick arithmetic
    runs on floats)."""
    return _axes_float_tuples(heading, math.copysign(1.0, heading))


@functools.lru_cache(maxsize=64)
def _axes_float_tuples(heading: float, sign: float):
    e, n = _running_axes(heading, sign)
    return tuple(e.tolist()), tuple(n.tolist())


_KEY = struct.Struct("7d")


def command_key(command: GaitCommand, a: float, b: float) -> bytes | object:
    """The command's five fields and ``a``, ``b`` as bytes: equal keys are the same floats bit for
    bit (a float comparison would take -0.0 for 0.0, and the sign of a zero heading matters).
    Fields that are not numbers give a key equal to no other."""
    try:
        return _KEY.pack(command.speed, command.apex_height, command.lateral_speed, command.heading,
                         command.yaw_rate, a, b)
    except (struct.error, TypeError, AttributeError):
        return object()


def _plugin_exception(layer: str, exc: BaseException) -> PluginError:
    """A plugin's unexpected exception as a :class:`PluginError` (fatal for the runner)."""
    if isinstance(exc, PluginError):
        return exc
    return PluginError(layer, "exception", f"{type(exc).__name__}: {exc}")


def _checked_foothold(fh) -> Foothold:
    if not isinstance(fh, Foothold):
        raise PluginError("foothold_planner", "bad_shape", f"foothold() returned {type(fh).__name__}; expected a Foothold")
    check_output("foothold_planner", "Foothold.position", fh.position, (3,))
    check_output("foothold_planner", "Foothold.touchdown_angle", fh.touchdown_angle, ())
    return fh
