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


def test_a_cpu_capture_keeps_the_demo_renderer_of_another_thread_out_of_its_graph():
    """While a graph records on the CPU (``CPU_CAPTURE_LOCK`` held), a demo frame rendered on another
    thread (a live runtime's capture thread) waits: its launches are not recorded, nor replayed later
    into the source's buffers. It renders once the capture ends, the same frame as alone."""
    import threading

    from exocross.pipeline.demo import DemoSceneConfig, FrameSourceDemo
    from exocross.pipeline.replay import CPU_CAPTURE_LOCK

    source = FrameSourceDemo(DemoSceneConfig(width=64, height=48, fx=40.0, fy=40.0, frame_count=2), device="cpu")
    alone = source.render(1)
    rendered = []
    with CPU_CAPTURE_LOCK:
        renderer = threading.Thread(target=lambda: rendered.append(source.render(1)))
        renderer.start()
        renderer.join(timeout=0.5)
        assert renderer.is_alive() and not rendered
    renderer.join(timeout=30)
    assert len(rendered) == 1
    np.testing.assert_array_equal(rendered[0].depth, alone.depth)
    np.testing.assert_array_equal(rendered[0].color, alone.color)
