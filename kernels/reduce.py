"""Per-region reductions with atomics: bin indices, histograms, counts and min/max/mean."""

import warp as wp

from ._checks import check_array, output_array, window_array
from ._floats import is_nan
from ._launch import row_span, run_span, span_dim, span_first
from .errors import KernelError

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

INF = wp.constant(float("inf"))


@wp.func
def equal_width_bin(v: float, lo: float, hi: float, bin_count: int) -> int:
    """The bin of ``v`` among ``bin_count`` equal bins over [lo, hi]; -1 for NaN or out of range."""
    b = int(-1)
    if not is_nan(v) and v >= lo and v <= hi:
        # hi itself belongs to the last bin, so a closed range like [-pi/2, pi/2] loses nothing
        b = wp.min(int((v - lo) / (hi - lo) * float(bin_count)), bin_count - 1)
    return b


@wp.kernel
def _bin_indices_kernel(values: wp.array2d[float], lo: float, hi: float, bin_count: int,
                        bins_out: wp.array2d[wp.int32]):
    i, j = wp.tid()
    bins_out[i, j] = equal_width_bin(values[i, j], lo, hi, bin_count)


def bin_indices(values: wp.array, *, lo: float, hi: float, bin_count: int,
                out: wp.array | None = None) -> wp.array:
    """Equal-width bin of each value over [lo, hi].

    Args:
        values: Values (any unit), shape (H, W), float32; NaN marks invalid.
        lo, hi: Range covered by the bins, lo < hi; ``hi`` falls in the last bin.
        bin_count: Number of bins (>= 1).
        out: Buffer, shape (H, W), int32.

    Returns:
        Bin per pixel in 0..bin_count-1, -1 for NaN or out of range, shape (H, W), int32, on
        ``values.device``. Allocates only when ``out`` is None.
    """
    check_array("values", values, shape=("H", "W"), dtype=wp.float32)
    if not lo < hi or bin_count < 1:
        raise KernelError(f"expected lo < hi and bin_count >= 1, got lo={lo}, hi={hi}, bin_count={bin_count}")
    out = output_array("out", out, values.shape, wp.int32, values.device)
    wp.launch(_bin_indices_kernel, dim=values.shape, inputs=[values, float(lo), float(hi), int(bin_count)],
              outputs=[out], device=values.device)
    return out


@wp.kernel
def _color_bin_indices_kernel(color: wp.array3d[float], bins_per_channel: int, window: wp.array[wp.int32],
                              span: int, bins_out: wp.array2d[wp.int32]):
    # the window (rows, cols, v0, u0) comes from the device, so a graph of this launch bins any
    # window's smoothed colour into its place
    i, s = wp.tid()
    if i >= window[0]:
        return
    v = window[2] + i
    u0 = window[3]
    first = span_first(s, span)
    stop = wp.min(first + span, window[1])
    j = first - 1
    while j + 1 < stop:
        j += 1
        index = int(0)
        for c in range(3):
            value = color[i, j, c]
            invalid = is_nan(value)
            # NaN is not converted to an integer (undefined in C++): it takes bin -1 below either way
            b = wp.clamp(int(wp.where(invalid, 0.0, value) * float(bins_per_channel)), 0, bins_per_channel - 1)
            index = wp.where(invalid or index < 0, -1, index * bins_per_channel + b)
        bins_out[v, u0 + j] = index


