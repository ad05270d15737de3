"""Stage 1b of the paper: tell obstacles from depth-sensing artefacts by comparing each candidate
with the ground next to it.

Appearance: the colour image is normalised against the light (grey world: each channel's image
mean scaled to 0.5), reduced (``color_scale``), flattened by L0 gradient minimisation, and
histogrammed in ``color_bins_per_channel``^3 joint bins. Only windows around the candidates that
can give colour evidence are normalised and smoothed (``color_extent``): the decision reads no
other colour pixel, and L0 over the whole image cost most of the frame on a CPU. Shape: the depth
image's Sobel gradients give each pixel a gradient orientation (18 bins over -90..90 deg) and a
2-D surface-normal angle (36 bins over -180..180 deg). Each candidate's three histograms are compared with those of its
ground sample (ground inliers in its bounding box grown by ``ground_margin``) by the Euclidean
distance of the normalised histograms; a candidate is an obstacle when its colour distance or
either shape distance exceeds its threshold. A histogram with fewer than ``min_samples`` pixels
is no evidence: its distance is reported as 0 and cannot make the candidate an obstacle.

One shape cue is added to the paper's: elevation, the fraction of the candidate's pixels whose
valid depth stands more than ``min_elevation_m`` off the ground plane. A floor-coloured box seen
from above shows mostly its top, whose colour and depth-gradient field are the floor's, so neither
histogram separates it; its height does. Depth dropouts have no valid depth and speckle has few
valid pixels, so neither reaches ``elevation_threshold``.
"""

from dataclasses import dataclass
from functools import partial

import numpy as np
import warp as wp

from exocross.kernels import (ColorNormalization, HistogramCues, L0Buffers, SimilarityBuffers, channel_means,
                              color_bin_indices, ground_sample_boxes, l0_smooth, normalize_color, similarity_histograms)

from .errors import PipelineError, check_ranges
from .replay import LaunchGraph

METRICS = ("color", "orientation", "normal")
"""The paper's three histogram distances, in SPEC ``similarity``; ``elevation`` is added beside them."""


