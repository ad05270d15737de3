"""The perception stages as plain NumPy / OpenCV on whole frames: the baseline of ``exocross bench``.

For ``exocross bench`` (``pipeline/bench.py``) and its tests only, never a runtime path: ``Perception``
(Warp kernels on the CPU or CUDA) is the pipeline. This is what a developer would write without Warp,
vectorised over whole images, so that ``baseline_ratio`` compares the kernels with equal work on any
device, the CPU included. It follows the kernels' steps (``exocross.kernels``) and the stages'
settings (``PerceptionConfig``):

* geometry: deprojection (Brown-Conrady rays computed once per intrinsics), normals from central
  differences on the ground stage's sample grid;
* ground: normal histogram on the octahedral map, dominant normals, offset histograms, planes refitted
  by weighted least squares, per-pixel labels; the ground is the lowest of the level planes within
  ``max_ground_angle_deg`` of the up vector; raised ground; candidates are the holes and bays of the
  ground region, grouped in a top-view grid with ``cv2.connectedComponents``;
* similarity: grey-world (or other) colour normalisation, box downsampling, L0 smoothing with NumPy's
  FFT, colour / gradient-orientation / normal-angle histograms of each candidate against its ground
  sample box, and the elevation cue;
* measure (the ``exact`` method): gait-frame points, supported points, trimmed extremes from sorted
  values, top-surface height, gap splitting; merging and the path decision are ``pipeline/path.py``'s.

Simplifications against the kernels, none of which changes the demo scene's results: no ground jump
test against the previous frame, exact order statistics instead of 256-bin histograms, per-pixel
ground areas at pixel centres, a split part's height from its own top band, always the exact method.
"""

import math
import time

import cv2
import numpy as np

from .path import plan
from .perception import PerceptionConfig
from .results import PerceptionResult
from .similarity import color_scale_for

_NOT_CANDIDATE, _OFF_GRID = -2, -1
_BORDERS = ("far", "near", "left", "right")
_METRICS = ("color", "orientation", "normal")


