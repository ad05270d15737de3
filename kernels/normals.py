"""Surface normals of an organized point cloud, and their edge-preserving smoothing."""

import warp as wp

from ._checks import check_array, output_array
from ._floats import is_nan
from ._launch import row_span, span_dim, span_first
from .errors import KernelError

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

NAN = wp.constant(float("nan"))


@wp.func
def _is_valid(p: wp.vec3) -> bool:
    return not is_nan(p[2])


@wp.func
def _difference(points: wp.array2d[wp.vec3], i: int, j: int, di: int, dj: int) -> wp.vec3:
    """Central difference across (i, j) along (di, dj); one-sided where a neighbour is invalid or
    outside the image; NaN when neither side is usable."""
    h = points.shape[0]
    w = points.shape[1]
    centre = points[i, j]
    ia = i + di
    ja = j + dj
    ib = i - di
    jb = j - dj
    fwd = ia < h and ja < w and _is_valid(points[wp.min(ia, h - 1), wp.min(ja, w - 1)])
    back = ib >= 0 and jb >= 0 and _is_valid(points[wp.max(ib, 0), wp.max(jb, 0)])
    if fwd and back:
        return (points[ia, ja] - points[ib, jb]) * 0.5
    if fwd:
        return points[ia, ja] - centre
    if back:
        return centre - points[ib, jb]
    return wp.vec3(NAN, NAN, NAN)


@wp.kernel
def _normals_from_points_kernel(points: wp.array2d[wp.vec3], stride: int, sample_stride: int, span: int,
                                normals_out: wp.array2d[wp.vec3]):
    si, s = wp.tid()
    i = si * sample_stride
    sj0 = span_first(s, span)
    sj = sj0 - 1
    while sj + 1 < wp.min(sj0 + span, normals_out.shape[1]):
        sj += 1
        j = sj * sample_stride
        p = points[i, j]
        n = wp.vec3(NAN, NAN, NAN)
        if _is_valid(p):
            c = wp.cross(_difference(points, i, j, 0, stride), _difference(points, i, j, stride, 0))
            length = wp.length(c)
            if length >= 1.0e-12:  # false for NaN too
                n = c / length
                if wp.dot(n, p) > 0.0:  # face the camera
                    n = -n
        normals_out[si, sj] = n


def sampled_shape(shape: tuple[int, int], sample_stride: int) -> tuple[int, int]:
    """Shape of the grid of every ``sample_stride``-th pixel along each axis of an image of ``shape``."""
    return (shape[0] + sample_stride - 1) // sample_stride, (shape[1] + sample_stride - 1) // sample_stride


def normals_from_points(points: wp.array, *, stride: int = 1, sample_stride: int = 1,
                        out: wp.array | None = None) -> wp.array:
    """Unit surface normals from central differences of an organized cloud.

    The normal at a pixel is the normalised cross product of the differences to the neighbours
    ``stride`` pixels right/left (du) and down/up (dv), oriented towards the camera. Where one
    neighbour of a pair is invalid the one-sided difference is used, so normals survive next to holes.

    Args:
        points: Points [m] in the optical frame, shape (H, W), vec3; NaN marks invalid.
        stride: Neighbour distance [px] (>= 1); larger strides average over RealSense's ~1 cm noise.
            One past the image's size is taken as its size (no neighbour on that side).
        sample_stride: Give the normals of every n-th pixel along each axis only (>= 1). A normal
            spans 2 * ``stride`` + 1 pixels, so sampling it every ``stride`` pixels or finer keeps
            what it resolves at a fraction of the work.
        out: Buffer, shape ``sampled_shape((H, W), sample_stride)``, vec3.

    Returns:
        Unit normals in the optical frame with n . p < 0, shape ``sampled_shape((H, W), sample_stride)``
        (entry (a, b) belongs to pixel (a * sample_stride, b * sample_stride)), on ``points.device``;
        NaN where the point is invalid or both neighbours of an axis are. Allocates only when ``out`` is None.
    """
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3)
    if stride < 1 or sample_stride < 1:
        raise KernelError(f"stride, sample_stride: expected >= 1, got {stride}, {sample_stride}")
    # no neighbour lies farther than the image: a larger stride (from a focal length of 1e30 px, say) gives
    # the same NaNs, and past 2**31 it would wrap around in the kernel's int and read outside the image
    stride = min(int(stride), max(points.shape))
    shape = sampled_shape(points.shape, sample_stride)
    out = output_array("out", out, shape, wp.vec3, points.device)
    span = row_span(points.device, shape[1])
    wp.launch(_normals_from_points_kernel, dim=span_dim(*shape, span),
              inputs=[points, int(stride), int(sample_stride), span], outputs=[out], device=points.device)
    return out


