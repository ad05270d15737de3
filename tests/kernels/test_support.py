"""supported_labels against a NumPy reference and constructed surfaces with spikes."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import ShapeError, supported_labels


def _ref_supported_labels(labels, gait, points, min_height, min_neighbours, distance, per_sq_range):
    h, w = labels.shape
    z = gait[..., 2]
    off = ~np.isnan(z) & (np.abs(np.nan_to_num(z)) >= min_height) & (labels >= 0)
    out = np.full_like(labels, -1)
    for i in range(h):
        for j in range(w):
            if not off[i, j]:
                continue
            bound = distance + per_sq_range * points[i, j, 2] ** 2
            support = 0
            for ni in range(max(i - 1, 0), min(i + 2, h)):
                for nj in range(max(j - 1, 0), min(j + 2, w)):
                    if (ni, nj) != (i, j) and off[ni, nj] and labels[ni, nj] == labels[i, j]:
                        support += np.sum((points[ni, nj] - points[i, j]) ** 2) <= bound ** 2
            out[i, j] = labels[i, j] if support >= min_neighbours else -1
    return out


@pytest.mark.parametrize("min_neighbours", [0, 3, 8])
def test_matches_numpy(device, min_neighbours):
    """Match the NumPy reference on random labels, heights and points with NaN holes."""
    rng = np.random.default_rng(70)
    shape = (23, 31)
    labels = rng.integers(-1, 3, shape).astype(np.int32)
    points = rng.uniform(0.5, 0.56, shape + (3,)).astype(np.float32)
    gait = rng.uniform(-0.03, 0.06, shape + (3,)).astype(np.float32)
    gait[rng.random(shape) < 0.1] = np.nan
    got = supported_labels(wp.array(labels, device=device), wp.array(gait, dtype=wp.vec3, device=device),
                           wp.array(points, dtype=wp.vec3, device=device), min_height=0.015,
                           min_neighbours=min_neighbours, distance=0.03, distance_per_sq_range=0.05).numpy()
    want = _ref_supported_labels(labels, gait, points, 0.015, min_neighbours, 0.03, 0.05)
    np.testing.assert_array_equal(got, want)


def test_edge_spikes_dropped_surface_kept(device):
    """Keep a box face with its corners; drop lone spikes beside it and a spike far in depth."""
    shape = (20, 20)
    labels = np.full(shape, 0, np.int32)
    v, u = np.indices(shape).astype(np.float32)
    points = np.stack([u * 0.003, v * 0.003, np.full(shape, 1.0, np.float32)], -1).astype(np.float32)
    gait = np.zeros(shape + (3,), np.float32)
    gait[5:12, 5:12, 2] = 0.05  # the face: 7 x 7 pixels standing 5 cm off the ground
    gait[3, 14, 2] = gait[16, 2, 2] = 0.03  # lone spikes on the floor
    gait[12, 12, 2] = 0.05  # touches the face's corner diagonally: one neighbour only
    points[8, 8, 2] = 1.2  # a flying pixel inside the face, 20 cm behind it
    got = supported_labels(wp.array(labels, device=device), wp.array(gait, dtype=wp.vec3, device=device),
                           wp.array(points, dtype=wp.vec3, device=device), min_height=0.015, min_neighbours=3,
                           distance=0.02, distance_per_sq_range=0.01).numpy()
    want = np.full(shape, -1, np.int32)
    want[5:12, 5:12] = 0
    want[8, 8] = -1
    np.testing.assert_array_equal(got, want)


def test_exception(device):
    """Reject mismatched shapes."""
    labels = wp.zeros((4, 5), dtype=wp.int32, device=device)
    with pytest.raises(ShapeError):
        supported_labels(labels, wp.zeros((4, 6), dtype=wp.vec3, device=device),
                         wp.zeros((4, 5), dtype=wp.vec3, device=device), min_height=0.01, min_neighbours=3,
                         distance=0.02)
