"""Windowed keyframe adjustment of ``FrameOdometry`` (pipeline/odometry.py).

When a keyframe is added, the poses of the newest keyframes are re-optimised together on everything
that ties keyframes to each other: the feature matches between them (each side's 3-D point, lifted
with its own depth, reprojected into the other and compared with the other's depth), point-to-plane
distances of one keyframe's depth grid against the other's, and each keyframe's accelerometer up.
Older keyframes that share matches with the window stay fixed and anchor it. Map points are not
variables: every point is measured by its keyframe's depth, so it lives in that keyframe's optical
frame and moves with it, which keeps the problem at 6 unknowns per keyframe (a dense normal matrix
of a few dozen rows) instead of a full bundle adjustment's thousands.
"""

from dataclasses import dataclass, field

import cv2
import numpy as np

from ._odometry_photometric import IntensityLevel, IntensityPoints, photometric_terms


@dataclass
class DepthGrid:
    """A frame's depth on a coarse grid, for the point-to-plane (ICP) terms."""

    points: np.ndarray
    """Points [m] in the optical frame, shape (Hg, Wg, 3); NaN where depth is missing."""
    normals: np.ndarray
    """Unit surface normals facing the camera, shape (Hg, Wg, 3); NaN where undefined."""
    stride: int
    """Pixels between grid nodes; node (i, j) sits at pixel (stride * j + stride // 2, stride * i + stride // 2)."""


@dataclass
class Edge:
    """Feature matches from a keyframe to an older one: index arrays into both keyframes' features."""

    other: "Keyframe"
    """The older keyframe."""
    mine: np.ndarray
    """Indices into this keyframe's features, shape (M,), int."""
    theirs: np.ndarray
    """Indices into ``other``'s features, shape (M,), int."""


@dataclass
class Keyframe:
    """A frame kept in the map: its pose, its features that have depth, its depth grid, its up."""

    world_T_camera: np.ndarray
    """Pose, shape (4, 4) [m]; revised by ``adjust_window``."""
    descriptors: np.ndarray
    """ORB descriptors, shape (M, 32), uint8."""
    pixels: np.ndarray
    """Pinhole keypoint positions [px], shape (M, 2)."""
    sigmas_px: np.ndarray
    """Keypoint position noise [px], shape (M,)."""
    points_camera: np.ndarray
    """3-D points [m] in this keyframe's optical frame, shape (M, 3)."""
    grid: DepthGrid
    """Depth grid in this keyframe's optical frame."""
    up_camera: np.ndarray | None
    """Measured unit up (accelerometer) in this keyframe's optical frame, or None."""
    edges: list[Edge] = field(default_factory=list)
    """Matches to older keyframes."""
    intensity: IntensityPoints | None = None
    """Strong-gradient pixels for the photometric terms, or None (no colour, or the terms are off)."""
    level: IntensityLevel | None = None
    """The keyframe's own grey image for the photometric terms of the adjustment; kept only while
    the keyframe can be in the window (about 400 kB at 160x120)."""
    points_world: np.ndarray = field(init=False)
    """``points_camera`` in the world frame [m], shape (M, 3), kept in step with the pose."""

    def __post_init__(self):
        self.update_points()

    def update_points(self) -> None:
        self.points_world = self.points_camera @ self.world_T_camera[:3, :3].T + self.world_T_camera[:3, 3]


@dataclass(frozen=True)
class NoiseModel:
    """Noise and robustness settings the adjustment shares with the per-frame refinement."""

    depth_noise_per_m2: float
    """Depth sigma per squared range [1/m]."""
    huber_sigmas: float
    """Huber threshold [sigma]."""
    icp_weight: float
    """Weight of each point-to-plane residual."""
    icp_max_distance_m: float
    """Association gate of the point-to-plane pairs [m]."""
    gravity_sigma_rad: float
    """Sigma of the accelerometer's up [rad, as the sine of the angle]."""
    inlier_px: float
    """Matches reprojecting farther than this [px] (in either direction) are left out, re-decided
    every iteration."""
    photometric_weight: float = 0.0
    """Weight of each photometric residual (in robust sigmas of the grey values); 0: none."""


def skew(vector: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]x, shape (3, 3): [v]x @ w = v x w."""
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_se3(twist: np.ndarray) -> np.ndarray:
    """4x4 transform of a twist (omega [rad], v [m]), shape (6,), to first order in v."""
    transform = np.eye(4)
    transform[:3, :3] = cv2.Rodrigues(twist[:3])[0]
    transform[:3, 3] = twist[3:]
    return transform


def _point_jacobians(p: np.ndarray, a_R_b: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d p / d delta_a and d p / d delta_b, shape (N, 3, 6) each, for p = a_T_w w_T_b q under left
    perturbations a_T_w <- exp(delta_a) a_T_w and b_T_w <- exp(delta_b) b_T_w."""
    ja = np.zeros((len(p), 3, 6))
    ja[:, 0, 1], ja[:, 0, 2] = p[:, 2], -p[:, 1]
    ja[:, 1, 0], ja[:, 1, 2] = -p[:, 2], p[:, 0]
    ja[:, 2, 0], ja[:, 2, 1] = p[:, 1], -p[:, 0]
    ja[:, :, 3:] = np.eye(3)
    # q moves by -exp(delta_b) in b's frame: d q = [q]x omega_b - v_b, turned into a's frame.
    jb = np.zeros_like(ja)
    qx = np.zeros((len(q), 3, 3))
    qx[:, 0, 1], qx[:, 0, 2], qx[:, 1, 0] = -q[:, 2], q[:, 1], q[:, 2]
    qx[:, 1, 2], qx[:, 2, 0], qx[:, 2, 1] = -q[:, 0], -q[:, 1], q[:, 0]
    jb[:, :, :3] = np.einsum("ij,njk->nik", a_R_b, qx)
    jb[:, :, 3:] = -a_R_b
    return ja, jb


