"""pytest-benchmark of the ground stage (issue 4's speed goal): ``python -m pytest bench/test_ground_stage.py
--benchmark-only [--bench-device cuda:0]``; with graph replay and without it, as the baseline."""

import pytest

from exocross.pipeline import Perception, PerceptionConfig
from stage import run_stage, stage_frames


@pytest.mark.parametrize("graphs", [True, False], ids=["graphs", "launches"])
def test_ground_stage(benchmark, bench_device, graphs):
    """Upload, geometry, planes, ground and candidates of the polylidar frames in turn."""
    _, frames = stage_frames()
    perception = Perception(PerceptionConfig(graphs=graphs), device=bench_device)
    for frame in frames + frames:
        run_stage(perception, frame)
    state = {"next": 0}

    def one_frame():
        run_stage(perception, frames[state["next"] % len(frames)])
        state["next"] += 1

    benchmark(one_frame)
