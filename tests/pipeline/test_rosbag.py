"""ROS bags through rosbags: bags written here with rosbags itself from an analytic floor, read back."""

import json
import sys

import numpy as np
import pytest

from exocross.pipeline import FrameSourceBag, Intrinsics, SourceError, open_source
from exocross.pipeline.cli import main
from exocross.pipeline.geometry import accel_from_rotation, world_from_camera

pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from exocross.pipeline.rosbag import FrameSourceRosbag  # noqa: E402

INTRINSICS = Intrinsics(width=160, height=120, fx=118.0, fy=121.0, ppx=80.7, ppy=58.3, model="brown_conrady")
CAMERA_HEIGHT_M = 0.8
PITCH = np.radians(40.0)
FPS = 15.0
T0 = 1700000000.25
KINDS = ["ros1", "sqlite3", "mcap"]


def _floor_depth_m(intr: Intrinsics, pitch: float = PITCH, height: float = CAMERA_HEIGHT_M) -> np.ndarray:
    """Depth [m], shape (H, W), of a flat floor ``height`` below a camera pitched down by ``pitch``; 0 = no hit."""
    down = world_from_camera(pitch).T @ np.array([0.0, 0.0, -1.0])
    v, u = np.indices((intr.height, intr.width), dtype=np.float64)
    along_down = (u - intr.ppx) / intr.fx * down[0] + (v - intr.ppy) / intr.fy * down[1] + down[2]
    z = np.where(along_down > 1e-6, height / np.maximum(along_down, 1e-6), 0.0)
    return np.where(z < 6.0, z, 0.0)


def _depth_mm() -> np.ndarray:
    return np.rint(_floor_depth_m(INTRINSICS) * 1000.0).astype(np.uint16)


def _color_ramp(height: int, width: int, frame: int) -> np.ndarray:
    v, u = np.indices((height, width))
    return np.stack([u % 256, v % 256, np.full_like(u, 10 * frame + 5)], axis=-1).astype(np.uint8)


class _Bag:
    """Messages for one bag, built with the typestore of its ROS version and written in log-time order."""

    def __init__(self, kind: str):
        self.kind = kind
        self.store = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
        self.types = self.store.types
        self.messages: list[tuple[str, str, int, object]] = []

    def add(self, topic: str, msgtype: str, log_s: float, msg) -> None:
        self.messages.append((topic, msgtype, round(log_s * 1e9), msg))

    def header(self, stamp_s: float, frame_id: str = "camera_depth_optical_frame"):
        sec = int(stamp_s)
        time = self.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((stamp_s - sec) * 1e9))
        extra = {"seq": 0} if self.kind == "ros1" else {}
        return self.types["std_msgs/msg/Header"](stamp=time, frame_id=frame_id, **extra)

    def image(self, topic: str, stamp_s: float, pixels: np.ndarray, encoding: str) -> None:
        channels = pixels.shape[2] if pixels.ndim == 3 else 1
        msg = self.types["sensor_msgs/msg/Image"](
            header=self.header(stamp_s), height=pixels.shape[0], width=pixels.shape[1], encoding=encoding,
            is_bigendian=0, step=pixels.shape[1] * channels * pixels.dtype.itemsize,
            data=np.ascontiguousarray(pixels).view(np.uint8).ravel())
        self.add(topic, "sensor_msgs/msg/Image", stamp_s + 0.003, msg)

    def camera_info(self, topic: str, intr: Intrinsics, model: str = "plumb_bob", log_s: float = T0) -> None:
        k = np.array([intr.fx, 0.0, intr.ppx, 0.0, intr.fy, intr.ppy, 0.0, 0.0, 1.0])
        arrays = {"D": np.array(intr.coeffs), "K": k, "R": np.eye(3).ravel(), "P": np.zeros(12)}
        if self.kind != "ros1":
            arrays = {name.lower(): value for name, value in arrays.items()}
        roi = self.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                             do_rectify=False)
        msg = self.types["sensor_msgs/msg/CameraInfo"](header=self.header(log_s), height=intr.height,
                                                       width=intr.width, distortion_model=model, binning_x=0,
                                                       binning_y=0, roi=roi, **arrays)
        self.add(topic, "sensor_msgs/msg/CameraInfo", log_s, msg)

    def imu(self, topic: str, stamp_s: float, accel: np.ndarray) -> None:
        vector = self.types["geometry_msgs/msg/Vector3"]
        msg = self.types["sensor_msgs/msg/Imu"](
            header=self.header(stamp_s, "camera_imu_optical_frame"),
            orientation=self.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9), angular_velocity=vector(x=0.0, y=0.0, z=0.0),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=vector(x=accel[0], y=accel[1], z=accel[2]),
            linear_acceleration_covariance=np.zeros(9))
        self.add(topic, "sensor_msgs/msg/Imu", stamp_s + 0.001, msg)

    def write(self, path, *, raw: dict[int, bytes] | None = None):
        """Write every message; ``raw`` replaces the bytes of the messages at those positions."""
        if self.kind == "ros1":
            writer = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if self.kind == "mcap" else StoragePlugin.SQLITE3
            writer = Writer2(path, version=9, storage_plugin=plugin)
        serialize = self.store.serialize_ros1 if self.kind == "ros1" else self.store.serialize_cdr
        connections = {}
        with writer:
            for position, (topic, msgtype, log_ns, msg) in enumerate(sorted(self.messages, key=lambda m: m[2])):
                if topic not in connections:
                    connections[topic] = writer.add_connection(topic, msgtype, typestore=self.store)
                data = (raw or {}).get(position, serialize(msg, msgtype))
                writer.write(connections[topic], log_ns, data)
        return path


