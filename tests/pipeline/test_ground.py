"""The ground stage end to end: synthetic scenes with known geometry, and the shared real recordings."""

import dataclasses
import itertools
import json
import math

import numpy as np
import pytest

from exocross.pipeline import (ConfigError, DemoBox, DemoSceneConfig, Frame, FrameSourceDemo, FrameSourceRecording,
                               GroundConfig, Perception, PerceptionConfig)


def _scene(pitch, height, roll=0.0, boxes=None, dropout=(0.45, 0.22, 0.06), seed=3, **kw):
    config = DemoSceneConfig(width=424, height=240, fx=255.0, fy=255.0, pitch_deg=pitch, roll_deg=roll,
                             camera_height=height, dropout=dropout, seed=seed,
                             **({} if boxes is None else {"boxes": boxes}), **kw)
    return config, FrameSourceDemo(config, device="cpu").render(0)


def _project(config, points_world):
    """Pixel (u, v) of world points seen by the demo camera at frame 0."""
    rot = config.world_from_camera()
    cam = (np.asarray(points_world) - config.camera_position(0)) @ rot
    i = config.intrinsics
    return np.stack([i.fx * cam[:, 0] / cam[:, 2] + i.ppx, i.fy * cam[:, 1] / cam[:, 2] + i.ppy], -1), cam[:, 2]


def _box_bbox(config, box):
    corners = [(box.x + sx * box.length / 2, box.y + sy * box.width / 2, z)
               for sx, sy, z in itertools.product((-1, 1), (-1, 1), (0.0, box.height))]
    uv, z = _project(config, corners)
    return uv.min(0), uv.max(0), (z > 0).all()


def _contains(bbox, uv):
    return bbox[0] <= uv[0] <= bbox[2] and bbox[1] <= uv[1] <= bbox[3]


@pytest.mark.parametrize("pitch, height, roll", [(35, 0.7, 0.0), (55, 0.85, 5.0), (55, 0.85, -5.0), (75, 1.0, 0.0),
                                                 (45, 0.9, 3.0)])
def test_synthetic_ground_and_candidates(device, pitch, height, roll):
    """Find the ground within 1 deg and 1 cm; every box fully in view and the dropout give a candidate."""
    config, frame = _scene(pitch, height, roll)
    result = Perception(device=device).process(frame).to_json()
    ground = result["ground"]
    assert ground["detected"]
    up = config.world_from_camera().T @ np.array([0.0, 0.0, 1.0])
    assert math.degrees(math.acos(min(1.0, np.dot(ground["normal_camera"], up)))) < 1.0
    assert abs(ground["camera_height_m"] - height) < 0.01
    assert ground["angle_to_gravity_deg"] < 1.0
    obstacles = result["obstacles"]
    w, h = config.width, config.height
    for box in config.boxes:
        lo, hi, in_front = _box_bbox(config, box)
        if not (in_front and lo[0] >= 0 and lo[1] >= 0 and hi[0] < w and hi[1] < h):
            continue  # not fully in view
        centre, _ = _project(config, [(box.x, box.y, box.height / 2)])
        assert any(_contains(o["bbox_px"], centre[0]) for o in obstacles), (box, obstacles)
    dropout_uv, _ = _project(config, [(config.dropout[0], config.dropout[1], 0.0)])
    if 0 <= dropout_uv[0, 0] < w and 0 <= dropout_uv[0, 1] < h:
        assert any(_contains(o["bbox_px"], dropout_uv[0]) for o in obstacles)


def test_candidate_json_fields():
    """Report candidates with the SPEC fields this stage owns, and leave the later ones out."""
    _, frame = _scene(55, 0.85)
    result = Perception().process(frame).to_json()
    json.dumps(result, allow_nan=False)
    assert len(result["obstacles"]) >= 3  # two boxes, the dropout, and any far noise patch
    for i, o in enumerate(result["obstacles"]):
        assert o["id"] == i and o["visible"] is True
        u0, v0, u1, v1 = o["bbox_px"]
        assert 0 <= u0 <= o["mask_centroid_px"][0] <= u1 < 424 and 0 <= v0 <= o["mask_centroid_px"][1] <= v1 < 240
        assert o["pixel_count"] > 0 and o["ground_area_m2"] > 0
        assert set(o["similarity"]) == {"color", "orientation", "normal", "elevation"}
        assert isinstance(o["is_obstacle"], bool) and isinstance(o["in_path"], bool)
    assert result["path"]["decision"] in ("walk", "cross", "turn", "stop")


def test_the_boxes_are_the_candidates_arrays_among_the_readback():
    """``GroundStage.boxes`` picks the candidates' count, pixel counts and boxes out of the read-back
    list by position: they must be those arrays (a reordered ``readback`` would plan colour windows from
    the wrong ones)."""
    _, frame = _scene(55, 0.85)
    perception = Perception()
    perception.process(frame)
    stage = perception.ground_stage
    cb = stage.candidates
    picked = stage.boxes(stage.readback)
    assert [a is b for a, b in zip(picked, (cb.count, cb.pixel_count, cb.bbox))] == [True] * 3


