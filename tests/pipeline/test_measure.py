"""Obstacle measurement on generated scenes, and merging / crossability / path decisions at their thresholds."""

import sys
from pathlib import Path

import numpy as np
import pytest

from exocross.pipeline import ConfigError, Perception, PerceptionConfig
from exocross.pipeline.demo import FrameSourceDemo
from exocross.pipeline.measure import MeasureConfig, quantile_from_histogram
from exocross.pipeline.path import PathConfig, decide, is_crossable, merge_obstacles

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from measure_report import make_scenes  # noqa: E402


def test_quantile_from_histogram():
    """Interpolate quantiles within bins like np.quantile on uniform data."""
    values = np.random.default_rng(40).uniform(0.2, 1.2, 20000)
    counts, _ = np.histogram(values, bins=256, range=(0.2, 1.2))
    for q in (0.02, 0.5, 0.98):
        assert abs(quantile_from_histogram(counts, 0.2, 1.2, q) - np.quantile(values, q)) < 0.005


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


def test_demo_path_json():
    """Give the demo's boxes SPEC fields, and a path decision."""
    result = Perception().process(FrameSourceDemo(device="cpu").render(0)).to_json()
    boxes = [o for o in result["obstacles"] if o["is_obstacle"]]
    assert len(boxes) == 2
    for o in boxes:
        assert {"distance_min_m", "distance_max_m", "lateral_min_m", "lateral_max_m", "height_m", "width_m",
                "crossable"} <= set(o)
    assert result["path"]["decision"] == "cross" and 0.6 < result["path"]["free_length_m"] < 0.7
    assert "measure" in result["timing_ms"]


def test_exception_config():
    """Reject an unknown method and a negative margin."""
    with pytest.raises(ConfigError, match="measure.method"):
        MeasureConfig(method="laser")
    with pytest.raises(ConfigError, match="path.margin_m"):
        PathConfig(margin_m=-0.1)
