"""The controller's safety rules where facts come together: refusals during a crossing, faults while
stopped or during a step, resets while straddling, vanished tracks, re-used queries, odometry."""

from dataclasses import replace

import numpy as np
import pytest

from exocross.control import (CrossingConfig, ExoConfig, ExoInterfaceSim, GaitController, GaitPhase, ImuReading,
                              JointPID, JointReading, StepCommand, StepEvent, crossing_step_length, execute_step,
                              step_trajectory)
from exocross.control.kinematics import ankle_ahead_of_hip, gait_step_length, terminal_pose

from .world import Box, obstacle, query, standing_pose

P = GaitPhase
_IMU = ImuReading(t=0.0, yaw_rad=0.0, pitch_rad=0.0, roll_rad=0.0)


def _joints(config: ExoConfig, leading: str, t: float, **change) -> JointReading:
    return replace(JointReading(t=t, angles_rad=standing_pose(config, leading), rates_rad_s=np.zeros(4)), **change)


def _into_crossing(config: ExoConfig):
    """A controller that has just commanded the affected leg's crossing step; returns it and the command."""
    controller = GaitController(config)
    pose = standing_pose(config, config.crossing.abled_side)
    toe = config.leg.ankle_to_toe_m + ankle_ahead_of_hip(pose[2], pose[3], config.leg)
    box = Box(toe + 0.08, toe + 0.18, 0.05)
    command = controller.before_step(query((obstacle(box, 0.0),)), _joints(config, config.crossing.abled_side, 0.0),
                                     _IMU)
    assert command.phase == P.CROSS_AFFECTED
    return controller, command


# -- 1. a crossing step that fell short latches, whatever else is wrong -------------------------------

@pytest.mark.parametrize("refusal", ["stale", "IMU fault", "untrustworthy"])
@pytest.mark.parametrize("strike", ["none", "short"])
def test_short_crossing_step_with_a_refusal_latches(refusal, strike):
    """Latch the stop when the affected leg lands short (or reports no heel strike) while the query is
    stale or untrustworthy or the IMU glitches, and stay stopped on healthy facts until reset."""
    config = ExoConfig()
    controller, command = _into_crossing(config)
    events = () if strike == "none" else (
        StepEvent(t=1.0, leg=command.side, step_length_m=command.step_length_m - 0.2, heading_rad=0.0),)
    bad_query = {"stale": query((), t=1.0, age_s=1.0), "IMU fault": query((), t=1.0),
                 "untrustworthy": query((), t=1.0, reasons=("pose lost",))}[refusal]
    imu = replace(_IMU, fault="glitch") if refusal == "IMU fault" else _IMU
    after = controller.before_step(bad_query, _joints(config, "left", 1.1), imu, events)
    assert after.phase == P.STOP
    assert controller.state.latched == "affected leg did not land beyond the obstacle"
    assert controller.machine.log[-1].latches
    assert controller.before_step(query((), t=2.0, age_s=0.0), _joints(config, "left", 2.0), _IMU).phase == P.STOP
    controller.reset()
    assert controller.before_step(query((), t=3.0, age_s=0.0), _joints(config, "left", 3.0), _IMU).phase == P.WALK


# -- 2. reset keeps the crossing; an obstacle between the feet is not behind ----------------------------

def test_reset_while_straddling_finishes_the_crossing():
    """After a latched stop with the affected leg over, reset and resume with the abled leg's crossing
    swing ("recovered while straddling"), not with a walking step through the obstacle."""
    config = ExoConfig()
    controller, command = _into_crossing(config)
    landed = (StepEvent(t=1.0, leg=command.side, step_length_m=command.step_length_m, heading_rad=0.0),)
    stopped = controller.before_step(query((), t=1.0), _joints(config, "left", 1.1, fault="motor overcurrent"),
                                     _IMU, landed)
    assert stopped.phase == P.STOP and controller.state.latched.startswith("joint fault")
    controller.reset()
    after = controller.before_step(query((), t=2.0, age_s=0.0), _joints(config, "left", 2.0), _IMU)
    assert after.phase == P.CROSS_ABLED and after.side == config.crossing.abled_side
    assert controller.machine.log[-1].reason == "recovered while straddling"
    crossing = controller.state.crossing
    needed = crossing_step_length(crossing.near_m - command.step_length_m, crossing.depth_m, config, 0.0)
    assert after.mu is not None and after.step_length_m >= needed  # a planned swing over, not a hold


