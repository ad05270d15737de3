"""Small rigid-body helpers shared by the sources (NumPy, float64)."""

import numpy as np

GRAVITY = 9.80665
"""Standard gravity [m/s^2]."""


def world_from_camera(pitch: float, roll: float = 0.0) -> np.ndarray:
    """Rotation of the optical frame (x right, y down, z forward) into a world frame (x forward, y left, z up).

    Args:
        pitch: Downward tilt of the optical axis below the horizon [rad].
        roll: Rotation about the optical axis, positive turning the image clockwise [rad].

    Returns:
        Rotation matrix world <- camera, shape (3, 3).
    """
    cp, sp = np.cos(pitch), np.sin(pitch)
    forward = np.array([cp, 0.0, -sp])
    right = np.array([0.0, -1.0, 0.0])
    down = np.cross(forward, right)
    level = np.column_stack([right, down, forward])
    cr, sr = np.cos(roll), np.sin(roll)
    about_optical_axis = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return level @ about_optical_axis


def accel_from_rotation(world_from_cam: np.ndarray) -> np.ndarray:
    """Accelerometer reading at rest [m/s^2] in the optical frame: specific force pointing up."""
    return world_from_cam.T @ np.array([0.0, 0.0, GRAVITY])


def quaternion_wxyz_from_matrix(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix, shape (3, 3)."""
    m = rot
    trace = np.trace(m)
    if trace > 0.0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    else:
        a = int(np.argmax(np.diag(m)))
        b, c = (a + 1) % 3, (a + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[a, a] - m[b, b] - m[c, c])
        q = np.empty(4)
        q[0] = (m[c, b] - m[b, c]) / s
        q[1 + a] = 0.25 * s
        q[1 + b] = (m[b, a] + m[a, b]) / s
        q[1 + c] = (m[c, a] + m[a, c]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def matrix_from_quaternion_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrix, shape (3, 3), of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
