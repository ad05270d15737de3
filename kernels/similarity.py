"""Per-candidate histograms for the noise-vs-obstacle metric: colour, gradient orientation and 2-D
surface normal of each candidate region and of a ground sample around it, and the region's
elevation (how many of its valid points stand off the ground plane).

The ground sample of a candidate is every ground inlier inside its bounding box grown by
``margin`` times its size (at least ``min_margin`` pixels) on each side: floor right next to the
hole, so a lighting gradient across the floor changes both histograms alike.

One pass visits only those boxes: each thread takes one candidate's row (or a run of 32 pixels of it
on CUDA, ``run_span``) and computes the depth gradient, its two angles and their bins where it counts
them, so no full-image gradient, angle or bin image is made; it adds each run of pixels with the same
bin once.
"""

from enum import IntFlag

import numpy as np
import warp as wp

from ._checks import check_array
from ._floats import is_nan
from ._launch import run_span, span_first
from ._storage import ArrayGroup
from .errors import KernelError, ShapeError
from .gradients import GradientKernel, angle_bin_edges, gradient_angle_bins, sobel_gradient, stencil_weights

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated


def ground_sample_boxes(bbox: np.ndarray, *, margin: float, min_margin: int) -> np.ndarray:
    """The ground sample boxes of regions, as the histogram kernel grows them (not clipped).

    Args:
        bbox: Region boxes (u0, v0, u1, v1) [px], shape (R, 4), int.
        margin, min_margin: As ``similarity_histograms`` takes them.

    Returns:
        Grown boxes (u0, v0, u1, v1) [px], shape (R, 4), int64.
    """
    bbox = np.asarray(bbox, np.int64).reshape(-1, 4)
    size = bbox[:, 2:] - bbox[:, :2] + 1
    grow = np.maximum((margin * size.astype(np.float32)).astype(np.int64), min_margin)
    return np.concatenate([bbox[:, :2] - grow, bbox[:, 2:] + grow], axis=1)


class HistogramCues(IntFlag):
    """Which of ``similarity_histograms``' histograms a pass counts: the two parts write disjoint
    buffers, so they may run on two CPU threads at once, the shape part while the colour is smoothed."""

    SHAPE = 1
    """Gradient orientation, surface normal and elevation: they read depth only."""
    COLOR = 2
    """Colour: reads the colour bins."""
    ALL = 3
    """Both in one pass."""


@wp.func
def _run_key(bin: int, in_region: bool) -> int:
    """A pixel's bin with where it counts (region or ground sample) in one key, -1 for no bin."""
    if bin < 0:
        return -1
    return 2 * bin + wp.where(in_region, 1, 0)


@wp.func
def _add_run(region_out: wp.array2d[wp.int32], ground_out: wp.array2d[wp.int32], slot: int, key: int, count: int):
    """Count a run of ``count`` pixels with one ``_run_key`` (-1: none) in a slot's histogram."""
    if key < 0 or count == 0:
        return
    if key % 2 == 1:
        wp.atomic_add(region_out, slot, key / 2, count)
    else:
        wp.atomic_add(ground_out, slot, key / 2, count)


@wp.func
def _extend_run(region_out: wp.array2d[wp.int32], ground_out: wp.array2d[wp.int32], slot: int, key: int,
                run: wp.vec2i) -> wp.vec2i:
    """The run (key, pixels) extended by a pixel with ``key``: where the key changes, the run so far is
    counted in the slot's histogram and a new one starts."""
    if key == run[0]:
        return wp.vec2i(key, run[1] + 1)
    _add_run(region_out, ground_out, slot, run[0], run[1])
    return wp.vec2i(key, 1)


