"""Arrays that are cleared together, allocated as views of one buffer so that one memset clears them."""

import math
from collections.abc import Sequence

import warp as wp

_ALIGNMENT = 16
"""Byte alignment of each array in a packed buffer (a vec4 of float32)."""


def packed_offsets(sizes: Sequence[int]) -> tuple[list[int], int]:
    """Where arrays of ``sizes`` bytes start when packed back to back in one buffer, each 16-byte
    aligned, and the buffer's size [bytes]."""
    offsets, total = [], 0
    for size in sizes:
        offsets.append(total)
        total += -(-size // _ALIGNMENT) * _ALIGNMENT
    return offsets, total


class ArrayGroup:
    """Arrays allocated back to back in one zeroed device buffer: ``zero_`` and ``fill_`` clear them all
    with one memset, where a stage would queue one per array each frame (a node of its CUDA graph, a few
    microseconds of the device each).

    Args:
        device: Warp device.
        layout: (shape, dtype) of each array.

    Attributes:
        arrays: The arrays, in ``layout``'s order: contiguous views, each holding the buffer alive.
    """

    def __init__(self, device: wp.DeviceLike, layout: Sequence[tuple[tuple[int, ...], type]]):
        offsets, total = packed_offsets([math.prod(shape) * wp.types.type_size_in_bytes(dtype)
                                         for shape, dtype in layout])
        self._buffer = wp.zeros(max(total // 4, 1), dtype=wp.int32, device=device)
        self.arrays = tuple(wp.array(ptr=self._buffer.ptr + offset, dtype=dtype, shape=shape, device=device, copy=False)
                            for (shape, dtype), offset in zip(layout, offsets))
        for view in self.arrays:
            view._ref = self._buffer  # Warp's reference from a view to its memory's owner

    def zero_(self) -> None:
        """Zero every array (queued on the device)."""
        self._buffer.zero_()

    def fill_(self, value: int) -> None:
        """Set every 4-byte word of every array to ``value`` (queued): for int32 arrays, that value."""
        self._buffer.fill_(value)
