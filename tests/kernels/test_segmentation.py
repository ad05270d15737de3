"""detect_planes, select_ground and candidate_regions against analytic scenes and NumPy."""

import math

import numpy as np
import pytest
import warp as wp

from exocross.kernels import (BORDER_LEFT, BORDER_RIGHT, BORDER_TOP, CandidateBuffers, KernelError, PlaneBuffers,
                              candidate_regions, detect_planes, points_from_depth, normals_from_points,
                              render_floor_boxes, select_ground, valid_depth_extents)
from exocross.pipeline.geometry import world_from_camera

K = (200.0, 200.0, 159.5, 119.5)
SHAPE = (240, 320)


def _scene(device, boxes, pitch_deg=50.0, roll_deg=0.0, height=0.8, dropout=(0.0, 0.0, 0.0)):
    """Noise-free rendered scene: (points, normals, world_from_camera) on ``device``."""
    rot = world_from_camera(math.radians(pitch_deg), math.radians(roll_deg))
    lo = np.array([b[0] for b in boxes], np.float32).reshape(-1, 3)
    hi = np.array([b[1] for b in boxes], np.float32).reshape(-1, 3)
    depth, _ = render_floor_boxes(
        wp.array(lo, dtype=wp.vec3, device=device), wp.array(hi, dtype=wp.vec3, device=device),
        wp.array(np.full((len(boxes), 3), 100.0, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device),
        wp.vec4(*K), wp.mat33(*rot.astype(np.float32).ravel()), wp.vec3(0.0, 0.0, height), shape=SHAPE,
        floor_color=wp.vec3(150.0, 150.0, 150.0), dropout=wp.vec3(*dropout), noise_coeff=0.0, depth_scale=0.0005,
        max_range=4.0, seed=0)
    points = points_from_depth(depth, 0.0005, wp.vec4(*K), wp.zeros(5, dtype=wp.float32, device=device), max_range=4.0)
    return points, normals_from_points(points, stride=2), rot


def _detect(points, normals, buffers, sample_stride=1):
    if sample_stride > 1:  # the plane finder reads normals on its sample grid
        normals = normals_from_points(points, stride=2, sample_stride=sample_stride)
    return detect_planes(points, normals, buffers, k=wp.vec4(*K), normal_angle=math.radians(12), inlier_angle=math.radians(45),
                         inlier_distance=0.01, inlier_distance_per_sq_range=0.0, min_plane_pixels=500,
                         offset_bin_size=0.02, merge_distance=0.04, fit_range=3.0, refit_iterations=2,
                         sample_stride=sample_stride)


def _angle_deg(a, b):
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(a, b))))))


@pytest.mark.parametrize("sample_stride", [1, 2])
def test_detect_planes_floor_box_top_and_wall(device, sample_stride):
    """Find floor, a box top 15 cm above it and a wall, each within 0.5 deg and 5 mm, and label them."""
    boxes = [((0.7, -0.4, 0.0), (1.3, 0.4, 0.15)),     # wide low box: its top is parallel to the floor
             ((1.8, -3.0, 0.0), (2.0, 3.0, 2.0))]      # a wall across the path
    points, normals, rot = _scene(device, boxes)
    b = _detect(points, normals, PlaneBuffers(SHAPE, device), sample_stride)
    count = int(b.count.numpy()[0])
    n, d, support = b.normals.numpy()[:count], b.offsets.numpy()[:count], b.support.numpy()[:count]
    up = rot.T @ np.array([0.0, 0.0, 1.0])
    facing_back = rot.T @ np.array([-1.0, 0.0, 0.0])  # the wall's face towards the camera
    expected = [(up, 0.8), (up, 0.8 - 0.15), (facing_back, 1.8)]
    labels = b.labels.numpy()
    for normal, offset in expected:
        match = [k for k in range(count) if _angle_deg(n[k], normal) < 0.5 and abs(d[k] - offset) < 0.005]
        assert len(match) == 1, (normal, offset, n, d)
        # support estimates the inliers from every sample_stride-th pixel
        assert abs((labels == match[0]).sum() - support[match[0]]) < 0.05 * support[match[0]] + 50
        assert support[match[0]] > 500


