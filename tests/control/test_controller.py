"""The gait controller end to end: the simulated exoskeleton, a tracker's step queries, the refusals."""

from dataclasses import replace

import numpy as np
import pytest

from exocross.control import (ExoConfig, ExoInterface, ExoInterfaceSim, GaitController, GaitPhase, ImuReading,
                              JointReading, StepEvent, execute_step, leg_points)
from exocross.control.controller import _merged_ahead
from exocross.control.joint_pid import leg_slice
from exocross.control.kinematics import ankle_ahead_of_hip
from exocross.control.planner import crossable_from_window, crossing_window

from .world import Box, hip_x, obstacle, query, standing_pose

P = GaitPhase


def _walk(config: ExoConfig, box: Box, *, steps: int = 14, stop_after_crossing: bool = True, hidden_m: float = 0.0,
          after_command=None):
    """Walk the simulated exoskeleton at ``box`` (hiding ``hidden_m`` of floor behind it; ``after_command``
    (controller, command) is called before each command runs); returns (controller, commands, sole points
    per crossing step)."""
    exo = ExoInterfaceSim(config.leg, standing_pose(config, config.crossing.affected_side))
    controller = GaitController(config)
    lead_ankle, events, commands, soles = 0.0, (), [], {}
    for _ in range(steps):
        joints = exo.read_joints()
        # The camera's newest frame is taken now, after the heel strike.
        camera_x = hip_x(lead_ankle, joints.angles_rad, config)
        command = controller.before_step(query((obstacle(box, camera_x, hidden_m=hidden_m),),
                                               t=exo.t, age_s=0.0), joints, exo.read_imu(), events)
        commands.append(command)
        if after_command is not None:
            after_command(controller, command)
        if command.side is None or (stop_after_crossing and command.phase == P.WALK and len(commands) > 1
                                    and commands[-2].phase == P.CROSS_ABLED):
            break
        recorded = []

        def advance(duration_s):
            exo.advance(duration_s)
            recorded.append(exo.read_joints().angles_rad)

        events = execute_step(exo, controller.pid, command, advance).events
        advance(controller.pid.config.control_period_s)  # the camera's next frame comes after the heel strike
        if command.phase in (P.CROSS_AFFECTED, P.CROSS_ABLED):
            soles[command.phase] = _sole_path(np.array(recorded), command.side, lead_ankle, config)
        lead_ankle += sum(e.step_length_m for e in events)
    return controller, commands, soles


def _sole_path(angles: np.ndarray, swing: str, stance_ankle_x: float, config: ExoConfig) -> np.ndarray:
    """World (x, z) of the swing sole's heel and toe over a recorded step, shape (T, 2, 2) [m]."""
    leg = config.leg
    stance = "right" if swing == "left" else "left"
    s, w = (slice(0, 2), slice(2, 4)) if stance == "left" else (slice(2, 4), slice(0, 2))
    stance_points = leg_points(angles[:, s][:, 0], angles[:, s][:, 1], leg)
    hip = np.stack([stance_ankle_x - ankle_ahead_of_hip(angles[:, s][:, 0], angles[:, s][:, 1], leg),
                    leg.ankle_height_m - stance_points.ankle[:, 1]], axis=-1)
    swing_points = leg_points(angles[:, w][:, 0], angles[:, w][:, 1], leg,
                              sole_level=swing != config.crossing.affected_side)
    return np.stack([hip + swing_points.heel, hip + swing_points.toe], axis=1)


def _distance_to_box(points: np.ndarray, box: Box) -> float:
    beside = np.maximum(np.maximum(box.near_m - points[..., 0], points[..., 0] - box.far_m), 0.0)
    return float(np.hypot(beside, np.maximum(points[..., 1] - box.height_m, 0.0)).min())


def test_smoke_sim_is_an_exo_interface():
    """Implement the vendor protocol with the simulated exoskeleton."""
    config = ExoConfig()
    assert isinstance(ExoInterfaceSim(config.leg, np.zeros(4)), ExoInterface)


