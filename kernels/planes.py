"""Per-pixel plane membership: which of several planes a point fits, by distance and normal angle."""

import math

import warp as wp

from ._checks import check_array, output_array
from ._launch import row_span, span_dim
from .errors import KernelError

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated


@wp.func
def best_plane(p: wp.vec3, n: wp.vec3, plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
               plane_count: int, max_distance: float, distance_per_sq_range: float, min_cos: float) -> int:
    """Index of the nearest plane that the point p with normal n fits, or -1 (see ``label_planes``)."""
    best = int(-1)
    best_distance = max_distance + distance_per_sq_range * p[2] * p[2]
    if not wp.isnan(p[2]) and not wp.isnan(n[2]):
        for k in range(wp.min(plane_count, plane_normals.shape[0])):
            distance = wp.abs(wp.dot(plane_normals[k], p) + plane_offsets[k])
            # normals are oriented towards the camera; a plane's normal may point either way
            if distance <= best_distance and wp.abs(wp.dot(plane_normals[k], n)) >= min_cos:
                best = k
                best_distance = distance
    return best


@wp.kernel
def _label_planes_kernel(points: wp.array2d[wp.vec3], normals: wp.array2d[wp.vec3],
                         plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
                         plane_count: wp.array[wp.int32], max_distance: float, distance_per_sq_range: float,
                         min_cos: float, span: int, labels_out: wp.array2d[wp.int32]):
    i, s = wp.tid()
    count = plane_count[0]
    j0 = s * span
    for j in range(j0, wp.min(j0 + span, points.shape[1])):
        labels_out[i, j] = best_plane(points[i, j], normals[i, j], plane_normals, plane_offsets, count,
                                      max_distance, distance_per_sq_range, min_cos)


def label_planes(
    points: wp.array,
    normals: wp.array,
    plane_normals: wp.array,
    plane_offsets: wp.array,
    *,
    max_distance: float,
    max_angle: float,
    distance_per_sq_range: float = 0.0,
    plane_count: wp.array | None = None,
    out: wp.array | None = None,
) -> wp.array:
    """Label each pixel with the nearest plane it fits, or -1.

    A point p with normal n fits plane k (unit normal m_k, offset d_k: m_k . x + d_k = 0) when
    |m_k . p + d_k| <= ``max_distance`` + ``distance_per_sq_range`` * p_z^2 and the angle between n and
    +-m_k is <= ``max_angle``.

    Args:
        points: Points [m], shape (H, W), vec3; NaN marks invalid.
        normals: Unit normals, shape (H, W), vec3; NaN marks invalid.
        plane_normals: Unit plane normals, shape (P,), vec3.
        plane_offsets: Plane offsets d [m], shape (P,), float32.
        max_distance: Inlier distance bound at zero range [m].
        max_angle: Inlier normal-angle bound [rad].
        distance_per_sq_range: Growth of the distance bound with squared depth [1/m].
        plane_count: Number of valid planes, shape (1,), int32, on the device (for lists filled on the
            device); None means all P.
        out: Buffer, shape (H, W), int32.

    Returns:
        Plane index per pixel (-1: none or invalid), shape (H, W), int32, on ``points.device``; ties go to
        the later plane. Allocates only when ``out`` is None (and ``plane_count`` when None).
    """
    dims: dict[str, int] = {}
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3, bindings=dims)
    device = points.device
    check_array("normals", normals, shape=("H", "W"), dtype=wp.vec3, device=device, bindings=dims)
    check_array("plane_normals", plane_normals, shape=("P",), dtype=wp.vec3, device=device, bindings=dims)
    check_array("plane_offsets", plane_offsets, shape=("P",), dtype=wp.float32, device=device, bindings=dims)
    if plane_count is None:
        plane_count = wp.array([plane_normals.shape[0]], dtype=wp.int32, device=device)
    check_array("plane_count", plane_count, shape=(1,), dtype=wp.int32, device=device)
    if max_distance < 0.0 or distance_per_sq_range < 0.0 or not 0.0 <= max_angle <= math.pi / 2:
        raise KernelError(f"expected max_distance >= 0 and 0 <= max_angle <= pi/2, got {max_distance}, {max_angle}")
    out = output_array("out", out, points.shape, wp.int32, device)
    span = row_span(device, points.shape[1])
    wp.launch(_label_planes_kernel, dim=span_dim(*points.shape, span),
              inputs=[points, normals, plane_normals, plane_offsets, plane_count, float(max_distance),
                      float(distance_per_sq_range), math.cos(max_angle), span],
              outputs=[out], device=device)
    return out
