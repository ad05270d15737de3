"""Obstacle measurement on generated scenes, and merging / crossability / path decisions at their thresholds."""

import sys
from pathlib import Path

import numpy as np
import pytest

from exocross.pipeline import ConfigError, FrameSourceRecording, Perception, PerceptionConfig
from exocross.pipeline.demo import FrameSourceDemo
from exocross.pipeline.measure import MeasureConfig, quantile_from_cumulative
from exocross.pipeline.path import PathConfig, decide, is_crossable, merge_obstacles

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from hard_cases import make_hard_cases  # noqa: E402
from hard_cases import evaluate as evaluate_hard  # noqa: E402
from measure_report import make_scenes  # noqa: E402


def test_quantile_from_cumulative():
    """Interpolate quantiles within bins like np.quantile on uniform data."""
    values = np.random.default_rng(40).uniform(0.2, 1.2, 20000)
    counts, _ = np.histogram(values, bins=256, range=(0.2, 1.2))
    for q in (0.02, 0.5, 0.98):
        assert abs(quantile_from_cumulative(np.cumsum(counts).tolist(), 0.2, 1.2, q) - np.quantile(values, q)) < 0.005


@pytest.mark.parametrize("method, d_tol, h_tol", [("exact", 0.01, 0.01), ("band", 0.10, 0.10)])
def test_measure_generated_boxes(device, method, d_tol, h_tol):
    """Measure boxes 0.25-0.8 m ahead: exact within 1 cm (distance, height) and 2 cm (width)."""
    perception = Perception(PerceptionConfig(measure=MeasureConfig(method=method)), device=device)
    scenes = [s for s in make_scenes(12, seed=41) if s[1].x - s[1].length / 2 < 0.8][:6]
    assert len(scenes) >= 4
    for config, box in scenes:
        result = perception.process(FrameSourceDemo(config, device="cpu").render(0)).to_json()
        measured = [o for o in result["obstacles"] if "height_m" in o and "merged_from" not in o]
        o = max(measured, key=lambda o: o["pixel_count"])
        assert abs(o["distance_min_m"] - (box.x - box.length / 2)) <= d_tol
        assert abs(o["height_m"] - box.height) <= h_tol
        assert abs(o["width_m"] - box.width) <= 0.02
        assert o["distance_max_m"] > o["distance_min_m"] and o["measurement"] == method


@pytest.mark.parametrize("width, height", [(212, 120), (424, 240)])
@pytest.mark.parametrize("depth", [0.04, 0.10, 0.20])
def test_a_low_box_keeps_its_far_edge_at_any_resolution(width, height, depth):
    """A 2.2 cm box 0.9 m ahead: its near and far edges within 2 cm, at 212x120 as at 424x240, since the
    trimmed points scale with the image (15 points at 212x120, a whole row of its top, cut 2.6-3.1 cm
    off the far edge of the 10 and 20 cm deep ones)."""
    from exocross.pipeline import DemoBox, DemoSceneConfig

    near = 0.9
    box = DemoBox(x=near + depth / 2, y=0.0, length=depth, width=0.2, height=0.022, color=(200.0, 40.0, 40.0))
    f = 128.0 * width / 212.0
    config = DemoSceneConfig(width=width, height=height, fx=f, fy=f, pitch_deg=50.0, boxes=(box,),
                             dropout=(0.0, 0.0, 0.0))
    result = Perception().process(FrameSourceDemo(config, device="cpu").render(0)).to_json()
    measured = [o for o in result["obstacles"] if "height_m" in o and "merged_from" not in o]
    o = max(measured, key=lambda o: o["pixel_count"])
    assert abs(o["distance_min_m"] - near) <= 0.01
    assert abs(o["distance_max_m"] - (near + depth)) <= 0.02


def _obstacle(i, near, far, height=0.1, border=()):
    return {"id": i, "is_obstacle": True, "in_path": True, "visible": True, "distance_min_m": near,
            "distance_max_m": far, "lateral_min_m": -0.1, "lateral_max_m": 0.1 + i * 0.01, "width_m": 0.2,
            "height_m": height, "border": list(border)}


CONFIG = PathConfig(foot_length_m=0.26, step_length_m=0.45, max_step_length_m=0.7, max_clearance_m=0.2, margin_m=0.03)


