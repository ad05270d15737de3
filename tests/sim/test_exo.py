"""ExoInterfaceMujoco: the control protocol, gravity, torque signs, accelerometer, heel strikes, clearance."""

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from exocross.control import ExoConfig, ExoInterface, gravity_torques  # noqa: E402
from exocross.pipeline.geometry import GRAVITY, accel_from_rotation, world_from_camera  # noqa: E402
from exocross.sim.clearance import foot_clearance  # noqa: E402
from exocross.sim.errors import SimConfigError  # noqa: E402
from exocross.sim.exo import ExoInterfaceMujoco  # noqa: E402
from exocross.sim.model import CourseBox, SimModelConfig, standing_hip_height  # noqa: E402

EXO = ExoConfig()
HIP_HEIGHT = standing_hip_height(EXO.leg)
IN_THE_AIR = (0.0, HIP_HEIGHT + 0.3)  # hips high enough that no foot reaches the floor


def test_smoke():
    """Implement control's ExoInterface protocol and read back the initial state."""
    sim = ExoInterfaceMujoco(EXO, angles_rad=np.array([0.2, 0.1, 0.0, 0.3]), pelvis_xz_m=IN_THE_AIR)
    assert isinstance(sim, ExoInterface)
    reading = sim.read_joints()
    np.testing.assert_allclose(reading.angles_rad, [0.2, 0.1, 0.0, 0.3])
    assert reading.rates_rad_s.shape == (4,) and reading.fault is None
    imu = sim.read_imu()
    assert (imu.yaw_rad, imu.pitch_rad, imu.roll_rad) == (0.0, 0.0, 0.0)
    assert sim.poll_step_events() == ()


def test_edge_gravity_falls_and_holds():
    """Let a raised unpowered leg fall, hold it with control's gravity torques, and keep the guided hips still."""
    start = np.array([0.6, 0.4, 0.6, 0.4])
    sim = ExoInterfaceMujoco(EXO, angles_rad=start, pelvis_xz_m=IN_THE_AIR)
    for _ in range(150):  # right leg held by the controller's own gravity model, left leg unpowered
        sim.send_torques(np.concatenate([np.zeros(2), gravity_torques(sim.read_joints().angles_rad[2:], EXO.leg)]))
        sim.advance(0.002)
    angles = sim.read_joints().angles_rad
    assert angles[0] < start[0] - 0.3  # fell towards hanging
    np.testing.assert_allclose(angles[2:], start[2:], atol=0.02)  # held
    np.testing.assert_allclose(sim.pelvis_position()[[0, 2]], IN_THE_AIR, atol=1e-3)


def test_torque_signs():
    """Flex the hip with positive hip torque (foot forward) and the knee with positive knee torque (shank back)."""
    sim = ExoInterfaceMujoco(EXO, pelvis_xz_m=IN_THE_AIR)
    hold = np.concatenate([gravity_torques(np.zeros(2), EXO.leg)] * 2)
    sim.send_torques(hold + np.array([20.0, 0.0, 0.0, 10.0]))
    sim.advance(0.1)
    angles = sim.read_joints().angles_rad
    assert angles[0] > 0.05 and angles[3] > 0.05
    left_knee, left_hip = sim.data.body("left_shank").xpos, sim.data.site("left_hip").xpos
    assert left_knee[0] - left_hip[0] > 0.02  # the left thigh swung forward
    right_knee, right_ankle = sim.data.body("right_shank").xpos, sim.ankle_positions()["right"]
    assert right_ankle[0] - right_knee[0] < -0.02  # the right shank swung back


