"""Stage 2 of the paper: where each candidate is and how big, by two methods.

``exact`` (default): every valid point of the candidate goes into the gait frame through the ground
plane (x forward along the walking direction from the point below the camera, y left, z up).
``band``: the paper's compensation, knowing only the IMU pitch and each pixel's depth reading
(``exocross.kernels.band_compensation``): d_oe = D cos(alpha_b), height = H - D sin(alpha_b).

Only the candidate's points standing ``min_height_m`` or more off the ground are measured: the
obstacle itself, not floor pixels next to its base that missed the ground label; and of those only
the points of a coherent surface, with ``support_neighbours`` neighbours close to them in space
(``exocross.kernels.supported_labels``): a depth spike next to a box does not widen it. Extremes are
trimmed by a count of points, not by a share of the region, so a small obstacle in front of a large
one in the same region keeps its near edge: distance_min / distance_max are the points with
``near_trim_points`` points nearer / farther along x, lateral_min / lateral_max those with
``side_trim_points`` beyond them along y (width is their difference), read from per-candidate
histograms; the height is the median of the top surface, the points within ``top_band_m`` below the
98th-percentile height.

Objects that touch in the image (a low box in front of a tall one, a low box in the tall one's
occlusion shadow) share a candidate; with the exact method a gap of ``split_gap_m`` or more along x
without supported points (or with fewer than ``min_points`` sparse ones, ``split_gap_sparse_share``:
the noisy edges of a foot 3 cm before a box) cuts it into separate obstacles, each with its own
extremes and height, so that eq. 1-2 (``pipeline/path.py``) merge them explicitly and the controller
sees the near edge of the first and the far edge of the last. The nearest part keeps the candidate's entry; every other
part is a new entry with ``split_from`` (the candidate's id).

A low box whose top runs into a taller, wider box's face leaves no gap: there (and in each part cut at
gaps) a step of the top up by ``split_step_height_m`` onto something ``split_step_width_m`` wider cuts
it too. Such a cut comes and goes between frames on clutter, so the obstacle keeps its entry and its
measurement as one object, marked ``merged_by: "step"`` with ``merged_from`` its parts, which follow
as obstacles of their own with ``merged_into``: the result shows each object's width, and the path
decision and the tracker take the whole, which is stepped over (or not) as one.

An obstacle with fewer than ``min_points`` such points (black, shiny or transparent: little valid
depth) is placed by its footprint instead: where the rays of its pixels meet the ground, the first
of them being where the ground ends in front of it, its sides where its outermost rays pass that
near edge. It gets distances and lateral extent, no ``height_m`` and ``height_unknown: true``, and
is never crossable.
"""

from bisect import bisect_left, bisect_right
from dataclasses import dataclass

import numpy as np
import warp as wp

from exocross.kernels import (band_compensation, depth_from_points, gait_from_plane, label_bin_extents,
                              label_range_histograms, label_stats, split_vec3, supported_labels)

from .errors import check_ranges
from .replay import LaunchGraph

QUANTITIES = ("x", "y", "z", "band_d", "band_h")
TRIM_REFERENCE_PIXELS = 424 * 240
"""The image size the ``MeasureConfig.*_trim_points`` counts are given for [px]."""
FOOTPRINT = "footprint"
"""The candidate pixels' ground positions along the walking direction, all of them."""


