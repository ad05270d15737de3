"""Obstacle candidates around a ground plane: what stands on the ground and cuts into its region.

A pixel is a candidate when it is not a ground inlier and the ground surrounds it in the image:
ground lies both left and right of it in its row (an enclosed hole, or a bay open to one side),
or ground lies below it in its column (it stands on the ground, possibly running off the far
border). Candidate pixels are grouped into objects in a top view of the ground: each pixel drops
onto a grid cell below its point (or, where depth is missing, where its ray meets the ground),
cells holding enough pixels form connected regions, and each pixel takes its cell's region. So a
bin in front of a wall of boxes is its own region where there is floor between them, and a depth
dropout covers the ground patch it hides.
"""

import math

import warp as wp

from ._checks import check_array, output_array
from ._fixed import AREA_SCALE, area_to_fixed, from_fixed
from ._floats import is_nan
from ._launch import row_span, span_dim, span_first
from .errors import KernelError
from .gravity import gait_rotation
from .planes import PlaneCoverage, pixel_ray, run_area
from .regions import BORDER_BOTTOM, BORDER_LEFT, BORDER_RIGHT, BORDER_TOP, border_bits, label_regions

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

INF = wp.constant(float("inf"))
NAN = wp.constant(float("nan"))
NOT_CANDIDATE = wp.constant(-2)
"""``raw_cells`` of a pixel that is not a candidate."""
OFF_GRID = wp.constant(-1)
"""``raw_cells``/``cells`` of a candidate pixel outside the top-view grid (or, in ``cells``, despeckled away)."""


@wp.func
def _lower(offset: float, support: int, best_offset: float, best_support: int) -> bool:
    """Whether a plane lies below the best so far (farther from the camera), equal offsets going to
    the larger one."""
    return offset > best_offset or (offset == best_offset and support > best_support)


@wp.kernel
def _select_ground_kernel(plane_normals: wp.array[wp.vec3], plane_offsets: wp.array[float],
                          plane_support: wp.array[wp.int32], plane_count: wp.array[wp.int32],
                          up_vector: wp.array[wp.vec3], expected_height: wp.array[float], min_cos: float,
                          tie_angle: float, height_tolerance: float, ground_out: wp.array[wp.int32],
                          ambiguous_out: wp.array[wp.int32]):
    # one thread over a short list
    best = int(-1)
    ambiguous = int(0)
    length = wp.length(up_vector[0])
    if length > 0.0:  # a zero vector: no up known, no ground
        up = up_vector[0] / length
        best_cos = min_cos
        for k in range(plane_count[0]):
            c = wp.dot(plane_normals[k], up)
            if c >= best_cos:
                best = k
                best_cos = c
        if best >= 0:
            # planes as level as the most level one (within the tie angle): the floor the feet stand
            # on is the lowest of them that agrees with the expected camera height, else the lowest
            level = wp.acos(wp.min(best_cos, 1.0))
            expected = expected_height[0]
            lowest = int(-1)
            lowest_consistent = int(-1)
            largest = int(-1)
            for k in range(plane_count[0]):
                c = wp.dot(plane_normals[k], up)
                if c >= min_cos and wp.acos(wp.min(c, 1.0)) <= level + tie_angle:
                    d = plane_offsets[k]
                    n = plane_support[k]
                    if lowest < 0 or _lower(d, n, plane_offsets[lowest], plane_support[lowest]):
                        lowest = k
                    if largest < 0 or n > plane_support[largest]:
                        largest = k
                    if expected > 0.0 and wp.abs(d - expected) <= height_tolerance:
                        if lowest_consistent < 0 or _lower(d, n, plane_offsets[lowest_consistent],
                                                           plane_support[lowest_consistent]):
                            lowest_consistent = k
            best = lowest
            if lowest_consistent >= 0:
                best = lowest_consistent
            # ambiguous: a larger level plane lost, or nothing agreed with a known camera height
            if plane_support[largest] > plane_support[best] or (expected > 0.0 and lowest_consistent < 0):
                ambiguous = 1
    ground_out[0] = best
    ambiguous_out[0] = ambiguous


