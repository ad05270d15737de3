"""pytest-benchmark of the tracker: ``python -m pytest bench/test_tracking.py --benchmark-only``;
one ``Tracker.update`` per call with 1, 10 and 50 obstacles in the walk, visual and positional."""

import copy

import pytest

from exocross.pipeline import PerceptionConfig
from exocross.pipeline.cli import make_tracker
from tracking_cases import grid_walk


@pytest.mark.parametrize("mode", ["visual", "positional"])
@pytest.mark.parametrize("count", [1, 10, 50])
def test_tracker_update(benchmark, mode, count):
    walk = grid_walk(count)
    state = {"next": 0}

    def one_frame():
        k = state["next"] % len(walk)
        if k == 0:   # the walk starts over with an empty memory
            state["tracker"] = make_tracker(mode, PerceptionConfig())
        frame, result = walk[k]
        state["tracker"].update(copy.copy(result), frame)
        state["next"] += 1

    benchmark(one_frame)