def test_crosses_an_obstacle_end_to_end():
    """Walk, approach, step over with the affected leg and then the abled leg, walk on; both soles clear the box."""
    config = ExoConfig()
    box = Box(1.6, 1.75, 0.10)
    controller, commands, soles = _walk(config, box)
    phases = [c.phase for c in commands]
    assert phases[0] == P.APPROACH and P.CROSS_AFFECTED in phases
    crossing = phases.index(P.CROSS_AFFECTED)
    assert phases[crossing:crossing + 3] == [P.CROSS_AFFECTED, P.CROSS_ABLED, P.WALK]
    assert commands[crossing].side == config.crossing.affected_side
    assert commands[crossing + 1].side == config.crossing.abled_side
    assert [(r.source, r.target) for r in controller.machine.log] == [
        (P.WALK, P.APPROACH), (P.APPROACH, P.CROSS_AFFECTED), (P.CROSS_AFFECTED, P.CROSS_ABLED),
        (P.CROSS_ABLED, P.WALK)]
    # Executed foot paths (measured angles, not the plan): the margin less a tracking allowance.
    for phase in (P.CROSS_AFFECTED, P.CROSS_ABLED):
        assert _distance_to_box(soles[phase], box) > config.crossing.clearance_margin_m - 0.02, phase
    heel_landing = soles[P.CROSS_AFFECTED][-1, 0, 0]
    assert heel_landing > box.far_m + config.crossing.far_edge_margin_m - 0.01


@pytest.mark.parametrize("hidden_m, beyond_hidden", [(0.07, True), (0.60, False)])
def test_heels_land_beyond_the_floor_the_obstacle_hides(hidden_m, beyond_hidden):
    """A tall box hides the floor just behind it from a hip camera (``hidden_beyond_m``), and a low box
    lying there unseen took a simulated heel. Where the steps reach, both heels land the far-edge margin
    beyond that floor (7 cm of it: both steps 7 cm longer than with none hidden); where they do not
    (60 cm: the step would pass the longest), the margin beyond the far edge, as the paper does, and the
    crossing command says the feet land on floor not seen."""
    config = ExoConfig()
    box = Box(1.6, 1.70, 0.15)
    _, plain_commands, plain_soles = _walk(config, box)
    _, commands, soles = _walk(config, box, hidden_m=hidden_m)
    farther = hidden_m if beyond_hidden else 0.0
    for phase in (P.CROSS_AFFECTED, P.CROSS_ABLED):
        # the executed step within a centimetre of its plan, which adds the perception error (1 cm)
        heel = soles[phase][-1, 0, 0]
        assert heel > box.far_m + farther + config.crossing.far_edge_margin_m - 0.01, phase
        assert heel == pytest.approx(plain_soles[phase][-1, 0, 0] + farther, abs=0.01), phase
        assert _distance_to_box(soles[phase], box) > config.crossing.clearance_margin_m - 0.02, phase
    crossing = next(c for c in commands if c.phase == P.CROSS_AFFECTED)
    plain = next(c for c in plain_commands if c.phase == P.CROSS_AFFECTED)
    assert crossing.step_length_m == pytest.approx(plain.step_length_m + farther, abs=1e-9)
    assert "hides from the camera" not in plain.reason
    abled = next(c for c in commands if c.phase == P.CROSS_ABLED)
    for command in (crossing, abled):  # each crossing step says where its heel lands
        if beyond_hidden:
            assert "heels land beyond the 0.070 m of floor it hides from the camera" in command.reason, command.phase
        else:
            assert "on floor not seen" in command.reason, command.phase


def test_turn_when_too_high():
    """Turn, without a step, before an obstacle too high for the swing."""
    config = ExoConfig()
    controller, commands, _ = _walk(config, Box(1.0, 1.1, 0.25), steps=3)
    assert commands[0].phase == P.TURN and commands[0].side is None
    assert controller.machine.log[-1].reason.startswith("not crossable: too high")


def test_turn_when_perception_says_not_crossable():
    """Turn when perception marks the obstacle not crossable, though it is low."""
    config = ExoConfig()
    controller, commands, _ = _walk(config, Box(1.0, 1.1, 0.05, crossable=False), steps=2)
    assert commands[0].phase == P.TURN
    assert "perception says not crossable" in controller.machine.log[-1].reason


def test_turn_when_landing_is_not_free():
    """Turn when a second obstacle lies where the crossing feet would land: beyond the merge gap (1.5 foot
    lengths, 0.39 m) but inside the landing zone of a first obstacle measured to 2 cm (sigma), which is
    a foot length plus 2 x 5 cm of margin plus 3 sigma (0.42 m) beyond its far edge."""
    config = ExoConfig()
    controller = GaitController(config)
    joints = JointReading(t=0.0, angles_rad=standing_pose(config, "left"), rates_rad_s=np.zeros(4))
    first, second = Box(1.0, 1.1, 0.05), Box(1.5, 1.6, 0.05)
    command = controller.before_step(query((obstacle(first, 0.0, id=1, sigma_m=0.02), obstacle(second, 0.0, id=2))),
                                     joints, _HEALTHY_IMU)
    assert command.phase == P.TURN and controller.machine.log[-1].reason == "not enough free ground beyond the obstacle"


