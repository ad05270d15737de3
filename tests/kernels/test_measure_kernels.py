"""label_range_histograms, label_bin_extents, split_vec3, gait_from_plane and elevated_labels against NumPy."""

import numpy as np
import warp as wp

from exocross.kernels import (elevated_labels, gait_from_plane, gait_from_points, label_bin_extents,
                              label_range_histograms, split_vec3)


def test_range_histograms_match_numpy(device):
    """Bin each region over its own range like np.histogram, NaN and outside labels skipped."""
    rng = np.random.default_rng(30)
    labels = rng.integers(-1, 4, (40, 50)).astype(np.int32)
    values = rng.normal(0, 1, (40, 50)).astype(np.float32)
    values[rng.random(values.shape) < 0.05] = np.nan
    lo = np.array([-1.0, -2.0, 0.0, 0.5], np.float32)
    hi = np.array([1.0, 2.0, 0.0, 3.0], np.float32)  # region 2: empty range, all in bin 0
    got = label_range_histograms(wp.array(labels, device=device), wp.array(values, device=device),
                                 wp.array(lo, device=device), wp.array(hi, device=device), bin_count=16,
                                 out=wp.full((4, 16), 9, dtype=wp.int32, device=device)).numpy()
    for r in range(4):
        v = values[(labels == r) & ~np.isnan(values)]
        if hi[r] > lo[r]:
            b = np.clip(((v - lo[r]) / (hi[r] - lo[r]) * 16).astype(int), 0, 15)
            want = np.bincount(b, minlength=16)
        else:
            want = np.zeros(16, int)
            want[0] = len(v)
        np.testing.assert_array_equal(got[r], want)


def test_split_vec3(device):
    """Copy out each component."""
    v = np.random.default_rng(31).random((5, 6, 3)).astype(np.float32)
    x, y, z = split_vec3(wp.array(v, dtype=wp.vec3, device=device))
    np.testing.assert_array_equal(np.stack([x.numpy(), y.numpy(), z.numpy()], -1), v)


def test_gait_from_plane_matches_gait_from_points(device):
    """Read the ground plane on the device and agree with the host-parameter version; -1 gives NaN."""
    p = np.random.default_rng(32).uniform(-1, 2, (8, 9, 3)).astype(np.float32)
    up = np.array([0.0, -0.8, -0.6], np.float32)
    pts = wp.array(p, dtype=wp.vec3, device=device)
    normals = wp.array(np.stack([np.array([1.0, 0, 0], np.float32), up]), dtype=wp.vec3, device=device)
    offsets = wp.array([0.3, 0.85], dtype=wp.float32, device=device)
    got = gait_from_plane(pts, normals, offsets, wp.array([1], dtype=wp.int32, device=device)).numpy()
    want = gait_from_points(pts, wp.vec3(*up), 0.85).numpy()
    np.testing.assert_allclose(got, want, atol=1e-6)
    none = gait_from_plane(pts, normals, offsets, wp.array([-1], dtype=wp.int32, device=device)).numpy()
    assert np.isnan(none).all()


def test_elevated_labels(device):
    """Keep labels only where |z| reaches the bound."""
    rng = np.random.default_rng(33)
    labels = rng.integers(-1, 3, (10, 12)).astype(np.int32)
    gait = rng.uniform(-0.05, 0.1, (10, 12, 3)).astype(np.float32)
    gait[0, 0] = np.nan
    got = elevated_labels(wp.array(labels, device=device), wp.array(gait, dtype=wp.vec3, device=device),
                          min_height=0.02).numpy()
    z = gait[..., 2]
    want = np.where(~np.isnan(z) & (np.abs(np.nan_to_num(z)) >= 0.02), labels, -1)
    np.testing.assert_array_equal(got, want)


def test_label_bin_extents_match_numpy(device):
    """Keep each region's lateral min/max and height max per bin of its own range, like NumPy."""
    rng = np.random.default_rng(34)
    labels = rng.integers(-1, 3, (30, 40)).astype(np.int32)
    x = rng.uniform(0.3, 1.2, (30, 40)).astype(np.float32)
    x[rng.random(x.shape) < 0.05] = np.nan
    y = rng.uniform(-0.3, 0.3, (30, 40)).astype(np.float32)
    z = rng.uniform(0.0, 0.2, (30, 40)).astype(np.float32)
    lo = np.array([0.3, 0.5, 0.9], np.float32)
    hi = np.array([1.2, 0.9, 0.9], np.float32)  # region 1 clamps to its end bins, region 2 has an empty range
    d = device
    got = [a.numpy() for a in label_bin_extents(wp.array(labels, device=d), wp.array(x, device=d),
                                                 wp.array(lo, device=d), wp.array(hi, device=d),
                                                 wp.array(y, device=d), wp.array(z, device=d), bin_count=8)]
    for r in range(3):
        sel = (labels == r) & ~np.isnan(x)
        b = (np.clip(((x[sel] - lo[r]) / (hi[r] - lo[r]) * 8).astype(int), 0, 7) if hi[r] > lo[r]
             else np.zeros(sel.sum(), int))
        for k in range(8):
            in_bin = b == k
            want = ((y[sel][in_bin].min(), y[sel][in_bin].max(), z[sel][in_bin].max()) if in_bin.any()
                    else (np.inf, -np.inf, -np.inf))
            np.testing.assert_array_equal([got[0][r, k], got[1][r, k], got[2][r, k]], want)
