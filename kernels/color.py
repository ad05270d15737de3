"""Colour normalisation and L0 gradient minimisation (Xu, Lu, Xu, Jia: "Image Smoothing via L0
Gradient Minimization", SIGGRAPH Asia 2011).

Solve route: each L0 iteration solves (1 + beta D^T D) S = rhs with circular differences, which the
Fourier basis diagonalises. On CUDA it runs as matrix products in the real Fourier basis of each axis
(Warp kernels: graph-capturable, no FFT plan per image size); Warp's tile FFT works on tiles that fit
one block's shared memory, too small for the colour windows. On the CPU it runs through scipy.fft
(pocketfft), on the same memory without a copy: faster there than the products.
"""

import math
from collections import OrderedDict
from functools import lru_cache
from enum import IntEnum

import numpy as np
import scipy.fft
import warp as wp

from ._checks import check_array, output_array, window_array
from ._launch import row_span, run_span, span_dim, span_first
from .errors import KernelError

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated


class ColorNormalization(IntEnum):
    """How ``normalize_color`` maps 8-bit RGB to floats."""

    UNIT = 0
    """c / 255: no lighting correction."""
    CHROMATICITY = 1
    """c / (R + G + B): removes the brightness of the light, keeping the hue of the surface."""
    GREY_WORLD = 2
    """c / (2 mean_c) per channel, clamped to 1: removes the light's level and colour cast from the
    whole image (each channel's mean becomes 0.5) while keeping brightness differences between
    surfaces, so a light box on a grey floor stays distinct."""


@wp.kernel
def _channel_sums_kernel(color: wp.array3d[wp.uint8], span: int, sums_out: wp.array[wp.int32]):
    i, s = wp.tid()
    first = span_first(s, span)
    stop = wp.min(first + span, color.shape[1])
    r = int(0)
    g = int(0)
    b = int(0)
    j = first - 1
    while j + 1 < stop:
        j += 1
        r += int(color[i, j, 0])
        g += int(color[i, j, 1])
        b += int(color[i, j, 2])
    # integer sums: exact and the same in any order of the atomics (255 * 1024 * 768 < 2^31)
    wp.atomic_add(sums_out, 0, r)
    wp.atomic_add(sums_out, 1, g)
    wp.atomic_add(sums_out, 2, b)


@wp.kernel
def _means_kernel(sums: wp.array[wp.int32], pixel_count: float, means_out: wp.array[float]):
    c = wp.tid()
    means_out[c] = float(sums[c]) / pixel_count


def channel_means(color: wp.array, *, out: wp.array | None = None, scratch: wp.array | None = None) -> wp.array:
    """Mean of each channel of an 8-bit RGB image: the grey-world light estimate.

    Args:
        color: RGB, shape (H, W, 3), uint8.
        out: Buffer, shape (3,), float32.
        scratch: Integer channel sums, shape (3,), int32.

    Returns:
        Channel means in [0, 255], shape (3,), float32, on ``color.device``. Allocates only where no
        buffer is given.
    """
    check_array("color", color, shape=("H", "W", 3), dtype=wp.uint8)
    out = output_array("out", out, (3,), wp.float32, color.device)
    scratch = output_array("scratch", scratch, (3,), wp.int32, color.device)
    scratch.zero_()
    # a run of pixels per CUDA thread: a thread per pixel queued 300 000 atomics on the same 3 sums
    span = run_span(color.device, color.shape[1])
    wp.launch(_channel_sums_kernel, dim=span_dim(color.shape[0], color.shape[1], span), inputs=[color, span],
              outputs=[scratch], device=color.device)
    wp.launch(_means_kernel, dim=3, inputs=[scratch, float(max(color.shape[0] * color.shape[1], 1))],
              outputs=[out], device=color.device)
    return out


@wp.func
def _normalized(color: wp.array3d[wp.uint8], i: int, j: int, mode: int, grey_scale: wp.vec3) -> wp.vec3:
    rgb = wp.vec3(float(color[i, j, 0]), float(color[i, j, 1]), float(color[i, j, 2]))
    if mode == 2:
        return wp.min(wp.cw_mul(rgb, grey_scale), wp.vec3(1.0))
    if mode == 1:
        total = rgb[0] + rgb[1] + rgb[2]
        if total < 1.0:  # black: no hue to recover
            return wp.vec3(1.0 / 3.0)
        return rgb / total
    return rgb / 255.0