def test_a_window_only_the_obstacles_uncertainty_closes_waits_for_a_surer_look():
    """A 20 cm deep box whose near edge is uncertain (sigma 0.5 m: first tracked inside the self zone,
    simulated trial 805; or a track one frame old) has no crossing window at 3 sigma, but one at the
    planner's perception error: a stop that clears by itself, saying the position is too uncertain, not
    a turn (a turn holds until a crossable verdict, which a box whose far edge lies at the image's
    border from where the user stands never gives: trial 215). Measured to 3 mm on the next query, it is
    approached; a box too long at any error still turns."""
    config = ExoConfig()
    error = config.planner.perception_error_m
    box = Box(1.0, 1.2, 0.05)
    window = crossing_window(0.2, config, error)
    assert window[0] < window[1] and crossing_window(0.2, config, 1.5)[0] > crossing_window(0.2, config, 1.5)[1]
    for far_side_seen in (True, False):
        controller = GaitController(config)
        joints = JointReading(t=0.0, angles_rad=standing_pose(config, "left"), rates_rad_s=np.zeros(4))
        uncertain = replace(obstacle(box, 0.0, sigma_m=0.5), far_side_seen=far_side_seen)
        command = controller.before_step(query((uncertain,)), joints, _HEALTHY_IMU)
        assert command.phase == P.STOP and not controller.state.latched, far_side_seen
        assert controller.machine.log[-1].reason.startswith("no safe approach step: position too uncertain")
        joints = JointReading(t=1.0, angles_rad=standing_pose(config, "left"), rates_rad_s=np.zeros(4))
        sure = replace(obstacle(box, 0.0, sigma_m=0.003), far_side_seen=far_side_seen)
        command = controller.before_step(query((sure,), t=1.0), joints, _HEALTHY_IMU)
        assert command.phase == P.APPROACH, far_side_seen
    controller = GaitController(config)
    joints = JointReading(t=0.0, angles_rad=standing_pose(config, "left"), rates_rad_s=np.zeros(4))
    command = controller.before_step(query((obstacle(Box(1.0, 1.4, 0.05), 0.0, sigma_m=0.5),)), joints, _HEALTHY_IMU)
    assert command.phase == P.TURN and controller.machine.log[-1].reason.startswith("not crossable: too long")


@pytest.mark.parametrize("second, phase, reason", [
    (Box(1.12, 1.15, 0.06), P.APPROACH, "obstacle ahead"),
    (Box(1.25, 1.4, 0.05), P.TURN, "not crossable: too long")])
def test_obstacles_closer_than_a_foot_are_crossed_as_one(second, phase, reason):
    """Obstacles less than 1.5 foot lengths apart (paper eq. 1-2; also one box that perception saw as two
    pieces) are one obstacle from the nearer's near edge to the farther's far edge at the greater height:
    a 15 cm union is approached under the nearer's id, a 40 cm one is too long to cross."""
    config = ExoConfig()
    controller = GaitController(config)
    joints = JointReading(t=0.0, angles_rad=standing_pose(config, "left"), rates_rad_s=np.zeros(4))
    first = Box(1.0, 1.05, 0.05)
    command = controller.before_step(query((obstacle(first, 0.0, id=1), obstacle(second, 0.0, id=2))), joints,
                                     _HEALTHY_IMU)
    assert command.phase == phase and controller.machine.log[-1].reason.startswith(reason)
    if phase == P.APPROACH:
        assert controller.state.tracked_id == 1 and controller.state.tracked_aliases == (2,)
        # the nearer piece's track gone, the farther one left: the same obstacle, not lost
        joints = JointReading(t=1.0, angles_rad=standing_pose(config, "right"), rates_rad_s=np.zeros(4))
        command = controller.before_step(query((obstacle(second, 0.0, id=2),), t=1.0), joints, _HEALTHY_IMU)
        assert command.phase == P.APPROACH


