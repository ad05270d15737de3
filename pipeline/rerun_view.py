"""A live 3-D view of ``exocross run`` through rerun-sdk (the ``viz`` extra): ``--rerun [DEST]``.

Each frame is logged at its index on the ``frame`` sequence timeline and at its time stamp ``t`` on
the ``time`` timeline (a duration [s]). Entity paths, all lengths in metres:

- ``world``: the pose source's world frame (without poses, the camera's). Static view coordinates put
  the world axis nearest the first detected ground's normal up.
- ``world/camera``: ``Transform3D`` world_T_camera of the result's ``camera_pose`` (``--tracking
  positional`` or ``odometry``). A frame without a pose keeps the previous one; without any, the
  camera frame is the world.
- ``world/camera/image``: ``Pinhole`` of the depth intrinsics in the optical frame (x right, y down,
  z forward, rerun's RDF).
- ``world/camera/image/rgb``: ``Image``, the registered colour in RGB order (frames with colour).
- ``world/camera/image/depth``: ``DepthImage``, the sensor's uint16 depth with ``meter`` =
  1 / depth_scale, so the viewer shows metres without a float copy.
- ``world/camera/points``: ``Points3D``, the point cloud in the optical frame: one point per valid
  depth pixel of the grid of every s-th pixel along both axes, s = ceil(sqrt(H W / max_points)) (so
  at most ``RerunViewConfig.max_points``; every pixel while H W <= max_points). Coloured by plane
  label: the ground ``GROUND_COLOR``, other planes ``PLANE_COLORS`` by label, no plane
  ``UNLABELLED_COLOR``.
- ``world/camera/ground``: ``LineStrips3D``, the closed outlines (outer edges and holes) of the ground
  plane's pixels, in the optical frame, projected onto the plane; none without ground.
- ``world/camera/gait``: ``Transform3D`` camera_T_gait: the gait frame (SPEC section 1: origin on the
  ground below the camera, x forward, y left, z up) of the frame's ground, the one the result's
  distances are measured in; updated only on frames with ground.
- ``world/camera/gait/obstacles``: ``Boxes3D`` in the gait frame, one per obstacle of the result that
  has a place (a merged obstacle is shown as its parts), labelled ``#id``. A measured one spans its
  distance x lateral extents and its height (0 where unknown). An unmeasured one (artefacts mostly)
  lies flat on the ground: from ``nearest_m`` over ``footprint_lateral_m``, ``ground_area_m2`` / its
  width long; labelled "unmeasured". Colours: obstacle ``OBSTACLE_COLOR``, artefact
  ``ARTEFACT_COLOR``, and for tracks kept out of view (``visible`` false) ``HIDDEN_OBSTACLE_COLOR``
  / ``HIDDEN_ARTEFACT_COLOR`` with "out of view" in the label. None on frames without ground.
- ``world/camera/gait/hidden_floor``: ``Boxes3D``, flat on the ground in ``HIDDEN_FLOOR_COLOR``: beyond
  each tracked obstacle's far edge, over its width, the floor it hides from the camera
  (``track.hidden_beyond_m``, where the crossing heels land beyond), labelled ``#id``; none once the
  obstacle is crossed, nor on frames without ground.
- ``world/trajectory``: ``LineStrips3D``, the camera positions of the last ``trajectory_length``
  posed frames, world frame.
- ``gait/decision``: ``TextLog``, the path decision: walk, cross, turn or stop.
- ``gait/free_length_m``: ``Scalars``, the free length ahead [m].

Nothing is copied from the device for this unless the view is on: ``read_cloud`` does it.
"""

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .frame import Frame
from .geometry import matrix_from_quaternion_wxyz
from .ground import Plane
from .poses import gait_axes
from .results import hidden_floor_box

GROUND_COLOR = (0, 200, 0)
UNLABELLED_COLOR = (150, 150, 150)
PLANE_COLORS = ((70, 130, 230), (230, 160, 40), (180, 80, 200), (60, 190, 190), (220, 200, 70), (140, 90, 60),
                (90, 90, 200), (200, 120, 160))
