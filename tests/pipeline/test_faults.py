"""Per-frame sensor faults: the frame's result reports them in the safe state, the run goes on, the
next good frame recovers; broken input stays the one-line error."""

import dataclasses
import json

import numpy as np
import pytest

from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception, PerceptionConfig
from exocross.pipeline.cli import main, make_tracker
from exocross.pipeline.faults import STANDARD_GRAVITY, SensorFaultConfig, sensor_faults
from exocross.pipeline.recording import RecordingWriter

SCENE = DemoSceneConfig.walk(width=160, height=120, fx=96.0, fy=96.0, frame_count=6, seed=5)


@pytest.fixture(scope="module")
def frames():
    return list(FrameSourceDemo(SCENE, device="cpu"))


def _faulty(frame, kind: str):
    """``frame`` with one sensor fault of ``kind``, built as a source would build it."""
    if kind == "accel_nonfinite":
        return dataclasses.replace(frame, accel=np.array([np.nan, -9.8, 0.0]), faults=())
    if kind == "accel_zero":
        return dataclasses.replace(frame, accel=np.zeros(3), faults=())
    if kind == "accel_implausible":   # a knock: 5 g along the measured direction
        return dataclasses.replace(frame, accel=frame.accel / np.linalg.norm(frame.accel) * 5.0 * STANDARD_GRAVITY)
    if kind == "depth_empty":
        return dataclasses.replace(frame, depth=np.zeros_like(frame.depth))
    if kind == "depth_beyond_range":  # saturated: every reading far beyond max_range_m
        return dataclasses.replace(frame, depth=np.full_like(frame.depth, 60000))
    if kind == "color_missing":
        return dataclasses.replace(frame, color=None)
    raise ValueError(kind)


EXPECTED = {"accel_nonfinite": "accel_nonfinite", "accel_zero": "accel_zero", "accel_implausible": "accel_implausible",
            "depth_empty": "depth_empty", "depth_beyond_range": "depth_empty", "color_missing": "color_missing"}


@pytest.mark.parametrize("kind", sorted(EXPECTED))
def test_a_faulted_frame_is_safe_and_the_next_recovers(frames, kind):
    """Frame 2 carries the fault: its result says so, has no ground, no obstacles and decision stop;
    frames 3 on give what perception gives them without the fault in the run (recovery, no trace)."""
    perception = Perception(PerceptionConfig())
    results = [perception.process(_faulty(f, kind) if f.index == 2 else f).to_json() for f in frames]
    faulted = results[2]
    assert faulted["faults"] == [EXPECTED[kind]]
    assert faulted["ground"]["detected"] is False and EXPECTED[kind] in faulted["ground"]["reason"]
    assert faulted["obstacles"] == [] and faulted["path"]["decision"] == "stop"
    clean = Perception(PerceptionConfig())
    reference = [clean.process(f).to_json() for f in frames]
    for got, want in zip(results[3:], reference[3:]):
        assert "faults" not in got and got["ground"]["detected"]
        assert got["ground"]["camera_height_m"] == pytest.approx(want["ground"]["camera_height_m"], abs=1e-4)
        assert [o["is_obstacle"] for o in got["obstacles"]] == [o["is_obstacle"] for o in want["obstacles"]]
        assert got["path"]["decision"] == want["path"]["decision"]


def test_no_colour_from_the_start_is_no_fault(frames):
    """A depth-only source is legal: only colour that stops coming is a fault."""
    perception = Perception(PerceptionConfig())
    results = [perception.process(dataclasses.replace(f, color=None)).to_json() for f in frames]
    assert all("faults" not in r and r["ground"]["detected"] for r in results)


def test_fault_thresholds(frames):
    """The accelerometer's plausible band and the empty-depth share, on either side of each bound."""
    frame = frames[0]
    unit = frame.accel / np.linalg.norm(frame.accel)
    config = SensorFaultConfig()
    low, high = config.accel_min_g, config.accel_max_g
    for g, faulted in [(low - 0.05, True), (low + 0.05, False), (1.0, False), (high - 0.05, False), (high + 0.05, True)]:
        got = sensor_faults(dataclasses.replace(frame, accel=unit * g * STANDARD_GRAVITY), config, 3.0, True)
        assert (got == ["accel_implausible"]) == faulted, g
    depth = np.zeros_like(frame.depth)
    share = int(np.ceil(config.min_depth_fraction * depth.size))
    depth.flat[:share] = 1000
    assert sensor_faults(dataclasses.replace(frame, depth=depth), config, 3.0, True) == []
    depth.flat[share - 1] = 0
    assert sensor_faults(dataclasses.replace(frame, depth=depth), config, 3.0, True) == ["depth_empty"]