def test_the_abled_heel_lands_as_the_paper_does_when_no_swing_reaches_beyond_the_hidden_floor():
    """An affected step that landed beyond 7 cm of hidden floor, but a crossing asking the abled leg for
    1 m of it: no abled swing reaches so far (the longest step is 0.70 m), so it lands the margin beyond
    the far edge, and its command says on floor not seen (it is not left straddling the box)."""
    config = ExoConfig()
    box = Box(1.6, 1.70, 0.15)

    def ask_too_much(controller, command):
        if command.phase == P.CROSS_AFFECTED:
            controller.state.crossing = replace(controller.state.crossing, hidden_m=1.0)

    _, commands, soles = _walk(config, box, hidden_m=0.07, after_command=ask_too_much)
    abled = next(c for c in commands if c.phase == P.CROSS_ABLED)
    assert abled.side == config.crossing.abled_side and abled.step_length_m is not None
    assert "on floor not seen: no abled swing reaches beyond the floor hidden there" in abled.reason
    assert "hides from the camera" not in abled.reason  # not the affected step's note: it lands short of it
    assert soles[P.CROSS_ABLED][-1, 0, 0] > box.far_m + config.crossing.far_edge_margin_m - 0.01
    assert commands[-1].phase == P.WALK


def test_heels_land_short_of_another_obstacle_beyond_the_hidden_floor():
    """Beyond the merge gap (0.39 m) and the paper's landing zone (0.37 m), a second box 0.40 m behind
    the first lies where feet landing beyond 7 cm of hidden floor would (to 0.44 m): the crossing lands
    as the paper does, and says why."""
    config = ExoConfig()
    controller, joints, toe = _standing_affected_next(config)
    first = Box(toe + 0.08, toe + 0.18, 0.15)
    second = Box(first.far_m + 0.40, first.far_m + 0.50, 0.05)
    command = controller.before_step(query((obstacle(first, 0.0, id=1, hidden_m=0.07), obstacle(second, 0.0, id=2))),
                                     joints, _HEALTHY_IMU)
    assert command.phase == P.CROSS_AFFECTED
    assert "landing beyond the 0.070 m it hides from the camera is where another obstacle lies" in command.reason
    plain, joints, _ = _standing_affected_next(config)
    expected = plain.before_step(query((obstacle(first, 0.0, id=1), obstacle(second, 0.0, id=2))), joints,
                                 _HEALTHY_IMU)
    assert command.step_length_m == expected.step_length_m


def test_merged_obstacles_hide_the_floor_their_farthest_shadow_does():
    """Merged (eq. 1-2), the floor hidden beyond the group's far edge is where the farthest of its parts'
    hidden floors ends: a 15 cm box hiding 20 cm, a low one 5 cm behind it hiding 2 cm, end 1.30 m."""
    tall = replace(obstacle(Box(1.0, 1.1, 0.15), 0.0, id=1), hidden_beyond_m=0.20)
    low = replace(obstacle(Box(1.15, 1.2, 0.03), 0.0, id=2), hidden_beyond_m=0.02)
    merged, members = _merged_ahead([tall, low], ExoConfig())
    assert members == {1, 2} and merged.distance_max_m == pytest.approx(1.2)
    assert merged.hidden_beyond_m == pytest.approx(0.10)
    low = replace(low, hidden_beyond_m=0.15)
    assert _merged_ahead([tall, low], ExoConfig())[0].hidden_beyond_m == pytest.approx(0.15)


_HEALTHY_IMU = ImuReading(t=0.0, yaw_rad=0.0, pitch_rad=0.0, roll_rad=0.0)


def _standing_affected_next(config: ExoConfig) -> tuple[GaitController, JointReading, float]:
    """A new controller, a standing reading with the affected leg next (it would cross) and the leading
    toe ahead of the hips [m]."""
    pose = standing_pose(config, config.crossing.abled_side)
    joints = JointReading(t=0.0, angles_rad=pose, rates_rad_s=np.zeros(4))
    return GaitController(config), joints, config.leg.ankle_to_toe_m + ankle_ahead_of_hip(pose[2], pose[3], config.leg)


def _refusal(config: ExoConfig, **change):
    """The controller's first command with the toe inside the crossing window, after one change."""
    controller, joints, toe = _standing_affected_next(config)
    box = Box(toe + 0.08, toe + 0.18, 0.05)
    imu = change.pop("imu", _HEALTHY_IMU)
    joints = change.pop("joints", joints)
    the_query = change.pop("query") if "query" in change else query((obstacle(box, 0.0),), **change)
    return controller, controller.before_step(the_query, joints, imu)


def test_crossing_window_reached_without_refusal():
    """Enter CROSS_AFFECTED on healthy facts (the baseline for the refusals below)."""
    controller, command = _refusal(ExoConfig())
    assert command.phase == P.CROSS_AFFECTED and command.side == "left"