def test_obstacle_between_the_feet_is_not_behind():
    """Keep an obstacle whose far edge the leading toe has passed but the trailing heel has not: the next
    (trailing) leg would step into it, so stop, latched, rather than walk on."""
    config = ExoConfig()
    controller = GaitController(config)
    pose = standing_pose(config, "left")
    lead_ankle = float(ankle_ahead_of_hip(pose[0], pose[1], config.leg))
    box = Box(lead_ankle - 0.30, lead_ankle - 0.15, 0.05)  # between the trailing heel and the leading ankle
    command = controller.before_step(query((obstacle(box, 0.0),)), _joints(config, "left", 0.0), _IMU)
    assert command.phase == P.STOP and command.side is None
    assert controller.machine.log[-1].reason.startswith("toe inside the safety buffer")
    assert controller.machine.log[-1].latches
    # latched: the next frame sees only the obstacle's far part ahead (the foot on its near part), or
    # nothing at all, and still nothing moves until a person resets it
    far_part = Box(lead_ankle + 0.4, lead_ankle + 0.6, 0.05)
    for ahead in ((obstacle(far_part, 0.0),), ()):
        again = controller.before_step(query(ahead, t=1.0), _joints(config, "left", 1.0), _IMU)
        assert again.phase == P.STOP and again.side is None
    assert controller.machine.log[-1].latches and controller.state.latched is not None


# -- 3. a joint fault while already stopped latches and is logged ---------------------------------------

def test_joint_fault_while_stopped_latches():
    """Latch and log a joint fault that arises during a stop that would otherwise resume on its own."""
    config = ExoConfig()
    controller = GaitController(config)
    assert controller.before_step(query((), t=0.0, age_s=1.0), _joints(config, "right", 0.0), _IMU).phase == P.STOP
    controller.before_step(query((), t=1.0, age_s=1.0), _joints(config, "right", 1.0, fault="encoder lost"), _IMU)
    assert controller.state.latched == "joint fault: encoder lost"
    record = controller.machine.log[-1]
    assert (record.source, record.target, record.reason, record.latches) == (P.STOP, P.STOP,
                                                                             "joint fault: encoder lost", True)
    assert controller.before_step(query((), t=2.0), _joints(config, "right", 2.0), _IMU).phase == P.STOP
    controller.reset()
    assert controller.before_step(query((), t=3.0), _joints(config, "right", 3.0), _IMU).phase == P.WALK


# -- 4. faults during a step; the PID never integrates what is not finite -------------------------------

class _FaultyExo(ExoInterfaceSim):
    """The simulated stand whose reading number ``at`` (and only that one) is replaced by ``bad``."""

    def __init__(self, config: ExoConfig, bad: dict, at: int):
        super().__init__(config.leg, standing_pose(config, "left"))
        self.bad, self.at, self.reads, self.sent, self.readings = bad, at, 0, [], []

    def read_joints(self) -> JointReading:
        reading = super().read_joints()
        self.reads += 1
        if self.reads == self.at:
            reading = replace(reading, **self.bad)
        self.readings.append(reading)
        return reading

    def send_torques(self, torques_nm: np.ndarray) -> None:
        self.sent.append(np.array(torques_nm))
        super().send_torques(torques_nm)