def color_bin_indices(color: wp.array, *, bins_per_channel: int, out: wp.array | None = None,
                      window: wp.array | None = None) -> wp.array:
    """Joint colour bin of each pixel: (b0 * n + b1) * n + b2 with n = ``bins_per_channel``.

    Args:
        color: Three channels in [0, 1], shape (H, W, 3), float32; NaN marks invalid.
        bins_per_channel: Equal-width bins per channel (>= 1); values of exactly 1 go to the last.
        out: Buffer, shape (H, W), int32; with ``window`` (then required), the larger grid (R, C) the
            window lies in.
        window: (rows, cols, v0, u0) [px], shape (4,), int32, on the device: ``color``'s top-left rows x
            cols are binned into ``out[v0:v0 + rows, u0:u0 + cols]`` (the rest of ``out`` stays). Read at
            launch, so a captured graph bins whatever window the array holds when it replays (checked
            on the CPU only). None: all of ``color`` into ``out``.

    Returns:
        Bin per pixel in 0..n^3-1 (-1 invalid), shape of ``out``, int32, on ``color.device``. Allocates
        only when ``out`` is None.
    """
    check_array("color", color, shape=("H", "W", 3), dtype=wp.float32)
    if bins_per_channel < 1:
        raise KernelError(f"bins_per_channel: expected >= 1, got {bins_per_channel}")
    if window is None:
        out = output_array("out", out, color.shape[:2], wp.int32, color.device)
    else:
        check_array("out", out, shape=("R", "C"), dtype=wp.int32, device=color.device)
    window = window_array("window", window, out.shape, color.device, fits=("color", color.shape))
    span = row_span(color.device, color.shape[1])
    wp.launch(_color_bin_indices_kernel, dim=span_dim(color.shape[0], color.shape[1], span),
              inputs=[color, int(bins_per_channel), window, span], outputs=[out], device=color.device)
    return out


@wp.kernel
def _label_histograms_kernel(labels: wp.array2d[wp.int32], bins: wp.array2d[wp.int32],
                             histograms_out: wp.array2d[wp.int32]):
    i, j = wp.tid()
    label = labels[i, j]
    b = bins[i, j]
    if label >= 0 and label < histograms_out.shape[0] and b >= 0 and b < histograms_out.shape[1]:
        wp.atomic_add(histograms_out, label, b, 1)


def label_histograms(labels: wp.array, bins: wp.array, *, label_count: int, bin_count: int,
                     out: wp.array | None = None) -> wp.array:
    """Histogram of bin indices per region.

    Args:
        labels: Region per pixel, shape (H, W), int32; labels outside 0..label_count-1 are skipped.
        bins: Bin per pixel, shape (H, W), int32; -1 (or >= bin_count) is skipped.
        label_count: Number of regions L.
        bin_count: Number of bins B.
        out: Buffer, shape (L, B), int32; zeroed here.

    Returns:
        Pixel counts, shape (L, B), int32, on ``labels.device``. Allocates only when ``out`` is None.
    """
    dims: dict[str, int] = {}
    check_array("labels", labels, shape=("H", "W"), dtype=wp.int32, bindings=dims)
    check_array("bins", bins, shape=("H", "W"), dtype=wp.int32, device=labels.device, bindings=dims)
    out = output_array("out", out, (label_count, bin_count), wp.int32, labels.device)
    out.zero_()
    wp.launch(_label_histograms_kernel, dim=labels.shape, inputs=[labels, bins], outputs=[out], device=labels.device)
    return out


@wp.kernel
def _init_stats_kernel(count_out: wp.array[wp.int32], min_out: wp.array[float], max_out: wp.array[float],
                       sum_out: wp.array[float]):
    k = wp.tid()
    count_out[k] = 0
    min_out[k] = INF
    max_out[k] = -INF
    sum_out[k] = 0.0


@wp.func
def _add_stats_run(label: int, count: int, vmin: float, vmax: float, vsum: float, count_out: wp.array[wp.int32],
                   min_out: wp.array[float], max_out: wp.array[float], sum_out: wp.array[float]):
    wp.atomic_add(count_out, label, count)
    wp.atomic_min(min_out, label, vmin)
    wp.atomic_max(max_out, label, vmax)
    wp.atomic_add(sum_out, label, vsum)


