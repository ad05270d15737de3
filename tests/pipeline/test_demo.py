"""The demo source: scene geometry, IMU and pose agree with the configured camera."""

import numpy as np
import pytest

from exocross.pipeline import ConfigError, DemoSceneConfig, FrameSourceDemo, open_source
from exocross.pipeline.geometry import GRAVITY, matrix_from_quaternion_wxyz


def test_smoke():
    """Open the demo by name and get the documented default scene."""
    source = open_source("demo", device="cpu")
    frame = source.render(0)
    assert frame.shape == (480, 640) and frame.color.shape == (480, 640, 3)
    assert source.frame_count == DemoSceneConfig().frame_count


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