@pytest.mark.parametrize("bad, fault", [
    (dict(fault="knee encoder lost"), "knee encoder lost"),
    (dict(angles_rad=np.array([0.3, np.nan, -0.2, 0.2])), "expected finite"),
    (dict(rates_rad_s=np.array([0.0, 9.0, 0.0, 0.0])), "joint rate 9.00 rad/s"),
], ids=["sdk fault", "nan", "rate"])
def test_fault_during_a_step_stops_it_and_latches(bad, fault):
    """Abandon the step at the first faulty reading with gravity compensation and damping only, keep the
    integral finite, and latch the fault at the next before_step though the reading is healthy again."""
    config = ExoConfig()
    exo = _FaultyExo(config, bad, at=100)
    controller = GaitController(config)
    command = controller.before_step(query((), t=0.0), exo.read_joints(), _IMU)
    assert command.phase == P.WALK
    result = execute_step(exo, controller.pid, command, exo.advance)
    assert result.fault.startswith(fault) and result.events == ()
    assert len(exo.sent) == exo.at - 1  # one torque per reading: the last one the safe torques
    faulty, previous = exo.readings[-1], exo.readings[-2]
    angles = faulty.angles_rad if np.isfinite(faulty.angles_rad).all() else previous.angles_rad
    pid = controller.pid
    expected = np.clip(pid.gravity(angles) - pid.kd * faulty.rates_rad_s, -pid.torque_limit, pid.torque_limit)
    np.testing.assert_allclose(exo.sent[-1], expected)
    assert np.isfinite(pid.state.integral).all()
    after = controller.before_step(query((), t=1.0), exo.read_joints(), _IMU, result.events, step_fault=result.fault)
    assert after.phase == P.STOP and controller.state.latched.startswith("joint fault: during the step")
    assert controller.before_step(query((), t=2.0), exo.read_joints(), _IMU).phase == P.STOP
    controller.reset()
    assert not controller.pid.state.integral.any()
    assert controller.before_step(query((), t=3.0), exo.read_joints(), _IMU).phase == P.WALK


def test_pid_never_integrates_a_nan_reading():
    """Send finite torques for a reading that is not finite, and leave the integral untouched by it."""
    config = ExoConfig()
    pid = JointPID(config.joint_control, config.limits, config.leg)
    q = standing_pose(config, "left")
    pid.torques(q + 0.01, np.zeros(4), q, np.zeros(4))
    integral = pid.state.integral.copy()
    bad = q.copy()
    bad[1] = np.nan
    torques = pid.torques(q, np.zeros(4), bad, np.zeros(4))
    np.testing.assert_allclose(torques, pid.gravity(q))  # at the last finite angles, no motion to damp
    np.testing.assert_array_equal(pid.state.integral, integral)
    assert np.isfinite(pid.torques(q, np.zeros(4), q, np.zeros(4))).all()


def test_safe_torques_without_any_finite_reading_are_zero():
    """Send zero torque when no finite reading ever came: nothing is known to compensate."""
    config = ExoConfig()
    pid = JointPID(config.joint_control, config.limits, config.leg)
    np.testing.assert_array_equal(pid.torques(np.zeros(4), np.zeros(4), np.full(4, np.nan), np.zeros(4)),
                                  np.zeros(4))


# -- 5. leg odometry: the hip's advance, not the ankle-to-ankle length ----------------------------------

def test_step_events_report_the_hip_advance():
    """Report, over a walk with varying mu, the hip's travel a(mu_{k-1}) + b(mu_k) of the two-link model
    (stance ankle ahead of the hip before the step, minus after), which differs from eq. 3's length."""
    config = ExoConfig()
    leg, gait = config.leg, config.gait

    def ahead(mu):  # (leading ankle ahead of the hip, trailing ankle behind it) at heel strike [m]
        lead_hip, lead_knee, trail_hip, trail_knee = terminal_pose(mu, gait)
        return float(ankle_ahead_of_hip(lead_hip, lead_knee, leg)), -float(ankle_ahead_of_hip(trail_hip, trail_knee,
                                                                                                leg))

    exo = ExoInterfaceSim(leg, standing_pose(config, "left"))
    pid = JointPID(config.joint_control, config.limits, leg)
    mus, side, previous = (1.0, 0.35, 1.0, 1.2, 0.6), "right", 1.0
    for mu in mus:
        command = StepCommand(phase=P.WALK, side=side, mu=mu, step_length_m=None,
                              trajectory=step_trajectory(exo.read_joints().angles_rad, side, mu, gait, leg),
                              feedback_scale=np.ones(4), reason="test")
        (event,) = execute_step(exo, pid, command, exo.advance).events
        expected = ahead(previous)[0] + ahead(mu)[1]
        assert event.leg == side and event.hip_advance_m == pytest.approx(expected, abs=0.006)
        assert event.step_length_m == pytest.approx(float(gait_step_length(mu, leg, gait)), abs=0.006)
        if mu != previous:
            assert abs(event.step_length_m - event.hip_advance_m) > 0.05
        side, previous = ("left" if side == "right" else "right"), mu


