"""The simulated camera: frames perception can consume, and depth that agrees with MuJoCo's own ray caster."""

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from exocross.control import ExoConfig  # noqa: E402
from exocross.pipeline.frame import Frame  # noqa: E402
from exocross.pipeline.geometry import matrix_from_quaternion_wxyz  # noqa: E402
from exocross.sim.camera import CameraMujoco, SimCameraConfig  # noqa: E402
from exocross.sim.errors import SimConfigError  # noqa: E402
from exocross.sim.exo import ExoInterfaceMujoco  # noqa: E402
from exocross.sim.model import CourseBox, build_mjcf, standing_hip_height  # noqa: E402

EXO = ExoConfig()
HIP_HEIGHT = standing_hip_height(EXO.leg)
COURSE = (CourseBox(x=0.6, y=0.0, length=0.2, width=0.5, height=0.1),
          CourseBox(x=1.1, y=-0.25, length=0.15, width=0.3, height=0.2, color=(40.0, 80.0, 200.0)))
NOISE_FREE = SimCameraConfig(noise_coeff=0.0, min_range_m=0.0)


def test_smoke(device):
    """Render a Frame of the configured size with the camera's true pose and the given accelerometer."""
    sim = ExoInterfaceMujoco(EXO, COURSE)
    sim.advance(0.05)
    camera = CameraMujoco(sim.model, SimCameraConfig(width=160, height=90, fx=80.0, fy=80.0), device=device)
    frame = camera.render(sim.data, index=3, t=0.5, accel=sim.camera_accel())
    np.testing.assert_allclose(frame.accel, sim.camera_accel())
    assert isinstance(frame, Frame) and frame.shape == (90, 160) and frame.color.shape == (90, 160, 3)
    np.testing.assert_allclose(frame.pose.position, sim.camera_position())
    np.testing.assert_allclose(matrix_from_quaternion_wxyz(frame.pose.orientation_wxyz), sim.camera_rotation(),
                               atol=1e-9)
    assert (frame.depth > 0).mean() > 0.9 and frame.t == 0.5 and frame.index == 3


@pytest.mark.parametrize("angles, pelvis_z", [
    ((0.0, 0.0, 0.0, 0.0), HIP_HEIGHT),                   # standing: course and floor
    ((0.9, 0.5, -0.2, 0.1), HIP_HEIGHT + 0.1),            # left leg swung up into view
])
def test_matches_mujoco(device, angles, pelvis_z):
    """Agree with mj_multiRay's depth within 1 mm on a noise-free render, the user's legs included."""
    sim = ExoInterfaceMujoco(EXO, COURSE, angles_rad=np.array(angles), pelvis_xz_m=(0.0, pelvis_z))
    camera = CameraMujoco(sim.model, NOISE_FREE, device=device)
    frame = camera.render(sim.data, index=0, t=0.0, accel=sim.camera_accel() + np.array([0.0, -9.8, 0.0]))
    want, geom = camera.mujoco_depth(sim.data)
    got = np.where(frame.depth > 0, frame.depth * frame.depth_scale, np.nan)
    both = np.isfinite(got) & np.isfinite(want)
    assert (np.isfinite(got) == np.isfinite(want)).mean() > 0.999
    error = np.abs(got - want)[both]
    assert (error <= 0.001).mean() > 0.999  # float32 against float64 may flip a silhouette pixel
    assert np.median(error) < 0.0004  # rounding to the 1 mm depth unit
    names = {sim.model.geom(g).name for g in np.unique(geom[geom >= 0])}
    assert {"floor", "obstacle_0", "obstacle_1"} <= names
    if angles[0] > 0.5:
        assert {"left_thigh", "left_shank", "left_foot"} <= names


def test_edge_noise_is_seeded(device):
    """Repeat a frame's noise for its index and change it for the next, with D4xx-like spread."""
    sim = ExoInterfaceMujoco(EXO, COURSE)
    config = SimCameraConfig(width=160, height=90, fx=80.0, fy=80.0, seed=4)
    camera = CameraMujoco(sim.model, config, device=device)
    accel = np.array([0.0, -9.8, 0.0])
    first = camera.render(sim.data, index=1, t=0.0, accel=accel).depth
    again = camera.render(sim.data, index=1, t=0.0, accel=accel).depth
    other = camera.render(sim.data, index=2, t=0.0, accel=accel).depth
    np.testing.assert_array_equal(first, again)
    assert (first != other).mean() > 0.5
    clean = CameraMujoco(sim.model, SimCameraConfig(width=160, height=90, fx=80.0, fy=80.0, noise_coeff=0.0),
                         device=device).render(sim.data, index=1, t=0.0, accel=accel).depth
    valid = (clean > 0) & (first > 0)
    z = clean[valid] * 0.001
    assert 0.003 < np.std((first[valid] * 0.001 - z) / z**2) < 0.005


def test_exception():
    """Reject a model with a geom the ray caster does not draw, and a bad dropout disc."""
    ball = '<geom name="ball" type="sphere" size="0.1" pos="1 0 0.1"/>'
    mjcf = build_mjcf(EXO).replace("<worldbody>", "<worldbody>" + ball)
    with pytest.raises(SimConfigError, match="ball"):
        CameraMujoco(mujoco.MjModel.from_xml_string(mjcf), device="cpu")
    with pytest.raises(SimConfigError, match="dropout_discs"):
        SimCameraConfig(dropout_discs=((0.5, 0.0, 0.1, 1.5),))


@pytest.mark.parametrize("angles", [(0.9, 0.5, -0.2, 0.1), (0.6, 1.3, -0.1, 0.0), (0.3, 0.2, 0.1, 0.4),
                                    (1.1, 1.6, -0.2, 0.1)])
def test_leg_shadows_cover_the_floor_the_legs_hide(angles):
    """Every pixel MuJoCo's ray caster sees on a thigh, shank or foot lower than ``_SHADOW_TOP`` of the
    camera's height (less the capsule's radius) has its ray meet the floor inside one of
    ``leg_shadows_m``'s near rectangles (the frame's ``legs_m``); the last pose lifts a foot as over a box."""
    from exocross.sim.camera import camera_rays
    from exocross.sim.loop import _SHADOW_TOP, leg_shadows_m
    from exocross.sim.model import SimModelConfig

    body = SimModelConfig()
    sim = ExoInterfaceMujoco(EXO, (), angles_rad=np.array(angles), pelvis_xz_m=(0.0, HIP_HEIGHT + 0.05))
    camera = CameraMujoco(sim.model, NOISE_FREE, device="cpu")
    depth, geom = camera.mujoco_depth(sim.data)
    rotation, position = camera.pose(sim.data)
    legs = [sim.model.geom(f"{side}_{part}").id for side in ("left", "right") for part in ("thigh", "shank", "foot")]
    rays = camera_rays(camera.intrinsics) @ rotation.T
    points = position + rays * depth[..., None]
    low = np.isin(geom, legs) & (points[..., 2] < _SHADOW_TOP * position[2] - body.thigh_radius_m)
    assert low.sum() > 50
    floor = rays[low, :2] * (position[2] / -rays[low, 2])[:, None]  # relative to the camera, as the gait frame
    shadows = np.array(leg_shadows_m(sim, body)[0])
    inside = ((floor[:, None, 0] >= shadows[:, 0]) & (floor[:, None, 0] <= shadows[:, 1])
              & (floor[:, None, 1] >= shadows[:, 2]) & (floor[:, None, 1] <= shadows[:, 3])).any(axis=1)
    assert inside.all()
