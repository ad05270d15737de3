"""Perception: the SPEC section 3 result of the stages implemented so far."""

import dataclasses

import numpy as np
import pytest

from exocross.pipeline import ConfigError, DemoSceneConfig, FrameSourceDemo, Perception, PerceptionConfig


def test_smoke(device):
    """Process demo frames of two sizes, reporting per-stage timing and no fields it cannot fill."""
    perception = Perception(device=device)
    for width, height in [(64, 48), (80, 60)]:
        config = DemoSceneConfig(width=width, height=height, fx=width * 0.6, fy=width * 0.6, frame_count=2)
        for frame in FrameSourceDemo(config, device="cpu"):
            out = perception.process(frame).to_json()
            assert out["index"] == frame.index and out["t"] == frame.t
            assert set(out) == {"index", "t", "ground", "obstacles", "path", "timing_ms"}
            assert {"upload", "geometry", "ground", "similarity", "measure", "readback", "total"} <= set(out["timing_ms"])
            assert out["timing_ms"]["total"] >= out["timing_ms"]["geometry"] >= 0.0


def test_geometry_stays_on_device(device):
    """Keep the point cloud and normals on the perception device, matching the floor of the scene."""
    config = DemoSceneConfig(width=80, height=60, fx=48.0, fy=48.0, boxes=(), dropout=(0, 0, 0), noise_coeff=0.0)
    frame = FrameSourceDemo(config, device="cpu").render(0)
    perception = Perception(device=device)
    perception.process(frame)
    assert perception._points.device == perception.device
    up = frame.accel / np.linalg.norm(frame.accel)
    normals = perception._normals.numpy()
    valid = ~np.isnan(normals[..., 0])
    assert valid.mean() > 0.95
    error_deg = np.degrees(np.arccos(np.clip(normals[valid] @ up, -1, 1)))
    # 1 mm depth quantisation tilts the far rows' normals by a few degrees
    assert np.median(error_deg) < 0.5 and error_deg.max() < 5.0


def _scene_frames():
    """Frames of one size from camera poses 35 deg apart (an up vector kept from the first would
    reject the last one's floor), and one without accelerometer."""
    frames = []
    for k, (pitch, roll) in enumerate([(40.0, 0.0), (42.0, 4.0), (75.0, -3.0)]):
        config = DemoSceneConfig(width=160, height=120, fx=96.0, fy=96.0, pitch_deg=pitch, roll_deg=roll, seed=k)
        frames.append(FrameSourceDemo(config, device="cpu").render(0))
    frames.insert(2, dataclasses.replace(frames[1], accel=None))
    return frames


def test_graph_replay_matches_direct_launches(device):
    """Give, frame after frame, the results of launching every kernel when the stages replay graphs,
    though the up vector changes and one frame has none: the same results, on CUDA too, whose threads
    add in any order (the sums they share are integers)."""
    replayed = Perception(PerceptionConfig(graphs=True), device=device)
    direct = Perception(PerceptionConfig(graphs=False), device=device)
    frames = _scene_frames()
    for frame in frames + frames:
        got, want = replayed.process(frame).to_json(), direct.process(frame).to_json()
        assert {k: got[k] for k in ("ground", "obstacles", "path")} == \
            {k: want[k] for k in ("ground", "obstacles", "path")}
    assert replayed.ground_stage._graph._graph is not None  # it did replay
    assert replayed.measure_stage._graph._graph is not None


def test_one_l0_graph_smooths_windows_of_every_size(device):
    """On a walk the colour windows change size from frame to frame: with graphs (on CUDA one L0 graph
    for all of them, each window's size copied to the device before its replay) the results are those
    of launching every kernel, frame by frame."""
    config = DemoSceneConfig.walk(width=320, height=240, fx=192.0, fy=192.0, frame_count=24, seed=4)
    frames = list(FrameSourceDemo(config, device="cpu"))
    replayed = Perception(PerceptionConfig(graphs=True), device=device)
    direct = Perception(PerceptionConfig(graphs=False), device=device)
    sizes = set()
    for frame in frames:
        got, want = replayed.process(frame).to_json(), direct.process(frame).to_json()
        assert {k: got[k] for k in ("ground", "obstacles", "path")} == \
            {k: want[k] for k in ("ground", "obstacles", "path")}
        sizes |= {(v1 - v0, u1 - u0) for v0, u0, v1, u1 in replayed.similarity_stage.color_windows}
    assert len(sizes) >= 3, sizes
    assert (replayed.similarity_stage._l0_graph._graph is not None) == replayed.device.is_cuda


def test_parallel_stages_give_the_serial_results():
    """On the CPU the second thread stages the colour beside the ground stage and runs the measure stage
    and the shape histograms beside the colour's smoothing: frame after frame the results are those of
    one thread, over a new frame size, a frame whose colour went missing (a fault), back to the first
    size, and a source without colour."""
    walk = DemoSceneConfig.walk(width=160, height=120, fx=96.0, fy=96.0, frame_count=5, seed=6)
    frames = list(FrameSourceDemo(walk, device="cpu"))
    other_size = dataclasses.replace(walk, width=128, height=96, fx=76.8, fy=76.8, frame_count=3)
    sequence = (frames[:4] + [dataclasses.replace(frames[4], color=None)]
                + list(FrameSourceDemo(other_size, device="cpu")) + frames)
    colorless = [dataclasses.replace(frame, color=None) for frame in frames]
    for run in (sequence, colorless):
        parallel = Perception(PerceptionConfig(parallel_stages=True), device="cpu")
        serial = Perception(PerceptionConfig(parallel_stages=False), device="cpu")
        staged = 0
        for frame in run:
            got, want = parallel.process(frame).to_json(), serial.process(frame).to_json()
            assert {k: got[k] for k in ("ground", "obstacles", "path")} == \
                {k: want[k] for k in ("ground", "obstacles", "path")}
            staged += frame.color is not None and parallel.similarity_stage._reduced_image_current
        if run is sequence:
            assert staged >= 4  # the staged path ran, on the warm frames of each size
        assert not serial.similarity_stage._reduced_image_current


def test_every_candidate_is_measured(device):
    """Give every candidate of noisy 424x240 demo frames its similarity: depth speckle must not fill
    the grid, and so the noise metric's candidate slots, with regions that keep no pixel."""
    perception = Perception(device=device)
    for k, (pitch, roll) in enumerate([(40.0, 3.0), (55.0, 0.0), (70.0, -4.0)]):
        config = DemoSceneConfig(width=424, height=240, fx=255.0, fy=255.0, pitch_deg=pitch, roll_deg=roll,
                                 seed=11 + k)
        result = perception.process(FrameSourceDemo(config, device="cpu").render(0)).to_json()
        assert result["ground"]["detected"]
        for o in result["obstacles"]:
            assert "merged_from" in o or "similarity" in o, o
        cb = perception.ground_stage.candidates
        assert (cb.pixel_count.numpy()[:int(cb.count.numpy()[0])] > 0).all()


def test_exception():
    """Reject an out-of-range config."""
    with pytest.raises(ConfigError, match="max_range_m"):
        PerceptionConfig(max_range_m=0.0)