def select_ground(plane_normals: wp.array, plane_offsets: wp.array, plane_support: wp.array,
                  plane_count: wp.array, up: wp.array, expected_height: wp.array | None = None, *, max_angle: float,
                  tie_angle: float, height_tolerance: float = 0.1, out: wp.array | None = None,
                  ambiguous_out: wp.array | None = None) -> wp.array:
    """Index of the ground plane: of the planes within ``tie_angle`` of the most level one (itself
    within ``max_angle`` of ``up``), the lowest (largest offset, the floor below a box top or a
    table) among those within ``height_tolerance`` of ``expected_height``, or the lowest of all when
    none is or no height is expected. Equal offsets go to the larger plane.

    Args:
        plane_normals: Unit normals facing the camera, shape (P,), vec3.
        plane_offsets: Offsets d [m] (n . p + d = 0): the camera's height above each plane, shape (P,),
            float32.
        plane_support: Inlier counts [px], shape (P,), int32.
        plane_count: Valid planes, shape (1,), int32.
        up: Up vector (against gravity) in the optical frame, any length, shape (1,), vec3, on the
            device, so a frame's accelerometer reading changes no launch argument; zero: unknown.
        expected_height: Camera height above the floor expected from the mount or the previous
            frames [m], shape (1,), float32, on the device; 0 or less (or None): unknown.
        max_angle: Acceptance bound [rad].
        tie_angle: Tolerance [rad] within which level planes compete.
        height_tolerance: Planes this close to ``expected_height`` agree with it [m].
        out: Buffer, shape (1,), int32.
        ambiguous_out: Buffer, shape (1,), int32.

    Returns:
        Ground plane index, or -1 for no ground (none within ``max_angle``, or ``up`` zero), shape
        (1,), int32, on ``plane_normals.device``; ``ambiguous_out`` (allocated when None, then not
        returned) is 1 where a level plane with more support lost or none agreed with the expected
        height, else 0. Allocates only when ``out`` is None.
    """
    device = plane_normals.device
    dims: dict[str, int] = {}
    check_array("plane_normals", plane_normals, shape=("P",), dtype=wp.vec3, bindings=dims)
    check_array("plane_offsets", plane_offsets, shape=("P",), dtype=wp.float32, device=device, bindings=dims)
    check_array("plane_support", plane_support, shape=("P",), dtype=wp.int32, device=device, bindings=dims)
    check_array("plane_count", plane_count, shape=(1,), dtype=wp.int32, device=device)
    check_array("up", up, shape=(1,), dtype=wp.vec3, device=device)
    if expected_height is None:
        expected_height = wp.zeros(1, dtype=wp.float32, device=device)
    check_array("expected_height", expected_height, shape=(1,), dtype=wp.float32, device=device)
    out = output_array("out", out, (1,), wp.int32, device)
    ambiguous_out = output_array("ambiguous_out", ambiguous_out, (1,), wp.int32, device)
    wp.launch(_select_ground_kernel, dim=1,
              inputs=[plane_normals, plane_offsets, plane_support, plane_count, up, expected_height,
                      math.cos(max_angle), float(tie_angle), float(height_tolerance)],
              outputs=[out, ambiguous_out], device=device)
    return out


@wp.kernel
def _ground_axes_kernel(ground: wp.array[wp.int32], plane_normals: wp.array[wp.vec3],
                        axes_out: wp.array[wp.vec3]):
    # one thread: the gait-frame axes in the optical frame (up, forward, left), once per frame
    g = ground[0]
    if g < 0:
        return
    rot = gait_rotation(plane_normals[g])
    axes_out[0] = rot[2]
    axes_out[1] = rot[0]
    axes_out[2] = rot[1]


@wp.func
def _ground_height(labels: wp.array2d[wp.int32], points: wp.array2d[wp.vec3], g: int, n: wp.vec3, d: float, i: int,
                   k: int) -> wp.vec2:
    """(height above the ground plane, 1) of a ground pixel, (0, 0) of any other (and without a ground)."""
    if g < 0 or labels[i, k] != g:
        return wp.vec2()
    return wp.vec2(wp.dot(n, points[i, k]) + d, 1.0)


@wp.kernel
def _ground_height_row_sums_kernel(labels: wp.array2d[wp.int32], points: wp.array2d[wp.vec3],
                                   ground: wp.array[wp.int32], plane_normals: wp.array[wp.vec3],
                                   plane_offsets: wp.array[float], radius: int, span: int,
                                   sums_out: wp.array2d[wp.vec2]):
    # (sum of heights, count) of the ground pixels in columns j-radius..j+radius of row i
    i, s = wp.tid()
    g = ground[0]
    j0 = span_first(s, span)
    j1 = wp.min(j0 + span, labels.shape[1])
    width = labels.shape[1]
    n = wp.vec3()
    d = float(0.0)
    if g >= 0:
        n = plane_normals[g]
        d = plane_offsets[g]
    # the window of the span's first pixel, then slid along the span: on the CPU (a row per thread)
    # each pixel's height is taken once; on CUDA (a pixel per thread) it is that one window
    total = wp.vec2()
    last = wp.min(j0 + radius, width - 1)
    k = wp.max(j0 - radius, 0) - 1
    while k + 1 <= last:
        k += 1
        total += _ground_height(labels, points, g, n, d, i, k)
    j = j0 - 1
    while j + 1 < j1:
        j += 1
        if j > j0:
            if j + radius < width:
                total += _ground_height(labels, points, g, n, d, i, j + radius)
            if j - radius - 1 >= 0:
                total -= _ground_height(labels, points, g, n, d, i, j - radius - 1)
        sums_out[i, j] = total


