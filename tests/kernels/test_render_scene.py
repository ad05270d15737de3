"""render_scene against a float64 NumPy ray caster (slab test for boxes, quadratics for capsules)."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import SceneGeomType, ShapeError, render_scene
from exocross.pipeline.geometry import world_from_camera

K = (120.0, 118.0, 79.5, 59.0)
SHAPE = (120, 160)
BOX, CAPSULE = int(SceneGeomType.BOX), int(SceneGeomType.CAPSULE)


def _rotation_zyx(yaw, pitch, roll):
    """World <- geom rotation from intrinsic z-y-x angles [rad], shape (3, 3)."""
    cz, sz, cy, sy, cx, sx = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]])
    ry = np.array([[cy, 0, sy], [0, 1.0, 0], [-sy, 0, cy]])
    rx = np.array([[1.0, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return rz @ ry @ rx


def _ref_ray_box(origin, rays, half):
    """Entry t of rays (N, 3) from ``origin`` into a centred box, inf where missed (float64)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (-half - origin) / rays
        t1 = (half - origin) / rays
    t_near = np.nanmax(np.minimum(t0, t1), axis=-1)
    t_far = np.nanmin(np.maximum(t0, t1), axis=-1)
    return np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)


def _ref_ray_sphere(origin, rays, centre, radius):
    oc = origin - centre
    a = np.einsum("ij,ij->i", rays, rays)
    b = rays @ oc
    disc = b * b - a * (oc @ oc - radius**2)
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def _ref_ray_capsule(origin, rays, radius, half_length):
    """Entry t of rays (N, 3) into a capsule along local z, inf where missed (float64)."""
    a = rays[:, 0] ** 2 + rays[:, 1] ** 2
    b = origin[0] * rays[:, 0] + origin[1] * rays[:, 1]
    disc = b * b - a * (origin[0] ** 2 + origin[1] ** 2 - radius**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    side = (disc >= 0) & (a > 0) & (t > 0) & (np.abs(origin[2] + t * rays[:, 2]) <= half_length)
    t_side = np.where(side, t, np.inf)
    caps = [_ref_ray_sphere(origin, rays, np.array([0.0, 0.0, s * half_length]), radius) for s in (-1, 1)]
    return np.minimum(t_side, np.minimum(*caps))


def _ref_render_scene(geoms, k, rot, position, shape, discs=(), depth_scale=0.001, min_range=0.0, max_range=4.0):
    """Noise-free depth [units] and the geom hit per pixel (-1 floor, -2 nothing), shape (H, W)."""
    fx, fy, cx, cy = k
    v, u = np.indices(shape, dtype=np.float64)
    rays = (np.stack([(u - cx) / fx, (v - cy) / fy, np.ones(shape)], axis=-1) @ rot.T).reshape(-1, 3)
    with np.errstate(divide="ignore"):
        t_best = np.where(rays[:, 2] < 0, -position[2] / rays[:, 2], np.inf)
    hit = np.where(np.isfinite(t_best), -1, -2)
    for g, (kind, centre, rotation, size) in enumerate(geoms):
        origin_local = rotation.T @ (position - centre)
        rays_local = rays @ rotation
        if kind == BOX:
            t = _ref_ray_box(origin_local, rays_local, np.asarray(size))
        else:
            t = _ref_ray_capsule(origin_local, rays_local, size[0], size[1])
        closer = t < t_best
        t_best = np.where(closer, t, t_best)
        hit = np.where(closer, g, hit)
    points = position + rays * t_best[:, None]
    valid = (t_best < max_range) & (t_best >= min_range)
    for x, y, radius, _fill in discs:
        valid &= ~((hit == -1) & (np.hypot(points[:, 0] - x, points[:, 1] - y) < radius))
    depth = np.where(valid, np.round(np.where(valid, t_best, 0.0) / depth_scale), 0)
    return depth.astype(np.uint16).reshape(shape), hit.reshape(shape)


# A course box, a box turned about z, a tilted box and two capsules (a thigh, a shank-like one).
GEOMS = [
    (BOX, np.array([0.6, 0.0, 0.05]), np.eye(3), (0.1, 0.2, 0.05)),
    (BOX, np.array([1.0, 0.25, 0.08]), _rotation_zyx(0.5, 0.0, 0.0), (0.08, 0.12, 0.08)),
    (BOX, np.array([0.9, -0.3, 0.1]), _rotation_zyx(0.3, 0.4, -0.2), (0.06, 0.05, 0.1)),
    (CAPSULE, np.array([0.35, 0.1, 0.35]), _rotation_zyx(0.0, 0.6, 0.0), (0.05, 0.18, 0.0)),
    (CAPSULE, np.array([0.45, -0.12, 0.15]), _rotation_zyx(0.2, -0.3, 0.4), (0.04, 0.1, 0.0)),
]


def _arrays(geoms, device):
    kinds = np.array([g[0] for g in geoms], np.int32)
    return (
        wp.array(kinds, dtype=wp.int32, device=device),
        wp.array(np.array([g[1] for g in geoms], np.float32).reshape(-1, 3), dtype=wp.vec3, device=device),
        wp.array(np.array([g[2] for g in geoms], np.float32).reshape(-1, 3, 3), dtype=wp.mat33, device=device),
        wp.array(np.array([g[3] for g in geoms], np.float32).reshape(-1, 3), dtype=wp.vec3, device=device),
        wp.array(np.tile(np.array([[60.0, 90.0, 200.0]], np.float32), (len(geoms), 1)), dtype=wp.vec3, device=device),
    )


def _render(device, geoms, rot, position, *, discs=(), noise=0.0, seed=1, min_range=0.0, max_range=4.0):
    disc_array = wp.array(np.array(discs, np.float32).reshape(-1, 4), dtype=wp.vec4, device=device)
    return render_scene(
        *_arrays(geoms, device), wp.vec4(*K), wp.mat33(*rot.astype(np.float32).ravel()),
        wp.vec3(*np.asarray(position, np.float32)), shape=SHAPE, floor_color=wp.vec3(150.0, 140.0, 130.0),
        dropout_discs=disc_array, noise_coeff=noise, depth_scale=0.001, min_range=min_range, max_range=max_range,
        seed=seed,
    )


def test_smoke(device):
    """Render an empty scene: the floor only, with no dropout discs given."""
    empty = _arrays([], device)
    depth, color = render_scene(*empty, wp.vec4(*K), wp.mat33(*world_from_camera(np.radians(50.0)).ravel()),
                                wp.vec3(0.0, 0.0, 0.8), shape=SHAPE, floor_color=wp.vec3(100.0, 100.0, 100.0),
                                noise_coeff=0.0, depth_scale=0.001, max_range=4.0, seed=0)
    assert depth.shape == SHAPE and color.shape == (*SHAPE, 3) and depth.device == wp.get_device(device)
    assert (depth.numpy() > 0).mean() > 0.5


@pytest.mark.parametrize("pitch_deg, roll_deg, x", [(55.0, 0.0, 0.0), (35.0, 4.0, -0.1), (75.0, -5.0, 0.1)])
def test_matches_numpy(device, pitch_deg, roll_deg, x):
    """Match a float64 NumPy ray caster of floor, boxes, capsules and a dropout disc to one depth unit."""
    rot = world_from_camera(np.radians(pitch_deg), np.radians(roll_deg))
    position = np.array([x, 0.0, 0.85])
    discs = [(0.3, -0.35, 0.06, 0.0)]
    depth, _ = _render(device, GEOMS, rot, position, discs=discs)
    want, hit = _ref_render_scene(GEOMS, K, rot, position, SHAPE, discs)
    got = depth.numpy().astype(np.int32)
    # float32 vs float64 rounding flips at most a few silhouette pixels between surfaces
    close = np.abs(got - want.astype(np.int32)) <= 1
    assert close.mean() > 0.995
    assert np.isin(np.arange(len(GEOMS)), hit).sum() >= 4  # the poses see most of the geoms


def test_edge_capsule_end_on(device):
    """See a vertical capsule from straight above at its cap's top: depth = distance to the cap."""
    down = world_from_camera(np.radians(90.0))
    geoms = [(CAPSULE, np.array([0.0, 0.0, 0.3]), np.eye(3), (0.05, 0.1, 0.0))]
    depth, _ = _render(device, geoms, down, np.array([0.0, 0.0, 1.0]))
    cy, cx = int(K[3]), int(K[2])
    # the ray through the image centre meets the cap's top at z = 0.3 + 0.1 + 0.05
    assert abs(int(depth.numpy()[cy, cx]) - round((1.0 - 0.45) / 0.001)) <= 1


def test_edge_color(device):
    """Shade each geom's albedo by its normal, like render_floor_boxes, with about 2 levels of noise."""
    rot = world_from_camera(np.radians(55.0))
    position = np.array([0.0, 0.0, 0.85])
    _, color = _render(device, GEOMS[:1], rot, position)
    depth, hit = _ref_render_scene(GEOMS[:1], K, rot, position, SHAPE)
    v, u = np.indices(SHAPE)
    rays = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones(SHAPE)], axis=-1) @ rot.T
    height = position[2] + rays[..., 2] * depth * 0.001
    on_top = (hit == 0) & (height > 0.099)  # the box's top faces up: shade 0.6 + 0.4 n.l
    assert on_top.sum() > 100
    top = color.numpy()[on_top].astype(np.float64)
    shade = 0.6 + 0.4 * (1.0 / np.linalg.norm([0.3, 0.2, 1.0]))
    np.testing.assert_allclose(top.mean(axis=0), np.array([60.0, 90.0, 200.0]) * shade, atol=1.0)


