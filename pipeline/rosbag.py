"""ROS bags as a frame source, read with the pure-Python ``rosbags`` package (the ``ros`` extra).

Reads ROS 1 ``.bag`` files and ROS 2 bags (a directory holding ``metadata.yaml`` with sqlite3 ``.db3``
or ``.mcap`` storage) in two topic layouts:

- realsense-ros, under any namespace NS (the ROS 1 wrapper 2.x publishes ``/camera/...``, the ROS 2
  wrapper 4.x ``/camera/camera/...``): depth ``NS/aligned_depth_to_color/image_raw`` (preferred) or
  ``NS/depth/image_rect_raw`` with its sibling ``camera_info``; colour ``NS/color/image_raw``, used only with
  the aligned depth, the one stream whose pixels are registered to colour pixels; IMU ``NS/accel/sample``,
  else ``NS/imu``.
- librealsense's own recording layout (a RealSense-SDK ``.bag``: ``/device_0/sensor_N/Depth_0/image/data``,
  ``.../info/camera_info``, ``.../option/Depth Units/value``, ``Color_0``, ``Accel_0``), read here when
  pyrealsense2 cannot be imported (``sources.open_source``). Its colour is stored unaligned and is registered
  to depth from the bag's intrinsics and depth-to-colour extrinsics (``registration.py``).

IMU frame. realsense-ros copies librealsense's motion data into ``sensor_msgs/Imu`` unchanged and stamps it
``<camera>_imu_optical_frame`` (or ``_accel_optical_frame``): axes x right, y down, z forward, parallel to the
depth optical frame because librealsense reports the D4xx depth-to-IMU rotation as the identity. That is
the SPEC's accel convention (at rest the specific force points up: a level camera reads about
(0, -9.81, 0)), so ``linear_acceleration`` is used as it is. An SDK bag stores the depth-to-accel extrinsics
(``Accel_0/tf/0``, ``p_accel = R p_depth + t``); its rotation is undone (``a_depth = R^T a_accel``), the
identity again on a D435i.
"""

import re
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FrameError, SourceError
from .frame import Frame, Intrinsics
from .geometry import matrix_from_quaternion_wxyz
from .registration import color_registered_to_depth

_IMAGE = "sensor_msgs/msg/Image"
_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
_IMU = "sensor_msgs/msg/Imu"
_TRANSFORM = "geometry_msgs/msg/Transform"
_FLOAT32 = "std_msgs/msg/Float32"

_ALIGNED_DEPTH = "/aligned_depth_to_color/image_raw"
_RAW_DEPTH = "/depth/image_rect_raw"
_SDK_STREAM = re.compile(r"^(?P<sensor>/device_\d+/sensor_\d+)/(?P<stream>(?P<kind>Depth|Color|Accel)_\d+)/")
_SDK_DATA = {"Depth": "image/data", "Color": "image/data", "Accel": "imu/data"}

_MILLIMETRE = 0.001
"""Depth scale of 16UC1 images (REP 118: millimetres), also used to store 32FC1 metres as uint16 [m]."""
_COLOR_WAIT_NS = 500_000_000
"""A colour image logged this long after a depth image is not waited for [ns]; bounds the frames held back."""

_DISTORTION_MODELS = {"": "none", "none": "none", "plumb_bob": "brown_conrady", "brown_conrady": "brown_conrady",
                      "inverse_brown_conrady": "inverse_brown_conrady",
                      "modified_brown_conrady": "modified_brown_conrady"}
"""camera_info ``distortion_model`` (lower case, spaces as underscores) -> SPEC model; realsense-ros writes
``plumb_bob``, librealsense ``Brown Conrady`` and the like."""


@dataclass(frozen=True, kw_only=True)
class _Layout:
    """Topics one bag's frames are read from; the SDK-only topics are None for realsense-ros."""

    depth: str
    camera_info: str
    color: str | None = None
    imu: str | None = None
    depth_units: str | None = None
    color_info: str | None = None
    color_extrinsics: str | None = None
    imu_extrinsics: str | None = None