def test_foot_touching_obstacle_keeps_obstacle():
    """Keep an obstacle the user's foot touches: the foot is cut away, the obstacle stays a candidate."""
    foot = DemoBox(x=0.14, y=-0.1, length=0.26, width=0.1, height=0.08, color=(60.0, 60.0, 60.0))
    obstacle = DemoBox(x=0.37, y=-0.05, length=0.2, width=0.3, height=0.1, color=(200.0, 60.0, 40.0))
    config, frame = _scene(70, 0.85, boxes=(foot, obstacle), dropout=(0.0, 0.0, 0.0))
    result = Perception().process(frame).to_json()
    centre, _ = _project(config, [(obstacle.x, obstacle.y, obstacle.height)])
    hits = [o for o in result["obstacles"] if _contains(o["bbox_px"], centre[0])]
    assert len(hits) == 1
    assert 0.2 <= hits[0]["nearest_m"] <= 0.28  # the obstacle's front at 0.27 m, the foot beyond self_zone cut off
    foot_top, _ = _project(config, [(0.05, foot.y, foot.height)])
    assert not any(_contains(o["bbox_px"], foot_top[0]) for o in result["obstacles"])


def test_no_accel_uses_mount_or_reports_no_ground():
    """Report no ground without IMU or mount; use the configured mount orientation when given."""
    config, frame = _scene(55, 0.85)
    no_imu = Frame(index=0, t=0.0, depth=frame.depth, depth_scale=frame.depth_scale, intrinsics=frame.intrinsics,
                   color=frame.color)
    ground = Perception().process(no_imu).to_json()["ground"]
    assert ground["detected"] is False and "no accelerometer" in ground["reason"]
    mounted = Perception(PerceptionConfig(ground=GroundConfig(mount_pitch_deg=50.0)))
    ground = mounted.process(no_imu).to_json()["ground"]
    assert ground["detected"] and abs(ground["camera_height_m"] - 0.85) < 0.01
    assert abs(ground["angle_to_gravity_deg"] - 5.0) < 1.0  # angle to the assumed mount's up


def test_no_ground_beyond_30_deg():
    """Report no ground when the IMU's up is more than 30 deg from every plane."""
    _, frame = _scene(55, 0.85)
    tilt = math.radians(40.0)
    rot = np.array([[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)], [0, math.sin(tilt), math.cos(tilt)]])
    tilted = Frame(index=0, t=0.0, depth=frame.depth, depth_scale=frame.depth_scale, intrinsics=frame.intrinsics,
                   accel=rot @ frame.accel)
    result = Perception().process(tilted).to_json()
    assert result["ground"]["detected"] is False and "30 deg" in result["ground"]["reason"]
    assert result["obstacles"] == []


@pytest.mark.parametrize("every", [0, 50])
def test_edge_all_depth_missing(every):
    """A frame without depth is the sensor's fault (``depth_empty``: no ground, no candidates, stop); one
    with a reading at every 50th pixel only (2 %, above the fault's share) finds no plane."""
    _, frame = _scene(55, 0.85)
    depth = np.zeros_like(frame.depth)
    if every:
        depth.flat[::every] = frame.depth.flat[::every]
    empty = Frame(index=0, t=0.0, depth=depth, depth_scale=frame.depth_scale, intrinsics=frame.intrinsics,
                  accel=frame.accel)
    result = Perception().process(empty).to_json()
    if every:
        assert result["ground"] == {"detected": False, "reason": "no plane found", "plane_count": 0}
    else:
        assert result["ground"] == {"detected": False, "reason": "sensor fault: depth_empty"}
        assert result["faults"] == ["depth_empty"] and result["path"]["decision"] == "stop"
    assert result["obstacles"] == []


def test_config_from_dict_and_errors(tmp_path):
    """Build nested configs from JSON and reject unknown or out-of-range settings."""
    config = PerceptionConfig.from_dict({"max_range_m": 2.5, "ground": {"self_zone_m": 0.3}})
    assert config.max_range_m == 2.5 and config.ground.self_zone_m == 0.3
    with pytest.raises(ConfigError, match="unknown setting ground.self_zone"):
        PerceptionConfig.from_dict({"ground": {"self_zone": 0.3}})
    with pytest.raises(ConfigError, match="ground.max_ground_angle_deg"):
        GroundConfig(max_ground_angle_deg=95.0)
    bad = tmp_path / "c.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="c.json"):
        PerceptionConfig.from_file(bad)


# --- real recordings -----------------------------------------------------------------------------

def _recording(realdata, name):
    return list(FrameSourceRecording(realdata / "recordings" / name))


def test_realdata_polylidar_ground(realdata):
    """Detect the basement floor on frames 1-6: angle to gravity < 5 deg, camera height 0.77-0.82 m."""
    perception = Perception()
    frames = _recording(realdata, "polylidar_d435_basement")
    assert len(frames) == 5  # upstream frames 0, 1, 2, 5, 6; frame 0 is nearly level and excluded upstream too
    for frame in frames[1:]:
        ground = perception.process(frame).to_json()["ground"]
        assert ground["detected"]
        assert ground["angle_to_gravity_deg"] < 5.0
        assert 0.77 <= ground["camera_height_m"] <= 0.82