@pytest.mark.parametrize("gap, near2, merged", [
    (1.5 * 0.26 - 0.01, 0.44, True),    # both conditions hold
    (1.5 * 0.26 + 0.01, 0.44, False),   # gap just too wide
    (0.1, 0.46, False),                 # o2 just beyond a step
    (0.1, 0.44, True),
])
def test_merge_thresholds(gap, near2, merged):
    """Merge when d_o1o2 < 1.5 foot lengths and d_o2 < step length, around each threshold."""
    o1 = _obstacle(0, near2 - gap - 0.05, near2 - gap)
    o2 = _obstacle(1, near2, near2 + 0.1, height=0.15)
    out = merge_obstacles([o2, o1], CONFIG, next_id=7)
    if merged:
        assert len(out) == 1 and out[0]["merged_from"] == [0, 1] and out[0]["id"] == 7
        assert out[0]["distance_min_m"] == o1["distance_min_m"] and out[0]["distance_max_m"] == o2["distance_max_m"]
        assert out[0]["height_m"] == 0.15 and out[0]["lateral_max_m"] == o2["lateral_max_m"]
    else:
        assert out == []


@pytest.mark.parametrize("height, depth, crossable", [
    (0.17, 0.1, True), (0.171, 0.1, False),            # clearance 0.20 - margin 0.03
    (0.1, 0.38, True), (0.1, 0.381, False),            # 0.70 - foot 0.26 - 2 x 0.03
])
def test_crossable_thresholds(height, depth, crossable):
    """Cross only what the clearance and the longest step clear, margins included."""
    assert is_crossable(_obstacle(0, 0.4, 0.4 + depth, height), CONFIG) is crossable


def test_partial_obstacle_not_crossable():
    """Never cross an obstacle whose far side is out of view."""
    assert not is_crossable(_obstacle(0, 0.4, 0.5, 0.05, border=("far",)), CONFIG)


def test_decide():
    """Stop without ground or with an unmeasured obstacle ahead; walk, cross or turn otherwise."""
    low, high = _obstacle(0, 0.5, 0.6, 0.05), _obstacle(1, 0.4, 0.5, 0.3)
    for o in (low, high):
        o["crossable"] = is_crossable(o, CONFIG)
    assert decide(False, [low], 2.0, CONFIG) == {"decision": "stop", "free_length_m": 0.0}
    assert decide(True, [], 1.7, CONFIG) == {"decision": "walk", "free_length_m": 1.7}
    assert decide(True, [low], 2.0, CONFIG) == {"decision": "cross", "free_length_m": 0.5}
    assert decide(True, [low, high], 2.0, CONFIG) == {"decision": "turn", "free_length_m": 0.4}
    side = dict(high, in_path=False)
    assert decide(True, [low, side], 2.0, CONFIG)["decision"] == "cross"
    noise = dict(high, is_obstacle=False)
    assert decide(True, [noise], 1.2, CONFIG)["decision"] == "walk"
    unmeasured = {"id": 3, "is_obstacle": True, "in_path": True}
    assert decide(True, [low, unmeasured], 2.0, CONFIG)["decision"] == "stop"


def test_decide_no_crossing_without_a_landing():
    """Turn at a low box with a tall one right behind it, too far away for eq. 1-2 to merge them (no
    foot lands between them); cross when the gap behind it takes 1.5 foot lengths."""
    low = _obstacle(0, 0.5, 0.6, 0.05)
    low["crossable"] = True
    for gap, decision in ((0.01, "turn"), (1.5 * 0.26 - 0.01, "turn"), (1.5 * 0.26 + 0.01, "cross")):
        tall = _obstacle(1, 0.6 + gap, 1.0 + gap, 0.3)
        tall["crossable"] = False
        assert merge_obstacles([low, tall], CONFIG, next_id=2) == []
        assert decide(True, [low, tall], 2.0, CONFIG) == {"decision": decision, "free_length_m": 0.5}
    # two low boxes close together that one step clears as a whole are crossed
    second = _obstacle(1, 0.62, 0.68, 0.05)
    second["crossable"] = True
    assert decide(True, [low, second], 2.0, CONFIG)["decision"] == "cross"


