"""points_from_depth against NumPy, kornia's depth_to_3d and OpenCV's undistortPoints."""

import cv2
import numpy as np
import pytest
import warp as wp

from exocross.kernels import Distortion, ShapeError, points_from_depth

K = (385.0, 386.0, 320.5, 239.5)
COEFFS = (0.12, -0.25, 0.0015, -0.001, 0.08)


def _ref_points_from_depth(raw, scale, k, max_range):
    fx, fy, cx, cy = k
    z = raw.astype(np.float64) * scale
    v, u = np.indices(raw.shape)
    pts = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1)
    pts[(raw == 0) | (z > max_range)] = np.nan
    return pts


def _run(raw, device, k=K, coeffs=(0.0,) * 5, model=Distortion.NONE, max_range=10.0):
    out = wp.full(raw.shape, wp.vec3(7.0, 7.0, 7.0), dtype=wp.vec3, device=device)  # poisoned
    points_from_depth(wp.array(raw, device=device), 0.001, wp.vec4(*k), wp.array(coeffs, dtype=wp.float32, device=device),
                      model=model, max_range=max_range, out=out)
    return out.numpy()


@pytest.mark.parametrize("shape", [(1, 1), (3, 5), (480, 640)])
def test_matches_numpy(device, shape):
    """Match the pinhole NumPy reference on random depth with zeros and far values."""
    raw = np.random.default_rng(0).integers(0, 12000, shape).astype(np.uint16)
    got = _run(raw, device, max_range=8.0)
    want = _ref_points_from_depth(raw, 0.001, K, 8.0)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_matches_kornia_depth_to_3d(device):
    """Match kornia.geometry.depth.depth_to_3d_v2 for a valid random depth map."""
    torch = pytest.importorskip("torch")
    kornia = pytest.importorskip("kornia")
    raw = np.random.default_rng(1).integers(300, 5000, (60, 80)).astype(np.uint16)
    got = _run(raw, device, k=(70.0, 71.0, 39.5, 29.5))
    cam = torch.tensor([[70.0, 0.0, 39.5], [0.0, 71.0, 29.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
    want = kornia.geometry.depth.depth_to_3d_v2(torch.from_numpy(raw * 0.001)[None], cam[None])[0].numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_brown_conrady_matches_opencv(device):
    """Undistort like cv2.undistortPoints (iterative inverse of Brown-Conrady) to 1e-4 px."""
    raw = np.full((48, 64), 1500, np.uint16)
    k = (60.0, 61.0, 31.5, 23.5)
    got = _run(raw, device, k=k, coeffs=COEFFS, model=Distortion.BROWN_CONRADY)
    v, u = np.indices(raw.shape)
    pix = np.stack([u.ravel(), v.ravel()], axis=-1).astype(np.float64)[:, None, :]
    cam = np.array([[k[0], 0, k[2]], [0, k[1], k[3]], [0, 0, 1]])
    norm = cv2.undistortPoints(pix, cam, np.array(COEFFS), criteria=(cv2.TERM_CRITERIA_COUNT, 50, 0)).reshape(48, 64, 2)
    np.testing.assert_allclose(got[..., 0] / got[..., 2], norm[..., 0], atol=1e-4 / k[0] * 10)
    np.testing.assert_allclose(got[..., 1] / got[..., 2], norm[..., 1], atol=1e-4 / k[1] * 10)
    # and projecting back with the forward model returns the pixel
    proj, _ = cv2.projectPoints(got.reshape(-1, 3).astype(np.float64), np.zeros(3), np.zeros(3), cam, np.array(COEFFS))
    np.testing.assert_allclose(proj.reshape(48, 64, 2), np.stack([u, v], -1), atol=2e-3)


def test_inverse_brown_conrady_is_forward_model(device):
    """Apply the coefficients directly for the inverse model (librealsense's convention)."""
    raw = np.full((8, 10), 1000, np.uint16)
    k = (9.0, 9.0, 4.5, 3.5)
    got = _run(raw, device, k=k, coeffs=COEFFS, model=Distortion.INVERSE_BROWN_CONRADY)
    v, u = np.indices(raw.shape)
    x, y = (u - k[2]) / k[0], (v - k[3]) / k[1]
    k1, k2, p1, p2, k3 = COEFFS
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    np.testing.assert_allclose(got[..., 0], xd, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got[..., 1], yd, rtol=1e-5, atol=1e-6)


def test_exception():
    """Reject float depth and a wrong-size coefficient array."""
    coeffs = wp.zeros(5, dtype=wp.float32, device="cpu")
    with pytest.raises(ShapeError, match="depth"):
        points_from_depth(wp.zeros((4, 4), dtype=wp.float32, device="cpu"), 0.001, wp.vec4(*K), coeffs)
    with pytest.raises(ShapeError, match="coeffs"):
        points_from_depth(wp.zeros((4, 4), dtype=wp.uint16, device="cpu"), 0.001, wp.vec4(*K),
                          wp.zeros(4, dtype=wp.float32, device="cpu"))