@wp.kernel
def _normalize_color_kernel(color: wp.array3d[wp.uint8], mode: int, means: wp.array[float], factor: int,
                            window: wp.array[wp.int32], span: int, color_out: wp.array3d[float]):
    # the window (rows, cols, v0, u0) of the reduced grid comes from the device, so a graph of this
    # launch reduces any window of the image into the top-left of the same buffer
    i, s = wp.tid()
    if i >= window[0]:
        return
    v = (window[2] + i) * factor
    u0 = window[3]
    # grey world: each channel scaled so its image mean becomes 0.5 (a mean below 1 counts as 1)
    grey_scale = wp.vec3(0.5 / wp.max(means[0], 1.0), 0.5 / wp.max(means[1], 1.0), 0.5 / wp.max(means[2], 1.0))
    weight = 1.0 / float(factor * factor)
    first = span_first(s, span)
    stop = wp.min(first + span, window[1])
    j = first - 1
    while j + 1 < stop:
        j += 1
        u = (u0 + j) * factor
        acc = wp.vec3(0.0)
        for di in range(factor):
            for dj in range(factor):
                acc += _normalized(color, v + di, u + dj, mode, grey_scale)
        acc = acc * weight
        color_out[i, j, 0] = acc[0]
        color_out[i, j, 1] = acc[1]
        color_out[i, j, 2] = acc[2]