@wp.kernel
def _raised_ground_kernel(labels: wp.array2d[wp.int32], points: wp.array2d[wp.vec3], ground: wp.array[wp.int32],
                          sums: wp.array2d[wp.vec2], radius: int, min_count: float, min_height: float,
                          height_per_sq_range: float, span: int, labels_out: wp.array2d[wp.int32]):
    i, s = wp.tid()
    g = ground[0]
    j0 = span_first(s, span)
    j1 = wp.min(j0 + span, labels.shape[1])
    first_row = wp.max(i - radius, 0)
    last_row = wp.min(i + radius, labels.shape[0] - 1)
    j = j0 - 1
    while j + 1 < j1:
        j += 1
        label = labels[i, j]
        if g >= 0 and label == g:
            total = wp.vec2()
            r = first_row - 1
            while r + 1 <= last_row:
                r += 1
                total += sums[r, j]
            z = points[i, j][2]
            if total[1] >= min_count and total[0] > total[1] * (min_height + height_per_sq_range * z * z):
                label = -1
        labels_out[i, j] = label


def raised_ground(
    labels: wp.array,
    points: wp.array,
    ground: wp.array,
    plane_normals: wp.array,
    plane_offsets: wp.array,
    *,
    radius: int,
    min_height: float,
    height_per_sq_range: float = 0.0,
    min_fraction: float = 0.5,
    sums: wp.array | None = None,
    out: wp.array | None = None,
) -> wp.array:
    """Take ground pixels off the ground where the ground around them stands above the plane: an
    obstacle lower than the inlier bound (a 2 cm box 1 m ahead) is a ground inlier pixel by pixel,
    but the mean of its pixels' heights stands clear of the floor's depth noise, which the mean
    shrinks by the window's side.

    A pixel labelled ``ground[0]`` is relabelled -1 when its window of (2 ``radius`` + 1)^2 pixels
    holds at least ``min_fraction`` of ground pixels and their mean height n . p + d above the
    plane exceeds ``min_height`` + ``height_per_sq_range`` * z^2 (z: the pixel's depth). Only ground
    pixels enter the mean, so the floor beside a tall box (not ground) stays ground.

    Args:
        labels: Plane per pixel (-1 none), shape (H, W), int32.
        points: Points [m], shape (H, W), vec3; ground pixels have valid points.
        ground: Ground plane index, shape (1,), int32; -1 leaves every label as it is.
        plane_normals, plane_offsets: The planes (n . p + d = 0, n facing the camera) [m], shape (P,).
        radius: Half side of the window [px] (>= 1).
        min_height: Mean height above which the window is raised, at zero depth [m] (> 0).
        height_per_sq_range: Growth of that bound with the pixel's squared depth [1/m].
        min_fraction: Share of the window's pixels that must be ground, in (0, 1].
        sums: Scratch, shape (H, W), vec2.
        out: Buffer, shape (H, W), int32; may be ``labels`` itself.

    Returns:
        The labels with raised ground pixels set to -1, shape (H, W), int32, on ``labels.device``.
        Allocates only when ``sums`` or ``out`` is None.
    """
    dims: dict[str, int] = {}
    check_array("labels", labels, shape=("H", "W"), dtype=wp.int32, bindings=dims)
    device = labels.device
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3, device=device, bindings=dims)
    check_array("ground", ground, shape=(1,), dtype=wp.int32, device=device)
    check_array("plane_normals", plane_normals, shape=("P",), dtype=wp.vec3, device=device, bindings=dims)
    check_array("plane_offsets", plane_offsets, shape=("P",), dtype=wp.float32, device=device, bindings=dims)
    if radius < 1 or min_height <= 0.0 or height_per_sq_range < 0.0 or not 0.0 < min_fraction <= 1.0:
        raise KernelError("expected radius >= 1, min_height > 0, height_per_sq_range >= 0 and 0 < min_fraction <= 1, "
                          f"got {radius}, {min_height}, {height_per_sq_range}, {min_fraction}")
    sums = output_array("sums", sums, labels.shape, wp.vec2, device)
    out = output_array("out", out, labels.shape, wp.int32, device)
    span = row_span(device, labels.shape[1])
    dim = span_dim(labels.shape[0], labels.shape[1], span)
    wp.launch(_ground_height_row_sums_kernel, dim=dim,
              inputs=[labels, points, ground, plane_normals, plane_offsets, int(radius), span],
              outputs=[sums], device=device)
    min_count = min_fraction * (2 * radius + 1) ** 2
    wp.launch(_raised_ground_kernel, dim=dim,
              inputs=[labels, points, ground, sums, int(radius), float(min_count), float(min_height),
                      float(height_per_sq_range), span],
              outputs=[out], device=device)
    return out


@wp.func
def _cell(forward: float, lateral: float, inv_cell_size: float, rows: int, cols: int) -> int:
    """Flat top-view cell (row = forward, col = lateral from the right edge) of a ground position,
    or OFF_GRID."""
    # bounds tested in float, so truncation is floor on what remains (and NaN is off the grid)
    r = forward * inv_cell_size
    c = lateral * inv_cell_size + float(cols / 2)
    if not (r >= 0.0 and r < float(rows) and c >= 0.0 and c < float(cols)):
        return OFF_GRID
    return int(r) * cols + int(c)


