"""pytest-benchmark of ``FrameOdometry.track`` per frame on the demo walk: ``python -m pytest
bench/test_odometry.py --benchmark-only``; CPU only (OpenCV features, NumPy solver)."""

import pytest

from exocross.pipeline import DemoSceneConfig, FrameSourceDemo
from exocross.pipeline.odometry import FrameOdometry


@pytest.mark.parametrize("width, height, focal", [(424, 240, 255.0), (640, 480, 385.0)], ids=["424x240", "640x480"])
def test_odometry_track(benchmark, width, height, focal):
    """Track the demo walk frame after frame, walking it forward and back again (the map persists)."""
    config = DemoSceneConfig(width=width, height=height, fx=focal, fy=focal, frame_count=20)
    frames = list(FrameSourceDemo(config, device="cpu"))
    odometry = FrameOdometry()
    for frame in frames:
        odometry.track(frame)
    order = list(range(len(frames) - 2, 0, -1)) + list(range(len(frames)))
    state = {"next": 0}

    def one_frame():
        odometry.track(frames[order[state["next"] % len(order)]])
        state["next"] += 1

    benchmark(one_frame)
