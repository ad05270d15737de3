"""Colour normalisation and L0 gradient minimisation (Xu, Lu, Xu, Jia: "Image Smoothing via L0
Gradient Minimization", SIGGRAPH Asia 2011).

FFT route: the L0 solve needs a full-image 2-D FFT per iteration. Warp's tile FFT works on tiles
that fit one block's shared memory, so an image-sized transform would need hand-written
row/column passes and transposes. The per-pixel steps stay Warp kernels and only the transforms
leave Warp, on the same memory without a copy: on CUDA through torch.fft (cuFFT; torch is the
optional ``torch`` extra, and CUDA arrays raise without it), on the CPU through scipy.fft
(pocketfft, one thread: torch's CPU FFT with its thread pool ran several times slower on a loaded
2-core machine, and NumPy's FFT over the two outer axes of an (H, W, 3) array about 5x slower).
"""

import contextlib
from enum import IntEnum

import numpy as np
import scipy.fft
import warp as wp

from ._checks import check_array, output_array
from ._launch import row_span, span_dim, span_first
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
    span = row_span(color.device, color.shape[1])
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
def _normalize_color_kernel(color: wp.array3d[wp.uint8], mode: int, means: wp.array[float], factor: int, span: int,
                            color_out: wp.array3d[float]):
    i, s = wp.tid()
    # grey world: each channel scaled so its image mean becomes 0.5 (a mean below 1 counts as 1)
    grey_scale = wp.vec3(0.5 / wp.max(means[0], 1.0), 0.5 / wp.max(means[1], 1.0), 0.5 / wp.max(means[2], 1.0))
    weight = 1.0 / float(factor * factor)
    first = span_first(s, span)
    stop = wp.min(first + span, color_out.shape[1])
    j = first - 1
    while j + 1 < stop:
        j += 1
        acc = wp.vec3(0.0)
        for di in range(factor):
            for dj in range(factor):
                acc += _normalized(color, i * factor + di, j * factor + dj, mode, grey_scale)
        acc = acc * weight
        color_out[i, j, 0] = acc[0]
        color_out[i, j, 1] = acc[1]
        color_out[i, j, 2] = acc[2]


