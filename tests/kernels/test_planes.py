"""label_planes against a NumPy reference."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import KernelError, PlaneCoverage, label_planes


def _ref_label_planes(p, n, plane_n, plane_d, max_distance, max_angle):
    dist = np.abs(p @ plane_n.T + plane_d)  # (H, W, P)
    dist = np.where(np.isnan(dist), np.inf, dist)
    # the nearest plane, ties to the later one: search reversed
    nearest = dist.shape[-1] - 1 - np.argmin(dist[..., ::-1], axis=-1)
    near = np.take_along_axis(dist, nearest[..., None], -1)[..., 0] <= max_distance
    cos = np.abs(np.sum(n * plane_n[nearest], axis=-1))
    return np.where(near & (cos >= np.cos(max_angle)), nearest, -1)


def test_matches_numpy(device):
    """Label random points against three planes like the NumPy reference, invalid points -1."""
    rng = np.random.default_rng(10)
    shape = (50, 70)
    plane_n = np.array([[0, -0.8, -0.6], [0, 0, -1.0], [1.0, 0, 0]], np.float32)
    plane_d = np.array([0.8, 2.0, -0.3], np.float32)
    p = rng.uniform(-1, 3, (*shape, 3)).astype(np.float32)
    n = rng.normal(0, 1, (*shape, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    # make a third of the pixels real inliers of plane 0
    sel = rng.random(shape) < 0.33
    p[sel] -= ((p[sel] @ plane_n[0] + plane_d[0]) + rng.normal(0, 0.01, sel.sum()).astype(np.float32))[:, None] * plane_n[0]
    n[sel] = plane_n[0]
    p[rng.random(shape) < 0.05] = np.nan
    got = label_planes(wp.array(p, dtype=wp.vec3, device=device), wp.array(n, dtype=wp.vec3, device=device),
                       wp.array(plane_n, dtype=wp.vec3, device=device), wp.array(plane_d, device=device),
                       max_distance=0.02, max_angle=np.radians(15),
                       out=wp.full(shape, 77, dtype=wp.int32, device=device)).numpy()
    want = _ref_label_planes(p.astype(np.float64), n.astype(np.float64), plane_n.astype(np.float64),
                             plane_d.astype(np.float64), 0.02, np.radians(15))
    assert (got == want).mean() > 0.999  # float32 rounding at the exact bounds
    assert (got == 0).sum() > 0.2 * got.size


K = (200.0, 200.0, 159.5, 119.5)


def _plane_points(shape, normal, offset):
    """Points of the plane n . p + d = 0 seen through the pinhole K, shape (H, W, 3)."""
    v, u = np.indices(shape)
    rays = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones(shape)], -1)
    return (rays * (-offset / (rays @ normal))[..., None]).astype(np.float32)


def _ref_coverage(labels, normals, offsets):
    fx, fy, cx, cy = K
    v, u = np.indices(labels.shape)
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones(labels.shape)], -1)
    areas, rows, cols = [], [], []
    for p in range(len(offsets)):
        inlier = labels == p
        c = np.abs(rays[inlier] @ normals[p])
        areas.append(np.sum(offsets[p] ** 2 / (fx * fy * c**3)))
        col = np.where(inlier, u, -1)
        rows.append((np.where(inlier.any(1), np.where(inlier, u, 1 << 30).min(1), 1 << 30), col.max(1)))
        cols.append(np.where(inlier, v, -1).max(0))
    return np.array(areas), rows, cols


@pytest.mark.parametrize("normal_stride", [1, 2])
def test_coverage_matches_numpy_and_geometry(device, normal_stride):
    """Gather counts, areas and row/column extents of the labels in the labelling pass, as NumPy does
    from the labels; a fronto-parallel plane filling the image covers (W d / fx) (H d / fy)."""
    shape = (240, 320)
    plane_n = np.array([[0.0, 0.0, -1.0], [0.0, -0.8, -0.6]], np.float32)
    plane_d = np.array([1.5, 0.9], np.float32)
    p = _plane_points(shape, plane_n[0].astype(np.float64), 1.5)
    tilted = _plane_points(shape, plane_n[1].astype(np.float64), 0.9)
    right = np.zeros(shape, bool)
    right[150:, 200:] = True
    right[40:60, 20:35] = True  # a patch of plane 1 inside plane 0
    p[right] = tilted[right]
    n = np.where(right[..., None], plane_n[1], plane_n[0]).astype(np.float32)
    p[:5] = np.nan
    points = wp.array(p, dtype=wp.vec3, device=device)
    normals = wp.array(n[::normal_stride, ::normal_stride], dtype=wp.vec3, device=device)
    coverage = PlaneCoverage(shape, 2, device)
    labels = label_planes(points, normals, wp.array(plane_n, dtype=wp.vec3, device=device),
                          wp.array(plane_d, device=device), max_distance=0.01, max_angle=0.3,
                          normal_stride=normal_stride, k=wp.vec4(*K), coverage=coverage).numpy()
    assert (labels[:5] == -1).all() and (labels[right & (np.arange(shape[0]) >= 5)[:, None]] == 1).mean() > 0.99
    areas, rows, cols = _ref_coverage(labels, plane_n.astype(np.float64), plane_d.astype(np.float64))
    np.testing.assert_array_equal(coverage.counts.numpy(), [(labels == 0).sum(), (labels == 1).sum()])
    np.testing.assert_allclose(coverage.areas.numpy(), areas, rtol=1e-3)  # float32 sums per run (32 px on CUDA)
    for q in range(2):
        np.testing.assert_array_equal(coverage.row_first.numpy()[q], rows[q][0])
        np.testing.assert_array_equal(coverage.row_last.numpy()[q], rows[q][1])
        np.testing.assert_array_equal(coverage.column_last.numpy()[q], cols[q])
    full = PlaneCoverage(shape, 1, device)
    label_planes(wp.array(_plane_points(shape, plane_n[0].astype(np.float64), 1.5), dtype=wp.vec3, device=device),
                 wp.array(np.broadcast_to(plane_n[0], (*shape, 3)).copy(), dtype=wp.vec3, device=device),
                 wp.array(plane_n[:1], dtype=wp.vec3, device=device), wp.array(plane_d[:1], device=device),
                 max_distance=0.01, max_angle=0.3, k=wp.vec4(*K), coverage=full)
    np.testing.assert_allclose(full.areas.numpy()[0], (shape[1] * 1.5 / K[0]) * (shape[0] * 1.5 / K[1]), rtol=1e-3)


def test_edge_intersection_takes_the_nearer_plane_or_none(device):
    """Near the line where floor and wall meet, label a point with the nearer plane when its normal
    agrees with it, and with none (not the farther plane) when its normal is the farther plane's."""
    floor, wall = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    plane_n = np.array([floor, wall], np.float32)
    plane_d = np.array([0.8, 2.0], np.float32)  # y = 0.8 and z = 2
    p = np.array([[[0.0, 0.795, 1.99], [0.0, 0.795, 1.99], [0.0, 0.79, 1.999]]], np.float32)  # 5 mm / 10 mm off
    n = np.array([[floor, wall, wall]], np.float32)
    got = label_planes(wp.array(p, dtype=wp.vec3, device=device), wp.array(n, dtype=wp.vec3, device=device),
                       wp.array(plane_n, dtype=wp.vec3, device=device), wp.array(plane_d, device=device),
                       max_distance=0.02, max_angle=np.radians(30)).numpy()[0]
    # the first two are 5 mm from the floor and 10 mm from the wall; the third 1 mm from the wall
    np.testing.assert_array_equal(got, [0, -1, 1])