def _bag_path(tmp_path, kind: str, name: str = "walk"):
    return tmp_path / (f"{name}.bag" if kind == "ros1" else name)


def _stamps(count: int) -> list[float]:
    return [T0 + i / FPS for i in range(count)]


def _imu_samples(count: int, rate: float = 200.0, gap: tuple[float, float] | None = None):
    """IMU stamps [s] and distinct accel values [m/s^2] (gravity plus a per-sample offset along x)."""
    stamps = np.arange(T0 - 0.05, T0 + count / FPS + 0.05, 1.0 / rate) + 0.0013
    if gap is not None:
        stamps = stamps[(stamps < gap[0]) | (stamps > gap[1])]
    gravity = accel_from_rotation(world_from_camera(PITCH))
    return stamps, [gravity + np.array([0.001 * i, 0.0, 0.0]) for i in range(stamps.size)]


def _realsense_ros_bag(tmp_path, kind: str, *, namespace: str = "/camera", aligned: bool = True,
                       color: bool = True, imu: str = "imu", count: int = 4, gap=None, depth_encoding: str = "16UC1",
                       color_size: tuple[int, int] | None = None, name: str = "walk"):
    """A realsense-ros-like bag: depth (aligned or raw) with camera_info, colour, IMU; returns (path, bag)."""
    bag = _Bag(kind)
    depth_dir = f"{namespace}/aligned_depth_to_color" if aligned else f"{namespace}/depth"
    bag.camera_info(f"{depth_dir}/camera_info", INTRINSICS)
    depth = _depth_mm()
    for i, stamp in enumerate(_stamps(count)):
        if depth_encoding == "32FC1":
            bag.image(f"{depth_dir}/{'image_raw' if aligned else 'image_rect_raw'}", stamp,
                      depth.astype(np.float32) / np.float32(1000.0), "32FC1")
        else:
            bag.image(f"{depth_dir}/{'image_raw' if aligned else 'image_rect_raw'}", stamp, depth, depth_encoding)
        if color:
            h, w = color_size or (INTRINSICS.height, INTRINSICS.width)
            bag.image(f"{namespace}/color/image_raw", stamp + 0.002, _color_ramp(h, w, i)[..., ::-1].copy(), "bgr8")
    stamps, values = _imu_samples(count, gap=gap)
    for stamp, value in zip(stamps, values):
        bag.imu(f"{namespace}/{imu}", stamp, value)
    return bag.write(_bag_path(tmp_path, kind, name)), bag


