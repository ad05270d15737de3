"""The demo source: scene geometry, IMU and pose agree with the configured camera."""

import numpy as np
import pytest

from exocross.pipeline import ConfigError, DemoSceneConfig, FrameSourceDemo, open_source
from exocross.pipeline.geometry import GRAVITY, matrix_from_quaternion_wxyz


def test_smoke():
    """Open the demo by name and get the documented walk."""
    source = open_source("demo", device="cpu")
    frame = source.render(0)
    assert frame.shape == (480, 640) and frame.color.shape == (480, 640, 3)
    assert source.frame_count == DemoSceneConfig.walk().frame_count == 75
    assert open_source("demo:walk", device="cpu").config == source.config


def test_floor_depth_matches_geometry():
    """Put the floor where a 0.85 m high camera pitched 55 deg sees it, within the noise model."""
    config = DemoSceneConfig(width=160, height=120, fx=96.25, fy=96.25, boxes=(), dropout=(0, 0, 0))
    frame = FrameSourceDemo(config, device="cpu").render(0)
    # centre pixel: the optical axis meets the floor at range h / sin(pitch)
    centre_range = config.camera_height / np.sin(np.radians(config.pitch_deg))
    patch = frame.depth[58:62, 78:82].astype(np.float64) * config.depth_scale
    assert abs(patch.mean() - centre_range) < 3 * config.noise_coeff * centre_range**2
    # accelerometer reads +g along the up direction expressed in the optical frame
    up = config.world_from_camera().T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(frame.accel, GRAVITY * up, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(frame.accel), GRAVITY)
    np.testing.assert_allclose(matrix_from_quaternion_wxyz(frame.pose.orientation_wxyz),
                               config.world_from_camera(), atol=1e-12)


def test_boxes_and_dropout_visible():
    """Show both boxes nearer than the floor behind them and the dropout as zero depth."""
    frame = FrameSourceDemo(DemoSceneConfig(), device="cpu").render(0)
    assert 500 < (frame.depth == 0).sum() < 20000
    red = (frame.color[..., 0] > 150) & (frame.color[..., 2] < 100)
    blue = (frame.color[..., 2] > 120) & (frame.color[..., 0] < 100)
    assert red.sum() > 2000 and blue.sum() > 1000


def test_walk_moves_camera():
    """Advance the camera by speed / fps each frame."""
    config = DemoSceneConfig(width=32, height=24, fx=20, fy=20, frame_count=3)
    frames = list(FrameSourceDemo(config, device="cpu"))
    steps = np.diff([f.pose.position[0] for f in frames])
    np.testing.assert_allclose(steps, config.speed / config.fps)
    np.testing.assert_allclose(np.diff([f.t for f in frames]), 1.0 / config.fps)


def test_exception():
    """Reject an impossible camera."""
    with pytest.raises(ConfigError, match="camera_height"):
        DemoSceneConfig(camera_height=-1.0)


def test_walk_gait_motion():
    """Bob, sway and speed swing repeat once per step; the accelerometer reads gravity plus the
    camera's acceleration, which a second difference of the rendered poses reproduces."""
    config = DemoSceneConfig.walk(width=32, height=24, fx=20, fy=20)
    source = FrameSourceDemo(config, device="cpu")
    frames = list(source)
    heights = np.array([f.pose.position[2] for f in frames])
    assert heights.max() - heights.min() == pytest.approx(2 * config.bob_m, rel=0.05)
    # pitch sway: the optical axis' elevation angle swings by +-2 deg around 55 deg
    pitch = [np.degrees(np.arcsin(-matrix_from_quaternion_wxyz(f.pose.orientation_wxyz)[2, 2])) for f in frames]
    assert max(pitch) - min(pitch) == pytest.approx(2 * config.pitch_sway_deg, rel=0.05)
    # mean speed along x over whole steps is the configured speed
    step_period = config.step_length_m / config.speed
    n = int(round(4 * step_period * config.fps))
    assert (frames[n].pose.position[0] - frames[0].pose.position[0]) / frames[n].t == pytest.approx(config.speed, rel=1e-3)
    # accelerometer: specific force = R^T (g z + a), with a from poses 1/fps apart
    k, dt = 20, 1.0 / config.fps
    rot = matrix_from_quaternion_wxyz(frames[k].pose.orientation_wxyz)
    p = [source.config.camera_position(i) for i in (k - 1, k, k + 1)]
    coarse = (p[2] - 2 * p[1] + p[0]) / dt**2
    expected = rot.T @ (np.array([0.0, 0.0, GRAVITY]) + coarse)
    np.testing.assert_allclose(frames[k].accel, expected, atol=0.05)
    assert abs(np.linalg.norm(frames[k].accel) - GRAVITY) > 0.01   # the motion shows


def test_walk_turn_noise_and_dropouts():
    """Turn by the configured heading; noisy poses scatter around the truth; dropped poses and
    frames are missing."""
    config = DemoSceneConfig.walk(width=32, height=24, fx=20, fy=20, frame_count=40, turn_deg=45.0, turn_start_s=1.0,
                                  turn_duration_s=1.0, pose_noise_m=0.01, pose_dropout=(5, 8), dropped_frames=(10, 11))
    source = FrameSourceDemo(config, device="cpu")
    frames = list(source)
    assert source.frame_count == len(frames) == 38
    assert [f.index for f in frames if f.pose is None] == [5, 6, 7]
    assert 10 not in [f.index for f in frames]
    last = frames[-1]
    forward = matrix_from_quaternion_wxyz(last.pose.orientation_wxyz)[:, 2]
    assert np.degrees(np.arctan2(forward[1], forward[0])) == pytest.approx(45.0, abs=3.0)
    errors = [f.pose.position - config.camera_position(f.index) for f in frames if f.pose is not None]
    assert 0.006 < np.std(errors) < 0.014
