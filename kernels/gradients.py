"""Depth gradients and the two per-pixel angles the noise metric histograms.

Definitions (image axes: u right, v down; z(u, v) the depth in metres):

* ``gx = dz/du``, ``gy = dz/dv`` [m/px], from a 3x3 Sobel (weights 1-2-1, divided by 8) or Scharr
  (3-10-3, divided by 32) kernel, with replicated borders (as kornia's ``spatial_gradient``); its
  taps may be spread ``stride`` pixels apart (the result divided by the stride).
* Gradient orientation ``theta = atan(gy / gx)`` in [-pi/2, pi/2]: the axis of steepest depth change,
  without its sign, so a slope and its mirror image share a bin (18 bins of 10 deg in the paper).
* 2-D surface-normal angle ``phi = atan2(-gy, -gx)`` in (-pi, pi]: the image-plane direction of the
  depth surface's normal (-gx, -gy, 1), i.e. where the surface faces (36 bins of 10 deg).

A pixel whose 3x3 neighbourhood holds an invalid depth (NaN) has NaN gradients and angles.
"""

from enum import IntEnum
from typing import Any

import numpy as np
import warp as wp

from ._checks import check_array, output_array
from ._floats import is_nan
from .errors import KernelError

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

NAN = wp.constant(float("nan"))


class GradientKernel(IntEnum):
    """3x3 derivative stencils."""

    SOBEL = 0
    SCHARR = 1


@wp.func
def _depth(depth: wp.array2d[float], i: int, j: int) -> float:
    return depth[i, j]


@wp.func
def _depth(points: wp.array2d[wp.vec3], i: int, j: int) -> float:
    return points[i, j][2]


@wp.func
def sobel_gradient(depth: Any, i: int, j: int, side: float, centre: float, norm: float, stride: int) -> wp.vec2:
    """(gx, gy) [m/px] at pixel (i, j) of a depth image, or of an organized cloud's z, with the 3x3
    stencil (``side``, ``centre``, ``norm``: 1, 2, 1/8 for Sobel) spread ``stride`` px apart and
    replicated borders; shared by ``depth_gradients`` and the similarity histograms."""
    h = depth.shape[0]
    w = depth.shape[1]
    gx = float(0.0)
    gy = float(0.0)
    for di in range(-1, 2):
        for dj in range(-1, 2):
            z = _depth(depth, wp.clamp(i + di * stride, 0, h - 1), wp.clamp(j + dj * stride, 0, w - 1))
            # smoothing weight across the derivative axis
            wx = side
            if di == 0:
                wx = centre
            wy = side
            if dj == 0:
                wy = centre
            gx += wx * float(dj) * z
            gy += wy * float(di) * z
    return wp.vec2(gx * norm / float(stride), gy * norm / float(stride))


@wp.kernel
def _depth_gradients_kernel(depth: wp.array2d[float], side: float, centre: float, norm: float, stride: int,
                            gx_out: wp.array2d[float], gy_out: wp.array2d[float]):
    i, j = wp.tid()
    g = sobel_gradient(depth, i, j, side, centre, norm, stride)
    gx_out[i, j] = g[0]
    gy_out[i, j] = g[1]


def stencil_weights(kernel: GradientKernel) -> tuple[float, float, float]:
    """(side, centre, norm) of a 3x3 derivative stencil, as ``sobel_gradient`` takes them."""
    return (1.0, 2.0, 1.0 / 8.0) if kernel == GradientKernel.SOBEL else (3.0, 10.0, 1.0 / 32.0)