# -- 6. no integral wind-up on the softly driven abled leg ----------------------------------------------

def test_monitored_leg_winds_up_no_integral():
    """Integrate nothing on a leg driven with feedback scale 0, so a hold at scale 1 with no error starts
    from gravity compensation, not from a stored integral."""
    config = ExoConfig(crossing=CrossingConfig(abled_mode="monitor"))
    pid = JointPID(config.joint_control, config.limits, config.leg)
    q = standing_pose(config, "left")
    reference = q.copy()
    reference[2] += 0.2  # the user's abled hip is 0.2 rad off its plan
    for _ in range(500):
        torques = pid.torques(reference, np.zeros(4), q, np.zeros(4), feedback_scale=np.array([1.0, 1.0, 0.0, 0.0]))
    np.testing.assert_allclose(torques[2:], pid.gravity(q)[2:])
    hold = pid.torques(q, np.zeros(4), q, np.zeros(4), feedback_scale=np.ones(4))
    np.testing.assert_allclose(hold[2:], pid.gravity(q)[2:])


def test_assisted_leg_integral_torque_does_not_jump_with_the_scale():
    """Keep the integral's torque on an assisted leg when its scale changes (assist 0.3 -> hold 1)."""
    config = ExoConfig()
    q = standing_pose(config, "left")
    reference = q + np.array([0.0, 0.0, 0.05, 0.0])
    torques = {}
    for hold_scale in (0.3, 1.0):
        pid = JointPID(config.joint_control, config.limits, config.leg)
        for _ in range(200):
            pid.torques(reference, np.zeros(4), q, np.zeros(4), feedback_scale=np.array([1.0, 1.0, 0.3, 0.3]))
        torques[hold_scale] = pid.torques(q, np.zeros(4), q, np.zeros(4),
                                          feedback_scale=np.array([1.0, 1.0, hold_scale, hold_scale]))
    np.testing.assert_allclose(torques[1.0], torques[0.3])
    assert abs(torques[1.0][2] - pid.gravity(q)[2]) > 1.0  # there is an integral to carry


# -- 7. TURN gives way once the obstacle is crossable on several fresh queries --------------------------

@pytest.mark.parametrize("verdicts, released", [
    ((False, True, True, True), 3),
    ((False, True, True, False, True, True), None),
    ((False, True, True, "unmeasured", True), None),
    ((False, "far side unseen", "far side unseen", "far side unseen", "far side unseen"), None),
])
def test_turn_released_after_consecutive_crossable_queries(verdicts, released):
    """Leave TURN for APPROACH on ``turn_release_queries`` (3) new queries in a row that find the obstacle
    crossable; one noisy frame in between starts the count again. A box whose far side is unseen is
    approached on its depth so far, which is no verdict: it never releases a TURN."""
    config = ExoConfig()
    controller = GaitController(config)
    phases = []
    for k, crossable in enumerate(verdicts):
        box = Box(2.0, 2.1, 0.05, crossable=crossable is True, measured=crossable != "unmeasured")
        ahead = obstacle(box, 0.0)
        if crossable == "far side unseen":
            ahead = replace(ahead, far_side_seen=False)
        the_query = query((ahead,), t=float(k))
        phases.append(controller.before_step(the_query, _joints(config, "left", float(k)), _IMU).phase)
        if k == 2:  # the same query again counts once only
            assert controller.before_step(the_query, _joints(config, "left", 2.5), _IMU).phase == P.TURN
    expected = [P.TURN] * len(verdicts) if released is None else [P.TURN] * released + [P.APPROACH]
    assert phases == expected
    if released is not None:
        assert controller.machine.log[-1].reason == "crossable again"