@wp.kernel
def _similarity_histograms_kernel(
    region_labels: wp.array2d[wp.int32],
    plane_labels: wp.array2d[wp.int32],
    points: wp.array2d[wp.vec3],
    plane_normals: wp.array[wp.vec3],
    plane_offsets: wp.array[float],
    ground: wp.array[wp.int32],
    bbox: wp.array2d[wp.int32],
    region_count: wp.array[wp.int32],
    color_bins: wp.array2d[wp.int32],
    color_slots: wp.array[wp.int32],
    color_factor: int,
    side: float,
    centre: float,
    norm: float,
    stride: int,
    min_gradient: float,
    orientation_edges: wp.array[wp.vec3],
    normal_edges: wp.array[wp.vec3],
    margin: float,
    min_margin: int,
    min_elevation: float,
    sample_pixels: int,
    cues: int,
    span: int,
    region_color_out: wp.array2d[wp.int32],
    region_orientation_out: wp.array2d[wp.int32],
    region_normal_out: wp.array2d[wp.int32],
    ground_color_out: wp.array2d[wp.int32],
    ground_orientation_out: wp.array2d[wp.int32],
    ground_normal_out: wp.array2d[wp.int32],
    region_elevation_out: wp.array2d[wp.int32],
):
    s, i, t = wp.tid()
    slots = wp.min(region_count[0], region_color_out.shape[0])
    if s >= slots:
        return
    u0 = bbox[s, 0]
    v0 = bbox[s, 1]
    u1 = bbox[s, 2]
    v1 = bbox[s, 3]
    if u1 < u0:  # region without pixels
        return
    mu = wp.max(int(margin * float(u1 - u0 + 1)), min_margin)
    mv = wp.max(int(margin * float(v1 - v0 + 1)), min_margin)
    if i < v0 - mv or i > v1 + mv:
        return
    g = ground[0]
    # the ground of a large box is histogrammed on a grid of about sample_pixels pixels: the histograms
    # are compared normalised, and a few thousand floor pixels fix its as well as all of them (the
    # region keeps every pixel: a sparse region in a large box would be left with too few)
    step = int(1)
    if sample_pixels > 0:
        area = float((u1 - u0 + 1 + 2 * mu) * (v1 - v0 + 1 + 2 * mv))
        step = wp.max(int(wp.sqrt(area / float(sample_pixels))), 1)
    on_grid_row = (i - (v0 - mv)) % step == 0
    first = span_first(t, span)
    j = wp.max(first, u0 - mu) - 1
    stop = wp.min(wp.min(first + span, region_labels.shape[1]), u1 + mu + 1)
    with_shape = (cues & 1) != 0
    with_color = False
    if (cues & 2) != 0:
        with_color = color_slots[s] != 0
    if not (with_shape or with_color):
        return
    # runs of pixels with the same bin along the row, one atomic per run and histogram: a smooth surface
    # keeps its orientation and normal bins for many pixels, and a thread per pixel queued each pixel's
    # atomics on the same few bins of a slot
    color_run = wp.vec2i(-1, 0)
    orientation_run = wp.vec2i(-1, 0)
    normal_run = wp.vec2i(-1, 0)
    elevation_run = wp.vec2i(-1, 0)
    while j + 1 < stop:
        j += 1
        r = region_labels[i, j]
        in_region = r == s
        if not in_region and ((r >= 0 and r < slots) or g < 0 or plane_labels[i, j] != g):
            continue  # another candidate, or not ground
        if not in_region and (not on_grid_row or (j - (u0 - mu)) % step != 0):
            continue
        if with_color:
            cb = color_bins[wp.min(i / color_factor, color_bins.shape[0] - 1),
                            wp.min(j / color_factor, color_bins.shape[1] - 1)]
            color_run = _extend_run(region_color_out, ground_color_out, s, _run_key(cb, in_region), color_run)
        if with_shape:
            bins = gradient_angle_bins(sobel_gradient(points, i, j, side, centre, norm, stride), min_gradient,
                                       orientation_edges, normal_edges)
            orientation_run = _extend_run(region_orientation_out, ground_orientation_out, s,
                                          _run_key(bins[0], in_region), orientation_run)
            normal_run = _extend_run(region_normal_out, ground_normal_out, s, _run_key(bins[1], in_region), normal_run)
            if in_region and g >= 0:
                p = points[i, j]
                if not is_nan(p[2]):
                    # bin 0: valid depth near the ground plane; bin 1: standing off it (above or below); region
                    # pixels only, so both sides of the run are the region's histogram
                    height = wp.dot(plane_normals[g], p) + plane_offsets[g]
                    elevation = _run_key(wp.where(wp.abs(height) > min_elevation, 1, 0), True)
                    elevation_run = _extend_run(region_elevation_out, region_elevation_out, s, elevation, elevation_run)
    _add_run(region_color_out, ground_color_out, s, color_run[0], color_run[1])
    _add_run(region_orientation_out, ground_orientation_out, s, orientation_run[0], orientation_run[1])
    _add_run(region_normal_out, ground_normal_out, s, normal_run[0], normal_run[1])
    _add_run(region_elevation_out, region_elevation_out, s, elevation_run[0], elevation_run[1])


