"""Per-pixel plane membership: which of several planes a point fits, by distance and normal angle."""

import math

import warp as wp

from ._checks import check_array, output_array
from ._fixed import AREA_SCALE, area_to_fixed, from_fixed
from ._launch import row_span, run_span, span_dim, span_first
from ._storage import ArrayGroup
from .errors import KernelError
from .normals import sampled_shape

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated


MAX_PLANES = wp.constant(8)
"""Planes ``best_plane`` tests at most: its loop is unrolled to this bound (guarded by the count),
which on the CPU tests a plane in about two thirds of the time a counted loop takes."""


@wp.func
def best_plane(p: wp.vec3, n: wp.vec3, plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
               plane_count: int, max_distance: float, distance_per_sq_range: float, min_cos: float) -> int:
    """Index of the nearest of the first ``min(plane_count, MAX_PLANES)`` planes within the distance
    bound of the point p, if the normal n agrees with it, else -1 (see ``label_planes``)."""
    count = wp.min(plane_count, plane_normals.shape[0])
    best = int(-1)
    best_distance = max_distance + distance_per_sq_range * p[2] * p[2]
    # selects rather than branches: which plane wins changes from pixel to pixel in depth noise,
    # and NaN in p fails every comparison, so invalid pixels stay -1
    for k in range(MAX_PLANES):
        if k < count:
            distance = wp.abs(wp.dot(plane_normals[k], p) + plane_offsets[k])
            fits = distance <= best_distance
            best = wp.where(fits, k, best)
            best_distance = wp.where(fits, distance, best_distance)
    # the normal decides only for the nearest plane (a plane's normal may point either way, normals
    # face the camera); NaN fails
    if best >= 0 and not wp.abs(wp.dot(plane_normals[best], n)) >= min_cos:
        best = -1
    return best


NO_COLUMN = 1 << 30
"""``row_first`` of a row without inliers: past any image column."""


class PlaneCoverage:
    """Per-plane statistics of a plane label image, filled by ``label_planes`` as it labels.

    Args:
        shape: Image size (H, W) [px].
        planes: Capacity P of the plane list.
        device: Warp device.

    Attributes:
        counts: Inlier pixels of each plane [px], shape (P,), int32.
        areas: Inlier area of each plane, measured on the plane [m^2], shape (P,), float32; summed as
            ``area_steps``, fixed point (``AREA_SCALE``), so it is the same in every run.
        row_first, row_last: First and last inlier column of each plane in every row [px], shape
            (P, H), int32; ``NO_COLUMN`` and -1 in rows without inliers.
        column_last: Last inlier row of each plane in every column [px], shape (P, W), int32; -1 in
            columns without inliers.
    """

    def __init__(self, shape: tuple[int, int], planes: int, device):
        self.shape = shape
        self.device = wp.get_device(device)
        self.areas = wp.zeros(planes, dtype=wp.float32, device=device)
        # grouped by the value they start from: three memsets a frame instead of five
        self._sums = ArrayGroup(device, [((planes,), wp.int32), ((planes,), wp.int64)])
        self.counts, self.area_steps = self._sums.arrays
        self.row_first = wp.zeros((planes, shape[0]), dtype=wp.int32, device=device)
        self._lasts = ArrayGroup(device, [((planes, shape[0]), wp.int32), ((planes, shape[1]), wp.int32)])
        self.row_last, self.column_last = self._lasts.arrays

    def reset(self) -> None:
        """Empty every statistic (queued on the device)."""
        self._sums.zero_()
        self.row_first.fill_(NO_COLUMN)
        self._lasts.fill_(-1)


@wp.func
def pixel_ray(k: wp.vec4, row: int, column: float) -> wp.vec3:
    """Unnormalised ray r = ((u - cx) / fx, (v - cy) / fy, 1) through column u (fractional for pixel
    edges) of row v; a point at depth z on it is z * r."""
    return wp.vec3((column - k[2]) / k[0], (float(row) - k[3]) / k[1], 1.0)


@wp.func
def run_area(c0: float, c1: float, length: float, d: float, k: wp.vec4) -> float:
    """Area [m^2] a run of ``length`` pixels of a row covers on a plane at distance d, where c = |n . r|
    of the plane normal n and the unnormalised rays r = ((u - cx) / fx, (v - cy) / fy, 1) is c0 and c1
    at the run's two outer pixel edges (0 when either is ~0: the plane seen edge-on).

    A pixel covers d^2 / (fx fy c^3); c is linear in u along the row, so the run's area is that
    integral in closed form, with 1 / c0^2 - 1 / c1^2 = (c1 - c0)(c1 + c0) / (c0 c1)^2 to stay exact
    for nearly constant c.
    """
    if c0 <= 1.0e-6 or c1 <= 1.0e-6:
        return 0.0
    return d * d / k[1] * length * (c0 + c1) / (2.0 * k[0] * c0 * c0 * c1 * c1)


