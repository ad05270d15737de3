"""Per-pixel coordinates in the gait frame: exact (plane + gravity) and the paper's band method.

Gait frame (SPEC): origin on the ground below the camera, x forward = the optical axis projected
on the ground, y left, z up along the ground normal.

The exact method transforms each valid 3-D point. The band method reproduces the paper's
inclination compensation, which knows only the IMU pitch and each pixel's depth reading: the image
is cut into ``band_count`` horizontal bands of equal height; the centre band's rays are taken to be
inclined by the IMU pitch, and each band further down (up) by ``band_step`` more (less). A pixel of
band b with depth reading D then lies at

    alpha_b = pitch + (b - (band_count - 1) / 2) * band_step
    d_oe = D * cos(alpha_b)             (forward distance from the point below the camera)
    h    = camera_height - D * sin(alpha_b)   (height above the ground)

With ``band_step`` = vertical field of view / ``band_count`` the bands tile the field of view, the
paper's geometry. The approximation ignores each pixel's own ray angle inside its band and the
difference between optical-axis depth and range, which is the error the exact method removes.
"""

import warp as wp

from ._checks import check_array, output_array
from ._floats import is_nan
from ._launch import row_span, span_dim, span_first
from .errors import KernelError

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

NAN = wp.constant(float("nan"))


@wp.func
def gait_rotation(up: wp.vec3) -> wp.mat33:
    """Rotation optical -> gait frame for a unit ``up``: rows forward (the optical axis projected
    off ``up``), left, up."""
    forward = wp.normalize(wp.vec3(0.0, 0.0, 1.0) - up * up[2])
    left = wp.cross(up, forward)
    return wp.mat33(forward[0], forward[1], forward[2], left[0], left[1], left[2], up[0], up[1], up[2])


@wp.kernel
def _gait_from_points_kernel(points: wp.array2d[wp.vec3], up: wp.vec3, camera_height: float,
                             gait_out: wp.array2d[wp.vec3]):
    i, j = wp.tid()
    p = points[i, j]
    if is_nan(p[2]):
        gait_out[i, j] = wp.vec3(NAN, NAN, NAN)
        return
    gait_out[i, j] = gait_rotation(up) * p + wp.vec3(0.0, 0.0, camera_height)


def gait_from_points(points: wp.array, up: wp.vec3, camera_height: float, *,
                     out: wp.array | None = None) -> wp.array:
    """Exact gait-frame coordinates of every point.

    Args:
        points: Points [m] in the optical frame, shape (H, W), vec3; NaN marks invalid.
        up: Unit ground normal pointing up, in the optical frame (from the ground plane, or the
            accelerometer's specific force direction when no plane is known). Must not be parallel to
            the optical axis.
        camera_height: Camera centre above the ground along ``up`` [m].
        out: Buffer, shape (H, W), vec3.

    Returns:
        (forward x, left y, up z) [m] per pixel, shape (H, W), on ``points.device``; NaN where
        invalid. Allocates only when ``out`` is None.
    """
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3)
    out = output_array("out", out, points.shape, wp.vec3, points.device)
    wp.launch(_gait_from_points_kernel, dim=points.shape, inputs=[points, wp.normalize(up), float(camera_height)],
              outputs=[out], device=points.device)
    return out


@wp.kernel
def _band_compensation_kernel(depth: wp.array2d[float], band_count: int, pitch: float, band_step: float,
                              camera_height: float, distance_out: wp.array2d[float],
                              height_out: wp.array2d[float]):
    i, j = wp.tid()
    d = depth[i, j]
    if is_nan(d):
        distance_out[i, j] = NAN
        height_out[i, j] = NAN
        return
    band = (i * band_count) // depth.shape[0]
    alpha = pitch + (float(band) - 0.5 * float(band_count - 1)) * band_step
    distance_out[i, j] = d * wp.cos(alpha)
    height_out[i, j] = camera_height - d * wp.sin(alpha)


