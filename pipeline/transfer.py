"""The frame's read-back: device arrays copied to the host in one transfer and one synchronisation."""

from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
import warp as wp

from exocross.kernels import gather_plan, gather_words
from exocross.kernels._storage import packed_offsets
from exocross.kernels.gather import WORD_BYTES, gatherable

from .replay import LaunchGraph

_PACKS_KEPT = 12
"""Array lists whose packed buffers (and graphs) are kept: one per frame size and read-back (a CUDA
frame has three: the ground stage's, the measure stage's and the rest), for four frame sizes."""


class _Pack:
    """One device buffer holding a list of arrays back to back, its pinned host copy and the host
    views of each array in that copy. ``copy`` gathers the arrays into the buffer (one launch of
    ``gather_words`` for the contiguous ones, a device-to-device copy for any other) and sends the
    buffer to the host in one transfer; with ``graph`` that replays as one graph from the second call
    on (``LaunchGraph``)."""

    def __init__(self, arrays: Sequence[wp.array], graph: bool):
        self.device = arrays[0].device
        offsets, total = packed_offsets([a.size * wp.types.type_size_in_bytes(a.dtype) for a in arrays])
        self._device_buffer = wp.empty(max(total, 1), dtype=wp.uint8, device=self.device)
        # pinned, so a CUDA device copies into it asynchronously (a CPU device's arrays need no pinning)
        self._host_buffer = wp.empty(max(total, 1), dtype=wp.uint8, device="cpu", pinned=self.device.is_cuda)
        # 43 arrays a frame: one device copy each took 4-10 us of an H200's time (and of its graph)
        gathered = [k for k, a in enumerate(arrays) if gatherable(a)]
        self._gather = gather_plan([arrays[k] for k in gathered], [offsets[k] for k in gathered]) if gathered else None
        self._buffer_words = wp.array(ptr=self._device_buffer.ptr, dtype=wp.int32, shape=(total // WORD_BYTES,),
                                      device=self.device, copy=False)
        copied = [k for k, a in enumerate(arrays) if a.size and k not in gathered]
        self._copied = [(wp.array(ptr=self._device_buffer.ptr + offsets[k], dtype=arrays[k].dtype,
                                  shape=arrays[k].shape, device=self.device, copy=False), arrays[k]) for k in copied]
        self.host_views = [wp.array(ptr=self._host_buffer.ptr + offset, dtype=a.dtype, shape=a.shape,
                                    device="cpu", copy=False).numpy() for a, offset in zip(arrays, offsets)]
        self._graph = LaunchGraph(self.device, enabled=graph)

    def _queue(self) -> None:
        if self._gather is not None:
            gather_words(self._gather, self._buffer_words)
        for slot, a in self._copied:
            wp.copy(slot, a)
        wp.copy(self._host_buffer, self._device_buffer)

    def copy(self) -> None:
        """Queue this frame's transfer of the arrays into ``host_views``."""
        self._graph.run("the pack's arrays", self._queue)  # one key: the pack's buffers never change


class HostMirror:
    """Host copies of device arrays, refreshed by one gathered transfer and a single synchronisation
    per ``fetch``, instead of one copy per array (46 a frame, each tens of microseconds of Python). On
    the CPU the arrays are read in place.

    The returned NumPy arrays are views of pinned host memory (or, on the CPU, of the arrays
    themselves): they are valid until the next ``fetch`` of the same arrays.

    Args:
        graph: On CUDA, replay a list's gathering copies as one CUDA graph from its second fetch on.
    """

    def __init__(self, graph: bool = True):
        self.graph = graph
        self._packs: OrderedDict[tuple, _Pack] = OrderedDict()

    def fetch(self, arrays: Sequence[wp.array]) -> list[np.ndarray]:
        """Host views of ``arrays`` (all on one device), current as of this call."""
        views = self.queue(arrays)
        if arrays:
            wp.synchronize_device(arrays[0].device)
        return views

    def queue(self, arrays: Sequence[wp.array]) -> list[np.ndarray]:
        """Queue the transfer of ``arrays`` (all on one device) and return their host views, current once
        the device is synchronised (on the CPU at once)."""
        if not arrays or arrays[0].device.is_cpu:
            return [a.numpy() for a in arrays]
        key = tuple((a.ptr, a.shape, a.strides, a.dtype) for a in arrays)
        pack = self._packs.get(key)
        if pack is None:
            pack = self._packs[key] = _Pack(arrays, self.graph)
            if len(self._packs) > _PACKS_KEPT:
                self._packs.popitem(last=False)
        else:
            self._packs.move_to_end(key)
        pack.copy()
        return list(pack.host_views)
