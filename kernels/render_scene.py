"""Ray casting of a floor plus oriented boxes and capsules into a depth + colour image.

The simulator's camera: the floor is the plane z = 0 of a world frame with z up; every other surface
(obstacles, the user's own legs and feet) is a geom with a world pose, the way MuJoCo lists them.
The sensor model is the one of ``render_floor_boxes``: depth along the optical axis rounded to the
depth unit, Gaussian noise growing with the square of the range (a D4xx stereo camera), floor discs
that return no depth or speckle, and a minimum and maximum range.
"""

import math
from enum import IntEnum

import warp as wp

from ._checks import check_array, output_array

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

_MISS = 1.0e30
# towards the light, unit; normalised in Python: a Warp builtin called at import would start Warp
# (its banner and CUDA probe) before the CLI has set how quiet it should be
_LIGHT = wp.constant(wp.vec3(*(c / math.sqrt(0.3**2 + 0.2**2 + 1.0) for c in (0.3, 0.2, 1.0))))
_COLOR_NOISE_SPAN = wp.constant(2.0 * 12.0**0.5)  # a uniform draw over this span has sigma 2 levels


class SceneGeomType(IntEnum):
    """Shape of a scene geom; the kernel reads it as an int."""

    NONE = 0
    """Skipped (a slot kept free)."""
    BOX = 1
    """Box; size = half extents along the geom's local x, y, z [m]."""
    CAPSULE = 2
    """Capsule along the geom's local z; size = (radius, half length of the cylinder, unused) [m]."""


_NONE = wp.constant(int(SceneGeomType.NONE))
_BOX = wp.constant(int(SceneGeomType.BOX))
_CAPSULE = wp.constant(int(SceneGeomType.CAPSULE))


@wp.func
def _ray_box_local(origin: wp.vec3, direction: wp.vec3, half: wp.vec3) -> float:
    """Slab test in the box's frame: the entry t along the ray, _MISS if none ahead of the origin."""
    t_near = float(-_MISS)
    t_far = float(_MISS)
    for a in range(3):
        d = direction[a]
        if wp.abs(d) < 1.0e-12:
            if wp.abs(origin[a]) > half[a]:
                return _MISS
        else:
            inv = 1.0 / d
            t0 = (-half[a] - origin[a]) * inv
            t1 = (half[a] - origin[a]) * inv
            t_near = wp.max(t_near, wp.min(t0, t1))
            t_far = wp.min(t_far, wp.max(t0, t1))
    if t_near > t_far or t_near <= 0.0:
        return _MISS
    return t_near


@wp.func
def _ray_sphere(origin: wp.vec3, direction: wp.vec3, centre: wp.vec3, radius: float) -> float:
    """First t > 0 where the ray enters a sphere, _MISS if none."""
    oc = origin - centre
    a = wp.dot(direction, direction)
    b = wp.dot(oc, direction)
    c = wp.dot(oc, oc) - radius * radius
    disc = b * b - a * c
    if disc < 0.0:
        return _MISS
    t = (-b - wp.sqrt(disc)) / a
    if t <= 0.0:
        return _MISS
    return t


@wp.func
def _ray_capsule_local(origin: wp.vec3, direction: wp.vec3, radius: float, half_length: float) -> float:
    """First t > 0 on a capsule along local z. The capsule is the union of a finite cylinder and two
    spheres, so its entry is the earliest entry of the three; the cylinder's flat ends lie inside the
    spheres and need no test of their own."""
    t_best = float(_MISS)
    a = direction[0] * direction[0] + direction[1] * direction[1]
    if a > 1.0e-18:
        b = origin[0] * direction[0] + origin[1] * direction[1]
        c = origin[0] * origin[0] + origin[1] * origin[1] - radius * radius
        disc = b * b - a * c
        if disc >= 0.0:
            t = (-b - wp.sqrt(disc)) / a
            if t > 0.0 and wp.abs(origin[2] + t * direction[2]) <= half_length:
                t_best = t
    t_best = wp.min(t_best, _ray_sphere(origin, direction, wp.vec3(0.0, 0.0, half_length), radius))
    t_best = wp.min(t_best, _ray_sphere(origin, direction, wp.vec3(0.0, 0.0, -half_length), radius))
    return t_best


