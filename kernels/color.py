"""Colour normalisation and L0 gradient minimisation (Xu, Lu, Xu, Jia: "Image Smoothing via L0
Gradient Minimization", SIGGRAPH Asia 2011).

FFT route: the L0 solve needs a full-image 2-D FFT per iteration. Warp's tile FFT works on tiles
that fit one block's shared memory, so an image-sized transform would need hand-written
row/column passes and transposes. torch.fft (cuFFT on CUDA, pocketfft on the CPU) takes the same
memory through ``wp.to_torch`` without a copy, on either device, so the per-pixel steps stay Warp
kernels and only the transforms go to torch. Without torch (it is an optional extra) CPU arrays
fall back to NumPy's FFT; CUDA arrays then raise, since the fallback would leave the device.
"""

from enum import IntEnum

import numpy as np
import warp as wp

from ._checks import check_array, output_array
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
def _channel_sums_kernel(color: wp.array3d[wp.uint8], sums_out: wp.array[float]):
    i, j = wp.tid()
    for c in range(3):
        wp.atomic_add(sums_out, c, float(color[i, j, c]))


@wp.kernel
def _normalize_color_kernel(color: wp.array3d[wp.uint8], mode: int, sums: wp.array[float],
                            color_out: wp.array3d[float]):
    i, j = wp.tid()
    r = float(color[i, j, 0])
    g = float(color[i, j, 1])
    b = float(color[i, j, 2])
    scale = 1.0 / 255.0
    if mode == 2:
        count = float(color.shape[0] * color.shape[1])
        for c in range(3):
            mean = wp.max(sums[c] / count, 1.0)
            color_out[i, j, c] = wp.min(float(color[i, j, c]) * 0.5 / mean, 1.0)
        return
    if mode == 1:
        total = r + g + b
        if total < 1.0:  # black: no hue to recover
            r = 1.0
            g = 1.0
            b = 1.0
            total = 3.0
        scale = 1.0 / total
    color_out[i, j, 0] = r * scale
    color_out[i, j, 1] = g * scale
    color_out[i, j, 2] = b * scale


def normalize_color(color: wp.array, *, mode: ColorNormalization = ColorNormalization.CHROMATICITY,
                    out: wp.array | None = None, scratch: wp.array | None = None) -> wp.array:
    """Normalise an 8-bit RGB image against lighting.

    Args:
        color: RGB, shape (H, W, 3), uint8.
        mode: ``ColorNormalization``.
        out: Buffer, shape (H, W, 3), float32.
        scratch: Channel-sum buffer, shape (3,), float32 (``GREY_WORLD`` only).

    Returns:
        Normalised colour in [0, 1], shape (H, W, 3), float32, on ``color.device``. Allocates only where
        no buffer is given.
    """
    check_array("color", color, shape=("H", "W", 3), dtype=wp.uint8)
    out = output_array("out", out, color.shape, wp.float32, color.device)
    scratch = output_array("scratch", scratch, (3,), wp.float32, color.device)
    if mode == ColorNormalization.GREY_WORLD:
        scratch.zero_()
        wp.launch(_channel_sums_kernel, dim=color.shape[:2], inputs=[color], outputs=[scratch], device=color.device)
    wp.launch(_normalize_color_kernel, dim=color.shape[:2], inputs=[color, int(mode), scratch], outputs=[out],
              device=color.device)
    return out


@wp.kernel
def _downsample_kernel(image: wp.array3d[float], factor: int, image_out: wp.array3d[float]):
    i, j = wp.tid()
    inv = 1.0 / float(factor * factor)
    for c in range(image.shape[2]):
        acc = float(0.0)
        for di in range(factor):
            for dj in range(factor):
                acc += image[i * factor + di, j * factor + dj, c]
        image_out[i, j, c] = acc * inv