def test_accelerometer_at_rest():
    """Read +g along up in the camera's optical frame when standing still, as a RealSense does."""
    config = SimModelConfig(camera_pitch_deg=40.0)
    sim = ExoInterfaceMujoco(EXO, config=config)
    sim.advance(0.3)
    accel = sim.camera_accel()
    rotation = sim.camera_rotation()
    np.testing.assert_allclose(rotation, world_from_camera(math.radians(40.0)), atol=1e-3)
    np.testing.assert_allclose(accel, accel_from_rotation(rotation), atol=0.02)
    assert abs(rotation.T @ np.array([0.0, 0.0, 1.0]) @ accel - GRAVITY) < 0.02
    assert accel[1] < -7.0  # a camera pitched 40 deg down reads "up" mostly along -y (image up)
    pose = sim.camera_pose()
    np.testing.assert_allclose(pose.position, [config.camera_ahead_of_hip_m, 0.0, config.camera_height_m], atol=2e-3)


def test_step_event():
    """Report one left heel strike, with the ankle-to-ankle length, when the left leg is driven through a step
    (the stance foot, rising a few mm as the guide lowers the hips, may report its own re-landing)."""
    leg = EXO.leg
    length, theta = leg.thigh_length_m + leg.shank_length_m, 0.25
    start, end = np.array([0.4, 0.4, 0.0, 0.0]), np.array([theta, 0.0, -theta, 0.0])
    # the guide follows the hips over the stance foot and down until the leading heel meets the floor
    x_end = length * math.sin(theta)
    z_end = (length + leg.ankle_height_m) * math.cos(theta) + leg.ankle_to_heel_m * math.sin(theta) - 0.003
    sim = ExoInterfaceMujoco(EXO, angles_rad=start, position_gains=(2000.0, 80.0))  # left foot lifted, flat
    events, dt = [], 0.01
    for k in range(130):
        w = 0.5 - 0.5 * math.cos(math.pi * min((k + 1) * dt, 1.0))
        sim.send_joint_targets(start + (end - start) * w, np.zeros(4))
        sim.set_pelvis_reference(x_end * w, HIP_HEIGHT + (z_end - HIP_HEIGHT) * w)
        sim.advance(dt)
        new = sim.poll_step_events()
        if new:
            ankles = sim.ankle_positions()
            events += [(event, ankles["left"][0] - ankles["right"][0], sim.pelvis_position()[0]) for event in new]
    left = [e for e in events if e[0].leg == "left"]
    assert len(left) == 1, events
    event, ankle_lead, hip_travel = left[0]
    assert event.leg == "left" and event.heading_rad == 0.0 and 0.3 < event.t < 1.2
    assert abs(event.step_length_m - ankle_lead) < 0.01  # read at the strike, within one 10 ms slice
    assert abs(event.step_length_m - 2.0 * length * math.sin(theta)) < 0.05  # the pose's nominal step
    assert abs(event.hip_advance_m - hip_travel) < 0.01  # the stance foot held: encoders see the hips' travel
    assert not sim.clearance().contact


def test_edge_clearance_analytic():
    """Return a sole's height above a box top as its clearance, negative with contact when it sinks in."""
    box = CourseBox(x=0.0, y=0.09, length=0.4, width=0.2, height=0.1)
    far = CourseBox(x=3.0, y=0.0, length=0.2, width=0.2, height=0.1)
    sim = ExoInterfaceMujoco(EXO, (box, far), pelvis_xz_m=(0.0, HIP_HEIGHT + box.height + 0.05))
    clearance = foot_clearance(sim.model, sim.data, 2)
    # straight legs, sole level: the left sole is 5 cm above the box, the right foot beside it farther
    np.testing.assert_allclose(clearance.min_clearance_m, [0.05, 1.0], atol=1e-6)
    assert not clearance.contact
    sim.reset(np.zeros(4), (0.0, HIP_HEIGHT + box.height - 0.01))
    clearance = foot_clearance(sim.model, sim.data, 2)
    np.testing.assert_allclose(clearance.min_clearance_m[0], -0.01, atol=1e-4)
    assert clearance.contact and sim.clearance().contact
    sim.reset_clearance()
    sim.reset(np.zeros(4), (0.0, HIP_HEIGHT + 0.5))
    assert sim.clearance().min_clearance_m[0] > 0.3


