"""Replay of a stage's launches as a captured graph (pipeline/replay.py)."""

import numpy as np
import pytest
import warp as wp

from exocross.pipeline.errors import PipelineError
from exocross.pipeline.replay import LaunchGraph


@wp.kernel
def _add_kernel(values: wp.array[float], amount: wp.array[float]):
    values[wp.tid()] += amount[0]


@pytest.mark.parametrize("direct_runs", [1, 3])
def test_a_key_runs_directly_then_is_captured_then_replays(device, direct_runs):
    """Python runs ``launch`` for the first ``direct_runs`` calls of a key and once more for the
    capture; later calls replay the device work (which reads its inputs from device arrays), and a new
    key starts over."""
    values = wp.zeros(4, dtype=float, device=device)
    amount = wp.array([1.0], dtype=float, device=device)
    calls = []

    def launch():
        calls.append(1)
        wp.launch(_add_kernel, dim=4, inputs=[values, amount], device=device)

    graph = LaunchGraph(device, direct_runs=direct_runs)
    for frame in range(direct_runs + 3):
        amount.assign(np.array([frame + 1.0], np.float32))
        graph.run("size A", launch)
    assert len(calls) == direct_runs + 1
    np.testing.assert_array_equal(values.numpy(), sum(range(1, direct_runs + 4)))
    graph.run("size B", launch)
    assert len(calls) == direct_runs + 2


def test_a_graph_needs_a_direct_run_first():
    """The first call loads the kernels' modules, which a capture must not do: at least one direct run."""
    with pytest.raises(PipelineError, match="direct_runs"):
        LaunchGraph("cpu", direct_runs=0)