@wp.kernel
def _candidate_mask_kernel(labels: wp.array2d[wp.int32], points: wp.array2d[wp.vec3], ground: wp.array[wp.int32],
                           plane_offsets: wp.array[float], axes: wp.array[wp.vec3], k: wp.vec4,
                           row_first: wp.array2d[wp.int32], row_last: wp.array2d[wp.int32],
                           column_last: wp.array2d[wp.int32], self_zone: float, max_range: float,
                           inv_cell_size: float, grid_rows: int, grid_cols: int, span: int,
                           raw_cells_out: wp.array2d[wp.int32], forward_out: wp.array2d[float],
                           lateral_out: wp.array2d[float]):
    i, s = wp.tid()
    g = ground[0]
    j0 = span_first(s, span)
    j1 = wp.min(j0 + span, labels.shape[1])
    if g < 0:
        j = j0 - 1
        while j + 1 < j1:
            j += 1
            raw_cells_out[i, j] = NOT_CANDIDATE
        return
    up = axes[0]
    forward_axis = axes[1]
    lateral_axis = axes[2]
    d = plane_offsets[g]
    # the ray r = (x0 + j / fx, y, 1) of pixel (i, j), and so its products with the axes, are linear in j
    inv_fx = 1.0 / k[0]
    ray0 = pixel_ray(k, i, 0.0)
    up0 = wp.dot(up, ray0)
    forward0 = wp.dot(forward_axis, ray0)
    lateral0 = wp.dot(lateral_axis, ray0)
    first = row_first[g, i]
    last = row_last[g, i]
    j = j0 - 1
    while j + 1 < j1:
        j += 1
        # with ground around it (only candidates are placed: ground and open pixels need no position)
        if labels[i, j] == g or not ((first < j and j < last) or i < column_last[g, j]):
            raw_cells_out[i, j] = NOT_CANDIDATE
            continue
        forward = NAN
        lateral = NAN
        p = points[i, j]
        if not is_nan(p[2]):
            forward = wp.dot(forward_axis, p)
            lateral = wp.dot(lateral_axis, p)
        else:  # a dropout: placed where its ray meets the ground, t = -d / (up . r), if within range
            x = float(j) * inv_fx
            t = -d / (up0 + up[0] * x)
            if t > 0.0 and t < max_range:
                forward = (forward0 + forward_axis[0] * x) * t
                lateral = (lateral0 + lateral_axis[0] * x) * t
        forward_out[i, j] = forward
        lateral_out[i, j] = lateral
        # placed on the ground (NaN fails) beyond the user's own feet
        cell = NOT_CANDIDATE
        if forward >= self_zone:
            cell = _cell(forward, lateral, inv_cell_size, grid_rows, grid_cols)
        raw_cells_out[i, j] = cell


@wp.func
def _column_count(raw_cells: wp.array2d[wp.int32], i: int, j: int) -> int:
    """Candidate pixels of column j in rows i-1..i+1 (0 outside the image)."""
    total = int(0)
    if j >= 0 and j < raw_cells.shape[1]:
        total = wp.where(raw_cells[i, j] != NOT_CANDIDATE, 1, 0)
        if i > 0:
            total += wp.where(raw_cells[i - 1, j] != NOT_CANDIDATE, 1, 0)
        if i + 1 < raw_cells.shape[0]:
            total += wp.where(raw_cells[i + 1, j] != NOT_CANDIDATE, 1, 0)
    return total


@wp.kernel
def _despeckle_count_kernel(raw_cells: wp.array2d[wp.int32], min_neighbours: int, span: int,
                            cells_out: wp.array2d[wp.int32], grid_out: wp.array[wp.int32]):
    i, s = wp.tid()
    j0 = span_first(s, span)
    # depth noise leaves isolated non-ground pixels in the floor: a candidate needs candidate
    # neighbours; the 3x3 count slides along the row as three column counts
    left = _column_count(raw_cells, i, j0 - 1)
    centre = _column_count(raw_cells, i, j0)
    j = j0 - 1
    while j + 1 < wp.min(j0 + span, raw_cells.shape[1]):
        j += 1
        right = _column_count(raw_cells, i, j + 1)
        cell = raw_cells[i, j]
        if cell >= 0 and left + centre + right - 1 >= min_neighbours:
            wp.atomic_add(grid_out, cell, 1)
        else:
            cell = OFF_GRID
        cells_out[i, j] = cell
        left = centre
        centre = right


@wp.kernel
def _grid_occupied_kernel(grid: wp.array2d[wp.int32], min_pixels: int, span: int,
                          occupied_out: wp.array2d[wp.uint8]):
    r, s = wp.tid()
    c0 = span_first(s, span)
    c = c0 - 1
    while c + 1 < wp.min(c0 + span, grid.shape[1]):
        c += 1
        occupied_out[r, c] = wp.uint8(1) if grid[r, c] >= min_pixels else wp.uint8(0)


