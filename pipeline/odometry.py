"""RGB-D visual odometry from the frames themselves (``--tracking odometry``).

Each frame's ORB features are lifted to 3-D with its depth and matched against a small local map:
the keyframes whose viewing direction is nearest the predicted pose. A RANSAC of three-point rigid
fits on those matches gives the pose; a Gauss-Newton refinement polishes it on the features'
reprojection and depth residuals, point-to-plane residuals of a depth grid against the keyframe
(ICP), a constant-velocity prior and the accelerometer's up direction; the covariance of that
refinement gives the confidence. Without colour or texture the depth terms carry the pose alone,
and where they cannot (a flat floor leaves the in-plane motion free) the confidence says so.
Because old keyframes stay in the map, a camera that comes back to a view it has seen is measured
against the old keyframe again instead of against a chain of new ones, so the error stops compounding.
Each new keyframe is tied by its feature matches to the keyframes it was tracked against and to
older ones of similar views, and the newest keyframes' poses are then re-optimised together on
those matches, their depth grids and the accelerometer (``_odometry_solver.adjust_window``).

World frame: the optical frame (x right, y down, z forward) of the first frame that could be tracked
after construction or ``reset()``; ``OdometryEstimate.pose`` is world_T_camera in that frame.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ._odometry_photometric import IntensityLevel, intensity_level, pyramid_level, select_points
from ._odometry_solver import DepthGrid, Edge, Keyframe, NoiseModel, adjust_window, exp_se3, grid_pairs, skew
from .errors import check_ranges
from .frame import Frame, Pose
from .geometry import quaternion_wxyz_from_matrix


@dataclass(frozen=True, kw_only=True)
class OdometryConfig:
    """Settings of ``FrameOdometry``. Defaults suit 320x240 to 640x480 RGB-D at 10-30 Hz."""

    feature_count: int = 1000
    """ORB features detected per frame."""
    fast_threshold: int = 10
    """FAST corner threshold of the ORB detector [grey levels of 255]."""
    weak_texture_fast_threshold: int = 4
    """Threshold of a second detection when the first finds fewer than a quarter of
    ``feature_count`` [grey levels]: faint floor texture still gives corners, noisier ones."""
    ratio_test: float = 0.8
    """A match is kept when its Hamming distance is below this share of the second best's."""
    local_keyframe_count: int = 5
    """Keyframes matched every frame: those nearest the predicted pose in viewing direction."""
    relocalisation_keyframe_count: int = 20
    """Further keyframes (next nearest) tried when the local ones give no pose."""
    keyframe_limit: int = 200
    """Keyframes kept; beyond it the oldest is dropped (about 100 kB each: descriptors, points, grid)."""
    keyframe_min_inliers: int = 150
    """A frame becomes a keyframe when its inliers to the best-matching keyframe fall below this."""
    keyframe_rotation_deg: float = 10.0
    """... or when the camera has turned more than this from every keyframe [deg]."""
    keyframe_translation_m: float = 0.1
    """... or when it is farther than this from every keyframe [m]."""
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
    speed_sigma_m_s: float = 1.0
    """1-sigma of the camera's speed [m/s] where no velocity is known yet (after the first or a
    lost frame): the prior then pulls toward standing still, with this times the frame interval."""
    ransac_reprojection_px: float = 3.0
    """Inlier threshold on the reprojection error [px], in RANSAC and the refinement."""
    ransac_iterations: int = 200
    """RANSAC hypotheses (three-point rigid fits) per frame."""
    ransac_rigidity_m: float = 0.03
    """A RANSAC sample is dropped when a distance between its three points changes by more than
    this from map to frame [m]; its points must also lie twice this apart."""
    icp_grid_columns: int = 80
    """Columns of the subsampled depth grid that the ICP terms use (rows in proportion)."""
    icp_weight: float = 0.1
    """Weight of each ICP residual against a feature residual: neighbouring depth pixels share
    their errors (Kinect/D4xx depth is correlated and biased across the image), so they count less."""
    icp_max_distance_m: float = 0.05
    """Associated depth points farther apart than this are no ICP pair [m]."""
    icp_min_points: int = 300
    """Fewer ICP pairs than this and depth alone gives no pose."""
    depth_only_confidence: float = 0.5
    """Upper bound of the confidence of a pose from depth alone (no colour or too little texture):
    nothing checks the depth geometry's own biases then."""
    refine_iterations: int = 8
    """Gauss-Newton iterations of the pose refinement."""
    huber_sigmas: float = 2.0
    """Residuals beyond this many sigmas are down-weighted (Huber) in the refinement."""
    min_inliers: int = 15
    """Fewer feature inliers than this and the features give no pose."""
    confident_inliers: int = 80
    """Inliers at which the inlier count no longer lowers confidence."""
    confident_translation_sigma_m: float = 0.002
    """Predicted 1-sigma translation uncertainty [m] at which confidence starts to drop."""
    confident_rotation_sigma_deg: float = 0.15
    """Predicted 1-sigma rotation uncertainty [deg] at which confidence starts to drop."""
    gravity_check_deg: float = 20.0
    """Poses whose up direction and the accelerometer's disagree by more than this [deg] are
    rejected in RANSAC, and a final pose beyond it gets a quarter of its confidence and never
    becomes a keyframe (the motion's own acceleration and sensor tilt stay well inside it)."""
    gravity_sigma_deg: float = 5.0
    """1-sigma of the accelerometer's up direction [deg] (sensor noise plus the motion's own
    acceleration) as a residual of the refinement; it settles pitch and roll where features don't."""
    window_keyframes: int = 4
    """Newest keyframes whose poses are re-optimised together whenever a keyframe is added (0: none),
    on their mutual feature matches, depth grids and accelerometer up; older keyframes they
    matched hold them in place."""
    loop_keyframe_count: int = 5
    """A new keyframe is also matched against this many further keyframes of the nearest views
    (beyond those its frame was tracked against); matches a RANSAC pose confirms tie them in the
    adjustment."""
    window_iterations: int = 3
    """Gauss-Newton iterations of that adjustment."""
    window_photometric_weight: float = 0.1
    """Weight of each photometric residual of the keyframe adjustment (grey values of a keyframe's
    best-matched older keyframe's points against its own image, in robust sigmas) against a feature
    residual (0: none). Neighbouring pixels of a pyramid level share their blur and interpolation
    errors, so like the ICP residuals (``icp_weight``) they count a tenth."""
    photometric_columns: int = 160
    """Width [px] that the photometric terms' pyramid level keeps at least (the image is halved
    while it stays this wide): coarse enough that blur and a pixel of misregistration between
    colour and depth stay within a level pixel, fine enough to keep the texture."""
    photometric_min_gradient: float = 8.0
    """Keyframe pixels with a weaker intensity gradient than this [grey levels per level pixel] are
    not used: on flat shading the residual says nothing about the motion but still carries noise."""
    photometric_max_points: int = 3000
    """Most keyframe pixels used by the photometric terms (thinned evenly beyond it), for speed."""
    keyframe_min_confidence: float = 0.2
    """Frames less confident than this become keyframes only when the map is about to be lost
    (fewer than twice ``min_inliers`` to every keyframe): a badly placed keyframe passes its error
    on to every later frame."""

    def __post_init__(self):
        check_ranges("odometry", self, [
            ("feature_count", isinstance(self.feature_count, int) and self.feature_count >= 50),
            ("fast_threshold", isinstance(self.fast_threshold, int) and 1 <= self.fast_threshold <= 100),
            ("weak_texture_fast_threshold", isinstance(self.weak_texture_fast_threshold, int)
             and 1 <= self.weak_texture_fast_threshold <= self.fast_threshold),
            ("ratio_test", 0.0 < self.ratio_test <= 1.0),
            ("local_keyframe_count", isinstance(self.local_keyframe_count, int) and self.local_keyframe_count >= 1),
            ("relocalisation_keyframe_count", isinstance(self.relocalisation_keyframe_count, int)
             and self.relocalisation_keyframe_count >= 0),
            ("keyframe_limit", isinstance(self.keyframe_limit, int) and self.keyframe_limit >= 2),
            ("keyframe_min_inliers", isinstance(self.keyframe_min_inliers, int) and self.keyframe_min_inliers >= 1),
            ("keyframe_rotation_deg", 0.0 < self.keyframe_rotation_deg < 90.0),
            ("keyframe_translation_m", self.keyframe_translation_m > 0.0),
            ("min_depth_m", self.min_depth_m > 0.0),
            ("max_depth_m", self.max_depth_m > self.min_depth_m),
            ("depth_edge_share", self.depth_edge_share > 0.0),
            ("depth_noise_per_m2", self.depth_noise_per_m2 > 0.0),
            ("pixel_noise_px", self.pixel_noise_px > 0.0),
            ("acceleration_sigma_m_s2", self.acceleration_sigma_m_s2 > 0.0),
            ("speed_sigma_m_s", self.speed_sigma_m_s > 0.0),
            ("ransac_reprojection_px", self.ransac_reprojection_px > 0.0),
            ("ransac_iterations", isinstance(self.ransac_iterations, int) and self.ransac_iterations >= 10),
            ("ransac_rigidity_m", self.ransac_rigidity_m > 0.0),
            ("icp_grid_columns", isinstance(self.icp_grid_columns, int) and self.icp_grid_columns >= 8),
            ("icp_weight", self.icp_weight >= 0.0),
            ("icp_max_distance_m", self.icp_max_distance_m > 0.0),
            ("icp_min_points", isinstance(self.icp_min_points, int) and self.icp_min_points >= 6),
            ("depth_only_confidence", 0.0 <= self.depth_only_confidence <= 1.0),
            ("refine_iterations", isinstance(self.refine_iterations, int) and self.refine_iterations >= 1),
            ("huber_sigmas", self.huber_sigmas > 0.0),
            ("min_inliers", isinstance(self.min_inliers, int) and self.min_inliers >= 6),
            ("confident_inliers", isinstance(self.confident_inliers, int)
             and self.confident_inliers >= self.min_inliers),
            ("confident_translation_sigma_m", self.confident_translation_sigma_m > 0.0),
            ("confident_rotation_sigma_deg", self.confident_rotation_sigma_deg > 0.0),
            ("gravity_check_deg", 0.0 < self.gravity_check_deg <= 180.0),
            ("gravity_sigma_deg", self.gravity_sigma_deg > 0.0),
            ("keyframe_min_confidence", 0.0 <= self.keyframe_min_confidence <= 1.0),
            ("window_keyframes", isinstance(self.window_keyframes, int) and self.window_keyframes >= 0),
            ("loop_keyframe_count", isinstance(self.loop_keyframe_count, int) and self.loop_keyframe_count >= 0),
            ("window_iterations", isinstance(self.window_iterations, int) and self.window_iterations >= 1),
            ("window_photometric_weight", self.window_photometric_weight >= 0.0),
            ("photometric_columns", isinstance(self.photometric_columns, int) and self.photometric_columns >= 16),
            ("photometric_min_gradient", self.photometric_min_gradient > 0.0),
            ("photometric_max_points", isinstance(self.photometric_max_points, int)
             and self.photometric_max_points >= 8),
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
    """Feature matches consistent with the pose (0 for a pose from depth alone)."""
    keyframe: bool
    """True when this frame became a keyframe."""


@dataclass
class _Features:
    """One frame's ORB features; the 3-D points are NaN where depth is missing or unreliable."""

    pixels: np.ndarray
    """Pinhole (undistorted) keypoint positions (u, v) [px], shape (N, 2), float64."""
    descriptors: np.ndarray
    """ORB descriptors, shape (N, 32), uint8."""
    sigmas_px: np.ndarray
    """Keypoint position noise [px], shape (N,)."""
    points_camera: np.ndarray
    """Back-projected keypoints [m] in the optical frame, shape (N, 3); NaN rows without depth."""


@dataclass
class _Solution:
    """A pose solved against the map, with what supports it."""

    camera_T_world: np.ndarray
    """Pose, shape (4, 4) [m]."""
    information: np.ndarray
    """6x6 information of (rotation [rad], translation [m]) in the camera frame, from the
    features and the depth grid (not from the motion prior or the accelerometer)."""
    feature_inliers: int
    """Feature matches consistent with the pose."""
    best_keyframe_inliers: int
    """Of those, the most that any one keyframe holds."""
    icp_pairs: int
    """Depth grid points associated with the keyframe's."""
    matches: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    """Inlier feature matches (this frame's feature index, keyframe index, that keyframe's feature
    index), shape (I,) each; None for a pose from depth alone."""


class FrameOdometry:
    """Camera poses from RGB-D frames alone, against a map of keyframes (see the module docstring).

    Args:
        config: Settings; defaults to ``OdometryConfig()``.
    """

    def __init__(self, config: OdometryConfig | None = None):
        self.config = config or OdometryConfig()
        self._orb = cv2.ORB_create(nfeatures=self.config.feature_count, scaleFactor=1.2, nlevels=6,
                                   edgeThreshold=15, patchSize=15, fastThreshold=self.config.fast_threshold)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._undistortion_maps: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        """cv2.remap maps from distorted to pinhole images, per intrinsics."""
        self.reset()

    def reset(self) -> None:
        """Forget the map and the motion; the next tracked frame defines the world frame again."""
        self._keyframes: list[Keyframe] = []
        self._last_world_T_camera: np.ndarray | None = None
        self._last_t: float | None = None
        self._velocity: np.ndarray | None = None
        """Last frame-to-frame motion previous_T_current, shape (4, 4), for the constant-velocity
        prediction; None until two consecutive frames were tracked with confidence."""
        self._up_sum = np.zeros(3)
        """Sum of the unit accelerometer readings of tracked frames turned into the world frame: its
        direction is up in the world frame, averaged over the motion's own accelerations."""
        self._rng = np.random.default_rng(0)
        """RANSAC samples; seeded so a run replays exactly."""

    def track(self, frame: Frame) -> OdometryEstimate:
        """Estimate world_T_camera of ``frame``; never raises on bad content, answers lost instead."""
        cfg = self.config
        depth_m = frame.depth.astype(np.float32) * np.float32(frame.depth_scale)
        depth_m[(depth_m < cfg.min_depth_m) | (depth_m > cfg.max_depth_m)] = 0.0
        if not np.any(depth_m > 0.0):
            return _lost("no valid depth in the frame")
        k = _camera_matrix(frame)
        grid = self._depth_grid(depth_m, k, frame.intrinsics)
        grey = None if frame.color is None else cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY)
        if grey is None:
            features, why_no_features = _no_features(), "no colour image"
        else:
            features = self._features(grey, depth_m, k, frame.intrinsics)
            why_no_features = f"only {len(features.pixels)} features (too little texture)"
        if not self._keyframes:
            return self._start(features, grid, grey, depth_m, frame)
        dt = max(frame.t - self._last_t, 1e-3)
        if self._velocity is None:
            predicted, translation_sigma = self._last_world_T_camera, cfg.speed_sigma_m_s * dt
        else:
            predicted = self._last_world_T_camera @ self._velocity
            translation_sigma = 0.5 * cfg.acceleration_sigma_m_s2 * dt ** 2
        up_camera = self._up_camera(frame.accel)
        nearest = self._nearest_keyframes(predicted)
        solution, depth_only = None, False
        if len(features.pixels) >= cfg.min_inliers:
            why_no_features = "too few consistent feature matches to the map"
            local, further = cfg.local_keyframe_count, cfg.local_keyframe_count + cfg.relocalisation_keyframe_count
            for candidates in (nearest[:local], nearest[local:further]):
                solution = self._solve_features(features, grid, k, candidates, predicted, translation_sigma, up_camera)
                if solution is not None or not candidates:
                    break
        if solution is None:
            depth_only = True
            solution = self._refine(np.linalg.inv(predicted), None, grid, self._keyframes[nearest[0]], k,
                                    predicted, translation_sigma, up_camera)
            if solution.icp_pairs < cfg.icp_min_points:
                self._velocity = None
                return _lost(f"{why_no_features} and too little depth overlap with the map")
        confidence, reasons, gravity_agrees = self._confidence(solution, up_camera)
        if depth_only:
            confidence = min(confidence, cfg.depth_only_confidence)
            reasons.insert(0, f"{why_no_features}: depth alone")
        world_T_camera = np.linalg.inv(solution.camera_T_world)
        keyframe = gravity_agrees and self._wants_keyframe(world_T_camera, solution, confidence, depth_only)
        if keyframe:
            world_T_camera = self._add_keyframe(features, grid, grey, depth_m, world_T_camera, frame, solution)
        if gravity_agrees:
            self._accumulate_up(world_T_camera, frame.accel)
        # A doubtful pose makes a doubtful velocity: the next frame then assumes standing still.
        trusted = confidence >= cfg.keyframe_min_confidence
        self._velocity = np.linalg.inv(self._last_world_T_camera) @ world_T_camera if trusted else None
        self._last_world_T_camera = world_T_camera
        self._last_t = frame.t
        return OdometryEstimate(pose=_pose(world_T_camera), confidence=float(confidence), lost=False,
                                reason="; ".join(reasons) or None, inliers=solution.feature_inliers, keyframe=keyframe)

    def _start(self, features: _Features, grid: DepthGrid, grey: np.ndarray | None, depth_m: np.ndarray,
               frame: Frame) -> OdometryEstimate:
        """First frame: it becomes the world frame and the first keyframe."""
        if np.count_nonzero(np.isfinite(grid.points[..., 2])) < self.config.icp_min_points:
            return _lost("too little depth to start the map")
        self._add_keyframe(features, grid, grey, depth_m, np.eye(4), frame, None)
        self._accumulate_up(np.eye(4), frame.accel)
        self._last_world_T_camera = np.eye(4)
        self._last_t = frame.t
        with_depth = int(np.count_nonzero(np.isfinite(features.points_camera[:, 2])))
        reason = None if with_depth >= self.config.min_inliers else \
            f"map started from depth alone ({with_depth} features)"
        return OdometryEstimate(pose=_pose(np.eye(4)), confidence=1.0, lost=False, reason=reason,
                                inliers=with_depth, keyframe=True)

    def _features(self, grey: np.ndarray, depth_m: np.ndarray, k: np.ndarray, intrinsics) -> _Features:
        """ORB features of the grey image (H, W) uint8 with pinhole (undistorted) pixel positions and
        their 3-D points."""
        self._orb.setFastThreshold(self.config.fast_threshold)
        keypoints, descriptors = self._orb.detectAndCompute(grey, None)
        if len(keypoints) < self.config.feature_count // 4:
            self._orb.setFastThreshold(self.config.weak_texture_fast_threshold)
            keypoints, descriptors = self._orb.detectAndCompute(grey, None)
        if descriptors is None:
            return _no_features()
        image_pixels = np.array([kp.pt for kp in keypoints], dtype=np.float64)
        fine = np.flatnonzero(np.array([kp.octave for kp in keypoints]) <= 1)
        if len(fine):
            refined = cv2.cornerSubPix(grey, image_pixels[fine].astype(np.float32).reshape(-1, 1, 2), (2, 2), (-1, -1),
                                       (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 10, 0.01)).reshape(-1, 2)
            moved = np.linalg.norm(refined - image_pixels[fine], axis=1) < 1.0
            image_pixels[fine[moved]] = refined[moved]
        pixels = _undistorted(image_pixels, k, intrinsics)
        sigmas = self.config.pixel_noise_px * 1.2 ** np.array([kp.octave for kp in keypoints])
        return _Features(pixels, descriptors, sigmas, self._lift(image_pixels, pixels, depth_m, k))

    def _lift(self, image_pixels: np.ndarray, pixels: np.ndarray, depth_m: np.ndarray, k: np.ndarray) -> np.ndarray:
        """3-D points [m] of keypoints, shape (N, 3): NaN where the 3x3 depth is missing or spreads.
        Depth is registered to the colour image, so it is sampled at the image pixel; the geometry
        uses the pinhole position."""
        h, w = depth_m.shape
        u = np.clip(np.round(image_pixels[:, 0]).astype(int), 1, w - 2)
        v = np.clip(np.round(image_pixels[:, 1]).astype(int), 1, h - 2)
        patch = np.stack([depth_m[v + dv, u + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], axis=1)
        z = patch[:, 4].astype(np.float64)
        spread = patch.max(axis=1) - patch.min(axis=1)
        z[(patch.min(axis=1) <= 0.0) | (spread > self.config.depth_edge_share * z)] = np.nan
        return np.column_stack([(pixels[:, 0] - k[0, 2]) * z / k[0, 0], (pixels[:, 1] - k[1, 2]) * z / k[1, 1], z])

    def _intensity_level(self, grey: np.ndarray, depth_m: np.ndarray, k: np.ndarray, intrinsics) -> IntensityLevel:
        """The photometric terms' pyramid level of the frame, from images made pinhole first when the
        intrinsics carry distortion (the terms project with the pinhole model)."""
        if intrinsics.has_distortion:
            key = (intrinsics.width, intrinsics.height, intrinsics.coeffs, tuple(k.ravel()))
            if key not in self._undistortion_maps:
                self._undistortion_maps[key] = cv2.initUndistortRectifyMap(
                    k, np.array(intrinsics.coeffs), None, k, (intrinsics.width, intrinsics.height), cv2.CV_32FC1)
            map_u, map_v = self._undistortion_maps[key]
            grey = cv2.remap(grey, map_u, map_v, cv2.INTER_LINEAR)
            # Depth is not interpolated: across an edge that would invent surfaces in between.
            depth_m = cv2.remap(depth_m, map_u, map_v, cv2.INTER_NEAREST)
        level = pyramid_level(self.config.photometric_columns, intrinsics.width)
        return intensity_level(grey, depth_m, k, level)

    def _depth_grid(self, depth_m: np.ndarray, k: np.ndarray, intrinsics) -> DepthGrid:
        """Points and normals of every ``stride``-th pixel; normals from the neighbouring nodes,
        undefined across depth jumps (occluding edges)."""
        h, w = depth_m.shape
        stride = max(1, w // self.config.icp_grid_columns)
        v, u = np.mgrid[stride // 2:h:stride, stride // 2:w:stride]
        z = depth_m[v, u].astype(np.float64)
        z[z <= 0.0] = np.nan
        nodes = np.column_stack([u.ravel(), v.ravel()]).astype(np.float64)
        pinhole = _undistorted(nodes, k, intrinsics).reshape(*u.shape, 2)
        points = np.stack([(pinhole[..., 0] - k[0, 2]) * z / k[0, 0],
                           (pinhole[..., 1] - k[1, 2]) * z / k[1, 1], z], axis=-1)
        across = np.zeros_like(points)
        down = np.zeros_like(points)
        across[:, 1:-1] = points[:, 2:] - points[:, :-2]
        down[1:-1] = points[2:] - points[:-2]
        cross = np.cross(across, down)
        jump = np.maximum(np.abs(across[..., 2]), np.abs(down[..., 2])) > 2.0 * self.config.icp_max_distance_m
        valid = np.all(np.isfinite(cross), axis=-1) & ~jump
        cross[~valid] = 0.0
        # Sum the cross products over 7x7 nodes: depth noise on 2-node baselines tilts single
        # normals by degrees, and those random tilts would make a plain floor look like it fixes
        # the in-plane motion.
        summed = cv2.boxFilter(cross.astype(np.float32), -1, (7, 7), normalize=False).astype(np.float64)
        length = np.linalg.norm(summed, axis=-1, keepdims=True)
        normals = np.where(valid[..., None] & (length > 0.0), summed / np.maximum(length, 1e-12), np.nan)
        normals = np.where((np.sum(normals * points, axis=-1) > 0.0)[..., None], -normals, normals)
        return DepthGrid(points.astype(np.float32), normals.astype(np.float32), stride)

    def _nearest_keyframes(self, predicted: np.ndarray) -> list[int]:
        """Keyframe indices, nearest the predicted pose first (viewing direction and position)."""
        poses = np.array([kf.world_T_camera for kf in self._keyframes])
        angles = np.arccos(np.clip(poses[:, :3, 2] @ predicted[:3, 2], -1.0, 1.0))
        distances = np.linalg.norm(poses[:, :3, 3] - predicted[:3, 3], axis=1)
        # A keyframe a metre away shares about as little of the view as one turned 30 degrees.
        return list(np.argsort(angles + distances * np.radians(30.0)))

    def _solve_features(self, features, grid, k, keyframe_ids, predicted, translation_sigma,
                        up_camera) -> _Solution | None:
        """Pose from feature matches to the given keyframes (plus ICP against the one with the most
        RANSAC inliers), or None when too few matches agree."""
        cfg = self.config
        current, keyframe_of_match, theirs, world = [], [], [], []
        for kf_id in keyframe_ids:
            kf = self._keyframes[kf_id]
            if len(kf.descriptors) < 2:
                continue
            pairs = self._matcher.knnMatch(features.descriptors, kf.descriptors, k=2)
            good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < cfg.ratio_test * p[1].distance]
            current += [m.queryIdx for m in good]
            keyframe_of_match += [kf_id] * len(good)
            theirs += [m.trainIdx for m in good]
            world.append(kf.points_world[theirs[len(theirs) - len(good):]])
        if len(current) < cfg.min_inliers:
            return None
        matches = (np.array(current), np.concatenate(world))
        camera_T_world = self._ransac(features, matches, k, np.linalg.inv(predicted), up_camera)
        if camera_T_world is None:
            return None
        keyframe_of_match = np.array(keyframe_of_match)
        per_keyframe = np.bincount(keyframe_of_match[self._inliers(camera_T_world, features, matches, k)])
        icp_keyframe = self._keyframes[int(np.argmax(per_keyframe))]
        solution = self._refine(camera_T_world, (features, matches), grid, icp_keyframe, k, predicted,
                                translation_sigma, up_camera)
        inliers = self._inliers(solution.camera_T_world, features, matches, k)
        if np.count_nonzero(inliers) < cfg.min_inliers:
            return None
        solution.feature_inliers = int(np.count_nonzero(inliers))
        solution.best_keyframe_inliers = int(np.bincount(keyframe_of_match[inliers]).max())
        solution.matches = (matches[0][inliers], keyframe_of_match[inliers], np.array(theirs)[inliers])
        return solution

    def _inliers(self, camera_T_world: np.ndarray, features: _Features, matches, k: np.ndarray) -> np.ndarray:
        """Inlier masks of the matches (current feature index, world point [m]) under one or several
        poses camera_T_world, shape (..., 4, 4): reprojected within ``ransac_reprojection_px`` and,
        where the frame has depth, within ``3 * huber_sigmas`` depth sigmas. Shape (..., K), bool."""
        cfg = self.config
        current, world = matches
        p = np.einsum("...ij,kj->...ki", camera_T_world[..., :3, :3], world) + camera_T_world[..., None, :3, 3]
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            pixel_error = np.hypot(k[0, 0] * p[..., 0] / z + k[0, 2] - features.pixels[current, 0],
                                   k[1, 1] * p[..., 1] / z + k[1, 2] - features.pixels[current, 1])
            depth = features.points_camera[current, 2]
            depth_error = np.abs(z - depth) / (cfg.depth_noise_per_m2 * z ** 2)
        return (z > 0.5 * cfg.min_depth_m) & (pixel_error < cfg.ransac_reprojection_px) & \
            (np.isnan(depth) | (depth_error < 3.0 * cfg.huber_sigmas))

    def _ransac(self, features: _Features, matches, k: np.ndarray, predicted_camera_T_world: np.ndarray,
                up_camera) -> np.ndarray | None:
        """camera_T_world of the best rigid fit (Kabsch) of three map points onto the frame's own 3-D
        points, scored by ``_inliers``; the prediction competes as one more hypothesis, and poses
        that tilt the accelerometer's up by more than ``gravity_check_deg`` score nothing. None when
        no hypothesis reaches ``min_inliers``. With depth on both sides there is none of PnP's
        ambiguity on planar scenes such as a floor."""
        cfg = self.config
        current, world = matches
        hypotheses = [predicted_camera_T_world[None]]
        camera = features.points_camera[current]
        with_depth = np.flatnonzero(np.isfinite(camera[:, 2]))
        if len(with_depth) >= 3:
            samples = with_depth[self._rng.integers(0, len(with_depth), size=(cfg.ransac_iterations, 3))]
            a, b = world[samples], camera[samples]
            # Rigid motion keeps the three pairwise distances: drop samples that break them.
            sides_a = np.linalg.norm(a - np.roll(a, 1, axis=1), axis=2)
            sides_b = np.linalg.norm(b - np.roll(b, 1, axis=1), axis=2)
            keep = (np.abs(sides_a - sides_b).max(axis=1) < cfg.ransac_rigidity_m) & \
                (sides_a.min(axis=1) > 2.0 * cfg.ransac_rigidity_m)
            a, b = a[keep], b[keep]
            a_mean, b_mean = a.mean(axis=1, keepdims=True), b.mean(axis=1, keepdims=True)
            u, _, vt = np.linalg.svd(np.einsum("hki,hkj->hij", a - a_mean, b - b_mean))
            vt[:, 2] *= np.sign(np.linalg.det(np.einsum("hji,hkj->hik", vt, u)))[:, None]
            rotation = np.einsum("hji,hkj->hik", vt, u)
            fits = np.tile(np.eye(4), (len(a), 1, 1))
            fits[:, :3, :3] = rotation
            fits[:, :3, 3] = b_mean[:, 0] - np.einsum("hij,hj->hi", rotation, a_mean[:, 0])
            hypotheses.append(fits)
        hypotheses = np.concatenate(hypotheses)
        counts = self._inliers(hypotheses, features, matches, k).sum(axis=1)
        if up_camera is not None:
            up_world, measured_up = up_camera
            tilt_cosines = np.einsum("hij,j->hi", hypotheses[:, :3, :3], up_world) @ measured_up
            counts[tilt_cosines < np.cos(np.radians(cfg.gravity_check_deg))] = 0
        best = int(np.argmax(counts))
        return hypotheses[best] if counts[best] >= cfg.min_inliers else None

    def _refine(self, camera_T_world, feature_matches, grid, keyframe, k, predicted, translation_sigma,
                up_camera) -> _Solution:
        """Gauss-Newton from ``camera_T_world`` on whitened, Huber-weighted residuals: the features'
        reprojection [px] and depth [m] (``feature_matches`` = (features, matches) or None), the
        depth grid's point-to-plane distances to ``keyframe``'s [m], the translation away from the
        prediction (sigma ``translation_sigma`` [m]) and the accelerometer's up. Steps are left
        perturbations camera_T_world <- exp(omega, v) camera_T_world."""
        cfg = self.config
        information, icp_pairs = np.zeros((6, 6)), 0
        for _ in range(cfg.refine_iterations):
            terms = []
            if feature_matches is not None:
                terms.append(self._feature_terms(camera_T_world, *feature_matches, k))
            if cfg.icp_weight > 0.0 or feature_matches is None:
                jac, res = self._icp_terms(camera_T_world, grid, keyframe, k)
                icp_pairs = len(res)
                scale = 1.0 if feature_matches is None else np.sqrt(cfg.icp_weight)
                terms.append((jac * scale, res * scale))
            jac, res = np.concatenate([t[0] for t in terms]), np.concatenate([t[1] for t in terms])
            if len(res) < 6:
                break
            weight = np.minimum(1.0, cfg.huber_sigmas / np.maximum(np.abs(res), 1e-12))
            information = jac.T @ (jac * weight[:, None])
            gradient = jac.T @ (weight * res)
            hessian = information.copy()
            # The camera-frame offset from the prediction; its Jacobian under the left perturbation
            # is about the identity on the translation.
            offset = (camera_T_world @ predicted)[:3, 3]
            hessian[3:, 3:] += np.eye(3) / translation_sigma ** 2
            gradient[3:] += offset / translation_sigma ** 2
            if up_camera is not None:
                # Up predicted in the camera frame minus the measured one; d(R up)/d omega = -[R up]x.
                up_world, measured_up = up_camera
                sigma = np.sin(np.radians(cfg.gravity_sigma_deg))
                predicted_up = camera_T_world[:3, :3] @ up_world
                jac_up = -skew(predicted_up) / sigma
                hessian[:3, :3] += jac_up.T @ jac_up
                gradient[:3] += jac_up.T @ (predicted_up - measured_up) / sigma
            step = np.linalg.lstsq(hessian, -gradient, rcond=None)[0]
            camera_T_world = exp_se3(step) @ camera_T_world
            if np.linalg.norm(step) < 1e-7:
                break
        if len(res) > 6:
            # Residuals larger than the noise model says (blur, soft corners, depth bias) widen the
            # covariance by their a-posteriori variance factor; smaller ones never narrow it.
            information = information / max(1.0, float(np.sum(weight * res ** 2) / (len(res) - 6)))
        return _Solution(camera_T_world, information, 0, 0, icp_pairs)

    def _feature_terms(self, camera_T_world, features, matches, k) -> tuple[np.ndarray, np.ndarray]:
        """Whitened reprojection and depth residuals of the inlier matches and their Jacobians, shape (R, 6), (R,)."""
        cfg = self.config
        inlier = self._inliers(camera_T_world, features, matches, k)
        current, world = matches[0][inlier], matches[1][inlier]
        fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
        p = world @ camera_T_world[:3, :3].T + camera_T_world[:3, 3]
        z = p[:, 2]
        sigma = features.sigmas_px[current][:, None]
        depth = features.points_camera[current, 2]
        use_z = np.isfinite(depth)
        sigma_z = (cfg.depth_noise_per_m2 * z[use_z] ** 2)[:, None]
        # d p / d (omega, v) for a left perturbation: -[p]x on omega, identity on v.
        dp = np.zeros((len(p), 3, 6))
        dp[:, 0, 1], dp[:, 0, 2] = p[:, 2], -p[:, 1]
        dp[:, 1, 0], dp[:, 1, 2] = -p[:, 2], p[:, 0]
        dp[:, 2, 0], dp[:, 2, 1] = p[:, 1], -p[:, 0]
        dp[:, :, 3:] = np.eye(3)
        j_u = (fx / z)[:, None] * (dp[:, 0] - (p[:, 0] / z)[:, None] * dp[:, 2]) / sigma
        j_v = (fy / z)[:, None] * (dp[:, 1] - (p[:, 1] / z)[:, None] * dp[:, 2]) / sigma
        r_u = (fx * p[:, 0] / z + cx - features.pixels[current, 0]) / sigma[:, 0]
        r_v = (fy * p[:, 1] / z + cy - features.pixels[current, 1]) / sigma[:, 0]
        r_z = (z[use_z] - depth[use_z]) / sigma_z[:, 0]
        return np.concatenate([j_u, j_v, dp[use_z, 2] / sigma_z]), np.concatenate([r_u, r_v, r_z])

    def _icp_terms(self, camera_T_world, grid: DepthGrid, keyframe: Keyframe, k) -> tuple[np.ndarray, np.ndarray]:
        """Whitened point-to-plane residuals of the frame's grid points against the keyframe's
        (projective association) and their Jacobians, shape (R, 6), (R,)."""
        cfg = self.config
        points = grid.points.reshape(-1, 3)
        points = points[np.isfinite(points[:, 2])]
        keyframe_T_camera = np.linalg.inv(camera_T_world @ keyframe.world_T_camera)
        points, _, target_points, target_normals, distance = grid_pairs(points, keyframe_T_camera, keyframe.grid, k,
                                                                        cfg.icp_max_distance_m)
        normals = target_normals @ keyframe_T_camera[:3, :3]
        sigma = cfg.depth_noise_per_m2 * target_points[:, 2] ** 2
        # r = n . (q - target) with q = keyframe_T_camera exp(-delta) p: dr/domega = m x p, dr/dv = -m,
        # m = the keyframe normal in this camera's frame.
        jac = np.hstack([np.cross(normals, points), -normals]) / sigma[:, None]
        return jac, distance / sigma

    def _confidence(self, solution: _Solution, up_camera) -> tuple[float, list[str], bool]:
        """(confidence 0..1, reasons for any loss of it, whether the pose agrees with the accelerometer's up)."""
        cfg = self.config
        reasons = []
        confidence = 1.0
        if solution.feature_inliers:
            confidence = min(1.0, solution.feature_inliers / cfg.confident_inliers)
            if confidence < 1.0:
                reasons.append(f"only {solution.feature_inliers} inliers")
        eigenvalues, eigenvectors = np.linalg.eigh(solution.information)
        if eigenvalues[0] <= 1e-9 * max(eigenvalues[-1], 1e-9):
            return 0.0, reasons + ["the depth and features leave part of the motion unconstrained"], True
        covariance = np.linalg.inv(solution.information)
        rotation_sigma = np.degrees(np.sqrt(np.linalg.eigvalsh(covariance[:3, :3])[-1]))
        translation_sigma = np.sqrt(np.linalg.eigvalsh(covariance[3:, 3:])[-1])
        conditioning = min(1.0, cfg.confident_translation_sigma_m / translation_sigma,
                           cfg.confident_rotation_sigma_deg / rotation_sigma)
        if conditioning < 1.0:
            reasons.append(f"ill-conditioned (1-sigma {translation_sigma * 100:.1f} cm, {rotation_sigma:.2f} deg)")
        confidence *= conditioning
        gravity_agrees = True
        if up_camera is not None:
            up_world, measured_up = up_camera
            cosine = (solution.camera_T_world[:3, :3] @ up_world) @ measured_up
            angle = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
            if angle > cfg.gravity_check_deg:
                gravity_agrees = False
                confidence *= 0.25
                reasons.append(f"up direction {angle:.0f} deg from the accelerometer's")
        return confidence, reasons, gravity_agrees

    def _up_camera(self, accel: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """(up in the world frame, the accelerometer's up in the camera frame), or None without both."""
        norm = np.linalg.norm(self._up_sum)
        if accel is None or norm == 0.0:
            return None
        return self._up_sum / norm, accel / np.linalg.norm(accel)

    def _accumulate_up(self, world_T_camera: np.ndarray, accel: np.ndarray | None) -> None:
        if accel is not None:
            self._up_sum += world_T_camera[:3, :3] @ (accel / np.linalg.norm(accel))

    def _wants_keyframe(self, world_T_camera: np.ndarray, solution: _Solution, confidence: float,
                        depth_only: bool) -> bool:
        cfg = self.config
        if depth_only:
            about_to_lose_map = solution.icp_pairs < 2 * cfg.icp_min_points
        else:
            about_to_lose_map = solution.best_keyframe_inliers < 2 * cfg.min_inliers
        if about_to_lose_map:
            return True  # a weak keyframe beats none
        if confidence < cfg.keyframe_min_confidence:
            return False
        if not depth_only and solution.best_keyframe_inliers < cfg.keyframe_min_inliers:
            return True
        poses = np.array([kf.world_T_camera for kf in self._keyframes])
        if np.linalg.norm(poses[:, :3, 3] - world_T_camera[:3, 3], axis=1).min() > cfg.keyframe_translation_m:
            return True
        return (poses[:, :3, 2] @ world_T_camera[:3, 2]).max() < np.cos(np.radians(cfg.keyframe_rotation_deg))

    def _add_keyframe(self, features: _Features, grid: DepthGrid, grey: np.ndarray | None, depth_m: np.ndarray,
                      world_T_camera: np.ndarray, frame: Frame, solution: _Solution | None) -> np.ndarray:
        """Add the frame (its grey image (H, W) uint8 or None, depth [m] (H, W)) to the map, tie it to
        the keyframes it matched and re-optimise the newest keyframes' poses (``window_keyframes``);
        returns the frame's adjusted world_T_camera."""
        cfg = self.config
        k, accel = _camera_matrix(frame), frame.accel
        has_depth = np.isfinite(features.points_camera[:, 2])
        up = None if accel is None else accel / np.linalg.norm(accel)
        keyframe = Keyframe(world_T_camera.copy(), features.descriptors[has_depth], features.pixels[has_depth],
                            features.sigmas_px[has_depth], features.points_camera[has_depth], grid, up)
        if grey is not None and cfg.window_photometric_weight > 0.0 and cfg.window_keyframes > 0:
            keyframe.level = self._intensity_level(grey, depth_m, k, frame.intrinsics)
            keyframe.intensity = select_points(keyframe.level, cfg.photometric_min_gradient,
                                               cfg.photometric_max_points, cfg.depth_edge_share)
        if solution is not None and solution.matches is not None:
            current, kf_ids, theirs = solution.matches
            mine = np.cumsum(has_depth) - 1
            with_depth = has_depth[current]
            for kf_id in np.unique(kf_ids[with_depth]):
                pick = with_depth & (kf_ids == kf_id)
                keyframe.edges.append(Edge(self._keyframes[kf_id], mine[current[pick]], theirs[pick]))
            # Tie it also to older keyframes of a similar view that the frame was not matched
            # against (a camera back at an earlier view): otherwise keyframes made at different
            # times never constrain each other and a frame jumps as it switches between them.
            linked = {id(edge.other) for edge in keyframe.edges}
            unlinked = [i for i in self._nearest_keyframes(world_T_camera) if id(self._keyframes[i]) not in linked]
            for kf_id in unlinked[:cfg.loop_keyframe_count if cfg.window_keyframes > 0 else 0]:
                edge = self._verified_edge(features, has_depth, k, self._keyframes[kf_id], world_T_camera, accel)
                if edge is not None:
                    keyframe.edges.append(edge)
        self._keyframes.append(keyframe)
        if len(self._keyframes) > cfg.window_keyframes:
            self._keyframes[-1 - cfg.window_keyframes].level = None  # it has left the window for good
        if len(self._keyframes) > cfg.keyframe_limit:
            dropped = self._keyframes.pop(0)
            for kf in self._keyframes:
                kf.edges = [edge for edge in kf.edges if edge.other is not dropped]
        if cfg.window_keyframes > 0 and keyframe.edges:
            # The oldest keyframe (the first, until the limit drops it) holds the world frame still.
            free = self._keyframes[max(1, len(self._keyframes) - cfg.window_keyframes):]
            noise = NoiseModel(cfg.depth_noise_per_m2, cfg.huber_sigmas, cfg.icp_weight, cfg.icp_max_distance_m,
                               np.sin(np.radians(cfg.gravity_sigma_deg)), cfg.ransac_reprojection_px,
                               cfg.window_photometric_weight)
            norm = np.linalg.norm(self._up_sum)
            adjust_window(free, self._up_sum / norm if norm > 0.0 else None, k, noise, cfg.window_iterations)
        return keyframe.world_T_camera.copy()

    def _verified_edge(self, features: _Features, has_depth: np.ndarray, k: np.ndarray, other: Keyframe,
                       world_T_camera: np.ndarray, accel: np.ndarray | None) -> Edge | None:
        """The feature matches of a new keyframe to ``other`` that a RANSAC pose confirms (at least
        twice ``min_inliers``), or None."""
        cfg = self.config
        if len(other.descriptors) < 2:
            return None
        pairs = self._matcher.knnMatch(features.descriptors, other.descriptors, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < cfg.ratio_test * p[1].distance]
        if len(good) < 2 * cfg.min_inliers:
            return None
        current, theirs = np.array([m.queryIdx for m in good]), np.array([m.trainIdx for m in good])
        matches = (current, other.points_world[theirs])
        camera_T_world = self._ransac(features, matches, k, np.linalg.inv(world_T_camera), self._up_camera(accel))
        if camera_T_world is None:
            return None
        inliers = self._inliers(camera_T_world, features, matches, k) & has_depth[current]
        if np.count_nonzero(inliers) < 2 * cfg.min_inliers:
            return None
        return Edge(other, (np.cumsum(has_depth) - 1)[current[inliers]], theirs[inliers])


def _camera_matrix(frame: Frame) -> np.ndarray:
    intr = frame.intrinsics
    return np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])


def _undistorted(pixels: np.ndarray, k: np.ndarray, intrinsics) -> np.ndarray:
    """Pinhole positions [px] of image pixels, shape (N, 2); unchanged without distortion."""
    if not intrinsics.has_distortion:
        return pixels
    return cv2.undistortPoints(pixels.reshape(-1, 1, 2), k, np.array(intrinsics.coeffs), P=k).reshape(-1, 2)


def _no_features() -> _Features:
    return _Features(np.empty((0, 2)), np.empty((0, 32), np.uint8), np.empty(0), np.empty((0, 3)))


def _pose(world_T_camera: np.ndarray) -> Pose:
    return Pose(position=world_T_camera[:3, 3].copy(),
                orientation_wxyz=quaternion_wxyz_from_matrix(world_T_camera[:3, :3]))


def _lost(reason: str) -> OdometryEstimate:
    return OdometryEstimate(pose=None, confidence=0.0, lost=True, reason=reason, inliers=0, keyframe=False)
