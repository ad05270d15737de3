"""Ray casting of a floor with boxes into a depth + colour image (the synthetic demo camera).

The scene lives in a world frame with z up and the floor at z = 0. Boxes are axis aligned in that
frame. The same kernel serves the demo source and, later, the closed-loop simulator.
"""

import warp as wp

from ._checks import check_array, output_array

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

_MISS = 1.0e30


@wp.func
def _ray_box(origin: wp.vec3, direction: wp.vec3, bmin: wp.vec3, bmax: wp.vec3) -> wp.vec4:
    """Slab test: (t_entry, axis of the entry face, sign of its normal, hit?) along the ray."""
    t_near = float(-_MISS)
    t_far = float(_MISS)
    axis = int(0)
    sign = float(0.0)
    for a in range(3):
        d = direction[a]
        if wp.abs(d) < 1.0e-12:
            if origin[a] < bmin[a] or origin[a] > bmax[a]:
                return wp.vec4(_MISS, 0.0, 0.0, 0.0)
        else:
            t0 = (bmin[a] - origin[a]) / d
            t1 = (bmax[a] - origin[a]) / d
            s = float(-1.0)
            if t0 > t1:
                tmp = t0
                t0 = t1
                t1 = tmp
                s = 1.0
            if t0 > t_near:
                t_near = t0
                axis = a
                sign = s
            t_far = wp.min(t_far, t1)
    if t_near > t_far or t_near <= 0.0:
        return wp.vec4(_MISS, 0.0, 0.0, 0.0)
    return wp.vec4(t_near, float(axis), sign, 1.0)


@wp.kernel
def _render_floor_boxes_kernel(
    box_min: wp.array[wp.vec3],
    box_max: wp.array[wp.vec3],
    box_color: wp.array[wp.vec3],
    k: wp.vec4,
    world_from_cam: wp.mat33,
    cam_position: wp.vec3,
    floor_color: wp.vec3,
    dropout: wp.vec3,
    dropout_fill: float,
    dropout_noise: float,
    noise_coeff: float,
    depth_scale: float,
    max_range: float,
    seed: int,
    depth_out: wp.array2d[wp.uint16],
    color_out: wp.array3d[wp.uint8],
):
    i, j = wp.tid()  # row v, column u
    ray_cam = wp.vec3((float(j) - k[2]) / k[0], (float(i) - k[3]) / k[1], 1.0)
    ray = world_from_cam * ray_cam  # unnormalised: t along it is the optical-axis depth z

    t_hit = float(_MISS)
    normal = wp.vec3(0.0, 0.0, 1.0)
    albedo = floor_color
    on_floor = int(0)
    if ray[2] < 0.0:
        t_hit = -cam_position[2] / ray[2]
        on_floor = 1
    for b in range(box_min.shape[0]):
        hit = _ray_box(cam_position, ray, box_min[b], box_max[b])
        if hit[3] > 0.0 and hit[0] < t_hit:
            t_hit = hit[0]
            normal = wp.vec3(0.0, 0.0, 0.0)
            normal[int(hit[1])] = hit[2]
            albedo = box_color[b]
            on_floor = 0

    rng = wp.rand_init(seed, i * depth_out.shape[1] + j)
    raw = int(0)
    if t_hit < max_range:
        point = cam_position + ray * t_hit
        in_dropout = on_floor == 1 and wp.length(wp.vec2(point[0] - dropout[0], point[1] - dropout[1])) < dropout[2]
        z = t_hit + wp.randn(rng) * noise_coeff * t_hit * t_hit
        if in_dropout:
            # a patch the sensor reads badly: most pixels missing, the rest scattered by extra noise
            in_dropout = wp.randf(rng) >= dropout_fill
            z = z + wp.randn(rng) * dropout_noise
        if not in_dropout and z > 0.0:
            raw = wp.min(int(wp.round(z / depth_scale)), 65535)
        if on_floor == 1:
            # a faint weave so the floor is not a flat colour
            albedo = albedo * (1.0 + 0.04 * wp.sin(40.0 * point[0]) * wp.sin(40.0 * point[1]))
    depth_out[i, j] = wp.uint16(raw)

    light = wp.normalize(wp.vec3(0.3, 0.2, 1.0))
    shade = 0.6 + 0.4 * wp.max(wp.dot(normal, light), 0.0)
    if t_hit >= _MISS:
        shade = 0.2
    for c in range(3):
        value = albedo[c] * shade + wp.randn(rng) * 2.0
        color_out[i, j, c] = wp.uint8(wp.clamp(int(wp.round(value)), 0, 255))