class CandidateBuffers:
    """Device buffers of ``candidate_regions`` for one image size.

    Args:
        shape: Image size (H, W) [px].
        device: Warp device.
        max_regions: Capacity of the per-region properties; regions past it are counted but not described.
        grid_shape: Top-view grid (forward cells, lateral cells); lateral cells are centred on the
            walking direction.
    """

    def __init__(self, shape: tuple[int, int], device, *, max_regions: int = 1024,
                 grid_shape: tuple[int, int] = (120, 160)):
        h, w = shape
        self.shape = shape
        self.device = wp.get_device(device)
        self.max_regions = max_regions
        self.ground = wp.zeros(1, dtype=wp.int32, device=device)
        self.ground_ambiguous = wp.zeros(1, dtype=wp.int32, device=device)
        self.axes = wp.zeros(3, dtype=wp.vec3, device=device)
        self.raw_cells = wp.zeros(shape, dtype=wp.int32, device=device)
        self.cells = wp.zeros(shape, dtype=wp.int32, device=device)
        self.forward = wp.zeros(shape, dtype=wp.float32, device=device)
        self.lateral = wp.zeros(shape, dtype=wp.float32, device=device)
        self.grid = wp.zeros(grid_shape, dtype=wp.int32, device=device)
        self.grid_occupied = wp.zeros(grid_shape, dtype=wp.uint8, device=device)
        self.grid_labels = wp.zeros(grid_shape, dtype=wp.int32, device=device)
        self.labels = wp.zeros(shape, dtype=wp.int32, device=device)
        self.count = wp.zeros(1, dtype=wp.int32, device=device)
        self.scratch = tuple(wp.zeros(grid_shape[0] * grid_shape[1], dtype=wp.int32, device=device) for _ in range(3))
        self.pixel_count = wp.zeros(max_regions, dtype=wp.int32, device=device)
        self.bbox = wp.zeros((max_regions, 4), dtype=wp.int32, device=device)
        self.centroid_sum = wp.zeros(max_regions, dtype=wp.vec2, device=device)
        self.area = wp.zeros(max_regions, dtype=wp.float32, device=device)
        # summed as integers, the same in every run: twice the columns, the rows, fixed-point areas (AREA_SCALE)
        self.centroid_steps = wp.zeros((max_regions, 2), dtype=wp.int64, device=device)
        self.area_steps = wp.zeros(max_regions, dtype=wp.int64, device=device)
        self.min_forward = wp.zeros(max_regions, dtype=wp.float32, device=device)
        self.lateral_range = wp.zeros((max_regions, 2), dtype=wp.float32, device=device)
        self.bearing_range = wp.zeros((max_regions, 2), dtype=wp.float32, device=device)
        self.border = wp.zeros(max_regions, dtype=wp.int32, device=device)
        self.row_extent = wp.zeros((h, 2), dtype=wp.int32, device=device)
        self.column_extent = wp.zeros((w, 2), dtype=wp.int32, device=device)


DEPTH_EDGE_MARGIN_PX = 2
"""A region within this many pixels of where valid depth ends in its row or column is cut there
(``valid_depth_extents``) [px]: sparse valid pixels at the end of the depth leave a gap that wide."""


@wp.kernel
def _extents_kernel(points: wp.array2d[wp.vec3], extent_out: wp.array2d[wp.int32]):
    # first and last valid index along the second axis of each row (columns: a transposed view),
    # each scanned for from its end: only the invalid pixels at the ends are read, so the columns'
    # strided reads stay few. The index test is the loop condition alone: Warp before 1.13 evaluates
    # both sides of an ``and``, which would read one past the row.
    i = wp.tid()
    n = points.shape[1]
    first = int(0)
    while first < n:
        if not is_nan(points[i, first][2]):
            break
        first += 1
    last = n - 1
    while last > first:
        if not is_nan(points[i, last][2]):
            break
        last -= 1
    if first == n:
        first = -1
        last = -1
    extent_out[i, 0] = first
    extent_out[i, 1] = last


def valid_depth_extents(points: wp.array, *, rows_out: wp.array | None = None,
                        columns_out: wp.array | None = None) -> tuple[wp.array, wp.array]:
    """Where valid depth begins and ends in each row and column of the image: a registered depth
    image has no depth in bands along its borders (a Kinect's registration margin, a D4xx's left
    band), and range cuts end it before the far border; a region that reaches that end is cut by
    the view there as by the image's own border.

    Args:
        points: Points [m], shape (H, W), vec3; NaN marks invalid.
        rows_out: Buffer, shape (H, 2), int32.
        columns_out: Buffer, shape (W, 2), int32.

    Returns:
        (first, last) column with valid depth per row, shape (H, 2), and (first, last) row per
        column, shape (W, 2), int32, -1 where a row or column has none.
    """
    dims: dict[str, int] = {}
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3, bindings=dims)
    device = points.device
    rows_out = output_array("rows_out", rows_out, (dims["H"], 2), wp.int32, device)
    columns_out = output_array("columns_out", columns_out, (dims["W"], 2), wp.int32, device)
    wp.launch(_extents_kernel, dim=dims["H"], inputs=[points], outputs=[rows_out], device=device)
    wp.launch(_extents_kernel, dim=dims["W"], inputs=[points.transpose()], outputs=[columns_out], device=device)
    return rows_out, columns_out


