"""The noise-vs-obstacle stage and exocross calibrate."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from exocross.pipeline import ConfigError, Frame, FrameSourceRecording, Perception, PerceptionConfig, SourceError
from exocross.pipeline.calibrate import best_threshold, read_labels
from exocross.pipeline.cli import main
from exocross.pipeline.similarity import SimilarityConfig, histogram_distance

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from similarity_cases import KINDS, evaluate, make_cases  # noqa: E402


def test_histogram_distance():
    """Give 0 for equal shapes, sqrt(2) for disjoint single bins, 0 without samples."""
    a = np.array([2, 4, 0])
    assert histogram_distance(a, 3 * a) == 0.0
    assert histogram_distance(np.array([5, 0]), np.array([0, 9])) == pytest.approx(math.sqrt(2))
    assert histogram_distance(np.zeros(3), a) == 0.0
    assert histogram_distance(np.array([1, 1]), np.array([1, 0])) == pytest.approx(math.sqrt(0.5))


def test_generated_cases_decided_right(device):
    """Decide every generated obstacle and artefact of a 15-case sample correctly."""
    perception = Perception(device=device)
    rows = [evaluate(perception, case) for case in make_cases(15, seed=11)]
    assert {r["kind"] for r in rows} == set(KINDS)
    assert all(r["candidate"] for r in rows)
    assert all(r["correct"] for r in rows), [(r["kind"], r["similarity"]) for r in rows if not r["correct"]]


def test_frame_without_colour_uses_shape():
    """Report no colour evidence without a colour image and decide from shape and elevation."""
    case = make_cases(5, seed=11)[1]  # a floor-coloured box
    frame = case.frame()
    bare = Frame(index=0, t=0.0, depth=frame.depth, depth_scale=frame.depth_scale, intrinsics=frame.intrinsics,
                 accel=frame.accel)
    perception = Perception()
    perception.process(bare)
    result = perception.process(bare).to_json()
    u, v = case.centre_px()
    hit = [o for o in result["obstacles"] if o["bbox_px"][0] <= u <= o["bbox_px"][2] and o["bbox_px"][1] <= v <= o["bbox_px"][3]]
    assert hit and hit[0]["similarity"]["color"] == 0.0 and hit[0]["is_obstacle"]


def test_unmeasured_regions_stay_obstacles():
    """Keep regions past max_candidates as obstacles: an unmeasured candidate is never noise."""
    case = make_cases(5, seed=11)[3]  # a dropout, normally rejected
    config = PerceptionConfig(similarity=SimilarityConfig(max_candidates=1))
    result = Perception(config).process(case.frame()).to_json()
    unmeasured = [o for o in result["obstacles"] if "similarity" not in o]
    assert all(o["is_obstacle"] for o in unmeasured)


def test_evidence_says_whether_any_cue_had_enough_pixels():
    """``similarity_evidence`` is true on a box's candidate, and false on every candidate when no cue can
    gather ``min_samples`` pixels: then it is "noise" by default, which tracking must not take as a verdict."""
    frame = make_cases(5, seed=11)[0].frame()   # a coloured box
    judged = Perception().process(frame).to_json()["obstacles"]
    assert any(o["similarity_evidence"] and o["is_obstacle"] for o in judged)
    assert all(o["similarity_evidence"] == (max(o["similarity_samples"].values()) >= SimilarityConfig().min_samples)
               for o in judged)
    starved = Perception(PerceptionConfig(similarity=SimilarityConfig(min_samples=10 ** 6))).process(frame).to_json()
    assert starved["obstacles"] and not any(o["similarity_evidence"] or o["is_obstacle"] for o in starved["obstacles"])


def test_in_path_corridor():
    """Flag a box straight ahead in path and one far to the side not."""
    from exocross.pipeline import DemoBox, DemoSceneConfig, FrameSourceDemo

    boxes = (DemoBox(x=0.7, y=0.0, length=0.15, width=0.2, height=0.1),
             DemoBox(x=0.7, y=0.6, length=0.15, width=0.2, height=0.1, color=(40.0, 200.0, 40.0)))
    config = DemoSceneConfig(width=424, height=240, fx=255.0, fy=255.0, pitch_deg=40.0, boxes=boxes,
                             dropout=(0.0, 0.0, 0.0))
    result = Perception().process(FrameSourceDemo(config, device="cpu").render(0)).to_json()
    flags = sorted((o["mask_centroid_px"][0], o["in_path"]) for o in result["obstacles"] if o["pixel_count"] > 200)
    assert [f for _, f in flags] == [False, True]  # the left box (y = 0.6 m) is at the image's left


def test_exception_config():
    """Reject an unknown normalisation and a zero threshold."""
    with pytest.raises(ConfigError, match="similarity.color_normalization"):
        SimilarityConfig(color_normalization="hsv")
    with pytest.raises(ConfigError, match="similarity.normal_threshold"):
        SimilarityConfig(normal_threshold=0.0)


def test_realdata_bin_is_obstacle(realdata):
    """Classify the candidate covering the clear plastic bin as an obstacle on every frame."""
    from tests.pipeline.test_ground import BIN_CENTRE_PX

    perception = Perception()
    frames = list(FrameSourceRecording(realdata / "recordings" / "polylidar_d435_basement"))
    for index, (u, v) in BIN_CENTRE_PX.items():
        perception.process(frames[index])
        labels = perception.ground_stage.candidates.labels.numpy()
        kept = {c["_region"]: c for c in perception.last_ground.candidates}
        hits = {int(r) for r in np.unique(labels[v - 3:v + 4, u - 3:u + 4]) if r in kept}
        assert any(kept[r]["is_obstacle"] for r in hits)


def test_best_threshold():
    """Separate two classes at the midpoint of their gap, with balanced accuracy 1."""
    t, score = best_threshold(np.array([0.5, 0.7, 0.9]), np.array([0.1, 0.2]))
    assert 0.2 < t < 0.5 and score == 1.0
    t, score = best_threshold(np.array([0.3, 0.1]), np.array([0.2]))
    assert score == pytest.approx(0.75)


def test_calibrate_cli(tmp_path, capsys):
    """Calibrate on exported generated cases: a table, a JSON report, recall and rejection 1."""
    import dataclasses

    from exocross.pipeline import RecordingWriter

    cases = make_cases(5, seed=11)
    first = cases[0].frame()
    labels = []
    with RecordingWriter(tmp_path / "rec", first.intrinsics, first.depth_scale) as writer:
        for n, case in enumerate(cases):
            writer.write(dataclasses.replace(case.frame(), index=n, t=float(n)))
            u, v = case.centre_px()
            labels.append({"recording": "rec", "index": n, "u": float(u), "v": float(v),
                           "label": "obstacle" if case.is_obstacle else "artifact"})
    (tmp_path / "labels.jsonl").write_text("".join(json.dumps(x) + "\n" for x in labels))
    assert main(["calibrate", str(tmp_path / "labels.jsonl"), "--json", str(tmp_path / "r.json")]) == 0
    assert "balanced acc." in capsys.readouterr().out
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["labelled"] == 5
    assert report["current_rule"] == {"recall": 1.0, "rejection": 1.0}
    assert report["cues"]["elevation"]["obstacle"]["count"] == 3


def test_exception_labels(tmp_path):
    """Name the labels file and line of a bad label."""
    path = tmp_path / "l.jsonl"
    path.write_text('{"recording": "r", "index": 0, "u": 1, "v": 2, "label": "chair"}\n')
    with pytest.raises(SourceError, match="l.jsonl:1: label must be"):
        read_labels(path)
    assert main(["calibrate", str(tmp_path / "missing.jsonl")]) == 2