@wp.kernel
def _smooth_normals_kernel(
    points: wp.array2d[wp.vec3],
    normals: wp.array2d[wp.vec3],
    radius: int,
    inv_two_sigma_position_sq: float,
    inv_two_sigma_angle_sq: float,
    normals_out: wp.array2d[wp.vec3],
):
    i, j = wp.tid()
    n0 = normals[i, j]
    normals_out[i, j] = wp.vec3(NAN, NAN, NAN)
    if is_nan(n0[0]):
        return
    p0 = points[i, j]
    acc = wp.vec3(0.0, 0.0, 0.0)
    for di in range(-radius, radius + 1):
        for dj in range(-radius, radius + 1):
            ii = i + di
            jj = j + dj
            if ii >= 0 and ii < points.shape[0] and jj >= 0 and jj < points.shape[1]:
                n = normals[ii, jj]
                if not is_nan(n[0]):
                    d = points[ii, jj] - p0
                    angle = wp.acos(wp.clamp(wp.dot(n, n0), -1.0, 1.0))
                    weight = wp.exp(-wp.dot(d, d) * inv_two_sigma_position_sq - angle * angle * inv_two_sigma_angle_sq)
                    acc = acc + n * weight
    normals_out[i, j] = wp.normalize(acc)


def smooth_normals(
    points: wp.array,
    normals: wp.array,
    *,
    radius: int = 2,
    sigma_position: float = 0.02,
    sigma_angle: float = 0.35,
    out: wp.array | None = None,
) -> wp.array:
    """Bilateral smoothing of normals in position and angle: flat areas lose noise, edges stay sharp.

    Each normal becomes the normalised sum over a (2r+1)^2 window of neighbour normals weighted by
    exp(-|p_q - p|^2 / (2 sigma_position^2)) * exp(-angle(n_q, n)^2 / (2 sigma_angle^2)).

    Args:
        points: Points [m], shape (H, W), vec3; NaN marks invalid.
        normals: Unit normals, shape (H, W), vec3; NaN marks invalid.
        radius: Window half size [px].
        sigma_position: Spatial scale [m].
        sigma_angle: Angular scale [rad].
        out: Buffer, shape (H, W), vec3; must not alias ``normals``.

    Returns:
        Smoothed unit normals, shape (H, W), on ``points.device``; NaN where ``normals`` is NaN.
        Allocates only when ``out`` is None.
    """
    dims: dict[str, int] = {}
    check_array("points", points, shape=("H", "W"), dtype=wp.vec3, bindings=dims)
    check_array("normals", normals, shape=("H", "W"), dtype=wp.vec3, device=points.device, bindings=dims)
    if radius < 0 or sigma_position <= 0.0 or sigma_angle <= 0.0:
        raise KernelError(f"expected radius >= 0 and sigmas > 0, got {radius}, {sigma_position}, {sigma_angle}")
    out = output_array("out", out, points.shape, wp.vec3, points.device)
    if out.ptr == normals.ptr:
        raise KernelError("out: must not alias normals")
    wp.launch(_smooth_normals_kernel, dim=points.shape,
              inputs=[points, normals, int(radius), 0.5 / sigma_position**2, 0.5 / sigma_angle**2],
              outputs=[out], device=points.device)
    return out