# -- 8. a vanished obstacle is a stop; the free ground bounds a walking step ----------------------------

def test_obstacle_lost_while_approaching_latches():
    """Stop, latched, when the track being approached vanishes from a trustworthy query."""
    config = ExoConfig()
    controller = GaitController(config)
    box = Box(2.0, 2.1, 0.05)
    assert controller.before_step(query((obstacle(box, 0.0, id=7),), t=0.0), _joints(config, "left", 0.0),
                                  _IMU).phase == P.APPROACH
    after = controller.before_step(query((), t=1.0), _joints(config, "right", 1.0), _IMU)
    assert after.phase == P.STOP and controller.state.latched == "obstacle lost while approaching"
    assert controller.before_step(query((), t=2.0), _joints(config, "right", 2.0), _IMU).phase == P.STOP
    controller.reset()  # a person checked the path
    assert controller.before_step(query((), t=3.0), _joints(config, "right", 3.0), _IMU).phase == P.WALK


def test_obstacle_fused_into_another_track_is_not_lost():
    """The tracker fused the approached track into an older one (``former_ids``): the same obstacle, so
    the approach goes on under the new id; an unrelated track listed instead is still a loss."""
    config = ExoConfig()
    box = Box(2.0, 2.1, 0.05)
    controller = GaitController(config)
    controller.before_step(query((obstacle(box, 0.0, id=7),), t=0.0), _joints(config, "left", 0.0), _IMU)
    fused = replace(obstacle(box, 0.0, id=3), former_ids=(7,))
    after = controller.before_step(query((fused,), t=1.0), _joints(config, "right", 1.0), _IMU)
    assert after.phase == P.APPROACH and controller.state.tracked_id == 3
    other = GaitController(config)
    other.before_step(query((obstacle(box, 0.0, id=7),), t=0.0), _joints(config, "left", 0.0), _IMU)
    unrelated = replace(obstacle(box, 0.0, id=3), former_ids=(5,))
    assert other.before_step(query((unrelated,), t=1.0), _joints(config, "right", 1.0), _IMU).phase == P.STOP


def test_obstacle_crossed_by_the_tracker_is_not_lost():
    """Walk on when the approached track is still listed but marked crossed (it went behind)."""
    config = ExoConfig()
    controller = GaitController(config)
    box = Box(2.0, 2.1, 0.05)
    controller.before_step(query((obstacle(box, 0.0, id=7),), t=0.0), _joints(config, "left", 0.0), _IMU)
    behind = replace(obstacle(box, 0.0, id=7), crossed=True)
    assert controller.before_step(query((behind,), t=1.0), _joints(config, "right", 1.0), _IMU).phase == P.WALK


def test_walking_step_stays_on_the_free_ground():
    """Shorten a walking step so the toe lands the safety buffer short of where the free ground ends,
    stop when not even the shortest step fits, and walk on once more ground is seen."""
    config = ExoConfig()
    leg, buffer = config.leg, config.planner.safety_buffer_m
    controller = GaitController(config)
    joints = _joints(config, "left", 0.0)
    lead_ankle = float(ankle_ahead_of_hip(joints.angles_rad[0], joints.angles_rad[1], leg))
    command = controller.before_step(query((), t=0.0, free_length_m=0.9), joints, _IMU)
    assert command.phase == P.WALK and command.step_length_m < float(gait_step_length(1.0, leg, config.gait))
    assert lead_ankle + command.step_length_m + leg.ankle_to_toe_m == pytest.approx(0.9 - buffer)
    end = command.trajectory.poses[-1]
    landed = float(ankle_ahead_of_hip(end[2], end[3], leg)) + float(-ankle_ahead_of_hip(end[0], end[1], leg))
    assert landed == pytest.approx(command.step_length_m, abs=1e-6)
    stopped = controller.before_step(query((), t=1.0, free_length_m=0.5), joints, _IMU)
    assert stopped.phase == P.STOP and controller.machine.log[-1].reason == "no free ground ahead"
    assert controller.before_step(query((), t=2.0, free_length_m=5.0), joints, _IMU).phase == P.WALK