class FrameSourceRosbag:
    """Frames of a ROS 1 or ROS 2 bag recorded with realsense-ros, or of a RealSense-SDK ``.bag``.

    One frame per depth image, in bag order. ``t`` is the depth header stamp [s]. Depth keeps the sensor's
    uint16 units with ``depth_scale`` 0.001 m (16UC1, REP 118) or the SDK bag's Depth Units; 32FC1 metres
    become uint16 millimetres (non-finite or beyond 65.535 m: 0). Colour and accel are taken from the
    message with the nearest header stamp within their tolerance, else left out of that frame.

    Args:
        path: A ``.bag`` file, a ROS 2 bag directory, or a ``.db3`` / ``.mcap`` storage file.
        depth_topic, camera_info_topic, color_topic, imu_topic: Topics to use instead of the discovered ones; a
            named colour topic is taken as registered to the depth (same size required).
        color_tolerance_s: Largest |colour stamp - depth stamp| that pairs them [s].
        accel_tolerance_s: Largest |IMU stamp - depth stamp| that pairs them [s]; 0.02 s spans more than
            one accel period of a D435i (63 to 250 Hz), so a dropped sample still leaves a neighbour.
    """

    def __init__(self, path: str | Path, *, depth_topic: str | None = None, camera_info_topic: str | None = None,
                 color_topic: str | None = None, imu_topic: str | None = None,
                 color_tolerance_s: float = 0.02, accel_tolerance_s: float = 0.02):
        self.path = Path(path)
        self.color_tolerance_s = float(color_tolerance_s)
        self.accel_tolerance_s = float(accel_tolerance_s)
        with _opened(self.path) as reader:
            types = {name: info.msgtype for name, info in reader.topics.items()}
            named = {"depth_topic": (depth_topic, _IMAGE), "camera_info_topic": (camera_info_topic, _CAMERA_INFO),
                     "color_topic": (color_topic, _IMAGE), "imu_topic": (imu_topic, _IMU)}
            for argument, (topic, msgtype) in named.items():
                if topic is not None and types.get(topic) != msgtype:
                    got = f"a {types[topic]}" if topic in types else "no such topic"
                    raise SourceError(f"{self.path}: {argument} {topic!r}: expected a {msgtype} topic, got {got}")
            self.layout = _find_layout(self.path, types, depth=depth_topic, camera_info=camera_info_topic,
                                       color=color_topic, imu=imu_topic)
            self.frame_count = reader.topics[self.layout.depth].msgcount
            self._read_static(reader)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def _messages(self, reader, topics: list[str]) -> Iterator[tuple[str, int, object]]:
        """Yield (topic, log time [ns], message) of ``topics``; a message that fails names itself."""
        connections = [c for c in reader.connections if c.topic in topics]
        count = 0
        try:
            for connection, log_ns, raw in reader.messages(connections):
                yield connection.topic, log_ns, reader.deserialize(raw, connection.msgtype)
                count += 1
        except _read_errors() as exc:
            raise SourceError(f"{self.path}: cannot read message {count + 1} of {', '.join(topics)} "
                              f"({_one_line(exc)})") from None

    def _read_static(self, reader) -> None:
        """Intrinsics, depth units, extrinsics and every accel sample, read once at open."""
        layout = self.layout
        static = [t for t in (layout.camera_info, layout.depth_units, layout.color_info, layout.color_extrinsics,
                              layout.imu_extrinsics) if t is not None]
        first: dict[str, object] = {}
        imu_messages = []
        for topic, _, msg in self._messages(reader, static + ([layout.imu] if layout.imu else [])):
            if topic == layout.imu:
                imu_messages.append(msg)
            else:
                first.setdefault(topic, msg)
        if layout.camera_info not in first:
            raise SourceError(f"{self.path}: no camera_info message on {layout.camera_info}")
        self.intrinsics = _intrinsics_from_camera_info(f"{self.path}: {layout.camera_info}", first[layout.camera_info])
        self.depth_scale = _MILLIMETRE
        if layout.depth_units is not None:
            if layout.depth_units not in first:
                raise SourceError(f"{self.path}: no Depth Units option ({layout.depth_units})")
            self.depth_scale = float(first[layout.depth_units].data)
        self._registration = None
        if layout.color_info is not None:
            self._registration = self._sdk_registration(first)
        # SDK colour without what registering it needs is not read at all
        self._color_topic = layout.color if layout.color_info is None or self._registration is not None else None
        imu_rotation = np.eye(3)
        if layout.imu_extrinsics in first:
            imu_rotation = _rotation_translation(first[layout.imu_extrinsics])[0]
        samples = [(_stamp_s(m.header), imu_rotation.T @ _vector(m.linear_acceleration)) for m in imu_messages]
        # a united realsense-ros IMU message sent before the first accel sample holds zeros: no measurement
        samples = sorted((s for s in samples if np.linalg.norm(s[1]) > 1e-6), key=lambda s: s[0])
        self._accel_stamps = np.array([s[0] for s in samples], dtype=np.float64)
        self._accel_values = np.array([s[1] for s in samples], dtype=np.float64).reshape(-1, 3)

    def _sdk_registration(self, first: dict) -> tuple | None:
        """(colour intrinsics, rotation, translation) to register SDK colour to depth, or None to drop colour."""
        layout = self.layout
        if layout.color_info not in first or layout.color_extrinsics not in first:
            warnings.warn(f"{self.path}: colour left out: no colour camera_info or extrinsics", stacklevel=3)
            return None
        color_intrinsics = _intrinsics_from_camera_info(f"{self.path}: {layout.color_info}", first[layout.color_info])
        if self.intrinsics.has_distortion or color_intrinsics.has_distortion:
            warnings.warn(f"{self.path}: colour left out: registering distorted images needs pyrealsense2",
                          stacklevel=3)
            return None
        return (color_intrinsics, *_rotation_translation(first[layout.color_extrinsics]))

    def __iter__(self) -> Iterator[Frame]:
        layout = self.layout
        pending: list[tuple[int, float, np.ndarray]] = []  # (log ns, stamp [s], depth) waiting for nearer colour
        colors: list[tuple[float, np.ndarray]] = []
        index = 0
        with _opened(self.path) as reader:
            topics = [layout.depth] + ([self._color_topic] if self._color_topic else [])
            try:
                for topic, log_ns, msg in self._messages(reader, topics):
                    where = f"{self.path}: {topic} message at {log_ns * 1e-9:.6f} s"
                    if topic == layout.depth:
                        pending.append((log_ns, _stamp_s(msg.header), self._depth(where, msg)))
                    else:
                        colors.append((_stamp_s(msg.header), _color(where, msg)))
                    while pending and self._color_settled(pending[0], colors, log_ns):
                        yield self._frame(index, pending.pop(0), colors)
                        index += 1
                    horizon = pending[0][1] if pending else colors[-1][0] if colors else 0.0
                    colors = [c for c in colors if c[0] >= horizon - self.color_tolerance_s]
            except SourceError:
                for item in pending:  # frames read before the bad message are kept
                    yield self._frame(index, item, colors)
                    index += 1
                raise
            for item in pending:
                yield self._frame(index, item, colors)
                index += 1

    def _color_settled(self, depth_item, colors, log_ns: int) -> bool:
        """True when no colour image still to come can be nearer to this depth image within tolerance."""
        if self._color_topic is None:
            return True
        if colors and colors[-1][0] >= depth_item[1] + self.color_tolerance_s:
            return True
        return log_ns - depth_item[0] > _COLOR_WAIT_NS

    def _depth(self, where: str, msg) -> np.ndarray:
        encoding = msg.encoding.lower()
        if encoding in ("16uc1", "mono16"):
            depth = _pixels(where, msg, np.uint16, 1)
        elif encoding == "32fc1":
            metres = _pixels(where, msg, np.float32, 1).astype(np.float64)
            valid = np.isfinite(metres) & (metres > 0.0) & (metres < 65535.5 * _MILLIMETRE)
            depth = np.where(valid, np.rint(np.where(valid, metres, 0.0) / _MILLIMETRE), 0.0).astype(np.uint16)
        else:
            raise SourceError(f"{where}: unsupported depth encoding {msg.encoding!r} (expected 16UC1, mono16 or 32FC1)")
        expected = (self.intrinsics.height, self.intrinsics.width)
        if depth.shape != expected:
            raise SourceError(f"{where}: image sizes disagree: depth {depth.shape[1]}x{depth.shape[0]}, "
                              f"camera_info {expected[1]}x{expected[0]}")
        return depth

    def _frame(self, index: int, depth_item, colors) -> Frame:
        _, t, depth = depth_item
        color = None
        near = [c for c in colors if abs(c[0] - t) <= self.color_tolerance_s]
        if near:
            color = min(near, key=lambda c: abs(c[0] - t))[1]
            if self._registration is not None:
                color = color_registered_to_depth(depth, self.depth_scale, self.intrinsics, color,
                                                  *self._registration)
            elif color.shape[:2] != depth.shape:
                raise SourceError(f"{self.path}: image sizes disagree: colour {color.shape[1]}x{color.shape[0]} "
                                  f"on {self.layout.color}, depth {depth.shape[1]}x{depth.shape[0]}")
        accel = None
        extras = {}
        nearest = _nearest(self._accel_stamps, t, self.accel_tolerance_s)
        if nearest is not None:
            accel = self._accel_values[nearest]
            extras["accel_source"] = self.layout.imu
        try:
            return Frame(index=index, t=t, depth=depth, depth_scale=self.depth_scale, intrinsics=self.intrinsics,
                         color=color, accel=accel, extras=extras)
        except FrameError as exc:
            raise SourceError(f"{self.path}: frame {index}: {exc}") from None


