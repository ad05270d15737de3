"""Per-pixel plane membership: which of several planes a point fits, by distance and normal angle."""

import math

import warp as wp

from ._checks import check_array, output_array
from ._launch import row_span, span_dim
from .errors import KernelError
from .normals import sampled_shape

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated


MAX_PLANES = wp.constant(8)
"""Planes ``best_plane`` tests at most: its loop is unrolled to this bound (guarded by the count),
which on the CPU tests a plane in about two thirds of the time a counted loop takes."""


@wp.func
def best_plane(p: wp.vec3, n: wp.vec3, plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
               plane_count: int, max_distance: float, distance_per_sq_range: float, min_cos: float) -> int:
    """Index of the nearest of the first ``min(plane_count, MAX_PLANES)`` planes that the point p with
    normal n fits, or -1 (see ``label_planes``)."""
    count = wp.min(plane_count, plane_normals.shape[0])
    best = int(-1)
    best_distance = max_distance + distance_per_sq_range * p[2] * p[2]
    # selects rather than branches: which plane wins changes from pixel to pixel in depth noise,
    # and NaN in p or n fails every comparison, so invalid pixels stay -1
    for k in range(MAX_PLANES):
        if k < count:
            m = plane_normals[k]
            distance = wp.abs(wp.dot(m, p) + plane_offsets[k])
            # normals are oriented towards the camera; a plane's normal may point either way
            facing = wp.where(wp.abs(wp.dot(m, n)) >= min_cos, distance, best_distance + 1.0)
            fits = facing <= best_distance
            best = wp.where(fits, k, best)
            best_distance = wp.where(fits, distance, best_distance)
    return best


@wp.kernel
def _label_planes_kernel(points: wp.array2d[wp.vec3], normals: wp.array2d[wp.vec3],
                         plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
                         plane_count: wp.array[wp.int32], max_distance: float, distance_per_sq_range: float,
                         min_cos: float, normal_stride: int, span: int, labels_out: wp.array2d[wp.int32]):
    i, s = wp.tid()
    count = plane_count[0]
    ni = i / normal_stride
    j0 = s * span
    # the normal's column advances every normal_stride pixels (counted: an integer division per
    # pixel would cost more than the test)
    nj = j0 / normal_stride
    phase = j0 - nj * normal_stride
    for j in range(j0, wp.min(j0 + span, points.shape[1])):
        labels_out[i, j] = best_plane(points[i, j], normals[ni, nj], plane_normals, plane_offsets, count,
                                      max_distance, distance_per_sq_range, min_cos)
        phase += 1
        if phase == normal_stride:
            phase = 0
            nj += 1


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
    normal_stride: int = 1,
    out: wp.array | None = None,
) -> wp.array:
    """Label each pixel with the nearest plane it fits, or -1.

    A point p with normal n fits plane k (unit normal m_k, offset d_k: m_k . x + d_k = 0) when
    |m_k . p + d_k| <= ``max_distance`` + ``distance_per_sq_range`` * p_z^2 and the angle between n and
    +-m_k is <= ``max_angle``.

    Args:
        points: Points [m], shape (H, W), vec3; NaN marks invalid.
        normals: Unit normals of every ``normal_stride``-th pixel along each axis (pixel (i, j) takes
            the normal at (i // normal_stride, j // normal_stride)), shape
            ``sampled_shape((H, W), normal_stride)``, vec3; NaN marks invalid.
        plane_normals: Unit plane normals, shape (P,), vec3; the first ``MAX_PLANES`` (8) are tested.
        plane_offsets: Plane offsets d [m], shape (P,), float32.
        max_distance: Inlier distance bound at zero range [m].
        max_angle: Inlier normal-angle bound [rad].
        distance_per_sq_range: Growth of the distance bound with squared depth [1/m].
        plane_count: Number of valid planes, shape (1,), int32, on the device (for lists filled on the
            device); None means all P.
        normal_stride: Sampling of ``normals`` [px] (>= 1).
        out: Buffer, shape (H, W), int32.

    Returns:
        Plane index per pixel (-1: none or invalid), shape (H, W), int32, on ``points.device``; ties go to
        the later plane. Allocates only when ``out`` is None (and ``plane_count`` when None).
    """
    dims: dict[str, int] = {}
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3)
    device = points.device
    if normal_stride < 1:
        raise KernelError(f"normal_stride: expected >= 1, got {normal_stride}")
    check_array("normals", normals, shape=sampled_shape(points.shape, normal_stride), dtype=wp.vec3, device=device)
    check_array("plane_normals", plane_normals, shape=("P",), dtype=wp.vec3, device=device, bindings=dims)
    check_array("plane_offsets", plane_offsets, shape=("P",), dtype=wp.float32, device=device, bindings=dims)
    if plane_count is None:
        if plane_normals.shape[0] > MAX_PLANES:
            raise KernelError(f"plane_normals: at most {MAX_PLANES} planes, got {plane_normals.shape[0]}")
        plane_count = wp.array([plane_normals.shape[0]], dtype=wp.int32, device=device)
    check_array("plane_count", plane_count, shape=(1,), dtype=wp.int32, device=device)
    if max_distance < 0.0 or distance_per_sq_range < 0.0 or not 0.0 <= max_angle <= math.pi / 2:
        raise KernelError(f"expected max_distance >= 0 and 0 <= max_angle <= pi/2, got {max_distance}, {max_angle}")
    out = output_array("out", out, points.shape, wp.int32, device)
    span = row_span(device, points.shape[1])
    wp.launch(_label_planes_kernel, dim=span_dim(*points.shape, span),
              inputs=[points, normals, plane_normals, plane_offsets, plane_count, float(max_distance),
                      float(distance_per_sq_range), math.cos(max_angle), int(normal_stride), span],
              outputs=[out], device=device)
    return out