def test_exception():
    """Reject a non-positive swing time."""
    with pytest.raises(SimConfigError, match="min_swing_s"):
        ExoInterfaceMujoco(EXO, min_swing_s=0.0)


def test_edge_contact_during_swing():
    """Record a foot-obstacle contact met during a swing, and keep the record until it is reset."""
    box = CourseBox(x=0.35, y=0.09, length=0.1, width=0.2, height=0.3)  # 10 cm ahead of the left toe
    sim = ExoInterfaceMujoco(EXO, (box,), pelvis_xz_m=(0.0, HIP_HEIGHT + 0.02))
    assert sim.clearance().min_clearance_m[0] > 0.05 and not sim.clearance().contact
    sim.send_joint_targets(np.array([0.8, 0.0, 0.0, 0.0]), np.zeros(4))  # kick the straight left leg forward
    sim.advance(0.4)
    assert sim.clearance().contact and sim.clearance().min_clearance_m[0] <= 0.0
    sim.send_joint_targets(np.zeros(4), np.zeros(4))
    sim.advance(0.5)
    sim.reset_clearance()
    assert not sim.clearance().contact and sim.clearance().min_clearance_m[0] > 0.05


def test_abled_ankle_keeps_the_sole_level():
    """Hold the abled (right) sole level in the air whatever the hip and knee do, as control's
    ``leg_points(sole_level=True)`` assumes; the affected (left) foot stays at right angles to its shank."""
    start = np.array([0.3, 0.9, 0.3, 0.9])
    sim = ExoInterfaceMujoco(EXO, angles_rad=start, pelvis_xz_m=IN_THE_AIR)
    assert EXO.crossing.abled_side == "right"
    for hip, knee in ((0.3, 0.9), (-0.2, 0.4), (0.6, 0.2)):
        target = np.array([hip, knee, hip, knee])
        for _ in range(300):
            sim.send_joint_targets(target, np.zeros(4))
            sim.advance(0.002)
        heel, toe = sim.data.site("right_heel").xpos, sim.data.site("right_toe").xpos
        assert abs(toe[2] - heel[2]) < math.sin(math.radians(1.5)) * EXO.leg.foot_length_m  # 0.8 deg measured
        shank = sim.data.site("left_ankle").xpos - sim.data.body("left_shank").xpos
        sole = sim.data.site("left_toe").xpos - sim.data.site("left_heel").xpos
        # the soft passive spring lets the foot droop under its own weight (1.9 deg measured)
        assert abs(shank @ sole) < math.sin(math.radians(3.0)) * np.linalg.norm(shank) * np.linalg.norm(sole)


def test_accelerometer_follows_the_motion():
    """Read the specific force of a camera swayed back and forth by the guide as the second derivative of
    its own path (central differences over 10 ms, against the reading centred on the same instant) plus
    gravity, within 0.1 m/s^2; the sway peaks near 2 m/s^2 (MuJoCo's accelerometer sensor misses the
    guide's implicit damping, which this reading must not)."""
    sim = ExoInterfaceMujoco(EXO, pelvis_xz_m=IN_THE_AIR)
    amplitude, omega = 0.05, 2.0 * math.pi
    positions, readings = [], []
    for _ in range(600):
        sim.set_pelvis_reference(amplitude * math.sin(omega * (sim.t + 0.001)), IN_THE_AIR[1])
        sim.send_torques(np.concatenate([gravity_torques(np.zeros(2), EXO.leg)] * 2))
        sim.advance(0.001)
        positions.append(sim.camera_position())
        readings.append(sim.camera_rotation() @ sim.camera_accel())
    p, h = np.array(positions), 0.01
    i = np.arange(200, 580)
    path = (p[i + 10] - 2.0 * p[i] + p[i - 10]) / (h * h) + np.array([0.0, 0.0, GRAVITY])
    reading = np.array(readings)[i + 5]  # centred 5 steps before it is taken
    assert np.abs(path[:, 0]).max() > 1.5
    np.testing.assert_allclose(reading, path, atol=0.1)
