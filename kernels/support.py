"""Which of a region's points belong to a coherent surface: the points an obstacle is measured on.

A depth spike (a speckle return off the floor, a flying pixel between a box edge and the floor
behind it) stands off the ground like an obstacle's point, but alone: its neighbours in the image
are missing, on the ground, or far from it in space. A point of a real surface has neighbours on
the same surface within the depth noise. Trimmed extremes of the supported points alone then need
to trim only a few points, not a share of the region.
"""

import warp as wp

from ._checks import check_array, output_array
from ._floats import is_nan
from ._launch import row_span, span_dim, span_first

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated


@wp.func
def _stands_off(gait: wp.array2d[wp.vec3], i: int, j: int, min_height: float) -> bool:
    z = gait[i, j][2]
    return not is_nan(z) and wp.abs(z) >= min_height


@wp.kernel
def _supported_labels_kernel(labels: wp.array2d[wp.int32], gait: wp.array2d[wp.vec3], points: wp.array2d[wp.vec3],
                             min_height: float, min_neighbours: int, distance: float, distance_per_sq_range: float,
                             span: int, labels_out: wp.array2d[wp.int32]):
    i, s = wp.tid()
    h = labels.shape[0]
    w = labels.shape[1]
    first = span_first(s, span)
    stop = wp.min(first + span, w)
    j = first - 1
    while j + 1 < stop:
        j += 1
        r = labels[i, j]
        if r < 0 or not _stands_off(gait, i, j, min_height):
            labels_out[i, j] = -1
            continue
        p = points[i, j]
        # the bound grows like D4xx depth noise, with the square of the depth
        bound = distance + distance_per_sq_range * p[2] * p[2]
        bound_sq = bound * bound
        support = int(0)
        for di in range(-1, 2):
            for dj in range(-1, 2):
                ni = i + di
                nj = j + dj
                if (di != 0 or dj != 0) and ni >= 0 and ni < h and nj >= 0 and nj < w:
                    if labels[ni, nj] == r and _stands_off(gait, ni, nj, min_height):
                        if wp.length_sq(points[ni, nj] - p) <= bound_sq:
                            support += 1
        labels_out[i, j] = wp.where(support >= min_neighbours, r, -1)


def supported_labels(labels: wp.array, gait: wp.array, points: wp.array, *, min_height: float, min_neighbours: int,
                     distance: float, distance_per_sq_range: float = 0.0,
                     out: wp.array | None = None) -> wp.array:
    """Region labels kept only on points that stand off the ground and have neighbours on the same surface.

    A pixel keeps its label when its point stands at least ``min_height`` above (or below) the
    ground and at least ``min_neighbours`` of its 8 neighbours carry the same label, stand off the
    ground too and lie within ``distance + distance_per_sq_range * z^2`` of it in space (z: its
    depth along the optical axis).

    Args:
        labels: Region per pixel (-1 none), shape (H, W), int32.
        gait: Gait-frame coordinates [m] (z up from the ground), shape (H, W), vec3; NaN invalid.
        points: The same points in the optical frame [m], shape (H, W), vec3; NaN invalid.
        min_height: Height bound [m].
        min_neighbours: Neighbours needed, 0..8 (0 keeps every point standing off the ground).
        distance: Neighbour distance bound at zero depth [m].
        distance_per_sq_range: Its growth with squared depth [1/m].
        out: Buffer, shape (H, W), int32.

    Returns:
        Labels, -1 where dropped, shape (H, W), int32, on ``labels.device``. Allocates only when
        ``out`` is None.
    """
    dims: dict[str, int] = {}
    check_array("labels", labels, shape=("H", "W"), dtype=wp.int32, bindings=dims)
    check_array("gait", gait, shape=("H", "W"), dtype=wp.vec3, device=labels.device, bindings=dims)
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3, device=labels.device, bindings=dims)
    out = output_array("out", out, labels.shape, wp.int32, labels.device)
    span = row_span(labels.device, labels.shape[1])
    wp.launch(_supported_labels_kernel, dim=span_dim(*labels.shape, span),
              inputs=[labels, gait, points, float(min_height), int(min_neighbours), float(distance),
                      float(distance_per_sq_range), span],
              outputs=[out], device=labels.device)
    return out
