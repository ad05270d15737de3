"""RealSense sources: .bag playback against the frames decoded independently, and a missing camera."""

import json

import cv2
import numpy as np
import pytest

from exocross.pipeline import FrameSourceBag, FrameSourceRealSense, SourceError, open_source
from exocross.pipeline.geometry import matrix_from_quaternion_wxyz
from exocross.pipeline.realsense import _pose_from_rs

rs = pytest.importorskip("pyrealsense2", exc_type=ImportError)
pytestmark = pytest.mark.realsense


@pytest.fixture
def bag(realdata):
    path = realdata / "raw" / "librealsense" / "single_depth_color_640x480.bag"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    return path


def test_bag_matches_decoded_frames(bag):
    """Read depth pixels, intrinsics, scale and time identical to the rosbags decoding of the same bag."""
    meta = json.loads((bag.parent / "DERIVED_bag_metadata.json").read_text())
    with open_source(bag) as source:
        assert isinstance(source, FrameSourceBag)
        frames = list(source)
    assert len(frames) >= 1
    frame = frames[-1]
    k = meta["camera_info"]["/device_0/sensor_0/Depth_0/info/camera_info"]["K"]
    intr = frame.intrinsics
    np.testing.assert_allclose([intr.fx, intr.fy, intr.ppx, intr.ppy], [k[0], k[4], k[2], k[5]], rtol=1e-6)
    assert (intr.width, intr.height, intr.model) == (640, 480, "brown_conrady")
    assert frame.depth_scale == pytest.approx(0.001, rel=1e-6)
    stamps = {round(im["stamp"], 3): im["file"] for im in meta["images"] if "Depth" in im["topic"]}
    want = cv2.imread(str(bag.parent / stamps[round(frame.t, 3)]), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(frame.depth, want)
    assert frame.color is not None and frame.color.shape == (480, 640, 3)
    # aligned colour: the colour camera sees the scene where depth has returns
    assert frame.color[frame.depth > 0].std() > 10
    assert frame.accel is None and frame.pose is None


def test_exception_bag(tmp_path):
    """Name a missing or corrupt .bag."""
    with pytest.raises(SourceError, match="missing.bag: no such file"):
        FrameSourceBag(tmp_path / "missing.bag")
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"not a bag" * 100)
    with pytest.raises(SourceError, match="bad.bag"):
        list(FrameSourceBag(bad))


def test_exception_no_camera():
    """Say in one line that no camera is connected."""
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is attached")
    with pytest.raises(SourceError, match="no RealSense camera connected") as info:
        FrameSourceRealSense()
    assert "\n" not in str(info.value)


class _Vec:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_t265_pose_to_optical_axes():
    """Turn a T265 pose (y up, z back) into world_T_camera with optical axes (y down, z forward)."""
    angle = np.radians(30.0)  # T265 yawed left about its +y (up) axis
    pose = _Vec(rotation=_Vec(x=0.0, y=np.sin(angle / 2), z=0.0, w=np.cos(angle / 2)),
                translation=_Vec(x=0.1, y=0.2, z=-0.3))
    got = _pose_from_rs(pose)
    np.testing.assert_allclose(got.position, [0.1, -0.2, 0.3])
    rot = matrix_from_quaternion_wxyz(got.orientation_wxyz)
    # about the optical y (down) axis the same physical yaw is -30 deg
    c, s = np.cos(-angle), np.sin(-angle)
    np.testing.assert_allclose(rot, [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-12)


def test_t265_pose_without_tracking_is_none():
    """A T265 that lost tracking gives NaN (or a zero quaternion): no pose, the frame's ``pose_lost``."""
    lost = _Vec(rotation=_Vec(x=0.0, y=0.0, z=0.0, w=0.0), translation=_Vec(x=0.1, y=0.2, z=-0.3))
    assert _pose_from_rs(lost) is None
    nan = _Vec(rotation=_Vec(x=0.0, y=0.0, z=0.0, w=1.0), translation=_Vec(x=float("nan"), y=0.2, z=-0.3))
    assert _pose_from_rs(nan) is None