"""RGB colours of the point cloud: ground, no plane, and the other planes by label (``max_planes`` <= 8)."""
OBSTACLE_COLOR = (230, 30, 30)
ARTEFACT_COLOR = (170, 170, 170)
HIDDEN_OBSTACLE_COLOR = (160, 60, 220)
HIDDEN_ARTEFACT_COLOR = (90, 90, 90)
"""RGB colours of the obstacle boxes: in view, then kept out of view by tracking."""
HIDDEN_FLOOR_COLOR = (150, 60, 120)
"""RGB colour of the floor an obstacle hides from the camera."""
OUTLINE_COLOR = (0, 255, 0)
TRAJECTORY_COLOR = (255, 200, 0)

VIZ_EXTRA_HINT = "pip install 'exocross[viz]'"

_VIEW_UP = {(0, 1): "RIGHT_HAND_X_UP", (0, -1): "RIGHT_HAND_X_DOWN", (1, 1): "RIGHT_HAND_Y_UP",
            (1, -1): "RIGHT_HAND_Y_DOWN", (2, 1): "RIGHT_HAND_Z_UP", (2, -1): "RIGHT_HAND_Z_DOWN"}
"""rerun's view coordinates by (axis, sign) of the world's up."""


@dataclass(frozen=True, kw_only=True)
class RerunViewConfig:
    """What the rerun view logs per frame."""

    max_points: int = 60_000
    """Most points of a frame's cloud: 640x480 shows every 3rd pixel (34 k points), 424x240 every 2nd."""
    trajectory_length: int = 2000
    """Camera positions the trajectory keeps, the latest: the whole strip is logged again each frame."""
    min_outline_px: int = 12
    """Ground outlines enclosing fewer pixels than this (speckle holes) are left out [px]."""
    application_id: str = "exocross"
    """rerun application id: the viewer groups recordings by it (and keeps a blueprint per id)."""

    def __post_init__(self):
        if self.max_points < 1 or self.trajectory_length < 2 or self.min_outline_px < 0:
            raise ConfigError(f"rerun view: expected max_points >= 1, trajectory_length >= 2, "
                              f"min_outline_px >= 0, got {self!r}")


@dataclass
class CloudLayers:
    """A frame's point cloud and plane labels, copied from the device (only while the view is on)."""

    points: np.ndarray
    """Points [m] in the optical frame, shape (H, W, 3), float32; NaN where the depth is invalid."""
    plane_labels: np.ndarray
    """Plane index per pixel, shape (H, W), int32; -1 none."""
    ground: Plane | None
    """The ground plane (its ``index`` is its label), None without ground."""


def read_cloud(perception) -> CloudLayers:
    """The cloud and labels of the frame ``perception`` processed last (on the CPU device, views of its
    buffers: log them before the next frame)."""
    if perception.last_faults:  # no stage ran on a faulted frame: no cloud
        return CloudLayers(points=np.full((*perception.last_shape, 3), np.nan, np.float32),
                           plane_labels=np.full(perception.last_shape, -1, np.int32), ground=None)
    last = perception.last_ground
    return CloudLayers(points=perception.points.numpy(), plane_labels=perception.ground_stage.planes.labels.numpy(),
                       ground=None if last is None else last.ground)


def sink_from_destination(destination: str | None) -> tuple[str, str | None]:
    """Where ``--rerun [DEST]`` sends the log.

    Returns:
        ("spawn", None) for no destination, ("save", path) for a path ending ``.rrd``, or ("connect", url)
        for a ``rerun://``, ``rerun+http://`` or ``rerun+https://`` URL or a ``HOST:PORT`` (its viewer's
        ``rerun+http://HOST:PORT/proxy``).

    Raises:
        ConfigError: Any other destination.
    """
    if not destination:
        return "spawn", None
    if destination.lower().endswith(".rrd"):
        return "save", destination
    if destination.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        return "connect", destination
    host, colon, port = destination.rpartition(":")
    if colon and host and port.isdigit():
        return "connect", f"rerun+http://{host}:{port}/proxy"
    raise ConfigError(f"--rerun {destination}: expected nothing (spawn a viewer), a .rrd file, "
                      "rerun+http://HOST:PORT/proxy or HOST:PORT")


