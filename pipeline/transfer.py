"""The frame's read-back: device arrays copied to the host with one synchronisation."""

from collections.abc import Sequence

import numpy as np
import warp as wp


class HostMirror:
    """Pinned host copies of device arrays, refreshed by asynchronous copies and a single
    synchronisation, instead of one blocking copy per array. On the CPU the arrays are read in place.

    The returned NumPy arrays are views of the mirrors (or, on the CPU, of the arrays themselves):
    they are valid until the next ``fetch`` of the same arrays.
    """

    def __init__(self):
        self._mirrors: dict[tuple, wp.array] = {}

    def fetch(self, arrays: Sequence[wp.array]) -> list[np.ndarray]:
        """Host views of ``arrays`` (all on one device), current as of this call."""
        if not arrays or arrays[0].device.is_cpu:
            wp.synchronize()
            return [a.numpy() for a in arrays]
        device = arrays[0].device
        mirrors = []
        for a in arrays:
            key = (a.ptr, a.shape, a.dtype)
            mirror = self._mirrors.get(key)
            if mirror is None:
                mirror = self._mirrors[key] = wp.empty(a.shape, dtype=a.dtype, device="cpu", pinned=True)
            wp.copy(mirror, a)
            mirrors.append(mirror)
        wp.synchronize_device(device)
        return [m.numpy() for m in mirrors]