def depth_gradients(
    depth: wp.array,
    *,
    kernel: GradientKernel = GradientKernel.SOBEL,
    stride: int = 1,
    gx_out: wp.array | None = None,
    gy_out: wp.array | None = None,
) -> tuple[wp.array, wp.array]:
    """x and y derivatives of a metric depth image (see the module docstring for the stencils).

    Args:
        depth: Depth [m], shape (H, W), float32; NaN marks invalid (and spreads to its neighbours).
        kernel: Sobel or Scharr.
        stride: Spacing of the stencil's taps [px]: the derivative at a coarser scale, still in
            m/px, with depth noise reduced by about the stride.
        gx_out, gy_out: Buffers, shape (H, W), float32.

    Returns:
        (gx, gy) [m/px], shape (H, W), on ``depth.device``. Allocates only where no buffer is given.
    """
    check_array("depth", depth, shape=("H", "W"), dtype=wp.float32)
    if stride < 1:
        raise KernelError(f"stride: expected >= 1, got {stride}")
    gx_out = output_array("gx_out", gx_out, depth.shape, wp.float32, depth.device)
    gy_out = output_array("gy_out", gy_out, depth.shape, wp.float32, depth.device)
    side, centre, norm = stencil_weights(kernel)
    wp.launch(_depth_gradients_kernel, dim=depth.shape, inputs=[depth, side, centre, norm, int(stride)],
              outputs=[gx_out, gy_out], device=depth.device)
    return gx_out, gy_out


@wp.kernel
def _depth_from_points_kernel(points: wp.array2d[wp.vec3], depth_out: wp.array2d[float]):
    i, j = wp.tid()
    depth_out[i, j] = points[i, j][2]


def depth_from_points(points: wp.array, *, out: wp.array | None = None) -> wp.array:
    """The z component of an organized cloud: metric depth with NaN where invalid.

    Args:
        points: Points [m], shape (H, W), vec3.
        out: Buffer, shape (H, W), float32.

    Returns:
        Depth [m], shape (H, W), float32, on ``points.device``. Allocates only when ``out`` is None.
    """
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3)
    out = output_array("out", out, points.shape, wp.float32, points.device)
    wp.launch(_depth_from_points_kernel, dim=points.shape, inputs=[points], outputs=[out], device=points.device)
    return out


@wp.func
def gradient_angles_at(g: wp.vec2, min_magnitude: float) -> wp.vec2:
    """(orientation, normal angle) [rad] of one gradient (module docstring); NaN for both where the
    gradient is NaN or weaker than ``min_magnitude``."""
    x = g[0]
    y = g[1]
    if is_nan(x) or is_nan(y) or x * x + y * y < min_magnitude * min_magnitude:
        return wp.vec2(NAN, NAN)
    normal_angle = wp.atan2(-y, -x)
    # atan(y / x) without the division: the gradient folded into the half plane x >= 0, which for
    # x < 0 is the normal's direction (-x, -y)
    orientation = normal_angle
    if not (x < 0.0 or (x == 0.0 and y < 0.0)):
        orientation = wp.atan2(y, x)
    return wp.vec2(orientation, normal_angle)


@wp.func
def _passes(x: float, y: float, edge: wp.vec3) -> bool:
    """Whether direction (x, y) lies at or counter-clockwise past the edge direction (cos e, sin e),
    for directions less than a half turn apart: the sign of sin(angle - e), without a trigonometric call."""
    return y * edge[0] - x * edge[1] >= 0.0


@wp.func
def _edges_passed(x: float, y: float, upper: bool, edges: wp.array[wp.vec3]) -> int:
    """How many of the increasing bin edges the direction's angle reaches (binary search). On the full
    turn (``edges[k][2]`` -1 at or below angle 0, +1 above) a direction in the upper half plane
    (``upper``) passes every lower edge and one in the lower half no upper edge; the rest are less
    than a half turn away, where ``_passes`` holds."""
    lo = int(0)
    hi = edges.shape[0]
    while lo < hi:
        mid = (lo + hi + 1) / 2
        edge = edges[mid - 1]
        passed = _passes(x, y, edge)
        if edge[2] < 0.0 and upper:
            passed = True
        if edge[2] > 0.0 and not upper:
            passed = False
        if passed:
            lo = mid
        else:
            hi = mid - 1
    return lo