def _feature_terms(a: Keyframe, b: Keyframe, ia: np.ndarray, ib: np.ndarray, k: np.ndarray, noise: NoiseModel):
    """Whitened residuals of b's points reprojected into a (pixel and depth) and their Jacobians
    with respect to a's and b's poses, shapes (R, 6), (R, 6), (R,); plus the pixel error of each
    match [px], shape (len(ia),)."""
    a_T_b = np.linalg.inv(a.world_T_camera) @ b.world_T_camera
    q = b.points_camera[ib]
    p = q @ a_T_b[:3, :3].T + a_T_b[:3, 3]
    z = np.maximum(p[:, 2], 1e-3)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    sigma = a.sigmas_px[ia]
    r_u = fx * p[:, 0] / z + cx - a.pixels[ia, 0]
    r_v = fy * p[:, 1] / z + cy - a.pixels[ia, 1]
    # Both points carry depth noise: the difference has twice the variance of one.
    sigma_z = np.sqrt(2.0) * noise.depth_noise_per_m2 * z ** 2
    r_z = p[:, 2] - a.points_camera[ia, 2]
    rows = []
    for jac in _point_jacobians(p, a_T_b[:3, :3], q):
        j_u = (fx / z)[:, None] * (jac[:, 0] - (p[:, 0] / z)[:, None] * jac[:, 2])
        j_v = (fy / z)[:, None] * (jac[:, 1] - (p[:, 1] / z)[:, None] * jac[:, 2])
        rows.append(np.concatenate([j_u / sigma[:, None], j_v / sigma[:, None], jac[:, 2] / sigma_z[:, None]]))
    residual = np.concatenate([r_u / sigma, r_v / sigma, r_z / sigma_z])
    return rows[0], rows[1], residual, np.hypot(r_u, r_v)


def _icp_terms(a: Keyframe, b: Keyframe, noise: NoiseModel, k: np.ndarray):
    """Whitened point-to-plane residuals of a's grid points against b's grid (projective
    association) and their Jacobians with respect to a's and b's poses, (R, 6), (R, 6), (R,)."""
    points = a.grid.points[::2, ::2].reshape(-1, 3).astype(np.float64)
    points = points[np.isfinite(points[:, 2])]
    b_T_a = np.linalg.inv(b.world_T_camera) @ a.world_T_camera
    points, q, target_points, n, distance = grid_pairs(points, b_T_a, b.grid, k, noise.icp_max_distance_m)
    target_points, n = target_points.astype(np.float64), n.astype(np.float64)
    sigma = (noise.depth_noise_per_m2 * target_points[:, 2] ** 2 / np.sqrt(noise.icp_weight))[:, None]
    # r = n . (q - target), q = b_T_w w_T_a p: with b as the "a" of _point_jacobians the roles swap.
    jb, ja = _point_jacobians(q, b_T_a[:3, :3], points)
    return (np.einsum("ni,nij->nj", n, ja) / sigma, np.einsum("ni,nij->nj", n, jb) / sigma,
            distance / sigma[:, 0])


def _photometric_terms(a: Keyframe, b: Keyframe, noise: NoiseModel):
    """Whitened photometric residuals of b's strong-gradient points against a's grey image and
    their Jacobians with respect to a's and b's poses, (R, 6), (R, 6), (R,)."""
    a_T_b = np.linalg.inv(a.world_T_camera) @ b.world_T_camera
    visible, p, d_grey, residual, sigma = photometric_terms(a_T_b, b.intensity, a.level, noise.icp_max_distance_m)
    # _point_jacobians' rows contracted with g = d residual / d p in closed form: for a, g^T [-[p]x, I]
    # = (p x g, g); for b, g^T [R [q]x, -R] = (h x q, -h) with h = R^T g.
    h = d_grey @ a_T_b[:3, :3]
    scale = np.sqrt(noise.photometric_weight) / sigma
    return (np.hstack([np.cross(p, d_grey), d_grey]) * scale,
            np.hstack([np.cross(h, b.intensity.points_camera[visible]), -h]) * scale, residual * scale)