def test_demo_path_json():
    """Give the demo's boxes SPEC fields, and a path decision: turn at the first box, which is low and
    short enough to cross, but the second begins 31 cm behind it, no landing for a 26 cm foot."""
    result = Perception().process(FrameSourceDemo(device="cpu").render(0)).to_json()
    boxes = [o for o in result["obstacles"] if o["is_obstacle"]]
    assert len(boxes) == 2
    for o in boxes:
        assert {"distance_min_m", "distance_max_m", "lateral_min_m", "lateral_max_m", "height_m", "width_m",
                "crossable"} <= set(o)
    first, second = sorted(boxes, key=lambda o: o["distance_min_m"])
    assert first["crossable"] and 0.28 < second["distance_min_m"] - first["distance_max_m"] < 1.5 * 0.26
    assert result["path"]["decision"] == "turn" and 0.6 < result["path"]["free_length_m"] < 0.7
    assert "measure" in result["timing_ms"]


@pytest.mark.parametrize("kind", ["small_in_front", "noise_touching", "no_depth", "tall_close"])
def test_hard_cases(device, kind):
    """Keep the near edge within 1 cm (never farther) of a small box before a large one, of a box with
    depth spikes beside it (width within 2 cm), of a box without depth (width within 2 cm: its rays'
    ground points spread wider the higher they hit it; height unknown, never crossable),
    and of a tall box whose top outsizes the floor (the camera height read off the floor)."""
    perception = Perception(device=device)
    for case in make_hard_cases(2, seed=40, kinds=(kind,)):
        row = evaluate_hard(perception, case)
        assert abs(row["camera_height_err"]) < 0.01, row
        assert row["found"] and -0.01 <= row["near_err"] <= 0.01, row
        if kind in ("noise_touching", "no_depth"):
            assert abs(row["width_err"]) <= 0.02, row
        assert row["height_unknown"] is (kind == "no_depth"), row
        if kind == "no_depth":
            assert not row["crossable"] and row["decision"] != "cross", row


def test_measurements_wait_for_the_similarity_decision(device, monkeypatch):
    """The pipeline measures the candidates (``MeasureStage.measure``, on CUDA while the device still
    smooths the colour) from the reductions alone, before the similarity stage decides them; ``annotate``
    then gives every measured candidate its numbers whatever its class, and places one without depth by
    its footprint only when it was called an obstacle, as in the pipeline's result."""
    import copy

    from exocross.pipeline.measure import MeasureStage
    from exocross.pipeline.similarity import SimilarityStage

    calls = []

    def spy(cls, name):
        original = getattr(cls, name)

        def call(stage, *args):
            out = original(stage, *args)
            calls.append((f"{cls.__name__}.{name}", stage, copy.deepcopy(args), out))
            return out

        monkeypatch.setattr(cls, name, call)

    for cls, name in ((MeasureStage, "measure"), (MeasureStage, "annotate"), (SimilarityStage, "annotate")):
        spy(cls, name)
    (case,) = make_hard_cases(1, seed=40, kinds=("no_depth",))
    result = Perception(device=device).process(case.frame()).to_json()
    assert [name for name, *_ in calls] == ["MeasureStage.measure", "SimilarityStage.annotate", "MeasureStage.annotate"]
    (_, stage, _, measurements), (_, _, (decided, _), _) = calls[:2]
    (no_depth,) = [o for o in result["obstacles"] if o.get("height_unknown")]
    (short,) = [c for c in decided if c["id"] == no_depth["id"]]
    assert not measurements[short["_region"]].entries and measurements[short["_region"]].footprint is not None
    for is_obstacle in (False, True):
        candidates = copy.deepcopy(decided)
        for cand in candidates:
            cand["is_obstacle"] = is_obstacle
        stage.annotate(candidates, measurements)
        (placed,) = [c for c in candidates if c["id"] == no_depth["id"]]
        assert placed.get("height_unknown", False) is is_obstacle
        assert all("distance_min_m" in c for c in candidates if measurements[c["_region"]].entries)
    keys = ("distance_min_m", "distance_max_m", "lateral_min_m", "lateral_max_m", "width_m")
    assert {k: placed[k] for k in keys} == {k: no_depth[k] for k in keys}