@wp.func
def _cut_before(index: int, first: int) -> bool:
    """Whether a region reaching ``index`` is cut by valid depth beginning at ``first`` (> 0: inside the
    image; at the image border only the border row or column itself counts, as before)."""
    return first > 0 and index <= first + DEPTH_EDGE_MARGIN_PX


@wp.func
def _cut_after(index: int, last: int, size: int) -> bool:
    """Whether a region reaching ``index`` is cut by valid depth ending at ``last`` (< size - 1)."""
    return last >= 0 and last < size - 1 and index >= last - DEPTH_EDGE_MARGIN_PX


@wp.kernel
def _init_region_props_kernel(pixel_count: wp.array[wp.int32], bbox: wp.array2d[wp.int32],
                              centroid_steps: wp.array2d[wp.int64], area_steps: wp.array[wp.int64],
                              min_forward: wp.array[float], lateral_range: wp.array2d[float],
                              bearing_range: wp.array2d[float], border: wp.array[wp.int32]):
    r = wp.tid()
    pixel_count[r] = 0
    bbox[r, 0] = 1 << 30
    bbox[r, 1] = 1 << 30
    bbox[r, 2] = -1
    bbox[r, 3] = -1
    centroid_steps[r, 0] = wp.int64(0)
    centroid_steps[r, 1] = wp.int64(0)
    area_steps[r] = wp.int64(0)
    min_forward[r] = INF
    lateral_range[r, 0] = INF
    lateral_range[r, 1] = -INF
    bearing_range[r, 0] = INF
    bearing_range[r, 1] = -INF
    border[r] = 0


@wp.func
def _add_region_run(r: int, i: int, first: int, last: int, forward_min: float, lateral_min: float,
                    lateral_max: float, bearing_min: float, bearing_max: float, area_sum: float, cut_bits: int,
                    width: int, height: int, pixel_count: wp.array[wp.int32],
                    bbox: wp.array2d[wp.int32], centroid_steps: wp.array2d[wp.int64],
                    area_steps: wp.array[wp.int64],
                    min_forward: wp.array[float], lateral_range: wp.array2d[float],
                    bearing_range: wp.array2d[float], border: wp.array[wp.int32]):
    """Fold a run of region r's pixels, columns first..last of row i, into the region's properties
    (``cut_bits``: the ``BORDER_*`` sides where the run reaches the end of valid depth; ``bearing_*``
    the range of its pixels' lateral / forward positions)."""
    if r < 0 or r >= pixel_count.shape[0]:
        return
    n = last - first + 1
    wp.atomic_add(pixel_count, r, n)
    wp.atomic_min(bbox, r, 0, first)
    wp.atomic_min(bbox, r, 1, i)
    wp.atomic_max(bbox, r, 2, last)
    wp.atomic_max(bbox, r, 3, i)
    wp.atomic_add(centroid_steps, r, 0, wp.int64(first + last) * wp.int64(n))
    wp.atomic_add(centroid_steps, r, 1, wp.int64(i) * wp.int64(n))
    wp.atomic_add(area_steps, r, area_to_fixed(area_sum))
    wp.atomic_min(min_forward, r, forward_min)
    wp.atomic_min(lateral_range, r, 0, lateral_min)
    wp.atomic_max(lateral_range, r, 1, lateral_max)
    if bearing_min <= bearing_max:
        wp.atomic_min(bearing_range, r, 0, bearing_min)
        wp.atomic_max(bearing_range, r, 1, bearing_max)
    bits = border_bits(i, first, height, width) | border_bits(i, last, height, width) | cut_bits
    if bits != 0:
        wp.atomic_or(border, r, bits)


@wp.kernel
def _region_sums_from_steps_kernel(centroid_steps: wp.array2d[wp.int64], area_steps: wp.array[wp.int64],
                                   centroid_sum_out: wp.array[wp.vec2], area_out: wp.array[float]):
    r = wp.tid()
    centroid_sum_out[r] = wp.vec2(0.5 * float(centroid_steps[r, 0]), float(centroid_steps[r, 1]))
    area_out[r] = float(from_fixed(area_steps[r], AREA_SCALE))


@wp.func
def _ground_run_area(up0: float, up_step: float, first: int, last: int, d: float, max_range: float,
                     k: wp.vec4) -> float:
    """Ground area [m^2] that columns first..last of a row cover where their rays meet the ground
    plane at distance d within max_range; up . r = up0 + up_step * u along the row."""
    # a ray meets the ground at t = -d / (up . r), within range where up . r < -d / max_range
    along_max = -d / max_range
    lo = float(first) - 0.5
    hi = float(last) + 0.5
    if up_step > 0.0:
        hi = wp.min(hi, (along_max - up0) / up_step)
    elif up_step < 0.0:
        lo = wp.max(lo, (along_max - up0) / up_step)
    elif up0 >= along_max:
        return 0.0
    if hi <= lo:
        return 0.0
    return run_area(-(up0 + up_step * lo), -(up0 + up_step * hi), hi - lo, d, k)


