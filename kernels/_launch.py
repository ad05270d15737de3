"""Launch geometry shared by the wrappers: how many pixels of a row one thread takes."""

import warp as wp


def row_span(device: wp.Device, width: int) -> int:
    """Pixels of a row per thread [px]: the whole row on the CPU, one on CUDA.

    Warp's CPU backend runs the threads of a launch one after another on one core, and starting a
    2-D thread (index arithmetic, argument loads) costs as much as a simple pixel; looping over a
    row inside one thread also keeps running sums and runs of equal labels in registers. On CUDA a
    thread per pixel keeps the GPU full.
    """
    return max(1, width) if device.is_cpu else 1


def span_dim(height: int, width: int, span: int) -> tuple[int, int]:
    """Launch dimensions (rows, spans per row) for ``span`` pixels per thread."""
    return height, (width + span - 1) // span