def test_foot_close_keeps_its_near_edge(device):
    """A shoe-sized box standing 3 cm before an obstacle (the paper's failure): the obstacle keeps its
    own near edge within 1 cm. The noisy and mixed points at the two facing edges fill most of the 3 cm
    gap; with a gap of 1.5 cm and any point closing it (``split_gap_sparse_share`` 0) the foot and the
    obstacle come out as one obstacle in 4 of these 8 cases, 29 cm nearer."""
    from dataclasses import replace

    cases = make_hard_cases(8, seed=42, kinds=("foot_close",))
    perception = Perception(device=device)
    config = PerceptionConfig()
    before = Perception(replace(config, measure=replace(config.measure, split_gap_m=0.015, split_gap_sparse_share=0.0)),
                        device=device)
    joined = 0
    for case in cases:
        row = evaluate_hard(perception, case)
        assert row["found"] and abs(row["near_err"]) <= 0.01, row
        assert abs(row["camera_height_err"]) < 0.01, row
        joined += evaluate_hard(before, case)["near_err"] < -0.2
    assert joined >= 3


def test_gap_sparse_points_do_not_join_parts():
    """Along the walking direction (1 mm bins from 0.5 m, gaps of 1.4-1.5 cm cut there), a few sparse
    points inside a gap do not join the parts on either side and go with the part after the gap; with
    ``split_gap_sparse_share`` 0 one point does. A sparse group with ``min_points`` points of its own is a
    part where real gaps lie around it, and closes the gap where none do."""
    from exocross.pipeline.measure import MeasureStage, _Histograms

    def parts(counts, **config):
        stage = MeasureStage.__new__(MeasureStage)
        stage.config = MeasureConfig(**config)
        histograms = _Histograms((np.array([counts.sum()]), np.array([0.5]), np.array([0.6]), counts[None]), [0])
        return stage._parts(histograms, 0)

    counts = np.zeros(100, np.int64)
    counts[10:40] = 15
    counts[60:90] = 15
    counts[[46, 52]] = 2  # 4 noise points in the 2 cm gap, less than 0.7 cm from each other and the parts
    assert parts(counts) == [(10, 39), (46, 89)]
    assert parts(counts, split_gap_sparse_share=0.0) == [(10, 89)]
    counts[44:56] = 2  # 24 sparse points filling the gap
    assert parts(counts) == [(10, 89)]
    counts[:] = 0
    counts[10:40] = 15
    counts[80:100] = 15
    counts[55:65] = 2  # 20 sparse points with 1.5 cm gaps to both sides
    assert parts(counts) == [(10, 39), (55, 64), (80, 99)]


def test_shadowed_pair_splits(device):
    """Cut a tall box and the low box in its shadow, one candidate, into two obstacles: the tall one's
    near and far edges and the low one's far edge within 1 cm, its height within 1 cm."""
    perception = Perception(device=device)
    for case in make_hard_cases(2, seed=41, kinds=("shadowed_pair",)):
        result = perception.process(case.frame()).to_json()
        tall, low = case.config.boxes
        parts = [o for o in result["obstacles"] if "split_from" in o]
        assert len(parts) == 1, result["obstacles"]
        (first,) = [o for o in result["obstacles"] if o["id"] == parts[0]["split_from"]]
        assert first["split_into"] == [parts[0]["id"]]
        assert abs(first["distance_min_m"] - (tall.x - tall.length / 2)) <= 0.01
        assert abs(first["distance_max_m"] - (tall.x + tall.length / 2)) <= 0.01
        assert abs(first["height_m"] - tall.height) <= 0.01
        assert first["distance_max_m"] < parts[0]["distance_min_m"]
        assert abs(parts[0]["distance_max_m"] - (low.x + low.length / 2)) <= 0.01
        assert abs(parts[0]["height_m"] - low.height) <= 0.01


