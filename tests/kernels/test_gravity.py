"""gait_from_points and band_compensation against analytic floors and a NumPy reference."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import KernelError, band_compensation, gait_from_points
from exocross.pipeline.geometry import world_from_camera

K = (200.0, 200.0, 79.5, 59.5)
SHAPE = (120, 160)


def _scene_points(pitch, roll, height, box=None):
    """Optical-frame points of a floor (and optionally a box top) seen from a tilted camera; also the
    world (x fwd, y left, z up) coordinates of each point."""
    rot = world_from_camera(pitch, roll)
    v, u = np.indices(SHAPE)
    rays = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones(SHAPE)], -1)
    world_rays = rays @ rot.T
    t = height / -world_rays[..., 2]
    world = world_rays * t[..., None] + np.array([0, 0, height])
    return (rays * t[..., None]).astype(np.float32), world, rot


@pytest.mark.parametrize("pitch_deg, roll_deg, height", [(55, 0, 0.85), (35, 5, 0.7), (75, -5, 1.0)])
def test_exact_matches_world_geometry(device, pitch_deg, roll_deg, height):
    """Recover forward, lateral and height of floor points to 0.1 mm for any pitch and roll."""
    points, world, rot = _scene_points(np.radians(pitch_deg), np.radians(roll_deg), height)
    up = rot.T @ np.array([0.0, 0.0, 1.0])
    poisoned = wp.full(SHAPE, wp.vec3(9.0, 9.0, 9.0), dtype=wp.vec3, device=device)
    got = gait_from_points(wp.array(points, dtype=wp.vec3, device=device), wp.vec3(*up), height, out=poisoned).numpy()
    # gait x is the optical axis projected on the floor: with roll the world x axis is that projection
    forward = rot[:, 2] - rot[:, 2] @ np.array([0, 0, 1.0]) * np.array([0, 0, 1.0])
    forward /= np.linalg.norm(forward)
    left = np.cross([0, 0, 1.0], forward)
    want = np.stack([world @ forward, world @ left, world[..., 2]], -1)
    valid = np.isfinite(points[..., 2]) & (points[..., 2] > 0) & (points[..., 2] < 20)
    np.testing.assert_allclose(got[valid], want[valid], atol=1e-4 * np.max(np.abs(want[valid])))
    assert np.abs(got[valid][:, 2]).max() < 1e-4 * points[valid][:, 2].max() + 1e-5


def test_edge_invalid_points(device):
    """Keep NaN points NaN."""
    p = np.full((3, 4, 3), np.nan, np.float32)
    p[1, 1] = (0.0, 0.5, 1.0)
    got = gait_from_points(wp.array(p, dtype=wp.vec3, device=device), wp.vec3(0.0, -1.0, 0.0), 0.8).numpy()
    assert np.isnan(got[0, 0]).all()
    np.testing.assert_allclose(got[1, 1], [1.0, 0.0, 0.3], atol=1e-6)


def _ref_band(depth, n, pitch, step, height):
    band = (np.arange(depth.shape[0]) * n) // depth.shape[0]
    alpha = (pitch + (band - (n - 1) / 2) * step)[:, None]
    return depth * np.cos(alpha), height - depth * np.sin(alpha)


@pytest.mark.parametrize("band_count", [1, 5, 9])
def test_band_matches_numpy(device, band_count):
    """Match the NumPy reference of the paper's band formula, NaN kept."""
    depth = np.random.default_rng(9).uniform(0.3, 2.0, SHAPE).astype(np.float32)
    depth[3, 4] = np.nan
    d, h = band_compensation(wp.array(depth, device=device), band_count=band_count, pitch=0.9, band_step=0.08,
                             camera_height=0.85, distance_out=wp.full(SHAPE, 9.0, dtype=wp.float32, device=device),
                             height_out=wp.full(SHAPE, 9.0, dtype=wp.float32, device=device))
    want_d, want_h = _ref_band(depth.astype(np.float64), band_count, 0.9, 0.08, 0.85)
    np.testing.assert_allclose(d.numpy(), want_d, atol=1e-5, equal_nan=True)
    np.testing.assert_allclose(h.numpy(), want_h, atol=1e-5, equal_nan=True)


def test_band_centre_row_is_exact(device):
    """Place the optical-axis floor point exactly with an odd band count (centre band at the IMU pitch)."""
    pitch, height = np.radians(50.0), 0.85
    points, world, _ = _scene_points(pitch, 0.0, height)
    depth = np.linalg.norm(points, axis=-1).astype(np.float32)  # range along each ray
    d, h = band_compensation(wp.array(depth, device=device), band_count=1, pitch=pitch, band_step=0.0,
                             camera_height=height)
    row, col = int(K[3]), int(K[2])
    assert abs(d.numpy()[row, col] - world[row, col, 0]) < 3e-3
    assert abs(h.numpy()[row, col]) < 3e-3


def test_exception():
    """Reject zero bands."""
    with pytest.raises(KernelError, match="band_count"):
        band_compensation(wp.zeros((2, 2), dtype=wp.float32, device="cpu"), band_count=0, pitch=0.5,
                          band_step=0.1, camera_height=0.8)