@wp.kernel
def _accumulate_stats_kernel(labels: wp.array2d[wp.int32], values: wp.array2d[float], span: int,
                             count_out: wp.array[wp.int32], min_out: wp.array[float],
                             max_out: wp.array[float], sum_out: wp.array[float]):
    # a run of one label along the span is summed here and added to its slot once
    i, s = wp.tid()
    first = span_first(s, span)
    stop = wp.min(first + span, labels.shape[1])
    run = int(-1)
    run_count = int(0)
    run_min = float(0.0)
    run_max = float(0.0)
    run_sum = float(0.0)
    j = first - 1
    while j + 1 < stop:
        j += 1
        label = labels[i, j]
        v = values[i, j]
        if label < 0 or label >= count_out.shape[0] or is_nan(v):
            continue
        if label != run:
            if run_count > 0:
                _add_stats_run(run, run_count, run_min, run_max, run_sum, count_out, min_out, max_out, sum_out)
            run = label
            run_count = 0
            run_min = v
            run_max = v
            run_sum = 0.0
        run_count += 1
        run_min = wp.min(run_min, v)
        run_max = wp.max(run_max, v)
        run_sum += v
    if run_count > 0:
        _add_stats_run(run, run_count, run_min, run_max, run_sum, count_out, min_out, max_out, sum_out)


@wp.kernel
def _mean_kernel(count: wp.array[wp.int32], sums: wp.array[float], mean_out: wp.array[float]):
    k = wp.tid()
    if count[k] > 0:
        mean_out[k] = sums[k] / float(count[k])
    else:
        mean_out[k] = wp.nan


def label_stats(labels: wp.array, values: wp.array, *, label_count: int,
                out: tuple[wp.array, wp.array, wp.array, wp.array, wp.array] | None = None):
    """Count, min, max, sum and mean of a per-pixel value over each region, skipping NaN.

    Args:
        labels: Region per pixel, shape (H, W), int32; labels outside 0..label_count-1 are skipped.
        values: Value per pixel (e.g. distance [m] or height [m]), shape (H, W), float32; NaN skipped.
        label_count: Number of regions L.
        out: Buffers (count int32, min, max, sum, mean float32), each shape (L,).

    Returns:
        (count, min, max, sum, mean), each shape (L,), on ``labels.device``; a region with no valid value
        has count 0, min +inf, max -inf, sum 0 and mean NaN. Count, min and max are the same in every
        run; sum and mean are float sums, whose last bits on CUDA follow the threads' order. Allocates
        only when ``out`` is None.
    """
    dims: dict[str, int] = {}
    device = labels.device
    check_array("labels", labels, shape=("H", "W"), dtype=wp.int32, bindings=dims)
    check_array("values", values, shape=("H", "W"), dtype=wp.float32, device=device, bindings=dims)
    if out is None:
        out = (wp.empty(label_count, dtype=wp.int32, device=device),
               *(wp.empty(label_count, dtype=wp.float32, device=device) for _ in range(4)))
    count, vmin, vmax, vsum, vmean = out
    check_array("count_out", count, shape=(label_count,), dtype=wp.int32, device=device)
    for name, arr in (("min_out", vmin), ("max_out", vmax), ("sum_out", vsum), ("mean_out", vmean)):
        check_array(name, arr, shape=(label_count,), dtype=wp.float32, device=device)
    if label_count == 0:
        return out
    wp.launch(_init_stats_kernel, dim=label_count, inputs=[], outputs=[count, vmin, vmax, vsum], device=device)
    span = run_span(device, labels.shape[1])
    wp.launch(_accumulate_stats_kernel, dim=span_dim(*labels.shape, span), inputs=[labels, values, span],
              outputs=[count, vmin, vmax, vsum], device=device)
    wp.launch(_mean_kernel, dim=label_count, inputs=[count, vsum], outputs=[vmean], device=device)
    return out


@wp.func
def _range_bin(v: float, lo: float, hi: float, bins: int) -> int:
    """The bin of ``v`` among ``bins`` equal bins over [lo, hi] (bin 0 when the range is empty)."""
    span = hi - lo
    b = int(0)
    if span > 0.0:
        b = wp.clamp(int((v - lo) / span * float(bins)), 0, bins - 1)
    return b