def _find_layout(path: Path, types: dict[str, str], *, depth, camera_info, color, imu) -> _Layout:
    """Pick the topics: named ones as given, the others discovered by message type and name."""
    images = [t for t, m in types.items() if m == _IMAGE]
    if depth is None:
        depth = _discover_depth(path, images)
    sdk = _SDK_STREAM.match(depth)
    if sdk is not None:
        return _sdk_layout(path, types, depth, sdk["sensor"], camera_info=camera_info, color=color, imu=imu)
    namespace = depth.rsplit("/", 2)[0]
    if color is None and depth.endswith(_ALIGNED_DEPTH) and types.get(namespace + "/color/image_raw") == _IMAGE:
        color = namespace + "/color/image_raw"
    if imu is None:
        imu = next((namespace + s for s in ("/accel/sample", "/imu") if types.get(namespace + s) == _IMU), None)
    camera_info = camera_info or depth.rsplit("/", 1)[0] + "/camera_info"
    if types.get(camera_info) != _CAMERA_INFO:
        raise SourceError(f"{path}: no camera_info topic for {depth} (expected {camera_info}; "
                          "name one with camera_info_topic)")
    return _Layout(depth=depth, camera_info=camera_info, color=color, imu=imu)


def _discover_depth(path: Path, images: list[str]) -> str:
    """The one depth image topic, aligned depth preferred; several cameras need ``depth_topic``."""
    aligned = [t for t in images if t.endswith(_ALIGNED_DEPTH)]
    raw = [t for t in images if t.endswith(_RAW_DEPTH)]
    sdk = [t for t in images if (m := _SDK_STREAM.match(t)) and m["kind"] == "Depth" and t.endswith("/image/data")]
    for candidates in (aligned, raw, sdk):
        if len(candidates) == 1:
            return candidates[0]
        if candidates:
            raise SourceError(f"{path}: several depth topics ({', '.join(sorted(candidates))}); "
                              "name one with depth_topic")
    raise SourceError(f"{path}: no depth image topic (expected .../aligned_depth_to_color/image_raw, "
                      f".../depth/image_rect_raw or /device_0/sensor_N/Depth_0/image/data; got {sorted(images)})")


