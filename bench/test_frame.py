"""pytest-benchmark of the whole perception frame (issue 15): ``python -m pytest bench/test_frame.py
--benchmark-only [--bench-device cuda:0]``; ``Perception.process`` per resolution on the device, and the
NumPy / OpenCV baseline (``exocross.pipeline.baseline``) on the host, as ``exocross bench`` compares them."""

import pytest

from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception
from exocross.pipeline.baseline import PerceptionBaseline

RESOLUTIONS = ["424x240", "640x480", "1024x768"]


@pytest.fixture(scope="module", params=RESOLUTIONS)
def frames(request):
    width, height = map(int, request.param.split("x"))
    f = 385.0 * width / 640.0
    return list(FrameSourceDemo(DemoSceneConfig(width=width, height=height, fx=f, fy=f, frame_count=5), device="cpu"))


def _bench_frames(benchmark, runner, frames):
    for frame in frames[:3]:  # load the kernels, capture the graphs
        runner.process(frame)
    state = {"next": 0}

    def one_frame():
        runner.process(frames[state["next"] % len(frames)])  # process() synchronises before it returns
        state["next"] += 1

    benchmark(one_frame)


def test_frame(benchmark, bench_device, frames):
    """Upload to read-back of one demo frame, the frames in turn."""
    _bench_frames(benchmark, Perception(device=bench_device), frames)


def test_frame_baseline(benchmark, frames):
    """The same frames through the NumPy / OpenCV baseline on the host."""
    _bench_frames(benchmark, PerceptionBaseline(), frames)