@dataclass(frozen=True, kw_only=True)
class SimilarityConfig:
    """Noise-vs-obstacle metric settings; thresholds default to the paper's."""

    color_threshold: float = 0.35
    """Colour histogram distance above which a candidate looks unlike the ground."""
    orientation_threshold: float = 0.2
    """Gradient-orientation histogram distance above which its shape differs."""
    normal_threshold: float = 0.25
    """Surface-normal histogram distance above which its shape differs."""
    elevation_cue: bool = True
    """Use the added elevation cue; False keeps the paper's rule exactly (colour or shape histograms)."""
    elevation_threshold: float = 0.5
    """Fraction of a candidate's pixels that must have valid depth off the ground plane for its
    height alone to make it an obstacle."""
    min_elevation_m: float = 0.015
    """A point farther than this from the ground plane stands off it [m], as for the measurement
    (``MeasureConfig.min_height_m``): a floor-coloured box 2-4 cm high is found by this cue alone (4 cm
    missed it; at 2 cm half of a 2 cm box's noisy points fell short, and the simulated user walked into
    two such boxes called noise). Depth noise stays out: a window of floor that the ground's raised
    test takes off the ground stands about 1.2 cm high, speckle has too few valid pixels and dropouts
    none."""
    color_normalization: str = "grey_world"
    """"grey_world", "chromaticity" or "unit" (see ``exocross.kernels.ColorNormalization``)."""
    color_bins_per_channel: int = 5
    """Colour bins per channel; the histogram has this cubed. Odd, so the grey-world mean (0.5)
    sits inside a bin, not on an edge where noise would split the floor between two bins."""
    color_scale: int | None = None
    """Colour is reduced by this factor before L0 smoothing (the L0 cost falls with its square); None:
    2 up to 424 px wide, then growing with the width so the reduced image stays about 212 px wide
    (3 at 640x480, 5 at 1024x768): the colour histograms need no more pixels at a finer camera mode."""
    color_extent: str = "candidates"
    """Where colour is normalised, reduced and L0-smoothed: "candidates" (the ground sample box of
    each candidate with at least ``min_samples`` pixels, overlapping boxes joined; on CUDA this reads
    the candidate boxes back mid-frame) or "image" (the whole image, as in the paper). The smoothing
    differs only near a window's edge (``color_window_pad_px``)."""
    color_window_pad_px: int = 8
    """A colour window reaches this far beyond its ground sample box [px of the reduced image], so
    L0's circular boundary (a window's opposite edges meet in its FFT) stays off the sampled pixels."""
    l0_lambda: float = 0.02
    """L0 smoothing weight lambda (Xu et al. 2011)."""
    l0_kappa: float = 4.0
    """L0 beta growth factor kappa: 4.0 takes 11 FFT iterations where Xu et al.'s 2.0 takes 22;
    bench/similarity_report.py finds the same decisions as kappa 2 at full size on its cases."""
    min_gradient_m_per_px: float = 0.0005
    """Depth gradients weaker than this have no direction [m/px]."""
    gradient_stride_px: int | None = None
    """Tap spacing of the Sobel depth gradient [px]; None uses the normal estimate's stride, so D4xx
    noise does not scatter the floor's gradient directions."""
    orientation_bins: int = 18
    """Gradient-orientation bins over -90..90 deg."""
    normal_bins: int = 36
    """Surface-normal-angle bins over -180..180 deg."""
    ground_margin: float = 0.5
    """The ground sample box grows by this fraction of the candidate's size on each side."""
    ground_min_margin_px: int = 8
    """...and by at least this many pixels [px]."""
    min_samples: int = 30
    """Histograms with fewer pixels give no evidence [px]."""
    sample_pixels: int = 4096
    """The ground sample of a candidate whose box holds more pixels than this is histogrammed on a
    grid of about this many (every k-th row and column; the candidate's own pixels all count); 0
    takes every pixel. A normalised histogram of a few thousand floor pixels is as good as of all of
    them, and the pass costs what it counts [px]."""
    corridor_width_m: float = 0.6
    """Width of the walking corridor for ``in_path``, centred on the walking direction [m]."""
    max_candidates: int = 64
    """Candidate regions measured per frame; regions numbered past it stay obstacles (safe side)."""

    def __post_init__(self):
        checks = [
            ("color_threshold", self.color_threshold > 0.0),
            ("orientation_threshold", self.orientation_threshold > 0.0),
            ("normal_threshold", self.normal_threshold > 0.0),
            ("elevation_threshold", 0.0 < self.elevation_threshold <= 1.0),
            ("min_elevation_m", self.min_elevation_m > 0.0),
            ("color_normalization", self.color_normalization in ("grey_world", "chromaticity", "unit")),
            ("color_bins_per_channel", 1 <= self.color_bins_per_channel <= 16),
            ("color_scale", self.color_scale is None or 1 <= self.color_scale <= 8),
            ("color_extent", self.color_extent in ("candidates", "image")),
            ("color_window_pad_px", 0 <= self.color_window_pad_px <= 64),
            ("l0_lambda", self.l0_lambda > 0.0),
            ("l0_kappa", self.l0_kappa > 1.0),
            ("min_gradient_m_per_px", self.min_gradient_m_per_px >= 0.0),
            ("gradient_stride_px", self.gradient_stride_px is None or 1 <= self.gradient_stride_px <= 16),
            ("orientation_bins", self.orientation_bins >= 2),
            ("normal_bins", self.normal_bins >= 2),
            ("ground_margin", self.ground_margin >= 0.0),
            ("ground_min_margin_px", self.ground_min_margin_px >= 1),
            ("min_samples", self.min_samples >= 1),
            ("sample_pixels", self.sample_pixels == 0 or self.sample_pixels >= 64),
            ("corridor_width_m", self.corridor_width_m > 0.0),
            ("max_candidates", self.max_candidates >= 1),
        ]
        check_ranges("similarity", self, checks)


def color_scale_for(config: SimilarityConfig, width: int) -> int:
    """The colour reduction factor at an image width [px] (``SimilarityConfig.color_scale``)."""
    if config.color_scale is not None:
        return config.color_scale
    return max(2, round(width / _REDUCED_COLOR_WIDTH_PX))