@wp.func
def _local_normal(kind: int, point: wp.vec3, size: wp.vec3) -> wp.vec3:
    """Outward surface normal at a point on the geom, in the geom's frame."""
    if kind == _CAPSULE:
        axis_point = wp.vec3(0.0, 0.0, wp.clamp(point[2], -size[1], size[1]))
        return wp.normalize(point - axis_point)
    # a box: the face whose plane the point is closest to, relative to the half extent
    axis = int(0)
    best = float(-_MISS)
    for a in range(3):
        closeness = wp.abs(point[a]) - size[a]
        if closeness > best:
            best = closeness
            axis = a
    normal = wp.vec3(0.0, 0.0, 0.0)
    normal[axis] = wp.sign(point[axis])
    return normal


@wp.func
def _bounding_radius(kind: int, size: wp.vec3) -> float:
    """Radius of the sphere about the geom's centre that holds all of it."""
    if kind == _CAPSULE:
        return size[0] + size[1]
    return wp.length(size)


@wp.kernel
def _render_scene_kernel(
    geom_type: wp.array[wp.int32],
    geom_position: wp.array[wp.vec3],
    geom_rotation: wp.array[wp.mat33],
    geom_size: wp.array[wp.vec3],
    geom_color: wp.array[wp.vec3],
    dropout_discs: wp.array[wp.vec4],
    k: wp.vec4,
    world_from_cam: wp.mat33,
    cam_position: wp.vec3,
    floor_color: wp.vec3,
    dropout_noise: float,
    noise_coeff: float,
    depth_scale: float,
    min_range: float,
    max_range: float,
    seed: int,
    depth_out: wp.array2d[wp.uint16],
    color_out: wp.array3d[wp.uint8],
):
    i, j = wp.tid()  # row v, column u
    ray_cam = wp.vec3((float(j) - k[2]) / k[0], (float(i) - k[3]) / k[1], 1.0)
    ray = world_from_cam * ray_cam  # unnormalised: t along it is the optical-axis depth z
    ray_length_sq = wp.dot(ray, ray)

    t_hit = float(_MISS)
    hit_geom = int(-1)
    if ray[2] < 0.0:
        t_hit = -cam_position[2] / ray[2]
    for g in range(geom_type.shape[0]):
        kind = geom_type[g]
        if kind == _NONE:
            continue
        size = geom_size[g]
        # bounding sphere first: most rays miss most geoms, and this costs a few multiplies
        offset = geom_position[g] - cam_position
        t_centre = wp.dot(offset, ray) / ray_length_sq
        radius = _bounding_radius(kind, size)
        miss_sq = wp.dot(offset, offset) - t_centre * t_centre * ray_length_sq
        if miss_sq > radius * radius or (t_centre - radius / wp.sqrt(ray_length_sq)) >= t_hit:
            continue
        rotation = geom_rotation[g]
        origin_local = wp.transpose(rotation) * (-offset)
        ray_local = wp.transpose(rotation) * ray
        t = float(_MISS)
        if kind == _BOX:
            t = _ray_box_local(origin_local, ray_local, size)
        else:
            t = _ray_capsule_local(origin_local, ray_local, size[0], size[1])
        if t < t_hit:
            t_hit = t
            hit_geom = g

    normal = wp.vec3(0.0, 0.0, 1.0)
    albedo = floor_color
    point = cam_position + ray * t_hit
    if hit_geom >= 0:
        rotation = geom_rotation[hit_geom]
        point_local = wp.transpose(rotation) * (point - geom_position[hit_geom])
        normal = rotation * _local_normal(geom_type[hit_geom], point_local, geom_size[hit_geom])
        albedo = geom_color[hit_geom]

    rng = wp.rand_init(seed, i * depth_out.shape[1] + j)
    raw = int(0)
    if t_hit < max_range and t_hit >= min_range:
        z = t_hit
        if noise_coeff > 0.0:
            z = z + wp.randn(rng) * noise_coeff * t_hit * t_hit
        returns = bool(True)
        if hit_geom < 0:
            for d in range(dropout_discs.shape[0]):
                disc = dropout_discs[d]
                if wp.length(wp.vec2(point[0] - disc[0], point[1] - disc[1])) < disc[2]:
                    # a patch the sensor reads badly: most pixels missing, the rest scattered by extra noise
                    returns = wp.randf(rng) < disc[3]
                    z = z + wp.randn(rng) * dropout_noise
        if returns and z > 0.0:
            raw = wp.min(int(wp.round(z / depth_scale)), 65535)
    if hit_geom < 0 and t_hit < _MISS:
        # a faint weave so the floor is not a flat colour
        albedo = albedo * (1.0 + 0.04 * wp.sin(40.0 * point[0]) * wp.sin(40.0 * point[1]))
    depth_out[i, j] = wp.uint16(raw)

    shade = 0.6 + 0.4 * wp.max(wp.dot(normal, _LIGHT), 0.0)
    if t_hit >= _MISS:
        shade = 0.2
    for c in range(3):
        # sensor noise of 2 levels sigma, uniform: three Gaussian draws would double the pixel's cost
        value = albedo[c] * shade + (wp.randf(rng) - 0.5) * _COLOR_NOISE_SPAN
        color_out[i, j, c] = wp.uint8(wp.clamp(int(wp.round(value)), 0, 255))


