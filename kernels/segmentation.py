"""Plane detection in an organized cloud, all on the device (PolyLidar3D-class planes, GPU-friendly).

Steps, each a kernel over pixels or over histogram bins:

1. histogram of the normals on the sphere (octahedral map of the camera-facing hemisphere, so
   normals facing the camera fall in one continuous diamond of the square grid);
2. dominant normals: local maxima of the 3x3-smoothed histogram, refined to the mean normal of the
   pixels within an angle of each peak;
3. per dominant normal, a histogram of plane offsets d = -n . p over its pixels; each local maximum
   is a plane candidate (n, d), so parallel planes (floor, step treads, box tops) separate;
4. the candidates, sorted by support, are refitted by least squares over their inliers (covariance
   of the inliers, smallest eigenvector), each point weighted by 1 / z^4, the inverse of a D4xx's
   depth variance, so the accurate near floor sets the plane;
5. every pixel is labelled with the plane it fits (``label_planes``).

Every list is fixed-capacity and lives on the device; nothing returns to the host mid-frame. The
sums behind the refined normals and the fits are fixed-point integers (``_fixed``): the same planes
to the last bit in every run, whatever order CUDA's threads add in.
"""

import math

import warp as wp

from ._checks import check_array
from ._fixed import MOMENT_SCALE, UNIT_SCALE, from_fixed, to_fixed64
from ._floats import is_nan
from ._launch import row_span, run_span, span_dim, span_first
from ._storage import ArrayGroup
from .errors import KernelError
from .normals import sampled_shape
from .planes import MAX_PLANES, PlaneCoverage, best_plane, label_planes

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated



@wp.func
def _octahedral_fold(x: float, y: float) -> wp.vec2:
    """Reflect a point between the outer triangles and the centre diamond of the octahedral square
    (the fold is its own inverse)."""
    sx = float(1.0)
    if x < 0.0:
        sx = -1.0
    sy = float(1.0)
    if y < 0.0:
        sy = -1.0
    return wp.vec2((1.0 - wp.abs(y)) * sx, (1.0 - wp.abs(x)) * sy)


@wp.func
def _octahedral_xy(n: wp.vec3) -> wp.vec2:
    """Map a unit vector to [-1, 1]^2; -z (facing the camera) maps inside the centre diamond."""
    m = wp.vec3(n[0], n[1], -n[2])
    s = wp.abs(m[0]) + wp.abs(m[1]) + wp.abs(m[2])
    xy = wp.vec2(m[0] / s, m[1] / s)
    if m[2] < 0.0:
        xy = _octahedral_fold(xy[0], xy[1])
    return xy


@wp.func
def _octahedral_normal(x: float, y: float) -> wp.vec3:
    """Inverse of ``_octahedral_xy``."""
    z = 1.0 - wp.abs(x) - wp.abs(y)
    xy = wp.vec2(x, y)
    if z < 0.0:
        xy = _octahedral_fold(x, y)
    m = wp.normalize(wp.vec3(xy[0], xy[1], z))
    return wp.vec3(m[0], m[1], -m[2])


@wp.func
def _fits_sample(p: wp.vec3, n: wp.vec3, fit_range: float) -> bool:
    """Whether a sample finds and fits planes: it has a normal (so also a point) nearer than fit_range."""
    return not is_nan(n[0]) and p[2] <= fit_range


@wp.kernel
def _normal_histogram_kernel(points: wp.array2d[wp.vec3], normals: wp.array2d[wp.vec3], fit_range: float,
                             stride: int, span: int, bins: int, hist_out: wp.array2d[wp.int32]):
    si, s = wp.tid()
    i = si * stride
    sj0 = span_first(s, span)
    sj = sj0 - 1
    while sj + 1 < wp.min(sj0 + span, normals.shape[1]):
        sj += 1
        j = sj * stride
        n = normals[si, sj]
        if not _fits_sample(points[i, j], n, fit_range):
            continue
        xy = _octahedral_xy(n)
        bu = wp.clamp(int((xy[0] * 0.5 + 0.5) * float(bins)), 0, bins - 1)
        bv = wp.clamp(int((xy[1] * 0.5 + 0.5) * float(bins)), 0, bins - 1)
        wp.atomic_add(hist_out, bv, bu, 1)


