"""Dense direct (photometric) terms of the keyframe adjustment of ``FrameOdometry``
(pipeline/_odometry_solver.py), after Kerl, Sturm and Cremers, "Robust odometry estimation for
RGB-D cameras" (ICRA 2013).

A keyframe keeps the pixels of a coarse pyramid level whose intensity gradient is strong and whose
depth is reliable, lifted to 3-D in its optical frame with their grey values. A newer keyframe is
then also measured by how well its own grey image at the same level, sampled where those points
project, reproduces the older one's values: every textured pixel counts, not only the ORB corners,
and the residual has no matching or corner-localisation error. The residuals' scale is estimated
robustly each time (image noise, blur and lighting change from frame to frame), a gain and offset
of the grey values are fitted (auto exposure), and points that the newer keyframe's own depth shows
to be occluded are left out.
"""

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class IntensityLevel:
    """One frame's grey image at a coarse pyramid level, with what the photometric terms need."""

    grey: np.ndarray
    """Grey values [0..255] of the pinhole (undistorted) image, shape (H, W), float32."""
    gradient_u: np.ndarray
    """d grey / d u [grey levels per level pixel], shape (H, W), float32."""
    gradient_v: np.ndarray
    """d grey / d v [grey levels per level pixel], shape (H, W), float32."""
    depth_m: np.ndarray
    """Depth [m] at the level's pixels (0 where none), shape (H, W), float32."""
    near_depth_m: np.ndarray
    """Smallest depth [m] within the level pixel's footprint (0 where none), shape (H, W), float32:
    the occlusion test's reference."""
    far_depth_m: np.ndarray
    """Largest depth [m] within the footprint, shape (H, W), float32."""
    camera_matrix: np.ndarray
    """Pinhole intrinsics of the level, shape (3, 3) [px]."""


@dataclass
class IntensityPoints:
    """A keyframe's selected pixels, lifted to 3-D, for the photometric terms."""

    points_camera: np.ndarray
    """3-D points [m] in the keyframe's optical frame, shape (P, 3), float64."""
    grey: np.ndarray
    """Their grey values [0..255], shape (P,), float64."""


def pyramid_level(columns: int, width: int) -> int:
    """Pyramid level (each halves the size) whose width is nearest ``columns`` but not below it."""
    return max(0, int(np.floor(np.log2(max(width / columns, 1.0)))))


def intensity_level(grey: np.ndarray, depth_m: np.ndarray, k: np.ndarray, level: int) -> IntensityLevel:
    """The grey image ``grey`` (H, W) uint8 and depth ``depth_m`` (H, W) [m], both pinhole, at pyramid
    ``level``; ``k`` is the full-size camera matrix. ``cv2.pyrDown`` keeps level pixel (u, v) at
    full-size pixel (2^level u, 2^level v), so the level's intrinsics are the full ones / 2^level."""
    image = grey.astype(np.float32)
    for _ in range(level):
        image = cv2.pyrDown(image)
    scale = 2 ** level
    # Central differences [-1/2, 0, 1/2]: the derivative the bilinear interpolation implies.
    gradient_u = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
    gradient_v = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    footprint = np.ones((2 * scale + 1, 2 * scale + 1), np.uint8)
    # Missing depth (0) must not pass for the nearest surface: it is made far before the erosion.
    near = cv2.erode(np.where(depth_m > 0.0, depth_m, np.float32(np.inf)), footprint)
    far = cv2.dilate(depth_m, footprint)
    rows, cols = image.shape
    pick = (slice(0, rows * scale, scale), slice(0, cols * scale, scale))
    near = near[pick][:rows, :cols]
    level_k = k.copy()
    level_k[:2] /= scale
    return IntensityLevel(image, gradient_u, gradient_v, depth_m[pick][:rows, :cols],
                          np.where(np.isfinite(near), near, 0.0), far[pick][:rows, :cols], level_k)


