"""The gait controller: before every step, facts from the exoskeleton and a fresh step query go through
the state machine, and the phase's step comes back as a ``StepCommand`` that ``execute_step`` tracks."""

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from .config import ExoConfig, JointLimits, LegConfig
from .crossing import CrossingPlan, crossing_step_length, plan_crossing, plan_crossing_pair
from .interface import ExoInterface, ImuReading, JointReading, StepEvent
from .joint_pid import JOINT_COUNT, JointPID, leg_slice
from .kinematics import (ankle_ahead_of_hip, gait_step_length, hip_for_ankle_ahead, mu_for_step_length,
                         step_length_range, toe_ahead_of_hip)
from .planner import ApproachStep, crossable_from_window, crossing_window, plan_approach_step
from .query import ObstacleAhead, StepQuery
from .state_machine import GaitPhase, GaitStateMachine, StepFacts
from .trajectory import JointTrajectory, step_trajectory

_ANGLE_TOLERANCE_RAD = 0.05  # measured angles this far beyond the joint limits are a fault, not noise
_CROSSABLE_CACHE_SIZE = 64  # crossability verdicts kept: a few obstacles' worth of noisy sizes
_FEET_TOGETHER_M = 0.05
"""Ankles nearer than this along the walking direction stand together: which one leads is then the
encoders' noise and the landing's settling (a 4 cm step lands its foot 0-2 cm ahead), so the leg that
stepped last counts as leading and the legs alternate [m]."""