class RerunView:
    """Logs each frame's perception to rerun; a context manager that closes the sink on exit.

    Args:
        destination: None or "" spawns a viewer, else see ``sink_from_destination``.
        config: What to log.

    Raises:
        ConfigError: rerun-sdk is not installed, the destination is not understood, or the sink cannot
            be opened (a file that cannot be created, a malformed URL).
    """

    def __init__(self, destination: str | None = None, *, config: RerunViewConfig = RerunViewConfig()):
        try:
            import rerun
        except ImportError:
            raise ConfigError(f"--rerun needs the 'viz' extra (rerun-sdk): {VIZ_EXTRA_HINT}") from None
        kind, target = sink_from_destination(destination)
        self._rr = rerun
        self.config = config
        self.count = 0
        self._recording = rerun.RecordingStream(config.application_id)
        try:
            if kind == "save":
                self._recording.save(target)
            elif kind == "connect":
                self._recording.connect_grpc(target)
            else:
                self._recording.spawn()
        except (RuntimeError, ValueError, OSError) as exc:
            raise ConfigError(f"--rerun {destination or '(viewer)'}: {exc}") from None
        self._trajectory: deque[np.ndarray] = deque(maxlen=config.trajectory_length)
        self._world_oriented = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self) -> None:
        """Flush what is logged and close the sink (a saved file gets its footer)."""
        self._recording.flush()
        self._recording.disconnect()

    def log(self, frame: Frame, result: dict, cloud: CloudLayers) -> None:
        """Log one frame.

        Args:
            frame: The frame (index, time, colour, depth, intrinsics).
            result: Its result JSON (SPEC section 3), tracked or not.
            cloud: ``read_cloud`` of the same frame.
        """
        rr, rec = self._rr, self._recording
        rec.set_time("frame", sequence=frame.index)
        rec.set_time("time", duration=frame.t)
        ground = result.get("ground") or {}
        ground = ground if ground.get("detected") else None
        pose = result.get("camera_pose")
        if ground is not None and not self._world_oriented:
            self._log_world_up(ground, pose)
        if pose is not None:
            self._log_pose(pose)
        self._log_images(frame)
        self._log_points(cloud)
        self._log_ground(ground, cloud)
        self._log_obstacles(result.get("obstacles") or [], ground)
        path = result.get("path")
        if path is not None:
            rec.log("gait/decision", rr.TextLog(path["decision"]))
            rec.log("gait/free_length_m", rr.Scalars(path["free_length_m"]))
        self.count += 1

    def _log_world_up(self, ground: dict, pose: dict | None) -> None:
        """Orient the viewer once: the world axis nearest the ground's normal is up."""
        up = np.asarray(ground["normal_camera"], np.float64)
        if pose is not None:
            up = matrix_from_quaternion_wxyz(pose["orientation_wxyz"]) @ up
        axis = int(np.argmax(np.abs(up)))
        view = getattr(self._rr.ViewCoordinates, _VIEW_UP[axis, 1 if up[axis] > 0.0 else -1])
        self._recording.log("world", view, static=True)
        self._world_oriented = True

    def _log_pose(self, pose: dict) -> None:
        rr = self._rr
        w, x, y, z = pose["orientation_wxyz"]
        position = np.asarray(pose["position"], np.float64)
        self._recording.log("world/camera", rr.Transform3D(translation=position,
                                                           quaternion=rr.Quaternion(xyzw=[x, y, z, w])))
        self._trajectory.append(position)
        self._recording.log("world/trajectory", rr.LineStrips3D([np.array(self._trajectory)],
                                                                colors=[TRAJECTORY_COLOR]))

    def _log_images(self, frame: Frame) -> None:
        rr, rec, k = self._rr, self._recording, frame.intrinsics
        rec.log("world/camera/image", rr.Pinhole(focal_length=[k.fx, k.fy], principal_point=[k.ppx, k.ppy],
                                                 width=k.width, height=k.height, camera_xyz=rr.ViewCoordinates.RDF))
        if frame.color is not None:
            rec.log("world/camera/image/rgb", rr.Image(frame.color, color_model="RGB"))
        rec.log("world/camera/image/depth", rr.DepthImage(frame.depth, meter=1.0 / frame.depth_scale))

    def _log_points(self, cloud: CloudLayers) -> None:
        height, width = cloud.plane_labels.shape
        stride = math.ceil(math.sqrt(height * width / self.config.max_points))
        points = cloud.points[::stride, ::stride].reshape(-1, 3)
        labels = cloud.plane_labels[::stride, ::stride].reshape(-1)
        valid = np.isfinite(points).all(axis=1)
        points, labels = points[valid], labels[valid]
        colors = np.empty((len(labels), 3), np.uint8)
        colors[:] = UNLABELLED_COLOR
        planar = labels >= 0
        colors[planar] = np.asarray(PLANE_COLORS, np.uint8)[labels[planar] % len(PLANE_COLORS)]
        if cloud.ground is not None:
            colors[labels == cloud.ground.index] = GROUND_COLOR
        self._recording.log("world/camera/points", self._rr.Points3D(points, colors=colors))

    def _log_ground(self, ground: dict | None, cloud: CloudLayers) -> None:
        strips = []
        if ground is not None and cloud.ground is not None:
            import cv2

            normal = np.asarray(ground["normal_camera"], np.float64)
            for outer, holes in cloud.ground.polygons(cloud.plane_labels):
                for contour in (outer, *holes):
                    if len(contour) < 3 or cv2.contourArea(contour) < self.config.min_outline_px:
                        continue
                    points = cloud.points[contour[:, 1], contour[:, 0]].astype(np.float64)
                    points = points[np.isfinite(points).all(axis=1)]
                    # onto the plane n.p + h = 0: the outline's depth noise would make it jagged in 3-D
                    points -= (points @ normal + ground["camera_height_m"])[:, None] * normal
                    strips.append(np.vstack([points, points[:1]]))
        self._recording.log("world/camera/ground", self._rr.LineStrips3D(strips, colors=[OUTLINE_COLOR] * len(strips)))

    def _log_obstacles(self, obstacles: list[dict], ground: dict | None) -> None:
        rr, rec = self._rr, self._recording
        boxes, hidden = [], []
        if ground is not None:
            up = np.asarray(ground["normal_camera"], np.float64)
            axes = gait_axes(up)  # rows: gait x, y, z in the optical frame
            rec.log("world/camera/gait", rr.Transform3D(translation=-ground["camera_height_m"] * axes[2],
                                                        mat3x3=axes.T))
            boxes = [(o, box) for o in obstacles if "merged_from" not in o and (box := obstacle_box(o)) is not None]
            hidden = [(o, box) for o in obstacles
                      if "merged_from" not in o and (box := hidden_floor_box(o)) is not None]
        rec.log("world/camera/gait/obstacles", rr.Boxes3D(mins=np.reshape([b[0] for _, b in boxes], (-1, 3)),
                                                          sizes=np.reshape([b[1] for _, b in boxes], (-1, 3)),
                                                          labels=[_box_label(o) for o, _ in boxes],
                                                          colors=[_box_color(o) for o, _ in boxes]))
        rec.log("world/camera/gait/hidden_floor", rr.Boxes3D(mins=np.reshape([b[0] for _, b in hidden], (-1, 3)),
                                                             sizes=np.reshape([b[1] for _, b in hidden], (-1, 3)),
                                                             labels=[f"#{o['id']}" for o, _ in hidden],
                                                             colors=[HIDDEN_FLOOR_COLOR] * len(hidden)))


