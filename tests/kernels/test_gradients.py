"""depth_gradients and gradient_angles against kornia's spatial_gradient, NumPy and the definitions."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import GradientKernel, depth_from_points, depth_gradients, gradient_angles
from exocross.kernels.gradients import angle_bin_edges, gradient_angle_bins


def _ref_gradients(depth, side, centre, norm):
    pad = np.pad(depth.astype(np.float64), 1, mode="edge")
    h, w = depth.shape
    gx = np.zeros((h, w))
    gy = np.zeros((h, w))
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            z = pad[1 + di:1 + di + h, 1 + dj:1 + dj + w]
            gx += (centre if di == 0 else side) * dj * z
            gy += (centre if dj == 0 else side) * di * z
    return gx * norm, gy * norm


def _poison(shape, device):
    return wp.full(shape, 99.0, dtype=wp.float32, device=device)


def test_matches_kornia_sobel(device):
    """Match kornia.filters.spatial_gradient (normalised Sobel, replicate border)."""
    torch = pytest.importorskip("torch")
    kornia = pytest.importorskip("kornia")
    depth = np.random.default_rng(5).uniform(0.5, 3.0, (40, 56)).astype(np.float32)
    gx, gy = depth_gradients(wp.array(depth, device=device), gx_out=_poison(depth.shape, device),
                             gy_out=_poison(depth.shape, device))
    ref = kornia.filters.spatial_gradient(torch.from_numpy(depth)[None, None], mode="sobel", normalized=True)[0, 0]
    np.testing.assert_allclose(gx.numpy(), ref[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(gy.numpy(), ref[1].numpy(), atol=1e-5)


def test_matches_numpy_scharr(device):
    """Match the NumPy Scharr reference, NaN spreading to the 3x3 neighbourhood."""
    depth = np.random.default_rng(6).uniform(0.5, 3.0, (30, 41)).astype(np.float32)
    depth[10, 10] = np.nan
    gx, gy = depth_gradients(wp.array(depth, device=device), kernel=GradientKernel.SCHARR)
    want_x, want_y = _ref_gradients(depth, 3.0, 10.0, 1.0 / 32.0)
    np.testing.assert_allclose(gx.numpy(), want_x, atol=1e-5, equal_nan=True)
    np.testing.assert_allclose(gy.numpy(), want_y, atol=1e-5, equal_nan=True)
    assert np.isnan(gx.numpy()[9:12, 9:12]).all() and not np.isnan(gx.numpy()[7, 7])


def test_edge_linear_ramp(device):
    """Give a depth ramp z = a u + b v its exact slopes with either stencil."""
    v, u = np.indices((20, 30))
    depth = (1.0 + 0.01 * u - 0.004 * v).astype(np.float32)
    for kernel in GradientKernel:
        gx, gy = depth_gradients(wp.array(depth, device=device), kernel=kernel)
        np.testing.assert_allclose(gx.numpy()[1:-1, 1:-1], 0.01, atol=1e-6)
        np.testing.assert_allclose(gy.numpy()[1:-1, 1:-1], -0.004, atol=1e-6)


def test_angles_match_definition(device):
    """Compute orientation = atan(gy/gx) in [-90, 90] deg and normal angle = atan2(-gy, -gx)."""
    rng = np.random.default_rng(7)
    gx = rng.normal(0, 1, (25, 35)).astype(np.float32)
    gy = rng.normal(0, 1, (25, 35)).astype(np.float32)
    gx[0, :5] = [0.0, 0.0, 1.0, -1.0, np.nan]
    gy[0, :5] = [1.0, -1.0, 0.0, 0.0, 1.0]
    orientation, normal = gradient_angles(wp.array(gx, device=device), wp.array(gy, device=device),
                                          orientation_out=_poison(gx.shape, device),
                                          normal_angle_out=_poison(gx.shape, device))
    with np.errstate(divide="ignore", invalid="ignore"):
        want_o = np.arctan(gy.astype(np.float64) / gx)
    o = orientation.numpy()
    assert np.nanmin(o) >= -np.pi / 2 and np.nanmax(o) <= np.pi / 2
    np.testing.assert_allclose(np.abs(o[0, :2]), np.pi / 2, atol=1e-6)  # vertical gradient
    np.testing.assert_allclose(o.ravel()[5:], want_o.ravel()[5:], atol=1e-5)
    n = normal.numpy()
    assert np.nanmin(n) > -np.pi and np.nanmax(n) <= np.pi
    wrapped = np.angle(np.exp(1j * (n - np.arctan2(-gy, -gx))))  # atan2(-0.0, -1) is -pi in NumPy, +pi here
    np.testing.assert_allclose(np.nan_to_num(wrapped), 0.0, atol=1e-5)
    assert np.isnan(n[0, 4])
    assert np.isnan(o[0, 4])


def test_edge_min_magnitude(device):
    """Write NaN for gradients below min_magnitude."""
    gx = np.array([[1e-5, 0.1]], np.float32)
    gy = np.zeros_like(gx)
    o, n = gradient_angles(wp.array(gx, device=device), wp.array(gy, device=device), min_magnitude=1e-3)
    assert np.isnan(o.numpy()[0, 0]) and o.numpy()[0, 1] == 0.0 and np.isnan(n.numpy()[0, 0])


def test_depth_from_points(device):
    """Take z of every point, NaN kept."""
    p = np.random.default_rng(8).uniform(0, 2, (6, 7, 3)).astype(np.float32)
    p[2, 3] = np.nan
    got = depth_from_points(wp.array(p, dtype=wp.vec3, device=device), out=_poison((6, 7), device)).numpy()
    np.testing.assert_array_equal(got, p[..., 2])


@wp.kernel
def _angle_bins_kernel(g: wp.array[wp.vec2], orientation_edges: wp.array[wp.vec3], normal_edges: wp.array[wp.vec3],
                       bins_out: wp.array[wp.vec2i]):
    k = wp.tid()
    bins_out[k] = gradient_angle_bins(g[k], 0.01, orientation_edges, normal_edges)


@pytest.mark.parametrize("orientation_bins, normal_bins", [(18, 36), (7, 5), (2, 3)])
def test_angle_bins_match_atan2(device, orientation_bins, normal_bins):
    """The comparison-only bins equal floor((angle - lo) / width) of atan(gy / gx) in [-pi/2, pi/2] and
    atan2(-gy, -gx) in (-pi, pi], for gradients in every direction, on the axes, and too weak."""
    rng = np.random.default_rng(24)
    g = rng.normal(0.0, 1.0, (4000, 2))
    axes = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [2, 2], [-2, 2], [2, -2], [-2, -2]], float)
    g = np.concatenate([g, axes, [[0.001, 0.0], [np.nan, 1.0]]]).astype(np.float32)
    out = wp.zeros(len(g), dtype=wp.vec2i, device=device)
    wp.launch(_angle_bins_kernel, dim=len(g),
              inputs=[wp.array(g, dtype=wp.vec2, device=device),
                      wp.array(angle_bin_edges(-np.pi / 2, orientation_bins), dtype=wp.vec3, device=device),
                      wp.array(angle_bin_edges(-np.pi, normal_bins), dtype=wp.vec3, device=device)],
              outputs=[out], device=device)
    x, y = g[:, 0].astype(np.float64), g[:, 1].astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        orientation = np.where(x == 0, np.pi / 2, np.arctan(y / x))
        normal = np.arctan2(-y, -x)
        normal = np.where((y == 0) & (x > 0), np.pi, normal)  # (-pi, pi]: the -x direction is +pi
        valid = x * x + y * y >= 0.01 ** 2
        want_o = np.minimum(((orientation + np.pi / 2) / np.pi * orientation_bins).astype(int), orientation_bins - 1)
        want_n = np.minimum(((normal + np.pi) / (2 * np.pi) * normal_bins).astype(int), normal_bins - 1)
    want = np.stack([np.where(valid, want_o, -1), np.where(valid, want_n, -1)], -1)
    np.testing.assert_array_equal(out.numpy(), want)