def histogram_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Euclidean distance of two histograms after normalising each to sum 1 (0 if either is empty)."""
    sa, sb = a.sum(), b.sum()
    if sa == 0 or sb == 0:
        return 0.0
    return float(np.linalg.norm(a / sa - b / sb))


_REDUCED_COLOR_WIDTH_PX = 212
"""Width of the reduced colour image that ``color_scale`` None aims at [px]."""


def _fast_side(needed: int, limit: int) -> int:
    """A colour window's side [px of the reduced image]: the smallest even length from ``needed`` whose
    prime factors are 2, 3 and 5, so the FFT has only fast radices (sides of 8 x 17 and 8 x 19 px, the
    multiples of 8 used before, took 1.4-1.8x as long as the next such length) and a candidate moving by
    a pixel mostly keeps its window size and spectral filters; ``limit`` (the image's side) when none fits."""
    for side in range(needed + needed % 2, limit + 1, 2):
        rest = side
        for prime in (2, 3, 5):
            while rest % prime == 0:
                rest //= prime
        if rest == 1:
            return side
    return limit


def _snap(window: tuple[int, int, int, int], rows: int, cols: int) -> tuple[int, int, int, int]:
    """Grow a window (v0, u0, v1, u1) to sides of ``_fast_side`` lengths, inside the image."""
    v0, u0, v1, u1 = window
    height, width = _fast_side(v1 - v0, rows), _fast_side(u1 - u0, cols)
    v0, u0 = min(v0, rows - height), min(u0, cols - width)
    return v0, u0, v0 + height, u0 + width


def _join_overlapping(windows: list[tuple[int, int, int, int]], rows: int,
                      cols: int) -> list[tuple[int, int, int, int]]:
    """Replace overlapping windows by their snapped union until none overlap: each reduced pixel is
    smoothed once, by one window."""
    joined = sorted(windows)
    changed = True
    while changed:
        changed = False
        for a in range(len(joined)):
            for b in range(a + 1, len(joined)):
                p, q = joined[a], joined[b]
                if p[0] < q[2] and q[0] < p[2] and p[1] < q[3] and q[1] < p[3]:
                    joined[a] = _snap((min(p[0], q[0]), min(p[1], q[1]), max(p[2], q[2]), max(p[3], q[3])), rows, cols)
                    del joined[b]
                    changed = True
                    break
            if changed:
                break
    return joined


class SimilarityStage:
    """Histograms on the device, distances and decisions on the host after the frame's read-back.

    Args:
        config: Stage settings.
        device: Warp device.
        graph: On CUDA, replay each colour window's reduction, L0 smoothing and binning as one CUDA graph
            (from the second window of a frame size on, whatever the window's size), and the colour's
            upload and the histogram pass.
    """

    def __init__(self, config: SimilarityConfig, *, device: wp.DeviceLike = None, graph: bool = True):
        self.config = config
        self.device = wp.get_device(device)
        self._graph = graph
        self._shape: tuple[int, int] | None = None
        c = config
        self.histograms = SimilarityBuffers(self.device, slots=c.max_candidates,
                                            color_bins=c.color_bins_per_channel ** 3,
                                            orientation_bins=c.orientation_bins, normal_bins=c.normal_bins)
        self.color_means = wp.zeros(3, dtype=wp.float32, device=self.device)
        self._color_sums = wp.zeros(3, dtype=wp.int32, device=self.device)
        self.color_slots = wp.zeros(c.max_candidates, dtype=wp.int32, device=self.device)
        self._slots_host = (self.color_slots if self.device.is_cpu else
                            wp.zeros(c.max_candidates, dtype=wp.int32, device="cpu", pinned=True))
        # on CUDA the colour's upload and grey-world means, and the histogram pass (its buffers'
        # clearing included), replay as graphs: their arguments stay the same from frame to frame. Not
        # on the CPU, where a capture would also record the measure stage's launches on its thread.
        self._color_graph = LaunchGraph(self.device, enabled=graph and self.device.is_cuda)
        self._histogram_graph = LaunchGraph(self.device, enabled=graph and self.device.is_cuda)
        self.color_windows: list[tuple[int, int, int, int]] = []
        """The last frame's colour windows (v0, u0, v1, u1) [px of the reduced image, ends exclusive]."""

    def _allocate(self, shape: tuple[int, int]) -> None:
        self.color_factor = f = color_scale_for(self.config, shape[1])
        self.color_u8 = wp.empty((*shape, 3), dtype=wp.uint8, device=self.device)
        # the frame's colour is written straight into the CPU buffer, or into a pinned staging copy (a
        # new host array per frame took 3 ms of a 640x480 frame in a profile on the loaded 2-core VM,
        # most of it allocation)
        self._color_host = (self.color_u8 if self.device.is_cpu else
                            wp.empty((*shape, 3), dtype=wp.uint8, device="cpu", pinned=True))
        self.color_bins = wp.full((shape[0] // f, shape[1] // f), -1, dtype=wp.int32, device=self.device)
        # one set of window buffers of the reduced image's size: each window is reduced into their
        # top-left and smoothed at its own size (``L0Buffers.size``), so one CUDA graph of the smoothing
        # serves windows of every size (a graph per size was captured, or launched directly, whenever a
        # walk met a new size: every few frames)
        self._reduced = wp.empty((*self.color_bins.shape, 3), dtype=wp.float32, device=self.device)
        self._smoothed = wp.empty_like(self._reduced)
        # the window being smoothed, (rows, cols, v0, u0) of the reduced image on the device: its reduction,
        # smoothing (its first two entries are the L0 size) and binning read it at launch, so one graph
        # of the three serves every window of a frame size
        self._window = wp.zeros(4, dtype=wp.int32, device=self.device)
        self._l0 = L0Buffers(self._reduced, size=self._window[:2])
        # on the CPU, the whole reduced image normalised at once (``stage_color`` with ``whole_image``), which
        # the windows are then copied from
        self._reduced_image = wp.empty_like(self._reduced) if self.device.is_cpu else None
        self._reduced_image_current = False  # it holds this frame's colour
        self._l0_graph = LaunchGraph(self.device, enabled=self._graph and self.device.is_cuda)
        # each window in a row of its own: the copies to the device run after the host moved on
        self._window_rows = wp.zeros((self.config.max_candidates, 4), dtype=wp.int32, device="cpu",
                                     pinned=self.device.is_cuda)
        self._shape = shape

    def allocated_for(self, shape: tuple[int, int]) -> bool:
        """Whether the stage's buffers are those of frames of ``shape`` (H, W) [px]: ``stage_color`` and
        ``launch_shape`` write into them from a second thread, before ``launch`` could allocate."""
        return self._shape == shape

    def _plan_color_windows(self, boxes) -> tuple[list[tuple[int, int, int, int]], np.ndarray]:
        """Windows of the reduced colour image to smooth, and the slots whose ground sample box they cover
        (``boxes``: as ``launch`` takes them)."""
        c = self.config
        rows, cols = self.color_bins.shape
        slots = np.zeros(c.max_candidates, np.int32)
        if c.color_extent == "image":
            slots[:] = 1
            return [(0, 0, rows, cols)], slots
        count, pixel_count, bbox = boxes
        count = min(int(count[0]), c.max_candidates)
        # a region with fewer pixels than a histogram needs gives no colour evidence: no window for it
        used = np.flatnonzero(pixel_count[:count] >= c.min_samples)
        slots[used] = 1
        samples = ground_sample_boxes(bbox[used], margin=c.ground_margin, min_margin=c.ground_min_margin_px)
        f, pad = self.color_factor, c.color_window_pad_px
        windows = [_snap((max(v0 // f - pad, 0), max(u0 // f - pad, 0), min(v1 // f + 1 + pad, rows),
                          min(u1 // f + 1 + pad, cols)), rows, cols) for u0, v0, u1, v1 in samples]
        return _join_overlapping(windows, rows, cols), slots

    def launch(self, points: wp.array, color: np.ndarray | None, plane_labels: wp.array, plane_normals: wp.array,
               plane_offsets: wp.array, candidates, default_stride: int,
               boxes: tuple[np.ndarray, np.ndarray, np.ndarray], boxes_ready: wp.Event | None,
               shape_histograms: bool = True, color_staged: bool = False) -> None:
        """Queue the histograms of this frame's candidates.

        Args:
            points, plane_labels, plane_normals, plane_offsets: The frame's cloud and planes, on the device.
            color: The frame's colour (H, W, 3) uint8 on the host, or None.
            candidates: The ground stage's ``CandidateBuffers``.
            default_stride: The normal estimate's stride [px].
            boxes: Host copies of ``candidates``' count, pixel_count and bbox (``GroundStage.boxes``), which
                plan the colour windows.
            boxes_ready: On CUDA, the event after which ``boxes`` hold this frame's values (their transfer
                is queued, not done): waited for only when there are windows to plan, after the colour's
                upload is queued. None on the CPU, where they are current.
            shape_histograms: False leaves the shape histograms to ``launch_shape`` (on the CPU, on the
                measure stage's thread while this one smooths the colour); the colour's are counted here.
            color_staged: ``stage_color`` already ran on this frame's ``color`` (on the CPU, on the second
                thread beside the ground stage).
        """
        if self.device.is_cuda and boxes_ready is None:
            raise PipelineError("similarity: on CUDA the boxes' transfer needs its event (boxes_ready)")
        c = self.config
        if points.shape != self._shape:
            self._allocate(points.shape)
            color_staged = False  # staged, if at all, into the buffers of another size
        self.has_color = color is not None
        self.color_windows = []
        slots = np.zeros(c.max_candidates, np.int32)
        if color is not None:
            if not color_staged:
                self.stage_color(color)
            mode = ColorNormalization[c.color_normalization.upper()]
            if boxes_ready is not None and c.color_extent == "candidates":
                wp.synchronize_event(boxes_ready)
            self.color_windows, slots = self._plan_color_windows(boxes)

            def smooth_window(reduce: bool):
                if reduce:
                    normalize_color(self.color_u8, mode=mode, factor=self.color_factor, means=self.color_means,
                                    out=self._reduced, window=self._window)
                l0_smooth(self._reduced, lam=c.l0_lambda, kappa=c.l0_kappa, out=self._smoothed, buffers=self._l0)
                color_bin_indices(self._smoothed, bins_per_channel=c.color_bins_per_channel, out=self.color_bins,
                                  window=self._window)

            rows = self._window_rows.numpy()
            # on the CPU the staged whole reduced image holds each window's reduction: copied, not redone
            copied = self._reduced_image_current
            for k, (v0, u0, v1, u1) in enumerate(self.color_windows):
                rows[k] = (v1 - v0, u1 - u0, v0, u0)
                wp.copy(self._window, self._window_rows[k])
                if copied:
                    np.copyto(self._reduced.numpy()[:v1 - v0, :u1 - u0], self._reduced_image.numpy()[v0:v1, u0:u1])
                self._l0_graph.run((self._reduced.ptr, self.color_u8.ptr, self.color_bins.ptr, mode, copied),
                                   partial(smooth_window, not copied))
        self._slots_host.numpy()[...] = slots
        cues = HistogramCues.ALL if shape_histograms else HistogramCues.COLOR

        def histograms():
            if self._slots_host is not self.color_slots:
                wp.copy(self.color_slots, self._slots_host)
            self._count(points, plane_labels, plane_normals, plane_offsets, candidates, default_stride, cues)

        key = (points.ptr, points.shape, plane_labels.ptr, plane_normals.ptr, plane_offsets.ptr, candidates.labels.ptr,
               self.color_bins.ptr, default_stride, cues)
        self._histogram_graph.run(key, histograms)

    def stage_color(self, color: np.ndarray, whole_image: bool = False) -> None:
        """Copy the frame's colour (H, W, 3) uint8 to the device and queue its grey-world channel means,
        the part of ``launch``'s colour work that needs no other stage's output. On the CPU it may run on
        a second thread beside the geometry and ground stages: it writes only ``color_u8`` (and its
        staging copy), ``color_means``, their scratch sums and the whole reduced image, which no stage
        before ``launch`` touches; the buffers of the frame's size must exist (a frame of this size ran
        ``launch`` before).

        Args:
            color: The frame's colour, as ``launch`` takes it.
            whole_image: Also normalise and reduce the whole image (CPU only), so that ``launch`` copies
                each colour window from it instead of normalising the window: more work, worth it where
                it is hidden beside another thread's.
        """
        if whole_image and self._reduced_image is None:
            raise PipelineError("similarity: the whole reduced image is normalised on the CPU only")
        self._color_host.numpy()[...] = color
        mode = ColorNormalization[self.config.color_normalization.upper()]

        def prepare_color():
            if self._color_host is not self.color_u8:
                wp.copy(self.color_u8, self._color_host)  # asynchronous from pinned memory
            if mode == ColorNormalization.GREY_WORLD:
                channel_means(self.color_u8, out=self.color_means, scratch=self._color_sums)

        self._color_graph.run((self.color_u8.ptr, self.color_u8.shape, mode), prepare_color)
        self._reduced_image_current = False
        if whole_image:
            normalize_color(self.color_u8, mode=mode, factor=self.color_factor, means=self.color_means,
                            out=self._reduced_image)
            self._reduced_image_current = True

    def launch_shape(self, points: wp.array, plane_labels: wp.array, plane_normals: wp.array, plane_offsets: wp.array,
                     candidates, default_stride: int) -> None:
        """Count the shape histograms (orientation, normal, elevation) that ``launch`` with
        ``shape_histograms`` False leaves out, directly (no graph). They read no colour, so on the CPU they
        run on a second thread while ``launch`` smooths the colour, writing buffers it does not touch;
        the frame's buffers must be allocated (a frame of this size ran ``launch`` before). Arguments as
        ``launch`` takes them."""
        self._count(points, plane_labels, plane_normals, plane_offsets, candidates, default_stride,
                    HistogramCues.SHAPE)

    def _count(self, points, plane_labels, plane_normals, plane_offsets, candidates, default_stride: int,
               cues: HistogramCues) -> None:
        c = self.config
        similarity_histograms(candidates.labels, plane_labels, points, plane_normals, plane_offsets,
                              candidates.ground, candidates.bbox, candidates.count, self.color_bins,
                              self.color_slots, self.histograms, color_factor=self.color_factor,
                              gradient_stride=c.gradient_stride_px or default_stride,
                              min_gradient=c.min_gradient_m_per_px, margin=c.ground_margin,
                              min_margin=c.ground_min_margin_px, min_elevation=c.min_elevation_m,
                              sample_pixels=c.sample_pixels, cues=cues)

    @property
    def readback(self) -> list[wp.array]:
        """The histogram arrays that ``annotate`` takes (``SimilarityBuffers.all`` order)."""
        return list(self.histograms.all())

    def annotate(self, candidates: list[dict], histograms: tuple[np.ndarray, ...]) -> None:
        """Add ``similarity``, ``is_obstacle`` and ``in_path`` to each candidate dict (in place)."""
        c = self.config
        thresholds = {"color": c.color_threshold, "orientation": c.orientation_threshold,
                      "normal": c.normal_threshold}
        region_hist = dict(zip(METRICS, histograms[:3]))
        ground_hist = dict(zip(METRICS, histograms[3:6]))
        elevation = histograms[6]
        for cand in candidates:
            r = cand["_region"]
            lo, hi = cand["_lateral"]
            cand["in_path"] = bool(lo <= c.corridor_width_m / 2 and hi >= -c.corridor_width_m / 2)
            if r >= c.max_candidates:
                cand["is_obstacle"] = True  # not measured: never dismiss it as noise
                continue
            distances, samples, evidence = {}, {}, False
            for m in METRICS:
                a, b = region_hist[m][r], ground_hist[m][r]
                samples[m] = int(min(a.sum(), b.sum()))
                enough = samples[m] >= c.min_samples and not (m == "color" and not self.has_color)
                distances[m] = round(histogram_distance(a, b), 4) if enough else 0.0
                evidence |= enough
            near, off = (int(x) for x in elevation[r])
            samples["elevation"] = near + off
            distances["elevation"] = round(off / cand["pixel_count"], 4) if near + off >= c.min_samples else 0.0
            evidence |= c.elevation_cue and near + off >= c.min_samples
            cand["similarity"] = distances
            cand["similarity_samples"] = samples
            cand["similarity_evidence"] = bool(evidence)
            cand["is_obstacle"] = (any(distances[m] > thresholds[m] for m in METRICS)
                                   or (c.elevation_cue and distances["elevation"] >= c.elevation_threshold))