@wp.func
def _add_run(plane: int, row: int, first: int, last: int, plane_normals: wp.array[wp.vec3],
             plane_offsets: wp.array[float], k: wp.vec4, counts: wp.array[wp.int32], areas: wp.array[wp.int64],
             row_first: wp.array2d[wp.int32], row_last: wp.array2d[wp.int32]):
    """Fold a run of one plane's pixels, columns first..last of a row, into the plane's statistics."""
    if plane < 0:
        return
    wp.atomic_add(counts, plane, last - first + 1)
    wp.atomic_min(row_first, plane, row, first)
    wp.atomic_max(row_last, plane, row, last)
    n = plane_normals[plane]
    c0 = wp.abs(wp.dot(n, pixel_ray(k, row, float(first) - 0.5)))
    c1 = wp.abs(wp.dot(n, pixel_ray(k, row, float(last) + 0.5)))
    wp.atomic_add(areas, plane, area_to_fixed(run_area(c0, c1, float(last - first + 1), plane_offsets[plane], k)))


@wp.kernel
def _label_planes_kernel(points: wp.array2d[wp.vec3], normals: wp.array2d[wp.vec3],
                         plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
                         plane_count: wp.array[wp.int32], max_distance: float, distance_per_sq_range: float,
                         min_cos: float, normal_stride: int, k: wp.vec4, cover: int, span: int,
                         labels_out: wp.array2d[wp.int32], counts: wp.array[wp.int32], areas: wp.array[wp.int64],
                         row_first: wp.array2d[wp.int32], row_last: wp.array2d[wp.int32],
                         column_last: wp.array2d[wp.int32]):
    i, s = wp.tid()
    count = plane_count[0]
    ni = i / normal_stride
    j0 = span_first(s, span)
    j1 = wp.min(j0 + span, points.shape[1])
    # the normal's column advances every normal_stride pixels (counted: an integer division per
    # pixel would cost more than the test)
    nj = j0 / normal_stride
    phase = j0 - nj * normal_stride
    # coverage: runs of one plane along the row, one set of atomics per run
    run = int(-1)
    run_first = j0
    j = j0 - 1
    while j + 1 < j1:
        j += 1
        label = best_plane(points[i, j], normals[ni, nj], plane_normals, plane_offsets, count, max_distance,
                           distance_per_sq_range, min_cos)
        labels_out[i, j] = label
        phase += 1
        if phase == normal_stride:
            phase = 0
            nj += 1
        if cover == 0:
            continue
        if label != run:
            _add_run(run, i, run_first, j - 1, plane_normals, plane_offsets, k, counts, areas, row_first, row_last)
            run = label
            run_first = j
        if label >= 0:
            wp.atomic_max(column_last, label, j, i)
    if cover != 0:
        _add_run(run, i, run_first, j1 - 1, plane_normals, plane_offsets, k, counts, areas, row_first, row_last)


@wp.kernel
def _areas_from_steps_kernel(steps: wp.array[wp.int64], areas_out: wp.array[float]):
    p = wp.tid()
    areas_out[p] = float(from_fixed(steps[p], AREA_SCALE))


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
    k: wp.vec4 | None = None,
    coverage: PlaneCoverage | None = None,
    out: wp.array | None = None,
) -> wp.array:
    """Label each pixel with the plane it fits, or -1; optionally gather each plane's coverage in the
    same pass.

    A point p with normal n fits plane k (unit normal m_k, offset d_k: m_k . x + d_k = 0) when k is
    the nearest plane, |m_k . p + d_k| <= ``max_distance`` + ``distance_per_sq_range`` * p_z^2, and the
    angle between n and +-m_k is <= ``max_angle``. Where two planes meet, a point takes the nearer one
    or none, never the farther: so the normal is tested once per pixel, not once per plane.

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
        k: Pinhole intrinsics (fx, fy, cx, cy) [px]; needed with ``coverage`` (pixel areas).
        coverage: ``PlaneCoverage`` for this image size and P planes, reset and filled here.
        out: Buffer, shape (H, W), int32.

    Returns:
        Plane index per pixel (-1: none or invalid), shape (H, W), int32, on ``points.device``; distance
        ties go to the later plane. Allocates only when ``out`` is None (and ``plane_count`` when None).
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
    if coverage is None:
        cover = 0
        stats = PlaneCoverage((1, 1), 1, device)  # unused placeholders
        k = wp.vec4(1.0, 1.0, 0.0, 0.0)
    else:
        if k is None:
            raise KernelError("k: the intrinsics are needed for the coverage's areas")
        if coverage.shape != points.shape or coverage.counts.shape != plane_normals.shape or coverage.device != device:
            raise KernelError(f"coverage: expected shape {points.shape} and {plane_normals.shape[0]} planes "
                              f"on {device}")
        cover = 1
        stats = coverage
        stats.reset()
    # with the coverage, a run of pixels per CUDA thread folds each run of one plane in once: a thread per
    # pixel queued every pixel's atomics on the same few planes' sums (0.25 ms of an H200 at 640x480)
    span = (run_span if cover else row_span)(device, points.shape[1])
    wp.launch(_label_planes_kernel, dim=span_dim(*points.shape, span),
              inputs=[points, normals, plane_normals, plane_offsets, plane_count, float(max_distance),
                      float(distance_per_sq_range), math.cos(max_angle), int(normal_stride), k, cover, span],
              outputs=[out, stats.counts, stats.area_steps, stats.row_first, stats.row_last, stats.column_last],
              device=device)
    if cover:
        wp.launch(_areas_from_steps_kernel, dim=stats.areas.shape, inputs=[stats.area_steps], outputs=[stats.areas],
                  device=device)
    return out
