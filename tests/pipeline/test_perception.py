"""Perception: the SPEC section 3 result of the stages implemented so far."""

import numpy as np
import pytest

from exocross.pipeline import ConfigError, DemoSceneConfig, FrameSourceDemo, Perception, PerceptionConfig


def test_smoke(device):
    """Process demo frames of two sizes, reporting per-stage timing and no fields it cannot fill."""
    perception = Perception(device=device)
    for width, height in [(64, 48), (80, 60)]:
        config = DemoSceneConfig(width=width, height=height, fx=width * 0.6, fy=width * 0.6, frame_count=2)
        for frame in FrameSourceDemo(config, device="cpu"):
            out = perception.process(frame).to_json()
            assert out["index"] == frame.index and out["t"] == frame.t
            assert set(out) == {"index", "t", "ground", "obstacles", "path", "timing_ms"}
            assert {"upload", "geometry", "ground", "similarity", "measure", "readback", "total"} <= set(out["timing_ms"])
            assert out["timing_ms"]["total"] >= out["timing_ms"]["geometry"] >= 0.0


def test_geometry_stays_on_device(device):
    """Keep the point cloud and normals on the perception device, matching the floor of the scene."""
    config = DemoSceneConfig(width=80, height=60, fx=48.0, fy=48.0, boxes=(), dropout=(0, 0, 0), noise_coeff=0.0)
    frame = FrameSourceDemo(config, device="cpu").render(0)
    perception = Perception(device=device)
    perception.process(frame)
    assert perception._points.device == perception.device
    up = frame.accel / np.linalg.norm(frame.accel)
    normals = perception._normals.numpy()
    valid = ~np.isnan(normals[..., 0])
    assert valid.mean() > 0.95
    error_deg = np.degrees(np.arccos(np.clip(normals[valid] @ up, -1, 1)))
    # 1 mm depth quantisation tilts the far rows' normals by a few degrees
    assert np.median(error_deg) < 0.5 and error_deg.max() < 5.0


def test_exception():
    """Reject an out-of-range config."""
    with pytest.raises(ConfigError, match="max_range_m"):
        PerceptionConfig(max_range_m=0.0)