@pytest.mark.parametrize("change, reason", [
    (dict(query=None), "no step query"),
    (dict(age_s=1.0), "stale perception"),
    (dict(reasons=("pose lost",)), "untrustworthy perception: pose lost"),
    (dict(ground=False, reasons=("no ground",)), "no ground"),
    (dict(imu=ImuReading(t=0.0, yaw_rad=0.0, pitch_rad=0.0, roll_rad=0.0, fault="accelerometer saturated")),
     "IMU fault: accelerometer saturated"),
    (dict(imu=ImuReading(t=0.0, yaw_rad=float("nan"), pitch_rad=0.0, roll_rad=0.0)), "IMU fault: non-finite"),
])
def test_refusals(change, reason):
    """Stop instead of crossing on missing, stale, untrustworthy or groundless perception, or an IMU fault."""
    controller, command = _refusal(ExoConfig(), **change)
    assert command.phase == P.STOP and command.side is None
    assert controller.machine.log[-1].reason.startswith(reason)


@pytest.mark.parametrize("joints, reason", [
    (dict(fault="knee encoder"), "joint fault: knee encoder"),
    (dict(rates_rad_s=np.array([0.0, 9.0, 0.0, 0.0])), "joint fault: joint rate 9.00 rad/s"),
    (dict(angles_rad=np.radians([130.0, 10.0, 0.0, 10.0])), "joint fault: joint angles"),
    (dict(angles_rad=np.array([0.0, np.nan, 0.0, 0.0])), "joint fault: expected finite"),
])
def test_joint_fault_latches(joints, reason):
    """Stop on a joint fault and stay stopped when it clears, until reset."""
    config = ExoConfig()
    healthy = JointReading(t=0.0, angles_rad=standing_pose(config, "right"), rates_rad_s=np.zeros(4))
    controller, command = _refusal(config, joints=replace(healthy, **joints))
    assert command.phase == P.STOP and controller.machine.log[-1].reason.startswith(reason)
    clear = query((), age_s=0.05)
    assert controller.before_step(clear, healthy, _HEALTHY_IMU).phase == P.STOP
    controller.reset()
    assert controller.before_step(clear, healthy, _HEALTHY_IMU).phase == P.WALK
    assert controller.machine.log[-1].reason == "recovered"


def test_stale_stop_resumes_when_fresh():
    """Resume walking from a stale-perception stop as soon as a fresh query comes."""
    config = ExoConfig()
    controller, command = _refusal(config, age_s=1.0)
    assert command.phase == P.STOP
    joints = JointReading(t=1.0, angles_rad=standing_pose(config, "right"), rates_rad_s=np.zeros(4))
    assert controller.before_step(query(()), joints, _HEALTHY_IMU).phase == P.WALK


def _walk_into(config: ExoConfig, box: Box, phase: GaitPhase, *, steps: int = 14):
    """Walk at ``box`` on fresh queries until a step leaves the controller in ``phase``; returns (controller,
    exo, camera x, joints, heel strikes) for the decision that follows."""
    exo = ExoInterfaceSim(config.leg, standing_pose(config, config.crossing.affected_side))
    controller = GaitController(config)
    lead_ankle, events = 0.0, ()
    for _ in range(steps):
        joints = exo.read_joints()
        camera = hip_x(lead_ankle, joints.angles_rad, config)
        if controller.machine.phase == phase:
            return controller, exo, camera, joints, events
        command = controller.before_step(query((obstacle(box, camera),), t=exo.t, age_s=0.0), joints,
                                         exo.read_imu(), events)
        events = execute_step(exo, controller.pid, command, exo.advance).events
        exo.advance(controller.pid.config.control_period_s)  # the next frame comes after the heel strike
        lead_ankle += sum(e.step_length_m for e in events)
    raise AssertionError(f"never reached {phase.name}")


def test_stale_perception_mid_crossing_stops_straddling():
    """Stop with the affected leg over when perception goes stale, then finish with the abled leg once fresh."""
    config = ExoConfig()
    box = Box(1.6, 1.75, 0.10)
    controller, exo, camera, joints, events = _walk_into(config, box, P.CROSS_AFFECTED, steps=12)
    command = controller.before_step(query((obstacle(box, camera),), t=exo.t, age_s=1.0), joints, exo.read_imu(),
                                     events)
    assert command.phase == P.STOP and controller.state.affected_step_m is not None
    fresh = controller.before_step(query((obstacle(box, camera),), t=exo.t + 0.1, age_s=0.0),
                                   exo.read_joints(), exo.read_imu())
    assert fresh.phase == P.CROSS_ABLED and fresh.side == config.crossing.abled_side
    assert controller.machine.log[-1].reason == "recovered while straddling"


