"""label_planes against a NumPy reference."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import KernelError, label_planes


def _ref_label_planes(p, n, plane_n, plane_d, max_distance, max_angle):
    dist = np.abs(p @ plane_n.T + plane_d)  # (H, W, P)
    cos = np.abs(n @ plane_n.T)
    ok = (dist <= max_distance) & (cos >= np.cos(max_angle)) & ~np.isnan(dist) & ~np.isnan(cos)
    dist = np.where(ok, dist, np.inf)
    # ties go to the later plane: search reversed
    best = dist.shape[-1] - 1 - np.argmin(dist[..., ::-1], axis=-1)
    return np.where(ok.any(-1), best, -1)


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


def test_exception():
    """Reject an angle bound beyond 90 deg and mismatched plane arrays."""
    p = wp.zeros((2, 2), dtype=wp.vec3, device="cpu")
    with pytest.raises(KernelError, match="max_angle"):
        label_planes(p, p, wp.zeros(1, dtype=wp.vec3, device="cpu"), wp.zeros(1, dtype=wp.float32, device="cpu"),
                     max_distance=0.1, max_angle=2.0)
    with pytest.raises(KernelError, match="plane_offsets"):
        label_planes(p, p, wp.zeros(1, dtype=wp.vec3, device="cpu"), wp.zeros(2, dtype=wp.float32, device="cpu"),
                     max_distance=0.1, max_angle=0.5)
