"""render_floor_boxes against a NumPy ray caster."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import ShapeError, render_floor_boxes
from exocross.pipeline.geometry import world_from_camera

K = (120.0, 118.0, 79.5, 59.0)
SHAPE = (120, 160)


def _ref_render_depth(box_min, box_max, k, rot, position, shape, dropout, depth_scale, max_range):
    """Optical-axis depth [units] of floor z=0 and boxes, brute force per pixel in float64."""
    fx, fy, cx, cy = k
    v, u = np.indices(shape, dtype=np.float64)
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones(shape)], axis=-1) @ rot.T
    t_best = np.full(shape, np.inf)
    on_floor = np.zeros(shape, bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(rays[..., 2] < 0, -position[2] / rays[..., 2], np.inf)
        t_best, on_floor = t_floor, np.isfinite(t_floor)
        for lo, hi in zip(box_min, box_max):
            t0 = (lo - position) / rays
            t1 = (hi - position) / rays
            t_near = np.minimum(t0, t1).max(axis=-1)
            t_far = np.maximum(t0, t1).min(axis=-1)
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < t_best)
            t_best = np.where(hit, t_near, t_best)
            on_floor &= ~hit
    points = position + rays * t_best[..., None]
    in_dropout = on_floor & (np.hypot(points[..., 0] - dropout[0], points[..., 1] - dropout[1]) < dropout[2])
    depth = np.where((t_best < max_range) & ~in_dropout, np.round(t_best / depth_scale), 0)
    return depth.astype(np.uint16)


def _render(device, box_min, box_max, rot, position, *, noise=0.0, dropout=(0.0, 0.0, 0.0), seed=1):
    colors = np.full((len(box_min), 3), 128.0, np.float32)
    return render_floor_boxes(
        wp.array(np.asarray(box_min, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device),
        wp.array(np.asarray(box_max, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device),
        wp.array(colors, dtype=wp.vec3, device=device),
        wp.vec4(*K), wp.mat33(*rot.astype(np.float32).ravel()), wp.vec3(*np.asarray(position, np.float32)),
        shape=SHAPE, floor_color=wp.vec3(150.0, 140.0, 130.0), dropout=wp.vec3(*dropout),
        noise_coeff=noise, depth_scale=0.001, max_range=4.0, seed=seed,
    )


@pytest.mark.parametrize("pitch_deg, roll_deg", [(55.0, 0.0), (35.0, 4.0), (75.0, -5.0)])
def test_matches_numpy(device, pitch_deg, roll_deg):
    """Match a float64 NumPy ray caster of floor, two boxes and a dropout disc to one depth unit."""
    rot = world_from_camera(np.radians(pitch_deg), np.radians(roll_deg))
    position = np.array([0.0, 0.0, 0.85])
    box_min = np.array([[0.5, -0.2, 0.0], [0.9, 0.05, 0.0]])
    box_max = np.array([[0.7, 0.2, 0.1], [1.1, 0.3, 0.2]])
    dropout = (0.35, -0.15, 0.05)
    depth, color = _render(device, box_min, box_max, rot, position, dropout=dropout)
    want = _ref_render_depth(box_min, box_max, K, rot, position, SHAPE, dropout, 0.001, 4.0)
    got = depth.numpy().astype(np.int32)
    # float32 vs float64 rounding flips at most a few box-edge pixels between surfaces
    close = np.abs(got - want.astype(np.int32)) <= 1
    assert close.mean() > 0.995
    assert color.numpy().shape == (*SHAPE, 3)


def test_edge_noise_grows_with_range(device):
    """Scatter depth by about noise_coeff * z^2, unbiased, and repeat exactly for one seed."""
    rot = world_from_camera(np.radians(55.0))
    position = np.array([0.0, 0.0, 0.85])
    none = np.zeros((0, 3))
    clean = _render(device, none, none, rot, position)[0].numpy().astype(np.float64) * 0.001
    noisy_a = _render(device, none, none, rot, position, noise=0.01, seed=3)[0].numpy().astype(np.float64) * 0.001
    noisy_b = _render(device, none, none, rot, position, noise=0.01, seed=3)[0].numpy()
    np.testing.assert_array_equal(noisy_b, (noisy_a * 1000).round().astype(np.uint16))
    valid = clean > 0
    residual = (noisy_a - clean)[valid] / (clean[valid] ** 2)
    assert abs(residual.mean()) < 0.002
    assert 0.008 < residual.std() < 0.012


def test_exception():
    """Reject box arrays of different lengths."""
    with pytest.raises(ShapeError, match="box_max"):
        render_floor_boxes(
            wp.zeros(2, dtype=wp.vec3, device="cpu"), wp.zeros(3, dtype=wp.vec3, device="cpu"),
            wp.zeros(2, dtype=wp.vec3, device="cpu"), wp.vec4(*K), wp.mat33(), wp.vec3(),
            shape=SHAPE, floor_color=wp.vec3(), dropout=wp.vec3(), noise_coeff=0.0, depth_scale=0.001,
            max_range=4.0, seed=0,
        )