def _sdk_layout(path: Path, types: dict[str, str], depth: str, sensor: str, *, camera_info, color, imu) -> _Layout:
    """librealsense's layout: each stream's data, info/camera_info and tf/0 (extrinsics from depth) topics."""
    def stream(kind: str) -> str | None:
        found = sorted(t for t, m in types.items() if (s := _SDK_STREAM.match(t)) and s["kind"] == kind
                       and t == f"{s[0]}{_SDK_DATA[kind]}" and m == (_IMU if kind == "Accel" else _IMAGE))
        return found[0] if found else None

    color = color or stream("Color")
    imu = imu or stream("Accel")
    prefix = depth.rsplit("/", 2)[0]
    return _Layout(depth=depth, camera_info=camera_info or prefix + "/info/camera_info", color=color, imu=imu,
                   depth_units=sensor + "/option/Depth Units/value",
                   color_info=color.rsplit("/", 2)[0] + "/info/camera_info" if color else None,
                   color_extrinsics=color.rsplit("/", 2)[0] + "/tf/0" if color else None,
                   imu_extrinsics=imu.rsplit("/", 2)[0] + "/tf/0" if imu else None)


def is_realsense_sdk_bag(path: str | Path) -> bool:
    """True when a ``.bag`` has librealsense's own topic layout (``/device_0/sensor_N/...``)."""
    with _opened(Path(path)) as reader:
        return any(_SDK_STREAM.match(topic) for topic in reader.topics)


