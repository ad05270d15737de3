"""Recording directory reader and writer (SPEC section 2)."""

import json
import shutil

import numpy as np
import pytest

from exocross.pipeline import (DemoSceneConfig, FrameSourceDemo, FrameSourceRecording, RecordingWriter,
                               SourceError, open_source)


def _frames_equal(a, b):
    assert (a.index, a.t, a.depth_scale, a.intrinsics) == (b.index, b.t, b.depth_scale, b.intrinsics)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.color, b.color)
    np.testing.assert_array_equal(a.accel, b.accel)
    np.testing.assert_array_equal(a.pose.position, b.pose.position)
    np.testing.assert_array_equal(a.pose.orientation_wxyz, b.pose.orientation_wxyz)
    assert a.extras == b.extras


def test_round_trip(tmp_path):
    """Write rendered frames and read back identical pixels, times, IMU and poses."""
    config = DemoSceneConfig(width=64, height=48, fx=40.0, fy=40.0, frame_count=3, roll_deg=2.5)
    source = FrameSourceDemo(config, device="cpu")
    written = list(source)
    with RecordingWriter(tmp_path / "rec", source.intrinsics, config.depth_scale, extra_meta={"sensor": "x"}) as w:
        for frame in written:
            w.write(frame)
    reader = open_source(tmp_path / "rec")
    assert isinstance(reader, FrameSourceRecording)
    assert reader.frame_count == 3 and reader.meta["sensor"] == "x"
    read = list(reader)
    assert len(read) == 3
    for a, b in zip(written, read):
        _frames_equal(a, b)


def test_writer_rejects_non_empty_dir_and_time_reversal(tmp_path, demo_fixture):
    """Refuse to overwrite a recording and to write frames out of time order."""
    frames = list(FrameSourceRecording(demo_fixture))
    with pytest.raises(SourceError, match="not empty"):
        RecordingWriter(demo_fixture, frames[0].intrinsics, 0.001)
    with RecordingWriter(tmp_path / "r", frames[0].intrinsics, frames[0].depth_scale) as w:
        w.write(frames[1])
        with pytest.raises(SourceError, match="back in time"):
            w.write(frames[0])


def test_fixture_matches_generator(demo_fixture):
    """Keep fixtures/ in step with the renderer that made it (fixtures/make_fixtures.py)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_fixtures", demo_fixture.parent / "make_fixtures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rendered = list(FrameSourceDemo(module.FIXTURES["demo_160x120"], device="cpu"))
    stored = list(FrameSourceRecording(demo_fixture))
    assert len(rendered) == len(stored)
    for a, b in zip(rendered, stored):
        _frames_equal(a, b)


@pytest.fixture
def broken(tmp_path, demo_fixture):
    """A writable copy of the demo fixture to corrupt."""
    path = tmp_path / "rec"
    shutil.copytree(demo_fixture, path)
    return path


def _collect(path):
    got = []
    with pytest.raises(SourceError) as info:
        for frame in FrameSourceRecording(path):
            got.append(frame.index)
    return got, str(info.value)


def test_edge_missing_depth_file(broken):
    """Name the missing depth PNG and keep the frames before it."""
    (broken / "depth" / "000002.png").unlink()
    got, msg = _collect(broken)
    assert got == [0, 1] and "000002.png" in msg and "no such file" in msg


def test_edge_truncated_png(broken):
    """Name a truncated depth PNG."""
    path = broken / "depth" / "000001.png"
    path.write_bytes(path.read_bytes()[:200])
    got, msg = _collect(broken)
    assert got == [0] and "000001.png" in msg


def test_edge_bad_jsonl_line(broken):
    """Name frames.jsonl and its line when a line is not JSON."""
    lines = (broken / "frames.jsonl").read_text().splitlines()
    lines[2] = lines[2][:25]
    (broken / "frames.jsonl").write_text("\n".join(lines) + "\n")
    got, msg = _collect(broken)
    assert got == [0, 1] and "frames.jsonl:3" in msg


def test_edge_wrong_size_depth(broken):
    """Name a depth image whose size disagrees with meta.json."""
    import cv2

    cv2.imwrite(str(broken / "depth" / "000000.png"), np.zeros((10, 12), np.uint16))
    got, msg = _collect(broken)
    assert got == [] and "000000.png" in msg and "12x10" in msg


@pytest.mark.parametrize("entry, match", [
    ({"index": 0, "t": 0.0}, "missing key 'depth'"),
    ({"index": 0, "t": 0.0, "depth": "depth/000000.png", "accel": [0, "x", 1]}, "accel"),
    ([1, 2], "JSON object"),
])
def test_edge_bad_entry(broken, entry, match):
    """Report malformed frame entries with file and line."""
    (broken / "frames.jsonl").write_text(json.dumps(entry) + "\n")
    got, msg = _collect(broken)
    assert got == [] and "frames.jsonl:1" in msg and match in msg


def test_exception_meta(tmp_path, broken):
    """Reject a missing or foreign meta.json with the file named."""
    with pytest.raises(SourceError, match="meta.json: no such file"):
        FrameSourceRecording(tmp_path)
    (broken / "meta.json").write_text('{"format": "other"}')
    with pytest.raises(SourceError, match="meta.json: expected format"):
        FrameSourceRecording(broken)


def test_realdata_recordings(realdata):
    """Read every shared recording: sizes from meta.json, colour present, IMU where recorded."""
    for name, has_accel in [("polylidar_d435_basement", True), ("felix_d4xx_floor_boxes", False),
                            ("stairs_kinect2_exoskeleton", True)]:
        source = FrameSourceRecording(realdata / "recordings" / name)
        frames = list(source)
        assert len(frames) == source.frame_count > 0
        for f in frames:
            assert f.shape == (source.intrinsics.height, source.intrinsics.width)
            assert f.color is not None and (f.accel is not None) == has_accel
            assert (f.depth > 0).mean() > 0.5