# the clear plastic bin's image position, read off the colour frames (recording index: (u, v))
BIN_CENTRE_PX = {1: (275, 205), 2: (288, 155), 3: (294, 172), 4: (290, 212)}


def test_realdata_polylidar_bin_is_candidate(realdata):
    """Cover the clear plastic bin with a candidate on every frame that shows it."""
    perception = Perception()
    frames = _recording(realdata, "polylidar_d435_basement")
    for index, (u, v) in BIN_CENTRE_PX.items():
        result = perception.process(frames[index]).to_json()
        labels = perception.ground_stage.candidates.labels.numpy()
        kept = {c["_region"]: c for c in perception.last_ground.candidates}
        patch = labels[v - 3:v + 4, u - 3:u + 4]
        hits = {int(r) for r in np.unique(patch) if r in kept}
        assert hits, (index, result["obstacles"])
        # the bin stands about 1.2-1.5 m ahead; its candidate starts there
        assert any(1.0 < kept[r]["nearest_m"] < 1.6 for r in hits)


def test_realdata_stairs_treads_are_separate_planes(realdata):
    """Find the floor and the stair treads as separate level planes."""
    perception = Perception()
    for frame in _recording(realdata, "stairs_kinect2_exoskeleton"):
        perception.process(frame)
        up = frame.accel / np.linalg.norm(frame.accel)
        level = sorted(p.offset for p in perception.last_ground.planes
                       if math.degrees(math.acos(min(1.0, float(p.normal @ up)))) < 10.0)
        assert len(level) >= 2 and np.diff(level).max() >= 0.08, level
        assert perception.last_ground.ground is not None


def test_realdata_felix_without_imu(realdata):
    """Find planes but report no ground on the IMU-less felix frames (documented behaviour)."""
    perception = Perception()
    for frame in _recording(realdata, "felix_d4xx_floor_boxes"):
        result = perception.process(frame).to_json()
        assert result["ground"]["detected"] is False
        assert "no accelerometer" in result["ground"]["reason"] and result["ground"]["plane_count"] >= 1
        assert result["obstacles"] == []


@pytest.mark.parametrize("width, height", [(640, 480), (1024, 768)])
def test_synthetic_resolutions(width, height):
    """Keep ground and candidates at D4xx resolutions up to 1024x768 with the default config."""
    f = 385.0 * width / 640.0
    config = DemoSceneConfig(width=width, height=height, fx=f, fy=f)
    frame = FrameSourceDemo(config, device="cpu").render(0)
    result = Perception().process(frame).to_json()
    assert abs(result["ground"]["camera_height_m"] - config.camera_height) < 0.01
    nearest = sorted(o["nearest_m"] for o in result["obstacles"])
    # the dropout's near edge and the two box fronts
    np.testing.assert_allclose(nearest, [0.38, 0.65, 1.175], atol=0.03)


def test_config_doc_is_current():
    """Keep docs/config.md equal to what docs/make_config.py generates from the config classes."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("make_config", root / "docs" / "make_config.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (root / "docs" / "config.md").read_text() == module.render()


def test_plane_polygons_outline_and_holes():
    """Give the floor's outline with the dropout and the box footprint as interior holes."""
    from exocross.pipeline.ground import Plane

    labels = np.full((60, 80), -1, np.int32)
    labels[10:55, 5:75] = 0
    labels[20:30, 20:30] = -1   # a hole
    labels[35:45, 50:60] = 1    # another plane inside
    plane = Plane(normal=np.array([0.0, -1.0, 0.0]), offset=0.8, pixel_count=int((labels == 0).sum()), area=1.0,
                  index=0)
    polygons = plane.polygons(labels)
    assert len(polygons) == 1
    outer, holes = polygons[0]
    assert outer[:, 0].min() == 5 and outer[:, 0].max() == 74 and outer[:, 1].min() == 10 and outer[:, 1].max() == 54
    assert len(holes) == 2


def test_ground_jump_is_ambiguous():
    """Flag a ground 20 cm off the previous frame's (0.1 s before) as ambiguous, not the walk's bob."""
    perception = Perception()
    source = FrameSourceDemo(device="cpu")
    first, second = source.render(0), source.render(1)
    assert perception.process(first).to_json()["ground"]["ambiguous"] is False
    assert perception.process(second).to_json()["ground"]["ambiguous"] is False  # 1/15 s later
    lower = FrameSourceDemo(DemoSceneConfig(camera_height=source.config.camera_height + 0.2), device="cpu").render(0)
    ground = perception.process(dataclasses.replace(lower, t=second.t + 0.1)).to_json()["ground"]
    assert ground["ambiguous"] is True
    assert abs(ground["camera_height_m"] - source.config.camera_height - 0.2) < 0.02
    assert perception.ground_stage.previous_height(second.t + 5.0) is None  # beyond ground_memory_s
