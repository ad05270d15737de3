"""RealSense sources through pyrealsense2: ``.bag`` playback and a live camera (plus a T265 for pose).

pyrealsense2 is imported when a source opens, never at package import, so the rest of exocross
works without the ``realsense`` extra or libusb.
"""

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .errors import SourceError
from .frame import Frame, Intrinsics, Pose
from .geometry import matrix_from_quaternion_wxyz, quaternion_wxyz_from_matrix

# T265 pose axes: x right, y up, z backward. H maps them onto the optical convention (x right,
# y down, z forward); the D4xx-T265 mount is taken as parallel, as librealsense's examples do.
_T265_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])
_WAIT_MS = 2000


def _import_rs(what: str):
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise SourceError(f"{what}: pyrealsense2 is not available ({exc}); install exocross[realsense]") from None
    return rs


def _intrinsics_from_profile(rs, profile) -> Intrinsics:
    intr = profile.as_video_stream_profile().get_intrinsics()
    models = {rs.distortion.none: "none", rs.distortion.brown_conrady: "brown_conrady",
              rs.distortion.inverse_brown_conrady: "inverse_brown_conrady",
              rs.distortion.modified_brown_conrady: "modified_brown_conrady"}
    return Intrinsics(width=intr.width, height=intr.height, fx=intr.fx, fy=intr.fy, ppx=intr.ppx, ppy=intr.ppy,
                      model=models.get(intr.model, "none"), coeffs=tuple(float(c) for c in intr.coeffs))


def _pose_from_rs(pose_data) -> Pose:
    """world_T_camera in optical axes from a T265 pose (its quaternion is stored x, y, z, w)."""
    q = pose_data.rotation
    rot = matrix_from_quaternion_wxyz([q.w, q.x, q.y, q.z])
    rot = _T265_TO_OPTICAL @ rot @ _T265_TO_OPTICAL
    t = pose_data.translation
    position = _T265_TO_OPTICAL @ np.array([t.x, t.y, t.z])
    return Pose(position=position, orientation_wxyz=quaternion_wxyz_from_matrix(rot))


class _FrameSourceRS:
    """Shared frameset-to-Frame loop of the bag and live sources."""

    name = "realsense"
    frame_count: int | None = None

    def __init__(self):
        self.rs = _import_rs(self.name)
        self._pipeline = None
        self._pose_pipeline = None
        self.depth_scale = 0.0
        self.intrinsics: Intrinsics | None = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self) -> None:
        """Stop the pipelines; safe to call twice."""
        for pipe in (self._pipeline, self._pose_pipeline):
            if pipe is not None:
                try:
                    pipe.stop()
                except RuntimeError:
                    pass
        self._pipeline = self._pose_pipeline = None

    def _start(self, config) -> None:
        rs = self.rs
        self._pipeline = rs.pipeline()
        try:
            profile = self._pipeline.start(config)
        except RuntimeError as exc:
            self._pipeline = None
            raise SourceError(f"{self.name}: cannot start streaming ({exc})") from None
        self._on_started(profile)
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self.intrinsics = _intrinsics_from_profile(rs, profile.get_stream(rs.stream.depth))
        self._align = rs.align(rs.stream.depth)

    def _on_started(self, profile) -> None:
        """Hook for sources that adjust the device once streaming (e.g. playback speed)."""

    def _next_frameset(self):
        """Return the next frameset, or None at the end of the stream."""
        raise NotImplementedError

    def __iter__(self) -> Iterator[Frame]:
        rs = self.rs
        accel = None
        pose = None
        index = 0
        while True:
            frameset = self._next_frameset()
            if frameset is None:
                return
            depth_frame = None
            for f in frameset:
                stream = f.profile.stream_type()
                if stream == rs.stream.accel:
                    d = f.as_motion_frame().get_motion_data()
                    accel = np.array([d.x, d.y, d.z])
                elif stream == rs.stream.pose:
                    pose = _pose_from_rs(f.as_pose_frame().get_pose_data())
                elif stream == rs.stream.depth:
                    depth_frame = f
            if self._pose_pipeline is not None:
                ok, pose_set = self._pose_pipeline.try_wait_for_frames(1)
                if ok:
                    pose = _pose_from_rs(pose_set.get_pose_frame().get_pose_data())
            if depth_frame is None:
                continue
            aligned = self._align.process(frameset)
            depth = np.asanyarray(aligned.get_depth_frame().get_data()).copy()
            color_frame = aligned.get_color_frame()
            color = None
            if color_frame:
                color = np.asanyarray(color_frame.get_data()).copy()
                if color_frame.profile.format() == rs.format.bgr8:
                    color = color[..., ::-1].copy()
            yield Frame(index=index, t=depth_frame.get_timestamp() / 1000.0, depth=depth,
                        depth_scale=self.depth_scale, intrinsics=self.intrinsics, color=color,
                        accel=accel, pose=pose)
            index += 1


class FrameSourceBag(_FrameSourceRS):
    """Playback of a RealSense ``.bag``: depth, colour aligned to depth, accel and pose when recorded.

    Args:
        path: The ``.bag`` file.
    """

    def __init__(self, path: str | Path):
        super().__init__()
        self.path = Path(path)
        self.name = str(self.path)
        if not self.path.is_file():
            raise SourceError(f"{self.path}: no such file")
        config = self.rs.config()
        try:
            self.rs.config.enable_device_from_file(config, str(self.path), repeat_playback=False)
        except RuntimeError as exc:
            raise SourceError(f"{self.path}: not a readable RealSense bag ({exc})") from None
        self._start(config)

    def _on_started(self, profile) -> None:
        # decode every recorded frame instead of dropping those that arrive faster than we process
        profile.get_device().as_playback().set_real_time(False)

    def _next_frameset(self):
        try:
            ok, frameset = self._pipeline.try_wait_for_frames(_WAIT_MS)
        except RuntimeError as exc:
            raise SourceError(f"{self.path}: playback failed ({exc})") from None
        return frameset if ok else None


class FrameSourceRealSense(_FrameSourceRS):
    """A live RealSense D4xx/L515: depth, colour aligned to depth, accel when the camera has an IMU,
    and pose from a T265 when one is attached.

    Args:
        width, height, fps: Requested depth/colour stream mode.
    """

    def __init__(self, *, width: int = 640, height: int = 480, fps: int = 30):
        super().__init__()
        rs = self.rs
        devices = list(rs.context().query_devices())
        if not devices:
            raise SourceError("realsense: no RealSense camera connected")
        names = [d.get_info(rs.camera_info.name) for d in devices]
        depth_devices = [d for d, n in zip(devices, names) if "T265" not in n]
        if not depth_devices:
            raise SourceError(f"realsense: no depth camera connected (found {', '.join(names)})")
        camera = depth_devices[0]
        self.device_name = camera.get_info(rs.camera_info.name)
        config = rs.config()
        config.enable_device(camera.get_info(rs.camera_info.serial_number))
        config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        if any(s.is_motion_sensor() for s in camera.query_sensors()):
            config.enable_stream(rs.stream.accel)
        self._start(config)
        for d, n in zip(devices, names):
            if "T265" in n:
                pose_config = rs.config()
                pose_config.enable_device(d.get_info(rs.camera_info.serial_number))
                pose_config.enable_stream(rs.stream.pose)
                self._pose_pipeline = rs.pipeline()
                self._pose_pipeline.start(pose_config)

    def _next_frameset(self):
        try:
            return self._pipeline.wait_for_frames(_WAIT_MS)
        except RuntimeError as exc:
            raise SourceError(f"realsense: camera stopped delivering frames ({exc})") from None