def test_detect_planes_separates_stair_treads(device):
    """Keep parallel treads 12 cm apart as separate planes, not one."""
    boxes = [((0.8, -1.0, 0.0), (3.0, 1.0, 0.12)), ((1.2, -1.0, 0.0), (3.0, 1.0, 0.24))]
    points, normals, rot = _scene(device, boxes, pitch_deg=40.0)
    b = _detect(points, normals, PlaneBuffers(SHAPE, device))
    count = int(b.count.numpy()[0])
    up = rot.T @ np.array([0.0, 0.0, 1.0])
    level = sorted(round(float(b.offsets.numpy()[k]), 3) for k in range(count)
                   if _angle_deg(b.normals.numpy()[k], up) < 1.0)
    np.testing.assert_allclose(level, [0.8 - 0.24, 0.8 - 0.12, 0.8], atol=0.005)


def test_edge_no_valid_points(device):
    """Report no planes for an image without depth."""
    nan = wp.full(SHAPE, wp.vec3(float("nan")), dtype=wp.vec3, device=device)
    b = _detect(nan, nan, PlaneBuffers(SHAPE, device))
    assert int(b.count.numpy()[0]) == 0 and (b.labels.numpy() == -1).all()


def _ref_select_ground(normals, offsets, support, up, max_angle, tie_angle, expected=0.0, tolerance=0.1):
    angles = np.degrees(np.arccos(np.clip(normals @ up, -1, 1)))
    ok = angles <= max_angle
    if not ok.any():
        return -1, 0
    level = np.flatnonzero(ok & (angles <= np.min(angles[ok]) + tie_angle))
    consistent = [k for k in level if expected > 0 and abs(offsets[k] - expected) <= tolerance]
    pool = consistent or list(level)
    best = max(pool, key=lambda k: (offsets[k], support[k]))  # lowest; equal offsets: the larger
    ambiguous = support[level].max() > support[best] or (expected > 0 and not consistent)
    return int(best), int(ambiguous)


def _select(device, normals, offsets, support, up, tie_deg=5.0, expected=None):
    ambiguous = wp.zeros(1, dtype=wp.int32, device=device)
    got = select_ground(wp.array(normals.astype(np.float32), dtype=wp.vec3, device=device),
                        wp.array(np.asarray(offsets, np.float32), device=device), wp.array(support, device=device),
                        wp.array([len(normals)], dtype=wp.int32, device=device),
                        wp.array([2.5 * up], dtype=wp.vec3, device=device),  # any length
                        None if expected is None else wp.array([expected], dtype=wp.float32, device=device),
                        max_angle=math.radians(30.0), tie_angle=math.radians(tie_deg), height_tolerance=0.1,
                        ambiguous_out=ambiguous).numpy()[0]
    return int(got), int(ambiguous.numpy()[0])