def normalize_color(color: wp.array, *, mode: ColorNormalization = ColorNormalization.CHROMATICITY,
                    factor: int = 1, means: wp.array | None = None, out: wp.array | None = None) -> wp.array:
    """Normalise an 8-bit RGB image against lighting, optionally reduced by a box filter.

    Args:
        color: RGB, shape (H, W, 3), uint8; may be a window (a slice) of a larger image.
        mode: ``ColorNormalization``.
        factor: Each output pixel is the mean of a ``factor`` x ``factor`` block of normalised pixels
            (the last rows/columns that do not fill a block are dropped).
        means: Channel means of the whole image, shape (3,), float32 (``channel_means``), for
            ``GREY_WORLD``; None computes them from ``color``, which is right only when ``color`` is
            the whole image.
        out: Buffer, shape (H // factor, W // factor, 3), float32.

    Returns:
        Normalised colour in [0, 1], shape (H // factor, W // factor, 3), float32, on ``color.device``.
        Allocates only where no buffer is given.
    """
    check_array("color", color, shape=("H", "W", 3), dtype=wp.uint8)
    if factor < 1:
        raise KernelError(f"factor: expected >= 1, got {factor}")
    shape = (color.shape[0] // factor, color.shape[1] // factor, 3)
    out = output_array("out", out, shape, wp.float32, color.device)
    if means is None:
        means = channel_means(color) if mode == ColorNormalization.GREY_WORLD else wp.zeros(3, dtype=wp.float32,
                                                                                           device=color.device)
    check_array("means", means, shape=(3,), dtype=wp.float32, device=color.device)
    span = row_span(color.device, shape[1])
    wp.launch(_normalize_color_kernel, dim=span_dim(shape[0], shape[1], span),
              inputs=[color, int(mode), means, int(factor), span], outputs=[out], device=color.device)
    return out


@wp.func
def _kept(s: wp.array2d[wp.vec3], i: int, j: int, i_next: int, j_next: int, threshold: float) -> bool:
    """Whether the gradient of S at (i, j) survives: its energy, summed over channels, reaches the threshold."""
    p = s[i, j]
    dh = s[i, j_next] - p
    dv = s[i_next, j] - p
    return wp.dot(dh, dh) + wp.dot(dv, dv) >= threshold


@wp.kernel
def _l0_rhs_kernel(s: wp.array2d[wp.vec3], image: wp.array2d[wp.vec3], threshold: float, beta: float, span: int,
                   rhs_out: wp.array2d[wp.vec3]):
    # I + beta D^T (h, v), with (h, v) the thresholded circular forward differences of S, in one pass:
    # h of the left neighbour is carried along the span, v of the upper one recomputed, none stored.
    # Since F is linear, F(I + beta D^T (h, v)) is the numerator of the solve in one transform.
    i, t = wp.tid()
    rows = s.shape[0]
    cols = s.shape[1]
    i_prev = wp.where(i > 0, i - 1, rows - 1)
    i_next = wp.where(i + 1 < rows, i + 1, 0)
    first = span_first(t, span)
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


class _FFT:
    """rfft2/irfft2 over the two image axes of (H, W, 3) float32 Warp arrays: scipy.fft on the CPU,
    torch.fft on CUDA; and the solve's spectral filters 1 / (1 + beta |F(D)|^2), made once per beta."""

    def __init__(self, like: wp.array):
        self.torch = None
        if like.device.is_cuda:
            try:
                import torch
            except ImportError:
                raise KernelError("l0_smooth: CUDA arrays need torch for the FFT (install exocross[torch])") from None
            self.torch = torch
            self.torch_device = wp.device_to_torch(like.device)
            # Warp's stream, so the transforms queue between the Warp kernels in order (and a capture
            # records both)
            self.stream = wp.stream_to_torch(like.device)
        rows, cols = like.shape[0], like.shape[1]
        ky = 2.0 * np.pi * np.fft.fftfreq(rows)[:, None]
        kx = 2.0 * np.pi * np.fft.rfftfreq(cols)[None, :]
        # |F(forward difference)|^2 along each axis: 2 - 2 cos(omega)
        self.grad_energy = (2.0 - 2.0 * np.cos(kx)) + (2.0 - 2.0 * np.cos(ky))
        self.channels = like.shape[2]
        self.size = (rows, cols)
        self._schedule: tuple[float, float, float] | None = None
        self._filters: dict[float, object] = {}

    def filter(self, beta: float, schedule: tuple[float, float, float]):
        """1 / (1 + beta |F(D)|^2) as a complex64 array of the spectrum's full shape: multiplying a
        spectrum by an array of its own shape and type is several times faster than broadcasting a
        real one over the channels (NumPy casts it element by element). Those of one beta schedule
        (lam, kappa, beta_max) are kept; another schedule replaces them."""
        if schedule != self._schedule:
            self._schedule = schedule
            self._filters = {}
        if beta not in self._filters:
            values = np.repeat((1.0 / (1.0 + beta * self.grad_energy))[..., None], self.channels, axis=2)
            values = values.astype(np.complex64)
            self._filters[beta] = self.torch.from_numpy(values).to(self.torch_device) if self.torch else values
        return self._filters[beta]

    def on_stream(self):
        """A context in which torch queues on Warp's stream (nothing to do for scipy)."""
        return self.torch.cuda.stream(self.stream) if self.torch else contextlib.nullcontext()

    def view(self, arr: wp.array):
        return wp.to_torch(arr) if self.torch else arr.numpy()

    def forward(self, x):
        return self.torch.fft.rfft2(x, dim=(0, 1)) if self.torch else scipy.fft.rfft2(x, axes=(0, 1))

    def inverse(self, x):
        if self.torch:
            return self.torch.fft.irfft2(x, s=self.size, dim=(0, 1))
        return scipy.fft.irfft2(x, s=self.size, axes=(0, 1))

    @staticmethod
    def assign(view, values) -> None:
        if isinstance(view, np.ndarray):
            np.copyto(view, values)
        else:
            view.copy_(values)


class L0Buffers:
    """Work buffers, FFT setup and spectral filters of ``l0_smooth`` for one image shape, reused
    across frames (the filters of one beta schedule take about 4 bytes per pixel and channel for each
    of its betas: 11 with kappa 4).

    Args:
        like: An array of the image shape (H, W, C), float32, on the target device.
        graph_after: On CUDA, once the smoothing has run this many times in a row for the same image,
            output and schedule, capture it as one CUDA graph and replay that from then on (0: never):
            its 11 Warp launches and 33 torch calls (kappa 4) cost about a millisecond of Python a
            call, a capture several. The first run makes the cuFFT plans and spectral filters, which a
            capture must find. The graph is captured through ``torch.cuda.CUDAGraph``, whose private
            memory pool keeps the transforms' temporaries (spectra, cuFFT work areas) reserved for the
            replays; a capture through Warp alone would leave them to torch's pool, which hands them out
            again. Ignored on the CPU.
    """

    def __init__(self, like: wp.array, *, graph_after: int = 0):
        if graph_after < 0:
            raise KernelError(f"graph_after: expected >= 0, got {graph_after}")
        self.shape = like.shape
        self.device = like.device
        self.rhs = wp.empty(like.shape, dtype=wp.float32, device=like.device)
        self.fft = _FFT(like)
        self.graph_after = graph_after if like.device.is_cuda else 0
        self._graph = None
        self._graph_key: tuple | None = None
        self._eager_key: tuple | None = None
        self._eager_runs = 0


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
            output).
        lam: Smoothing weight lambda; larger gives fewer, larger regions.
        kappa: Growth factor of beta (> 1).
        beta_max: Last beta.
        out: Contiguous buffer, shape (H, W, 3), float32; may not alias ``image``.
        buffers: ``L0Buffers`` for this shape; allocated per call when None.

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
    if not buffers.graph_after:
        _solve(image, out, buffers, lam, kappa, beta_max)
        return out
    torch, stream = buffers.fft.torch, buffers.fft.stream
    key = (image.ptr, out.ptr, lam, kappa, beta_max)
    if key != buffers._graph_key:
        if key != buffers._eager_key:
            buffers._eager_key, buffers._eager_runs, buffers._graph, buffers._graph_key = key, 0, None, None
        if buffers._eager_runs < buffers.graph_after:
            buffers._eager_runs += 1
            _solve(image, out, buffers, lam, kappa, beta_max)
            return out
        # capture_begin / capture_end rather than torch.cuda.graph(), whose synchronisation, garbage
        # collection and cache flush would stall the frame that meets a new window size
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.stream(stream):
            graph.capture_begin(capture_error_mode="thread_local")
            try:
                _solve(image, out, buffers, lam, kappa, beta_max)
            finally:
                graph.capture_end()
        buffers._graph, buffers._graph_key = graph, key
    with torch.cuda.stream(stream):
        buffers._graph.replay()
    return out


def _solve(image: wp.array, out: wp.array, buffers: L0Buffers, lam: float, kappa: float, beta_max: float) -> None:
    """Queue ``l0_smooth``'s iterations on the device's current stream (validated arguments)."""
    fft, device = buffers.fft, image.device
    wp.copy(out, image)
    s_view, rhs_view = fft.view(out), fft.view(buffers.rhs)
    pixels, rhs, image_pixels = _pixels(out), _pixels(buffers.rhs), _pixels(image)
    span = row_span(device, image.shape[1])
    dim = span_dim(image.shape[0], image.shape[1], span)
    beta = 2.0 * lam
    while beta < beta_max:
        wp.launch(_l0_rhs_kernel, dim=dim, inputs=[pixels, image_pixels, lam / beta, beta, span], outputs=[rhs],
                  device=device)
        with fft.on_stream():
            spectrum = fft.forward(rhs_view)
            spectrum *= fft.filter(beta, (lam, kappa, beta_max))
            fft.assign(s_view, fft.inverse(spectrum))
        beta *= kappa