# -- 9. the abled leg's landing is judged from where the affected foot did land -------------------------

def test_abled_landing_measured_from_the_executed_affected_step():
    """Latch a stop when the abled step clears the far edge by the margin only as planned, not as executed
    (the affected step fell 9.5 mm short, within its tolerance)."""
    config = ExoConfig()
    controller, command = _into_crossing(config)
    crossing = controller.state.crossing
    executed = command.step_length_m - 0.0095
    over = controller.before_step(query((), t=1.0, age_s=0.0), _joints(config, "left", 1.1), _IMU,
                                  (StepEvent(t=1.0, leg="left", step_length_m=executed, heading_rad=0.0),))
    assert over.phase == P.CROSS_ABLED
    planned_need = crossing_step_length(crossing.near_m - command.step_length_m, crossing.depth_m, config, 0.0)
    abled = StepEvent(t=2.0, leg="right", step_length_m=planned_need + 0.001, heading_rad=0.0)
    after = controller.before_step(query((), t=2.0, age_s=0.0), _joints(config, "right", 2.1), _IMU, (abled,))
    assert after.phase == P.STOP and controller.state.latched == "abled leg did not land beyond the obstacle"


# -- 10. a reading of the wrong shape is a fault, not a crash -------------------------------------------

@pytest.mark.parametrize("angles", [np.zeros(3), np.zeros(5), np.array([0.3, np.nan, -0.2, 0.2]),
                                    np.array([np.nan, 0.1, -0.2, 0.2])], ids=["3", "5", "nan-knee", "nan-hip"])
def test_malformed_joint_reading_is_a_fault(angles):
    """Stop with a joint fault, before anything reads the pose, on angles of the wrong shape or not finite."""
    config = ExoConfig()
    controller = GaitController(config)
    command = controller.before_step(query((obstacle(Box(0.9, 1.0, 0.05), 0.0),)),
                                     JointReading(t=0.0, angles_rad=angles, rates_rad_s=np.zeros(4)), _IMU)
    assert command.phase == P.STOP and controller.machine.log[-1].reason.startswith("joint fault: expected finite")


# -- 11. re-used queries and frames older than the last heel strike -------------------------------------

def test_reused_query_is_refused():
    """Stop on a query no newer than the one the last step was planned on; walk on the next new one."""
    config = ExoConfig()
    controller = GaitController(config)
    the_query = query((), t=5.0)
    assert controller.before_step(the_query, _joints(config, "left", 0.0), _IMU).phase == P.WALK
    assert controller.before_step(the_query, _joints(config, "right", 1.0), _IMU).phase == P.STOP
    assert controller.machine.log[-1].reason == "step query not newer than the last one used"
    assert controller.before_step(query((), t=6.0), _joints(config, "right", 2.0), _IMU).phase == P.WALK


def test_crossing_waits_for_a_frame_after_the_heel_strike():
    """Start no crossing step on a frame taken before the last heel strike; start it on the next frame."""
    config = ExoConfig()
    controller = GaitController(config)
    pose = standing_pose(config, config.crossing.abled_side)
    toe = config.leg.ankle_to_toe_m + ankle_ahead_of_hip(pose[2], pose[3], config.leg)
    box = Box(toe + 0.08, toe + 0.18, 0.05)
    strike = (StepEvent(t=1.0, leg=config.crossing.abled_side, step_length_m=0.48, heading_rad=0.0),)
    joints = _joints(config, config.crossing.abled_side, 1.02)
    old = controller.before_step(query((obstacle(box, 0.0),), t=1.0, age_s=0.05), joints, _IMU, strike)
    assert old.phase == P.STOP and controller.machine.log[-1].reason == "no frame since the last heel strike"
    new = controller.before_step(query((obstacle(box, 0.0),), t=1.1, age_s=0.03), replace(joints, t=1.1), _IMU)
    assert new.phase == P.CROSS_AFFECTED