@wp.kernel
def _smooth3_kernel(hist: wp.array2d[wp.int32], smooth_out: wp.array2d[wp.int32]):
    i, j = wp.tid()
    total = int(0)
    for di in range(-1, 2):
        for dj in range(-1, 2):
            ii = i + di
            jj = j + dj
            if ii >= 0 and ii < hist.shape[0] and jj >= 0 and jj < hist.shape[1]:
                total += hist[ii, jj]
    smooth_out[i, j] = total


@wp.kernel
def _normal_peaks_kernel(smooth: wp.array2d[wp.int32], min_count: int, peak_normals_out: wp.array[wp.vec3],
                         peak_support_out: wp.array[wp.int32], peak_count_out: wp.array[wp.int32]):
    i, j = wp.tid()
    c = smooth[i, j]
    if c < min_count:
        return
    for di in range(-1, 2):
        for dj in range(-1, 2):
            ii = i + di
            jj = j + dj
            if ii >= 0 and ii < smooth.shape[0] and jj >= 0 and jj < smooth.shape[1] and (di != 0 or dj != 0):
                other = smooth[ii, jj]
                # strict maximum, ties broken towards the lower raster index so a flat top gives one peak
                if other > c or (other == c and ii * smooth.shape[1] + jj < i * smooth.shape[1] + j):
                    return
    slot = wp.atomic_add(peak_count_out, 0, 1)
    if slot < peak_normals_out.shape[0]:
        bins = float(smooth.shape[0])
        peak_normals_out[slot] = _octahedral_normal((float(j) + 0.5) / bins * 2.0 - 1.0,
                                                    (float(i) + 0.5) / bins * 2.0 - 1.0)
        peak_support_out[slot] = c


@wp.kernel
def _peak_normal_sums_kernel(points: wp.array2d[wp.vec3], normals: wp.array2d[wp.vec3], fit_range: float,
                             stride: int, span: int, peak_normals: wp.array[wp.vec3], peak_count: wp.array[wp.int32],
                             min_cos: float, sums_out: wp.array2d[wp.int64]):
    # a run of samples nearest one peak along the span is summed in float64, in the span's order, and
    # added to the peak's slots once as fixed-point integers (as the plane moments)
    si, s = wp.tid()
    i = si * stride
    count = wp.min(peak_count[0], peak_normals.shape[0])
    run = int(-1)
    run_sum = wp.vec3d()
    sj0 = span_first(s, span)
    sj = sj0 - 1
    while sj + 1 < wp.min(sj0 + span, normals.shape[1]):
        sj += 1
        j = sj * stride
        n = normals[si, sj]
        if not _fits_sample(points[i, j], n, fit_range):
            continue
        best = int(-1)
        best_cos = min_cos
        k = int(-1)
        while k + 1 < count:
            k += 1
            c = wp.dot(n, peak_normals[k])
            if c >= best_cos:
                best = k
                best_cos = c
        if best < 0:
            continue
        if best != run:
            if run >= 0:
                _add_unit_sum(run, run_sum, sums_out)
            run = best
            run_sum = wp.vec3d()
        run_sum += wp.vec3d(n)
    if run >= 0:
        _add_unit_sum(run, run_sum, sums_out)


@wp.func
def _add_unit_sum(k: int, total: wp.vec3d, sums_out: wp.array2d[wp.int64]):
    for axis in range(3):
        wp.atomic_add(sums_out, k, axis, to_fixed64(total[axis], UNIT_SCALE))


@wp.kernel
def _normalize_peaks_kernel(sums: wp.array2d[wp.int64], peak_count: wp.array[wp.int32],
                            peak_normals: wp.array[wp.vec3]):
    k = wp.tid()
    total = wp.vec3(float(from_fixed(sums[k, 0], UNIT_SCALE)), float(from_fixed(sums[k, 1], UNIT_SCALE)),
                    float(from_fixed(sums[k, 2], UNIT_SCALE)))
    if k < peak_count[0] and wp.length(total) > 0.0:
        peak_normals[k] = wp.normalize(total)