def test_a_stop_right_after_the_crossing_resumes_walking_not_crossing():
    """The crossing is over once the abled leg landed beyond, even when the same decision stops at once (an
    unmeasured obstacle right ahead): the stop resumes with a walking step, never another abled-leg crossing swing
    planned over the obstacle behind (a simulated trial looped on it), and that first step after the
    crossing leaves forward (the extra key pose of ``step_trajectory``'s ``leave_forward``)."""
    config = ExoConfig()
    box, ghost = Box(1.6, 1.75, 0.10), Box(2.0, 2.2, 0.0, measured=False)  # no step fits before it
    controller, exo, camera, joints, events = _walk_into(config, box, P.CROSS_ABLED)
    seen = (obstacle(box, camera), obstacle(ghost, camera, id=2))
    command = controller.before_step(query(seen, t=exo.t, age_s=0.0), joints, exo.read_imu(), events)
    reasons = [r.reason for r in controller.machine.log[-2:]]
    assert command.phase == P.STOP and reasons == ["crossing complete", "obstacle not measured"]
    assert controller.state.affected_step_m is None and controller.state.crossing is None
    resumed = controller.before_step(query((obstacle(box, camera),), t=exo.t + 0.1, age_s=0.0),
                                     exo.read_joints(), exo.read_imu())
    assert resumed.phase == P.WALK and controller.machine.log[-1].reason == "recovered"
    assert resumed.side == config.crossing.affected_side
    later = controller.before_step(query((obstacle(box, camera),), t=exo.t + 0.2, age_s=0.0),
                                   exo.read_joints(), exo.read_imu())
    # the leave pose, in the first step after the crossing only
    assert len(resumed.trajectory.times_s) == len(later.trajectory.times_s) + 1


@pytest.mark.parametrize("apart_m, alternate", [(0.0, True), (0.03, True), (0.10, False)])
def test_with_the_feet_together_the_legs_alternate(apart_m, alternate):
    """A short step that lands its foot level with the other (4 cm commanded, 0-2 cm executed) leaves
    the order of the feet to encoder noise: the leg that did not step last steps next. With the feet a
    real step apart the one behind steps, whichever stepped last."""
    config = ExoConfig()
    controller = GaitController(config)
    imu = ImuReading(t=0.0, yaw_rad=0.0, pitch_rad=0.0, roll_rad=0.0)
    # the right ankle apart_m ahead of the left one, knees straight
    hips = np.linspace(0.0, 0.3, 3001)
    right_hip = hips[np.argmin([abs(ankle_ahead_of_hip(h, 0.0, config.leg) - apart_m) for h in hips])]
    pose = np.zeros(4)
    pose[leg_slice("right").start] = right_hip
    sides = []
    for k in range(3):
        joints = JointReading(t=float(k), angles_rad=pose, rates_rad_s=np.zeros(4))
        sides.append(controller.before_step(query((), t=float(k)), joints, imu, ()).side)
    if alternate:
        assert sides[0] != sides[1] and sides[2] == sides[0]
    else:
        assert sides == ["left", "left", "left"]   # the left foot is 10 cm behind


def test_step_events_report_the_executed_length():
    """Report one StepEvent per step with the executed ankle-to-ankle length and the IMU heading."""
    config = ExoConfig()
    exo = ExoInterfaceSim(config.leg, standing_pose(config, "left"))
    exo.yaw_rad = 0.25
    controller = GaitController(config)
    command = controller.before_step(query(()), exo.read_joints(), exo.read_imu())
    assert command.phase == P.WALK and command.side == "right"
    start_t = exo.t
    result = execute_step(exo, controller.pid, command, exo.advance)
    events = result.events
    assert len(events) == 1 and events[0].leg == "right" and events[0].heading_rad == 0.25
    # it ended on the heel strike's control period, after the trajectory
    period = controller.pid.config.control_period_s
    assert command.trajectory.duration_s <= result.ended_s == pytest.approx(exo.t - start_t, abs=1e-9)
    assert result.ended_s - period < max(command.trajectory.duration_s, events[0].t - start_t) + 1e-9
    assert events[0].step_length_m == pytest.approx(command.step_length_m, abs=0.008)  # 7.2 mm measured
    exo.imu_fault = "lost"
    events = execute_step(exo, controller.pid,
                          controller.before_step(query((), t=exo.t, age_s=0.0), exo.read_joints(), _HEALTHY_IMU),
                          exo.advance).events
    assert events[0].leg == "left" and events[0].heading_rad is None


