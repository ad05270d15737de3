"""Replay of a stage's launches as one captured graph, so their Python cost is paid once per frame size."""

import threading
from collections.abc import Callable, Hashable
from contextlib import nullcontext

import warp as wp

CPU_CAPTURE_LOCK = threading.RLock()
"""Held while a graph records on the CPU: Warp's CPU capture records the launches of every thread, so
code that launches CPU kernels on a thread of its own while perception runs (a live source's renderer,
``FrameSourceDemo.render``) takes it around its launches, and they are neither recorded nor replayed
(reentrant: a capture inside a capture on the same thread takes it again)."""


class LaunchGraph:
    """Runs ``launch`` directly on the first call for a key (which loads the kernels' modules, as a
    capture must not), captures it into a graph on the next and replays that graph from then on: a CUDA
    graph on CUDA, Warp's recorded operation stream on the CPU. Each Warp launch costs tens of
    microseconds of Python; a stage of 40 launches replays in one call.

    ``launch`` must only queue device work on preallocated arrays: no allocation, no read back, and
    whatever changes from frame to frame must be in device arrays, since the graph keeps the launch
    arguments of its capture. Anything else (buffers, image size, intrinsics) belongs in the key: a
    new key captures again.

    Args:
        device: Warp device the launches run on.
        enabled: False runs ``launch`` directly every time (for debugging and comparison).
    """

    def __init__(self, device: wp.DeviceLike, enabled: bool = True):
        self.device = wp.get_device(device)
        self.enabled = enabled
        self._key: Hashable = None
        self._graph = None
        self._ran_directly = False

    def captures(self, key: Hashable) -> bool:
        """Whether the next ``run`` with ``key`` records the graph. On the CPU a capture records every
        launch on the device, whichever thread makes it, so it must not run beside another thread's."""
        return self.enabled and key == self._key and self._ran_directly and self._graph is None

    def run(self, key: Hashable, launch: Callable[[], None]) -> None:
        """Queue ``launch``'s work for this frame."""
        if not self.enabled:
            launch()
            return
        if key != self._key:
            self._key, self._graph, self._ran_directly = key, None, False
        if not self._ran_directly:
            self._ran_directly = True
            launch()
            return
        if self._graph is None:
            with CPU_CAPTURE_LOCK if self.device.is_cpu else nullcontext(), \
                    wp.ScopedCapture(device=self.device) as capture:
                launch()
            self._graph = capture.graph
        wp.capture_launch(self._graph)
