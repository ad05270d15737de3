"""RealSense sources through pyrealsense2: ``.bag`` playback and a live camera (plus a T265 for pose).

pyrealsense2 is imported when a source opens, never at package import, so the rest of exocross
works without the ``realsense`` extra or libusb.

A live camera that stops delivering (unplugged, a USB reset: ``wait_for_frames`` raises RuntimeError,
"Frame didn't arrive within 2000" or a device-lost message) is not the end of the run: the live source
gives a ``camera_disconnected`` frame (``faults.disconnected_frame``) at once and after every failed
reconnect attempt, retrying with a growing delay, and goes on with the camera's frames when it is back.
A ``.bag`` that fails mid-playback is broken input (``SourceError``) as before.
"""

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .errors import SourceError
from .faults import disconnected_frame
from .frame import Frame, Intrinsics, Pose, pose_reading
from .geometry import matrix_from_quaternion_wxyz, quaternion_wxyz_from_matrix

# T265 pose axes: x right, y up, z backward. H maps them onto the optical convention (x right,
# y down, z forward); the D4xx-T265 mount is taken as parallel, as librealsense's examples do.
_T265_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])
_WAIT_MS = 2000
"""How long a read waits for a frameset [ms]: a live camera silent this long is taken as gone (the
controller has stopped on the stale step query long before, after ``planner.max_perception_age_s``)."""
ACCEL_TIMEOUT_S = 0.1
"""An accelerometer sample not renewed for this long, on the depth stream's clock, is not used (the frame's
``accel`` is None) [s]. A D4xx IMU samples at 63-250 Hz, so this is six periods or more without one: the
IMU has stalled. librealsense's pipeline then keeps handing out the last motion frame with every frameset
(same timestamp) or none at all, and either way the reading would otherwise be repeated as if current."""
RECONNECT_DELAYS_S = (0.1, 2.0)
"""A lost live camera is looked for again after the first delay, then after twice the previous delay, at
most the second [s]."""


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


def _pose_from_rs(pose_data) -> Pose | None:
    """world_T_camera in optical axes from a T265 pose (its quaternion is stored x, y, z, w); None
    where the tracker gave NaN or a zero quaternion (``pose_reading``: the frame's fault ``pose_lost``)."""
    q = pose_data.rotation
    t = pose_data.translation
    if pose_reading([t.x, t.y, t.z], [q.w, q.x, q.y, q.z]) is None:
        return None
    rot = matrix_from_quaternion_wxyz([q.w, q.x, q.y, q.z])
    rot = _T265_TO_OPTICAL @ rot @ _T265_TO_OPTICAL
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
        self._clock: _StreamClock | None = None
        """Live sources only: a bag's recorded times are kept as they are."""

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

    def _lost(self, index: int, why: str) -> Iterator[Frame]:
        """Frames to give while the camera is gone, until it streams again (live source only)."""
        raise SourceError(f"{self.name}: {why}")

    def __iter__(self) -> Iterator[Frame]:
        rs = self.rs
        accel = accel_stamp = None   # newest accelerometer sample and its own timestamp [ms]
        accel_renewed_t = None       # depth time of the first depth frame after that sample came [s]
        renewed = False
        pose = None
        index = 0
        while True:
            try:
                frameset = self._next_frameset()
            except _CameraLost as lost:
                for frame in self._lost(index, str(lost)):
                    yield frame
                    index += 1
                # readings from before the outage say nothing about the camera now
                accel = accel_stamp = accel_renewed_t = pose = None
                continue
            if frameset is None:
                return
            depth_frame = None
            pose_lost = False
            for f in frameset:
                stream = f.profile.stream_type()
                if stream == rs.stream.accel:
                    stamp = f.get_timestamp()
                    if stamp != accel_stamp:   # a stalled IMU's last frame comes again, unchanged
                        d = f.as_motion_frame().get_motion_data()
                        accel, accel_stamp, renewed = np.array([d.x, d.y, d.z]), stamp, True
                elif stream == rs.stream.pose:
                    pose = _pose_from_rs(f.as_pose_frame().get_pose_data())
                    pose_lost = pose is None
                elif stream == rs.stream.depth:
                    depth_frame = f
            if self._pose_pipeline is not None:
                try:
                    ok, pose_set = self._pose_pipeline.try_wait_for_frames(1)
                except RuntimeError:
                    ok = False
                # a 200 Hz T265 always has a pose queued by the next frame: none means it is gone or stalled,
                # and its last pose again would hold the camera still; None is bridged, then reported lost
                pose = _pose_from_rs(pose_set.get_pose_frame().get_pose_data()) if ok else None
                pose_lost = ok and pose is None
            if depth_frame is None:
                continue
            t = depth_frame.get_timestamp() / 1000.0
            t = self._clock.stamp(t) if self._clock is not None else t
            if renewed:
                accel_renewed_t, renewed = t, False
            fresh = accel_renewed_t is not None and t - accel_renewed_t <= ACCEL_TIMEOUT_S
            aligned = self._align.process(frameset)
            depth = np.asanyarray(aligned.get_depth_frame().get_data()).copy()
            color_frame = aligned.get_color_frame()
            color = None
            if color_frame:
                color = np.asanyarray(color_frame.get_data()).copy()
                if color_frame.profile.format() == rs.format.bgr8:
                    color = color[..., ::-1].copy()
            yield Frame(index=index, t=t, depth=depth, depth_scale=self.depth_scale, intrinsics=self.intrinsics,
                        color=color, accel=accel if fresh else None, pose=pose,
                        faults=("pose_lost",) if pose_lost else ())
            index += 1


