"""Gathering many small arrays into one buffer in a single launch (the frame's read-back pack)."""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import warp as wp

from ._checks import check_array
from .errors import DeviceError, KernelError

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

WORD_BYTES = 4
"""Unit of the copy [bytes]: every dtype the stages read back (int32, float32 and their vectors) is a
whole number of 4-byte words."""


@wp.kernel
def _gather_words_kernel(addresses: wp.array[wp.uint64], source_starts: wp.array[wp.int32],
                         destination_starts: wp.array[wp.int32], out: wp.array[wp.int32]):
    """Word ``w`` of the sources laid end to end goes to its source's place in ``out``."""
    w = wp.tid()
    # the source holding word w: the last k with source_starts[k] <= w (the starts are increasing)
    lo = int(0)
    hi = addresses.shape[0] - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if source_starts[mid] <= w:
            lo = mid
        else:
            hi = mid - 1
    start = source_starts[lo]
    source = wp.array(ptr=addresses[lo], shape=(source_starts[lo + 1] - start,), dtype=wp.int32)
    out[destination_starts[lo] + w - start] = source[w - start]


def gatherable(a: wp.array) -> bool:
    """Whether ``gather_words`` can copy ``a``: non-empty, contiguous, a whole number of 4-byte words from a
    word-aligned address (a byte array's view may start anywhere, and a misaligned 4-byte load faults
    on CUDA)."""
    size = a.size * wp.types.type_size_in_bytes(a.dtype)
    return bool(size) and a.is_contiguous and size % WORD_BYTES == 0 and a.ptr % WORD_BYTES == 0


@dataclass(frozen=True)
class GatherPlan:
    """Where each of a list of arrays lies in a gather's output, on their device (``gather_plan``)."""

    addresses: wp.array
    """Each source's base address, shape (N,), uint64."""
    source_starts: wp.array
    """The first word of each source among all sources laid end to end, and their total, shape (N + 1,), int32."""
    destination_starts: wp.array
    """The output word each source starts at, shape (N,), int32."""
    words: int
    """Words copied in all [4 bytes]."""
    extent: int
    """Words the output must hold: the end of the farthest destination."""
    sources: tuple[wp.array, ...]
    """The arrays, held so that their memory outlives the addresses (a freed one would be read anyway)."""


def gather_plan(arrays: Sequence[wp.array], destination_bytes: Sequence[int]) -> GatherPlan:
    """Plan the copy of ``arrays`` to the byte offsets ``destination_bytes`` of one output buffer.

    Args:
        arrays: Arrays on one device that are each ``gatherable``.
        destination_bytes: Where each array starts in the output [bytes], multiples of 4; the
            destinations must not overlap.

    Returns:
        The plan for ``gather_words``, on the arrays' device.
    """
    if not arrays or len(arrays) != len(destination_bytes):
        raise KernelError(f"expected one destination per array and at least one array, got {len(arrays)} arrays "
                          f"and {len(destination_bytes)} destinations")
    device = arrays[0].device
    sizes = []
    for k, a in enumerate(arrays):
        size = a.size * wp.types.type_size_in_bytes(a.dtype)
        if a.device != device:
            raise DeviceError(f"arrays[{k}]: expected device {device}, got {a.device}")
        if not gatherable(a) or destination_bytes[k] % WORD_BYTES:
            raise KernelError(f"arrays[{k}]: expected a non-empty contiguous array of whole 4-byte words, "
                              f"word-aligned, to a word offset, got shape {a.shape}, {size} bytes, strides "
                              f"{a.strides}, address {a.ptr}, offset {destination_bytes[k]}")
        sizes.append(size // WORD_BYTES)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    if starts[-1] >= 2 ** 31:
        raise KernelError(f"expected fewer than 2^31 words, got {starts[-1]}")
    addresses = np.asarray([a.ptr for a in arrays], np.uint64)
    destinations = (np.asarray(destination_bytes, np.int64) // WORD_BYTES).astype(np.int32)
    return GatherPlan(addresses=wp.array(addresses, dtype=wp.uint64, device=device),
                      source_starts=wp.array(starts.astype(np.int32), dtype=wp.int32, device=device),
                      destination_starts=wp.array(destinations, dtype=wp.int32, device=device),
                      words=int(starts[-1]),
                      extent=max(offset // WORD_BYTES + n for offset, n in zip(destination_bytes, sizes)),
                      sources=tuple(arrays))


def gather_words(plan: GatherPlan, out: wp.array) -> wp.array:
    """Copy the planned arrays into ``out`` in one launch, bit for bit (NaN payloads included): 43 arrays
    of a frame's read-back cost 43 device-to-device copies otherwise, each a few microseconds on the
    device and tens of Python.

    Args:
        plan: From ``gather_plan``.
        out: The output buffer seen as 4-byte words, shape (M,), int32, on the plan's device; M covers
            every destination.

    Returns:
        ``out``.
    """
    check_array("out", out, shape=("M",), dtype=wp.int32, device=plan.addresses.device)
    if out.shape[0] < plan.extent:
        raise KernelError(f"out: expected at least {plan.extent} words for the planned destinations, "
                          f"got {out.shape[0]}")
    wp.launch(_gather_words_kernel, dim=plan.words,
              inputs=[plan.addresses, plan.source_starts, plan.destination_starts], outputs=[out],
              device=out.device)
    return out