def band_compensation(
    depth: wp.array,
    *,
    band_count: int,
    pitch: float,
    band_step: float,
    camera_height: float,
    distance_out: wp.array | None = None,
    height_out: wp.array | None = None,
) -> tuple[wp.array, wp.array]:
    """The paper's horizontal-band inclination compensation (module docstring).

    Args:
        depth: Depth readings [m], shape (H, W), float32; NaN marks invalid.
        band_count: Number of horizontal bands N_hb (>= 1).
        pitch: IMU inclination of the optical axis below the horizon [rad], assigned to the centre band.
        band_step: Angle between neighbouring bands theta_i [rad].
        camera_height: Camera above the ground [m].
        distance_out, height_out: Buffers, shape (H, W), float32.

    Returns:
        (d_oe forward distance, h height above ground) [m], shape (H, W), on ``depth.device``; NaN where
        invalid. Allocates only where no buffer is given.
    """
    check_array("depth", depth, shape=("H", "W"), dtype=wp.float32)
    if band_count < 1:
        raise KernelError(f"band_count: expected >= 1, got {band_count}")
    distance_out = output_array("distance_out", distance_out, depth.shape, wp.float32, depth.device)
    height_out = output_array("height_out", height_out, depth.shape, wp.float32, depth.device)
    wp.launch(_band_compensation_kernel, dim=depth.shape,
              inputs=[depth, int(band_count), float(pitch), float(band_step), float(camera_height)],
              outputs=[distance_out, height_out], device=depth.device)
    return distance_out, height_out


@wp.kernel
def _gait_from_plane_kernel(points: wp.array2d[wp.vec3], plane_normals: wp.array[wp.vec3],
                            plane_offsets: wp.array[float], ground: wp.array[wp.int32], span: int,
                            gait_out: wp.array2d[wp.vec3]):
    i, s = wp.tid()
    g = ground[0]
    rotation = wp.mat33(0.0)
    shift = wp.vec3(0.0)
    if g >= 0:
        rotation = gait_rotation(plane_normals[g])
        shift = wp.vec3(0.0, 0.0, plane_offsets[g])
    first = span_first(s, span)
    stop = wp.min(first + span, points.shape[1])
    j = first - 1
    while j + 1 < stop:
        j += 1
        p = points[i, j]
        if g < 0 or is_nan(p[2]):
            gait_out[i, j] = wp.vec3(NAN, NAN, NAN)
        else:
            gait_out[i, j] = rotation * p + shift


def gait_from_plane(points: wp.array, plane_normals: wp.array, plane_offsets: wp.array, ground: wp.array, *,
                    out: wp.array | None = None) -> wp.array:
    """``gait_from_points`` with the ground plane read on the device: plane ``ground[0]`` (n . p + d = 0,
    n up towards the camera, so d is the camera height).

    Args:
        points: Points [m], shape (H, W), vec3; NaN marks invalid.
        plane_normals, plane_offsets: Planes, shape (P,).
        ground: Ground plane index, shape (1,), int32; -1 gives NaN everywhere.
        out: Buffer, shape (H, W), vec3.

    Returns:
        (forward x, left y, up z) [m] per pixel, shape (H, W), on ``points.device``. Allocates only when
        ``out`` is None.
    """
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3)
    check_array("ground", ground, shape=(1,), dtype=wp.int32, device=points.device)
    out = output_array("out", out, points.shape, wp.vec3, points.device)
    span = row_span(points.device, points.shape[1])
    wp.launch(_gait_from_plane_kernel, dim=span_dim(*points.shape, span),
              inputs=[points, plane_normals, plane_offsets, ground, span], outputs=[out], device=points.device)
    return out


@wp.kernel
def _elevated_labels_kernel(labels: wp.array2d[wp.int32], gait: wp.array2d[wp.vec3], min_height: float,
                            labels_out: wp.array2d[wp.int32]):
    i, j = wp.tid()
    z = gait[i, j][2]
    labels_out[i, j] = labels[i, j] if (not is_nan(z) and wp.abs(z) >= min_height) else -1


def elevated_labels(labels: wp.array, gait: wp.array, *, min_height: float, out: wp.array | None = None) -> wp.array:
    """Region labels kept only where the point stands at least ``min_height`` off the ground.

    Args:
        labels: Region per pixel (-1 none), shape (H, W), int32.
        gait: Gait-frame coordinates [m] (z up from the ground), shape (H, W), vec3; NaN invalid.
        min_height: Height bound [m]; below it (or invalid) the label becomes -1.
        out: Buffer, shape (H, W), int32.

    Returns:
        Labels, shape (H, W), int32, on ``labels.device``. Allocates only when ``out`` is None.
    """
    dims: dict[str, int] = {}
    check_array("labels", labels, shape=("H", "W"), dtype=wp.int32, bindings=dims)
    check_array("gait", gait, shape=("H", "W"), dtype=wp.vec3, device=labels.device, bindings=dims)
    out = output_array("out", out, labels.shape, wp.int32, labels.device)
    wp.launch(_elevated_labels_kernel, dim=labels.shape, inputs=[labels, gait, float(min_height)], outputs=[out],
              device=labels.device)
    return out