@wp.kernel
def _offset_histogram_kernel(points: wp.array2d[wp.vec3], normals: wp.array2d[wp.vec3], fit_range: float,
                             stride: int, span: int, peak_normals: wp.array[wp.vec3], peak_count: wp.array[wp.int32],
                             min_cos: float, bin_size: float, hist_out: wp.array2d[wp.int32]):
    si, s = wp.tid()
    i = si * stride
    count = wp.min(peak_count[0], peak_normals.shape[0])
    inv_bin = 1.0 / bin_size
    sj0 = span_first(s, span)
    sj = sj0 - 1
    while sj + 1 < wp.min(sj0 + span, normals.shape[1]):
        sj += 1
        j = sj * stride
        n = normals[si, sj]
        p = points[i, j]
        if not _fits_sample(p, n, fit_range):
            continue
        k = int(-1)
        while k + 1 < count:
            k += 1
            m = peak_normals[k]
            if wp.dot(n, m) >= min_cos:
                b = int(-wp.dot(m, p) * inv_bin)  # normals face the camera, so d = -m . p > 0
                if b >= 0 and b < hist_out.shape[1]:
                    wp.atomic_add(hist_out, k, b, 1)


@wp.kernel
def _offset_peaks_kernel(hist: wp.array2d[wp.int32], peak_normals: wp.array[wp.vec3],
                         peak_count: wp.array[wp.int32], min_count: int, bin_size: float,
                         plane_normals_out: wp.array[wp.vec3], plane_offsets_out: wp.array[float],
                         plane_support_out: wp.array[wp.int32], plane_count_out: wp.array[wp.int32]):
    k, b = wp.tid()
    if k >= wp.min(peak_count[0], peak_normals.shape[0]):
        return
    bins = hist.shape[1]
    # support of a 3-bin window: a plane's offsets straddle bin edges
    c = hist[k, b]
    if b > 0:
        c += hist[k, b - 1]
    if b + 1 < bins:
        c += hist[k, b + 1]
    if c < min_count:
        return
    for db in range(-2, 3):
        bb = b + db
        if db != 0 and bb >= 0 and bb < bins:
            o = hist[k, bb]
            if bb > 0:
                o += hist[k, bb - 1]
            if bb + 1 < bins:
                o += hist[k, bb + 1]
            if o > c or (o == c and bb < b):
                return
    # offset: count-weighted centre of the 3-bin window
    weighted = float(0.0)
    total = float(0.0)
    for db in range(-1, 2):
        bb = b + db
        if bb >= 0 and bb < bins:
            weighted += float(hist[k, bb]) * (float(bb) + 0.5) * bin_size
            total += float(hist[k, bb])
    slot = wp.atomic_add(plane_count_out, 0, 1)
    if slot < plane_normals_out.shape[0]:
        plane_normals_out[slot] = peak_normals[k]
        plane_offsets_out[slot] = weighted / total
        plane_support_out[slot] = c


@wp.func
def _ranks_before(support_a: int, offset_a: float, normal_a: wp.vec3, support_b: int, offset_b: float,
                  normal_b: wp.vec3) -> bool:
    # a total order: more support first, then the nearer plane, then the normal's components. Planes
    # arrive in the order threads found them, which a GPU does not fix; on a tie in support the
    # order decided which of two near-duplicates survived, and plane heights differed by 1 cm between
    # machines.
    if support_a != support_b:
        return support_a > support_b
    if offset_a != offset_b:
        return offset_a < offset_b
    if normal_a[0] != normal_b[0]:
        return normal_a[0] < normal_b[0]
    if normal_a[1] != normal_b[1]:
        return normal_a[1] < normal_b[1]
    return normal_a[2] < normal_b[2]


