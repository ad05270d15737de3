"""RGB-D visual odometry from the frames themselves (``--tracking odometry``).

Each frame's ORB features are lifted to 3-D with its depth and matched against a small local map:
the keyframes whose viewing direction is nearest the predicted pose. PnP RANSAC on those 3-D/2-D
matches gives the pose, a Gauss-Newton refinement of reprojection plus depth residuals polishes it,
and the covariance of that refinement gives the confidence. Because old keyframes stay in the map,
a camera that comes back to a view it has seen is measured against the old keyframe again instead
of against a chain of new ones, so the error stops compounding.

World frame: the optical frame (x right, y down, z forward) of the first frame that could be tracked
after construction or ``reset()``; ``OdometryEstimate.pose`` is world_T_camera in that frame.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import ConfigError, check_ranges
from .frame import Frame, Pose
from .geometry import GRAVITY, quaternion_wxyz_from_matrix


@dataclass(frozen=True, kw_only=True)
class OdometryConfig:
    """Settings of ``FrameOdometry``. Defaults suit 320x240 to 640x480 RGB-D at 10-30 Hz."""

    feature_count: int = 1000
    """ORB features detected per frame."""
    ratio_test: float = 0.8
    """A match is kept when its Hamming distance is below this share of the second best's."""
    local_keyframe_count: int = 5
    """Keyframes matched every frame: those nearest the predicted pose in viewing direction."""
    keyframe_min_inliers: int = 150
    """A frame becomes a keyframe when its inliers to the best-matching keyframe fall below this."""
    keyframe_rotation_deg: float = 10.0
    """... or when the camera has turned more than this from every keyframe [deg]."""
    keyframe_translation_m: float = 0.1
    """... or when it is farther than this from the best keyframe [m]."""
    min_depth_m: float = 0.3
    """Depth below this is treated as no return [m]."""
    max_depth_m: float = 4.0
    """Depth beyond this is treated as no return (too noisy) [m]."""
    depth_edge_share: float = 0.03
    """A keypoint gets no 3-D point when the depth across its 3x3 neighbourhood spreads by more
    than this share of its depth (it sits on an occluding edge, where depth is unreliable)."""
    depth_noise_per_m2: float = 0.003
    """Depth noise sigma per squared range [1/m] (Kinect v1 / D435 class: 3 mm at 1 m)."""
    pixel_noise_px: float = 1.0
    """Keypoint position noise at the finest ORB level [px]; coarser levels scale it up."""
    acceleration_sigma_m_s2: float = 3.0
    """1-sigma of the camera's linear acceleration [m/s^2]: the refinement is pulled toward the
    constant-velocity prediction with a sigma of half this times the frame interval squared, so
    translation stays sensible where the features are far and PnP trades it for rotation."""
    ransac_reprojection_px: float = 3.0
    """Inlier threshold on the reprojection error [px], in RANSAC and the refinement."""
    ransac_iterations: int = 200
    """RANSAC hypotheses (three-point rigid fits) per frame."""
    ransac_rigidity_m: float = 0.03
    """A RANSAC sample is dropped when a distance between its three points changes by more than
    this from map to frame [m]; its points must also lie twice this apart."""
    refine_iterations: int = 8
    """Gauss-Newton iterations of the pose refinement."""
    huber_sigmas: float = 2.0
    """Residuals beyond this many sigmas are down-weighted (Huber) in the refinement."""
    min_inliers: int = 15
    """Fewer inliers than this and the frame is lost."""
    confident_inliers: int = 80
    """Inliers at which the inlier count no longer lowers confidence."""
    confident_translation_sigma_m: float = 0.002
    """Predicted 1-sigma translation uncertainty [m] at which confidence starts to drop."""
    confident_rotation_sigma_deg: float = 0.15
    """Predicted 1-sigma rotation uncertainty [deg] at which confidence starts to drop."""
    gravity_check_deg: float = 20.0
    """Confidence is lowered when the estimated up direction and the accelerometer's disagree by
    more than this [deg] (allowing for the motion's own acceleration)."""

    def __post_init__(self):
        check_ranges("odometry", self, [
            ("feature_count", isinstance(self.feature_count, int) and self.feature_count >= 50),
            ("ratio_test", 0.0 < self.ratio_test <= 1.0),
            ("local_keyframe_count", isinstance(self.local_keyframe_count, int) and self.local_keyframe_count >= 1),
            ("keyframe_min_inliers", isinstance(self.keyframe_min_inliers, int) and self.keyframe_min_inliers >= 1),
            ("keyframe_rotation_deg", 0.0 < self.keyframe_rotation_deg < 90.0),
            ("keyframe_translation_m", self.keyframe_translation_m > 0.0),
            ("min_depth_m", self.min_depth_m > 0.0),
            ("max_depth_m", self.max_depth_m > self.min_depth_m),
            ("depth_edge_share", self.depth_edge_share > 0.0),
            ("depth_noise_per_m2", self.depth_noise_per_m2 > 0.0),
            ("pixel_noise_px", self.pixel_noise_px > 0.0),
            ("acceleration_sigma_m_s2", self.acceleration_sigma_m_s2 > 0.0),
            ("ransac_reprojection_px", self.ransac_reprojection_px > 0.0),
            ("ransac_iterations", isinstance(self.ransac_iterations, int) and self.ransac_iterations >= 10),
            ("ransac_rigidity_m", self.ransac_rigidity_m > 0.0),
            ("refine_iterations", isinstance(self.refine_iterations, int) and self.refine_iterations >= 1),
            ("huber_sigmas", self.huber_sigmas > 0.0),
            ("min_inliers", isinstance(self.min_inliers, int) and self.min_inliers >= 6),
            ("confident_inliers", isinstance(self.confident_inliers, int) and self.confident_inliers >= self.min_inliers),
            ("confident_translation_sigma_m", self.confident_translation_sigma_m > 0.0),
            ("confident_rotation_sigma_deg", self.confident_rotation_sigma_deg > 0.0),
            ("gravity_check_deg", 0.0 < self.gravity_check_deg <= 180.0),
        ])


