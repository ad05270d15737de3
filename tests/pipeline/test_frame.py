"""Frame, Intrinsics and Pose validation."""

import numpy as np
import pytest

from exocross.pipeline import Frame, FrameError, Intrinsics, Pose
from exocross.pipeline.frame import pose_reading

INTR = Intrinsics(width=4, height=3, fx=2.0, fy=2.0, ppx=1.5, ppy=1.0)


def _frame(**overrides):
    args = dict(index=0, t=0.0, depth=np.zeros((3, 4), np.uint16), depth_scale=0.001, intrinsics=INTR)
    args.update(overrides)
    return Frame(**args)


def test_smoke():
    """Build a frame with every optional part."""
    pose = Pose(position=[0, 0, 1], orientation_wxyz=[1, 0, 0, 0])
    frame = _frame(color=np.zeros((3, 4, 3), np.uint8), accel=[0.0, -9.81, 0.0], pose=pose)
    assert frame.shape == (3, 4)
    assert frame.accel.dtype == np.float64


@pytest.mark.parametrize("overrides, match", [
    (dict(depth=np.zeros((3, 4), np.float32)), "uint16"),
    (dict(depth=np.zeros((4, 3), np.uint16)), "shape"),
    (dict(depth_scale=float("nan")), "depth_scale"),
    (dict(depth_scale=0.0), "depth_scale"),
    (dict(color=np.zeros((3, 4), np.uint8)), "color"),
    (dict(color=np.zeros((3, 4, 3), np.float32)), "color"),
    (dict(accel=[1.0, 2.0]), "accel"),
    (dict(accel=[0.0, "x", 1.0]), "accel"),
    (dict(t=float("inf")), "t"),
])
def test_exception(overrides, match):
    """Reject malformed arrays and non-finite values with FrameError."""
    with pytest.raises(FrameError, match=match):
        _frame(**overrides)


@pytest.mark.parametrize("accel, fault", [([0.0, float("nan"), 1.0], "accel_nonfinite"),
                                          ([0.0, -float("inf"), 1.0], "accel_nonfinite"),
                                          ([0.0, 0.0, 0.0], "accel_zero")])
def test_a_bad_accelerometer_sample_is_a_fault_not_an_error(accel, fault):
    """What a live IMU produces now and then is this frame's fault: the sample is dropped, the frame kept."""
    frame = _frame(accel=accel)
    assert frame.accel is None and frame.faults == (fault,)
    assert _frame(accel=[0.0, -9.81, 0.0]).faults == ()


@pytest.mark.parametrize("position, quaternion", [([float("nan"), 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
                                                  ([0.0, 0.0, 0.0], [float("inf"), 0.0, 0.0, 0.0]),
                                                  ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])])
def test_a_pose_tracker_without_a_pose_gives_none(position, quaternion):
    """NaN, infinity or a zero quaternion: the tracker had no pose (the frame's fault ``pose_lost``)."""
    assert pose_reading(position, quaternion) is None
    pose = pose_reading([0.1, 0.2, 0.3], [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(pose.position, [0.1, 0.2, 0.3])


@pytest.mark.parametrize("position, quaternion", [([0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
                                                  ([0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0])])
def test_a_pose_that_no_tracker_gives_is_broken_input(position, quaternion):
    with pytest.raises(FrameError):
        pose_reading(position, quaternion)


@pytest.mark.parametrize("kwargs, match", [
    (dict(fx=float("nan")), "finite"),
    (dict(fy=-1.0), "fx, fy > 0"),
    (dict(width=0), "width"),
    (dict(coeffs=(0.0, 0.0, 0.0)), "5 distortion"),
    (dict(model="fisheye9"), "model"),
])
def test_exception_intrinsics(kwargs, match):
    """Reject non-finite or impossible intrinsics."""
    args = dict(width=4, height=3, fx=2.0, fy=2.0, ppx=1.5, ppy=1.0)
    args.update(kwargs)
    with pytest.raises(FrameError, match=match):
        Intrinsics(**args)


def test_intrinsics_json_round_trip():
    """Round-trip intrinsics through the meta.json object."""
    intr = Intrinsics(width=640, height=480, fx=390.4, fy=390.5, ppx=331.4, ppy=242.2,
                      model="brown_conrady", coeffs=(0.1, -0.02, 0.001, 0.0, 0.003))
    assert Intrinsics.from_json(intr.to_json()) == intr
    assert intr.has_distortion and not INTR.has_distortion


def test_exception_pose():
    """Reject a quaternion that is not unit length."""
    with pytest.raises(FrameError, match="unit quaternion"):
        Pose(position=[0, 0, 0], orientation_wxyz=[1, 1, 0, 0])