@wp.func
def gradient_angle_bins(g: wp.vec2, min_magnitude: float, orientation_edges: wp.array[wp.vec3],
                        normal_edges: wp.array[wp.vec3]) -> wp.vec2i:
    """Equal-width bins of a gradient's orientation over [-pi/2, pi/2] and of its normal angle over
    (-pi, pi] (``angle_bin_edges``), the bins ``gradient_angles`` and ``bin_indices`` give, found
    by comparisons instead of two atan2 calls (about half the cost of the similarity histograms
    on a CPU); (-1, -1) where the gradient is NaN or weaker than ``min_magnitude``."""
    x = g[0]
    y = g[1]
    if is_nan(x) or is_nan(y) or x * x + y * y < min_magnitude * min_magnitude:
        return wp.vec2i(-1, -1)
    # the normal (-x, -y): upper half plane for angles in (0, pi], pi itself included
    u = -x
    v = -y
    normal = _edges_passed(u, v, v > 0.0 or (v == 0.0 and u < 0.0), normal_edges)
    # the orientation: the gradient folded into the half plane x >= 0, angle in [-pi/2, pi/2]
    if x < 0.0 or (x == 0.0 and y < 0.0):
        x = u
        y = v
    return wp.vec2i(_edges_passed(x, y, True, orientation_edges), normal)


def angle_bin_edges(lo: float, bin_count: int) -> np.ndarray:
    """The inner edges of ``bin_count`` equal angle bins for ``gradient_angle_bins``: over
    [-pi/2, pi/2] (``lo`` -pi/2) or (-pi, pi] (``lo`` -pi), as (cos e, sin e, side), shape
    (bin_count - 1, 3), float32; side is 0 on the half turn, where any two directions are less than a
    half turn apart, and on the full turn -1 for an edge at or below 0, +1 above."""
    span = -2.0 * lo
    e = lo + span * np.arange(1, bin_count) / bin_count
    side = np.where(e <= 0.0, -1.0, 1.0) if span > np.pi else np.zeros_like(e)
    edges = np.stack([np.cos(e), np.sin(e), side], axis=-1)
    # an edge on an axis gets its exact zero, so a gradient along the axis (a noise-free floor's gx
    # is exactly 0) lands in the upper bin as floor((angle - lo) / width) puts it
    edges[:, :2][np.abs(edges[:, :2]) < 1e-9] = 0.0
    return edges.astype(np.float32)


@wp.kernel
def _gradient_angles_kernel(gx: wp.array2d[float], gy: wp.array2d[float], min_magnitude: float,
                            orientation_out: wp.array2d[float], normal_angle_out: wp.array2d[float]):
    i, j = wp.tid()
    angles = gradient_angles_at(wp.vec2(gx[i, j], gy[i, j]), min_magnitude)
    orientation_out[i, j] = angles[0]
    normal_angle_out[i, j] = angles[1]


def gradient_angles(
    gx: wp.array,
    gy: wp.array,
    *,
    min_magnitude: float = 0.0,
    orientation_out: wp.array | None = None,
    normal_angle_out: wp.array | None = None,
) -> tuple[wp.array, wp.array]:
    """Per-pixel gradient orientation and 2-D surface-normal angle (module docstring).

    Args:
        gx, gy: Depth derivatives [m/px], shape (H, W), float32.
        min_magnitude: Below this gradient magnitude [m/px] the direction is noise; NaN is written.
        orientation_out, normal_angle_out: Buffers, shape (H, W), float32.

    Returns:
        (orientation in [-pi/2, pi/2], normal angle in (-pi, pi]) [rad], shape (H, W), on ``gx.device``;
        NaN where a gradient is NaN or too small. Allocates only where no buffer is given.
    """
    dims: dict[str, int] = {}
    check_array("gx", gx, shape=("H", "W"), dtype=wp.float32, bindings=dims)
    check_array("gy", gy, shape=("H", "W"), dtype=wp.float32, device=gx.device, bindings=dims)
    orientation_out = output_array("orientation_out", orientation_out, gx.shape, wp.float32, gx.device)
    normal_angle_out = output_array("normal_angle_out", normal_angle_out, gx.shape, wp.float32, gx.device)
    wp.launch(_gradient_angles_kernel, dim=gx.shape, inputs=[gx, gy, float(min_magnitude)],
              outputs=[orientation_out, normal_angle_out], device=gx.device)
    return orientation_out, normal_angle_out