def render_scene(
    geom_type: wp.array,
    geom_position: wp.array,
    geom_rotation: wp.array,
    geom_size: wp.array,
    geom_color: wp.array,
    k: wp.vec4,
    world_from_cam: wp.mat33,
    cam_position: wp.vec3,
    *,
    shape: tuple[int, int],
    floor_color: wp.vec3,
    dropout_discs: wp.array | None = None,
    dropout_noise: float = 0.0,
    noise_coeff: float,
    depth_scale: float,
    min_range: float = 0.0,
    max_range: float,
    seed: int,
    depth_out: wp.array | None = None,
    color_out: wp.array | None = None,
) -> tuple[wp.array, wp.array]:
    """Render depth and colour of the floor (z = 0) and G oriented boxes and capsules.

    Args:
        geom_type: ``SceneGeomType`` of each geom, shape (G,), int32.
        geom_position: Geom centre [m], world frame (z up), shape (G,).
        geom_rotation: Rotation world <- geom, shape (G,) of mat33 (MuJoCo's ``geom_xmat``).
        geom_size: Box half extents, or capsule (radius, half length, 0) along local z [m], shape (G,).
        geom_color: RGB albedo of each geom in 0..255, shape (G,).
        k: Pinhole intrinsics (fx, fy, cx, cy) [px].
        world_from_cam: Rotation of the optical frame (x right, y down, z forward) into the world.
        cam_position: Camera centre in the world [m].
        shape: Image size (H, W) [px].
        floor_color: RGB albedo of the floor in 0..255.
        dropout_discs: Floor discs (x, y, radius [m], fill) where the sensor reads badly, shape (D,);
            ``fill`` is the fraction of the disc's pixels that still return depth (0: a clean hole,
            about 0.5: speckle). None: no discs.
        dropout_noise: Extra depth noise of the returns inside a disc [m].
        noise_coeff: Depth noise standard deviation per squared range [1/m]: sigma(z) = noise_coeff * z^2.
        depth_scale: Metres per depth unit [m]; depth is rounded to it.
        min_range: Nearer than this optical-axis depth [m] the sensor returns 0 (a D4xx's minimum Z).
        max_range: Beyond this optical-axis depth [m] the sensor returns 0.
        seed: Noise seed; the same seed gives the same image.
        depth_out: Optional buffer, uint16, shape (H, W).
        color_out: Optional buffer, uint8, shape (H, W, 3).

    Returns:
        (depth, color): depth in sensor units along the optical axis (0 = no return), shape (H, W),
        and RGB colour, shape (H, W, 3), on ``geom_type.device``. Allocates only where no buffer (or
        no ``dropout_discs``) is given.
    """
    device = geom_type.device
    dims: dict[str, int] = {}
    check_array("geom_type", geom_type, shape=("G",), dtype=wp.int32, bindings=dims)
    check_array("geom_position", geom_position, shape=("G",), dtype=wp.vec3, device=device, bindings=dims)
    check_array("geom_rotation", geom_rotation, shape=("G",), dtype=wp.mat33, device=device, bindings=dims)
    check_array("geom_size", geom_size, shape=("G",), dtype=wp.vec3, device=device, bindings=dims)
    check_array("geom_color", geom_color, shape=("G",), dtype=wp.vec3, device=device, bindings=dims)
    if dropout_discs is None:
        dropout_discs = wp.zeros(0, dtype=wp.vec4, device=device)
    check_array("dropout_discs", dropout_discs, shape=("D",), dtype=wp.vec4, device=device)
    height, width = shape
    depth_out = output_array("depth_out", depth_out, (height, width), wp.uint16, device)
    color_out = output_array("color_out", color_out, (height, width, 3), wp.uint8, device)
    wp.launch(
        _render_scene_kernel,
        dim=(height, width),
        inputs=[geom_type, geom_position, geom_rotation, geom_size, geom_color, dropout_discs, k, world_from_cam,
                cam_position, floor_color, float(dropout_noise), float(noise_coeff), float(depth_scale),
                float(min_range), float(max_range), int(seed)],
        outputs=[depth_out, color_out],
        device=device,
    )
    return depth_out, color_out
