"""L0's Fourier-basis solve on CUDA: how many output rows a thread of the basis products should take.

The pipeline's solve (``kernels/color.py``, ``PRODUCT_ROWS`` rows per thread) against the same solve
with its products made for 1, 2, 4 and 8 rows per thread (``_basis_products``), at the colour
windows' sizes in the frame's buffers (144x144 of 160x213 at 640x480, 120x128 of 120x212 at 424x240, ...): the time
of one solve (four products) in a CUDA graph of 11 solves, as a frame's smoothing replays them, and
whether each gives the pipeline's bytes (each output sums its terms in the same order whatever the
block, so all should). On the CPU it runs each solve once, for the bytes only. Run on the GPU machine
(bench/gpu_session.sh, part ``products``)."""

import argparse
import time

import numpy as np
import warp as wp

SOLVES_PER_GRAPH = 11
"""Solves in one graph: a frame's L0 smoothing with kappa 4."""

CASES = (((160, 213), (144, 144)), ((120, 212), (120, 128)), ((153, 204), (128, 128)), ((160, 213), (64, 90)))
"""(buffer rows and columns, window rows and columns) [px of the reduced colour image]."""


def _us_per_solve(device: wp.Device, solve, replays: int) -> float:
    """A solve's time in a graph of ``SOLVES_PER_GRAPH`` [us]; on the CPU, one direct solve. A first
    solve before either loads the kernels' modules."""
    solve()
    if device.is_cpu:
        start = time.perf_counter()
        solve()
        return (time.perf_counter() - start) * 1e6
    with wp.ScopedCapture(device=device) as capture:
        for _ in range(SOLVES_PER_GRAPH):
            solve()
    for _ in range(3):
        wp.capture_launch(capture.graph)
    wp.synchronize_device(device)
    start = time.perf_counter()
    for _ in range(replays):
        wp.capture_launch(capture.graph)
    wp.synchronize_device(device)
    return (time.perf_counter() - start) / (replays * SOLVES_PER_GRAPH) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--blocks", default="1,2,4,8", help="rows per thread to compare, comma-separated")
    parser.add_argument("--replays", type=int, default=50)
    args = parser.parse_args()
    wp.config.quiet = True
    wp.init()
    from exocross.kernels.color import PRODUCT_ROWS, _FourierBasisSolve, _pixels

    device = wp.get_device(args.device)
    blocks = [int(v) for v in args.blocks.split(",")]
    rng = np.random.default_rng(0)
    beta, schedule = 0.5, (0.02, 4.0, 1e5)
    print(f"{device} ({device.name}): us per solve in a graph of {SOLVES_PER_GRAPH}; the pipeline's block is "
          f"{PRODUCT_ROWS} rows")
    for buffer_shape, window in CASES:
        size = wp.array(np.asarray(window, np.int32), dtype=wp.int32, device=device)
        image = wp.array(rng.random((*buffer_shape, 3)).astype(np.float32), device=device)
        rhs = wp.array(rng.standard_normal((*buffer_shape, 3)).astype(np.float32), device=device)

        def timed(rows_per_thread: int) -> tuple[float, np.ndarray]:
            """One block's time per solve [us] and its solve of ``rhs`` in the window."""
            solver = _FourierBasisSolve(image, size, rows_per_thread)
            solver.begin(_pixels(image))
            out = wp.zeros_like(rhs)
            us = _us_per_solve(device, lambda: solver.solve(_pixels(rhs), _pixels(out), beta, schedule), args.replays)
            return us, out.numpy()[:window[0], :window[1]]

        pipeline_us, want = timed(PRODUCT_ROWS)
        cells = [f"pipeline {pipeline_us:6.1f}"]
        for r in blocks:
            us, got = timed(r)
            same = np.array_equal(got.view(np.uint32), want.view(np.uint32))
            cells.append(f"{r} rows {us:6.1f}{'' if same else ' (other bytes)'}")
        print(f"{window[0]}x{window[1]} of {buffer_shape[0]}x{buffer_shape[1]}: " + ", ".join(cells), flush=True)


if __name__ == "__main__":
    main()