def test_the_step_query_is_untrustworthy_on_a_faulted_frame(frames):
    """The controller's input: a faulted frame leaves no ground, so the step query refuses to vouch for
    the path ("no ground") until a good frame comes; tracks made before are kept."""
    perception = Perception(PerceptionConfig())
    tracker = make_tracker("positional", PerceptionConfig())
    trust = []
    for f in frames:
        f = _faulty(f, "accel_nonfinite") if f.index == 3 else f
        tracker.update(perception.process(f), f)
        query = tracker.query(f.t)
        trust.append((query.trustworthy, "no ground" in query.reasons, len(query.obstacles)))
    assert [t for t, _, _ in trust] == [True, True, True, False, True, True]
    assert trust[3][1] and trust[3][2] == trust[2][2] > 0


def test_run_goes_on_over_a_nan_accelerometer_line(tmp_path, frames):
    """``exocross run`` on a recording with a NaN and a zero accelerometer sample: exit 0, every frame a
    result, those two reporting their fault; an entry that is not three numbers is still broken input."""
    recording = tmp_path / "rec"
    with RecordingWriter(recording, frames[0].intrinsics, frames[0].depth_scale) as writer:
        for f in frames:
            writer.write(dataclasses.replace(f, pose=None))
    lines = (recording / "frames.jsonl").read_text().splitlines()
    entries = [json.loads(line) for line in lines]
    entries[1]["accel"] = [float("nan"), -9.8, 0.0]
    entries[4]["accel"] = [0.0, 0.0, 0.0]
    (recording / "frames.jsonl").write_text("".join(json.dumps(e) + "\n" for e in entries))
    out = tmp_path / "results.jsonl"
    assert main(["run", str(recording), "--out", str(out), "--device", "cpu", "-q"]) == 0
    results = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r.get("faults", []) for r in results] == [[], ["accel_nonfinite"], [], [], ["accel_zero"], []]
    assert all(r["path"]["decision"] == "stop" for r in results if "faults" in r)
    assert all(r["ground"]["detected"] for r in results if "faults" not in r)

    entries[2]["accel"] = [0.0, "x", 1.0]
    (recording / "frames.jsonl").write_text("".join(json.dumps(e) + "\n" for e in entries))
    assert main(["run", str(recording), "--out", str(out), "--device", "cpu", "-q"]) == 2
    assert len(out.read_text().splitlines()) == 2


def test_overlay_of_a_faulted_frame(tmp_path, frames):
    """Views draw a faulted frame without outlines (its stages never ran), also as the very first frame."""
    from exocross.pipeline.overlay import draw_overlay, read_layers

    perception = Perception(PerceptionConfig())
    frame = _faulty(frames[0], "depth_empty")
    result = perception.process(frame).to_json()
    layers = read_layers(perception, result)
    assert (layers.plane_labels == -1).all() and layers.ground_index is None and not layers.candidate_regions
    image = draw_overlay(frame, result, layers, PerceptionConfig().similarity.corridor_width_m)
    assert image.ndim == 3 and image.dtype == np.uint8


def test_run_goes_on_over_a_lost_pose_line(tmp_path, frames):
    """A pose tracker that lost itself (NaN numbers, or an all-zero quaternion) is that frame's fault
    ``pose_lost``: the frame in the safe state, the run and its tracks go on. A finite quaternion that is
    not of unit length is still broken input."""
    recording = tmp_path / "rec"
    with RecordingWriter(recording, frames[0].intrinsics, frames[0].depth_scale) as writer:
        for f in frames:
            writer.write(f)
    entries = [json.loads(line) for line in (recording / "frames.jsonl").read_text().splitlines()]
    assert all(e.get("pose") for e in entries)
    entries[2]["pose"]["position"] = [float("nan")] * 3
    entries[3]["pose"]["orientation_wxyz"] = [0.0, 0.0, 0.0, 0.0]
    (recording / "frames.jsonl").write_text("".join(json.dumps(e) + "\n" for e in entries))
    out = tmp_path / "results.jsonl"
    assert main(["run", str(recording), "--out", str(out), "--device", "cpu", "-q", "--tracking", "positional"]) == 0
    results = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r.get("faults", []) for r in results] == [[], [], ["pose_lost"], ["pose_lost"], [], []]
    assert all(r["path"]["decision"] == "stop" and not r["ground"]["detected"] for r in results[2:4])
    assert all(r["ground"]["detected"] for r in results[:2] + results[4:])
    # the obstacles seen before the lost poses keep their ids after them
    ids_before = {o["id"] for o in results[1]["obstacles"] if o["is_obstacle"]}
    assert ids_before and ids_before <= {o["id"] for o in results[4]["obstacles"]}

    entries[1]["pose"]["orientation_wxyz"] = [0.5, 0.0, 0.0, 0.0]
    (recording / "frames.jsonl").write_text("".join(json.dumps(e) + "\n" for e in entries))
    assert main(["run", str(recording), "--out", str(out), "--device", "cpu", "-q"]) == 2
    assert len(out.read_text().splitlines()) == 1