@wp.kernel
def _label_range_histograms_kernel(labels: wp.array2d[wp.int32], values: wp.array2d[float], lo: wp.array[float],
                                   hi: wp.array[float], span: int, histograms_out: wp.array2d[wp.int32]):
    i, s = wp.tid()
    first = span_first(s, span)
    stop = wp.min(first + span, labels.shape[1])
    j = first - 1
    while j + 1 < stop:
        j += 1
        label = labels[i, j]
        v = values[i, j]
        if label < 0 or label >= histograms_out.shape[0] or is_nan(v):
            continue
        wp.atomic_add(histograms_out, label, _range_bin(v, lo[label], hi[label], histograms_out.shape[1]), 1)


def label_range_histograms(labels: wp.array, values: wp.array, lo: wp.array, hi: wp.array, *, bin_count: int,
                           out: wp.array | None = None) -> wp.array:
    """Histogram of a per-pixel value over each region, its bins spanning that region's own range.

    With ``lo``/``hi`` from ``label_stats`` (min, max), the bins resolve each region finely whatever
    its size, so percentiles read from them are precise to (max - min) / bin_count.

    Args:
        labels: Region per pixel, shape (H, W), int32; labels outside 0..L-1 are skipped.
        values: Value per pixel, shape (H, W), float32; NaN skipped.
        lo, hi: Range of each region, shape (L,), float32; values outside are clamped to the end bins.
        bin_count: Bins per region B.
        out: Buffer, shape (L, B), int32; zeroed here.

    Returns:
        Counts, shape (L, B), int32, on ``labels.device``. Allocates only when ``out`` is None.
    """
    dims: dict[str, int] = {}
    device = labels.device
    check_array("labels", labels, shape=("H", "W"), dtype=wp.int32, bindings=dims)
    check_array("values", values, shape=("H", "W"), dtype=wp.float32, device=device, bindings=dims)
    check_array("lo", lo, shape=("L",), dtype=wp.float32, device=device, bindings=dims)
    check_array("hi", hi, shape=("L",), dtype=wp.float32, device=device, bindings=dims)
    if bin_count < 1:
        raise KernelError(f"bin_count: expected >= 1, got {bin_count}")
    out = output_array("out", out, (lo.shape[0], bin_count), wp.int32, device)
    out.zero_()
    span = row_span(device, labels.shape[1])
    wp.launch(_label_range_histograms_kernel, dim=span_dim(*labels.shape, span), inputs=[labels, values, lo, hi, span],
              outputs=[out], device=device)
    return out


@wp.kernel
def _split_vec3_kernel(vectors: wp.array2d[wp.vec3], span: int, x_out: wp.array2d[float], y_out: wp.array2d[float],
                       z_out: wp.array2d[float]):
    i, s = wp.tid()
    first = span_first(s, span)
    stop = wp.min(first + span, vectors.shape[1])
    j = first - 1
    while j + 1 < stop:
        j += 1
        v = vectors[i, j]
        x_out[i, j] = v[0]
        y_out[i, j] = v[1]
        z_out[i, j] = v[2]


def split_vec3(vectors: wp.array, *, out: tuple[wp.array, wp.array, wp.array] | None = None):
    """The three components of a vec3 image as float32 images.

    Args:
        vectors: Vectors, shape (H, W), vec3.
        out: Three buffers, shape (H, W), float32.

    Returns:
        (x, y, z), each shape (H, W), float32, on ``vectors.device``. Allocates only when ``out`` is None.
    """
    check_array("vectors", vectors, shape=("H", "W"), dtype=wp.vec3)
    if out is None:
        out = tuple(wp.empty(vectors.shape, dtype=wp.float32, device=vectors.device) for _ in range(3))
    for name, arr in zip(("x", "y", "z"), out):
        check_array(f"out.{name}", arr, shape=vectors.shape, dtype=wp.float32, device=vectors.device)
    span = row_span(vectors.device, vectors.shape[1])
    wp.launch(_split_vec3_kernel, dim=span_dim(*vectors.shape, span), inputs=[vectors, span], outputs=list(out),
              device=vectors.device)
    return out


