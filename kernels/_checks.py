"""Argument checks shared by the wrappers: they run in Python, before any launch."""

from collections.abc import Sequence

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