def grid_pairs(points: np.ndarray, target_T_source: np.ndarray, target: DepthGrid, k: np.ndarray,
               max_distance_m: float) -> tuple[np.ndarray, ...]:
    """Projective association: ``points`` (N, 3) of a source camera, moved into the ``target``
    grid's camera by ``target_T_source`` (4, 4), each paired with the grid node it projects onto
    when the two lie within ``max_distance_m`` [m]. Returns the paired source points, their moved
    positions, the nodes' points and normals, and the point-to-plane distances n . (q - node) [m],
    each with R rows."""
    q = points @ target_T_source[:3, :3].T + target_T_source[:3, 3]
    rows, cols = target.points.shape[:2]
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.round((k[0, 0] * q[:, 0] / q[:, 2] + k[0, 2] - target.stride // 2) / target.stride)
        row = np.round((k[1, 1] * q[:, 1] / q[:, 2] + k[1, 2] - target.stride // 2) / target.stride)
    inside = (q[:, 2] > 0.0) & (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    points, q = points[inside], q[inside]
    node = (row[inside].astype(int), col[inside].astype(int))
    target_points, target_normals = target.points[node], target.normals[node]
    distance = np.sum(target_normals * (q - target_points), axis=1)
    paired = np.isfinite(distance) & (np.linalg.norm(q - target_points, axis=1) < max_distance_m)
    return points[paired], q[paired], target_points[paired], target_normals[paired], distance[paired]


def adjust_window(free: list[Keyframe], up_world: np.ndarray | None, k: np.ndarray, noise: NoiseModel,
                  iterations: int) -> None:
    """Re-optimise the poses of the ``free`` keyframes (in place) by Gauss-Newton on the Huber-weighted
    terms of all their edges; keyframes outside ``free`` that an edge reaches are held fixed and
    anchor the window (without any, nothing is done: the poses would float). Each keyframe's
    ``points_world`` follows its pose."""
    index = {id(kf): i for i, kf in enumerate(free)}
    pairs = [(kf, edge) for kf in free for edge in kf.edges]
    if all(id(edge.other) in index for _, edge in pairs):
        return
    size = 6 * len(free)
    for _ in range(iterations):
        hessian, gradient = np.zeros((size, size)), np.zeros(size)

        def add(a: Keyframe, b: Keyframe, ja, jb, residual):
            # Only the two poses' 12 columns are non-zero: accumulate their 12x12 block.
            blocks = [(index[id(kf)], jac) for kf, jac in ((a, ja), (b, jb)) if id(kf) in index]
            jac = np.hstack([j for _, j in blocks])
            weight = np.minimum(1.0, noise.huber_sigmas / np.maximum(np.abs(residual), 1e-12))
            block_hessian, block_gradient = jac.T @ (jac * weight[:, None]), jac.T @ (weight * residual)
            for m, (i, _) in enumerate(blocks):
                gradient[6 * i:6 * i + 6] += block_gradient[6 * m:6 * m + 6]
                for n, (j, _) in enumerate(blocks):
                    hessian[6 * i:6 * i + 6, 6 * j:6 * j + 6] += block_hessian[6 * m:6 * m + 6, 6 * n:6 * n + 6]

        for kf, edge in pairs:
            forward = _feature_terms(kf, edge.other, edge.mine, edge.theirs, k, noise)
            backward = _feature_terms(edge.other, kf, edge.theirs, edge.mine, k, noise)
            # Single bad matches are dropped; a whole edge that is off (two keyframes that drifted
            # apart) is kept, so that the gate adapts to the edge's median error.
            error = np.maximum(forward[3], backward[3])
            rows = np.tile(error < max(noise.inlier_px, 3.0 * np.median(error)), 3)
            add(kf, edge.other, *(term[rows] for term in forward[:3]))
            add(edge.other, kf, *(term[rows] for term in backward[:3]))
            # Depth terms against the best-matched older keyframe only: the others overlap it
            # and would count the same depth errors again, at several times the cost.
            best_edge = edge is max(kf.edges, key=lambda e: len(e.mine))
            if noise.icp_weight > 0.0 and best_edge:
                add(kf, edge.other, *_icp_terms(kf, edge.other, noise, k))
            if noise.photometric_weight > 0.0 and best_edge and kf.level is not None \
                    and edge.other.intensity is not None:
                add(kf, edge.other, *_photometric_terms(kf, edge.other, noise))
        if up_world is not None:
            for i, kf in enumerate(free):
                if kf.up_camera is None:
                    continue
                predicted = kf.world_T_camera[:3, :3].T @ up_world
                jac = -skew(predicted) / noise.gravity_sigma_rad
                hessian[6 * i:6 * i + 3, 6 * i:6 * i + 3] += jac.T @ jac
                gradient[6 * i:6 * i + 3] += jac.T @ (predicted - kf.up_camera) / noise.gravity_sigma_rad
        step = np.linalg.lstsq(hessian, -gradient, rcond=None)[0]
        for i, kf in enumerate(free):
            camera_T_world = exp_se3(step[6 * i:6 * i + 6]) @ np.linalg.inv(kf.world_T_camera)
            kf.world_T_camera = np.linalg.inv(camera_T_world)
        if np.abs(step).max() < 1e-7:
            break
    for kf in free:
        kf.update_points()