@wp.kernel
def _init_bin_extents_kernel(lateral_min_out: wp.array2d[float], lateral_max_out: wp.array2d[float],
                             height_max_out: wp.array2d[float]):
    r, b = wp.tid()
    lateral_min_out[r, b] = INF
    lateral_max_out[r, b] = -INF
    height_max_out[r, b] = -INF


@wp.kernel
def _label_bin_extents_kernel(labels: wp.array2d[wp.int32], values: wp.array2d[float], lo: wp.array[float],
                              hi: wp.array[float], lateral: wp.array2d[float], height: wp.array2d[float], span: int,
                              lateral_min_out: wp.array2d[float], lateral_max_out: wp.array2d[float],
                              height_max_out: wp.array2d[float]):
    i, s = wp.tid()
    first = span_first(s, span)
    stop = wp.min(first + span, labels.shape[1])
    j = first - 1
    while j + 1 < stop:
        j += 1
        label = labels[i, j]
        v = values[i, j]
        if label < 0 or label >= lateral_min_out.shape[0] or is_nan(v):
            continue
        b = _range_bin(v, lo[label], hi[label], lateral_min_out.shape[1])  # the bin of label_range_histograms
        wp.atomic_min(lateral_min_out, label, b, lateral[i, j])
        wp.atomic_max(lateral_max_out, label, b, lateral[i, j])
        wp.atomic_max(height_max_out, label, b, height[i, j])


def label_bin_extents(labels: wp.array, values: wp.array, lo: wp.array, hi: wp.array, lateral: wp.array,
                      height: wp.array, *, bin_count: int,
                      out: tuple[wp.array, wp.array, wp.array] | None = None) -> tuple[wp.array, wp.array, wp.array]:
    """Per region and bin of ``values`` (the bins of ``label_range_histograms``): the extent of two
    other per-pixel quantities, so a region can be cut along ``values`` on the host.

    Args:
        labels: Region per pixel, shape (H, W), int32; labels outside 0..L-1 are skipped.
        values: The binned value, e.g. distance along the walking direction [m], shape (H, W),
            float32; NaN skipped.
        lo, hi: Range of each region, shape (L,), float32; values outside go to the end bins.
        lateral: Value whose min and max are kept, e.g. lateral position [m], shape (H, W), float32.
        height: Value whose max is kept, e.g. height [m], shape (H, W), float32.
        bin_count: Bins per region B.
        out: Buffers (lateral min, lateral max, height max), each shape (L, B), float32; reset here.

    Returns:
        (lateral min, lateral max, height max), each shape (L, B), float32, on ``labels.device``;
        +inf / -inf / -inf in empty bins. Allocates only when ``out`` is None.
    """
    dims: dict[str, int] = {}
    device = labels.device
    check_array("labels", labels, shape=("H", "W"), dtype=wp.int32, bindings=dims)
    for name, arr in (("values", values), ("lateral", lateral), ("height", height)):
        check_array(name, arr, shape=("H", "W"), dtype=wp.float32, device=device, bindings=dims)
    check_array("lo", lo, shape=("L",), dtype=wp.float32, device=device, bindings=dims)
    check_array("hi", hi, shape=("L",), dtype=wp.float32, device=device, bindings=dims)
    if bin_count < 1:
        raise KernelError(f"bin_count: expected >= 1, got {bin_count}")
    shape = (lo.shape[0], bin_count)
    if out is None:
        out = tuple(wp.empty(shape, dtype=wp.float32, device=device) for _ in range(3))
    for name, arr in zip(("lateral_min_out", "lateral_max_out", "height_max_out"), out):
        check_array(name, arr, shape=shape, dtype=wp.float32, device=device)
    wp.launch(_init_bin_extents_kernel, dim=shape, inputs=[], outputs=list(out), device=device)
    span = row_span(device, labels.shape[1])
    wp.launch(_label_bin_extents_kernel, dim=span_dim(*labels.shape, span),
              inputs=[labels, values, lo, hi, lateral, height, span], outputs=list(out), device=device)
    return out