class SimilarityBuffers:
    """Histogram buffers for the first ``slots`` candidate regions of a frame.

    Args:
        device: Warp device.
        slots: Regions measured per frame (regions numbered past it get no histograms).
        color_bins, orientation_bins, normal_bins: Bin counts of the three histograms.
    """

    def __init__(self, device, *, slots: int = 64, color_bins: int = 64, orientation_bins: int = 18,
                 normal_bins: int = 36):
        self.device = wp.get_device(device)
        self.slots = slots
        widths = (color_bins, orientation_bins, normal_bins) * 2 + (2,)
        self._histograms = ArrayGroup(device, [((slots, width), wp.int32) for width in widths])
        (self.region_color, self.region_orientation, self.region_normal, self.ground_color, self.ground_orientation,
         self.ground_normal, self.region_elevation) = self._histograms.arrays
        self.orientation_edges = wp.array(angle_bin_edges(-np.pi / 2, orientation_bins), dtype=wp.vec3, device=device)
        self.normal_edges = wp.array(angle_bin_edges(-np.pi, normal_bins), dtype=wp.vec3, device=device)

    def clear(self, cues: HistogramCues = HistogramCues.ALL) -> None:
        """Zero the histograms of ``cues`` (queued on the device: one memset for all of them, one per array
        for a part)."""
        if cues == HistogramCues.ALL:
            self._histograms.zero_()
            return
        for histogram in self.of(cues):
            histogram.zero_()

    def of(self, cues: HistogramCues) -> tuple[wp.array, ...]:
        """The histogram arrays that a pass counting ``cues`` writes, in ``all``'s order."""
        if cues == HistogramCues.COLOR:
            return self.region_color, self.ground_color
        if cues == HistogramCues.SHAPE:
            return (self.region_orientation, self.region_normal, self.ground_orientation, self.ground_normal,
                    self.region_elevation)
        return self.all()

    def all(self) -> tuple[wp.array, ...]:
        """The seven histogram arrays: region colour, orientation, normal; ground colour,
        orientation, normal; region elevation (valid pixels near / off the ground plane)."""
        return (self.region_color, self.region_orientation, self.region_normal, self.ground_color,
                self.ground_orientation, self.ground_normal, self.region_elevation)