def obstacle_box(obstacle: dict) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
    """The gait-frame box of a result obstacle: its corner of least coordinates and its size along x
    (forward), y (left) and z (up) [m]; None when the result gives it no place."""
    o = obstacle
    if "distance_min_m" in o and "lateral_min_m" in o:
        length, width = o["distance_max_m"] - o["distance_min_m"], o["lateral_max_m"] - o["lateral_min_m"]
        return (o["distance_min_m"], o["lateral_min_m"], 0.0), (length, width, o.get("height_m", 0.0))
    if "nearest_m" in o and "footprint_lateral_m" in o:
        right, left = o["footprint_lateral_m"]
        width = left - right
        length = o.get("ground_area_m2", 0.0) / width if width > 0.0 else 0.0
        return (o["nearest_m"], right, 0.0), (length, width, 0.0)
    return None


def _box_label(obstacle: dict) -> str:
    parts = [f"#{obstacle['id']}", "obstacle" if obstacle.get("is_obstacle") else "artefact"]
    if "distance_min_m" not in obstacle:
        parts.append("unmeasured")
    if not obstacle.get("visible", True):
        parts.append("out of view")
    if obstacle.get("crossed"):
        parts.append("crossed")
    return " ".join(parts)


def _box_color(obstacle: dict) -> tuple[int, int, int]:
    visible = obstacle.get("visible", True)
    if obstacle.get("is_obstacle"):
        return OBSTACLE_COLOR if visible else HIDDEN_OBSTACLE_COLOR
    return ARTEFACT_COLOR if visible else HIDDEN_ARTEFACT_COLOR