def downsample(image: wp.array, *, factor: int, out: wp.array | None = None) -> wp.array:
    """Box-filter an image down by an integer factor (the last rows/columns that do not fill a block
    are dropped).

    Args:
        image: Image, shape (H, W, C), float32.
        factor: Integer reduction (>= 1).
        out: Buffer, shape (H // factor, W // factor, C), float32.

    Returns:
        The reduced image on ``image.device``. Allocates only when ``out`` is None.
    """
    check_array("image", image, shape=("H", "W", "C"), dtype=wp.float32)
    if factor < 1:
        raise KernelError(f"factor: expected >= 1, got {factor}")
    shape = (image.shape[0] // factor, image.shape[1] // factor, image.shape[2])
    out = output_array("out", out, shape, wp.float32, image.device)
    wp.launch(_downsample_kernel, dim=shape[:2], inputs=[image, int(factor)], outputs=[out], device=image.device)
    return out


@wp.kernel
def _l0_gradients_kernel(s: wp.array3d[float], threshold: float, h_out: wp.array3d[float],
                         v_out: wp.array3d[float]):
    i, j = wp.tid()
    rows = s.shape[0]
    cols = s.shape[1]
    jn = (j + 1) % cols  # circular differences, as the FFT solve assumes
    i_next = (i + 1) % rows
    energy = float(0.0)
    for c in range(s.shape[2]):
        dh = s[i, jn, c] - s[i, j, c]
        dv = s[i_next, j, c] - s[i, j, c]
        energy += dh * dh + dv * dv
    keep = energy >= threshold
    for c in range(s.shape[2]):
        if keep:
            h_out[i, j, c] = s[i, jn, c] - s[i, j, c]
            v_out[i, j, c] = s[i_next, j, c] - s[i, j, c]
        else:
            h_out[i, j, c] = 0.0
            v_out[i, j, c] = 0.0


@wp.kernel
def _l0_divergence_kernel(h: wp.array3d[float], v: wp.array3d[float], div_out: wp.array3d[float]):
    i, j = wp.tid()
    rows = h.shape[0]
    cols = h.shape[1]
    jp = (j + cols - 1) % cols
    ip = (i + rows - 1) % rows
    for c in range(h.shape[2]):
        # transpose of the forward difference, applied to (h, v)
        div_out[i, j, c] = (h[i, jp, c] - h[i, j, c]) + (v[ip, j, c] - v[i, j, c])


class _FFT:
    """rfft2/irfft2 over the two image axes of (H, W, C) float32 Warp arrays, through torch or NumPy."""

    def __init__(self, like: wp.array):
        try:
            import torch
        except ImportError:
            torch = None
        if torch is None and like.device.is_cuda:
            raise KernelError("l0_smooth: CUDA arrays need torch for the FFT (install exocross[torch])")
        self.torch = torch
        rows, cols = like.shape[0], like.shape[1]
        ky = 2.0 * np.pi * np.fft.fftfreq(rows)[:, None]
        kx = 2.0 * np.pi * np.fft.rfftfreq(cols)[None, :]
        # |F(forward difference)|^2 along each axis: 2 - 2 cos(omega)
        grad_energy = ((2.0 - 2.0 * np.cos(kx)) + (2.0 - 2.0 * np.cos(ky)))[..., None].astype(np.float32)
        self.grad_energy = torch.from_numpy(grad_energy).to(wp.device_to_torch(like.device)) if torch else grad_energy
        self.size = (rows, cols)

    def view(self, arr: wp.array):
        return wp.to_torch(arr) if self.torch else arr.numpy()

    def forward(self, x):
        return self.torch.fft.rfft2(x, dim=(0, 1)) if self.torch else np.fft.rfft2(x, axes=(0, 1))

    def inverse(self, x):
        if self.torch:
            return self.torch.fft.irfft2(x, s=self.size, dim=(0, 1))
        return np.fft.irfft2(x, s=self.size, axes=(0, 1)).astype(np.float32)


class L0Buffers:
    """Work buffers and FFT setup of ``l0_smooth`` for one image shape, reused across frames.

    Args:
        like: An array of the image shape (H, W, C), float32, on the target device.
    """

    def __init__(self, like: wp.array):
        self.shape = like.shape
        self.device = like.device
        self.h = wp.empty_like(like)
        self.v = wp.empty_like(like)
        self.div = wp.empty_like(like)
        self.fft = _FFT(like)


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
        image: Image, shape (H, W, C), float32, values about [0, 1] (``normalize_color``'s output).
        lam: Smoothing weight lambda; larger gives fewer, larger regions.
        kappa: Growth factor of beta (> 1).
        beta_max: Last beta.
        out: Buffer, shape (H, W, C), float32; may not alias ``image``.
        buffers: ``L0Buffers`` for this shape; allocated per call when None.

    Returns:
        Smoothed image, shape (H, W, C), float32, on ``image.device``. Allocates the result when ``out``
        is None, the work buffers when ``buffers`` is None, and the spectra on every call.
    """
    check_array("image", image, shape=("H", "W", "C"), dtype=wp.float32)
    if lam <= 0.0 or kappa <= 1.0 or beta_max <= 2.0 * lam:
        raise KernelError(f"expected lam > 0, kappa > 1, beta_max > 2 lam, got {lam}, {kappa}, {beta_max}")
    device = image.device
    out = output_array("out", out, image.shape, wp.float32, device)
    if out.ptr == image.ptr:
        raise KernelError("out: must not alias image")
    if buffers is None:
        buffers = L0Buffers(image)
    if buffers.shape != image.shape or buffers.device != device:
        raise KernelError(f"buffers: expected shape {image.shape} on {device}, got {buffers.shape} on {buffers.device}")
    fft, h, v, div = buffers.fft, buffers.h, buffers.v, buffers.div
    wp.copy(out, image)
    spectrum_i = fft.forward(fft.view(image))
    s_view = fft.view(out)
    beta = 2.0 * lam
    while beta < beta_max:
        wp.launch(_l0_gradients_kernel, dim=image.shape[:2], inputs=[out, lam / beta], outputs=[h, v], device=device)
        wp.launch(_l0_divergence_kernel, dim=image.shape[:2], inputs=[h, v], outputs=[div], device=device)
        solved = fft.inverse((spectrum_i + beta * fft.forward(fft.view(div))) / (1.0 + beta * fft.grad_energy))
        if fft.torch:
            s_view.copy_(solved)
        else:
            wp.copy(out, wp.array(solved, dtype=wp.float32, device=device))
        beta *= kappa
    return out
