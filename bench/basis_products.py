"""L0's Fourier-basis solve on CUDA: how many output rows a thread of the basis products should take.

The pipeline's products (``kernels/color.py``, ``PRODUCT_ROWS`` rows per thread) against the same
products with 1, 2, 4 and 8 rows per thread, made here from one template, at the colour windows' sizes
in the frame's buffers (144x144 of 160x213 at 640x480, 120x128 of 120x212 at 424x240, ...): the time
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


def _products(rows_per_thread: int):
    """The left and right basis products of ``kernels/color.py`` with ``rows_per_thread`` rows a thread."""
    sums = wp.types.vector(length=rows_per_thread, dtype=float)
    indices = wp.types.vector(length=rows_per_thread, dtype=int)

    @wp.kernel(module="unique")
    def left(a: wp.array2d[float], x: wp.array3d[float], size: wp.array[wp.int32], out: wp.array3d[float]):
        block, j, c = wp.tid()
        n = size[0]
        first = block * rows_per_thread
        if first >= n or j >= size[1]:
            return
        rows = indices()
        for r in range(rows_per_thread):
            rows[r] = wp.min(first + r, n - 1)
        acc0 = sums()
        acc1 = sums()
        acc2 = sums()
        acc3 = sums()
        k = int(0)
        while k + 3 < n:
            x0 = x[k, j, c]
            x1 = x[k + 1, j, c]
            x2 = x[k + 2, j, c]
            x3 = x[k + 3, j, c]
            for r in range(rows_per_thread):
                acc0[r] += a[rows[r], k] * x0
                acc1[r] += a[rows[r], k + 1] * x1
                acc2[r] += a[rows[r], k + 2] * x2
                acc3[r] += a[rows[r], k + 3] * x3
            k += 4
        while k < n:
            x0 = x[k, j, c]
            for r in range(rows_per_thread):
                acc0[r] += a[rows[r], k] * x0
            k += 1
        for r in range(rows_per_thread):
            if first + r < n:
                out[first + r, j, c] = (acc0[r] + acc1[r]) + (acc2[r] + acc3[r])

    @wp.kernel(module="unique")
    def right(x: wp.array3d[float], b: wp.array2d[float], row_eigenvalues: wp.array[float],
              column_eigenvalues: wp.array[float], beta: float, constant: wp.array[wp.vec3],
              size: wp.array[wp.int32], out: wp.array3d[float]):
        block, j, c = wp.tid()
        n = size[1]
        first = block * rows_per_thread
        if first >= size[0] or j >= n:
            return
        rows = indices()
        for r in range(rows_per_thread):
            rows[r] = wp.min(first + r, size[0] - 1)
        acc0 = sums()
        acc1 = sums()
        acc2 = sums()
        acc3 = sums()
        k = int(0)
        while k + 3 < n:
            b0 = b[k, j]
            b1 = b[k + 1, j]
            b2 = b[k + 2, j]
            b3 = b[k + 3, j]
            for r in range(rows_per_thread):
                acc0[r] += x[rows[r], k, c] * b0
                acc1[r] += x[rows[r], k + 1, c] * b1
                acc2[r] += x[rows[r], k + 2, c] * b2
                acc3[r] += x[rows[r], k + 3, c] * b3
            k += 4
        while k < n:
            b0 = b[k, j]
            for r in range(rows_per_thread):
                acc0[r] += x[rows[r], k, c] * b0
            k += 1
        for r in range(rows_per_thread):
            i = first + r
            if i < size[0]:
                if beta > 0.0 and i == 0 and j == 0:
                    out[i, j, c] = constant[0][c]
                else:
                    out[i, j, c] = ((acc0[r] + acc1[r]) + (acc2[r] + acc3[r])) / (
                        1.0 + beta * (row_eigenvalues[i] + column_eigenvalues[j]))

    return left, right


def _solve_with(solver, products, rows_per_thread: int, rhs: wp.array, out: wp.array, beta: float) -> None:
    """One solve as ``_FourierBasisSolve.solve`` queues it, with the given products."""
    left, right = products
    a, b = solver._work
    dim = ((a.shape[0] + rows_per_thread - 1) // rows_per_thread, a.shape[1], 3)
    eigenvalues = [solver.row_eigenvalues, solver.column_eigenvalues]
    device, size = solver.device, solver.size
    wp.launch(left, dim=dim, inputs=[solver.q_rows_t, rhs, size], outputs=[a], device=device)
    wp.launch(right, dim=dim, inputs=[a, solver.q_cols, *eigenvalues, beta, solver._constant, size], outputs=[b],
              device=device)
    wp.launch(left, dim=dim, inputs=[solver.q_rows, b, size], outputs=[a], device=device)
    wp.launch(right, dim=dim, inputs=[a, solver.q_cols_t, *eigenvalues, 0.0, solver._constant, size], outputs=[out],
              device=device)


def _us_per_solve(device: wp.Device, solve, replays: int) -> float:
    """A solve's time in a graph of ``SOLVES_PER_GRAPH`` [us]; on the CPU, one direct solve."""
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
    products = {r: _products(r) for r in blocks}
    rng = np.random.default_rng(0)
    beta = 0.5
    print(f"{device} ({device.name}): us per solve in a graph of {SOLVES_PER_GRAPH}; the pipeline's block is "
          f"{PRODUCT_ROWS} rows")
    for buffer_shape, window in CASES:
        size = wp.array(np.asarray(window, np.int32), dtype=wp.int32, device=device)
        image = wp.array(rng.random((*buffer_shape, 3)).astype(np.float32), device=device)
        rhs = wp.array(rng.standard_normal((*buffer_shape, 3)).astype(np.float32), device=device)
        solver = _FourierBasisSolve(image, size)
        solver.begin(_pixels(image))
        pipeline_out = wp.zeros_like(rhs)

        def pipeline_solve():
            solver.solve(_pixels(rhs), _pixels(pipeline_out), beta, (0.02, 4.0, 1e5))

        cells = [f"pipeline {_us_per_solve(device, pipeline_solve, args.replays):6.1f}"]
        want = pipeline_out.numpy()[:window[0], :window[1]]
        for r in blocks:
            out = wp.zeros_like(rhs)
            us = _us_per_solve(device, lambda r=r, out=out: _solve_with(solver, products[r], r, rhs, out, beta),
                               args.replays)
            same = np.array_equal(out.numpy()[:window[0], :window[1]].view(np.uint32), want.view(np.uint32))
            cells.append(f"{r} rows {us:6.1f}{'' if same else ' (other bytes)'}")
        print(f"{window[0]}x{window[1]} of {buffer_shape[0]}x{buffer_shape[1]}: " + ", ".join(cells), flush=True)


if __name__ == "__main__":
    main()