@wp.kernel
def _sort_planes_kernel(plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
                        plane_support: wp.array[wp.int32], plane_count: wp.array[wp.int32], max_planes: int,
                        merge_cos: float, merge_distance: float):
    # one thread: insertion sort of a short list by support, descending (``_ranks_before``); then drop
    # planes that repeat a better-supported one (a dominant normal split over neighbouring bins), then truncate
    n = wp.min(plane_count[0], plane_normals.shape[0])
    for a in range(1, n):
        b = a
        while b > 0 and _ranks_before(plane_support[b], plane_offsets[b], plane_normals[b], plane_support[b - 1],
                                      plane_offsets[b - 1], plane_normals[b - 1]):
            tn = plane_normals[b]
            plane_normals[b] = plane_normals[b - 1]
            plane_normals[b - 1] = tn
            to = plane_offsets[b]
            plane_offsets[b] = plane_offsets[b - 1]
            plane_offsets[b - 1] = to
            ts = plane_support[b]
            plane_support[b] = plane_support[b - 1]
            plane_support[b - 1] = ts
            b -= 1
    kept = int(0)
    for a in range(n):
        duplicate = bool(False)
        for b in range(kept):
            if wp.dot(plane_normals[a], plane_normals[b]) >= merge_cos and wp.abs(plane_offsets[a] - plane_offsets[b]) <= merge_distance:
                duplicate = True
        if not duplicate and kept < max_planes:
            plane_normals[kept] = plane_normals[a]
            plane_offsets[kept] = plane_offsets[a]
            plane_support[kept] = plane_support[a]
            kept += 1
    plane_count[0] = kept


@wp.func
def _add_moments(k: int, count: int, w: wp.float64, qw: wp.vec3d, qqw: wp.mat33d, count_out: wp.array[wp.int32],
                 weight_out: wp.array[wp.int64], sum_out: wp.array2d[wp.int64], outer_out: wp.array2d[wp.int64]):
    """Add a run's moments to plane k's slots as fixed-point integers (``MOMENT_SCALE``; ``outer_out``:
    the upper triangle of sum w q q^T, row by row)."""
    wp.atomic_add(count_out, k, count)
    wp.atomic_add(weight_out, k, to_fixed64(w, MOMENT_SCALE))
    m = int(0)
    for a in range(3):
        wp.atomic_add(sum_out, k, a, to_fixed64(qw[a], MOMENT_SCALE))
        for b in range(a, 3):
            wp.atomic_add(outer_out, k, m, to_fixed64(qqw[a, b], MOMENT_SCALE))
            m += 1


@wp.kernel
def _plane_moments_kernel(points: wp.array2d[wp.vec3], normals: wp.array2d[wp.vec3], fit_range: float,
                          stride: int, span: int, plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
                          plane_count: wp.array[wp.int32], max_distance: float, distance_per_sq_range: float,
                          min_cos: float, count_out: wp.array[wp.int32], weight_out: wp.array[wp.int64],
                          sum_out: wp.array2d[wp.int64], outer_out: wp.array2d[wp.int64]):
    # a run of samples on one plane along the span is summed here, in float64 and in the span's fixed
    # order, and added to the plane's slots once as fixed-point integers: the same sums in every run
    si, s = wp.tid()
    i = si * stride
    run = int(-1)
    count = int(0)
    w_sum = wp.float64(0.0)
    qw = wp.vec3d()
    qqw = wp.mat33d()
    sj0 = span_first(s, span)
    sj = sj0 - 1
    while sj + 1 < wp.min(sj0 + span, normals.shape[1]):
        sj += 1
        j = sj * stride
        p = points[i, j]
        n = normals[si, sj]
        if not _fits_sample(p, n, fit_range):
            continue
        # each sample finds its plane here, so refits need no full-resolution labelling
        k = best_plane(p, n, plane_normals, plane_offsets, plane_count[0], max_distance,
                       distance_per_sq_range, min_cos)
        if k < 0:
            continue
        if k != run:
            if count > 0:
                _add_moments(run, count, w_sum, qw, qqw, count_out, weight_out, sum_out, outer_out)
            run = k
            count = 0
            w_sum = wp.float64(0.0)
            qw = wp.vec3d()
            qqw = wp.mat33d()
        # D4xx depth noise grows with z^2, so its variance with z^4: weight points by 1 / z^4
        z2 = wp.max(p[2] * p[2], 0.01)
        w = wp.float64(1.0 / (z2 * z2))
        # centre on the plane's foot point so the moments keep their precision
        q = wp.vec3d(p + plane_normals[k] * plane_offsets[k])
        count += 1
        w_sum += w
        qw += q * w
        qqw += wp.outer(q, q) * w
    if count > 0:
        _add_moments(run, count, w_sum, qw, qqw, count_out, weight_out, sum_out, outer_out)