# -- 12. the height's own uncertainty --------------------------------------------------------------------

def test_height_uncertainty_widens_the_clearance():
    """Refuse as too high a low obstacle whose height is uncertain by 7 cm (3 sigma 21 cm), though its
    distance is well known."""
    config = ExoConfig()
    pose = standing_pose(config, config.crossing.abled_side)
    toe = config.leg.ankle_to_toe_m + ankle_ahead_of_hip(pose[2], pose[3], config.leg)
    box = Box(toe + 0.08, toe + 0.18, 0.05)
    for sigma, phase in ((0.003, P.CROSS_AFFECTED), (0.07, P.TURN)):
        controller = GaitController(config)
        uncertain = replace(obstacle(box, 0.0), height_sigma_m=sigma)
        command = controller.before_step(query((uncertain,)), _joints(config, config.crossing.abled_side, 0.0),
                                         _IMU)
        assert command.phase == phase
    assert controller.machine.log[-1].reason.startswith("not crossable: too high")


# -- 15. the controller's staleness threshold is the authority ------------------------------------------

@pytest.mark.parametrize("age, phase", [(0.27, P.WALK), (0.35, P.STOP)])
def test_controller_judges_staleness(age, phase):
    """Judge the frame age against planner.max_perception_age_s (0.3 s), not the tracker's "stale"
    reason (its stale_s is 0.25 s)."""
    config = ExoConfig()
    controller = GaitController(config)
    stale_for_tracker = query((), age_s=age, reasons=("stale",))
    assert controller.before_step(stale_for_tracker, _joints(config, "left", 0.0), _IMU).phase == phase
    if phase == P.STOP:
        assert controller.machine.log[-1].reason == "stale perception"


# -- 17. the crossability cache is bounded ----------------------------------------------------------------

def test_crossable_cache_is_bounded():
    """Keep at most 64 crossability verdicts however many noisy obstacle sizes come."""
    config = ExoConfig()
    controller = GaitController(config)
    for k in range(80):
        box = Box(2.0, 2.1 + 0.001 * k, 0.05)
        controller.before_step(query((obstacle(box, 0.0),), t=float(k)), _joints(config, "left", float(k)), _IMU)
    assert len(controller._crossable_cache) == 64


@pytest.mark.parametrize("gap_beyond_buffer_m, resumes", [(0.005, True), (-0.005, False)])
def test_a_toe_measured_in_the_error_band_stops_and_resumes_into_the_crossing(gap_beyond_buffer_m, resumes):
    """The abled toe measured within the perception error beyond the safety buffer: stop, not latched, and
    the next fresh query that measures the toe in the window starts the crossing (a simulated trial
    measured its toe 0.3 mm inside that band, then 2.8 mm outside it, and used to stop for good). Measured
    inside the buffer itself: latched, and the same good query leaves it stopped."""
    config = ExoConfig()
    controller = GaitController(config)
    leading = config.crossing.abled_side
    pose = standing_pose(config, leading)
    toe = config.leg.ankle_to_toe_m + ankle_ahead_of_hip(pose[2], pose[3], config.leg)
    buffer = config.planner.safety_buffer_m
    near = Box(toe + buffer + gap_beyond_buffer_m, toe + buffer + gap_beyond_buffer_m + 0.1, 0.05)
    stopped = controller.before_step(query((obstacle(near, 0.0),)), _joints(config, leading, 0.0), _IMU)
    assert stopped.phase == P.STOP and controller.machine.log[-1].latches == (not resumes)
    in_window = Box(toe + 0.06, toe + 0.16, 0.05)
    again = controller.before_step(query((obstacle(in_window, 0.0),), t=1.0), _joints(config, leading, 1.0), _IMU)
    assert again.phase == (P.CROSS_AFFECTED if resumes else P.STOP)
    if resumes:
        assert [r.reason.split(":")[0] for r in controller.machine.log[-3:]] == [
            "recovered", "obstacle ahead", "in the crossing window"]
