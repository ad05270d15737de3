"""Colour registered to depth pixels in NumPy, for bags that store the colour stream unaligned.

pyrealsense2's ``rs.align(rs.stream.depth)`` does this for a RealSense-SDK ``.bag``; without pyrealsense2
(``pipeline/rosbag.py``) the same registration is computed here from the bag's intrinsics and extrinsics.
"""

import numpy as np

from .frame import Intrinsics


def color_registered_to_depth(depth: np.ndarray, depth_scale: float, depth_intrinsics: Intrinsics,
                              color: np.ndarray, color_intrinsics: Intrinsics,
                              depth2color_rotation: np.ndarray, depth2color_translation: np.ndarray) -> np.ndarray:
    """Sample the colour image at the pixel where each depth pixel's 3-D point projects.

    Each depth pixel centre is back-projected to its point in the depth optical frame, moved into the
    colour optical frame (``p_color = R @ p_depth + t``) and projected to the nearest colour pixel centre
    (pixel (u, v) has its centre at coordinate (u, v), as in librealsense's intrinsics). Both images are
    taken as undistorted: the caller checks that their distortion coefficients are zero.

    Args:
        depth: Depth along the depth optical axis in sensor units, shape (H, W), uint16; 0 = no return.
        depth_scale: Metres per depth unit [m].
        depth_intrinsics: Intrinsics of ``depth``; (height, width) = (H, W).
        color: RGB image, shape (Hc, Wc, 3), uint8, with intrinsics ``color_intrinsics``.
        color_intrinsics: Intrinsics of ``color``.
        depth2color_rotation: Rotation colour <- depth, shape (3, 3).
        depth2color_translation: Depth camera origin in the colour optical frame [m], shape (3,).

    Returns:
        RGB registered to the depth pixels, shape (H, W, 3), uint8, newly allocated; black (0, 0, 0) where
        depth is 0 or the point falls outside the colour image or behind the colour camera.
    """
    rows, cols = np.nonzero(depth)
    z = depth[rows, cols].astype(np.float64) * depth_scale
    points_depth = np.stack([(cols - depth_intrinsics.ppx) / depth_intrinsics.fx * z,
                             (rows - depth_intrinsics.ppy) / depth_intrinsics.fy * z, z], axis=1)
    points_color = points_depth @ np.asarray(depth2color_rotation, dtype=np.float64).T
    points_color += np.asarray(depth2color_translation, dtype=np.float64)
    in_front = points_color[:, 2] > 0.0
    rows, cols, points_color = rows[in_front], cols[in_front], points_color[in_front]
    u = np.rint(color_intrinsics.fx * points_color[:, 0] / points_color[:, 2] + color_intrinsics.ppx)
    v = np.rint(color_intrinsics.fy * points_color[:, 1] / points_color[:, 2] + color_intrinsics.ppy)
    inside = (u >= 0) & (u < color.shape[1]) & (v >= 0) & (v < color.shape[0])
    registered = np.zeros((*depth.shape, 3), dtype=np.uint8)
    registered[rows[inside], cols[inside]] = color[v[inside].astype(np.intp), u[inside].astype(np.intp)]
    return registered