@dataclass(frozen=True, kw_only=True)
class MeasureConfig:
    """Obstacle measurement settings."""

    method: str = "exact"
    """"exact" (per-pixel gait frame through the ground plane) or "band" (the paper's bands)."""
    band_count: int = 9
    """Horizontal bands N_hb of the band method."""
    band_step_deg: float | None = None
    """Angle between bands theta_i [deg]; None: vertical field of view / band_count, so the bands
    tile the view."""
    near_trim_points: int = 15
    """Points ignored at each end along the walking direction, whatever the obstacle's size, at
    424x240 [px]: the tail of D4xx depth noise on a near face. Fewer put the near edge nearer than it
    is (generated boxes 0.25-0.8 m ahead: up to 1.1 cm trimming 3, 0.85 cm trimming 15), more farther
    (polylidar obstacles against their 3rd nearest point: up to 1.4 cm trimming 15, 2.9 cm trimming
    30). Every ``*_trim_points`` scales with the image's pixel count (at least 1 point), so the same
    floor is trimmed at any resolution: 15 points at 212x120 are a whole row of a low box's top 1 m
    ahead, and its far edge came out 2-3 cm short."""
    side_trim_points: int = 5
    """Points ignored at each end across it, at 424x240 [px]. Three left a box 3.2 cm too wide where a
    few speckle points beside it stood just off the floor and supported each other (bench/hard_cases.py
    ``noise_touching``, 1 of 15); five take them off (0.18 cm worst) and narrow clean boxes by at most
    0.12 cm."""
    footprint_trim_points: int = 3
    """Pixels ignored at each end of the footprint of an obstacle without depth, at 424x240 [px]:
    their ground positions carry no depth noise, so a few speckle pixels are all there is to trim."""
    max_trim_share: float = 0.01
    """Every ``*_trim_points`` count trims at most this share of an obstacle's points at each end: the
    counts scale with the image's pixel count (45 near points at 640x480), which is much of a small
    obstacle's near face (a 563-pixel one in the polylidar basement's frame 0 came out 3.5 cm beyond its
    3rd nearest point; 1.9 cm with this share). Large regions keep the count, whatever their size."""
    top_band_m: float = 0.02
    """The top surface: points within this below the 98th-percentile height [m]."""
    bins: int = 256
    """Histogram bins per candidate and quantity (resolution: the candidate's extent / bins)."""
    min_points: int = 20
    """Candidates with fewer supported points standing off the ground are placed by their footprint
    if they are obstacles, without a height, and not measured otherwise [px]."""
    min_height_m: float = 0.015
    """Points lower than this above (or below) the ground are not part of the obstacle [m]."""
    support_neighbours: int = 3
    """A point is measured when this many of its 8 neighbours stand off the ground in the same
    candidate, close to it (3: a box's corner pixel has 3 neighbours on the box)."""
    support_distance_m: float = 0.02
    """Neighbours nearer than this in space support a point, at zero depth [m]."""
    support_distance_per_m2: float = 0.01
    """Growth of that bound with the squared depth [1/m] (D4xx noise is about 0.004 z^2)."""
    split_gap_m: float = 0.01
    """A gap this long along the walking direction without supported points cuts a candidate into
    separate obstacles (exact method), at zero distance [m]: 1.5 cm at 0.6 m with the growth below,
    so a foot 3 cm before a box, whose facing edges' noise takes about 1 cm of the gap, is cut off."""
    split_gap_per_m2: float = 0.015
    """Growth of that gap with the squared distance of its start [1/m]: the rows of a level surface
    lie farther apart along the ground with distance (about 2 cm at 2 m at 424x240), so a surface
    far away is not cut between its rows."""
    split_gap_sparse_share: float = 0.2
    """Bins along the walking direction with fewer points than this share of the candidate's median
    bin do not close a gap when all of them in it together are fewer than ``min_points`` (exact
    method): the few mixed and noisy points at two objects' facing edges (a foot 3 cm before a box)
    fill most of the gap between them otherwise. 0: any point closes it."""
    split_step_height_m: float = 0.05
    """An obstacle is also cut where, along the walking direction, its top rises by more than this and
    its lateral extent grows by more than ``split_step_width_m`` on a side, both against the
    ``split_step_window_m`` before and held over the window after (exact method) [m]: a low box whose
    top runs into a larger, taller box's face leaves no gap to cut. The parts are reported after the
    obstacle, which stays whole for the path decision and the tracker (``merged_by: "step"``). 0 turns
    it off."""
    split_step_width_m: float = 0.05
    """The lateral growth of that cut [m]: a box's own top, a stacked narrower box or a bin's far rim
    rise without growing sideways."""
    split_step_window_m: float = 0.02
    """Length of the windows before and after a step [m]."""

    def __post_init__(self):
        checks = [("method", self.method in ("exact", "band")), ("band_count", self.band_count >= 1),
                  ("band_step_deg", self.band_step_deg is None or 0.0 <= self.band_step_deg < 30.0),
                  ("near_trim_points", self.near_trim_points >= 0), ("side_trim_points", self.side_trim_points >= 0),
                  ("footprint_trim_points", self.footprint_trim_points >= 0),
                  ("max_trim_share", 0.0 <= self.max_trim_share <= 0.5),
                  ("split_gap_sparse_share", 0.0 <= self.split_gap_sparse_share <= 1.0),
                  ("top_band_m", self.top_band_m >= 0.0), ("bins", self.bins >= 8), ("min_points", self.min_points >= 1),
                  ("min_height_m", self.min_height_m >= 0.0),
                  ("support_neighbours", 0 <= self.support_neighbours <= 8),
                  ("support_distance_m", self.support_distance_m > 0.0),
                  ("support_distance_per_m2", self.support_distance_per_m2 >= 0.0),
                  ("split_gap_m", self.split_gap_m > 0.0), ("split_gap_per_m2", self.split_gap_per_m2 >= 0.0),
                  ("split_step_height_m", self.split_step_height_m >= 0.0),
                  ("split_step_width_m", self.split_step_width_m >= 0.0),
                  ("split_step_window_m", self.split_step_window_m > 0.0)]
        check_ranges("measure", self, checks)


