"""Argument checks shared by the wrappers: they run in Python, before any launch."""

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import warp as wp

from .errors import DeviceError, ShapeError


def check_array(
    name: str,
    arr: wp.array,
    *,
    shape: Sequence[int | str],
    dtype=None,
    device: wp.Device | None = None,
    bindings: dict[str, int] | None = None,
) -> wp.array:
    """Check a Warp array's shape, dtype and device; return it unchanged.

    Args:
        name: Argument name used in the message.
        arr: The array to check.
        shape: Expected shape; an int must match exactly, a str names a dimension that must agree
            with every other use of that name in ``bindings``.
        dtype: Expected Warp dtype, or None for any.
        device: Expected device, or None for any.
        bindings: Symbolic dimensions seen so far; updated in place.
    """
    if not isinstance(arr, wp.array):
        raise ShapeError(f"{name}: expected a warp.array, got {type(arr).__name__}")
    if arr.ndim != len(shape):
        raise ShapeError(f"{name}: expected {len(shape)} dimensions {tuple(shape)}, got shape {arr.shape}")
    bindings = {} if bindings is None else bindings
    for axis, (want, got) in enumerate(zip(shape, arr.shape)):
        if isinstance(want, str):
            want = bindings.setdefault(want, got)
        if want != got:
            raise ShapeError(f"{name}: expected shape {tuple(shape)}, got {arr.shape} (axis {axis})")
    if dtype is not None and arr.dtype != dtype:
        raise ShapeError(f"{name}: expected dtype {wp.types.type_repr(dtype)}, got {wp.types.type_repr(arr.dtype)}")
    if device is not None and arr.device != device:
        raise DeviceError(f"{name}: expected device {device}, got {arr.device}")
    return arr


def output_array(name: str, out: wp.array | None, shape: tuple[int, ...], dtype, device) -> wp.array:
    """Return ``out`` after checking it matches, or a new zeroed array when ``out`` is None."""
    if out is None:
        return wp.zeros(shape, dtype=dtype, device=device)
    return check_array(name, out, shape=shape, dtype=dtype, device=device)


@lru_cache(maxsize=64)
def _whole_grid_window(rows: int, cols: int, device: str) -> wp.array:
    """The window (rows, cols, 0, 0) of a whole grid, made once per grid and device (its alias): a call
    without a window allocates nothing (and stays capturable on CUDA once made)."""
    return wp.array(np.array([rows, cols, 0, 0], np.int32), dtype=wp.int32, device=device)


def window_array(name: str, window: wp.array | None, shape: tuple[int, int], device,
                 fits: tuple[str, tuple[int, ...]] | None = None) -> wp.array:
    """A window (rows, cols, v0, u0) of a larger grid of ``shape`` (H, W) [px], shape (4,), int32, on
    ``device``: ``window`` after checking it, or the whole grid when None. Its values are checked where
    they can be read at once (on the CPU): inside the grid, and with ``fits`` (a name and a shape) its
    rows and columns no more than that array's first two axes. On CUDA they are the device's at launch,
    and a window out of the grid reads and writes out of bounds."""
    if window is None:
        return _whole_grid_window(shape[0], shape[1], wp.get_device(device).alias)
    check_array(name, window, shape=(4,), dtype=wp.int32, device=device)
    if window.device.is_cpu:
        rows, cols, v0, u0 = (int(v) for v in window.numpy())
        if not (rows >= 1 and cols >= 1 and 0 <= v0 and v0 + rows <= shape[0] and 0 <= u0 and u0 + cols <= shape[1]):
            raise ShapeError(f"{name}: expected rows, cols >= 1 and v0, u0 >= 0 inside a {shape[0]} x {shape[1]} grid, "
                             f"got rows {rows}, cols {cols}, v0 {v0}, u0 {u0}")
        if fits is not None and not (rows <= fits[1][0] and cols <= fits[1][1]):
            raise ShapeError(f"{name}: {rows} rows and {cols} columns do not fit {fits[0]} {fits[1][:2]}")
    return window
