"""The gait controller: before every step, facts from the exoskeleton and a fresh step query go through
the state machine, and the phase's step comes back as a ``StepCommand`` that ``execute_step`` tracks."""

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .config import ExoConfig
from .crossing import CrossingPlan, crossing_step_length, plan_crossing
from .interface import ExoInterface, ImuReading, JointReading, StepEvent
from .joint_pid import JOINT_COUNT, JointPID, leg_slice
from .kinematics import ankle_ahead_of_hip, gait_step_length, toe_ahead_of_hip
from .planner import crossing_window, plan_approach_step
from .query import ObstacleAhead, StepQuery
from .state_machine import GaitPhase, GaitStateMachine, StepFacts
from .trajectory import JointTrajectory, step_trajectory

_ANGLE_TOLERANCE_RAD = 0.05  # measured angles this far beyond the joint limits are a fault, not noise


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
    """Factor on the P and I terms per joint, shape (4,): the abled leg's is the assist gain (or 0)."""
    reason: str
    """The newest transition's reason, or the planner's for a step within a phase."""


@dataclass(frozen=True, kw_only=True)
class _Crossing:
    """The obstacle being crossed, fixed at the start of the crossing step."""

    near_m: float
    """Its near edge ahead of the abled (stance) ankle at the start [m]."""
    depth_m: float
    height_m: float
    error_m: float
    plan: CrossingPlan


