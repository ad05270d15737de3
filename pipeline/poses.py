"""Where the camera is: pose sources for positional tracking and the planar gait pose they give.

Tracking needs one thing from a pose: where the gait frame (SPEC section 1: origin on the ground
below the camera, x the walking direction, y left, z up) lies on the floor. ``PlanarPose`` says
that in a *map*: a fixed frame on the ground plane, set from the first posed frame, so recorded
6-DoF poses (T265, mocap, SLAM), RGB-D odometry and leg odometry all become the same (x, y,
heading). ``MapFrame`` converts a frame's world_T_camera and its ground plane into it.
"""

import math
from dataclasses import dataclass

import numpy as np

from .frame import Frame, Pose
from .geometry import matrix_from_quaternion_wxyz, quaternion_wxyz_from_matrix


@dataclass(frozen=True)
class PlanarPose:
    """The gait frame on the map: origin (x, y) [m] and heading of its x axis [rad]."""

    x: float
    y: float
    heading: float

    def to_map(self, points: np.ndarray) -> np.ndarray:
        """Gait-frame ground points (N, 2) [m] into map coordinates (N, 2) [m]."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        return points @ np.array([[c, s], [-s, c]]) + (self.x, self.y)

    def from_map(self, points: np.ndarray) -> np.ndarray:
        """Map points (N, 2) [m] into this gait frame (N, 2) [m]."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        return (points - (self.x, self.y)) @ np.array([[c, -s], [s, c]])

    def relative_to(self, earlier: "PlanarPose") -> "PlanarPose":
        """This pose expressed in ``earlier``'s gait frame (the motion since ``earlier``)."""
        (x, y), = earlier.from_map(np.array([[self.x, self.y]]))
        return PlanarPose(float(x), float(y), wrap_angle(self.heading - earlier.heading))

    def compose(self, motion: "PlanarPose") -> "PlanarPose":
        """The pose reached by ``motion`` expressed in this gait frame (inverse of ``relative_to``)."""
        (x, y), = self.to_map(np.array([[motion.x, motion.y]]))
        return PlanarPose(float(x), float(y), wrap_angle(self.heading + motion.heading))


def wrap_angle(angle: float) -> float:
    """Angle wrapped into [-pi, pi) [rad]."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def gait_axes(up_camera: np.ndarray) -> np.ndarray:
    """The gait frame's axes in the optical frame, rows x (forward), y (left), z (up), shape (3, 3).

    ``up_camera`` is the ground normal (towards the camera) in the optical frame; forward is the
    optical axis projected on the ground, as the perception stages measure along it.
    """
    up = np.asarray(up_camera, np.float64) / np.linalg.norm(up_camera)
    forward = np.array([0.0, 0.0, 1.0]) - up[2] * up
    norm = np.linalg.norm(forward)
    if norm < 1e-6:  # looking straight down: the image's up direction (-y) is forward
        forward = np.array([0.0, -1.0, 0.0]) - (-up[1]) * up
        norm = np.linalg.norm(forward)
    forward /= norm
    return np.stack([forward, np.cross(up, forward), up])


@dataclass(frozen=True)
class MapFrame:
    """A ground-plane frame fixed in a pose source's world: origin, axes x, y (on the ground) and
    up, all in world coordinates, shape (3,) each."""

    origin: np.ndarray
    x_axis: np.ndarray
    y_axis: np.ndarray
    up: np.ndarray

    @classmethod
    def at(cls, pose: Pose, up_camera: np.ndarray, camera_height: float) -> "MapFrame":
        """The map whose origin and axes are this frame's gait frame."""
        rotation = matrix_from_quaternion_wxyz(pose.orientation_wxyz)
        axes = gait_axes(up_camera) @ rotation.T  # rows: gait axes in world coordinates
        origin = pose.position - camera_height * axes[2]
        return cls(origin=origin, x_axis=axes[0], y_axis=axes[1], up=axes[2])

    def planar(self, pose: Pose, camera_height: float, ground_up: np.ndarray | None = None) -> PlanarPose:
        """The gait frame of a camera at ``pose``, ``camera_height`` [m] above the ground.

        ``ground_up`` is this frame's ground normal in the optical frame: the gait frame perception
        measured in stands on it. Without one the map's up stands in (through the pose), never the
        accelerometer: one shaken by the walk, often the reason no ground was found, would turn the map.
        """
        rotation = matrix_from_quaternion_wxyz(pose.orientation_wxyz)
        up_camera = self.up_in_camera(pose) if ground_up is None else ground_up / np.linalg.norm(ground_up)
        forward = gait_axes(up_camera)[0] @ rotation.T
        origin = pose.position - camera_height * (rotation @ up_camera)
        rel = origin - self.origin
        return PlanarPose(float(rel @ self.x_axis), float(rel @ self.y_axis),
                          math.atan2(float(forward @ self.y_axis), float(forward @ self.x_axis)))

    def up_in_camera(self, pose: Pose) -> np.ndarray:
        """The map's up direction in the optical frame of a camera at ``pose``."""
        return matrix_from_quaternion_wxyz(pose.orientation_wxyz).T @ self.up

    def camera_pose(self, planar: PlanarPose, up_camera: np.ndarray, camera_height: float) -> Pose:
        """world_T_camera of a camera whose gait frame is ``planar``, seeing the ground normal as
        ``up_camera`` at ``camera_height`` [m] (the inverse of ``planar``, for extrapolated poses)."""
        c, s = math.cos(planar.heading), math.sin(planar.heading)
        world_from_gait = np.column_stack([c * self.x_axis + s * self.y_axis, -s * self.x_axis + c * self.y_axis,
                                           self.up])
        rotation = world_from_gait @ gait_axes(up_camera)
        position = self.origin + planar.x * self.x_axis + planar.y * self.y_axis + camera_height * self.up
        return Pose(position=position, orientation_wxyz=quaternion_wxyz_from_matrix(rotation))


@dataclass(frozen=True)
class PoseSample:
    """One frame's world_T_camera from a pose source, with how far to trust it."""

    pose: Pose | None
    """world_T_camera, or None when the source has none for this frame."""
    source: str
    """"recorded" or "odometry" (SPEC ``camera_pose.source``)."""
    confidence: float
    """0..1."""
    reason: str | None = None
    """Why the pose is missing or of low confidence."""
    elapsed_ms: float = 0.0
    """Time the source spent on this frame [ms]."""


class RecordedPoses:
    """The poses the frames carry (T265, mocap, SLAM): ``Frame.pose``, trusted fully."""

    source = "recorded"

    def sample(self, frame: Frame) -> PoseSample:
        """This frame's recorded pose, or a missing one with its reason."""
        if frame.pose is None:
            return PoseSample(None, self.source, 0.0, "frame has no recorded pose")
        return PoseSample(frame.pose, self.source, 1.0)


class OdometryPoses:
    """Poses estimated from the frames themselves by RGB-D odometry: ``odometry`` is a
    ``exocross.pipeline.FrameOdometry`` (or anything with its ``track(frame)``)."""

    source = "odometry"

    def __init__(self, odometry):
        self.odometry = odometry

    def sample(self, frame: Frame) -> PoseSample:
        """This frame's estimated pose with the odometry's confidence."""
        import time

        start = time.perf_counter()
        estimate = self.odometry.track(frame)
        elapsed = (time.perf_counter() - start) * 1000.0
        if estimate.lost or estimate.pose is None:
            return PoseSample(None, self.source, 0.0, estimate.reason or "odometry lost", elapsed)
        return PoseSample(estimate.pose, self.source, float(estimate.confidence), estimate.reason, elapsed)