@contextmanager
def _opened(path: Path) -> Iterator:
    """The bag opened with rosbags' ``AnyReader``, closed on leaving; ``SourceError`` when it cannot be."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise SourceError(f"{path}: the rosbags package is not available ({exc}); install exocross[ros]") from None
    if not path.exists():
        raise SourceError(f"{path}: no such file or directory")
    try:
        # ROS 2 bags recorded without type definitions (ros2 bag before Iron) decode with the stock types
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except _read_errors() as exc:
        raise SourceError(f"{path}: not a readable ROS bag ({_one_line(exc)})") from None
    try:
        yield reader
    finally:
        reader.close()


def _read_errors() -> tuple[type[BaseException], ...]:
    """What rosbags raises for a missing, unreadable, truncated or corrupt bag or message."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Rosbag1Error
    from rosbags.rosbag2 import ReaderError as Rosbag2Error

    # a message cut short fails inside the deserializer with the low-level error of the field it reads
    return AnyReaderError, Rosbag1Error, Rosbag2Error, OSError, ValueError, IndexError, KeyError


def _intrinsics_from_camera_info(where: str, info) -> Intrinsics:
    """SPEC intrinsics from a ``sensor_msgs/CameraInfo`` (ROS 1 names its arrays ``K``/``D``, ROS 2 ``k``/``d``)."""
    k = np.asarray(info.k if hasattr(info, "k") else info.K, dtype=np.float64)
    d = [float(c) for c in (info.d if hasattr(info, "d") else info.D)]
    name = info.distortion_model.strip().lower().replace(" ", "_")
    model = _DISTORTION_MODELS.get(name)
    if any(d[5:]) or (model is None and any(d)):
        raise SourceError(f"{where}: unsupported distortion model {info.distortion_model!r} with coefficients {d}")
    coeffs = (d + [0.0] * 5)[:5]
    try:
        return Intrinsics(width=int(info.width), height=int(info.height), fx=float(k[0]), fy=float(k[4]),
                          ppx=float(k[2]), ppy=float(k[5]), model=model or "none", coeffs=tuple(coeffs))
    except FrameError as exc:
        raise SourceError(f"{where}: {exc}") from None


def _pixels(where: str, msg, dtype, channels: int) -> np.ndarray:
    """Pixels of a ``sensor_msgs/Image``, shape (H, W) or (H, W, channels), native byte order, copied."""
    element = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row_bytes = msg.width * channels * element.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < row_bytes or data.size < msg.step * msg.height:
        raise SourceError(f"{where}: truncated {msg.width}x{msg.height} {msg.encoding} image "
                          f"({data.size} bytes, row step {msg.step})")
    rows = data[:msg.step * msg.height].reshape(msg.height, msg.step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(element).astype(element.newbyteorder("="))
    return pixels.reshape(msg.height, msg.width, channels) if channels > 1 else pixels


def _color(where: str, msg) -> np.ndarray:
    """RGB pixels, shape (H, W, 3), uint8, of an rgb8 or bgr8 image."""
    encoding = msg.encoding.lower()
    if encoding not in ("rgb8", "bgr8"):
        raise SourceError(f"{where}: unsupported colour encoding {msg.encoding!r} (expected rgb8 or bgr8)")
    rgb = _pixels(where, msg, np.uint8, 3)
    return np.ascontiguousarray(rgb[..., ::-1]) if encoding == "bgr8" else rgb


def _nearest(stamps: np.ndarray, t: float, tolerance: float) -> int | None:
    """Index of the stamp nearest to ``t`` in sorted ``stamps`` [s], or None when none is within ``tolerance``."""
    after = int(np.searchsorted(stamps, t))
    candidates = [i for i in (after - 1, after) if 0 <= i < stamps.size]
    if not candidates:
        return None
    best = min(candidates, key=lambda i: abs(stamps[i] - t))
    return best if abs(stamps[best] - t) <= tolerance else None


def _stamp_s(header) -> float:
    """A ``std_msgs/Header`` stamp in seconds."""
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _vector(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def _rotation_translation(transform) -> tuple[np.ndarray, np.ndarray]:
    """Rotation, shape (3, 3), and translation [m], shape (3,), of a ``geometry_msgs/Transform``."""
    q = transform.rotation
    return matrix_from_quaternion_wxyz([q.w, q.x, q.y, q.z]), _vector(transform.translation)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