@pytest.mark.parametrize("namespace", ["/camera", "/camera/camera"])
@pytest.mark.parametrize("kind", KINDS)
def test_smoke(tmp_path, kind, namespace):
    """Read every depth frame of a realsense-ros bag with its intrinsics, stamps, colour and accel."""
    path, _ = _realsense_ros_bag(tmp_path, kind, namespace=namespace)
    with open_source(path) as source:
        assert isinstance(source, FrameSourceRosbag)
        assert source.frame_count == 4
        assert source.layout.depth == f"{namespace}/aligned_depth_to_color/image_raw"
        frames = list(source)
    assert [f.index for f in frames] == [0, 1, 2, 3]
    want_m = _floor_depth_m(INTRINSICS)
    for i, (frame, stamp) in enumerate(zip(frames, _stamps(4))):
        assert frame.t == pytest.approx(stamp, abs=1e-6)
        assert frame.intrinsics == INTRINSICS
        assert frame.depth_scale == 0.001
        np.testing.assert_array_equal(frame.depth, _depth_mm())
        np.testing.assert_allclose(frame.depth * frame.depth_scale, want_m, atol=0.0005 + 1e-12)
        np.testing.assert_array_equal(frame.color, _color_ramp(INTRINSICS.height, INTRINSICS.width, i))
        assert frame.accel is not None and frame.extras["accel_source"] == f"{namespace}/imu"


@pytest.mark.parametrize("kind", ["ros1", "sqlite3"])
def test_accel_matched_by_stamp(tmp_path, kind):
    """Give each frame the IMU sample nearest its depth stamp, and none where no sample is within tolerance."""
    gap = (T0 + 2 / FPS - 0.03, T0 + 2 / FPS + 0.03)
    path, _ = _realsense_ros_bag(tmp_path, kind, imu="accel/sample", gap=gap)
    frames = list(FrameSourceRosbag(path, accel_tolerance_s=0.02))
    stamps, values = _imu_samples(4, gap=gap)
    for frame in frames:
        nearest = int(np.argmin(np.abs(stamps - frame.t)))
        if abs(stamps[nearest] - frame.t) <= 0.02:
            np.testing.assert_array_equal(frame.accel, values[nearest])
        else:
            assert frame.accel is None and "accel_source" not in frame.extras
    assert [f.accel is None for f in frames] == [False, False, True, False]


def test_color_only_when_registered(tmp_path):
    """Leave colour out for unaligned depth and for colour too far in time; reject a colour of another size."""
    raw_path, _ = _realsense_ros_bag(tmp_path, "ros1", aligned=False, name="raw")
    frames = list(open_source(raw_path))
    assert len(frames) == 4 and all(f.color is None for f in frames)
    frames = list(FrameSourceRosbag(_realsense_ros_bag(tmp_path, "ros1", name="late")[0], color_tolerance_s=0.001))
    assert all(f.color is None for f in frames)
    small, _ = _realsense_ros_bag(tmp_path, "ros1", color_size=(60, 80), name="small")
    with pytest.raises(SourceError, match=r"small\.bag: image sizes disagree: colour 80x60"):
        list(FrameSourceRosbag(small))


def test_float_depth_in_metres(tmp_path):
    """Store 32FC1 metres as uint16 millimetres with depth_scale 0.001."""
    path, _ = _realsense_ros_bag(tmp_path, "sqlite3", depth_encoding="32FC1")
    frame = next(iter(FrameSourceRosbag(path)))
    np.testing.assert_array_equal(frame.depth, _depth_mm())
    assert frame.depth_scale == 0.001


def test_named_topics(tmp_path):
    """Use topics named explicitly, and say which named topic is absent."""
    path, _ = _realsense_ros_bag(tmp_path, "ros1", aligned=False, name="named")
    source = FrameSourceRosbag(path, depth_topic="/camera/depth/image_rect_raw", color_topic="/camera/color/image_raw")
    assert all(f.color is not None for f in source)
    with pytest.raises(SourceError, match=r"named\.bag: imu_topic '/cam/imu': expected a sensor_msgs/msg/Imu topic, "
                                          r"got no such topic"):
        FrameSourceRosbag(path, imu_topic="/cam/imu")


