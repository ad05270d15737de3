"""raised_ground against a NumPy reference and a low box in a noisy rendered floor."""

import math

import numpy as np
import pytest
import warp as wp

from exocross.kernels import KernelError, points_from_depth, raised_ground, render_floor_boxes
from exocross.pipeline.geometry import world_from_camera

K = (200.0, 200.0, 159.5, 119.5)
SHAPE = (240, 320)
HEIGHT = 0.85


def _reference(labels, points, g, normal, offset, radius, min_height, per_sq_range, min_fraction):
    """Straight windowed means over the ground pixels, one pixel at a time."""
    h, w = labels.shape
    height = points @ normal + offset
    out = labels.copy()
    for i in range(h):
        for j in range(w):
            if labels[i, j] != g:
                continue
            window = (slice(max(i - radius, 0), i + radius + 1), slice(max(j - radius, 0), j + radius + 1))
            on_ground = labels[window] == g
            count = on_ground.sum()
            bound = min_height + per_sq_range * points[i, j, 2] ** 2
            if count >= min_fraction * (2 * radius + 1) ** 2 and height[window][on_ground].mean() > bound:
                out[i, j] = -1
    return out


def test_matches_numpy_reference(device):
    rng = np.random.default_rng(4)
    h, w = 23, 31
    normal = np.array([0.0, -0.8, -0.6], np.float32)
    offset = np.float32(0.85)
    points = rng.uniform(-1.0, 1.0, (h, w, 3)).astype(np.float32)
    points[..., 2] += 2.0
    # labels: ground (plane 1) with other planes and holes sprinkled in; heights a few cm around the plane
    labels = np.where(rng.random((h, w)) < 0.8, 1, rng.integers(-1, 3, (h, w))).astype(np.int32)
    along = rng.normal(0.01, 0.01, (h, w)).astype(np.float32)
    points = points - ((points @ normal + offset)[..., None] - along[..., None]) * normal
    normals = wp.array(np.stack([[0.0, 0.0, -1.0], normal, [1.0, 0.0, 0.0]]).astype(np.float32), dtype=wp.vec3,
                       device=device)
    offsets = wp.array(np.array([2.0, offset, 1.0], np.float32), dtype=wp.float32, device=device)
    out = raised_ground(wp.array(labels, dtype=wp.int32, device=device), wp.array(points, dtype=wp.vec3, device=device),
                        wp.array([1], dtype=wp.int32, device=device), normals, offsets, radius=2, min_height=0.008,
                        height_per_sq_range=0.001, min_fraction=0.5).numpy()
    expected = _reference(labels, points, 1, normal, offset, 2, 0.008, 0.001, 0.5)
    assert (expected != labels).sum() > 20 and (expected == labels).sum() > 20  # both outcomes occur
    # float sums in another order may flip a mean within rounding of its bound
    assert (out != expected).sum() <= 2


def _floor_with_box(device, box_height, noise_coeff, seed):
    """A noisy floor from a hip camera with a 20 x 30 cm box 1.0-1.2 m ahead: points, and which pixels see
    the box top, from the noise-free depth."""
    rot = world_from_camera(math.radians(50.0), 0.0)
    box = ([0.0, 1.0, 0.0], [0.3, 1.2, box_height]) if box_height > 0 else ([0.0, 9.0, 0.0], [0.01, 9.01, 0.01])
    lo = wp.array(np.array([box[0]], np.float32), dtype=wp.vec3, device=device)
    hi = wp.array(np.array([box[1]], np.float32), dtype=wp.vec3, device=device)
    color = wp.array(np.full((1, 3), 150.0, np.float32), dtype=wp.vec3, device=device)

    def points(noise, seed):
        depth, _ = render_floor_boxes(lo, hi, color, wp.vec4(*K), wp.mat33(*rot.astype(np.float32).ravel()),
                                      wp.vec3(-0.15, 0.0, HEIGHT), shape=SHAPE,
                                      floor_color=wp.vec3(150.0, 150.0, 150.0), dropout=wp.vec3(0.0, 0.0, 0.0),
                                      noise_coeff=noise, depth_scale=0.0005, max_range=4.0, seed=seed)
        no_distortion = wp.zeros(5, dtype=wp.float32, device=device)
        return points_from_depth(depth, 0.0005, wp.vec4(*K), no_distortion, max_range=4.0)

    clean = points(0.0, 0).numpy()
    world = clean @ rot.T + np.array([-0.15, 0.0, HEIGHT])
    on_top = np.abs(world[..., 2] - box_height) < 1e-3 if box_height > 0 else np.zeros(SHAPE, bool)
    return points(noise_coeff, seed), on_top, rot


@pytest.mark.parametrize("box_height", [0.0, 0.02, 0.03])
def test_a_low_box_inside_the_inlier_band_leaves_the_ground(device, box_height):
    """Every pixel labelled ground (as if the inlier band were wider than the box): the box top's pixels
    leave the ground but for a rim of the window's radius, the noisy floor stays."""
    points, on_top, rot = _floor_with_box(device, box_height, noise_coeff=0.004, seed=3)
    up_camera = rot.T @ np.array([0.0, 0.0, 1.0])
    normals = wp.array(up_camera.astype(np.float32).reshape(1, 3), dtype=wp.vec3, device=device)
    offsets = wp.array([HEIGHT], dtype=wp.float32, device=device)
    valid = ~np.isnan(points.numpy()[..., 2])
    labels = wp.array(np.where(valid, 0, -1).astype(np.int32), dtype=wp.int32, device=device)
    out = raised_ground(labels, points, wp.array([0], dtype=wp.int32, device=device), normals, offsets, radius=2,
                        min_height=0.008, height_per_sq_range=0.002).numpy()
    raised = valid & (out == -1)
    floor = valid & ~on_top
    # the floor beyond a window's reach of the box
    far_from_box = floor.copy()
    if on_top.any():
        rows, cols = np.nonzero(on_top)
        far_from_box[rows.min() - 3:rows.max() + 4, cols.min() - 3:cols.max() + 4] = False
    assert raised[far_from_box].mean() < 1e-3
    if on_top.any():
        inner = on_top.copy()
        inner[rows.min():rows.min() + 3] = inner[rows.max() - 2:] = False
        inner[:, cols.min():cols.min() + 3] = inner[:, cols.max() - 2:] = False
        assert raised[inner].mean() > 0.98


def test_without_ground_nothing_changes(device):
    labels = wp.array(np.zeros((5, 6), np.int32), dtype=wp.int32, device=device)
    points = wp.array(np.full((5, 6, 3), 1.0, np.float32), dtype=wp.vec3, device=device)
    normals = wp.array(np.array([[0.0, -1.0, 0.0]], np.float32), dtype=wp.vec3, device=device)
    offsets = wp.array([5.0], dtype=wp.float32, device=device)  # every point 6 m above the plane
    out = raised_ground(labels, points, wp.array([-1], dtype=wp.int32, device=device), normals, offsets, radius=1,
                        min_height=0.01)
    assert (out.numpy() == 0).all()
    with pytest.raises(KernelError, match="radius"):
        raised_ground(labels, points, wp.array([0], dtype=wp.int32, device=device), normals, offsets, radius=0,
                      min_height=0.01)
