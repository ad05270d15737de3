"""Depth image to organized point cloud, with optional Brown-Conrady undistortion."""

from enum import IntEnum

import warp as wp

from ._checks import check_array, output_array
from ._launch import row_span, span_dim, span_first

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

NAN = wp.constant(float("nan"))


class Distortion(IntEnum):
    """Lens models of the depth intrinsics, as librealsense names them."""

    NONE = 0
    BROWN_CONRADY = 1
    """Coefficients map undistorted to distorted pixels; deprojection inverts them iteratively."""
    INVERSE_BROWN_CONRADY = 2
    """Coefficients map distorted pixels straight to undistorted ones."""


_UNDISTORT_ITERATIONS = 10  # librealsense uses 10; converges to < 1e-6 px for D4xx coefficients


@wp.func
def _distortion_terms(x: float, y: float, c: wp.array[float]) -> wp.vec3:
    """Brown-Conrady (k1, k2, p1, p2, k3) at a normalised point: (radial factor, tangential dx, dy)."""
    r2 = x * x + y * y
    radial = 1.0 + r2 * (c[0] + r2 * (c[1] + r2 * c[4]))
    dx = 2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x)
    dy = c[2] * (r2 + 2.0 * y * y) + 2.0 * c[3] * x * y
    return wp.vec3(radial, dx, dy)


@wp.func
def _valid_depth(raw: wp.uint16, depth_scale: float, max_range: float) -> float:
    """Depth [m] of a raw reading; NaN for no return (0) or beyond max_range."""
    z = float(raw) * depth_scale
    return wp.where(raw == wp.uint16(0) or z > max_range, NAN, z)


@wp.kernel
def _points_from_depth_kernel(
    depth: wp.array2d[wp.uint16],
    coeffs: wp.array[float],
    depth_scale: float,
    k: wp.vec4,
    model: int,
    max_range: float,
    span: int,
    points_out: wp.array2d[wp.vec3],
):
    i, s = wp.tid()  # row v, span of columns u
    inv_fx = 1.0 / k[0]
    y_row = (float(i) - k[3]) / k[1]
    j0 = span_first(s, span)
    j1 = wp.min(j0 + span, depth.shape[1])
    if model == 0:
        # branch-free: a NaN depth makes every component NaN
        j = j0 - 1
        while j + 1 < j1:
            j += 1
            z = _valid_depth(depth[i, j], depth_scale, max_range)
            points_out[i, j] = wp.vec3((float(j) - k[2]) * inv_fx * z, y_row * z, z)
        return
    j = j0 - 1
    while j + 1 < j1:
        j += 1
        z = _valid_depth(depth[i, j], depth_scale, max_range)
        x = (float(j) - k[2]) * inv_fx
        y = y_row
        if model == 1:
            # fixed-point inversion of the forward model: x_u = (x_d - tangential(x_u)) / radial(x_u)
            xd = x
            yd = y
            for _ in range(_UNDISTORT_ITERATIONS):
                t = _distortion_terms(x, y, coeffs)
                x = (xd - t[1]) / t[0]
                y = (yd - t[2]) / t[0]
        else:
            t = _distortion_terms(x, y, coeffs)
            xu = x * t[0] + t[1]
            y = y * t[0] + t[2]
            x = xu
        points_out[i, j] = wp.vec3(x * z, y * z, z)


def points_from_depth(
    depth: wp.array,
    depth_scale: float,
    k: wp.vec4,
    coeffs: wp.array,
    *,
    model: Distortion | int = Distortion.NONE,
    max_range: float = 10.0,
    out: wp.array | None = None,
) -> wp.array:
    """Back-project a depth image into an organized point cloud in the optical frame.

    Args:
        depth: Sensor depth units along the optical axis, shape (H, W), uint16; 0 marks no return.
        depth_scale: Metres per depth unit [m].
        k: Pinhole intrinsics (fx, fy, cx, cy) [px].
        coeffs: Distortion coefficients (k1, k2, p1, p2, k3), shape (5,), float32, on ``depth.device``.
        model: How ``coeffs`` apply (``Distortion``); ignored coefficients may be anything.
        max_range: Depth beyond this [m] is invalid.
        out: Buffer, shape (H, W), vec3.

    Returns:
        Points [m] (x right, y down, z forward), shape (H, W), on ``depth.device``; invalid pixels
        (no return, beyond ``max_range``) are NaN in every component. Allocates only when ``out`` is None.
    """
    check_array("depth", depth, shape=("H", "W"), dtype=wp.uint16)
    check_array("coeffs", coeffs, shape=(5,), dtype=wp.float32, device=depth.device)
    out = output_array("out", out, depth.shape, wp.vec3, depth.device)
    span = row_span(depth.device, depth.shape[1])
    wp.launch(_points_from_depth_kernel, dim=span_dim(*depth.shape, span),
              inputs=[depth, coeffs, float(depth_scale), k, int(model), float(max_range), span],
              outputs=[out], device=depth.device)
    return out