@wp.kernel
def _refit_planes_kernel(count: wp.array[wp.int32], weight: wp.array[wp.int64], sums: wp.array2d[wp.int64],
                         outer: wp.array2d[wp.int64], sample_area: int, plane_count: wp.array[wp.int32],
                         plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
                         plane_support: wp.array[wp.int32]):
    k = wp.tid()
    if k >= plane_count[0]:
        return
    plane_support[k] = count[k] * sample_area
    if count[k] < 3:
        return
    # the covariance in float64: the moments are exact, and E[q q^T] - E[q] E[q]^T cancels digits
    total = from_fixed(weight[k], MOMENT_SCALE)
    mx = from_fixed(sums[k, 0], MOMENT_SCALE) / total
    my = from_fixed(sums[k, 1], MOMENT_SCALE) / total
    mz = from_fixed(sums[k, 2], MOMENT_SCALE) / total
    xx = float(from_fixed(outer[k, 0], MOMENT_SCALE) / total - mx * mx)
    xy = float(from_fixed(outer[k, 1], MOMENT_SCALE) / total - mx * my)
    xz = float(from_fixed(outer[k, 2], MOMENT_SCALE) / total - mx * mz)
    yy = float(from_fixed(outer[k, 3], MOMENT_SCALE) / total - my * my)
    yz = float(from_fixed(outer[k, 4], MOMENT_SCALE) / total - my * mz)
    zz = float(from_fixed(outer[k, 5], MOMENT_SCALE) / total - mz * mz)
    cov = wp.mat33(xx, xy, xz, xy, yy, yz, xz, yz, zz)
    mean = wp.vec3(float(mx), float(my), float(mz))
    q, d = wp.eig3(cov)
    smallest = int(0)
    if d[1] < d[smallest]:
        smallest = 1
    if d[2] < d[smallest]:
        smallest = 2
    normal = wp.vec3(q[0, smallest], q[1, smallest], q[2, smallest])
    if wp.dot(normal, plane_normals[k]) < 0.0:
        normal = -normal
    centroid = mean - plane_normals[k] * plane_offsets[k]  # back from the foot-point frame
    plane_normals[k] = normal
    plane_offsets[k] = -wp.dot(normal, centroid)


class PlaneBuffers:
    """Fixed-capacity device buffers of ``detect_planes``, allocated once per image size.

    Args:
        shape: Image size (H, W) [px].
        device: Warp device.
        normal_bins: Octahedral histogram side (bins per axis).
        offset_bins: Offset histogram length per dominant normal.
        max_normals: Capacity of the dominant-normal list.
        max_planes: Planes kept per frame (1..``MAX_PLANES``).
    """

    def __init__(self, shape: tuple[int, int], device, *, normal_bins: int = 40, offset_bins: int = 256,
                 max_normals: int = 8, max_planes: int = 8):
        if not 1 <= max_planes <= MAX_PLANES:
            raise KernelError(f"max_planes: expected 1..{MAX_PLANES}, got {max_planes}")
        self.shape = shape
        self.device = wp.get_device(device)
        self.max_planes = max_planes
        cap = max(max_planes * max_normals, max_planes)
        # what each frame starts from zero, cleared by one memset (peak_sums: fixed point, UNIT_SCALE)
        self.sums = ArrayGroup(device, [((normal_bins, normal_bins), wp.int32), ((1,), wp.int32),
                                        ((max_normals, 3), wp.int64), ((max_normals, offset_bins), wp.int32),
                                        ((1,), wp.int32)])
        self.normal_hist, self.peak_count, self.peak_sums, self.offset_hist, self.count = self.sums.arrays
        self.normal_smooth = wp.zeros_like(self.normal_hist)
        self.peak_normals = wp.zeros(max_normals, dtype=wp.vec3, device=device)
        self.peak_support = wp.zeros(max_normals, dtype=wp.int32, device=device)
        self.normals = wp.zeros(cap, dtype=wp.vec3, device=device)
        self.offsets = wp.zeros(cap, dtype=wp.float32, device=device)
        self.support = wp.zeros(cap, dtype=wp.int32, device=device)
        # what each refit starts from zero: the inlier counts and, fixed point (MOMENT_SCALE), the weights,
        # the weighted sums and the upper triangle of the outer products
        self.moments = ArrayGroup(device, [((cap,), wp.int32), ((cap,), wp.int64), ((cap, 3), wp.int64),
                                           ((cap, 6), wp.int64)])
        self.moment_count, self.moment_weight, self.moment_sum, self.moment_outer = self.moments.arrays
        self.labels = wp.zeros(shape, dtype=wp.int32, device=device)
        self.coverage = PlaneCoverage(shape, cap, device)


