"""normals_from_points and smooth_normals against NumPy references, kornia and analytic planes."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import KernelError, normals_from_points, sampled_shape, smooth_normals

K = (80.0, 80.0, 39.5, 29.5)


def _plane_points(shape, normal, offset, k=K):
    """Exact points of the plane n . p + d = 0 seen through a pinhole, float32."""
    fx, fy, cx, cy = k
    v, u = np.indices(shape)
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones(shape)], axis=-1)
    t = -offset / (rays @ normal)
    return (rays * t[..., None]).astype(np.float32)


def _ref_difference(p, axis, s):
    valid = ~np.isnan(p[..., 2])
    h, w = valid.shape

    def shifted(arr, k, fill):
        out = np.full_like(arr, fill)
        src = [slice(None)] * 2
        dst = [slice(None)] * 2
        n = arr.shape[axis]
        if k > 0:
            src[axis], dst[axis] = slice(k, n), slice(0, n - k)
        else:
            src[axis], dst[axis] = slice(0, n + k), slice(-k, n)
        out[tuple(dst)] = arr[tuple(src)]
        return out

    fwd, back = shifted(p, s, np.nan), shifted(p, -s, np.nan)
    fv, bv = shifted(valid, s, False), shifted(valid, -s, False)
    d = np.full_like(p, np.nan)
    both = fv & bv
    d[both] = (fwd[both] - back[both]) * 0.5
    only_f = fv & ~bv
    d[only_f] = fwd[only_f] - p[only_f]
    only_b = bv & ~fv
    d[only_b] = p[only_b] - back[only_b]
    return d


def _ref_normals_from_points(p, stride):
    du = _ref_difference(p.astype(np.float64), 1, stride)
    dv = _ref_difference(p.astype(np.float64), 0, stride)
    n = np.cross(du, dv)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / length
    n[(length[..., 0] < 1e-12) | np.isnan(p[..., 2])] = np.nan
    flip = np.sum(n * p, axis=-1) > 0
    n[flip] *= -1
    return n


def _poisoned(shape, device):
    return wp.full(shape, wp.vec3(5.0, 5.0, 5.0), dtype=wp.vec3, device=device)


@pytest.mark.parametrize("stride", [1, 3])
def test_matches_numpy(device, stride):
    """Match the NumPy reference on a noisy surface with NaN holes, border and hole edges included."""
    rng = np.random.default_rng(2)
    p = _plane_points((60, 80), np.array([0.0, -0.8, -0.6]), 0.8)
    p[..., 2] += rng.normal(0, 0.003, p.shape[:2]).astype(np.float32)
    p[rng.random(p.shape[:2]) < 0.1] = np.nan
    p[20:30, 40:50] = np.nan
    out = normals_from_points(wp.array(p, dtype=wp.vec3, device=device), stride=stride,
                              out=_poisoned(p.shape[:2], device)).numpy()
    want = _ref_normals_from_points(p, stride)
    np.testing.assert_array_equal(np.isnan(out[..., 0]), np.isnan(want[..., 0]))
    np.testing.assert_allclose(out, want, atol=2e-4, equal_nan=True)


@pytest.mark.parametrize("stride", [80, 2**31 + 5, 2**40, 10**300])
def test_a_stride_past_the_image_has_no_neighbours(device, stride):
    """A stride as long as the image or longer, however long (the perception's round(fx / 85) of a focal
    length of 1e30 px overflowed the kernel's int and read outside the image), leaves no neighbour: NaN
    everywhere, as the NumPy reference gives for a stride as long as the image's height."""
    p = _plane_points((60, 80), np.array([0.0, -0.8, -0.6]), 0.8)
    out = normals_from_points(wp.array(p, dtype=wp.vec3, device=device), stride=stride,
                              out=_poisoned(p.shape[:2], device)).numpy()
    want = _ref_normals_from_points(p, 60)
    assert np.isnan(want).all()
    np.testing.assert_array_equal(np.isnan(out), np.isnan(want))


@pytest.mark.parametrize("sample_stride", [2, 3])
def test_sampled_grid_matches_full(device, sample_stride):
    """Give on the sample grid exactly the normals of the sampled pixels (odd sizes included)."""
    rng = np.random.default_rng(3)
    p = _plane_points((61, 83), np.array([0.1, -0.8, -0.6]), 0.8)
    p[..., 2] += rng.normal(0, 0.003, p.shape[:2]).astype(np.float32)
    p[rng.random(p.shape[:2]) < 0.1] = np.nan
    points = wp.array(p, dtype=wp.vec3, device=device)
    out = normals_from_points(points, stride=3, sample_stride=sample_stride,
                              out=_poisoned(sampled_shape(p.shape[:2], sample_stride), device)).numpy()
    want = _ref_normals_from_points(p, 3)[::sample_stride, ::sample_stride]
    assert out.shape == want.shape
    np.testing.assert_allclose(out, want, atol=2e-4, equal_nan=True)


@pytest.mark.parametrize("normal", [[0.0, -0.8, -0.6], [0.3, -0.5, -0.8], [0.0, 0.0, -1.0]])
def test_edge_plane_is_exact(device, normal):
    """Give every pixel of an analytic plane the plane's normal, facing the camera, to 1e-4."""
    n = np.array(normal) / np.linalg.norm(normal)
    p = _plane_points((60, 80), n, 0.9)
    out = normals_from_points(wp.array(p, dtype=wp.vec3, device=device)).numpy()
    np.testing.assert_allclose(out.reshape(-1, 3), np.broadcast_to(n, (60 * 80, 3)), atol=1e-4)


def test_matches_kornia_depth_to_normals(device):
    """Agree with kornia.geometry.depth.depth_to_normals on an analytic plane (up to orientation)."""
    torch = pytest.importorskip("torch")
    kornia = pytest.importorskip("kornia")
    n = np.array([0.2, -0.8, -0.5])
    n /= np.linalg.norm(n)
    p = _plane_points((60, 80), n, 0.9)
    cam = torch.tensor([[[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1.0]]], dtype=torch.float64)
    depth = torch.from_numpy(p[..., 2].astype(np.float64))[None, None]
    ref = kornia.geometry.depth.depth_to_normals(depth, cam)[0].permute(1, 2, 0).numpy()
    ref *= -np.sign(np.sum(ref * p, axis=-1, keepdims=True))
    out = normals_from_points(wp.array(p, dtype=wp.vec3, device=device)).numpy()
    np.testing.assert_allclose(out[1:-1, 1:-1], ref[1:-1, 1:-1], atol=1e-4)


def _ref_smooth_normals(p, n, radius, sp, sa):
    h, w = n.shape[:2]
    acc = np.zeros_like(n, dtype=np.float64)
    for di in range(-radius, radius + 1):
        for dj in range(-radius, radius + 1):
            nq = np.full_like(n, np.nan, dtype=np.float64)
            pq = np.full_like(p, np.nan, dtype=np.float64)
            ys, xs = slice(max(di, 0), h + min(di, 0)), slice(max(dj, 0), w + min(dj, 0))
            yd, xd = slice(max(-di, 0), h + min(-di, 0)), slice(max(-dj, 0), w + min(-dj, 0))
            nq[yd, xd], pq[yd, xd] = n[ys, xs], p[ys, xs]
            angle = np.arccos(np.clip(np.sum(nq * n, axis=-1), -1, 1))
            dist2 = np.sum((pq - p) ** 2, axis=-1)
            weight = np.exp(-dist2 / (2 * sp**2) - angle**2 / (2 * sa**2))
            weight[np.isnan(nq[..., 0])] = 0.0
            acc += np.nan_to_num(nq) * np.nan_to_num(weight)[..., None]
    with np.errstate(invalid="ignore"):  # pixels without any valid neighbour are NaN either way
        out = acc / np.linalg.norm(acc, axis=-1, keepdims=True)
    out[np.isnan(n[..., 0])] = np.nan
    return out


def test_smooth_matches_numpy(device):
    """Match the NumPy bilateral reference on noisy normals with holes."""
    rng = np.random.default_rng(3)
    p = _plane_points((30, 40), np.array([0.0, -0.8, -0.6]), 0.8)
    n = np.tile(np.array([0.0, -0.8, -0.6], np.float32), (30, 40, 1)) + rng.normal(0, 0.1, (30, 40, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[rng.random((30, 40)) < 0.1] = np.nan
    got = smooth_normals(wp.array(p, dtype=wp.vec3, device=device), wp.array(n, dtype=wp.vec3, device=device),
                         radius=2, sigma_position=0.03, sigma_angle=0.4, out=_poisoned((30, 40), device)).numpy()
    want = _ref_smooth_normals(p, n, 2, 0.03, 0.4)
    np.testing.assert_allclose(got, want, atol=1e-4, equal_nan=True)


def test_smooth_keeps_edges(device):
    """Reduce noise on a plane while a perpendicular step edge stays sharp."""
    rng = np.random.default_rng(4)
    n = np.zeros((30, 40, 3), np.float32)
    n[:, :20] = (0.0, -1.0, 0.0)
    n[:, 20:] = (0.0, 0.0, -1.0)
    noisy = n + rng.normal(0, 0.08, n.shape).astype(np.float32)
    noisy /= np.linalg.norm(noisy, axis=-1, keepdims=True)
    v, u = np.indices((30, 40))
    p = np.stack([u * 0.005, v * 0.005, np.full((30, 40), 1.0)], -1).astype(np.float32)
    out = smooth_normals(wp.array(p, dtype=wp.vec3, device=device), wp.array(noisy, dtype=wp.vec3, device=device),
                         radius=2, sigma_position=0.05, sigma_angle=0.3).numpy()

    def error(a):
        return np.degrees(np.arccos(np.clip(np.sum(a * n, -1), -1, 1)))

    assert error(out).mean() < 0.5 * error(noisy).mean()
    assert error(out)[:, 19:21].max() < 20.0  # the edge columns keep their own side's normal


def test_exception():
    """Reject a zero stride, bad sigmas and aliasing output."""
    p = wp.zeros((4, 4), dtype=wp.vec3, device="cpu")
    with pytest.raises(KernelError, match="stride"):
        normals_from_points(p, stride=0)
    with pytest.raises(KernelError, match="sigmas"):
        smooth_normals(p, p, sigma_angle=0.0)
    with pytest.raises(KernelError, match="alias"):
        smooth_normals(p, p, out=p)
