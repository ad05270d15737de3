"""Replay of a stage's launches as a captured graph (pipeline/replay.py)."""

import numpy as np
import warp as wp

from exocross.pipeline.replay import LaunchGraph


@wp.kernel
def _add_kernel(values: wp.array[float], amount: wp.array[float]):
    values[wp.tid()] += amount[0]


def test_a_key_runs_directly_then_is_captured_then_replays(device):
    """Python runs ``launch`` for the first call of a key and once more for the capture; later calls
    replay the device work (which reads its inputs from device arrays), and a new key starts over."""
    values = wp.zeros(4, dtype=float, device=device)
    amount = wp.array([1.0], dtype=float, device=device)
    calls = []

    def launch():
        calls.append(1)
        wp.launch(_add_kernel, dim=4, inputs=[values, amount], device=device)

    graph = LaunchGraph(device)
    for frame in range(4):
        amount.assign(np.array([frame + 1.0], np.float32))
        graph.run("size A", launch)
    assert len(calls) == 2
    np.testing.assert_array_equal(values.numpy(), 1.0 + 2.0 + 3.0 + 4.0)
    assert not graph.captures("size B")  # a new key runs directly
    graph.run("size B", launch)
    assert len(calls) == 3
    assert graph.captures("size B")
    graph.run("size B", launch)
    assert len(calls) == 4  # captured
    assert not graph.captures("size B")
    graph.run("size B", launch)
    assert len(calls) == 4  # replayed
    assert not LaunchGraph(device, enabled=False).captures("size B")