def detect_planes(
    points: wp.array,
    normals: wp.array,
    buffers: PlaneBuffers,
    *,
    k: wp.vec4,
    normal_angle: float,
    inlier_angle: float,
    inlier_distance: float,
    inlier_distance_per_sq_range: float,
    min_plane_pixels: int,
    offset_bin_size: float,
    merge_distance: float,
    fit_range: float,
    refit_iterations: int = 1,
    sample_stride: int = 1,
) -> PlaneBuffers:
    """Find up to ``buffers.max_planes`` planes, label every pixel with its plane and measure each
    plane's coverage.

    Args:
        points: Points [m] in the optical frame, shape (H, W), vec3; NaN marks invalid.
        normals: Unit normals facing the camera on the sample grid (``normals_from_points`` with the
            same ``sample_stride``), shape ``sampled_shape((H, W), sample_stride)``, vec3; NaN marks invalid.
        k: Pinhole intrinsics (fx, fy, cx, cy) [px], for the planes' areas.
        buffers: Preallocated ``PlaneBuffers`` for this image size and device.
        normal_angle: Angle between a pixel's normal and a dominant normal for clustering, and
            between two candidates that are the same plane [rad].
        inlier_angle: Angle between a pixel's normal and its plane's normal for inlier labelling
            [rad]; wider than ``normal_angle`` since far-range normals are noisy and the distance
            bound does the real work.
        inlier_distance: Point-to-plane distance bound at zero range [m].
        inlier_distance_per_sq_range: Growth of the bound with squared depth [1/m] (D4xx noise grows
            with z^2).
        min_plane_pixels: Support below which a peak is not a plane [px].
        offset_bin_size: Offset histogram resolution [m].
        merge_distance: Candidates within ``normal_angle`` and this offset difference [m] of a
            better-supported one are the same plane and are dropped.
        fit_range: Only points nearer than this depth [m] find and fit planes; every point is labelled.
        refit_iterations: Least-squares refits, each followed by relabelling.
        sample_stride: Histograms and fits read every ``sample_stride``-th pixel along each axis (a
            plane of thousands of pixels is found and fitted as well from a quarter of them);
            labelling reads every pixel. Supports are then estimates [px].

    Returns:
        ``buffers``, filled in on the device: ``normals``/``offsets`` (n . p + d = 0, n towards the
        camera, so d is the camera's distance to the plane [m]) and ``support`` (estimated inliers
        within ``fit_range`` [px]) of the first ``count[0]`` planes sorted by support, ``labels``
        (plane per pixel, -1 none) and ``coverage`` (``PlaneCoverage`` of ``labels``).
    """
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3)
    device = points.device
    if sample_stride < 1:
        raise KernelError(f"sample_stride: expected >= 1, got {sample_stride}")
    check_array("normals", normals, shape=sampled_shape(points.shape, sample_stride), dtype=wp.vec3, device=device)
    if buffers.shape != points.shape or buffers.device != device:
        raise KernelError(f"buffers: expected shape {points.shape} on {device}, got {buffers.shape} on {buffers.device}")
    if not (0.0 < normal_angle < math.pi / 2 and 0.0 < inlier_angle <= math.pi / 2) or min_plane_pixels < 1 \
            or offset_bin_size <= 0.0 or sample_stride < 1:
        raise KernelError("expected 0 < normal_angle, inlier_angle < pi/2, min_plane_pixels >= 1, offset_bin_size > 0, "
                          "sample_stride >= 1")
    b = buffers
    min_cos = math.cos(normal_angle)
    bins = b.normal_hist.shape[0]
    b.sums.zero_()
    fit_range = float(fit_range)
    span = row_span(device, normals.shape[1])
    sampled = span_dim(*normals.shape, span)
    min_samples = max(1, min_plane_pixels // (sample_stride * sample_stride))
    moment_span = run_span(device, normals.shape[1])  # the kernels that sum into a few slots per plane
    wp.launch(_normal_histogram_kernel, dim=sampled, inputs=[points, normals, fit_range, sample_stride, span, bins],
              outputs=[b.normal_hist], device=device)
    wp.launch(_smooth3_kernel, dim=b.normal_hist.shape, inputs=[b.normal_hist], outputs=[b.normal_smooth], device=device)
    wp.launch(_normal_peaks_kernel, dim=b.normal_hist.shape, inputs=[b.normal_smooth, min_samples],
              outputs=[b.peak_normals, b.peak_support, b.peak_count], device=device)
    wp.launch(_peak_normal_sums_kernel, dim=span_dim(*normals.shape, moment_span),
              inputs=[points, normals, fit_range, sample_stride, moment_span, b.peak_normals, b.peak_count, min_cos],
              outputs=[b.peak_sums], device=device)
    wp.launch(_normalize_peaks_kernel, dim=b.peak_normals.shape[0], inputs=[b.peak_sums, b.peak_count],
              outputs=[b.peak_normals], device=device)
    wp.launch(_offset_histogram_kernel, dim=sampled,
              inputs=[points, normals, fit_range, sample_stride, span, b.peak_normals, b.peak_count, min_cos,
                      float(offset_bin_size)],
              outputs=[b.offset_hist], device=device)
    wp.launch(_offset_peaks_kernel, dim=b.offset_hist.shape,
              inputs=[b.offset_hist, b.peak_normals, b.peak_count, min_samples, float(offset_bin_size)],
              outputs=[b.normals, b.offsets, b.support, b.count], device=device)
    wp.launch(_sort_planes_kernel, dim=1,
              inputs=[b.normals, b.offsets, b.support, b.count, b.max_planes, min_cos, float(merge_distance)],
              outputs=[], device=device)
    inlier_cos = math.cos(inlier_angle)
    for _ in range(refit_iterations):
        b.moments.zero_()
        wp.launch(_plane_moments_kernel, dim=span_dim(*normals.shape, moment_span),
                  inputs=[points, normals, fit_range, sample_stride, moment_span, b.normals, b.offsets, b.count,
                          float(inlier_distance), float(inlier_distance_per_sq_range), inlier_cos],
                  outputs=[b.moment_count, b.moment_weight, b.moment_sum, b.moment_outer], device=device)
        wp.launch(_refit_planes_kernel, dim=b.normals.shape[0],
                  inputs=[b.moment_count, b.moment_weight, b.moment_sum, b.moment_outer,
                          sample_stride * sample_stride, b.count],
                  outputs=[b.normals, b.offsets, b.support], device=device)
        # refitted planes that converged onto one surface become duplicates
        wp.launch(_sort_planes_kernel, dim=1,
                  inputs=[b.normals, b.offsets, b.support, b.count, b.max_planes, min_cos, float(merge_distance)],
                  outputs=[], device=device)
    label_planes(points, normals, b.normals, b.offsets, max_distance=inlier_distance, max_angle=inlier_angle,
                 distance_per_sq_range=inlier_distance_per_sq_range, plane_count=b.count, normal_stride=sample_stride,
                 k=k, coverage=b.coverage, out=b.labels)
    return b