@dataclass(frozen=True, kw_only=True)
class StepCommand:
    """The step to take now (or the pose to hold)."""

    phase: GaitPhase
    """The phase after this step's transitions."""
    side: str | None
    """The leg that steps, None when holding (TURN, STOP)."""
    mu: float | None
    """Eq. (3)'s hip scaling of the step."""
    step_length_m: float | None
    """Planned step length [m]."""
    trajectory: JointTrajectory
    """Joint references for both legs (a constant pose when holding)."""
    feedback_scale: np.ndarray
    """Factor on the P term and on the integrated error per joint, shape (4,): the abled leg's is the assist
    gain (or 0)."""
    reason: str
    """The newest transition's reason, or the planner's for a step within a phase."""
    landing: "Landing | None" = None
    """How the step reaches for the floor when its heel has not struck by the trajectory's end (None:
    it only holds the final pose)."""

    def reference(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles [rad] and rates [rad/s], each shape (4,), newly allocated, ``t_s`` into the step:
        the trajectory (held at its end) plus, after it, the landing's yield of the stance knee."""
        q, qd = self.trajectory.sample(t_s)
        if self.landing is not None and t_s > self.trajectory.duration_s:
            hip = self.landing.joint - 1
            q[hip], q[hip + 1] = self.landing.stance(q[hip], q[hip + 1], t_s - self.trajectory.duration_s)
        return q, qd


@dataclass(frozen=True, kw_only=True)
class Landing:
    """Reaching for the floor: after ``delay_s`` past the trajectory's end without a heel strike, the
    stance knee's reference (joint ``joint``) flexes at ``rate_rad_s`` up to ``max_rad`` more and the
    stance hip's (``joint - 1``) follows so that the stance ankle stays straight below where it was
    relative to the hips: the hips sink straight down until the hovering heel lands
    (``GaitConfig.landing_*``). A knee flexing alone also carried the hips, and the hovering foot with
    them, forward: abled steps landed 10 cm beyond their plan."""

    joint: int
    """Index into ``JOINT_NAMES`` of the stance knee."""
    delay_s: float
    rate_rad_s: float
    max_rad: float
    leg: LegConfig

    def offset(self, t_after_end_s: float) -> float:
        """The stance knee's extra flexion [rad] ``t_after_end_s`` after the trajectory's end."""
        return min(max(t_after_end_s - self.delay_s, 0.0) * self.rate_rad_s, self.max_rad)

    def stance(self, hip_rad: float, knee_rad: float, t_after_end_s: float) -> tuple[float, float]:
        """The stance leg's (hip, knee) [rad] from its trajectory-end angles: the knee flexed by
        ``offset``, the hip turned so that the ankle's offset along x from the hips is unchanged."""
        knee = knee_rad + self.offset(t_after_end_s)
        ahead = float(ankle_ahead_of_hip(hip_rad, knee_rad, self.leg))
        return hip_for_ankle_ahead(ahead, knee, self.leg), knee


@dataclass(frozen=True, kw_only=True)
class _Crossing:
    """The obstacle being crossed, fixed at the start of the crossing step."""

    near_m: float
    """Its near edge ahead of the abled (stance) ankle at the start [m]."""
    depth_m: float
    """Its extent along the walking direction [m]."""
    height_m: float
    """Its top above the ground [m]."""
    error_m: float
    """Perception error allowed for its distances [m]."""
    height_error_m: float
    """Perception error allowed for its height [m]."""
    hidden_m: float
    """Unseen floor beyond its far edge that both heels land beyond [m] (``plan_crossing``'s ``hidden_m``;
    0 when the crossing lands as the paper's, the margin beyond the far edge)."""
    plan: CrossingPlan
    """The affected leg's crossing step."""
    landing_note: str = ""
    """Where the heels land when the floor hidden behind the obstacle decided it, for the command's reason."""


@dataclass(frozen=True, kw_only=True)
class StepResult:
    """What ``execute_step`` reports: the heel strikes, and the fault that ended the step early."""

    events: tuple[StepEvent, ...]
    """Heel strikes during the step, oldest first."""
    fault: str | None = None
    """Why the step was abandoned (SDK fault, a reading not finite or of the wrong shape, a joint rate
    above the limit), None when it ran to its end. Pass it to the next ``before_step`` as ``step_fault``."""
    ended_s: float = 0.0
    """Time into the step when it ended [s]: ``command.reference(ended_s)`` is the pose it ended on,
    the landing's yield included, which is what to hold until the next step."""


class GaitController:
    """Decides every step; holds the config, the state machine, the crossing in progress and the joint
    controller ``pid`` that ``execute_step`` is to use with its commands."""

    @dataclass
    class State:
        """What the controller remembers between steps."""

        crossing: _Crossing | None = None
        """The crossing under way (set in CROSS_AFFECTED, cleared in WALK)."""
        affected_step_m: float | None = None
        """Executed length of the affected leg's crossing step once it landed beyond [m]: straddling."""
        latched: str | None = None
        """A stop that only ``GaitController.reset`` ends (joint fault, a crossing step that fell short,
        an obstacle lost while approaching)."""
        last_finite_angles: np.ndarray | None = None
        """The newest finite joint reading [rad], shape (4,): what a stop holds when a reading is not."""
        events: list[StepEvent] = field(default_factory=list)
        """Heel strikes since the current step began."""
        last_heel_strike_t: float | None = None
        """Time of the newest heel strike [s, the exoskeleton's clock]."""
        last_step_query_t: float | None = None
        """``StepQuery.t`` of the query the newest step was planned on [s, the source's clock]."""
        tracked_id: int | None = None
        """Track id of the obstacle being approached: its vanishing is a stop."""
        tracked_aliases: tuple[int, ...] = ()
        """Other ids that obstacle goes by: the tracks merged with it (``_merged_ahead``) or fused into it
        (``ObstacleAhead.former_ids``); it is lost only when none of them is left either."""
        crossable_count: int = 0
        """In TURN: fresh, trustworthy queries in a row that found the obstacle ahead crossable."""
        last_counted_query_t: float | None = None
        """``StepQuery.t`` of the newest query counted in ``crossable_count``."""
        last_step_side: str | None = None
        """The leg of the newest step commanded."""
        leave_forward: bool = False
        """The next step is the first since a crossing: its foot stands just beyond the obstacle and
        leaves forward (``step_trajectory``'s ``leave_forward``)."""

    def __init__(self, config: ExoConfig):
        self.config = config
        self.machine = GaitStateMachine()
        self.state = GaitController.State()
        self.pid = JointPID(config.joint_control, config.limits, config.leg)
        self._crossable_cache: OrderedDict = OrderedDict()

    def reset(self) -> None:
        """Acknowledge a latched stop (a person checked the user and the exoskeleton): forget the latch,
        the pending heel strikes and the joint controller's integral. A crossing under way is kept, so a
        user straddling the obstacle finishes it through "recovered while straddling" rather than
        walking on through it. The machine stays in STOP until a ``before_step`` finds everything healthy."""
        self.state.latched, self.state.tracked_id, self.state.tracked_aliases = None, None, ()  # a lost track, too
        self.state.events.clear()
        self.pid.state.reset()
        self.machine.phase = GaitPhase.STOP

    def before_step(self, query: StepQuery | None, joints: JointReading, imu: ImuReading,
                    events: tuple[StepEvent, ...] = (), *, step_fault: str | None = None) -> StepCommand:
        """Decide the next step from a fresh query, the joints, the IMU and the heel strikes since the last call.

        Args:
            query: The tracker's step query, asked right before this call (its frame age is taken as of
                ``joints.t``).
            joints: The newest joint reading.
            imu: The newest IMU reading.
            events: Heel strikes since the last call (``StepResult.events``).
            step_fault: ``StepResult.fault`` of the step just executed: a fault during the step latches
                even when the reading now looks healthy.
        """
        self.state.events.extend(events)
        if events:
            self.state.last_heel_strike_t = max(e.t for e in events)
        if self.machine.phase == GaitPhase.CROSS_AFFECTED and self._stepped(self.config.crossing.affected_side):
            self.state.affected_step_m = next(e.step_length_m for e in reversed(self.state.events)
                                              if e.leg == self.config.crossing.affected_side)
        facts, candidate, tracked = self._facts(query, joints, imu, step_fault)
        facts = replace(facts, crossable_confirmed=self._crossable_confirmed(query, facts))
        log_length = len(self.machine.log)
        phase = self.machine.update(facts)
        new = self.machine.log[log_length:]
        reason = new[-1].reason if new else ""
        if any(r.latches for r in new):
            self.state.latched = new[-1].reason
        elif facts.joint_fault is not None and self.state.latched != f"joint fault: {facts.joint_fault}":
            # Already stopped: no row can fire (STOP -> STOP would loop), yet the fault must latch and be logged.
            self.state.latched = f"joint fault: {facts.joint_fault}"
            self.machine.latch(facts.t, self.state.latched)
        self.state.events.clear()
        if any(r.source == GaitPhase.CROSS_ABLED and r.target == GaitPhase.WALK for r in new):
            # Over even when the same chain stops at once: a stop must not resume it as "straddling".
            self.state.crossing, self.state.affected_step_m = None, None
            self.state.leave_forward = True
        if phase == GaitPhase.CROSS_AFFECTED:  # entered only now, on the crossing planned from this pose
            self.state.crossing = candidate
        self._remember_track(phase, tracked)
        command = self._command(phase, facts, joints, query, reason)
        if command.side is not None:
            self.state.last_step_side = command.side
            if query is not None:
                self.state.last_step_query_t = query.t
        return command

    def _remember_track(self, phase: GaitPhase, tracked: ObstacleAhead | None) -> None:
        """Keep the id of the obstacle approached; a stop keeps it for the phase it resumes into, any
        other phase forgets it: a crossing (the obstacle is behind once done), WALK, and TURN (the
        tracker clears its memory on a turn, so a track vanishing there is expected)."""
        if phase == GaitPhase.APPROACH:
            # An unmeasured footprint approached (perhaps speckle) may vanish: no latched stop for that.
            kept = tracked is not None and tracked.measured
            self.state.tracked_id = tracked.id if kept else None
            self.state.tracked_aliases = tracked.former_ids if kept else ()
        elif phase != GaitPhase.STOP:
            self.state.tracked_id, self.state.tracked_aliases = None, ()
        if phase != GaitPhase.TURN:
            self.state.crossable_count, self.state.last_counted_query_t = 0, None

    # -- facts -------------------------------------------------------------------------------------

    def _facts(self, query: StepQuery | None, joints: JointReading, imu: ImuReading,
               step_fault: str | None) -> tuple[StepFacts, _Crossing | None, ObstacleAhead | None]:
        """The facts, the crossing planned from the measured pose when the toe is in the window, and the
        obstacle ahead."""
        config = self.config
        leg, planner = config.leg, config.planner
        joint_fault = self._joint_fault(joints) if step_fault is None else f"during the step: {step_fault}"
        facts = dict(t=joints.t, joint_fault=joint_fault, imu_fault=self._imu_fault(imu),
                     straddling=self.state.affected_step_m is not None, latched=self.state.latched is not None,
                     landed_beyond=self._landed_beyond())
        if query is None:
            return StepFacts(**facts, query_missing=True), None, None
        age = query.newest_observation_age_s
        # The controller's age limit is the authority on staleness, not the tracker's "stale" reason.
        reasons = tuple(r for r in query.reasons if r != "stale")
        last_strike, last_query = self.state.last_heel_strike_t, self.state.last_step_query_t
        facts.update(stale=not age <= planner.max_perception_age_s,
                     query_reused=last_query is not None and not query.t > last_query,
                     frame_after_step=last_strike is None or joints.t - age > last_strike,
                     ground=query.ground_detected, trustworthy=not reasons, untrustworthy_reasons=reasons)
        if joint_fault is not None:  # the pose is not to be trusted: nothing below may read it
            return StepFacts(**facts), None, None
        q = np.asarray(joints.angles_rad, dtype=float)
        next_side, lead_side = self._trailing_and_leading(q)
        lead, trail = q[leg_slice(lead_side)], q[leg_slice(next_side)]
        toe = float(toe_ahead_of_hip(lead[0], lead[1], leg)) - planner.camera_ahead_of_hip_m
        heel = float(ankle_ahead_of_hip(trail[0], trail[1], leg)) - leg.ankle_to_heel_m - planner.camera_ahead_of_hip_m
        # Behind only once behind the trailing heel, whatever the tracker says yet: an obstacle between
        # the feet is still under the leg that has to step over it.
        ahead = [o for o in query.obstacles
                 if o.is_obstacle and o.in_path and not o.crossed and o.distance_max_m > heel]
        names = {self.state.tracked_id, *self.state.tracked_aliases}
        facts.update(obstacle_lost=self.state.tracked_id is not None
                     and not any(o.id in names or names.intersection(o.former_ids) for o in query.obstacles))
        obstacle, members = _merged_ahead(ahead, config)
        gap = None if obstacle is None else obstacle.distance_min_m - toe
        if obstacle is None or gap > planner.approach_distance_m:
            facts.update(free_ground=self._free_step_m(query, q) is not None)
            return StepFacts(**facts, obstacle_ahead=False), None, None
        facts.update(obstacle_ahead=True, obstacle_measured=obstacle.measured)
        error, height_error = self._error(obstacle), self._height_error(obstacle)
        depth = obstacle.distance_max_m - obstacle.distance_min_m
        window = crossing_window(depth, config, error)
        uncertain = self._uncertain_window(depth, window, error)
        if obstacle.measured and uncertain is not None:
            # Only the track's own uncertainty closes the window (a track one frame old, a near edge that
            # jumped between two pieces of a box top): wait for a surer look, a stop that clears by itself,
            # rather than turn. A turn holds until a crossable verdict, which a box whose far edge lies at
            # the image's border from where the user stands never gives (simulated trial 215 of seed 2026
            # turned on its first query, 4.5 cm of error; the next had 2 cm and a window).
            return StepFacts(**facts, crossable=True, crossable_reason="", crossable_verdict=False,
                             approach=ApproachStep(action="stop", reason=uncertain), landing_free=True), None, obstacle
        if not obstacle.measured:
            # A box at the image's far border can stay too few pixels to measure from where the user
            # stands: approach its footprint while a step fits before the crossing window; the state
            # machine stops as unmeasured on anything but such a step.
            approach = plan_approach_step(gap, next_side, window, config)
            return StepFacts(**facts, crossable_verdict=False, approach=approach), None, obstacle
        if not obstacle.far_side_seen:
            # No verdict before it is seen whole (a tall box's top leaves the image's far border until
            # about 0.6 m ahead): approach it on its depth so far, a lower bound, and stop as unmeasured
            # where the crossing would start. The toe is then outside the buffer and nothing moves on.
            approach = plan_approach_step(gap, next_side, window, config)
            if approach.action == "cross":
                facts.update(obstacle_measured=False)
                return StepFacts(**facts), None, obstacle
            return StepFacts(**facts, crossable=True, crossable_reason="", crossable_verdict=False, approach=approach,
                             landing_free=True), None, obstacle
        crossable, why = self._crossable(obstacle, depth, window, error, height_error)
        approach = plan_approach_step(gap, next_side, window, config) if crossable else None
        candidate = None
        if approach is not None and approach.action == "cross":
            # Plan the real swing from the measured pose: its verdict is final.
            near = leg.ankle_to_toe_m + gap
            plan, hidden, why = self._plan_crossing_pair(q, near, depth, obstacle, error, height_error,
                                                         lambda beyond: self._landing_free(query, obstacle, members,
                                                                                           error, beyond))
            crossable = plan is not None
            if plan is not None:
                candidate = _Crossing(near_m=near, depth_m=depth, height_m=obstacle.height_m, error_m=error,
                                      height_error_m=height_error, hidden_m=hidden, plan=plan,
                                      landing_note=why)
                why = ""
        return StepFacts(**facts, crossable=crossable, crossable_reason=why, approach=approach,
                         landing_free=self._landing_free(query, obstacle, members, error)), candidate, obstacle

    def _plan_crossing_pair(self, q: np.ndarray, near: float, depth: float, obstacle: ObstacleAhead, error: float,
                            height_error: float, landing_free: Callable[[float], bool],
                            ) -> tuple[CrossingPlan | None, float, str]:
        """The crossing pair (``plan_crossing_pair``) with both heels ``far_edge_margin_m`` beyond the floor
        the obstacle hides from the camera where the steps reach that far and no other obstacle lies where
        the feet then land (``landing_free(beyond_m)``), else landing as the paper does, that margin
        beyond the far edge: no frame before the step can see the floor just behind a tall box, and a low
        box there took a simulated heel. Returns (plan, the ``hidden_m`` planned, and why it is not
        crossable or, with a plan, where its heels land when the hidden floor decided it)."""
        margin = self.config.crossing.far_edge_margin_m
        hidden = obstacle.hidden_beyond_m
        blocked = ""
        if hidden > 0.0:
            blocked = "beyond the steps' reach"
            if not landing_free(hidden + margin):
                blocked = "where another obstacle lies"
            else:
                plan, _ = plan_crossing_pair(q, near, depth, obstacle.height_m, self.config, error_m=error,
                                             height_error_m=height_error, hidden_m=hidden)
                if plan is not None:
                    return plan, hidden, f"heels land beyond the {hidden:.3f} m {BEYOND_HIDDEN_FLOOR}"
        plan, why = plan_crossing_pair(q, near, depth, obstacle.height_m, self.config, error_m=error,
                                       height_error_m=height_error)
        if plan is not None and blocked:
            why = _on_floor_not_seen(margin, f"landing beyond the {hidden:.3f} m it hides from the camera is {blocked}")
        return plan, 0.0, why

    def _crossable_confirmed(self, query: StepQuery | None, facts: StepFacts) -> bool:
        """Count, in TURN, the new queries in a row on which the obstacle ahead could be crossed; any other
        query (missing, bad, nothing measured ahead, not crossable) starts the count again."""
        state = self.state
        if self.machine.phase != GaitPhase.TURN:
            return False
        if query is not None and state.last_counted_query_t is not None and not query.t > state.last_counted_query_t:
            return state.crossable_count >= self.config.planner.turn_release_queries
        # a depth so far (far side unseen) is no verdict: a box too long to cross would draw the user
        # towards it in turns and approaches until the toe stood at its near face
        good = (facts.perception_ok and facts.obstacle_ahead and facts.obstacle_measured and facts.crossable
                and facts.crossable_verdict and facts.landing_free and facts.joint_fault is None
                and facts.imu_fault is None)
        state.crossable_count = state.crossable_count + 1 if good else 0
        state.last_counted_query_t = None if query is None else query.t
        return state.crossable_count >= self.config.planner.turn_release_queries

    def _joint_fault(self, joints: JointReading) -> str | None:
        limits = self.config.limits
        fault = reading_fault(joints, limits)
        if fault is not None:
            return fault
        q = np.asarray(joints.angles_rad)
        hips, knees = q[[0, 2]], q[[1, 3]]
        beyond = ((hips > limits.hip_flexion_max_rad + _ANGLE_TOLERANCE_RAD).any()
                  or (hips < -limits.hip_extension_max_rad - _ANGLE_TOLERANCE_RAD).any()
                  or (knees > limits.knee_flexion_max_rad + _ANGLE_TOLERANCE_RAD).any()
                  or (knees < -_ANGLE_TOLERANCE_RAD).any())
        if beyond:
            return f"joint angles {np.degrees(q).round(1).tolist()} deg beyond the joint limits"
        return None

    @staticmethod
    def _imu_fault(imu: ImuReading) -> str | None:
        if imu.fault:
            return imu.fault
        if not np.isfinite([imu.yaw_rad, imu.pitch_rad, imu.roll_rad]).all():
            return "non-finite IMU attitude"
        return None

    def _error(self, obstacle: ObstacleAhead) -> float:
        return max(self.config.planner.perception_error_m, 3.0 * obstacle.distance_sigma_m)

    def _height_error(self, obstacle: ObstacleAhead) -> float:
        return max(self.config.planner.perception_error_m, 3.0 * obstacle.height_sigma_m)

    def _trailing_and_leading(self, q: np.ndarray) -> tuple[str, str]:
        """(the leg to step next, the leading leg): the one behind steps, and with the feet together the
        one that did not step last (``_FEET_TOGETHER_M``): a short approach step that landed level with
        the other foot was stepped again and again by the same leg, the toe gaining a few mm each time."""
        ahead = {side: float(ankle_ahead_of_hip(q[leg_slice(side)][0], q[leg_slice(side)][1], self.config.leg))
                 for side in ("left", "right")}
        last = self.state.last_step_side
        if last is not None and abs(ahead["left"] - ahead["right"]) < _FEET_TOGETHER_M:
            return ("right" if last == "left" else "left"), last
        return ("right", "left") if ahead["left"] >= ahead["right"] else ("left", "right")

    def _crossable(self, obstacle: ObstacleAhead, depth: float, window: tuple[float, float], error: float,
                   height_error: float) -> tuple[bool, str]:
        if not obstacle.crossable:
            return False, "perception says not crossable"
        if window[1] < window[0]:
            return False, f"too long: no crossing window ({window[0]:.3f} > {window[1]:.3f} m)"
        # Noisy sizes make many keys, hence the bound (newest used kept); the mm rounding lets one
        # obstacle's jitter share them.
        key = (round(depth, 3), round(obstacle.height_m, 3), round(error, 3), round(height_error, 3))
        if key in self._crossable_cache:
            self._crossable_cache.move_to_end(key)
            return self._crossable_cache[key]
        self._crossable_cache[key] = crossable_from_window(window, depth, obstacle.height_m, self.config,
                                                           error_m=error, height_error_m=height_error)
        if len(self._crossable_cache) > _CROSSABLE_CACHE_SIZE:
            self._crossable_cache.popitem(last=False)
        return self._crossable_cache[key]

    def _uncertain_window(self, depth: float, window: tuple[float, float], error: float) -> str | None:
        """Why there is no crossing ``window`` at ``error`` when the planner's own ``perception_error_m``
        leaves one (the obstacle's 3-sigma error closes it); None when there is a window or none at all."""
        floor_error = self.config.planner.perception_error_m
        if window[1] >= window[0] or not error > floor_error:
            return None
        certain = crossing_window(depth, self.config, floor_error)
        if certain[1] < certain[0]:
            return None
        return (f"position too uncertain: no crossing window ({window[0]:.3f} > {window[1]:.3f} m) with "
                f"{error:.3f} m of error (3 sigma), one with {floor_error:.3f} m: waiting for a surer look")

    def _landing_free(self, query: StepQuery, obstacle: ObstacleAhead, members: set[int], error: float,
                      beyond_m: float | None = None) -> bool:
        """No other obstacle where the crossing feet land: a foot length plus margins beyond the far edge
        (``members``: the ids merged into ``obstacle``); with ``beyond_m``, the heels that far beyond it
        instead of ``far_edge_margin_m`` (``plan_crossing``'s ``hidden_m``)."""
        crossing = self.config.crossing
        beyond = crossing.far_edge_margin_m if beyond_m is None else max(crossing.far_edge_margin_m, beyond_m)
        landing_end = (obstacle.distance_max_m + beyond + crossing.far_edge_margin_m + error
                       + self.config.leg.foot_length_m)
        return not any(o.id not in members and o.is_obstacle and o.in_path and not o.crossed
                       and o.distance_min_m < landing_end and o.distance_max_m > obstacle.distance_max_m
                       for o in query.obstacles)

    def _free_step_m(self, query: StepQuery, q: np.ndarray) -> float | None:
        """The longest walking step [m] whose toe lands ``safety_buffer_m`` short of the end of the free
        ground perception reports (inf when no limit applies), None when not even the shortest step fits.

        ``free_length_m`` ends at the nearest obstacle in the newest frame's corridor, or where the ground
        seen ends. A tracked obstacle at or before that end (one just crossed, say) explains it and is
        judged by the obstacle rules instead; otherwise the ground really ends there (unknown counts as 0).
        """
        config = self.config
        planner, leg = config.planner, config.leg
        free = query.free_length_m
        if any(o.is_obstacle and o.in_path and o.distance_min_m <= free + planner.perception_error_m
               for o in query.obstacles):
            return np.inf
        _, lead_side = self._trailing_and_leading(q)
        lead = q[leg_slice(lead_side)]
        lead_ankle = float(ankle_ahead_of_hip(lead[0], lead[1], leg)) - planner.camera_ahead_of_hip_m
        longest = free - planner.safety_buffer_m - lead_ankle - leg.ankle_to_toe_m
        shortest, _ = step_length_range(leg, config.gait, config.limits)
        return longest if longest >= shortest else None

    def _stepped(self, side: str) -> bool | None:
        """Whether the crossing step of ``side`` landed beyond; None when no heel strike came."""
        crossing = self.state.crossing
        event = next((e for e in reversed(self.state.events) if e.leg == side), None)
        if crossing is None or event is None:
            return None
        # Both legs: the heel at least far_edge_margin_m beyond the far edge as measured, the affected leg
        # less the exoskeleton's own step error. The plan adds the perception error on top, so a step short
        # of its plan by less than both errors is over: a crossing step lands about 1 cm short of its plan
        # in the simulator, and with a perception error of 1 cm one that landed 0.4 mm shorter than that
        # (its heel 4.96 cm beyond) latched a stop as if the foot could be on the obstacle.
        if side == self.config.crossing.affected_side:
            needed = (crossing_step_length(crossing.near_m, crossing.depth_m, self.config, 0.0)
                      - self.config.planner.affected_step_error_m)
        else:  # measured from where the affected foot did land, not from its plan
            needed = self._abled_step_needed(self.state.affected_step_m)
        return event.step_length_m >= needed

    def _landed_beyond(self) -> bool:
        if self.machine.phase == GaitPhase.CROSS_AFFECTED:
            return bool(self._stepped(self.config.crossing.affected_side))
        if self.machine.phase == GaitPhase.CROSS_ABLED:
            return bool(self._stepped(self.config.crossing.abled_side))
        return False

    def _abled_near_m(self, affected_step_m: float) -> float:
        """The obstacle's near edge ahead of the affected ankle once it has landed [m] (negative: behind)."""
        return self.state.crossing.near_m - affected_step_m

    def _abled_step_needed(self, affected_step_m: float) -> float:
        crossing = self.state.crossing
        return crossing_step_length(self._abled_near_m(affected_step_m), crossing.depth_m, self.config, 0.0)

    # -- commands ----------------------------------------------------------------------------------

    def _command(self, phase: GaitPhase, facts: StepFacts, joints: JointReading, query: StepQuery | None,
                 reason: str) -> StepCommand:
        config = self.config
        q = np.asarray(joints.angles_rad, dtype=float)
        hold_scale = np.ones(JOINT_COUNT)
        if q.shape == (JOINT_COUNT,) and np.isfinite(q).all():
            self.state.last_finite_angles = q.copy()
        elif self.state.last_finite_angles is not None:
            q = self.state.last_finite_angles
        else:  # nothing sane to hold: no feedback, the vendor's own fault stop has to act
            q, hold_scale = np.zeros(JOINT_COUNT), np.zeros(JOINT_COUNT)
        next_side, _ = self._trailing_and_leading(q)
        abled = config.crossing.abled_side
        gait = config.gait

        def landing(swing: str) -> Landing:
            stance = "right" if swing == "left" else "left"
            return Landing(joint=leg_slice(stance).start + 1, delay_s=gait.landing_delay_s,
                           rate_rad_s=gait.landing_knee_rate_rad_s, max_rad=gait.landing_knee_max_rad,
                           leg=config.leg)
        scale = np.ones(JOINT_COUNT)
        scale[leg_slice(abled)] = config.crossing.abled_assist_gain if config.crossing.abled_mode == "assist" else 0.0
        hold = JointTrajectory(np.array([0.0, config.gait.step_duration_s]), np.stack([q, q]))
        if phase in (GaitPhase.TURN, GaitPhase.STOP):
            return StepCommand(phase=phase, side=None, mu=None, step_length_m=None, trajectory=hold,
                               feedback_scale=hold_scale, reason=reason)
        if phase == GaitPhase.CROSS_AFFECTED:
            crossing = self.state.crossing
            plan = crossing.plan
            told = "; ".join(filter(None, (reason or facts.approach.reason, crossing.landing_note)))
            return StepCommand(phase=phase, side=config.crossing.affected_side, mu=plan.mu,
                               step_length_m=plan.step_length_m, trajectory=plan.trajectory, feedback_scale=scale,
                               reason=told, landing=landing(config.crossing.affected_side))
        if phase == GaitPhase.CROSS_ABLED:
            crossing = self.state.crossing
            near = self._abled_near_m(self.state.affected_step_m)
            plan, why = plan_crossing(q, abled, near, crossing.depth_m, crossing.height_m, config,
                                      error_m=crossing.error_m, height_error_m=crossing.height_error_m,
                                      hidden_m=crossing.hidden_m)
            if plan is not None:  # lands where the affected heel was planned to: the same note
                why = "; ".join(filter(None, (why, crossing.landing_note)))
            elif crossing.hidden_m > 0.0:  # none beyond it from where the affected foot landed
                plan, why = plan_crossing(q, abled, near, crossing.depth_m, crossing.height_m, config,
                                          error_m=crossing.error_m, height_error_m=crossing.height_error_m)
                if plan is not None:
                    why = _on_floor_not_seen(config.crossing.far_edge_margin_m,
                                             "no abled swing reaches beyond the floor hidden there from here")
            trajectory = plan.trajectory if plan is not None else hold
            told = "; ".join(filter(None, (reason, why)))
            return StepCommand(phase=phase, side=abled, mu=plan.mu if plan else None,
                               step_length_m=plan.step_length_m if plan else None, trajectory=trajectory,
                               feedback_scale=scale, reason=told, landing=landing(abled) if plan else None)
        self.state.crossing, self.state.affected_step_m = None, None
        if phase == GaitPhase.APPROACH and facts.approach is not None and facts.approach.action == "step":
            mu, length, why = facts.approach.mu, facts.approach.step_length_m, facts.approach.reason
        else:
            mu, why = 1.0, "nominal step"
            length = float(gait_step_length(mu, config.leg, config.gait))
            # WALK only follows a fresh query with room for the shortest step ("no free ground ahead").
            free = self._free_step_m(query, q)
            if free < length:
                length = free
                mu = mu_for_step_length(length, config.leg, config.gait, config.limits)
                why = f"step shortened to {length:.3f} m: the free ground ends {query.free_length_m:.3f} m ahead"
        trajectory = step_trajectory(q, next_side, mu, config.gait, config.leg,
                                     leave_forward=self.state.leave_forward)
        self.state.leave_forward = False
        return StepCommand(phase=phase, side=next_side, mu=mu, step_length_m=length, trajectory=trajectory,
                           feedback_scale=scale, reason=reason or why, landing=landing(next_side))


def reading_fault(reading: JointReading, limits: JointLimits) -> str | None:
    """What makes a joint reading unusable for tracking, None when it is usable: the SDK's fault, angles
    or rates not finite or not of shape (4,), a rate above ``limits.joint_rate_max_rad_s``."""
    if reading.fault:
        return reading.fault
    q, qd = np.asarray(reading.angles_rad), np.asarray(reading.rates_rad_s)
    if q.shape != (JOINT_COUNT,) or qd.shape != (JOINT_COUNT,) or not np.isfinite(np.concatenate([q, qd])).all():
        return f"expected finite joint angles and rates of shape (4,), got {q!r}, {qd!r}"
    if np.abs(qd).max() > limits.joint_rate_max_rad_s:
        return f"joint rate {np.abs(qd).max():.2f} rad/s above {limits.joint_rate_max_rad_s:.2f} rad/s"
    return None


def execute_step(exo: ExoInterface, pid: JointPID, command: StepCommand, wait: Callable[[float], None], *,
                 settle_s: float = 2.0) -> StepResult:
    """Track ``command``'s trajectory with ``pid`` through ``exo`` and return the heel strikes.

    Every control period the reading is checked first (``reading_fault``: the SDK's fault, angles and
    rates finite and of shape (4,), the rate limit). On a fault the step is abandoned: ``pid.safe_torques``
    (gravity compensation and damping, from the newest finite angles; zero torque when there never
    were any) is sent, one period passes, and the fault comes back in ``StepResult.fault`` for the next
    ``before_step`` to latch. The angle limits are checked before every step, not here: a swing
    planned up to a limit overshoots it by the tracking error, and the actuators' end stops hold.
    After the trajectory the final pose is held until the stepping leg's heel strikes, reaching for
    the floor by ``command.landing`` when the heel hovers.

    Args:
        exo: The exoskeleton.
        pid: The joint controller (``GaitController.pid``; its integral carries over between steps).
        command: From ``GaitController.before_step``.
        wait: Lets one control period pass: ``time.sleep`` on hardware, ``ExoInterfaceSim.advance``
            in simulation.
        settle_s: How long the final pose is held for the heel strike to be reported [s].
    """
    period = pid.config.control_period_s
    events: list[StepEvent] = []
    t = 0.0
    end = command.trajectory.duration_s + (settle_s if command.side is not None else 0.0)
    while t < end:
        reading = exo.read_joints()
        fault = reading_fault(reading, pid.limits)
        if fault is not None:
            exo.send_torques(pid.safe_torques(reading.angles_rad, reading.rates_rad_s))
            wait(period)
            events.extend(exo.poll_step_events())
            return StepResult(events=tuple(events), fault=fault, ended_s=t)
        q_ref, qd_ref = command.reference(t)
        exo.send_torques(pid.torques(q_ref, qd_ref, reading.angles_rad, reading.rates_rad_s,
                                     feedback_scale=command.feedback_scale))
        wait(period)
        t += period
        events.extend(exo.poll_step_events())
        # only the stepping leg's strike ends the step: the other foot touching down again (it hovered,
        # or the weight shifted onto it) says nothing about where this one landed
        if t >= command.trajectory.duration_s and any(e.leg == command.side for e in events):
            break
    return StepResult(events=tuple(events), ended_s=t)


ON_FLOOR_NOT_SEEN = "on floor not seen"
"""In the reason of a crossing step whose heels land the paper's margin beyond the far edge, on floor the
obstacle hides from the camera."""
BEYOND_HIDDEN_FLOOR = "of floor it hides from the camera"
"""In the reason of a crossing step whose heels land beyond the floor the obstacle hides."""


def _on_floor_not_seen(margin_m: float, why: str) -> str:
    return f"heels land {margin_m:.3f} m beyond it, {ON_FLOOR_NOT_SEEN}: {why}"


def _merged_ahead(ahead: list[ObstacleAhead], config: ExoConfig) -> tuple[ObstacleAhead | None, set[int]]:
    """The nearest obstacle ahead merged with those that follow it closer than
    ``planner.merge_foot_lengths`` foot lengths (paper eq. 1-2's gap rule), and the ids merged. The
    paper also asks the farther one to lie within a step; the landing check judges the ground beyond
    an obstacle from any distance, so the merge that spares it must too. The whole is measured, seen
    whole and crossable only if every part is; its id is the nearest part's, which the approach keeps
    following."""
    ordered = sorted(ahead, key=lambda o: o.distance_min_m)
    if not ordered:
        return None, set()
    gap_limit = config.planner.merge_foot_lengths * config.leg.foot_length_m
    group = [ordered[0]]
    for o in ordered[1:]:
        far = max(g.distance_max_m for g in group)
        if o.distance_min_m - far < gap_limit:
            group.append(o)
    first = group[0]
    members = {g.id for g in group}
    if len(group) == 1:
        return first, members
    measured = all(g.measured for g in group)
    return replace(
        first, distance_min_m=min(g.distance_min_m for g in group), distance_max_m=max(g.distance_max_m for g in group),
        lateral_min_m=min(g.lateral_min_m for g in group), lateral_max_m=max(g.lateral_max_m for g in group),
        height_m=max(g.height_m for g in group) if measured else 0.0,
        distance_sigma_m=max(g.distance_sigma_m for g in group), height_sigma_m=max(g.height_sigma_m for g in group),
        measured=measured, crossable=all(g.crossable for g in group),
        far_side_seen=all(g.far_side_seen for g in group), visible=any(g.visible for g in group),
        last_seen_s=max(g.last_seen_s for g in group),
        hidden_beyond_m=max(0.0, max(g.distance_max_m + g.hidden_beyond_m for g in group)
                            - max(g.distance_max_m for g in group)),
        former_ids=tuple(sorted({i for g in group for i in (g.id, *g.former_ids)} - {first.id}))), members