@dataclass(frozen=True, kw_only=True)
class OdometryEstimate:
    """The odometry's answer for one frame."""

    pose: Pose | None
    """world_T_camera (world = the first tracked frame's optical frame); None when lost."""
    confidence: float
    """0..1: 1 for a well-constrained pose with many inliers; low when ill-conditioned or lost."""
    lost: bool
    """True when no pose could be estimated for this frame."""
    reason: str | None
    """Why the frame is lost or its confidence low, for people; None when all is well."""
    inliers: int
    """Feature matches consistent with the pose."""
    keyframe: bool
    """True when this frame became a keyframe."""


@dataclass
class _Features:
    """One frame's ORB features; the 3-D points are NaN where depth is missing or unreliable."""

    pixels: np.ndarray
    """Keypoint positions (u, v) [px], shape (N, 2), float64."""
    descriptors: np.ndarray
    """ORB descriptors, shape (N, 32), uint8."""
    sigmas_px: np.ndarray
    """Keypoint position noise [px], shape (N,)."""
    points_camera: np.ndarray
    """Back-projected keypoints [m] in the optical frame, shape (N, 3); NaN rows without depth."""


@dataclass
class _Keyframe:
    """A frame kept in the map: its pose and its features that have depth."""

    world_T_camera: np.ndarray
    """Pose, shape (4, 4) [m]."""
    descriptors: np.ndarray
    """ORB descriptors, shape (M, 32), uint8."""
    points_camera: np.ndarray
    """Their 3-D points [m] in this keyframe's optical frame, shape (M, 3)."""
    points_world: np.ndarray
    """The same points [m] in the world frame, shape (M, 3)."""


