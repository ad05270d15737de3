"""Warp kernels and their launch wrappers: arrays in, arrays out, on ``cpu`` or ``cuda``.

Each public function here checks its arguments in Python, launches on the device of its first array
argument and accepts preallocated outputs, so a stage can allocate once and reuse buffers.
"""

from .errors import DeviceError, KernelError, ShapeError
from .render import render_floor_boxes

__all__ = [
    "DeviceError",
    "KernelError",
    "ShapeError",
    "render_floor_boxes",
]