def test_edge_noise_grows_with_range(device):
    """Scatter depth by about noise_coeff * z^2, unbiased, and repeat exactly for one seed."""
    rot = world_from_camera(np.radians(55.0))
    position = np.array([0.0, 0.0, 0.85])
    clean = _render(device, GEOMS, rot, position)[0].numpy().astype(np.float64) * 0.001
    noisy_a = _render(device, GEOMS, rot, position, noise=0.01, seed=3)[0].numpy()
    noisy_b = _render(device, GEOMS, rot, position, noise=0.01, seed=3)[0].numpy()
    np.testing.assert_array_equal(noisy_a, noisy_b)
    valid = (clean > 0) & (noisy_a > 0)
    residual = (noisy_a * 0.001 - clean)[valid] / (clean[valid] ** 2)
    assert abs(residual.mean()) < 0.002
    assert 0.008 < residual.std() < 0.012


def test_edge_speckle_and_range(device):
    """Return the fill fraction of a speckle disc's pixels, and nothing outside [min_range, max_range)."""
    rot = world_from_camera(np.radians(55.0))
    position = np.array([0.0, 0.0, 0.85])
    disc = (0.6, 0.0, 0.15, 0.5)
    depth = _render(device, [], rot, position, discs=[disc], min_range=0.9, max_range=1.4)[0].numpy()
    reference, _ = _ref_render_scene([], K, rot, position, SHAPE, [disc], min_range=0.9, max_range=1.4)
    in_disc = (reference == 0) & (_ref_render_scene([], K, rot, position, SHAPE, min_range=0.9, max_range=1.4)[0] > 0)
    assert 0.4 < (depth[in_disc] > 0).mean() < 0.6
    outside = ~in_disc
    np.testing.assert_array_equal(depth[outside] > 0, reference[outside] > 0)
    assert depth[depth > 0].min() >= 900 and depth.max() < 1400


def test_exception():
    """Reject geom arrays of different lengths."""
    arrays = list(_arrays(GEOMS, "cpu"))
    arrays[3] = wp.zeros(2, dtype=wp.vec3, device="cpu")
    with pytest.raises(ShapeError, match="geom_size"):
        render_scene(*arrays, wp.vec4(*K), wp.mat33(), wp.vec3(), shape=SHAPE, floor_color=wp.vec3(),
                     noise_coeff=0.0, depth_scale=0.001, max_range=4.0, seed=0)