@dataclass
class _Solution:
    """A pose solved against the map, with the matches that support it."""

    camera_T_world: np.ndarray
    """Pose, shape (4, 4) [m]."""
    information: np.ndarray
    """6x6 information of (rotation [rad], translation [m]) in the camera frame."""
    current: np.ndarray
    """Feature index in the current frame of each match, shape (K,)."""
    keyframe_ids: np.ndarray
    """Keyframe of each match, shape (K,)."""
    keyframe_points: np.ndarray
    """Point index in that keyframe of each match, shape (K,)."""
    inliers: np.ndarray
    """Matches consistent with the pose, shape (K,), bool."""


class FrameOdometry:
    """Camera poses from RGB-D frames alone, against a map of keyframes (see the module docstring).

    Args:
        config: Settings; defaults to ``OdometryConfig()``.
    """

    def __init__(self, config: OdometryConfig | None = None):
        self.config = config or OdometryConfig()
        self._orb = cv2.ORB_create(nfeatures=self.config.feature_count, scaleFactor=1.2, nlevels=6,
                                   edgeThreshold=15, patchSize=15, fastThreshold=10)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.reset()

    def reset(self) -> None:
        """Forget the map and the motion; the next tracked frame defines the world frame again."""
        self._keyframes: list[_Keyframe] = []
        self._last_world_T_camera: np.ndarray | None = None
        self._last_t: float | None = None
        self._up_world: np.ndarray | None = None
        """Unit up vector in the world frame from the first frame's accelerometer, None without one."""
        self._rng = np.random.default_rng(0)
        """RANSAC samples; seeded so a run replays exactly."""
        self._velocity: np.ndarray | None = None
        """Last frame-to-frame motion previous_T_current, shape (4, 4), for the constant-velocity
        prediction; None until two consecutive frames were tracked."""

    def track(self, frame: Frame) -> OdometryEstimate:
        """Estimate world_T_camera of ``frame``; never raises on bad content, answers lost instead."""
        cfg = self.config
        if frame.color is None:
            return _lost("no colour image: features need texture, depth alone is not tracked")
        depth_m = frame.depth.astype(np.float32) * np.float32(frame.depth_scale)
        depth_m[(depth_m < cfg.min_depth_m) | (depth_m > cfg.max_depth_m)] = 0.0
        if not np.any(depth_m > 0.0):
            return _lost("no valid depth in the frame")
        k = _camera_matrix(frame)
        features = self._features(frame.color, depth_m, k, frame.intrinsics)
        if len(features.pixels) < cfg.min_inliers:
            return _lost(f"only {len(features.pixels)} features: too little texture")
        if not self._keyframes:
            return self._start(features, frame)
        if self._velocity is None:
            predicted, translation_sigma = self._last_world_T_camera, None
        else:
            predicted = self._last_world_T_camera @ self._velocity
            translation_sigma = 0.5 * cfg.acceleration_sigma_m_s2 * max(frame.t - self._last_t, 1e-3) ** 2
        solution = self._solve(features, k, self._local_keyframes(predicted), predicted, translation_sigma)
        if solution is None:
            solution = self._solve(features, k, list(range(len(self._keyframes))), predicted, translation_sigma)
            if solution is None:
                self._velocity = None
                return _lost("too few consistent feature matches to the map (relocalisation failed too)")
        world_T_camera = np.linalg.inv(solution.camera_T_world)
        inliers = int(np.count_nonzero(solution.inliers))
        confidence, reason = self._confidence(world_T_camera, inliers, solution.information, frame.accel)
        keyframe = self._wants_keyframe(world_T_camera, solution)
        if keyframe:
            self._add_keyframe(features, world_T_camera)
        self._velocity = np.linalg.inv(self._last_world_T_camera) @ world_T_camera
        self._last_world_T_camera = world_T_camera
        self._last_t = frame.t
        return OdometryEstimate(pose=_pose(world_T_camera), confidence=confidence, lost=False, reason=reason,
                                inliers=inliers, keyframe=keyframe)

    def _start(self, features: _Features, frame: Frame) -> OdometryEstimate:
        """First frame: it becomes the world frame and the first keyframe."""
        if np.count_nonzero(np.isfinite(features.points_camera[:, 0])) < self.config.min_inliers:
            return _lost("too few features with depth to start the map")
        self._up_world = None if frame.accel is None else frame.accel / np.linalg.norm(frame.accel)
        self._last_t = frame.t
        self._add_keyframe(features, np.eye(4))
        self._last_world_T_camera = np.eye(4)
        return OdometryEstimate(pose=_pose(np.eye(4)), confidence=1.0, lost=False, reason=None,
                                inliers=len(features.pixels), keyframe=True)

    def _features(self, color: np.ndarray, depth_m: np.ndarray, k: np.ndarray, intrinsics) -> _Features:
        """ORB features with pinhole (undistorted) pixel positions and their 3-D points."""
        keypoints, descriptors = self._orb.detectAndCompute(cv2.cvtColor(color, cv2.COLOR_RGB2GRAY), None)
        if descriptors is None:
            return _Features(np.empty((0, 2)), np.empty((0, 32), np.uint8), np.empty(0), np.empty((0, 3)))
        image_pixels = np.array([kp.pt for kp in keypoints], dtype=np.float64)
        pixels = image_pixels
        if intrinsics.has_distortion:
            # Depth is registered to the colour image, so both are sampled at the image pixel; only
            # the geometry uses the undistorted (pinhole) position.
            pixels = cv2.undistortPoints(image_pixels.reshape(-1, 1, 2), k, np.array(intrinsics.coeffs), P=k).reshape(-1, 2)
        octaves = np.array([kp.octave for kp in keypoints])
        sigmas = self.config.pixel_noise_px * 1.2 ** octaves
        return _Features(pixels, descriptors, sigmas, self._lift(image_pixels, pixels, depth_m, k))

    def _lift(self, image_pixels: np.ndarray, pixels: np.ndarray, depth_m: np.ndarray, k: np.ndarray) -> np.ndarray:
        """3-D points [m] of keypoints, shape (N, 3): NaN where the 3x3 depth is missing or spreads."""
        h, w = depth_m.shape
        u = np.clip(np.round(image_pixels[:, 0]).astype(int), 1, w - 2)
        v = np.clip(np.round(image_pixels[:, 1]).astype(int), 1, h - 2)
        patch = np.stack([depth_m[v + dv, u + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], axis=1)
        z = patch[:, 4].astype(np.float64)
        spread = patch.max(axis=1) - patch.min(axis=1)
        z[(patch.min(axis=1) <= 0.0) | (spread > self.config.depth_edge_share * z)] = np.nan
        x = (pixels[:, 0] - k[0, 2]) * z / k[0, 0]
        y = (pixels[:, 1] - k[1, 2]) * z / k[1, 1]
        return np.column_stack([x, y, z])

    def _local_keyframes(self, predicted: np.ndarray) -> list[int]:
        """Indices of the keyframes whose optical axes are nearest the predicted one's (the local map)."""
        poses = np.array([kf.world_T_camera for kf in self._keyframes])
        angles = np.arccos(np.clip(poses[:, :3, 2] @ predicted[:3, 2], -1.0, 1.0))
        distances = np.linalg.norm(poses[:, :3, 3] - predicted[:3, 3], axis=1)
        # A keyframe a metre away shares about as little of the view as one turned 30 degrees.
        score = angles + distances * np.radians(30.0)
        return list(np.argsort(score)[: self.config.local_keyframe_count])

    def _solve(self, features: _Features, k: np.ndarray, keyframe_ids: list[int], predicted: np.ndarray,
               translation_sigma: float | None) -> _Solution | None:
        """Pose from matches to the given keyframes, or None when too few matches agree."""
        cfg = self.config
        current, keyframe_of_match, keyframe_points = [], [], []
        for kf_id in keyframe_ids:
            pairs = self._matcher.knnMatch(features.descriptors, self._keyframes[kf_id].descriptors, k=2)
            good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < cfg.ratio_test * p[1].distance]
            current += [m.queryIdx for m in good]
            keyframe_points += [m.trainIdx for m in good]
            keyframe_of_match += [kf_id] * len(good)
        if len(current) < cfg.min_inliers:
            return None
        current, keyframe_of_match, keyframe_points = map(np.array, (current, keyframe_of_match, keyframe_points))
        world = np.array([self._keyframes[i].points_world[j] for i, j in zip(keyframe_of_match, keyframe_points)])
        camera_T_world = self._ransac(world, features, current, k, np.linalg.inv(predicted))
        if camera_T_world is None:
            return None
        prior = None if translation_sigma is None else (np.linalg.inv(predicted), translation_sigma)
        camera_T_world, inliers, information = self._refine(camera_T_world, world, features, current, k, prior)
        if np.count_nonzero(inliers) < cfg.min_inliers:
            return None
        return _Solution(camera_T_world, information, current, keyframe_of_match, keyframe_points, inliers)

    def _inliers(self, camera_T_world: np.ndarray, world: np.ndarray, features: _Features, current: np.ndarray,
                 k: np.ndarray) -> np.ndarray:
        """Inlier masks of the matches under one or several poses camera_T_world, shape (..., 4, 4):
        reprojected within ``ransac_reprojection_px`` and, where the frame has depth, within
        ``3 * huber_sigmas`` depth sigmas. Shape (..., K), bool."""
        cfg = self.config
        p = np.einsum("...ij,kj->...ki", camera_T_world[..., :3, :3], world) + camera_T_world[..., None, :3, 3]
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = k[0, 0] * p[..., 0] / z + k[0, 2]
            v = k[1, 1] * p[..., 1] / z + k[1, 2]
            pixel_error = np.hypot(u - features.pixels[current, 0], v - features.pixels[current, 1])
            depth = features.points_camera[current, 2]
            depth_error = np.abs(z - depth) / (cfg.depth_noise_per_m2 * z ** 2)
        return (z > cfg.min_depth_m * 0.5) & (pixel_error < cfg.ransac_reprojection_px) & \
            (np.isnan(depth) | (depth_error < 3.0 * cfg.huber_sigmas))

    def _ransac(self, world: np.ndarray, features: _Features, current: np.ndarray, k: np.ndarray,
                predicted_camera_T_world: np.ndarray) -> np.ndarray | None:
        """camera_T_world of the best rigid fit (Kabsch) of three map points onto the frame's own 3-D
        points, scored by ``_inliers``; the prediction competes as one more hypothesis. None when no
        hypothesis reaches ``min_inliers``. With depth on both sides there is none of PnP's
        ambiguity on planar scenes such as a floor."""
        cfg = self.config
        hypotheses = [predicted_camera_T_world[None]]
        camera = features.points_camera[current]
        with_depth = np.flatnonzero(np.isfinite(camera[:, 2]))
        if len(with_depth) >= 3:
            samples = with_depth[self._rng.integers(0, len(with_depth), size=(cfg.ransac_iterations, 3))]
            a, b = world[samples], camera[samples]
            # Rigid motion keeps the three pairwise distances: drop samples that break them.
            pair_change = np.abs(np.linalg.norm(a - np.roll(a, 1, axis=1), axis=2) - np.linalg.norm(b - np.roll(b, 1, axis=1), axis=2))
            spread = np.linalg.norm(a - np.roll(a, 1, axis=1), axis=2).min(axis=1)
            keep = (pair_change.max(axis=1) < cfg.ransac_rigidity_m) & (spread > 2.0 * cfg.ransac_rigidity_m)
            a, b = a[keep], b[keep]
            a_mean, b_mean = a.mean(axis=1, keepdims=True), b.mean(axis=1, keepdims=True)
            u, _, vt = np.linalg.svd(np.einsum("hki,hkj->hij", a - a_mean, b - b_mean))
            reflection = np.sign(np.linalg.det(np.einsum("hji,hkj->hik", vt, u)))
            vt[:, 2] *= reflection[:, None]
            rotation = np.einsum("hji,hkj->hik", vt, u)
            fits = np.tile(np.eye(4), (len(a), 1, 1))
            fits[:, :3, :3] = rotation
            fits[:, :3, 3] = b_mean[:, 0] - np.einsum("hij,hj->hi", rotation, a_mean[:, 0])
            hypotheses.append(fits)
        hypotheses = np.concatenate(hypotheses)
        counts = self._inliers(hypotheses, world, features, current, k).sum(axis=1)
        best = int(np.argmax(counts))
        return hypotheses[best] if counts[best] >= cfg.min_inliers else None

    def _refine(self, camera_T_world, world, features, current, k, prior=None):
        """Gauss-Newton on reprojection [px] and depth [m] residuals, each over its own sigma, Huber
        weighted, over the inliers of each iterate, plus the motion prior (predicted camera_T_world,
        translation sigma [m]) when given: (camera_T_world, inlier mask over the matches, 6x6
        information matrix of (rotation [rad], translation [m]) in the camera frame, without the prior)."""
        cfg = self.config
        fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
        pixels = features.pixels[current]
        sigma_px = features.sigmas_px[current]
        depth = features.points_camera[current, 2]
        has_depth = np.isfinite(depth)
        information = np.zeros((6, 6))
        inlier = np.zeros(len(current), dtype=bool)
        res = weight = np.empty(0)
        for _ in range(cfg.refine_iterations):
            inlier = self._inliers(camera_T_world, world, features, current, k)
            if np.count_nonzero(inlier) < 3:
                break
            p = world[inlier] @ camera_T_world[:3, :3].T + camera_T_world[:3, 3]
            z = p[:, 2]
            sigma = sigma_px[inlier]
            r_u = (fx * p[:, 0] / z + cx - pixels[inlier, 0]) / sigma
            r_v = (fy * p[:, 1] / z + cy - pixels[inlier, 1]) / sigma
            use_z = has_depth[inlier]
            sigma_z = cfg.depth_noise_per_m2 * z[use_z] ** 2
            r_z = (z[use_z] - depth[inlier][use_z]) / sigma_z
            # d p / d (omega, v) for a left perturbation camera_T_world <- exp(omega, v) camera_T_world.
            dp = np.zeros((len(p), 3, 6))
            dp[:, 0, 1], dp[:, 0, 2] = p[:, 2], -p[:, 1]
            dp[:, 1, 0], dp[:, 1, 2] = -p[:, 2], p[:, 0]
            dp[:, 2, 0], dp[:, 2, 1] = p[:, 1], -p[:, 0]
            dp[:, :, 3:] = np.eye(3)
            j_u = (fx / z)[:, None] * (dp[:, 0] - (p[:, 0] / z)[:, None] * dp[:, 2]) / sigma[:, None]
            j_v = (fy / z)[:, None] * (dp[:, 1] - (p[:, 1] / z)[:, None] * dp[:, 2]) / sigma[:, None]
            j_z = dp[use_z, 2] / sigma_z[:, None]
            jac = np.concatenate([j_u, j_v, j_z])
            res = np.concatenate([r_u, r_v, r_z])
            weight = np.minimum(1.0, cfg.huber_sigmas / np.maximum(np.abs(res), 1e-12))
            information = jac.T @ (jac * weight[:, None])
            gradient = jac.T @ (weight * res)
            hessian = information.copy()
            if prior is not None:
                # The camera-frame offset from the prediction; its Jacobian under the left
                # perturbation is about the identity on the translation.
                predicted_camera_T_world, translation_sigma = prior
                offset = (camera_T_world @ np.linalg.inv(predicted_camera_T_world))[:3, 3]
                hessian[3:, 3:] += np.eye(3) / translation_sigma ** 2
                gradient[3:] += offset / translation_sigma ** 2
            step = np.linalg.lstsq(hessian, -gradient, rcond=None)[0]
            camera_T_world = _exp_se3(step) @ camera_T_world
            if np.linalg.norm(step) < 1e-7:
                break
        if len(res) > 6:
            # Residuals larger than the noise model says (blur, soft corners, depth bias) widen the
            # covariance by their a-posteriori variance factor; smaller ones never narrow it.
            variance_factor = float(np.sum(weight * res ** 2) / (len(res) - 6))
            information = information / max(1.0, variance_factor)
        return camera_T_world, inlier, information

    def _confidence(self, world_T_camera, inliers, information, accel) -> tuple[float, str | None]:
        cfg = self.config
        reasons = []
        confidence = min(1.0, inliers / cfg.confident_inliers)
        if confidence < 1.0:
            reasons.append(f"only {inliers} inliers")
        if np.linalg.eigvalsh(information)[0] <= 1e-9:
            return 0.0, "the pose is unconstrained by the matched features"
        covariance = np.linalg.inv(information)
        rotation_sigma = np.degrees(np.sqrt(np.linalg.eigvalsh(covariance[:3, :3])[-1]))
        translation_sigma = np.sqrt(np.linalg.eigvalsh(covariance[3:, 3:])[-1])
        conditioning = min(1.0, cfg.confident_translation_sigma_m / translation_sigma,
                           cfg.confident_rotation_sigma_deg / rotation_sigma)
        if conditioning < 1.0:
            reasons.append(f"ill-conditioned (1-sigma {translation_sigma * 100:.1f} cm, {rotation_sigma:.2f} deg)")
        confidence *= conditioning
        if accel is not None and self._up_world is not None:
            up_camera = world_T_camera[:3, :3].T @ self._up_world
            angle = np.degrees(np.arccos(np.clip(up_camera @ accel / np.linalg.norm(accel), -1.0, 1.0)))
            if angle > cfg.gravity_check_deg:
                confidence *= 0.5
                reasons.append(f"up direction {angle:.0f} deg from the accelerometer's")
        return float(confidence), "; ".join(reasons) or None

    def _wants_keyframe(self, world_T_camera: np.ndarray, solution: _Solution) -> bool:
        cfg = self.config
        per_keyframe = np.bincount(solution.keyframe_ids[solution.inliers], minlength=len(self._keyframes))
        best = self._keyframes[int(np.argmax(per_keyframe))]
        if per_keyframe.max() < cfg.keyframe_min_inliers:
            return True
        if np.linalg.norm(best.world_T_camera[:3, 3] - world_T_camera[:3, 3]) > cfg.keyframe_translation_m:
            return True
        nearest = max(kf.world_T_camera[:3, 2] @ world_T_camera[:3, 2] for kf in self._keyframes)
        return nearest < np.cos(np.radians(cfg.keyframe_rotation_deg))

    def _add_keyframe(self, features: _Features, world_T_camera: np.ndarray) -> None:
        has_depth = np.isfinite(features.points_camera[:, 2])
        points = features.points_camera[has_depth]
        self._keyframes.append(_Keyframe(world_T_camera.copy(), features.descriptors[has_depth], points,
                                         points @ world_T_camera[:3, :3].T + world_T_camera[:3, 3]))


def _camera_matrix(frame: Frame) -> np.ndarray:
    intr = frame.intrinsics
    return np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])


def _exp_se3(twist: np.ndarray) -> np.ndarray:
    """4x4 transform of a twist (omega [rad], v [m]), shape (6,)."""
    transform = np.eye(4)
    transform[:3, :3] = cv2.Rodrigues(twist[:3])[0]
    transform[:3, 3] = twist[3:]
    return transform


def _pose(world_T_camera: np.ndarray) -> Pose:
    return Pose(position=world_T_camera[:3, 3].copy(), orientation_wxyz=quaternion_wxyz_from_matrix(world_T_camera[:3, :3]))


def _lost(reason: str) -> OdometryEstimate:
    return OdometryEstimate(pose=None, confidence=0.0, lost=True, reason=reason, inliers=0, keyframe=False)