class _CameraLost(Exception):
    """The live camera stopped delivering; the message is the SDK's."""


class _StreamClock:
    """Frame times of one source that stay increasing across reconnects, and the source's time now.

    A reconnected camera may restart its hardware clock: its times are then shifted to continue from the
    last one by the host time that passed. Between frames the source's time is the last frame's plus the
    host's monotonic time since it [s]."""

    def __init__(self, monotonic=time.monotonic):
        self._monotonic = monotonic
        self._offset = 0.0
        self._last: float | None = None
        self._last_host = monotonic()

    def now(self) -> float:
        """The source's time now [s], later than every time given so far, and taken as given (a stand-in's)."""
        elapsed = self._monotonic() - self._last_host
        t = elapsed if self._last is None else max(self._last + elapsed, float(np.nextafter(self._last, np.inf)))
        self._last, self._last_host = t, self._monotonic()
        return t

    def stamp(self, device_t: float) -> float:
        """The source time of a frame the camera stamped ``device_t`` [s]."""
        t = device_t + self._offset
        if self._last is not None and t <= self._last:
            estimate = self.now()
            self._offset += estimate - t
            return estimate
        self._last, self._last_host = t, self._monotonic()
        return t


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

    A camera that stops delivering is reconnected (the module docstring): the frames of the outage are
    ``camera_disconnected`` stand-ins, one at once and one after every failed attempt.

    Args:
        width, height, fps: Requested depth/colour stream mode.
        reconnect: Ride out a lost camera as above; False raises ``SourceError`` instead (``exocross
            record``: a recording holds what the camera saw, not stand-ins).
        give_up_after_s: Raise ``SourceError`` when the camera has been gone this long [s]; None: keep
            trying until the run is stopped.
        sleep: How to wait between attempts (``time.sleep``; tests pass their own).
    """

    def __init__(self, *, width: int = 640, height: int = 480, fps: int = 30, reconnect: bool = True,
                 give_up_after_s: float | None = None, sleep=time.sleep):
        super().__init__()
        rs = self.rs
        self.reconnect = reconnect
        self._clock = _StreamClock()
        self.give_up_after_s = give_up_after_s
        self._sleep = sleep
        devices = list(rs.context().query_devices())
        if not devices:
            raise SourceError("realsense: no RealSense camera connected")
        names = [d.get_info(rs.camera_info.name) for d in devices]
        depth_devices = [d for d, n in zip(devices, names) if "T265" not in n]
        if not depth_devices:
            raise SourceError(f"realsense: no depth camera connected (found {', '.join(names)})")
        camera = depth_devices[0]
        self.device_name = camera.get_info(rs.camera_info.name)
        self.serial = camera.get_info(rs.camera_info.serial_number)
        config = rs.config()
        config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        if any(s.is_motion_sensor() for s in camera.query_sensors()):
            config.enable_stream(rs.stream.accel)
        self._config = config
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
            if not self.reconnect:
                raise SourceError(f"realsense: camera stopped delivering frames ({exc})") from None
            raise _CameraLost(f"camera stopped delivering frames ({exc})") from None

    def _lost(self, index: int, why: str) -> Iterator[Frame]:
        """A ``camera_disconnected`` frame now and after each failed attempt to stream again; returns once
        the camera streams."""
        if self._pipeline is not None:
            try:
                self._pipeline.stop()   # a lost device's pipeline may already have stopped itself
            except RuntimeError:
                pass
            self._pipeline = None
        lost_at = time.monotonic()
        delay, longest = RECONNECT_DELAYS_S
        while True:
            yield disconnected_frame(index, self._clock.now(), self.intrinsics, self.depth_scale, why)
            index += 1
            if self.give_up_after_s is not None and time.monotonic() - lost_at > self.give_up_after_s:
                raise SourceError(f"realsense: camera gone for more than {self.give_up_after_s:g} s ({why})")
            self._sleep(delay)
            delay = min(2.0 * delay, longest)
            if self._restart():
                return

    def _restart(self) -> bool:
        """Stream again from the same camera (its serial number); False while it is not back."""
        rs = self.rs
        try:
            present = any(d.get_info(rs.camera_info.serial_number) == self.serial
                          for d in rs.context().query_devices())
        except RuntimeError:
            return False
        if not present:
            return False
        try:
            self._start(self._config)
        except SourceError:   # enumerated but not ready yet (firmware still booting)
            return False
        return True