class GaitController:
    """Decides every step; holds only the config, the state machine and the crossing in progress."""

    @dataclass
    class State:
        """What the controller remembers between steps."""

        crossing: _Crossing | None = None
        """The crossing under way (set in CROSS_AFFECTED, cleared in WALK)."""
        affected_step_m: float | None = None
        """Executed length of the affected leg's crossing step once it landed beyond [m]: straddling."""
        latched: str | None = None
        """A stop that only ``GaitController.reset`` ends (joint fault, a crossing step that fell short)."""
        last_finite_angles: np.ndarray | None = None
        """The newest finite joint reading [rad], shape (4,): what a stop holds when a reading is not."""
        events: list[StepEvent] = field(default_factory=list)
        """Heel strikes since the current step began."""

        def reset(self) -> None:
            """Forget the crossing, the latch and the events."""
            self.crossing, self.affected_step_m, self.latched = None, None, None
            self.events.clear()

    def __init__(self, config: ExoConfig):
        self.config = config
        self.machine = GaitStateMachine()
        self.state = GaitController.State()
        self._crossable_cache: dict = {}

    def reset(self) -> None:
        """Acknowledge a latched stop (a person checked the user and the exoskeleton). The machine stays
        in STOP until a ``before_step`` finds everything healthy."""
        self.state.reset()
        self.machine.phase = GaitPhase.STOP

    def before_step(self, query: StepQuery | None, joints: JointReading, imu: ImuReading,
                    events: tuple[StepEvent, ...] = ()) -> StepCommand:
        """Decide the next step from a fresh query, the joints, the IMU and the heel strikes since the last call."""
        self.state.events.extend(events)
        if self.machine.phase == GaitPhase.CROSS_AFFECTED and self._stepped(self.config.crossing.affected_side):
            self.state.affected_step_m = next(e.step_length_m for e in reversed(self.state.events)
                                              if e.leg == self.config.crossing.affected_side)
        facts, candidate = self._facts(query, joints, imu)
        log_length = len(self.machine.log)
        phase = self.machine.update(facts)
        new = self.machine.log[log_length:]
        reason = new[-1].reason if new else ""
        if any(r.latches for r in new):
            self.state.latched = new[-1].reason
        self.state.events.clear()
        if phase == GaitPhase.CROSS_AFFECTED:  # entered only now, on the crossing planned from this pose
            self.state.crossing = candidate
        return self._command(phase, facts, joints, reason)

    # -- facts -------------------------------------------------------------------------------------

    def _facts(self, query: StepQuery | None, joints: JointReading,
               imu: ImuReading) -> tuple[StepFacts, _Crossing | None]:
        """The facts, and the crossing planned from the measured pose when the toe is in the window."""
        config = self.config
        leg, planner, crossing = config.leg, config.planner, config.crossing
        facts = dict(t=joints.t, joint_fault=self._joint_fault(joints), imu_fault=self._imu_fault(imu),
                     straddling=self.state.affected_step_m is not None, latched=self.state.latched is not None,
                     landed_beyond=self._landed_beyond())
        if query is None:
            return StepFacts(**facts, query_missing=True), None
        facts.update(stale=query.newest_observation_age_s > planner.max_perception_age_s,
                     ground=query.ground_detected, trustworthy=query.trustworthy,
                     untrustworthy_reasons=tuple(query.reasons))
        next_side, lead_side = self._trailing_and_leading(joints.angles_rad)
        lead = joints.angles_rad[leg_slice(lead_side)]
        toe = float(toe_ahead_of_hip(lead[0], lead[1], leg)) - planner.camera_ahead_of_hip_m
        # An obstacle whose far edge the leading toe has passed is behind, whatever the tracker says yet.
        ahead = [o for o in query.obstacles
                 if o.is_obstacle and o.in_path and not o.crossed and o.distance_max_m > toe]
        obstacle = min(ahead, key=lambda o: o.distance_min_m, default=None)
        gap = None if obstacle is None else obstacle.distance_min_m - toe
        if obstacle is None or gap > planner.approach_distance_m:
            return StepFacts(**facts, obstacle_ahead=False), None
        facts.update(obstacle_ahead=True, obstacle_measured=obstacle.measured)
        if not obstacle.measured:
            return StepFacts(**facts), None
        error = self._error(obstacle)
        window = crossing_window(obstacle.distance_max_m - obstacle.distance_min_m, config, error)
        crossable, why = self._crossable(obstacle, window, error)
        approach = plan_approach_step(gap, next_side, window, config) if crossable else None
        candidate = None
        if approach is not None and approach.action == "cross":
            # Plan the real swing from the measured pose: its verdict is final.
            depth = obstacle.distance_max_m - obstacle.distance_min_m
            near = leg.ankle_to_toe_m + gap
            plan, why = plan_crossing(joints.angles_rad, crossing.affected_side, near, depth, obstacle.height_m,
                                      config, error_m=error)
            crossable = plan is not None
            if plan is not None:
                candidate = _Crossing(near_m=near, depth_m=depth, height_m=obstacle.height_m, error_m=error, plan=plan)
        return StepFacts(**facts, crossable=crossable, crossable_reason=why, approach=approach,
                         landing_free=self._landing_free(query, obstacle, error)), candidate

    def _joint_fault(self, joints: JointReading) -> str | None:
        limits = self.config.limits
        if joints.fault:
            return joints.fault
        q, qd = np.asarray(joints.angles_rad), np.asarray(joints.rates_rad_s)
        if q.shape != (JOINT_COUNT,) or qd.shape != (JOINT_COUNT,) or not np.isfinite(np.concatenate([q, qd])).all():
            return f"expected finite joint angles and rates of shape (4,), got {q!r}, {qd!r}"
        if np.abs(qd).max() > limits.joint_rate_max_rad_s:
            return f"joint rate {np.abs(qd).max():.2f} rad/s above {limits.joint_rate_max_rad_s:.2f} rad/s"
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

    def _trailing_and_leading(self, q: np.ndarray) -> tuple[str, str]:
        ahead = {side: float(ankle_ahead_of_hip(q[leg_slice(side)][0], q[leg_slice(side)][1], self.config.leg))
                 for side in ("left", "right")}
        return ("right", "left") if ahead["left"] >= ahead["right"] else ("left", "right")

    def _crossable(self, obstacle: ObstacleAhead, window: tuple[float, float], error: float) -> tuple[bool, str]:
        if not obstacle.crossable:
            return False, "perception says not crossable"
        if window[1] < window[0]:
            return False, f"too long: no crossing window ({window[0]:.3f} > {window[1]:.3f} m)"
        depth = obstacle.distance_max_m - obstacle.distance_min_m
        key = (round(depth, 3), round(obstacle.height_m, 3), round(error, 3))
        if key not in self._crossable_cache:
            # The swing from the far end of the window, after a nominal step, decides in advance.
            start = step_trajectory(np.zeros(JOINT_COUNT), self.config.crossing.abled_side, 1.0,
                                    self.config.gait).poses[-1]
            plan, why = plan_crossing(start, self.config.crossing.affected_side,
                                      self.config.leg.ankle_to_toe_m + window[1], depth, obstacle.height_m,
                                      self.config, error_m=error)
            self._crossable_cache[key] = (plan is not None, why)
        return self._crossable_cache[key]

    def _landing_free(self, query: StepQuery, obstacle: ObstacleAhead, error: float) -> bool:
        """No other obstacle where the crossing feet land: a foot length plus margins beyond the far edge."""
        crossing = self.config.crossing
        landing_end = obstacle.distance_max_m + 2 * crossing.far_edge_margin_m + error + self.config.leg.foot_length_m
        return not any(o.id != obstacle.id and o.is_obstacle and o.in_path and not o.crossed
                       and o.distance_min_m < landing_end and o.distance_max_m > obstacle.distance_max_m
                       for o in query.obstacles)

    def _stepped(self, side: str) -> bool | None:
        """Whether the crossing step of ``side`` landed beyond; None when no heel strike came."""
        crossing = self.state.crossing
        event = next((e for e in reversed(self.state.events) if e.leg == side), None)
        if crossing is None or event is None:
            return None
        if side == self.config.crossing.affected_side:
            needed = crossing.plan.step_length_m - self.config.planner.affected_step_error_m
        else:
            needed = self._abled_step_needed(crossing.plan.step_length_m)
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

    def _command(self, phase: GaitPhase, facts: StepFacts, joints: JointReading, reason: str) -> StepCommand:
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
        scale = np.ones(JOINT_COUNT)
        scale[leg_slice(abled)] = config.crossing.abled_assist_gain if config.crossing.abled_mode == "assist" else 0.0
        hold = JointTrajectory(np.array([0.0, config.gait.step_duration_s]), np.stack([q, q]))
        if phase in (GaitPhase.TURN, GaitPhase.STOP):
            return StepCommand(phase=phase, side=None, mu=None, step_length_m=None, trajectory=hold,
                               feedback_scale=hold_scale, reason=reason)
        if phase == GaitPhase.CROSS_AFFECTED:
            plan = self.state.crossing.plan
            return StepCommand(phase=phase, side=config.crossing.affected_side, mu=plan.mu,
                               step_length_m=plan.step_length_m, trajectory=plan.trajectory, feedback_scale=scale,
                               reason=reason or facts.approach.reason)
        if phase == GaitPhase.CROSS_ABLED:
            crossing = self.state.crossing
            plan, why = plan_crossing(q, abled, self._abled_near_m(self.state.affected_step_m), crossing.depth_m,
                                      crossing.height_m, config, error_m=crossing.error_m)
            trajectory = plan.trajectory if plan is not None else hold
            return StepCommand(phase=phase, side=abled, mu=plan.mu if plan else None,
                               step_length_m=plan.step_length_m if plan else None, trajectory=trajectory,
                               feedback_scale=scale, reason=reason or why)
        self.state.crossing, self.state.affected_step_m = None, None
        if phase == GaitPhase.APPROACH and facts.approach is not None and facts.approach.action == "step":
            mu, length, why = facts.approach.mu, facts.approach.step_length_m, facts.approach.reason
        else:
            mu, why = 1.0, "nominal step"
            length = float(gait_step_length(mu, config.leg, config.gait))
        trajectory = step_trajectory(q, next_side, mu, config.gait)
        return StepCommand(phase=phase, side=next_side, mu=mu, step_length_m=length, trajectory=trajectory,
                           feedback_scale=scale, reason=reason or why)


def execute_step(exo: ExoInterface, pid: JointPID, command: StepCommand, wait: Callable[[float], None], *,
                 settle_s: float = 1.0) -> tuple[StepEvent, ...]:
    """Track ``command``'s trajectory with ``pid`` through ``exo`` and return the heel strikes.

    Args:
        exo: The exoskeleton.
        pid: The joint controller (its integral carries over between steps).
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
        q_ref, qd_ref = command.trajectory.sample(t)
        exo.send_torques(pid.torques(q_ref, qd_ref, reading.angles_rad, reading.rates_rad_s,
                                     feedback_scale=command.feedback_scale))
        wait(period)
        t += period
        events.extend(exo.poll_step_events())
        if events and t >= command.trajectory.duration_s:
            break
    return tuple(events)