def quantile_from_cumulative(cumulative: list[int], lo: float, hi: float, q: float, first: int = 0,
                             last: int | None = None) -> float:
    """Value below which a fraction q of the samples in a histogram's bins ``first``..``last`` lie (its
    other bins emptied), interpolated within the bin, from the cumulative counts of the whole histogram.

    Args:
        cumulative: Samples in each bin and all bins before it, shape (bins,) [count], Python ints: a
            bisection of a list takes less time than any one NumPy call on a row this short.
        lo: Start of the histogram's range [unit of the values].
        hi: End of the histogram's range [unit of the values].
        q: Fraction of the kept samples below the value, 0..1.
        first: First bin kept.
        last: Last bin kept; None: the last bin.

    Returns:
        The value [unit of the values], ``lo`` where the kept bins are empty.
    """
    last = len(cumulative) - 1 if last is None else last
    base = cumulative[first - 1] if first > 0 else 0
    target = q * (cumulative[last] - base)
    # the first bin whose samples so far reach the target: one of the kept bins, as q <= 1, and bin 0 for a
    # target of 0 (the bins before ``first`` hold none)
    b = bisect_left(cumulative, target, first, last + 1, key=lambda c: c - base) if target > 0 else 0
    before = cumulative[b - 1] - base if b > first else 0
    in_bin = cumulative[b] - base - before if b >= first else 0
    frac = (target - before) / in_bin if in_bin else 0.0
    width = (hi - lo) / len(cumulative)
    return lo + (b + frac) * width


class _Histograms:
    """One quantity's reductions (``MeasureStage.read``) of a frame's candidates as Python values, for
    their quantiles: each candidate's count, range and cumulative histogram are read once.

    Args:
        reduced: The quantity's (count [px], minimum, maximum [unit of the quantity], histograms), each
            per slot; the histograms are shape (slots, bins).
        rows: The slots whose cumulative histograms are taken.
    """

    def __init__(self, reduced: tuple[np.ndarray, ...], rows: list[int]):
        count, lo, hi, self.histograms = reduced
        self.count, self.lo, self.hi = count.tolist(), lo.tolist(), hi.tolist()
        # all rows in one NumPy call, each a list for bisection
        self.cumulative = dict(zip(rows, np.cumsum(self.histograms[rows], axis=1).tolist()))

    def quantile(self, r: int, q: float, first: int = 0, last: int | None = None) -> float:
        """``quantile_from_cumulative`` of slot ``r``'s histogram [unit of the quantity]."""
        return quantile_from_cumulative(self.cumulative[r], self.lo[r], self.hi[r], q, first, last)

    def points(self, r: int, first: int, last: int) -> int:
        """Samples in slot ``r``'s bins ``first``..``last``."""
        cumulative = self.cumulative[r]
        return cumulative[last] - (cumulative[first - 1] if first > 0 else 0)

    def occupied_span(self, r: int) -> tuple[int, int] | None:
        """The first and last bins of slot ``r`` holding samples (None: none does): where its cumulative
        count leaves 0, and where it reaches the total."""
        cumulative = self.cumulative[r]
        if not cumulative[-1]:
            return None
        return bisect_right(cumulative, 0), bisect_left(cumulative, cumulative[-1])


@dataclass(frozen=True)
class SlotMeasurement:
    """What ``MeasureStage.measure`` found for one candidate slot, for ``MeasureStage.annotate``.

    Attributes:
        entries: The candidate's measurement (SPEC section 3 keys), or with ``split`` its parts' at gaps
            along x (``_bin_entry``'s, nearest first); empty when it is too short of depth to measure.
        steps: Per entry, its parts cut at steps of the top (``_step_cuts``), or None where it is not cut.
        split: The candidate is split at gaps into ``entries``.
        footprint: Too short of depth: the near and far edge of its ground footprint [m], or None where
            it has no footprint pixels either.
    """

    entries: tuple[dict, ...] = ()
    steps: tuple[tuple[dict, ...] | None, ...] = ()
    split: bool = False
    footprint: tuple[float, float] | None = None


def _median(values: np.ndarray) -> float:
    """``np.median`` of integers, shape (n,), n >= 1: the middle one or the mean of the middle two, without
    its general machinery (several times the sort's cost on a few hundred values)."""
    ordered = np.sort(values).tolist()
    middle = len(ordered) // 2
    return float(ordered[middle]) if len(ordered) % 2 else (ordered[middle - 1] + ordered[middle]) / 2