@wp.kernel
def _region_labels_props_kernel(cells: wp.array2d[wp.int32], forward: wp.array2d[float], lateral: wp.array2d[float],
                                ground: wp.array[wp.int32], plane_offsets: wp.array[float],
                                axes: wp.array[wp.vec3], k: wp.vec4, max_range: float,
                                grid_labels: wp.array[wp.int32], row_extent: wp.array2d[wp.int32],
                                column_extent: wp.array2d[wp.int32], span: int, labels_out: wp.array2d[wp.int32],
                                pixel_count: wp.array[wp.int32], bbox: wp.array2d[wp.int32],
                                centroid_steps: wp.array2d[wp.int64], area_steps: wp.array[wp.int64],
                                min_forward: wp.array[float], lateral_range: wp.array2d[float],
                                bearing_range: wp.array2d[float], border: wp.array[wp.int32]):
    i, s = wp.tid()
    h = cells.shape[0]
    w = cells.shape[1]
    j0 = span_first(s, span)
    j1 = wp.min(j0 + span, w)
    g = ground[0]
    d = float(1.0)
    up0 = float(0.0)
    up_step = float(0.0)
    if g >= 0:  # else every cell is OFF_GRID
        d = plane_offsets[g]
        up = axes[0]
        up0 = wp.dot(up, pixel_ray(k, i, 0.0))
        up_step = up[0] / k[0]
    # runs of one region along the row are reduced in registers: one set of atomics per run, and
    # the run's ground area in closed form
    row_first = row_extent[i, 0]
    row_last = row_extent[i, 1]
    run = int(-1)
    run_first = j0
    run_cut = int(0)
    forward_min = float(INF)
    lateral_min = float(INF)
    lateral_max = float(-INF)
    bearing_min = float(INF)
    bearing_max = float(-INF)
    j = j0 - 1
    while j + 1 < j1:
        j += 1
        r = int(-1)
        c = cells[i, j]
        if c >= 0:
            r = grid_labels[c]
        labels_out[i, j] = r
        if r != run:
            if run >= 0:
                if _cut_after(j - 1, row_last, w):
                    run_cut = run_cut | BORDER_RIGHT
                _add_region_run(run, i, run_first, j - 1, forward_min, lateral_min, lateral_max, bearing_min,
                                bearing_max, _ground_run_area(up0, up_step, run_first, j - 1, d, max_range, k),
                                run_cut, w, h, pixel_count, bbox, centroid_steps, area_steps, min_forward,
                                lateral_range, bearing_range, border)
            run = r
            run_first = j
            run_cut = int(0)
            if _cut_before(j, row_first):
                run_cut = BORDER_LEFT
            forward_min = INF
            lateral_min = INF
            lateral_max = -INF
            bearing_min = INF
            bearing_max = -INF
        if r >= 0:
            forward_min = wp.min(forward_min, forward[i, j])
            lateral_min = wp.min(lateral_min, lateral[i, j])
            lateral_max = wp.max(lateral_max, lateral[i, j])
            if forward[i, j] > 0.0:
                bearing = lateral[i, j] / forward[i, j]
                bearing_min = wp.min(bearing_min, bearing)
                bearing_max = wp.max(bearing_max, bearing)
            if _cut_before(i, column_extent[j, 0]):
                run_cut = run_cut | BORDER_TOP
            if _cut_after(i, column_extent[j, 1], h):
                run_cut = run_cut | BORDER_BOTTOM
    if run >= 0:
        if _cut_after(j1 - 1, row_last, w):
            run_cut = run_cut | BORDER_RIGHT
        _add_region_run(run, i, run_first, j1 - 1, forward_min, lateral_min, lateral_max, bearing_min, bearing_max,
                        _ground_run_area(up0, up_step, run_first, j1 - 1, d, max_range, k), run_cut, w, h,
                        pixel_count, bbox, centroid_steps, area_steps, min_forward, lateral_range, bearing_range,
                        border)