def similarity_histograms(
    region_labels: wp.array,
    plane_labels: wp.array,
    points: wp.array,
    plane_normals: wp.array,
    plane_offsets: wp.array,
    ground: wp.array,
    bbox: wp.array,
    region_count: wp.array,
    color_bins: wp.array,
    color_slots: wp.array,
    buffers: SimilarityBuffers,
    *,
    color_factor: int = 1,
    gradient_kernel: GradientKernel = GradientKernel.SOBEL,
    gradient_stride: int = 1,
    min_gradient: float = 0.0,
    margin: float = 0.5,
    min_margin: int = 8,
    min_elevation: float = 0.04,
    sample_pixels: int = 0,
    cues: HistogramCues = HistogramCues.ALL,
) -> SimilarityBuffers:
    """Histograms of each candidate region and of the ground sample around it, in one pass.

    Each counted pixel adds its colour bin, the bin of its depth-gradient orientation over
    [-pi/2, pi/2] and that of its 2-D surface-normal angle over [-pi, pi] (``depth_gradients`` on the
    cloud's z and ``gradient_angles`` at that pixel; bin counts from ``buffers``).

    Args:
        region_labels: Candidate region per pixel (-1 none), shape (H, W), int32.
        plane_labels: Plane per pixel, shape (H, W), int32.
        points: Points [m], shape (H, W), vec3; NaN marks invalid.
        plane_normals, plane_offsets: The planes (n . p + d = 0) [m], shape (P,).
        ground: Ground plane index, shape (1,), int32.
        bbox: Region boxes (u0, v0, u1, v1) [px], shape (R, 4), int32; R >= ``buffers.slots``.
        region_count: Regions in the frame, shape (1,), int32.
        color_bins: Colour bin per pixel of a colour image reduced by ``color_factor`` (-1 none),
            shape (H // f, W // f), int32 (any shape when no slot reads it).
        color_slots: 1 where a slot's colour bins are valid over its whole ground sample box, else 0
            (no colour counted for it), shape (>= slots,), int32.
        buffers: ``SimilarityBuffers`` whose bin counts match the bins.
        color_factor: Pixel (i, j) reads colour bin (i // f, j // f).
        gradient_kernel: Stencil of the depth gradient.
        gradient_stride: Tap spacing of the depth gradient [px].
        min_gradient: Gradients weaker than this have no direction [m/px].
        margin: Ground sample box growth per side, as a fraction of the region's size.
        min_margin: Least growth per side [px].
        min_elevation: A region pixel with valid depth farther than this from the ground plane [m]
            counts as standing off it.
        sample_pixels: A ground sample box larger than this many pixels has its ground pixels
            histogrammed on a grid of every k-th row and column from its corner, k =
            floor(sqrt(box pixels / sample_pixels)); 0 takes every pixel. The region's own pixels
            all count.
        cues: The histograms counted (``HistogramCues``): the others are left as they are, so a
            ``SHAPE`` pass and a ``COLOR`` pass, in any order, count what one ``ALL`` pass does.

    Returns:
        ``buffers``, filled on the device (counts per slot and bin), those of ``cues`` only.
    """
    dims: dict[str, int] = {}
    check_array("region_labels", region_labels, shape=("H", "W"), dtype=wp.int32, bindings=dims)
    device = region_labels.device
    check_array("plane_labels", plane_labels, shape=("H", "W"), dtype=wp.int32, device=device, bindings=dims)
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3, device=device, bindings=dims)
    check_array("color_bins", color_bins, shape=("h", "w"), dtype=wp.int32, device=device)
    check_array("bbox", bbox, shape=("R", 4), dtype=wp.int32, device=device)
    check_array("color_slots", color_slots, shape=("S",), dtype=wp.int32, device=device)
    if bbox.shape[0] < buffers.slots or color_slots.shape[0] < buffers.slots:
        raise ShapeError(f"bbox, color_slots: expected >= {buffers.slots} rows, got {bbox.shape[0]}, "
                         f"{color_slots.shape[0]}")
    if gradient_stride < 1:
        raise KernelError(f"gradient_stride: expected >= 1, got {gradient_stride}")
    outputs = buffers.all()
    buffers.clear(cues)
    h, w = region_labels.shape
    span = run_span(device, w)
    side, centre, norm = stencil_weights(gradient_kernel)
    wp.launch(_similarity_histograms_kernel, dim=(buffers.slots, h, (w + span - 1) // span),
              inputs=[region_labels, plane_labels, points, plane_normals, plane_offsets, ground, bbox, region_count,
                      color_bins, color_slots, int(color_factor), side, centre, norm, int(gradient_stride),
                      float(min_gradient), buffers.orientation_edges, buffers.normal_edges, float(margin),
                      int(min_margin), float(min_elevation), int(sample_pixels), int(cues), span],
              outputs=list(outputs), device=device)
    return buffers