def test_exception():
    """Reject an angle bound beyond 90 deg and mismatched plane arrays."""
    p = wp.zeros((2, 2), dtype=wp.vec3, device="cpu")
    with pytest.raises(KernelError, match="max_angle"):
        label_planes(p, p, wp.zeros(1, dtype=wp.vec3, device="cpu"), wp.zeros(1, dtype=wp.float32, device="cpu"),
                     max_distance=0.1, max_angle=2.0)
    with pytest.raises(KernelError, match="plane_offsets"):
        label_planes(p, p, wp.zeros(1, dtype=wp.vec3, device="cpu"), wp.zeros(2, dtype=wp.float32, device="cpu"),
                     max_distance=0.1, max_angle=0.5)
    with pytest.raises(KernelError, match="at most 8"):
        label_planes(p, p, wp.zeros(9, dtype=wp.vec3, device="cpu"), wp.zeros(9, dtype=wp.float32, device="cpu"),
                     max_distance=0.1, max_angle=0.5)
    with pytest.raises(KernelError, match="intrinsics"):
        label_planes(p, p, wp.zeros(1, dtype=wp.vec3, device="cpu"), wp.zeros(1, dtype=wp.float32, device="cpu"),
                     max_distance=0.1, max_angle=0.5, coverage=PlaneCoverage((2, 2), 1, "cpu"))