def candidate_regions(
    plane_labels: wp.array,
    points: wp.array,
    ground: wp.array,
    plane_normals: wp.array,
    plane_offsets: wp.array,
    coverage: PlaneCoverage,
    k: wp.vec4,
    buffers: CandidateBuffers,
    *,
    self_zone: float,
    max_range: float,
    cell_size: float,
    min_cell_pixels: int,
    min_neighbours: int = 3,
) -> CandidateBuffers:
    """Candidate mask, its regions and per-region properties, for the ground plane ``ground[0]``.

    Args:
        plane_labels: Plane per pixel (-1 none), shape (H, W), int32.
        points: Points [m], shape (H, W), vec3; NaN marks invalid (dropouts still become candidates).
        ground: Ground plane index, shape (1,), int32; -1 gives no candidates.
        plane_normals, plane_offsets: The planes (n . p + d = 0) [m], shape (P,).
        coverage: The planes' ``PlaneCoverage`` (``label_planes``): where the ground lies in each row
            and column.
        k: Pinhole intrinsics (fx, fy, cx, cy) [px].
        buffers: ``CandidateBuffers`` for this image size and device.
        self_zone: Pixels whose ground point is nearer than this to the point below the camera [m]
            are the user's own feet and never candidates.
        max_range: Ground farther than this along the ray [m] is not considered.
        cell_size: Side of a top-view grid cell [m].
        min_cell_pixels: Cells with fewer candidate pixels are empty: stray points between two
            objects do not join them.
        min_neighbours: A candidate pixel needs this many of its 8 neighbours to be candidates too.

    Returns:
        ``buffers`` filled on the device: ``raw_cells`` (flat top-view cell of each candidate pixel
        before despeckling, ``OFF_GRID`` outside the grid, ``NOT_CANDIDATE`` for other pixels),
        ``cells`` (the same after despeckling, ``OFF_GRID`` for every other pixel),
        ``labels``/``count`` (regions of the top-view grid in raster order, -1 for pixels in sparse
        cells), ``forward``/``lateral`` (gait-frame position of each candidate pixel's point, or of
        its ray's ground point, [m]; NaN where neither exists; written on candidate pixels only),
        and for the first ``max_regions`` regions ``pixel_count``, ``bbox`` (u0, v0, u1, v1) [px],
        ``centroid_sum`` [px], ``area`` (the ground their rays cover, where they meet it within
        ``max_range`` [m^2]), ``min_forward`` [m], ``lateral_range`` (min, max lateral position
        [m]), ``bearing_range`` (min, max of lateral / forward over its pixels ahead of the camera:
        the same along a pixel's ray, so it is known without depth; +inf, -inf where none) and
        ``border`` bits: the sides where a region reaches the image's border or, within
        ``DEPTH_EDGE_MARGIN_PX``, the end of valid depth in its row or column (``valid_depth_extents``,
        into ``row_extent`` / ``column_extent``).
    """
    dims: dict[str, int] = {}
    check_array("plane_labels", plane_labels, shape=("H", "W"), dtype=wp.int32, bindings=dims)
    device = plane_labels.device
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3, device=device, bindings=dims)
    check_array("ground", ground, shape=(1,), dtype=wp.int32, device=device)
    check_array("plane_normals", plane_normals, shape=("P",), dtype=wp.vec3, device=device, bindings=dims)
    check_array("plane_offsets", plane_offsets, shape=("P",), dtype=wp.float32, device=device, bindings=dims)
    if (coverage.shape != plane_labels.shape or coverage.counts.shape != plane_normals.shape
            or coverage.device != device):
        raise KernelError(f"coverage: expected shape {plane_labels.shape} and {plane_normals.shape[0]} planes "
                          f"on {device}")
    b = buffers
    h, w = plane_labels.shape
    span = row_span(device, w)
    dim = span_dim(h, w, span)
    b.grid.zero_()
    wp.launch(_ground_axes_kernel, dim=1, inputs=[ground, plane_normals], outputs=[b.axes], device=device)
    wp.launch(_candidate_mask_kernel, dim=dim,
              inputs=[plane_labels, points, ground, plane_offsets, b.axes, k, coverage.row_first, coverage.row_last,
                      coverage.column_last,
                      float(self_zone), float(max_range), 1.0 / float(cell_size), *b.grid.shape, span],
              outputs=[b.raw_cells, b.forward, b.lateral], device=device)
    wp.launch(_despeckle_count_kernel, dim=dim, inputs=[b.raw_cells, int(min_neighbours), span],
              outputs=[b.cells, b.grid.flatten()], device=device)
    grid_span = row_span(device, b.grid.shape[1])
    wp.launch(_grid_occupied_kernel, dim=span_dim(*b.grid.shape, grid_span),
              inputs=[b.grid, int(min_cell_pixels), grid_span],
              outputs=[b.grid_occupied], device=device)
    label_regions(b.grid_occupied, connectivity=8, out=b.grid_labels, count_out=b.count, scratch=b.scratch)
    wp.launch(_init_region_props_kernel, dim=b.max_regions, inputs=[],
              outputs=[b.pixel_count, b.bbox, b.centroid_steps, b.area_steps, b.min_forward, b.lateral_range,
                       b.bearing_range, b.border], device=device)
    valid_depth_extents(points, rows_out=b.row_extent, columns_out=b.column_extent)
    wp.launch(_region_labels_props_kernel, dim=dim,
              inputs=[b.cells, b.forward, b.lateral, ground, plane_offsets, b.axes, k, float(max_range),
                      b.grid_labels.flatten(), b.row_extent, b.column_extent, span],
              outputs=[b.labels, b.pixel_count, b.bbox, b.centroid_steps, b.area_steps, b.min_forward,
                       b.lateral_range, b.bearing_range, b.border], device=device)
    wp.launch(_region_sums_from_steps_kernel, dim=b.max_regions, inputs=[b.centroid_steps, b.area_steps],
              outputs=[b.centroid_sum, b.area], device=device)
    return b