def render_floor_boxes(
    box_min: wp.array,
    box_max: wp.array,
    box_color: wp.array,
    k: wp.vec4,
    world_from_cam: wp.mat33,
    cam_position: wp.vec3,
    *,
    shape: tuple[int, int],
    floor_color: wp.vec3,
    dropout: wp.vec3,
    dropout_fill: float = 0.0,
    dropout_noise: float = 0.0,
    noise_coeff: float,
    depth_scale: float,
    max_range: float,
    seed: int,
    depth_out: wp.array | None = None,
    color_out: wp.array | None = None,
) -> tuple[wp.array, wp.array]:
    """Render depth and colour of a floor (z = 0) with axis-aligned boxes, seen by a pinhole camera.

    Args:
        box_min: Lower corners of the boxes [m], world frame (z up), shape (B,).
        box_max: Upper corners [m], shape (B,).
        box_color: RGB albedo of each box in 0..255, shape (B,).
        k: Pinhole intrinsics (fx, fy, cx, cy) [px].
        world_from_cam: Rotation of the optical frame (x right, y down, z forward) into the world.
        cam_position: Camera centre in the world [m].
        shape: Image size (H, W) [px].
        floor_color: RGB albedo of the floor in 0..255.
        dropout: Floor disc (x, y, radius) [m] where the sensor returns no depth, the kind of
            artefact a dark or shiny patch gives a RealSense; radius 0 disables it.
        dropout_fill: Fraction of the disc's pixels that still return depth (0: a clean hole; about
            0.5: speckle).
        dropout_noise: Extra depth noise of the returns inside the disc [m].
        noise_coeff: Depth noise standard deviation per squared range [1/m]: sigma(z) = noise_coeff * z^2.
        depth_scale: Metres per depth unit [m]; depth is rounded to it.
        max_range: Beyond this optical-axis depth [m] the sensor returns 0.
        seed: Noise seed; the same seed gives the same image.
        depth_out: Optional buffer, uint16, shape (H, W).
        color_out: Optional buffer, uint8, shape (H, W, 3).

    Returns:
        (depth, color): depth in sensor units along the optical axis (0 = no return), shape (H, W),
        and RGB colour, shape (H, W, 3), on ``box_min.device``. Allocates only where no buffer is given.
    """
    device = box_min.device
    dims: dict[str, int] = {}
    check_array("box_min", box_min, shape=("B",), dtype=wp.vec3, bindings=dims)
    check_array("box_max", box_max, shape=("B",), dtype=wp.vec3, device=device, bindings=dims)
    check_array("box_color", box_color, shape=("B",), dtype=wp.vec3, device=device, bindings=dims)
    height, width = shape
    depth_out = output_array("depth_out", depth_out, (height, width), wp.uint16, device)
    color_out = output_array("color_out", color_out, (height, width, 3), wp.uint8, device)
    wp.launch(
        _render_floor_boxes_kernel,
        dim=(height, width),
        inputs=[box_min, box_max, box_color, k, world_from_cam, cam_position, floor_color, dropout,
                float(dropout_fill), float(dropout_noise), float(noise_coeff), float(depth_scale), float(max_range), int(seed)],
        outputs=[depth_out, color_out],
        device=device,
    )
    return depth_out, color_out