def normalize_color(color: wp.array, *, mode: ColorNormalization = ColorNormalization.CHROMATICITY,
                    factor: int = 1, means: wp.array | None = None, out: wp.array | None = None,
                    window: wp.array | None = None) -> wp.array:
    """Normalise an 8-bit RGB image against lighting, optionally reduced by a box filter.

    Args:
        color: RGB, shape (H, W, 3), uint8; may be a window (a slice) of a larger image.
        mode: ``ColorNormalization``.
        factor: Each output pixel is the mean of a ``factor`` x ``factor`` block of normalised pixels
            (the last rows/columns that do not fill a block are dropped).
        means: Channel means of the whole image, shape (3,), float32 (``channel_means``), for
            ``GREY_WORLD``; None computes them from ``color``, which is right only when ``color`` is
            the whole image.
        out: Buffer, shape (H // factor, W // factor, 3), float32; with ``window`` (then required), any
            shape (R, C, 3) that holds the window.
        window: (rows, cols, v0, u0) of the reduced grid (H // factor, W // factor) [px], shape (4,),
            int32, on the device: only its pixels are reduced, into the top-left rows x cols of ``out``
            (the rest of ``out`` stays). Read at launch, so a captured graph reduces whatever window the
            array holds when it replays (checked on the CPU only). None: the whole grid.

    Returns:
        Normalised colour in [0, 1], shape of ``out``, float32, on ``color.device``. Allocates only where
        no buffer is given.
    """
    check_array("color", color, shape=("H", "W", 3), dtype=wp.uint8)
    if factor < 1:
        raise KernelError(f"factor: expected >= 1, got {factor}")
    grid = (color.shape[0] // factor, color.shape[1] // factor)
    if window is None:
        out = output_array("out", out, (*grid, 3), wp.float32, color.device)
    else:
        check_array("out", out, shape=("R", "C", 3), dtype=wp.float32, device=color.device)
    window = window_array("window", window, grid, color.device, fits=("out", out.shape))
    if means is None:
        means = channel_means(color) if mode == ColorNormalization.GREY_WORLD else wp.zeros(3, dtype=wp.float32,
                                                                                           device=color.device)
    check_array("means", means, shape=(3,), dtype=wp.float32, device=color.device)
    span = row_span(color.device, out.shape[1])
    wp.launch(_normalize_color_kernel, dim=span_dim(out.shape[0], out.shape[1], span),
              inputs=[color, int(mode), means, int(factor), window, span], outputs=[out], device=color.device)
    return out


@wp.func
def _kept(s: wp.array2d[wp.vec3], i: int, j: int, i_next: int, j_next: int, threshold: float) -> bool:
    """Whether the gradient of S at (i, j) survives: its energy, summed over channels, reaches the threshold."""
    p = s[i, j]
    dh = s[i, j_next] - p
    dv = s[i_next, j] - p
    return wp.dot(dh, dh) + wp.dot(dv, dv) >= threshold


# The L0 kernels below smooth the top-left size[0] x size[1] pixels of arrays that may be larger (the
# largest colour window of a frame size), so one CUDA graph of them smooths a window of any size: the
# size is read from a device array at each replay, and the threads past it return.


@wp.kernel
def _l0_rhs_kernel(s: wp.array2d[wp.vec3], image: wp.array2d[wp.vec3], size: wp.array[wp.int32], threshold: float,
                   beta: float, span: int, rhs_out: wp.array2d[wp.vec3]):
    # I + beta D^T (h, v), with (h, v) the thresholded circular forward differences of S, in one pass:
    # h of the left neighbour is carried along the span, v of the upper one recomputed, none stored.
    # Since F is linear, F(I + beta D^T (h, v)) is the numerator of the solve in one transform.
    i, t = wp.tid()
    rows = size[0]
    cols = size[1]
    first = span_first(t, span)
    if i >= rows or first >= cols:
        return
    i_prev = wp.where(i > 0, i - 1, rows - 1)
    i_next = wp.where(i + 1 < rows, i + 1, 0)
    stop = wp.min(first + span, cols)
    zero = wp.vec3(0.0)
    j_prev = wp.where(first > 0, first - 1, cols - 1)
    h_left = zero
    if _kept(s, i, j_prev, i_next, first, threshold):
        h_left = s[i, first] - s[i, j_prev]
    j = first - 1
    while j + 1 < stop:
        j += 1
        j_next = wp.where(j + 1 < cols, j + 1, 0)
        p = s[i, j]
        dh = s[i, j_next] - p
        dv = s[i_next, j] - p
        h = zero
        v = zero
        if wp.dot(dh, dh) + wp.dot(dv, dv) >= threshold:
            h = dh
            v = dv
        v_up = zero
        if _kept(s, i_prev, j, i, j_next, threshold):
            v_up = p - s[i_prev, j]
        rhs_out[i, j] = image[i, j] + beta * ((h_left - h) + (v_up - v))
        h_left = h


def _pixels(image: wp.array) -> wp.array:
    """A contiguous (H, W, 3) float32 array seen as (H, W) vec3, the same memory."""
    return wp.array(ptr=image.ptr, dtype=wp.vec3, shape=image.shape[:2], device=image.device, copy=False)


def _channels(pixels: wp.array) -> wp.array:
    """A contiguous (H, W) vec3 array seen as (H, W, 3) float32, the same memory."""
    return wp.array(ptr=pixels.ptr, dtype=float, shape=(*pixels.shape, 3), device=pixels.device, copy=False)


TWO_PI = wp.constant(wp.float64(2.0 * math.pi))
"""2 pi in float64, as NumPy's reference takes it (a float literal in a kernel is float32)."""


@wp.kernel
def _fourier_basis_kernel(size: wp.array[wp.int32], axis: int, q: wp.array2d[float], q_t: wp.array2d[float],
                          eigenvalues: wp.array[float]):
    """The real orthonormal Fourier basis of length n = size[axis] in q's top-left n x n (column k its
    k-th vector, as the tests' NumPy reference has it), its transpose in q_t, and in eigenvalues
    the eigenvalue of the circular forward difference's D^T D on each column, 2 - 2 cos(2 pi f / n) for
    the column's frequency f. Columns: the constant; for f = 1 .. (n - 1) // 2 the pair sqrt(2 / n)
    cos(2 pi f t / n), sqrt(2 / n) sin(2 pi f t / n); for even n the alternating (-1)^t / sqrt(n).
    Computed in float64 (the FFT solve's operator to float32 precision)."""
    t, k = wp.tid()
    n = size[axis]
    if t >= n or k >= n:
        return
    pairs = (n - 1) // 2
    frequency = (k + 1) // 2
    value = wp.float64(1.0) / wp.sqrt(wp.float64(n))
    if k == 0:
        frequency = 0
    elif k <= 2 * pairs:
        angle = TWO_PI * wp.float64(t) * wp.float64(frequency) / wp.float64(n)
        value = wp.sqrt(wp.float64(2.0) / wp.float64(n))
        if k % 2 == 1:
            value *= wp.cos(angle)
        else:
            value *= wp.sin(angle)
    else:  # the last column of an even length
        frequency = n // 2
        if t % 2 == 1:
            value = -value
    q[t, k] = float(value)
    q_t[k, t] = float(value)
    if t == 0:
        turn = TWO_PI * wp.float64(frequency) / wp.float64(n)
        eigenvalues[k] = float(wp.float64(2.0) - wp.float64(2.0) * wp.cos(turn))


# The products below keep four partial sums per output, and each thread computes one channel of one
# column for a block of rows (PRODUCT_ROWS in the pipeline): a colour window's few thousand pixels give
# a GPU only a few warps per SM, so each thread's chain of loads and index arithmetic, not the
# multiply-adds, sets the time, and a row block shares each load of the other operand. On an H200 at
# 120x150 a product took 17-32 us with a vec3 per thread and one sum, 15-18 us with a row per thread.
# Shared-memory tiles through wp.tile_matmul (cuBLASDx) were no faster there (40-110 us for the four
# products of a solve against 43 us, at 16-64 px tiles) and took about a minute to compile per tile
# size. Each output sums its terms in the same order whatever the block, so the block changes no bit
# of the result.

PRODUCT_ROWS = 4
"""Output rows per thread of the pipeline's basis products."""


@lru_cache(maxsize=None)
def _basis_products(rows_per_thread: int) -> tuple[wp.Kernel, wp.Kernel]:
    """The left and right basis products with ``rows_per_thread`` output rows a thread (made once per
    count; ``bench/basis_products.py`` compares counts). Launch them over ``_product_dim``."""
    row_sums = wp.types.vector(length=rows_per_thread, dtype=float)
    row_indices = wp.types.vector(length=rows_per_thread, dtype=int)

    @wp.func
    def block_rows(first: int, rows: int) -> row_indices:
        """The rows first .. first + rows_per_thread - 1, those past the last (rows - 1) read as the last."""
        indices = row_indices()
        for r in range(rows_per_thread):
            indices[r] = wp.min(first + r, rows - 1)
        return indices

    @wp.kernel(module="unique")
    def _left_multiply_kernel(a: wp.array2d[float], x: wp.array3d[float], size: wp.array[wp.int32],
                              out: wp.array3d[float]):
        """out = a @ x over the rows, per channel, in the top-left size[0] x size[1]."""
        block, j, c = wp.tid()
        n = size[0]
        first = block * rows_per_thread
        if first >= n or j >= size[1]:
            return
        rows = block_rows(first, n)
        acc0 = row_sums()
        acc1 = row_sums()
        acc2 = row_sums()
        acc3 = row_sums()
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
    def _right_multiply_kernel(x: wp.array3d[float], b: wp.array2d[float], row_eigenvalues: wp.array[float],
                               column_eigenvalues: wp.array[float], beta: float, constant: wp.array[wp.vec3],
                               size: wp.array[wp.int32], out: wp.array3d[float]):
        """out = (x @ b) / (1 + beta (row_eigenvalues[i] + column_eigenvalues[j])) over the columns, per
        channel, in the top-left size[0] x size[1] (beta 0: the product itself, divided by exactly 1); with
        beta > 0, the constant mode (0, 0) is ``constant[0]``."""
        block, j, c = wp.tid()
        n = size[1]
        first = block * rows_per_thread
        if first >= size[0] or j >= n:
            return
        rows = block_rows(first, size[0])
        acc0 = row_sums()
        acc1 = row_sums()
        acc2 = row_sums()
        acc3 = row_sums()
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

    return _left_multiply_kernel, _right_multiply_kernel


def _product_dim(shape: tuple[int, ...], rows_per_thread: int) -> tuple[int, int, int]:
    """Launch shape of a basis product on (H, W, 3) buffers: a thread per block of ``rows_per_thread`` rows."""
    return (shape[0] + rows_per_thread - 1) // rows_per_thread, shape[1], 3


@wp.kernel
def _row_sums_kernel(image: wp.array2d[wp.vec3], size: wp.array[wp.int32], sums: wp.array[wp.vec3d]):
    i = wp.tid()
    if i >= size[0]:
        return
    acc = wp.vec3d(0.0)
    for j in range(size[1]):
        acc += wp.vec3d(image[i, j])
    sums[i] = acc


@wp.kernel
def _constant_mode_kernel(row_sums: wp.array[wp.vec3d], size: wp.array[wp.int32], constant: wp.array[wp.vec3]):
    acc = wp.vec3d(0.0)
    for i in range(size[0]):
        acc += row_sums[i]
    # the basis' constant vector over both axes is 1 / sqrt(rows cols), taken to float32 as a launch
    # argument took it before the size came from the device
    scale = float(wp.float64(1.0) / wp.sqrt(wp.float64(size[0] * size[1])))
    constant[0] = wp.vec3(acc * wp.float64(scale))


class _FourierBasisSolve:
    """The L0 solve S = (1 + beta D^T D)^-1 rhs (circular D over both axes) as four matrix products in
    the real Fourier basis of each axis, Q_H [(Q_H^T rhs Q_W) / (1 + beta (l_H (+) l_W))] Q_W^T: the
    FFT solve's operator, in Warp kernels only, so it captures into a CUDA graph and needs no FFT plan
    per image size (cuFFT took 0.1-0.3 s the first time it met a colour window size on an H200, and a
    walk meets a new size every few frames). About 2 (H + W) multiply-adds per pixel and channel, which
    a GPU does in microseconds at the colour windows' sizes (100-200 px a side). The bases are made on
    the device for the smoothing's size (``_fourier_basis_kernel``), so any size up to the buffers'
    replays in one graph.

    The constant mode is the image's own (the circular divergence beta D^T (h, v) sums to zero): taken
    from the products, its float32 sums of terms up to beta |h| (10^4) that cancel left the smoothed
    image about 1e-4 off in every pixel, since no eigenvalue damps that mode; it is summed once per
    smoothing, in float64, in a fixed order (each row, then the rows: the same bytes every run)."""

    def __init__(self, like: wp.array, size: wp.array, rows_per_thread: int = PRODUCT_ROWS):
        rows, cols = like.shape[0], like.shape[1]
        device = like.device
        self._products = _basis_products(rows_per_thread)
        self._rows_per_thread = rows_per_thread
        self.q_rows, self.q_rows_t = (wp.zeros((rows, rows), dtype=float, device=device) for _ in range(2))
        self.q_cols, self.q_cols_t = (wp.zeros((cols, cols), dtype=float, device=device) for _ in range(2))
        self.row_eigenvalues = wp.zeros(rows, dtype=float, device=device)
        self.column_eigenvalues = wp.zeros(cols, dtype=float, device=device)
        self._work = (wp.empty((rows, cols, 3), dtype=float, device=device),
                      wp.empty((rows, cols, 3), dtype=float, device=device))
        self._row_sums = wp.empty(rows, dtype=wp.vec3d, device=device)
        self._constant = wp.empty(1, dtype=wp.vec3, device=device)
        self.size = size
        self.device = device

    def begin(self, image: wp.array) -> None:
        """Queue the bases of this smoothing's size and the constant mode of ``image`` ((H, W) vec3),
        which every solve of the smoothing keeps."""
        size, device = self.size, self.device
        for axis, (q, q_t, eigenvalues) in enumerate([(self.q_rows, self.q_rows_t, self.row_eigenvalues),
                                                       (self.q_cols, self.q_cols_t, self.column_eigenvalues)]):
            wp.launch(_fourier_basis_kernel, dim=q.shape, inputs=[size, axis], outputs=[q, q_t, eigenvalues],
                      device=device)
        wp.launch(_row_sums_kernel, dim=image.shape[0], inputs=[image, size], outputs=[self._row_sums], device=device)
        wp.launch(_constant_mode_kernel, dim=1, inputs=[self._row_sums, size], outputs=[self._constant], device=device)

    def solve(self, rhs: wp.array, out: wp.array, beta: float, schedule: tuple[float, float, float]) -> None:
        """Queue out = (1 + beta D^T D)^-1 rhs; ``rhs``, ``out``: (H, W) vec3 views."""
        a, b = self._work
        shape, device, size = _product_dim(a.shape, self._rows_per_thread), self.device, self.size
        left, right = self._products
        rhs, out = _channels(rhs), _channels(out)
        eigenvalues = [self.row_eigenvalues, self.column_eigenvalues]
        wp.launch(left, dim=shape, inputs=[self.q_rows_t, rhs, size], outputs=[a], device=device)
        wp.launch(right, dim=shape, inputs=[a, self.q_cols, *eigenvalues, beta, self._constant, size], outputs=[b],
                  device=device)
        wp.launch(left, dim=shape, inputs=[self.q_rows, b, size], outputs=[a], device=device)
        wp.launch(right, dim=shape, inputs=[a, self.q_cols_t, *eigenvalues, 0.0, self._constant, size], outputs=[out],
                  device=device)


_FFT_SIZES_KEPT = 16
"""Image sizes whose spectral filters ``_FFTSolve`` keeps (the similarity stage's colour windows)."""


def _direct_pocketfft():
    """scipy.fft's own pocketfft binding (private: scipy.fft.rfft2 and irfft2 end in its ``r2c`` and
    ``c2r``), if this scipy has it with the calls ``_rfft2`` and ``_irfft2`` make and they give the
    public functions' bytes on a small image; None otherwise, and the public functions serve."""
    try:
        from scipy.fft._pocketfft import pypocketfft

        image = np.random.default_rng(0).random((6, 10, 3)).astype(np.float32)
        spectrum = pypocketfft.r2c(image, (0, 1), True, 0, None, 1)
        back = pypocketfft.c2r(spectrum, (0, 1), 10, False, 2, None, 1)
        same = (np.array_equal(spectrum, scipy.fft.rfft2(image, axes=(0, 1)))
                and np.array_equal(back, scipy.fft.irfft2(spectrum, s=(6, 10), axes=(0, 1))))
        return pypocketfft if same else None
    except Exception:  # any failure of a private API means: use the public one
        return None


_POCKETFFT = _direct_pocketfft()


def _rfft2(image: np.ndarray) -> np.ndarray:
    """``scipy.fft.rfft2(image, axes=(0, 1))`` of a float32 (H, W, C) array: where it can, the pocketfft
    call it makes, without the argument checks and backend dispatch around it (about 15 us a call, 0.3
    ms of the 22 calls of a 424x240 frame's smoothing on the 2-core VM). Complex64, (H, W // 2 + 1, C)."""
    if _POCKETFFT is None:
        return scipy.fft.rfft2(image, axes=(0, 1))
    return _POCKETFFT.r2c(image, (0, 1), True, 0, None, 1)  # forward, no scaling, one thread


def _irfft2(spectrum: np.ndarray, cols: int) -> np.ndarray:
    """``scipy.fft.irfft2(spectrum, s=(H, cols), axes=(0, 1))`` of a complex64 (H, cols // 2 + 1, C)
    spectrum, as ``_rfft2`` calls it. Float32, shape (H, cols, C)."""
    if _POCKETFFT is None:
        return scipy.fft.irfft2(spectrum, s=(spectrum.shape[0], cols), axes=(0, 1))
    return _POCKETFFT.c2r(spectrum, (0, 1), cols, False, 2, None, 1)  # inverse, scaled by 1 / (H cols)


class _FFTSolve:
    """The L0 solve through scipy.fft on the CPU, S = F^-1[F(rhs) / (1 + beta |F(D)|^2)], on the
    top-left ``size`` of the buffers, with the spectral filters made once per size and beta of a
    schedule."""

    def __init__(self, like: wp.array, size: wp.array):
        self.channels = like.shape[2]
        self.size = size
        self._schedule: tuple[float, float, float] | None = None
        self._filters: OrderedDict[tuple[int, int], tuple[np.ndarray, dict[float, np.ndarray]]] = OrderedDict()
        self._active: tuple[int, int] = (like.shape[0], like.shape[1])
        self._views_key: tuple | None = None
        self._views: tuple[np.ndarray, np.ndarray] | None = None

    def begin(self, image: wp.array) -> None:
        """Take this smoothing's size (a CPU array: read at once)."""
        rows, cols = (int(v) for v in self.size.numpy())
        if not (1 <= rows <= image.shape[0] and 1 <= cols <= image.shape[1]):
            raise KernelError(f"buffers.size: expected 1..{image.shape[0]} rows and 1..{image.shape[1]} columns, "
                              f"got {rows} x {cols}")
        self._active = (rows, cols)

    def filter(self, beta: float, schedule: tuple[float, float, float]) -> np.ndarray:
        """1 / (1 + beta |F(D)|^2) for the active size as a complex64 array of the spectrum's full shape:
        multiplying a spectrum by an array of its own shape and type is several times faster than
        broadcasting a real one over the channels (NumPy casts it element by element). Those of one beta
        schedule (lam, kappa, beta_max) are kept for the recent sizes; another schedule replaces them."""
        if schedule != self._schedule:
            self._schedule = schedule
            self._filters.clear()
        if self._active not in self._filters:
            rows, cols = self._active
            ky = 2.0 * np.pi * np.fft.fftfreq(rows)[:, None]
            kx = 2.0 * np.pi * np.fft.rfftfreq(cols)[None, :]
            # |F(forward difference)|^2 along each axis: 2 - 2 cos(omega)
            self._filters[self._active] = ((2.0 - 2.0 * np.cos(kx)) + (2.0 - 2.0 * np.cos(ky)), {})
            if len(self._filters) > _FFT_SIZES_KEPT:
                self._filters.popitem(last=False)
        self._filters.move_to_end(self._active)
        grad_energy, filters = self._filters[self._active]
        if beta not in filters:
            values = np.repeat((1.0 / (1.0 + beta * grad_energy))[..., None], self.channels, axis=2)
            filters[beta] = values.astype(np.complex64)
        return filters[beta]

    def solve(self, rhs: wp.array, out: wp.array, beta: float, schedule: tuple[float, float, float]) -> None:
        """out = (1 + beta D^T D)^-1 rhs, at once; ``rhs``, ``out``: (H, W) vec3 views of CPU memory."""
        rows, cols = self._active
        rhs_host, out_host = self._host_views(rhs, out)
        spectrum = _rfft2(rhs_host[:rows, :cols])
        spectrum *= self.filter(beta, schedule)
        np.copyto(out_host[:rows, :cols], _irfft2(spectrum, cols))

    def _host_views(self, rhs: wp.array, out: wp.array) -> tuple[np.ndarray, np.ndarray]:
        """NumPy views of ``rhs`` and ``out``, (H, W, 3) float32, made once for the arrays of a smoothing
        (every solve of one takes the same two): ``wp.array.numpy`` costs microseconds a call."""
        key = (rhs.ptr, rhs.shape, out.ptr, out.shape)
        if key != self._views_key:
            self._views_key, self._views = key, (rhs.numpy(), out.numpy())
        return self._views


class L0Buffers:
    """Work buffers and the solve's set-up of ``l0_smooth`` for images up to one shape, reused across
    frames and sizes.

    The solve runs in the real Fourier basis of each axis (``_fourier_basis_kernel``; Warp kernels, on
    any device) or through scipy.fft (CPU only; its spectral filters take about 4 bytes per pixel and
    channel for each beta of a schedule: 11 with kappa 4, kept for the recent sizes).

    Args:
        like: An array of the largest image shape (H, W, C), float32, on the target device.
        transform: "basis", "fft", or None: "basis" on CUDA, "fft" on the CPU (pocketfft, one thread:
            faster there than the basis' matrix products, and torch's CPU FFT with its thread pool ran
            several times slower on a loaded 2-core machine). With "basis" the smoothing is Warp
            launches only (59 with kappa 4) on the device's size, so a caller can capture it as one CUDA
            graph that smooths images of any size up to ``like``'s.
        size: The array ``size`` is to be (e.g. the first two entries of a window (rows, cols, v0, u0)
            that other launches of a graph read too); None: a new one.

    Attributes:
        size: The image size (rows, cols) that ``l0_smooth`` smooths, the top-left part of its arrays,
            shape (2,), int32, on the device: ``like``'s shape when made here, else what the caller's
            array holds, until set (e.g. ``wp.copy`` from a pinned host array before each smoothing,
            which a graph of it then reads). 1 <= rows <= H and 1 <= cols <= W: checked on the CPU; on
            CUDA it is on the device, and a size out of that range reads out of bounds.
    """

    def __init__(self, like: wp.array, *, transform: str | None = None, size: wp.array | None = None):
        transform = transform or ("basis" if like.device.is_cuda else "fft")
        if transform not in ("basis", "fft") or (transform == "fft" and like.device.is_cuda):
            raise KernelError(f"transform: expected 'basis', or 'fft' on the CPU, got {transform!r} on {like.device}")
        self.shape = like.shape
        self.device = like.device
        self.transform = transform
        if size is None:
            size = wp.array(np.asarray(like.shape[:2], np.int32), dtype=wp.int32, device=like.device)
        self.size = check_array("size", size, shape=(2,), dtype=wp.int32, device=like.device)
        self.rhs = wp.empty(like.shape, dtype=wp.float32, device=like.device)
        self.solver = (_FourierBasisSolve if transform == "basis" else _FFTSolve)(like, self.size)


def l0_smooth(
    image: wp.array,
    *,
    lam: float = 2.0e-2,
    kappa: float = 2.0,
    beta_max: float = 1.0e5,
    out: wp.array | None = None,
    buffers: L0Buffers | None = None,
) -> wp.array:
    """L0 gradient minimisation: flattens texture and noise into piecewise-constant regions.

    Minimises sum (S - I)^2 + lam * #{pixels with a non-zero gradient of S} by half-quadratic
    splitting: beta starts at 2 lam and grows by kappa up to beta_max; at each beta the gradient
    (h, v) of S is zeroed where h^2 + v^2 (summed over channels) < lam / beta, then S is solved in
    closed form, S = F^-1[(F(I) + beta F(D^T (h, v))) / (1 + beta |F(D)|^2)], with D the circular
    forward difference.

    Args:
        image: Contiguous colour image, shape (H, W, 3), float32, values about [0, 1] (``normalize_color``'s
            output); with ``buffers``, its top-left ``buffers.size`` is the image smoothed.
        lam: Smoothing weight lambda; larger gives fewer, larger regions.
        kappa: Growth factor of beta (> 1).
        beta_max: Last beta.
        out: Contiguous buffer, shape (H, W, 3), float32; may not alias ``image``. Its top-left
            ``buffers.size`` receives the result; the rest holds a copy of ``image``.
        buffers: ``L0Buffers`` of this shape; allocated per call when None (the whole image smoothed).

    Returns:
        Smoothed image, shape (H, W, 3), float32, on ``image.device``. Allocates the result when ``out``
        is None, the work buffers when ``buffers`` is None, and the spectra on every call.
    """
    check_array("image", image, shape=("H", "W", 3), dtype=wp.float32)
    if lam <= 0.0 or kappa <= 1.0 or beta_max <= 2.0 * lam:
        raise KernelError(f"expected lam > 0, kappa > 1, beta_max > 2 lam, got {lam}, {kappa}, {beta_max}")
    device = image.device
    out = output_array("out", out, image.shape, wp.float32, device)
    if out.ptr == image.ptr:
        raise KernelError("out: must not alias image")
    if not (out.is_contiguous and image.is_contiguous):
        raise KernelError("image, out: must be contiguous (the kernels read them as pixels of 3 floats)")
    if buffers is None:
        buffers = L0Buffers(image)
    if buffers.shape != image.shape or buffers.device != device:
        raise KernelError(f"buffers: expected shape {image.shape} on {device}, got {buffers.shape} on {buffers.device}")
    wp.copy(out, image)
    pixels, rhs, image_pixels = _pixels(out), _pixels(buffers.rhs), _pixels(image)
    span = row_span(device, image.shape[1])
    dim = span_dim(image.shape[0], image.shape[1], span)
    buffers.solver.begin(image_pixels)
    beta = 2.0 * lam
    while beta < beta_max:
        wp.launch(_l0_rhs_kernel, dim=dim, inputs=[pixels, image_pixels, buffers.size, lam / beta, beta, span],
                  outputs=[rhs], device=device)
        buffers.solver.solve(rhs, pixels, beta, (lam, kappa, beta_max))
        beta *= kappa
    return out