def select_points(level: IntensityLevel, min_gradient: float, max_points: int,
                  depth_edge_share: float) -> IntensityPoints:
    """Pixels of ``level`` whose gradient magnitude is at least ``min_gradient`` [grey levels per level
    pixel] and whose depth footprint does not spread by more than ``depth_edge_share`` of the depth
    (none on occluding edges, where a point's depth belongs to either side), thinned evenly to at
    most ``max_points``, lifted to 3-D."""
    rows, cols = level.grey.shape
    magnitude = np.hypot(level.gradient_u, level.gradient_v)
    z = level.depth_m
    usable = (magnitude >= min_gradient) & (level.near_depth_m > 0.0) & (z > 0.0) & \
        (level.far_depth_m - level.near_depth_m <= depth_edge_share * z)
    # The border's gradients come from a one-sided difference.
    usable[[0, -1], :] = usable[:, [0, -1]] = False
    v, u = np.nonzero(usable)
    if len(v) > max_points:
        keep = np.linspace(0, len(v) - 1, max_points).astype(int)
        v, u = v[keep], u[keep]
    k = level.camera_matrix
    depth = z[v, u].astype(np.float64)
    points = np.column_stack([(u - k[0, 2]) * depth / k[0, 0], (v - k[1, 2]) * depth / k[1, 1], depth])
    return IntensityPoints(points, level.grey[v, u].astype(np.float64))


def photometric_terms(camera_T_keyframe: np.ndarray, reference: IntensityPoints, level: IntensityLevel,
                      occlusion_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Residuals of the keyframe points ``reference`` moved by ``camera_T_keyframe`` (4, 4) into the
    camera of ``level``: the grey value where each projects, after the fitted gain and offset, minus
    the keyframe's [grey levels], for the points that land inside the level and are not hidden
    there by a surface nearer than ``occlusion_m`` [m]. Returns the indices of those points into
    ``reference``, shape (R,), their positions p in the camera [m] and d residual / d p [grey levels
    per m], shape (R, 3) each, the residuals, shape (R,), and their robust 1-sigma [grey levels]
    (1.4826 x their median absolute deviation)."""
    p = reference.points_camera @ camera_T_keyframe[:3, :3].T + camera_T_keyframe[:3, 3]
    k = level.camera_matrix
    rows, cols = level.grey.shape
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k[0, 0] * p[:, 0] / z + k[0, 2]
        v = k[1, 1] * p[:, 1] / z + k[1, 2]
    inside = (z > 0.0) & (u >= 1.0) & (u <= cols - 2.0) & (v >= 1.0) & (v <= rows - 2.0)
    seen = level.near_depth_m[np.round(v[inside]).astype(int), np.round(u[inside]).astype(int)]
    visible = np.flatnonzero(inside)[(seen <= 0.0) | (seen > z[inside] - occlusion_m)]
    if len(visible) < 8:
        return visible[:0], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), 1.0
    p, z = p[visible], z[visible]
    map_u, map_v = u[visible].astype(np.float32)[None], v[visible].astype(np.float32)[None]
    grey, gradient_u, gradient_v = (cv2.remap(image, map_u, map_v, cv2.INTER_LINEAR)[0].astype(np.float64)
                                    for image in (level.grey, level.gradient_u, level.gradient_v))
    reference_grey = reference.grey[visible]
    # Auto exposure scales and shifts the grey values between frames: fit grey = gain * reference
    # + offset robustly (on the residuals within 3 robust sigmas of the plain fit) and compare after it.
    design = np.column_stack([reference_grey, np.ones_like(reference_grey)])
    fit = np.linalg.lstsq(design, grey, rcond=None)[0]
    core = np.abs(grey - design @ fit) < 3.0 * _robust_sigma(grey - design @ fit)
    if np.count_nonzero(core) >= 8:
        fit = np.linalg.lstsq(design[core], grey[core], rcond=None)[0]
    residual = grey - design @ fit
    # Chain rule through the pinhole projection: d grey / d p = (g_u fx, g_v fy, -(g_u fx x + g_v fy y) / z) / z.
    g_u, g_v = gradient_u * k[0, 0] / z, gradient_v * k[1, 1] / z
    d_residual_d_p = np.column_stack([g_u, g_v, -(g_u * p[:, 0] + g_v * p[:, 1]) / z])
    return visible, p, d_residual_d_p, residual, _robust_sigma(residual)


def _robust_sigma(residual: np.ndarray) -> float:
    """1.4826 x the median absolute deviation [grey levels], at least 1 (the grey values' quantisation)."""
    return max(1.0, 1.4826 * float(np.median(np.abs(residual - np.median(residual)))))