@pytest.mark.parametrize("tilt_deg, tie_deg", [(0.0, 5.0), (3.0, 5.0), (3.0, 1.0), (40.0, 5.0)])
def test_select_ground_matches_numpy(device, tilt_deg, tie_deg):
    """Pick the most level plane within 30 deg, ties within the tolerance going to the larger one."""
    up = np.array([0.0, -math.cos(math.radians(tilt_deg)), -math.sin(math.radians(tilt_deg))])
    normals = np.array([[0.0, -1.0, 0.0], [0.0, -0.999, -0.0436], [1.0, 0.0, 0.0], [0.0, -0.9, -0.436]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    support = np.array([500, 900, 3000, 100], np.int32)
    got = _select(device, normals, np.zeros(4), support, up, tie_deg)
    assert got == _ref_select_ground(normals, np.zeros(4), support, up, 30.0, tie_deg)


@pytest.mark.parametrize("expected", [None, 0.85, 0.62, 0.30])
def test_select_ground_lowest_level_plane(device, expected):
    """Take the lowest level plane that agrees with the expected height: the floor at 0.85 m below
    a larger box top at 0.62 m, a landing at 1.05 m below the floor only without an expectation."""
    up = np.array([0.0, -1.0, 0.0])
    normals = np.array([[0.0, -1.0, 0.0], [0.0, -0.9995, -0.03], [0.0, -0.999, 0.04], [1.0, 0.0, 0.0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.array([0.85, 0.62, 1.05, 2.0])
    support = np.array([4000, 9000, 800, 20000], np.int32)
    got = _select(device, normals, offsets, support, up, expected=expected)
    want = _ref_select_ground(normals, offsets, support, up, 30.0, 5.0, expected or 0.0)
    assert got == want
    # read by hand: without an expectation the lowest (the landing); at 0.85 the floor; at 0.62 the
    # box top (nothing lower agrees); at 0.30 nothing agrees: the lowest, flagged
    assert got[0] == {None: 2, 0.85: 0, 0.62: 1, 0.30: 2}[expected]
    # ambiguous wherever the larger box top lost, or nothing agreed
    assert got[1] == {None: 1, 0.85: 1, 0.62: 0, 0.30: 1}[expected]


def test_select_ground_without_up(device):
    """Give no ground for a zero up vector, however level a plane is."""
    got = select_ground(wp.array([[0.0, -1.0, 0.0]], dtype=wp.vec3, device=device),
                        wp.zeros(1, dtype=wp.float32, device=device), wp.array([100], dtype=wp.int32, device=device),
                        wp.array([1], dtype=wp.int32, device=device), wp.zeros(1, dtype=wp.vec3, device=device),
                        max_angle=math.radians(30.0), tie_angle=math.radians(5.0)).numpy()[0]
    assert got == -1


def _candidates(device, boxes, dropout=(0.0, 0.0, 0.0), self_zone=0.2, min_cell_pixels=3, **scene):
    points, normals, rot = _scene(device, boxes, dropout=dropout, **scene)
    planes = _detect(points, normals, PlaneBuffers(SHAPE, device))
    up = rot.T @ np.array([0.0, 0.0, 1.0])
    ground = select_ground(planes.normals, planes.offsets, planes.support, planes.count,
                           wp.array([up], dtype=wp.vec3, device=device), max_angle=math.radians(30), tie_angle=math.radians(5))
    b = candidate_regions(planes.labels, points, ground, planes.normals, planes.offsets, planes.coverage, wp.vec4(*K),
                          CandidateBuffers(SHAPE, device, grid_shape=(120, 160)), self_zone=self_zone,
                          max_range=4.0, cell_size=0.025, min_cell_pixels=min_cell_pixels)
    return planes, b, int(ground.numpy()[0])


def _ref_candidate_mask(labels, ground, forward, self_zone):
    g = labels == ground
    h, w = labels.shape
    rows = [np.flatnonzero(r) for r in g]
    lo = np.array([r.min() if r.size else 1 << 30 for r in rows])
    hi = np.array([r.max() if r.size else -1 for r in rows])
    cols = [np.flatnonzero(c) for c in g.T]
    col_hi = np.array([c.max() if c.size else -1 for c in cols])
    v, u = np.indices((h, w))
    enclosed = ((lo[:, None] < u) & (u < hi[:, None])) | (v < col_hi[None, :])
    return enclosed & ~g & ~np.isnan(forward) & (np.nan_to_num(forward, nan=-1) >= self_zone)


def test_candidate_mask_matches_numpy(device):
    """Select non-ground pixels enclosed in their row or above ground in their column, as NumPy does."""
    planes, b, g = _candidates(device, [((0.6, -0.1, 0.0), (0.8, 0.1, 0.1))], dropout=(0.45, 0.2, 0.05))
    want = _ref_candidate_mask(planes.labels.numpy(), g, b.forward.numpy(), 0.2)
    np.testing.assert_array_equal(b.raw_cells.numpy() != -2, want)  # NOT_CANDIDATE
    mask = b.cells.numpy() >= 0
    assert (mask <= want).all()  # the opening only removes pixels


def test_candidate_regions_drop_isolated_pixels(device):
    """Drop non-ground pixels without enough candidate neighbours (depth noise) before they count
    towards a cell, so they make no region of their own, and keep the box whole."""
    points, normals, rot = _scene(device, [((0.6, -0.1, 0.0), (0.8, 0.1, 0.1))])
    planes = _detect(points, normals, PlaneBuffers(SHAPE, device))
    labels = planes.labels.numpy()
    rng = np.random.default_rng(4)
    speckle = np.zeros(SHAPE, bool)
    speckle[rng.integers(150, 230, 60) // 2 * 2, rng.integers(20, 300, 60) // 2 * 2] = True  # isolated
    speckle &= labels == 0
    labels[speckle] = -1
    planes.labels.assign(labels)
    up = rot.T @ np.array([0.0, 0.0, 1.0])
    ground = select_ground(planes.normals, planes.offsets, planes.support, planes.count,
                           wp.array([up], dtype=wp.vec3, device=device), max_angle=math.radians(30),
                           tie_angle=math.radians(5))
    # the coverage of the unedited labels still bounds the ground
    b = candidate_regions(planes.labels, points, ground, planes.normals, planes.offsets, planes.coverage,
                          wp.vec4(*K), CandidateBuffers(SHAPE, device, grid_shape=(120, 160)), self_zone=0.2,
                          max_range=4.0, cell_size=0.025, min_cell_pixels=1, min_neighbours=4)
    regions = b.labels.numpy()
    assert (b.raw_cells.numpy()[speckle] >= 0).sum() >= 30  # most are candidates (the rest in the self zone) ...
    assert (b.cells.numpy()[speckle] == -1).all() and (regions[speckle] == -1).all()  # ... but despeckled
    sizes = [(regions == r).sum() for r in range(int(b.count.numpy()[0]))]
    assert sum(n > 100 for n in sizes) == 1 and min(sizes) > 0  # the box, and no empty speckle regions


def _ref_footprint(axes, d, max_range):
    """Ground area [m^2] each pixel's ray covers where it meets the ground plane within max_range."""
    v, u = np.indices(SHAPE)
    rays = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones(SHAPE)], axis=-1)
    along = rays @ axes[0].astype(np.float64)
    meets = (along < 0) & (-d / np.where(along < 0, along, -1.0) < max_range)
    return np.where(meets, d * d / (K[0] * K[1] * np.abs(along) ** 3), 0.0)


def test_candidate_regions_box_and_dropout(device):
    """Make one region per box and one for the dropout, with NumPy-equal pixel counts, boxes, footprint
    areas and lateral / bearing ranges."""
    boxes = [((0.6, -0.15, 0.0), (0.8, 0.15, 0.1)), ((1.0, 0.1, 0.0), (1.15, 0.3, 0.2))]
    planes, b, g = _candidates(device, boxes, dropout=(0.45, -0.25, 0.05))
    labels = b.labels.numpy()
    count = int(b.count.numpy()[0])
    forward = b.forward.numpy()
    big = [r for r in range(count) if (labels == r).sum() > 100]
    nearest = sorted(round(float(np.nanmin(forward[labels == r])), 2) for r in big)
    # dropout edge at 0.40 m, box fronts at 0.60 and 1.00 m
    np.testing.assert_allclose(nearest, [0.40, 0.60, 1.00], atol=0.02)
    for r in big:
        sel = labels == r
        v, u = np.nonzero(sel)
        assert b.pixel_count.numpy()[r] == sel.sum()
        np.testing.assert_array_equal(b.bbox.numpy()[r], [u.min(), v.min(), u.max(), v.max()])
        np.testing.assert_allclose(b.centroid_sum.numpy()[r], [u.sum(), v.sum()], rtol=1e-5)
        footprint = _ref_footprint(b.axes.numpy(), float(planes.offsets.numpy()[g]), 4.0)
        np.testing.assert_allclose(b.area.numpy()[r], footprint[sel].sum(), rtol=1e-4)
        np.testing.assert_allclose(b.min_forward.numpy()[r], np.nanmin(forward[sel]), rtol=1e-6)
        lateral = b.lateral.numpy()[sel]
        np.testing.assert_allclose(b.lateral_range.numpy()[r], [lateral.min(), lateral.max()], rtol=1e-6)
        bearing = lateral / forward[sel]
        np.testing.assert_allclose(b.bearing_range.numpy()[r], [bearing.min(), bearing.max()], rtol=1e-5)


def test_edge_far_border_and_no_ground(device):
    """Flag a box running off the far border, and give no candidates without a ground plane."""
    planes, b, g = _candidates(device, [((1.1, -0.2, 0.0), (3.0, 0.2, 0.3))], pitch_deg=60.0)
    labels = b.labels.numpy()
    far = [r for r in range(int(b.count.numpy()[0])) if (labels == r).sum() > 100]
    assert any(b.border.numpy()[r] & int(BORDER_TOP) for r in far)
    b.ground.fill_(-1)
    candidate_regions(planes.labels, wp.zeros(SHAPE, dtype=wp.vec3, device=device), b.ground, planes.normals,
                      planes.offsets, planes.coverage, wp.vec4(*K), b,
                      self_zone=0.2, max_range=4.0, cell_size=0.025, min_cell_pixels=3)
    assert (b.cells.numpy() < 0).all() and int(b.count.numpy()[0]) == 0


def _ref_extents(valid: np.ndarray) -> np.ndarray:
    """(first, last) True index along axis 1 of each row of ``valid``, -1 where none."""
    any_ = valid.any(axis=1)
    first = np.where(any_, valid.argmax(axis=1), -1)
    last = np.where(any_, valid.shape[1] - 1 - valid[:, ::-1].argmax(axis=1), -1)
    return np.stack([first, last], axis=1)


def test_valid_depth_extents_match_numpy(device):
    """Where valid depth begins and ends in every row and column, against NumPy, with rows and columns
    that have none and a band without depth along the right border."""
    rng = np.random.default_rng(3)
    points = rng.uniform(0.5, 2.0, (*SHAPE, 3)).astype(np.float32)
    points[rng.random(SHAPE) < 0.3] = np.nan
    points[:, 300:] = np.nan
    points[17] = np.nan
    points[:, 5] = np.nan
    rows, columns = valid_depth_extents(wp.array(points, dtype=wp.vec3, device=device))
    valid = ~np.isnan(points[..., 2])
    np.testing.assert_array_equal(rows.numpy(), _ref_extents(valid))
    np.testing.assert_array_equal(columns.numpy(), _ref_extents(valid.T))


def _box_region(device, points: np.ndarray, planes, ground) -> tuple[int, np.ndarray]:
    """Border bits and bbox (u0, v0, u1, v1) of the largest candidate region in ``points`` (the box)."""
    b = candidate_regions(planes.labels, wp.array(points, dtype=wp.vec3, device=device), ground, planes.normals,
                          planes.offsets, planes.coverage, wp.vec4(*K), CandidateBuffers(SHAPE, device),
                          self_zone=0.2, max_range=4.0, cell_size=0.025, min_cell_pixels=3)
    labels = b.labels.numpy()
    box = max(range(int(b.count.numpy()[0])), key=lambda r: (labels == r).sum())
    return int(b.border.numpy()[box]), b.bbox.numpy()[box]


def test_a_region_cut_by_the_end_of_valid_depth_has_that_border(device):
    """A box whose right part and far part lie in bands without depth (a registration margin, a range
    cut) is flagged on those sides like a box running off the image; a dropout beside it inside the
    image, where depth goes on beyond, is no border."""
    points_wp, normals, rot = _scene(device, [((0.9, -0.1, 0.0), (1.2, 0.25, 0.15))])
    planes = _detect(points_wp, normals, PlaneBuffers(SHAPE, device))
    up = rot.T @ np.array([0.0, 0.0, 1.0])
    ground = select_ground(planes.normals, planes.offsets, planes.support, planes.count,
                           wp.array([up], dtype=wp.vec3, device=device), max_angle=math.radians(30),
                           tie_angle=math.radians(5))
    points = points_wp.numpy()
    whole, (u0, v0, u1, v1) = _box_region(device, points, planes, ground)
    assert whole & int(BORDER_RIGHT | BORDER_TOP | BORDER_LEFT) == 0
    cut = points.copy()
    cut[:, (u0 + u1) // 2:] = np.nan              # no depth right of the box's middle
    cut[:(v0 + v1) // 2] = np.nan                 # nor above its middle row
    bits, _ = _box_region(device, cut, planes, ground)
    assert bits & int(BORDER_RIGHT) and bits & int(BORDER_TOP) and not bits & int(BORDER_LEFT)
    hole = points.copy()
    hole[v0:v1 + 1, u1 + 1:u1 + 12] = np.nan      # a dropout beside it, depth beyond
    assert _box_region(device, hole, planes, ground)[0] & int(BORDER_RIGHT | BORDER_TOP) == 0


def test_exception():
    """Reject buffers made for another image size."""
    p = wp.zeros(SHAPE, dtype=wp.vec3, device="cpu")
    with pytest.raises(KernelError, match="buffers"):
        _detect(p, p, PlaneBuffers((10, 10), "cpu"))


def _ref_sort_planes(normals, offsets, support, max_planes, merge_cos, merge_distance):
    """NumPy reference of the plane sort: more support first, then nearer, then by normal; a plane
    repeating a kept one (normals within ``merge_cos``, offsets within ``merge_distance``) is dropped."""
    order = sorted(range(len(support)), key=lambda k: (-support[k], offsets[k], *normals[k]))
    kept = []
    for a in order:
        repeats = any(np.dot(normals[a], normals[b]) >= merge_cos and abs(offsets[a] - offsets[b]) <= merge_distance
                      for b in kept)
        if not repeats and len(kept) < max_planes:
            kept.append(a)
    return kept


def test_plane_order_does_not_depend_on_arrival_order(device):
    """A GPU finds planes in no fixed order: every arrival order of the same planes gives the same list,
    the reference's. Two near-duplicate floors (2 cm apart) with equal support are the case that made
    plane heights differ by 1 cm between machines."""
    from exocross.kernels.segmentation import _sort_planes_kernel

    up = np.array([0.0, -0.6, -0.8], np.float32)
    wall = np.array([0.0, 0.0, -1.0], np.float32)
    side = np.array([-1.0, 0.0, 0.0], np.float32)
    normals = np.array([up, up, wall, side, up, wall], np.float32)
    offsets = np.array([0.82, 0.80, 1.9, 0.7, 0.55, 2.5], np.float32)
    support = np.array([1000, 1000, 1500, 1000, 400, 1500], np.int32)
    merge_cos, merge_distance, max_planes = math.cos(math.radians(12.0)), 0.04, 4
    want = _ref_sort_planes(normals, offsets, support, max_planes, merge_cos, merge_distance)
    rng = np.random.default_rng(1)
    for _ in range(12):
        order = rng.permutation(len(support))
        n = wp.array(normals[order], dtype=wp.vec3, device=device)
        d = wp.array(offsets[order], dtype=wp.float32, device=device)
        s = wp.array(support[order], dtype=wp.int32, device=device)
        count = wp.array([len(support)], dtype=wp.int32, device=device)
        wp.launch(_sort_planes_kernel, dim=1, inputs=[n, d, s, count, max_planes, merge_cos, merge_distance],
                  device=device)
        kept = int(count.numpy()[0])
        np.testing.assert_array_equal(d.numpy()[:kept], offsets[want])
        np.testing.assert_array_equal(s.numpy()[:kept], support[want])
        np.testing.assert_array_equal(n.numpy()[:kept], normals[want])