def test_small_box_against_a_large_one_splits(device):
    """A low box whose top runs into a larger, taller box's face (no gap along the walking direction):
    cut into two obstacles on the step up onto the wider box, the low one's near edge, far edge and width
    within 1 cm (one obstacle as wide as the large box with the step cut off, ``split_step_height_m``
    0). The whole stays, with ``merged_by: "step"``, measured exactly as without the cut, and is what
    the path decision takes: no landing between the two."""
    from dataclasses import replace

    cases = [c for c in make_hard_cases(15, kinds=("small_in_front",))
             if c.config.boxes[1].x - c.config.boxes[1].length / 2 - (c.target.x + c.target.length / 2) < 0.015]
    assert len(cases) >= 2
    perception = Perception(device=device)
    config = PerceptionConfig()
    no_step = Perception(replace(config, measure=replace(config.measure, split_step_height_m=0.0)), device=device)
    for case in cases[:2]:
        small, large = case.config.boxes
        frame = case.frame()
        result = perception.process(frame).to_json()
        (whole,) = [o for o in result["obstacles"] if o.get("merged_by") == "step"]
        parts = [o for o in result["obstacles"] if o["id"] in whole["merged_from"]]
        assert len(parts) == 2 and all(p["merged_into"] == whole["id"] for p in parts), result["obstacles"]
        near, far = sorted(parts, key=lambda o: o["distance_min_m"])
        assert abs(near["distance_min_m"] - (small.x - small.length / 2)) <= 0.01
        assert abs(near["distance_max_m"] - (small.x + small.length / 2)) <= 0.01
        assert abs(near["width_m"] - small.width) <= 0.01
        assert far["width_m"] > large.width - 0.05 and far["height_m"] > small.height + 0.1  # top: out of view
        assert result["path"]["decision"] == "turn"  # no landing between the two
        uncut = no_step.process(frame).to_json()
        (same,) = [o for o in uncut["obstacles"] if o["id"] == whole["id"]]
        assert {k: v for k, v in whole.items() if k not in ("merged_from", "merged_by")} == same
        assert same["width_m"] > large.width - 0.05
        assert uncut["path"] == result["path"]


def test_merge_unknown_height():
    """Merge an obstacle of unknown height into a whole of unknown height that is never crossable."""
    o1 = _obstacle(0, 0.30, 0.35, height=0.05)
    o2 = _obstacle(1, 0.40, 0.45)
    del o2["height_m"]
    (merged,) = merge_obstacles([o1, o2], CONFIG, next_id=2)
    assert "height_m" not in merged and merged["height_unknown"] and not is_crossable(merged, CONFIG)
    merged["crossable"] = is_crossable(merged, CONFIG)
    o1["merged_into"] = o2["merged_into"] = 2
    assert decide(True, [o1, o2, merged], 2.0, CONFIG) == {"decision": "turn", "free_length_m": 0.30}


# the clear bin in front of the boxes, one region with them on index 3 (u, v read off the colour frame)
BIN_INDEX3_PX = (294, 172)


def test_realdata_polylidar_near_edges(realdata):
    """Report each measured obstacle's near edge within 3 cm of its 3rd nearest point standing 1.5 cm
    off (above or below) the ground, and the bin-and-boxes region of index 3 at the bin (hand-read
    about 1.16-1.18 m; a 2 % quantile put it at 1.27 m). Frame 0 too, which has no floor plane within 5
    deg of its up vector (test_ground leaves it out): its 563-pixel obstacle was 3.5 cm beyond before
    the trim was capped at ``max_trim_share`` of its points."""
    perception = Perception()
    source = FrameSourceRecording(realdata / "recordings" / "polylidar_d435_basement")
    for frame in source:
        result = perception.process(frame).to_json()
        labels = perception.ground_stage.candidates.labels.numpy()
        gait = perception.measure_stage.gait.numpy()
        step_cut = {o["id"] for o in result["obstacles"] if o.get("merged_by") == "step"}
        for cand, o in zip(perception.last_ground.candidates, result["obstacles"]):
            if o.get("measurement") != "exact" or "split_from" in o or o.get("merged_into") in step_cut:
                continue  # a part: the nearest points of its candidate's region are another part's
            x = np.sort(gait[(labels == cand["_region"]) & (np.abs(np.nan_to_num(gait[..., 2])) >= 0.015)][:, 0])
            assert abs(o["distance_min_m"] - x[2]) <= 0.03, (frame.index, o["id"], o["distance_min_m"], x[:5])
        if frame.index == 3:
            u, v = BIN_INDEX3_PX
            region = labels[v, u]
            (o,) = [o for c, o in zip(perception.last_ground.candidates, result["obstacles"])
                    if c["_region"] == region and "split_from" not in o and o.get("merged_into") not in step_cut]
            assert o["pixel_count"] > 40000 and 1.14 <= o["distance_min_m"] <= 1.19


def test_exception_config():
    """Reject an unknown method and a negative margin."""
    with pytest.raises(ConfigError, match="measure.method"):
        MeasureConfig(method="laser")
    with pytest.raises(ConfigError, match="path.margin_m"):
        PathConfig(margin_m=-0.1)