def test_edge_several_cameras(tmp_path):
    """Ask for depth_topic when two cameras' depth topics are recorded."""
    bag = _Bag("ros1")
    for namespace in ("/front", "/back"):
        bag.camera_info(f"{namespace}/depth/camera_info", INTRINSICS)
        bag.image(f"{namespace}/depth/image_rect_raw", T0, _depth_mm(), "16UC1")
    path = bag.write(tmp_path / "two.bag")
    with pytest.raises(SourceError, match="several depth topics .*name one with depth_topic"):
        FrameSourceRosbag(path)
    assert FrameSourceRosbag(path, depth_topic="/back/depth/image_rect_raw").frame_count == 1


def _one_line_error(path, **kwargs) -> str:
    with pytest.raises(SourceError) as info:
        list(FrameSourceRosbag(path, **kwargs))
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def test_exception(tmp_path):
    """Name the bag and the problem for every kind of bad input."""
    assert "no such file" in _one_line_error(tmp_path / "missing.bag")
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"not a bag" * 100)
    assert "not a readable ROS bag" in _one_line_error(garbage)
    whole, _ = _realsense_ros_bag(tmp_path, "ros1", name="whole")
    truncated = tmp_path / "truncated.bag"
    truncated.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    assert "not a readable ROS bag" in _one_line_error(truncated)

    no_depth = _Bag("ros1")
    no_depth.camera_info("/camera/color/camera_info", INTRINSICS)
    no_depth.image("/camera/color/image_raw", T0, _color_ramp(120, 160, 0), "rgb8")
    assert "no depth image topic" in _one_line_error(no_depth.write(tmp_path / "nodepth.bag"))

    no_info = _Bag("sqlite3")
    no_info.image("/camera/depth/image_rect_raw", T0, _depth_mm(), "16UC1")
    assert "no camera_info topic" in _one_line_error(no_info.write(tmp_path / "noinfo"))

    encoding, _ = _realsense_ros_bag(tmp_path, "ros1", depth_encoding="8UC1", name="encoding")
    assert "unsupported depth encoding '8UC1'" in _one_line_error(encoding)

    sizes = _Bag("ros1")
    sizes.camera_info("/camera/depth/camera_info", INTRINSICS)
    sizes.image("/camera/depth/image_rect_raw", T0, _depth_mm()[:60, :80], "16UC1")
    assert "image sizes disagree: depth 80x60, camera_info 160x120" in _one_line_error(sizes.write(tmp_path / "s.bag"))


@pytest.mark.parametrize("kind", ["ros1", "sqlite3"])
def test_edge_corrupt_message_keeps_earlier_frames(tmp_path, kind):
    """Yield the frames before a corrupt depth message, then raise naming the bag."""
    bag = _Bag(kind)
    bag.camera_info("/camera/depth/camera_info", INTRINSICS)
    for stamp in _stamps(4):
        bag.image("/camera/depth/image_rect_raw", stamp, _depth_mm(), "16UC1")
    path = bag.write(_bag_path(tmp_path, kind, "corrupt"), raw={3: b"\x00\x01\x00"})  # the third depth image
    frames = []
    with pytest.raises(SourceError, match="cannot read message 3 of /camera/depth/image_rect_raw") as info:
        for frame in FrameSourceRosbag(path):
            frames.append(frame)
    assert str(path) in str(info.value)
    assert len(frames) == 2