@pytest.mark.parametrize("events", [(), "short"], ids=["no heel strike", "short step"])
def test_short_crossing_step_latches(events):
    """Stop, latched, when the affected leg's crossing step reports no heel strike or lands short of the far edge."""
    config = ExoConfig()
    controller, command = _refusal(config)
    assert command.phase == P.CROSS_AFFECTED
    if events == "short":
        events = (StepEvent(t=1.0, leg=command.side, step_length_m=command.step_length_m - 0.05, heading_rad=0.0),)
    joints = JointReading(t=1.0, angles_rad=standing_pose(config, "left"), rates_rad_s=np.zeros(4))
    after = controller.before_step(query(()), joints, _HEALTHY_IMU, events)
    assert after.phase == P.STOP
    assert controller.machine.log[-1].reason == "affected leg did not land beyond the obstacle"
    assert controller.before_step(query(()), joints, _HEALTHY_IMU).phase == P.STOP  # latched


@pytest.mark.parametrize("short_of_margin_m, phase", [(-0.002, P.CROSS_ABLED), (0.008, P.CROSS_ABLED),
                                                     (0.012, P.STOP)])
def test_crossing_step_judged_by_the_heel_beyond_the_far_edge(short_of_margin_m, phase):
    """The affected leg is over when its heel landed ``far_edge_margin_m`` less ``affected_step_error_m``
    (1 cm) beyond the far edge as measured: a step short of its plan by the perception error the plan
    added on top and up to that step error is over (a tall box's swing lands about 1 cm short in the
    simulator), one that leaves less is not."""
    config = ExoConfig()
    controller, command = _refusal(config)
    crossing = controller.state.crossing
    assert command.phase == P.CROSS_AFFECTED and crossing.error_m >= 0.01
    beyond = crossing.near_m + crossing.depth_m + config.crossing.far_edge_margin_m + config.leg.ankle_to_heel_m
    assert command.step_length_m == pytest.approx(beyond + crossing.error_m)
    events = (StepEvent(t=1.0, leg=command.side, step_length_m=beyond - short_of_margin_m, heading_rad=0.0),)
    joints = JointReading(t=1.2, angles_rad=standing_pose(config, "left"), rates_rad_s=np.zeros(4))
    assert controller.before_step(query((), t=1.2), joints, _HEALTHY_IMU, events).phase == phase
    if phase == P.STOP:
        assert controller.machine.log[-1].reason == "affected leg did not land beyond the obstacle"


@pytest.mark.parametrize("toe_gap_m, phase", [(1.5, P.APPROACH), (0.5, P.APPROACH), (0.1, P.STOP)])
def test_unseen_far_side_is_approached_but_never_crossed(toe_gap_m, phase):
    """An obstacle not yet seen whole (cut by the image's far border; perception's "not crossable" no
    verdict) is walked towards, never turned away from, and stops the gait where the crossing would start."""
    config = ExoConfig()
    controller, joints, toe = _standing_affected_next(config)
    box = Box(toe + toe_gap_m, toe + toe_gap_m + 0.1, 0.08, crossable=False)
    cut = replace(obstacle(box, 0.0), far_side_seen=False)
    command = controller.before_step(query((cut,)), joints, _HEALTHY_IMU)
    assert command.phase == phase
    if phase == P.APPROACH:
        assert command.side is not None and 0.0 < command.step_length_m < toe_gap_m
    else:
        assert controller.machine.log[-1].reason == "obstacle not measured"
    seen = controller.before_step(query((obstacle(box, 0.0),), t=1.0), joints, _HEALTHY_IMU)
    assert seen.phase != P.CROSS_AFFECTED  # seen whole, perception's verdict (not crossable) holds


@pytest.mark.parametrize("toe_gap_m, phase", [(1.4, P.APPROACH), (0.6, P.APPROACH), (0.1, P.STOP)])
def test_unmeasured_obstacle_is_approached_on_its_footprint_but_never_crossed(toe_gap_m, phase):
    """A footprint with no height yet (a box at the image's far border, too few pixels to measure from
    where the user stands: simulated trials stopped 1.4 m before one for good) is walked towards while a
    step fits before the crossing window, and stops the gait, unlatched, where the crossing would start."""
    config = ExoConfig()
    controller, joints, toe = _standing_affected_next(config)
    far = Box(toe + toe_gap_m, toe + toe_gap_m + 0.1, 0.0, measured=False)
    command = controller.before_step(query((obstacle(far, 0.0, id=4),)), joints, _HEALTHY_IMU)
    assert command.phase == phase and controller.state.latched is None
    if phase == P.APPROACH:
        assert command.side is not None and 0.0 < command.step_length_m < toe_gap_m - 0.1
        # a footprint that vanishes (speckle) is no lost obstacle: nothing latches, the walk goes on
        gone = controller.before_step(query((), t=1.0), joints, _HEALTHY_IMU)
        assert gone.phase == P.WALK and controller.state.latched is None
    else:
        assert controller.machine.log[-1].reason == "obstacle not measured"