def _shifted(a: np.ndarray, di: int, dj: int, fill) -> np.ndarray:
    """``a[i + di, j + dj]`` for every pixel (i, j), ``fill`` outside the image."""
    h, w = a.shape[:2]
    out = np.full_like(a, fill)
    target = (slice(max(-di, 0), h - max(di, 0)), slice(max(-dj, 0), w - max(dj, 0)))
    out[target] = a[max(di, 0):h + min(di, 0), max(dj, 0):w + min(dj, 0)]
    return out


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products over the last axis of size 3 (three multiply-adds: ``sum(axis=-1)`` is slower)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def rays_from_intrinsics(intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised rays (x / z, y / z) of every pixel, each shape (H, W), float32."""
    h, w = intrinsics.height, intrinsics.width
    v, u = np.indices((h, w), dtype=np.float64)
    x, y = (u - intrinsics.ppx) / intrinsics.fx, (v - intrinsics.ppy) / intrinsics.fy
    k1, k2, p1, p2, k3 = intrinsics.coeffs
    model = intrinsics.model if intrinsics.has_distortion else "none"

    def terms(x, y):
        r2 = x * x + y * y
        return (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)), 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)

    if model in ("brown_conrady", "modified_brown_conrady"):
        xd, yd = x, y
        for _ in range(10):  # fixed-point inversion of the forward model, as librealsense
            radial, dx, dy = terms(x, y)
            x, y = (xd - dx) / radial, (yd - dy) / radial
    elif model == "inverse_brown_conrady":
        radial, dx, dy = terms(x, y)
        x, y = x * radial + dx, y * radial + dy
    return x.astype(np.float32), y.astype(np.float32)


def normals_on_grid(points: np.ndarray, stride: int, sample_stride: int) -> np.ndarray:
    """Camera-facing unit normals of every ``sample_stride``-th pixel from central differences ``stride``
    pixels apart (one-sided next to holes), shape (ceil(H / s), ceil(W / s), 3); NaN where invalid."""
    h, w = points.shape[:2]
    pad = np.full((h + 2 * stride, w + 2 * stride, 3), np.nan, np.float32)
    pad[stride:stride + h, stride:stride + w] = points
    centre = points[::sample_stride, ::sample_stride]

    def tap(di, dj):
        return pad[stride + di:stride + di + h:sample_stride, stride + dj:stride + dj + w:sample_stride]

    def difference(di, dj):
        fwd, back = tap(di, dj), tap(-di, -dj)
        fv, bv = ~np.isnan(fwd[..., 2:]), ~np.isnan(back[..., 2:])
        return np.where(fv & bv, (fwd - back) * 0.5, np.where(fv, fwd - centre, np.where(bv, centre - back, np.nan)))

    n = np.cross(difference(0, stride), difference(stride, 0))
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(length >= 1e-12, n / length, np.nan)
    n = np.where(np.isnan(centre[..., 2:]), np.nan, n)
    return np.where((_dot3(n, centre) > 0.0)[..., None], -n, n).astype(np.float32)


def _octahedral_xy(n: np.ndarray) -> np.ndarray:
    m = n * np.array([1.0, 1.0, -1.0])
    xy = m[:, :2] / np.abs(m).sum(axis=1, keepdims=True)
    s = np.where(xy >= 0.0, 1.0, -1.0)
    folded = np.stack([(1 - np.abs(xy[:, 1])) * s[:, 0], (1 - np.abs(xy[:, 0])) * s[:, 1]], axis=1)
    return np.where(m[:, 2:] < 0.0, folded, xy)


def _octahedral_normal(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    z = 1.0 - np.abs(x) - np.abs(y)
    sx, sy = np.where(x >= 0, 1.0, -1.0), np.where(y >= 0, 1.0, -1.0)
    fx, fy = np.where(z < 0, (1 - np.abs(y)) * sx, x), np.where(z < 0, (1 - np.abs(x)) * sy, y)
    m = np.stack([fx, fy, z], axis=-1)
    return m / np.linalg.norm(m, axis=-1, keepdims=True) * np.array([1.0, 1.0, -1.0])


def _best_plane(p, n, normals, offsets, c, min_cos):
    """Nearest plane within the distance bound whose normal agrees, per point (-1: none)."""
    best = np.full(p.shape[:-1], -1, np.int32)
    with np.errstate(invalid="ignore"):
        best_d = c.inlier_distance_m + c.inlier_distance_per_m2 * p[..., 2] ** 2
        for k in range(min(len(normals), 8)):
            d = np.abs(p @ normals[k].astype(np.float32) + np.float32(offsets[k]))
            fits = d <= best_d
            best[fits], best_d = k, np.where(fits, d, best_d)
        agree = np.abs(_dot3(np.asarray(normals, np.float32)[best], n)) >= min_cos
    best[(best >= 0) & ~agree] = -1
    return best


def _sort_dedupe(planes: list, max_planes: int, merge_cos: float, merge_distance: float) -> list:
    """Planes (normal, offset, support) by support, then offset; drop repeats of a better one."""
    planes = sorted(planes, key=lambda q: (-q[2], q[1], *q[0]))
    kept = []
    for q in planes:
        if len(kept) < max_planes and not any(q[0] @ k[0] >= merge_cos and abs(q[1] - k[1]) <= merge_distance
                                               for k in kept):
            kept.append(q)
    return kept


def detect_planes(points, normals, c, shape) -> list:
    """Planes (unit normal facing the camera, offset d [m], support [px]) with n . p + d = 0."""
    ss = c.sample_stride
    p, n = points[::ss, ::ss], normals
    fit = ~np.isnan(n[..., 0]) & (p[..., 2] <= c.fit_range_m)
    p, n = p[fit].astype(np.float64), n[fit].astype(np.float64)
    bins, min_cos = 40, math.cos(math.radians(c.cluster_angle_deg))
    min_samples = max(1, max(1, int(c.min_plane_fraction * shape[0] * shape[1])) // (ss * ss))
    if len(n) == 0:
        return []
    b = np.clip(((_octahedral_xy(n) * 0.5 + 0.5) * bins).astype(int), 0, bins - 1)
    hist = np.bincount(b[:, 1] * bins + b[:, 0], minlength=bins * bins).reshape(bins, bins)
    smooth = cv2.boxFilter(hist.astype(np.float32), -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    peak = smooth >= min_samples
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:  # strict maximum, ties to the lower raster index
                other = _shifted(smooth, di, dj, -1.0)
                peak &= ~((other > smooth) | ((other == smooth) & ((di < 0) | ((di == 0) & (dj < 0)))))
    pi, pj = np.nonzero(peak)
    peaks = _octahedral_normal((pj[:8] + 0.5) / bins * 2 - 1, (pi[:8] + 0.5) / bins * 2 - 1)
    if len(peaks) == 0:
        return []
    dots = n @ peaks.T
    best = np.where(dots.max(axis=1) >= min_cos, dots.argmax(axis=1), -1)
    for k in range(len(peaks)):  # refine to the mean normal of the cluster
        s = n[best == k].sum(axis=0)
        if np.linalg.norm(s) > 0:
            peaks[k] = s / np.linalg.norm(s)
    candidates, bin_size = [], c.offset_bin_m
    for m in peaks:
        sel = n @ m >= min_cos
        ob = np.trunc(-(p[sel] @ m) / bin_size).astype(int)
        h = np.bincount(ob[(ob >= 0) & (ob < 256)], minlength=256)
        h3 = np.convolve(h, np.ones(3, int), mode="same")
        for bb in np.flatnonzero(h3 >= min_samples):
            window = h3[max(bb - 2, 0):bb + 3]
            before = np.arange(max(bb - 2, 0), min(bb + 3, 256)) < bb
            if (window > h3[bb]).any() or ((window == h3[bb]) & before).any():
                continue
            lo, hi = max(bb - 1, 0), min(bb + 2, 256)
            offset = float(np.sum(h[lo:hi] * (np.arange(lo, hi) + 0.5) * bin_size) / h[lo:hi].sum())
            candidates.append((m.copy(), offset, int(h3[bb])))
    planes = _sort_dedupe(candidates, c.max_planes, min_cos, c.merge_distance_m)
    inlier_cos = math.cos(math.radians(c.inlier_angle_deg))
    for _ in range(c.refit_iterations):
        if not planes:
            break
        k = _best_plane(p, n, np.array([q[0] for q in planes]), [q[1] for q in planes], c, inlier_cos)
        w = 1.0 / np.maximum(p[:, 2] ** 2, 0.01) ** 2
        refitted = []
        for idx, (m, d, _) in enumerate(planes):
            sel = k == idx
            if sel.sum() < 3:
                refitted.append((m, d, int(sel.sum()) * ss * ss))
                continue
            q, wq = p[sel] + m * d, w[sel]
            mean = (q * wq[:, None]).sum(axis=0) / wq.sum()
            cov = (q * wq[:, None]).T @ q / wq.sum() - np.outer(mean, mean)
            normal = np.linalg.eigh(cov)[1][:, 0]
            normal = -normal if normal @ m < 0 else normal
            refitted.append((normal, float(-normal @ (mean - m * d)), int(sel.sum()) * ss * ss))
        planes = _sort_dedupe(refitted, c.max_planes, min_cos, c.merge_distance_m)
    return planes


def _region_reduce(keys: np.ndarray, values: np.ndarray, count: int, ufunc, empty: float) -> np.ndarray:
    """``ufunc``-reduction of ``values`` per key 0..count-1 (``empty`` for keys without values)."""
    out = np.full(count, empty, np.float64)
    if len(keys):
        order = np.argsort(keys, kind="stable")
        k, v = keys[order], values[order]
        starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
        out[k[starts]] = ufunc.reduceat(v, starts)
    return out


def _trimmed(values: np.ndarray, points: float) -> tuple[float, float]:
    """The values with ``points`` values before them from each end (linear between order statistics)."""
    q = min(points / len(values), 0.5)
    lo, hi = np.quantile(values, [q, 1.0 - q])
    return float(lo), float(hi)


def _top_height(z: np.ndarray, band: float) -> float:
    """Median of the heights within ``band`` below the 98th percentile."""
    top = float(np.quantile(z, 0.98))
    near = z[(z >= top - band) & (z <= top + (z.max() - z.min()) / 256)]
    return float(np.median(near)) if len(near) else top


def l0_smooth(image: np.ndarray, lam: float, kappa: float, beta_max: float = 1.0e5) -> np.ndarray:
    """L0 gradient minimisation (Xu et al. 2011) with NumPy's FFT and circular differences."""
    rows, cols = image.shape[:2]
    ky = 2 * np.pi * np.fft.fftfreq(rows)[:, None]
    kx = 2 * np.pi * np.fft.rfftfreq(cols)[None, :]
    energy = ((2 - 2 * np.cos(kx)) + (2 - 2 * np.cos(ky)))[..., None].astype(np.float32)
    spectrum = np.fft.rfft2(image, axes=(0, 1))
    s, beta = image.copy(), 2.0 * lam
    while beta < beta_max:
        h, v = np.roll(s, -1, axis=1) - s, np.roll(s, -1, axis=0) - s
        keep = (_dot3(h, h) + _dot3(v, v) >= lam / beta)[..., None]
        h, v = h * keep, v * keep
        div = (np.roll(h, 1, axis=1) - h) + (np.roll(v, 1, axis=0) - v)
        s = np.fft.irfft2((spectrum + beta * np.fft.rfft2(div, axes=(0, 1))) / (1 + beta * energy), s=(rows, cols),
                          axes=(0, 1)).astype(np.float32)
        beta *= kappa
    return s


def _normalize_color(color: np.ndarray, mode: str) -> np.ndarray:
    c = color.astype(np.float32)
    if mode == "grey_world":
        mean = np.maximum(c.reshape(-1, 3).mean(axis=0), 1.0)
        return np.minimum(c * (0.5 / mean), 1.0)
    if mode == "chromaticity":
        total = c.sum(axis=2, keepdims=True)
        return np.where(total < 1.0, 1.0 / 3.0, c / np.maximum(total, 1.0))
    return c / 255.0


def _bins(values: np.ndarray, lo: float, hi: float, count: int) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        inside = (values >= lo) & (values <= hi)
        return np.where(inside, np.minimum(((np.nan_to_num(values) - lo) / (hi - lo) * count).astype(np.int32),
                                           count - 1), -1)


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    sa, sb = a.sum(), b.sum()
    return 0.0 if sa == 0 or sb == 0 else float(np.linalg.norm(a / sa - b / sb))


class PerceptionBaseline:
    """The perception stages in NumPy / OpenCV on the host, for ``exocross bench`` only.

    Args:
        config: The settings ``Perception`` runs with (``PerceptionConfig``).
    """

    def __init__(self, config: PerceptionConfig | None = None):
        self.config = config or PerceptionConfig()
        self._intrinsics = None

    def process(self, frame) -> PerceptionResult:
        """The frame's ground, obstacles, path and per-stage ``timing_ms`` (SPEC section 3 keys)."""
        timing: dict[str, float] = {}
        start = lap_start = time.perf_counter()

        def lap(name):
            nonlocal lap_start
            now = time.perf_counter()
            timing[name], lap_start = (now - lap_start) * 1000.0, now

        points, normals = self.geometry(frame)
        lap("geometry")
        ground, planes, labels, candidates, cand = self.ground(frame, points, normals)
        lap("ground")
        if ground is not None:
            self.similarity(frame, points, planes[ground], labels, ground, cand, candidates)
        lap("similarity")
        path = {"decision": "stop", "free_length_m": 0.0}
        if ground is not None:
            path = self.measure(points, planes[ground], labels, ground, cand, candidates)
        lap("measure")
        timing["total"] = (time.perf_counter() - start) * 1000.0
        if ground is None:
            ground_json = {"detected": False, "plane_count": len(planes)}
        else:
            n, d, _ = planes[ground]
            up = np.asarray(frame.accel, float) / np.linalg.norm(frame.accel)
            ground_json = {"detected": True, "normal_camera": [round(float(x), 6) for x in n],
                           "angle_to_gravity_deg": round(math.degrees(math.acos(min(1.0, float(n @ up)))), 3),
                           "camera_height_m": round(d, 4), "area_m2": round(self._ground_area, 4),
                           "plane_count": len(planes)}
        return PerceptionResult(index=frame.index, t=frame.t, ground=ground_json, path=path, timing_ms=timing,
                                obstacles=[{k: v for k, v in o.items() if not k.startswith("_")} for o in candidates])

    def geometry(self, frame) -> tuple[np.ndarray, np.ndarray]:
        """Points (H, W, 3) [m], NaN invalid, and normals on the sample grid."""
        intr = frame.intrinsics
        if intr != self._intrinsics:
            self._intrinsics, self._rays = intr, rays_from_intrinsics(intr)
            v, u = np.indices((intr.height, intr.width), dtype=np.float32)
            self._pinhole = np.stack([(u - intr.ppx) / intr.fx, (v - intr.ppy) / intr.fy, np.ones_like(u)], -1)
            self._stride = self.config.normal_stride_px or max(2, round(intr.fx / 85.0))
        z = frame.depth.astype(np.float32) * np.float32(frame.depth_scale)
        z[(frame.depth == 0) | (z > self.config.max_range_m)] = np.nan
        points = np.stack([self._rays[0] * z, self._rays[1] * z, z], axis=-1)
        return points, normals_on_grid(points, self._stride, self.config.ground.sample_stride)

    def ground(self, frame, points, normals):
        """Planes, the ground's index (None: no ground), plane labels and the candidate regions."""
        c, intr = self.config.ground, frame.intrinsics
        h, w = points.shape[:2]
        planes = detect_planes(points, normals, c, (h, w))
        if not planes or frame.accel is None:
            return None, planes, None, [], None
        ss = c.sample_stride
        normal_px = np.repeat(np.repeat(normals, ss, axis=0), ss, axis=1)[:h, :w]
        labels = _best_plane(points, normal_px, np.array([q[0] for q in planes]), [q[1] for q in planes], c,
                             math.cos(math.radians(c.inlier_angle_deg)))
        support = np.bincount(labels[labels >= 0], minlength=len(planes))
        up = np.asarray(frame.accel, float) / np.linalg.norm(frame.accel)
        cos = np.array([q[0] @ up for q in planes])
        level = cos >= math.cos(math.radians(c.max_ground_angle_deg))
        if not level.any():
            return None, planes, labels, [], None
        level_angle = math.acos(min(cos[level].max(), 1.0))
        tied = [k for k in range(len(planes))
                if level[k] and math.acos(min(cos[k], 1.0)) <= level_angle + math.radians(c.ground_tie_angle_deg)]
        consistent = [k for k in tied if c.mount_height_m and abs(planes[k][1] - c.mount_height_m)
                      <= c.ground_height_tolerance_m]
        g = max(consistent or tied, key=lambda k: (planes[k][1], support[k]))
        n, d, _ = planes[g]
        ground_px = labels == g
        ray_up = self._pinhole @ n.astype(np.float32)  # n . r of each pixel's pinhole ray
        on_ground = -ray_up > d / self.config.max_range_m
        with np.errstate(divide="ignore", invalid="ignore"):
            pixel_area = np.where(on_ground, d * d / (intr.fx * intr.fy * np.abs(ray_up) ** 3), 0.0)
        self._ground_area = float(pixel_area[ground_px].sum())
        # where the ground lies in each row and column, before the raised test
        cols, rows = np.arange(w), np.arange(h)
        row_first = np.where(ground_px.any(1), ground_px.argmax(1), 1 << 30)
        row_last = np.where(ground_px.any(1), w - 1 - ground_px[:, ::-1].argmax(1), -1)
        column_last = np.where(ground_px.any(0), h - 1 - ground_px[::-1].argmax(0), -1)
        height = points @ n.astype(np.float32) + np.float32(d)
        if c.raised_radius_px > 0:
            size = (2 * c.raised_radius_px + 1,) * 2
            mask = ground_px.astype(np.float32)
            sums = cv2.boxFilter(np.where(ground_px, height, 0.0).astype(np.float32), -1, size, normalize=False,
                                 borderType=cv2.BORDER_CONSTANT)
            counts = cv2.boxFilter(mask, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
            raised = ground_px & (counts >= 0.5 * size[0] ** 2) & (
                sums > counts * (c.raised_height_m + c.raised_height_per_m2 * points[..., 2] ** 2))
            labels[raised] = -1
            ground_px &= ~raised
        cand = ~ground_px & (((row_first[:, None] < cols) & (cols < row_last[:, None])) | (rows[:, None] < column_last))
        forward_axis = np.array([0.0, 0.0, 1.0]) - n * n[2]
        forward_axis /= np.linalg.norm(forward_axis)
        axes = np.stack([forward_axis, np.cross(n, forward_axis)]).astype(np.float32)
        gait = points @ axes.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -d / ray_up
            dropped = np.isnan(points[..., 2]) & (t > 0) & (t < self.config.max_range_m)
            gait = np.where(dropped[..., None], (self._pinhole @ axes.T) * t[..., None], gait)
            grid_rows = math.ceil(c.grid_length_m / c.cell_size_m)
            grid_cols = 2 * math.ceil(c.grid_width_m / c.cell_size_m / 2)
            gr, gc = gait[..., 0] / c.cell_size_m, gait[..., 1] / c.cell_size_m + grid_cols // 2
            placed = cand & (gait[..., 0] >= c.self_zone_m)
            inside = (gr >= 0) & (gr < grid_rows) & (gc >= 0) & (gc < grid_cols)
        raw = np.where(placed, np.where(inside, np.nan_to_num(gr).astype(np.int32) * grid_cols
                                        + np.nan_to_num(gc).astype(np.int32), _OFF_GRID), _NOT_CANDIDATE)
        neighbours = cv2.boxFilter((raw != _NOT_CANDIDATE).astype(np.float32), -1, (3, 3), normalize=False,
                                   borderType=cv2.BORDER_CONSTANT) - 1
        cells = np.where((raw >= 0) & (neighbours >= c.min_neighbours), raw, -1)
        grid = np.bincount(cells[cells >= 0], minlength=grid_rows * grid_cols).reshape(grid_rows, grid_cols)
        count, grid_labels = cv2.connectedComponents((grid >= c.min_cell_pixels).astype(np.uint8), connectivity=8)
        first = np.unique(grid_labels.ravel(), return_index=True)[1][1:]  # number regions in raster order
        order = np.r_[-1, np.argsort(np.argsort(first))].astype(np.int32)
        region = np.where(cells >= 0, order[grid_labels.ravel()[np.maximum(cells, 0)]], -1)
        vi, ui = np.nonzero(region >= 0)
        r = region[vi, ui]
        n_regions = count - 1
        props = {name: _region_reduce(r, vals, n_regions, uf, e) for name, vals, uf, e in (
            ("u0", ui, np.minimum, 1 << 30), ("v0", vi, np.minimum, 1 << 30), ("u1", ui, np.maximum, -1),
            ("v1", vi, np.maximum, -1), ("su", ui.astype(float), np.add, 0), ("sv", vi.astype(float), np.add, 0),
            ("n", np.ones_like(ui), np.add, 0), ("area", pixel_area[vi, ui], np.add, 0),
            ("fwd", gait[vi, ui, 0], np.minimum, np.inf), ("lat0", gait[vi, ui, 1], np.minimum, np.inf),
            ("lat1", gait[vi, ui, 1], np.maximum, -np.inf))}
        candidates = []
        for k in range(n_regions):
            if props["area"][k] < c.min_candidate_area_m2 or not props["fwd"][k] <= c.max_candidate_distance_m:
                continue
            box = [int(props[x][k]) for x in ("u0", "v0", "u1", "v1")]
            border = [box[1] == 0, box[3] == h - 1, box[0] == 0, box[2] == w - 1]
            candidates.append({"id": len(candidates), "mask_centroid_px": [round(props["su"][k] / props["n"][k], 2),
                                                                           round(props["sv"][k] / props["n"][k], 2)],
                               "bbox_px": box, "pixel_count": int(props["n"][k]),
                               "ground_area_m2": round(float(props["area"][k]), 5),
                               "nearest_m": round(float(props["fwd"][k]), 4),
                               "border": [b for b, on in zip(_BORDERS, border) if on], "visible": True,
                               "_region": k, "_lateral": (float(props["lat0"][k]), float(props["lat1"][k]))})
        self._gait, self._height = gait, height
        return g, planes, labels, candidates, region

    def similarity(self, frame, points, plane, labels, g, region, candidates) -> None:
        """Histogram distances, ``is_obstacle`` and ``in_path`` of each candidate (in place)."""
        c = self.config.similarity
        color_bins, f = None, color_scale_for(c, frame.intrinsics.width)
        if frame.color is not None:
            norm = _normalize_color(frame.color, c.color_normalization)
            h, w = norm.shape[0] // f, norm.shape[1] // f
            small = norm[:h * f, :w * f].reshape(h, f, w, f, 3).mean(axis=(1, 3))
            smooth = l0_smooth(small, c.l0_lambda, c.l0_kappa)
            b = np.clip((smooth * c.color_bins_per_channel).astype(np.int32), 0, c.color_bins_per_channel - 1)
            color_bins = (b[..., 0] * c.color_bins_per_channel + b[..., 1]) * c.color_bins_per_channel + b[..., 2]
        z = points[..., 2]
        if color_bins is not None:  # each pixel reads the bin of its reduced pixel
            rows = np.minimum(np.arange(z.shape[0]) // f, color_bins.shape[0] - 1)
            color_bins = color_bins[rows][:, np.minimum(np.arange(z.shape[1]) // f, color_bins.shape[1] - 1)]
        s = c.gradient_stride_px or self._stride
        pad = np.pad(z, s, mode="edge")
        hh, ww = z.shape

        def tap(di, dj):
            return pad[s + di * s:s + di * s + hh, s + dj * s:s + dj * s + ww]

        gx = sum(wt * dj * tap(di, dj) for di, wt in ((-1, 1.0), (0, 2.0), (1, 1.0)) for dj in (-1, 1)) / (8.0 * s)
        gy = sum(wt * di * tap(di, dj) for dj, wt in ((-1, 1.0), (0, 2.0), (1, 1.0)) for di in (-1, 1)) / (8.0 * s)
        with np.errstate(invalid="ignore"):
            bad = np.isnan(gx) | np.isnan(gy) | np.isnan(z) | (gx * gx + gy * gy < c.min_gradient_m_per_px ** 2)
        flip = (gx < 0) | ((gx == 0) & (gy < 0))
        orientation = np.where(bad, np.nan, np.where(flip, np.arctan2(-gy, -gx), np.arctan2(gy, gx)))
        normal_angle = np.where(bad, np.nan, np.arctan2(-gy, -gx))
        maps = {"orientation": (_bins(orientation, -np.pi / 2, np.pi / 2, c.orientation_bins), c.orientation_bins),
                "normal": (_bins(normal_angle, -np.pi, np.pi, c.normal_bins), c.normal_bins)}
        thresholds = {"color": c.color_threshold, "orientation": c.orientation_threshold,
                      "normal": c.normal_threshold}
        for cand in candidates:
            r = cand["_region"]
            lo, hi = cand["_lateral"]
            cand["in_path"] = bool(lo <= c.corridor_width_m / 2 and hi >= -c.corridor_width_m / 2)
            if r >= c.max_candidates:
                cand["is_obstacle"] = True
                continue
            u0, v0, u1, v1 = cand["bbox_px"]
            mu, mv = max(int(c.ground_margin * (u1 - u0 + 1)), c.ground_min_margin_px), \
                max(int(c.ground_margin * (v1 - v0 + 1)), c.ground_min_margin_px)
            inner = (slice(v0, v1 + 1), slice(u0, u1 + 1))
            outer = (slice(max(v0 - mv, 0), v1 + mv + 1), slice(max(u0 - mu, 0), u1 + mu + 1))
            sel_r, sel_g = region[inner] == r, labels[outer] == g
            distances, samples, evidence = {}, {}, False
            for m in _METRICS:
                if m == "color":
                    if color_bins is None:
                        a = bg = np.zeros(c.color_bins_per_channel ** 3)
                    else:
                        a = np.bincount(color_bins[inner][sel_r], minlength=c.color_bins_per_channel ** 3)
                        bg = np.bincount(color_bins[outer][sel_g], minlength=c.color_bins_per_channel ** 3)
                else:
                    bins, count = maps[m]
                    ra, ga = bins[inner][sel_r], bins[outer][sel_g]
                    a, bg = np.bincount(ra[ra >= 0], minlength=count), np.bincount(ga[ga >= 0], minlength=count)
                samples[m] = int(min(a.sum(), bg.sum()))
                enough = samples[m] >= c.min_samples and not (m == "color" and color_bins is None)
                distances[m] = round(_distance(a, bg), 4) if enough else 0.0
                evidence |= enough
            heights = self._height[inner][sel_r]
            heights = heights[~np.isnan(heights)]
            off = int((np.abs(heights) > c.min_elevation_m).sum())
            samples["elevation"] = len(heights)
            distances["elevation"] = round(off / cand["pixel_count"], 4) if len(heights) >= c.min_samples else 0.0
            evidence |= c.elevation_cue and len(heights) >= c.min_samples
            cand.update(similarity=distances, similarity_samples=samples, similarity_evidence=bool(evidence),
                        is_obstacle=bool(any(distances[m] > thresholds[m] for m in _METRICS)
                                         or (c.elevation_cue and distances["elevation"] >= c.elevation_threshold)))

    def measure(self, points, plane, labels, g, region, candidates) -> dict:
        """Distances, extents and heights of the candidates (in place), merging and the path decision."""
        c, path_config = self.config.measure, self.config.path
        n, d, _ = plane
        gait = np.concatenate([self._gait[..., :2], self._height[..., None]], axis=-1)
        gait[np.isnan(points[..., 2])] = np.nan
        with np.errstate(invalid="ignore"):
            off = (region >= 0) & (np.abs(gait[..., 2]) >= c.min_height_m)
            bound = (c.support_distance_m + c.support_distance_per_m2 * points[..., 2] ** 2) ** 2
            support = np.zeros(region.shape, np.int32)
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    if di or dj:
                        q = _shifted(points, di, dj, np.nan)
                        q -= points
                        near = _dot3(q, q) <= bound
                        support += (_shifted(region, di, dj, -1) == region) & _shifted(off, di, dj, False) & near
        measured = np.where(off & (support >= c.support_neighbours), region, -1)
        h, w = region.shape
        scale = h * w / (424 * 240)

        def trim(points_at_reference):
            return max(1.0, round(points_at_reference * scale)) if points_at_reference > 0 else 0.0

        for cand in list(candidates):
            r = cand["_region"]
            if r >= self.config.similarity.max_candidates:
                continue
            u0, v0, u1, v1 = cand["bbox_px"]
            box = (slice(v0, v1 + 1), slice(u0, u1 + 1))
            x, y, z = gait[box][measured[box] == r].T
            if len(x) < c.min_points:
                ground = self._gait[box][region[box] == r]
                footprint = ground[:, 0]
                if cand.get("is_obstacle") and len(footprint):
                    near, far = _trimmed(footprint, trim(c.footprint_trim_points))
                    # its sides where its outermost rays pass the near edge (lateral / forward along a ray)
                    ahead = ground[ground[:, 0] > 0.0]
                    lo, hi = cand["_lateral"]
                    if len(ahead):
                        bearing = ahead[:, 1] / ahead[:, 0]
                        lo, hi = float(bearing.min()) * near, float(bearing.max()) * near
                    cand.update(distance_min_m=round(near, 4), distance_max_m=round(max(far, near), 4),
                                lateral_min_m=round(lo, 4), lateral_max_m=round(hi, 4), width_m=round(hi - lo, 4),
                                height_unknown=True, measurement="footprint")
                continue
            order = np.argsort(x)
            x, y, z = x[order], y[order], z[order]
            cuts = np.flatnonzero(np.diff(x) >= c.split_gap_m + c.split_gap_per_m2 * x[:-1] ** 2) + 1
            parts = []
            for part in np.split(np.arange(len(x)), cuts):
                if parts and (len(parts[-1]) < c.min_points or len(part) < c.min_points):
                    parts[-1] = np.r_[parts[-1], part]
                else:
                    parts.append(part)
            for k, part in enumerate(parts):
                near, far = _trimmed(x[part], trim(c.near_trim_points))
                if len(parts) == 1:
                    y_lo, y_hi = _trimmed(y[part], trim(c.side_trim_points))
                else:
                    y_lo, y_hi = float(y[part].min()), float(y[part].max())
                entry = {"distance_min_m": round(near, 4), "distance_max_m": round(far, 4),
                         "lateral_min_m": round(y_lo, 4), "lateral_max_m": round(y_hi, 4),
                         "width_m": round(y_hi - y_lo, 4), "height_m": round(_top_height(z[part], c.top_band_m), 4),
                         "measurement": "exact"}
                if k == 0:
                    cand.update(entry)
                else:
                    candidates.append({**cand, **entry, "id": len(candidates), "split_from": cand["id"],
                                       "nearest_m": entry["distance_min_m"], "pixel_count": len(part),
                                       "_lateral": (y_lo, y_hi)})
        reach = float(np.nanmax(gait[..., 0][labels == g], initial=0.0))
        path = plan(True, candidates, reach, path_config)
        path["ground_reach_m"] = round(max(reach, 0.0), 4)
        return path
