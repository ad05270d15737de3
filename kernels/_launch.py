"""Launch geometry shared by the kernels: how many pixels of a row one thread takes, and where its
span starts.

A span's loop is written ``j = first - 1; while j + 1 < stop: j += 1`` rather than ``for j in
range(first, stop)``: Warp compiles ``range`` to an iterator that checks the sign of its step on
every iteration and keeps Python's wrap of negative indices in every array access, which makes a
simple pass about 2x slower on the CPU. The ``while`` counter from a first column that is never
negative (``span_first``) compiles to a plain counted loop.
"""

import warp as wp


def row_span(device: wp.Device, width: int) -> int:
    """Pixels of a row per thread [px]: the whole row on the CPU, one on CUDA.

    Warp's CPU backend runs the threads of a launch one after another on one core, and starting a
    2-D thread (index arithmetic, argument loads) costs as much as a simple pixel; looping over a
    row inside one thread also keeps running sums and runs of equal labels in registers. On CUDA a
    thread per pixel keeps the GPU full.
    """
    return max(1, width) if device.is_cpu else 1


RUN_SPAN_CUDA_PX = 32
"""Pixels per CUDA thread of the kernels that sum into a few shared slots (``run_span``) [px]."""


def run_span(device: wp.Device, width: int) -> int:
    """Pixels of a row per thread [px] for kernels that add each pixel into one of a few shared slots
    (per label, per plane): the whole row on the CPU, ``RUN_SPAN_CUDA_PX`` on CUDA.

    Such a kernel keeps a run of pixels with the same slot in registers and adds it once where the slot
    changes. A thread per pixel on CUDA would queue every pixel's atomics on the same few addresses:
    measured on an H100 at 640x480, that contention made ``label_stats`` 0.18 ms a call and the plane
    fit's moments 0.36 ms.
    """
    return max(1, width) if device.is_cpu else max(1, min(width, RUN_SPAN_CUDA_PX))


@wp.func
def span_first(s: int, span: int) -> int:
    """First column of span s (``s * span``), never negative, so the compiler drops the wrap of
    negative indices from the span loop's array accesses."""
    return wp.max(s * span, 0)


def span_dim(height: int, width: int, span: int) -> tuple[int, int]:
    """Launch dimensions (rows, spans per row) for ``span`` pixels per thread."""
    return height, (width + span - 1) // span