def test_no_crossing_starts_that_the_abled_leg_cannot_finish():
    """Just beyond a deep box's narrow window (within the perception error beyond its far end, from where a
    crossing may start) the affected leg's swing clears a 30 cm deep, 10.5 cm high box, yet the abled leg, left that far
    behind, finds no swing from where the affected foot lands: the controller turns instead of starting a
    crossing that would leave the user straddling the box (simulated trials did). An 11 cm high one is
    not crossable from the window either once the affected step may land its error long."""
    config = ExoConfig()
    controller, joints, toe = _standing_affected_next(config)
    error, depth, height = 0.02, 0.30, 0.105  # a track of sigma 6.7 mm: 3 sigma is the planner's error
    low, high = crossing_window(depth, config, error)
    gap = high + 0.75 * error
    assert crossable_from_window((low, high), depth, height, config, error_m=error, height_error_m=error)[0]
    ahead = replace(obstacle(Box(toe + gap, toe + gap + depth, height), 0.0, sigma_m=error / 3),
                    height_sigma_m=error / 3)
    command = controller.before_step(query((ahead,)), joints, _HEALTHY_IMU)
    assert command.phase == P.TURN and command.side is None
    assert "the abled leg's swing after the affected one" in controller.machine.log[-1].reason


def test_hovering_heel_reaches_for_the_floor():
    """With no heel strike by the trajectory's end, hold the final pose for ``landing_delay_s``, then flex
    the stance knee at ``landing_knee_rate_rad_s`` up to ``landing_knee_max_rad`` more with the stance hip
    turning so that the ankle stays at the same distance ahead of the hips (the hips sink straight down,
    not forward with the hovering foot); the swing leg holds."""
    config = ExoConfig()
    gait = config.gait
    controller = GaitController(config)
    exo = ExoInterfaceSim(config.leg, standing_pose(config, "left"))
    command = controller.before_step(query(()), exo.read_joints(), exo.read_imu())
    assert command.side == "right" and command.landing.joint == 1  # the left (stance) knee
    references = []
    torques = controller.pid.torques

    def spy(q_ref, *args, **kwargs):
        references.append(np.array(q_ref))
        return torques(q_ref, *args, **kwargs)

    controller.pid.torques = spy
    exo.poll_step_events = lambda: ()  # the heel never strikes
    execute_step(exo, controller.pid, command, exo.advance)
    period = config.joint_control.control_period_s
    end = command.trajectory.sample(command.trajectory.duration_s)[0]
    after = np.array(references[round(command.trajectory.duration_s / period):])
    t = period * np.arange(len(after))
    want = np.clip((t - gait.landing_delay_s) * gait.landing_knee_rate_rad_s, 0.0, gait.landing_knee_max_rad)
    np.testing.assert_allclose(after[:, 1] - end[1], want, atol=period * gait.landing_knee_rate_rad_s + 1e-9)
    np.testing.assert_allclose(after[:, [2, 3]], np.broadcast_to(end[[2, 3]], (len(after), 2)), atol=1e-12)
    assert after[-1, 1] - end[1] == pytest.approx(gait.landing_knee_max_rad)
    stance = leg_points(after[:, 0], after[:, 1], config.leg).ankle  # (x, z) of the ankle from the hips
    start = leg_points(end[0], end[1], config.leg).ankle
    np.testing.assert_allclose(stance[:, 0], start[0], atol=1e-9)
    assert stance[-1, 1] > start[1] + 0.02  # the ankle 2 cm or more nearer the hips: they sank


def test_only_the_stepping_leg_ends_the_step():
    """The other foot touching down again at the trajectory's end does not end the step: the step runs on
    until the stepping leg's own heel strike, and both strikes come back."""
    config = ExoConfig()
    controller = GaitController(config)
    exo = ExoInterfaceSim(config.leg, standing_pose(config, "left"))
    command = controller.before_step(query(()), exo.read_joints(), exo.read_imu())
    assert command.side == "right"
    stance_touch = StepEvent(t=0.5, leg="left", step_length_m=-0.48, heading_rad=0.0)
    polls = iter([(stance_touch,)])
    real_poll = exo.poll_step_events
    exo.poll_step_events = lambda: next(polls, None) or real_poll()
    events = execute_step(exo, controller.pid, command, exo.advance).events
    assert [e.leg for e in events] == ["left", "right"]
    assert events[1].step_length_m == pytest.approx(command.step_length_m, abs=0.008)