def test_routing(tmp_path, monkeypatch):
    """Route ROS 2 directories and their storage files, and realsense-ros .bag files, to the rosbags source."""
    sqlite_dir, _ = _realsense_ros_bag(tmp_path, "sqlite3", name="db")
    mcap_dir, _ = _realsense_ros_bag(tmp_path, "mcap", name="mc")
    for spec in (sqlite_dir, next(sqlite_dir.glob("*.db3")), mcap_dir, next(mcap_dir.glob("*.mcap"))):
        source = open_source(spec)
        assert isinstance(source, FrameSourceRosbag) and source.path in (sqlite_dir, mcap_dir)
    ros1, _ = _realsense_ros_bag(tmp_path, "ros1", name="ros1")
    assert isinstance(open_source(ros1), FrameSourceRosbag)
    monkeypatch.setitem(sys.modules, "rosbags", None)  # without rosbags nor pyrealsense2: name both extras
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(SourceError, match=r"ros1\.bag: reading a \.bag needs rosbags .*pyrealsense2"):
        open_source(ros1)


def test_end_to_end(tmp_path):
    """Run ``exocross run BAG`` and find the floor at the camera's analytic height."""
    path, _ = _realsense_ros_bag(tmp_path, "ros1", count=3)
    out = tmp_path / "results.jsonl"
    assert main(["run", str(path), "--out", str(out), "--device", "cpu", "--quiet"]) == 0
    results = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(results) == 3
    for result in results:
        assert result["ground"]["detected"]
        assert result["ground"]["camera_height_m"] == pytest.approx(CAMERA_HEIGHT_M, abs=0.01)


@pytest.mark.realsense
def test_sdk_bag_without_pyrealsense2_matches_it(realdata, monkeypatch):
    """Play the librealsense bag through rosbags when pyrealsense2 is missing, with the frames pyrealsense2 gives."""
    pytest.importorskip("pyrealsense2", exc_type=ImportError)
    bag = realdata / "raw" / "librealsense" / "single_depth_color_640x480.bag"
    if not bag.is_file():
        pytest.skip(f"{bag} not found")
    assert isinstance(open_source(bag), FrameSourceBag)
    reference = list(FrameSourceBag(bag))
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    source = open_source(bag)
    assert isinstance(source, FrameSourceRosbag) and source.frame_count == 2
    frames = {round(f.t, 6): f for f in FrameSourceRosbag(bag, color_tolerance_s=0.3)}
    for want in reference:
        got = frames[round(want.t, 6)]
        np.testing.assert_array_equal(got.depth, want.depth)
        assert got.intrinsics == want.intrinsics and got.depth_scale == want.depth_scale
        assert got.accel is None and want.accel is None
        # colour registered in NumPy against librealsense's own alignment of the same frame
        difference = np.abs(got.color.astype(int) - want.color.astype(int)).max(axis=-1)[want.depth > 0]
        assert np.mean(difference == 0) > 0.7 and np.mean(difference < 20) > 0.95


def _sdk_bag(path, color_coeffs=(0.0,) * 5):
    """A bag in librealsense's layout; returns it with the depth scale, colour intrinsics and depth-to-colour
    rotation and translation it stores."""
    bag = _Bag("ros1")
    sensor = "/device_0/sensor_"
    depth_scale = float(np.float32(0.0005))
    depth = np.rint(_floor_depth_m(INTRINSICS) / depth_scale).astype(np.uint16)
    color_intr = Intrinsics(width=200, height=150, fx=150.0, fy=152.0, ppx=99.2, ppy=76.1,
                            model="inverse_brown_conrady", coeffs=color_coeffs)
    angle = np.radians(2.0)
    quaternion = [0.0, np.sin(angle / 2), 0.0, np.cos(angle / 2)]  # x, y, z, w: 2 degrees about y
    rotation = np.array([[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0], [-np.sin(angle), 0.0, np.cos(angle)]])
    translation = np.array([0.015, 0.001, 0.0005])
    accel_rotation = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 degrees about z

    def transform(topic, quat, shift):
        msg = bag.types["geometry_msgs/msg/Transform"](
            translation=bag.types["geometry_msgs/msg/Vector3"](x=shift[0], y=shift[1], z=shift[2]),
            rotation=bag.types["geometry_msgs/msg/Quaternion"](x=quat[0], y=quat[1], z=quat[2], w=quat[3]))
        bag.add(topic, "geometry_msgs/msg/Transform", T0, msg)

    bag.camera_info(f"{sensor}0/Depth_0/info/camera_info", INTRINSICS, model="Brown Conrady")
    bag.add(f"{sensor}0/option/Depth Units/value", "std_msgs/msg/Float32", T0,
            bag.types["std_msgs/msg/Float32"](data=depth_scale))
    bag.camera_info(f"{sensor}1/Color_0/info/camera_info", color_intr, model="Inverse Brown Conrady")
    transform(f"{sensor}1/Color_0/tf/0", quaternion, translation)
    transform(f"{sensor}2/Accel_0/tf/0", [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)], [0.0, 0.0, 0.0])
    v, u = np.indices((color_intr.height, color_intr.width))
    coded = np.stack([u, v, np.full_like(u, 200)], axis=-1).astype(np.uint8)  # each pixel holds its (u, v)
    gravity = accel_from_rotation(world_from_camera(PITCH))
    for stamp in _stamps(2):
        bag.image(f"{sensor}0/Depth_0/image/data", stamp, depth, "mono16")
        bag.image(f"{sensor}1/Color_0/image/data", stamp + 0.004, coded, "rgb8")
        bag.imu(f"{sensor}2/Accel_0/imu/data", stamp + 0.002, accel_rotation @ gravity)
    return bag.write(path), depth_scale, color_intr, rotation, translation