def _nan_medians(rows: np.ndarray) -> np.ndarray:
    """The median of each row's values that are not NaN (NaN for a row without any), as ``np.median``
    of them gives: sorted, NaN last, the middle one or the mean of the middle two. ``np.nanmedian``
    along an axis of short rows costs milliseconds."""
    ordered = np.sort(rows, axis=1)
    valid = rows.shape[1] - np.isnan(rows).sum(axis=1)
    index = np.arange(len(rows))
    low, high = ordered[index, np.maximum(valid - 1, 0) // 2], ordered[index, valid // 2]
    return np.where(valid > 0, (low + high) / 2, np.nan)


class MeasureStage:
    """Per-candidate reductions on the device; measurements on the host after the read-back.

    Args:
        config: Stage settings.
        device: Warp device.
        slots: Candidates measured per frame (those numbered past it are not measured).
        graph: Replay the stage's launches as a captured graph (a CUDA graph, or Warp's recorded
            operation stream on the CPU) from the second frame of a size on (method ``exact``: the band
            method's pitch changes every frame, and a graph keeps its capture's arguments). On the CPU,
            where the stage runs on a second thread beside the similarity stage, the replay is one call
            that releases Python's GIL instead of ~17 launches that each take it: their Python held up
            the similarity stage's thread. A capture would record the other thread's launches too, so
            the caller runs the launch that captures (``captures_next``) alone.
    """

    def __init__(self, config: MeasureConfig, *, device: wp.DeviceLike = None, slots: int = 64,
                 graph: bool = True):
        self.config = config
        self.device = wp.get_device(device)
        self.slots = slots
        self._shape: tuple[int, int] | None = None
        self._graph = LaunchGraph(self.device, enabled=graph and config.method == "exact")

    def _allocate(self, shape):
        d, s, b = self.device, self.slots, self.config.bins
        self.gait = wp.empty(shape, dtype=wp.vec3, device=d)
        self.depth = wp.empty(shape, dtype=wp.float32, device=d) if self.config.method == "band" else None
        self.labels = wp.empty(shape, dtype=wp.int32, device=d)
        self.values = {q: wp.empty(shape, dtype=wp.float32, device=d) for q in QUANTITIES}
        self.stats = {q: (wp.empty(s, dtype=wp.int32, device=d), *(wp.empty(s, dtype=wp.float32, device=d)
                                                                   for _ in range(4))) for q in (*QUANTITIES, FOOTPRINT)}
        self.hist = {q: wp.zeros((s, b), dtype=wp.int32, device=d) for q in (*QUANTITIES, FOOTPRINT)}
        self.bin_extents = tuple(wp.empty((s, b), dtype=wp.float32, device=d) for _ in range(3))
        self._reach: tuple[wp.array, ...] | None = None
        self._shape = shape

    @property
    def _quantities(self) -> tuple[str, ...]:
        """The reduced quantities: the band method's two only when it measures."""
        return QUANTITIES if self.config.method == "band" else QUANTITIES[:3]

    def launch(self, points, region_labels, footprint_forward, planes, ground, pitch: float,
               band_step: float) -> None:
        """Queue the reductions (``footprint_forward``: the candidate pixels' ground positions along
        the walking direction, ``CandidateBuffers.forward``; ``planes``: ``PlaneBuffers``; ``pitch``:
        IMU inclination of the optical axis below the horizon [rad]; ``band_step`` [rad])."""
        if points.shape != self._shape:
            self._allocate(points.shape)
        plane_count = planes.normals.shape[0]
        if self._reach is None or self._reach[0].shape[0] != plane_count:
            self._reach = (wp.empty(plane_count, dtype=wp.int32, device=self.device),
                           *(wp.empty(plane_count, dtype=wp.float32, device=self.device) for _ in range(4)))
        key = self._key(points, region_labels, footprint_forward, planes, ground)
        self._graph.run(key, lambda: self._queue(points, region_labels, footprint_forward, planes, ground, pitch,
                                                 band_step))

    def _key(self, points, region_labels, footprint_forward, planes, ground) -> tuple | None:
        """What the graph's capture depends on; None before the buffers of this size and plane count exist."""
        if points.shape != self._shape or self._reach is None or self._reach[0].shape[0] != planes.normals.shape[0]:
            return None
        return (points.ptr, region_labels.ptr, footprint_forward.ptr, planes.normals.ptr, planes.offsets.ptr,
                planes.labels.ptr, ground.ptr, points.shape, self._reach[0].ptr)

    def captures_next(self, points, region_labels, footprint_forward, planes, ground) -> bool:
        """Whether ``launch`` with these buffers records the stage's graph: a CPU capture must run on its
        own, with no other thread launching on the device meanwhile."""
        return self._graph.captures(self._key(points, region_labels, footprint_forward, planes, ground))

    def _queue(self, points, region_labels, footprint_forward, planes, ground, pitch: float,
               band_step: float) -> None:
        c = self.config
        v = self.values
        gait_from_plane(points, planes.normals, planes.offsets, ground, out=self.gait)
        split_vec3(self.gait, out=(v["x"], v["y"], v["z"]))
        supported_labels(region_labels, self.gait, points, min_height=c.min_height_m,
                         min_neighbours=c.support_neighbours, distance=c.support_distance_m,
                         distance_per_sq_range=c.support_distance_per_m2, out=self.labels)
        if c.method == "band":
            # with camera height 0 the band height is -D sin(alpha); the camera height is added on the host
            band_compensation(depth_from_points(points, out=self.depth), band_count=c.band_count, pitch=pitch,
                              band_step=band_step, camera_height=0.0, distance_out=v["band_d"], height_out=v["band_h"])
        for q in self._quantities:
            count, vmin, vmax, vsum, vmean = label_stats(self.labels, v[q], label_count=self.slots, out=self.stats[q])
            label_range_histograms(self.labels, v[q], vmin, vmax, bin_count=c.bins, out=self.hist[q])
        if c.method == "exact":  # lateral extent and height per distance bin: where a candidate splits
            label_bin_extents(self.labels, v["x"], self.stats["x"][1], self.stats["x"][2], v["y"], v["z"],
                              bin_count=c.bins, out=self.bin_extents)
        # every pixel of each candidate where it meets the ground: the footprint of an obstacle without depth
        count, vmin, vmax, vsum, vmean = label_stats(region_labels, footprint_forward, label_count=self.slots,
                                                     out=self.stats[FOOTPRINT])
        label_range_histograms(region_labels, footprint_forward, vmin, vmax, bin_count=c.bins,
                               out=self.hist[FOOTPRINT])
        # how far each plane reaches ahead: the ground's is the free length of a clear path
        label_stats(planes.labels, v["x"], label_count=planes.normals.shape[0], out=self._reach)

    @property
    def readback(self) -> list[wp.array]:
        """The reductions that ``read`` takes, in its order, to copy back with the frame's others."""
        quantities = (*self._quantities, FOOTPRINT)
        arrays = [a for q in quantities for a in (*self.stats[q][:3], self.hist[q])] + [self._reach[2]]
        if self.config.method == "exact":
            arrays += list(self.bin_extents)
        return arrays

    def read(self, host: list[np.ndarray]) -> dict:
        """The reductions from the host copies of ``readback``: {quantity: (count, min, max,
        histograms)}, and ``reach``: the farthest point ahead of each plane [m]."""
        quantities = (*self._quantities, FOOTPRINT)
        out = {q: tuple(host[4 * k:4 * k + 4]) for k, q in enumerate(quantities)}
        out["reach"] = host[4 * len(quantities)]
        out["bin_extents"] = tuple(host[4 * len(quantities) + 1:])
        return out

    def measure(self, reduced: dict, regions: list[int], camera_height: float) -> dict[int, SlotMeasurement]:
        """Measure candidate slots from ``read``'s reductions: numbers only, no candidate touched, so on CUDA
        it runs while the device still smooths the colour (the similarity stage's ``is_obstacle``, which
        ``annotate`` needs, comes back last).

        Args:
            reduced: ``read``'s reductions.
            regions: The candidates' slots (their ``_region``); those past the stage's ``slots`` are not
                measured.
            camera_height: The camera's height above the ground [m] (the band method's heights).

        Returns:
            {slot: its measurement}, for ``annotate``.
        """
        c = self.config
        exact = c.method == "exact"
        along, up = ("x", "z") if exact else ("band_d", "band_h")
        points = reduced["x"][0].tolist()
        rows = list(dict.fromkeys(r for r in regions if r < self.slots))
        # the cumulative histograms of the candidates that take each quantity's quantiles, in one NumPy call
        # a quantity: each quantile is then a bisection of a list, not a few NumPy calls
        measured = [r for r in rows if points[r] >= c.min_points]
        histograms = {q: _Histograms(reduced[q], measured) for q in dict.fromkeys(("y", along, up))}
        footprint = _Histograms(reduced[FOOTPRINT], [r for r in rows if points[r] < c.min_points])
        extents = reduced["bin_extents"]
        out = {}
        for r in rows:
            if points[r] < c.min_points:
                near_far = None
                if footprint.count[r] > 0:
                    near_far = (self._trimmed(footprint, r, c.footprint_trim_points),
                                self._trimmed(footprint, r, c.footprint_trim_points, from_far=True))
                out[r] = SlotMeasurement(footprint=near_far)
                continue
            if exact:
                parts = self._parts(histograms["x"], r)
                if len(parts) > 1:
                    out[r] = SlotMeasurement(
                        entries=tuple(self._bin_entry(*part, histograms["x"], extents, r) for part in parts),
                        steps=tuple(self._step_cuts(part, histograms["x"], extents, r) for part in parts), split=True)
                    continue
            y_lo = self._trimmed(histograms["y"], r, c.side_trim_points)
            y_hi = self._trimmed(histograms["y"], r, c.side_trim_points, from_far=True)
            d_lo = self._trimmed(histograms[along], r, c.near_trim_points)
            d_hi = self._trimmed(histograms[along], r, c.near_trim_points, from_far=True)
            height = self._top_height(histograms[up], r)
            if not exact:
                height = camera_height + height
            entry = {"distance_min_m": round(d_lo, 4), "distance_max_m": round(d_hi, 4),
                     "lateral_min_m": round(y_lo, 4), "lateral_max_m": round(y_hi, 4),
                     "width_m": round(y_hi - y_lo, 4), "height_m": round(height, 4), "measurement": c.method}
            cuts = None
            if exact and (span := histograms["x"].occupied_span(r)) is not None:
                cuts = self._step_cuts(span, histograms["x"], extents, r)
            out[r] = SlotMeasurement(entries=(entry,), steps=(cuts,))
        return out

    def annotate(self, candidates: list[dict], measurements: dict[int, SlotMeasurement]) -> None:
        """Add ``measure``'s distances, lateral extent, width and height (SPEC section 3) to measured
        candidates, and the footprint's distances and extent to obstacles too short of depth to measure
        (after the similarity stage's ``is_obstacle``); append the farther parts of split candidates and
        the parts of stepped ones to ``candidates``."""
        steps: list[tuple[dict, tuple[dict, ...]]] = []
        for cand in list(candidates):
            m = measurements.get(cand["_region"])
            if m is None:
                continue
            if not m.entries:
                if cand.get("is_obstacle") and m.footprint is not None:
                    self._annotate_footprint(cand, *m.footprint)
                continue
            if m.split:
                self._annotate_parts(cand, candidates, m.entries)
                entries = [cand, *(p for p in candidates if p.get("split_from") == cand["id"])]
            else:
                cand.update(m.entries[0])
                entries = [cand]
            steps += [(entry, cuts) for entry, cuts in zip(entries, m.steps) if cuts]
        # after every candidate and its gap parts, so that their ids do not depend on the step cuts
        for whole, cuts in steps:
            self._annotate_steps(whole, candidates, cuts)

    def _trimmed(self, histograms: _Histograms, r: int, points_before: int, from_far: bool = False) -> float:
        """Slot ``r``'s value with ``points_before`` (at 424x240) of its points before it (from the far end)
        [unit of the quantity]."""
        n = histograms.count[r]
        q = min(self._trim(points_before) / n, self.config.max_trim_share, 0.5) if n else 0.0
        return histograms.quantile(r, 1.0 - q if from_far else q)

    def _trim(self, points_at_reference: int) -> float:
        """A ``*_trim_points`` count for this frame's image size [px], at least 1 point; ``max_trim_share``
        takes an obstacle of fewer than 1 / share points below one (down to its extreme point: its
        near edge nearer, its far and side edges farther out, the safe side)."""
        if points_at_reference <= 0:
            return 0.0
        return max(1.0, round(points_at_reference * self._shape[0] * self._shape[1] / TRIM_REFERENCE_PIXELS))

    def _parts(self, x: _Histograms, r: int) -> list[tuple[int, int]]:
        """Bin ranges (first, last) of slot ``r``'s parts along x (``x``: its histograms): runs of bins with
        points between gaps of at least ``split_gap_m`` (growing with distance), a gap holding only sparse
        bins with fewer than ``min_points`` points together counting as one (``split_gap_sparse_share``); a
        part with fewer than ``min_points`` points joins its neighbour."""
        c = self.config
        counts, lo, hi = x.histograms[r], x.lo[r], x.hi[r]
        width = (hi - lo) / len(counts)
        occupied = np.flatnonzero(counts)
        if width <= 0.0 or occupied.size < 2:
            return [(0, len(counts) - 1)]

        def gaps(bins: np.ndarray) -> list[int]:
            """Indices k of ``bins`` followed by a gap long enough to cut before bins[k + 1]: tested in Python
            on the few bins followed by any gap."""
            ends = bins.tolist()
            cuts = []
            for k in np.flatnonzero(np.diff(bins) > 1).tolist():
                gap_start = lo + (ends[k] + 1) * width
                if (ends[k + 1] - ends[k] - 1) * width >= c.split_gap_m + c.split_gap_per_m2 * (gap_start * gap_start):
                    cuts.append(k)
            return cuts

        # a gap also cuts where only a few sparse points (fewer than a part needs) lie in it
        occupied_counts = counts[occupied]
        dense = occupied[occupied_counts >= c.split_gap_sparse_share * _median(occupied_counts)]
        filled = x.cumulative[r]
        bridged = [k for k in gaps(dense) if filled[dense[k + 1] - 1] - filled[dense[k]] < c.min_points]
        cuts = gaps(occupied)
        if not cuts and not bridged:
            return [(int(occupied[0]), int(occupied[-1]))]
        ends = sorted({*occupied[cuts].tolist(), *dense[bridged].tolist()})
        # the sparse points in a bridged gap start the part after it, whose near edge they may be (a part
        # left with fewer than min_points joins its neighbour below)
        starts = occupied[np.searchsorted(occupied, ends, side="right")].tolist()
        parts = list(zip([int(occupied[0]), *starts], [*ends, int(occupied[-1])]))
        return self._join_small(x, r, parts)

    def _join_small(self, x: _Histograms, r: int, parts: list[tuple[int, int]]) -> list[tuple[int, int]]:
        """Slot ``r``'s parts with fewer than ``min_points`` points joined to their neighbour."""
        merged: list[tuple[int, int]] = []
        for part in parts:
            if merged and (x.points(r, *merged[-1]) < self.config.min_points
                           or x.points(r, *part) < self.config.min_points):
                merged[-1] = (merged[-1][0], part[1])
            else:
                merged.append(part)
        return merged

    def _step_starts(self, occupied: np.ndarray, width: float, lateral_min: np.ndarray, lateral_max: np.ndarray,
                     height_max: np.ndarray) -> list[int]:
        """The occupied bins where a new part starts on a step up onto something wider.

        A step at bin b: b and the ``split_step_window_m`` after it stand more than ``split_step_height_m``
        above the window before and reach more than ``split_step_width_m`` beyond it on a side (medians
        of the bins' top heights and lateral extremes, which a few noisy bins do not move). The start
        moves back over the bins just before b that reach as far sideways (the depth noise of the wider
        object's face spreads its lowest points nearer than the step). What the step rises from must be
        a level top (80 % of its other bins within ``top_band_m``, over the whole part before the step) at
        least two windows long: a tall face rising over several windows, wider with distance as more of it
        enters the view, is not cut into slivers.
        """
        c = self.config
        if c.split_step_height_m <= 0.0:
            return []
        window = max(1, int(round(c.split_step_window_m / width)))
        rise, grow = c.split_step_height_m, c.split_step_width_m
        # a step grows sideways: without lateral extremes that spread that far along the part, none
        if np.ptp(lateral_min[occupied]) <= grow and np.ptp(lateral_max[occupied]) <= grow:
            return []
        # only bins two windows past the part's start that stand a step above a top before them can
        # start one (a window's median is no lower than its lowest top), first against every top
        # before, then against the window's; their windows' median top heights at once (NaN where a
        # window has no points): a loop over every bin in Python cost milliseconds per candidate
        tops = np.full(len(height_max), np.nan, dtype=height_max.dtype)
        tops[occupied] = height_max[occupied]
        lowest_before = np.fmin.accumulate(np.concatenate([[np.nan], tops[:-1]]))
        maybe = np.flatnonzero((height_max[occupied] > lowest_before[occupied].astype(np.float64) + rise)
                               & (occupied - occupied[0] >= 2 * window))
        if not maybe.size:
            return []
        # each such bin's window before it: ``window`` tops, NaN beyond the bins; the one after it lies
        # ``window`` on in ``padded``
        pad = np.full(window, np.nan, dtype=height_max.dtype)
        padded = np.concatenate([pad, tops, pad])
        windows = occupied[maybe][:, None] + np.arange(window)
        above = height_max[occupied[maybe]] > np.fmin.reduce(padded[windows], axis=1).astype(np.float64) + rise
        maybe, windows = maybe[above], windows[above]
        # both windows' medians in one call
        medians = _nan_medians(padded[np.concatenate([windows, windows + window])])
        before_median, after_median = medians[:len(maybe)], medians[len(maybe):]
        # compared in float32, as the tops are
        base_at = (before_median.astype(np.float64) + rise).astype(height_max.dtype)
        rising = (height_max[occupied[maybe]] > base_at) & (after_median > base_at)
        starts: list[int] = []
        for k, base in zip(maybe[rising].tolist(), before_median[rising].tolist()):
            b = occupied[k]
            previous = starts[-1] if starts else int(occupied[0])
            if b - previous < 2 * window:
                continue
            before = occupied[(occupied >= b - window) & (occupied < b)]
            after = occupied[(occupied >= b) & (occupied < b + window)]
            # ... and what it steps onto stays up: the rest of the part, not only its first window
            # (a desk object's rim or a monitor's foot rises for a window or two, then drops back)
            if not np.median(height_max[occupied[k:]]) > base + rise:
                continue
            side_lo, side_hi = float(np.median(lateral_min[before])), float(np.median(lateral_max[before]))
            if not (np.median(lateral_min[after]) < side_lo - grow or np.median(lateral_max[after]) > side_hi + grow):
                continue
            sticks_out = (lateral_min < side_lo - grow) | (lateral_max > side_hi + grow)
            start = k
            while start > 0 and b - occupied[start - 1] <= window and sticks_out[occupied[start - 1]]:
                start -= 1
            # the whole part before the step, not only its last window: clutter whose top wanders
            # (desk objects, a monitor's foot) has a level stretch just before many of its rises
            near = occupied[(occupied >= previous) & (occupied < b)]
            top = near[~sticks_out[near]]
            if top.size and np.subtract(*np.percentile(height_max[top], [90, 10])) <= c.top_band_m:
                starts.append(int(occupied[start]))
        return starts

    def _bin_entry(self, first: int, last: int, x: _Histograms, extents: tuple[np.ndarray, ...], r: int) -> dict:
        """A part of slot ``r`` measured from its distance bins ``first``..``last`` (``x``: the histograms
        along x; ``extents``: ``read``'s ``bin_extents``): trimmed near and far edges, lateral extent and the
        median of its bins' top heights (``_points``: its point count)."""
        c = self.config
        lateral_min, lateral_max, height_max = (a[r] for a in extents)
        n = x.points(r, first, last)
        q = min(self._trim(c.near_trim_points) / n, c.max_trim_share, 0.5)
        near = x.quantile(r, q, first, last)
        far = x.quantile(r, 1.0 - q, first, last)
        bins = slice(first, last + 1)
        occupied = x.histograms[r][bins] > 0
        y_lo, y_hi = float(lateral_min[bins][occupied].min()), float(lateral_max[bins][occupied].max())
        height = float(np.median(height_max[bins][occupied]))
        return {"distance_min_m": round(near, 4), "distance_max_m": round(far, 4),
                "lateral_min_m": round(y_lo, 4), "lateral_max_m": round(y_hi, 4),
                "width_m": round(y_hi - y_lo, 4), "height_m": round(height, 4), "measurement": c.method,
                "_lateral": (y_lo, y_hi), "_points": n}

    @staticmethod
    def _annotate_parts(cand: dict, candidates: list[dict], entries: tuple[dict, ...]) -> None:
        """Give the parts of a candidate split at gaps their measurements (``_bin_entry``'s, nearest first):
        the nearest keeps the candidate's entry, the others are appended with ``split_from``."""
        border = cand["border"]
        for k, entry in enumerate(entries):
            if k == 0:
                part = cand
            else:
                part = {**cand, "id": len(candidates), "split_from": cand["id"], "nearest_m": entry["distance_min_m"],
                        "pixel_count": entry["_points"]}
                candidates.append(part)
            # a cut edge is seen: only the first part can touch the near border, only the last the far one
            part["border"] = [b for b in border if not (b == "far" and k < len(entries) - 1 or b == "near" and k > 0)]
            # the first part keeps the candidate's footprint (``footprint_lateral_m``), the others get their own
            part.update({key: value for key, value in entry.items() if key != "_points" and (k > 0 or key != "_lateral")})
        cand["split_into"] = [p["id"] for p in candidates if p.get("split_from") == cand["id"]]

    def _step_cuts(self, span: tuple[int, int], x: _Histograms, extents: tuple[np.ndarray, ...],
                   r: int) -> tuple[dict, ...] | None:
        """Where a measured obstacle (candidate ``r``'s distance bins ``span``) is cut at steps of its top
        up onto something wider (``_step_starts``): each part's ``_bin_entry``, nearest first, or None
        where it is not cut."""
        first, last = span
        counts = x.histograms[r]
        occupied = first + np.flatnonzero(counts[first:last + 1])
        width = (x.hi[r] - x.lo[r]) / len(counts)
        if width <= 0.0 or occupied.size < 2:
            return None
        # increasing and past ``first``: a start lies within a window before a step two windows on
        starts = self._step_starts(occupied, width, *(a[r] for a in extents))
        if not starts:
            return None
        lasts = [int(occupied[occupied < b][-1]) for b in starts] + [last]
        ranges = self._join_small(x, r, list(zip([first, *starts], lasts)))
        if len(ranges) < 2:
            return None
        return tuple(self._bin_entry(a, b, x, extents, r) for a, b in ranges)

    @staticmethod
    def _annotate_steps(whole: dict, candidates: list[dict], cuts: tuple[dict, ...]) -> None:
        """Append the parts of an obstacle cut at steps (``_step_cuts``) as obstacles of their own, with
        ``merged_into`` the whole's id; the whole keeps its entry and its measurement as one object, and
        gains ``merged_from`` (the parts) and ``merged_by: "step"``: the path decision and the tracker
        take the whole, what touches is stepped over together, and a cut that comes and goes between
        frames does not change what is tracked."""
        base = {k: v for k, v in whole.items() if k not in ("split_from", "split_into", "merged_into")}
        border = whole["border"]
        ids = []
        for k, measured in enumerate(cuts):
            entry = dict(measured)
            part = {**base, "id": len(candidates), "merged_into": whole["id"], "nearest_m": entry["distance_min_m"],
                    "pixel_count": entry.pop("_points")}
            part.update(entry)
            part["border"] = [e for e in border if not (e == "far" and k < len(cuts) - 1 or e == "near" and k > 0)]
            candidates.append(part)
            ids.append(part["id"])
        whole["merged_from"] = ids
        whole["merged_by"] = "step"

    @staticmethod
    def _annotate_footprint(cand: dict, near: float, far: float) -> None:
        """Place an obstacle without enough depth by the ground its pixels cover, height unknown. Its
        sides are where its outermost rays (lateral / forward is constant along a ray) pass the near
        edge: the rays of its upper pixels meet the ground beyond it, the higher the wider, and an
        object widest at its near face (a box, a bin) has its sides there. The ground footprint stays
        in ``footprint_lateral_m``: ``in_path`` and the tracker take it, the safe side for one that
        widens behind its near face."""
        lo, hi = cand.get("_bearing", (np.inf, -np.inf))
        lo, hi = (lo * near, hi * near) if lo <= hi else cand["_lateral"]
        cand.update({"distance_min_m": round(near, 4), "distance_max_m": round(max(far, near), 4),
                     "lateral_min_m": round(lo, 4), "lateral_max_m": round(hi, 4), "width_m": round(hi - lo, 4),
                     "height_unknown": True, "measurement": "footprint"})

    def _top_height(self, heights: _Histograms, r: int) -> float:
        """Median of slot ``r``'s points within ``top_band_m`` below the 98th-percentile height [m]."""
        lo, hi = heights.lo[r], heights.hi[r]
        span = hi - lo
        if span <= 0.0:
            return lo
        top = heights.quantile(r, 0.98)
        bins = len(heights.cumulative[r])

        def centre(k: int) -> float:
            return lo + (k + 0.5) * span / bins

        # the bins whose centres lie from top_band_m below the top to a bin above it: a run of bins, as the
        # centres grow with the bin
        first = bisect_left(range(bins), top - self.config.top_band_m, key=centre)
        last = bisect_right(range(bins), top + span / bins, key=centre) - 1
        if first > last or not heights.points(r, first, last):
            return top
        return heights.quantile(r, 0.5, first, last)