def test_sdk_layout_registers_colour(tmp_path, monkeypatch):
    """Read a librealsense-layout bag: Depth Units, colour registered through the stored extrinsics, accel
    rotated out of the accel stream's frame, all against the analytic floor."""
    path, depth_scale, color_intr, rotation, translation = _sdk_bag(tmp_path / "sdk.bag")
    depth = np.rint(_floor_depth_m(INTRINSICS) / depth_scale).astype(np.uint16)
    gravity = accel_from_rotation(world_from_camera(PITCH))
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    source = open_source(path)
    assert isinstance(source, FrameSourceRosbag) and source.frame_count == 2
    frame = next(iter(source))
    assert frame.depth_scale == depth_scale and frame.intrinsics == INTRINSICS
    np.testing.assert_array_equal(frame.depth, depth)
    np.testing.assert_allclose(frame.accel, gravity, atol=1e-9)

    # where each depth pixel's point lands in the colour camera, computed here on its own
    rows, cols = np.indices(depth.shape)
    z = depth * depth_scale
    points = np.stack([(cols - INTRINSICS.ppx) / INTRINSICS.fx * z, (rows - INTRINSICS.ppy) / INTRINSICS.fy * z, z],
                      axis=-1) @ rotation.T + translation
    with np.errstate(divide="ignore", invalid="ignore"):
        u_want = color_intr.fx * points[..., 0] / points[..., 2] + color_intr.ppx
        v_want = color_intr.fy * points[..., 1] / points[..., 2] + color_intr.ppy
    seen = (depth > 0) & (u_want > -0.5) & (u_want < color_intr.width - 0.5) & (v_want > -0.5) & \
        (v_want < color_intr.height - 0.5)
    assert seen.mean() > 0.5 and not seen.all()
    assert np.all(frame.color[seen, 2] == 200) and np.all(frame.color[~seen] == 0)
    assert np.abs(frame.color[seen, 0] - u_want[seen]).max() <= 0.5 + 1e-6
    assert np.abs(frame.color[seen, 1] - v_want[seen]).max() <= 0.5 + 1e-6


def test_edge_sdk_distorted_colour_left_out(tmp_path):
    """Leave colour out, with a warning, when the SDK bag's colour stream has distortion coefficients."""
    path = _sdk_bag(tmp_path / "d455.bag", color_coeffs=(0.1, -0.05, 0.0, 0.0, 0.01))[0]
    with pytest.warns(UserWarning, match=r"d455\.bag: colour left out"):
        source = FrameSourceRosbag(path)
    frames = list(source)
    assert len(frames) == 2 and all(f.color is None and f.accel is not None for f in frames)
