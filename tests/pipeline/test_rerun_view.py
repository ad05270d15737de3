"""The rerun view of ``exocross run --rerun``: what the .rrd holds, read back with rerun's own reader."""

import json
import math
import sys

import cv2
import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from exocross.pipeline import (ConfigError, DemoSceneConfig, Frame, FrameSourceDemo, FrameSourceRecording,  # noqa: E402
                               Intrinsics, Perception, PerceptionConfig, RecordingWriter)
from exocross.pipeline.cli import main  # noqa: E402
from exocross.pipeline.geometry import matrix_from_quaternion_wxyz  # noqa: E402
from exocross.pipeline.rerun_view import (ARTEFACT_COLOR, GROUND_COLOR, HIDDEN_ARTEFACT_COLOR,  # noqa: E402
                                          HIDDEN_FLOOR_COLOR, HIDDEN_OBSTACLE_COLOR, OBSTACLE_COLOR, PLANE_COLORS,
                                          UNLABELLED_COLOR,
                                          CloudLayers, RerunView, RerunViewConfig, sink_from_destination)

WALK = DemoSceneConfig(width=160, height=120, fx=96.25, fy=96.25, frame_count=6, fps=3.0, speed=0.6, seed=5)
"""A quarter-size demo walk in long strides (0.2 m a frame): the first box passes below the camera by
frame 4, so positional tracking keeps it out of view."""

PER_FRAME = ["/world/camera", "/world/camera/image", "/world/camera/image/rgb", "/world/camera/image/depth",
             "/world/camera/points", "/world/camera/ground", "/world/camera/gait/obstacles",
             "/world/camera/gait/hidden_floor", "/world/trajectory",
             "/gait/decision", "/gait/free_length_m"]
"""Entities logged on every frame of the walk (every frame has colour, a pose and a ground)."""


def _read_rrd(path) -> dict[str, list[dict]]:
    """The rows logged on the ``frame`` timeline, per entity path, in frame order: {column: value}, the
    columns being ``frame``, ``time`` [s] and ``Archetype:component``."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if "frame" not in batch.schema.names:
            continue  # static: view coordinates, recording properties
        names = [n for n in batch.schema.names if n in ("frame", "time") or ":" in n]
        # the time line is a duration in ns, finer than Python's timedelta holds
        columns = [[ns / 1e9 for ns in batch.column(n).cast("int64").to_pylist()] if n == "time" else
                   batch.column(n).to_pylist() for n in names]
        rows.setdefault(chunk.entity_path, []).extend(dict(zip(names, values)) for values in zip(*columns))
    for entity_rows in rows.values():
        entity_rows.sort(key=lambda row: row["frame"])
    return rows


def _rgb(packed: list[int]) -> np.ndarray:
    """rerun's packed 0xRRGGBBAA colours as RGB, shape (N, 3), uint8."""
    a = np.asarray(packed, np.uint32).reshape(-1)
    return np.stack([a >> 24, (a >> 16) & 255, (a >> 8) & 255], axis=-1).astype(np.uint8)


def _matrix(flat_columns: list[float]) -> np.ndarray:
    """A rerun 3x3 matrix (stored column after column) as a NumPy matrix, shape (3, 3)."""
    return np.asarray(flat_columns, np.float64).reshape(3, 3, order="F")


def _to_world(points: np.ndarray, pose: dict) -> np.ndarray:
    """Optical-frame points (N, 3) [m] into the world through world_T_camera."""
    return points @ matrix_from_quaternion_wxyz(pose["orientation_wxyz"]).T + np.asarray(pose["position"])


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """The walk written as a recording and run with ``--tracking positional --rerun x.rrd``:
    (the recording directory, its frames, the result lines, the rows of the .rrd)."""
    tmp = tmp_path_factory.mktemp("rerun_walk")
    recording = tmp / "walk"
    with FrameSourceDemo(WALK, device="cpu") as source, RecordingWriter(recording, source.intrinsics,
                                                                         WALK.depth_scale) as writer:
        for frame in source:
            writer.write(frame)
    rrd, out = tmp / "x.rrd", tmp / "r.jsonl"
    assert main(["run", str(recording), "--device", "cpu", "--tracking", "positional", "--rerun", str(rrd),
                 "--out", str(out), "-q"]) == 0
    results = [json.loads(line) for line in out.read_text().splitlines()]
    return recording, list(FrameSourceRecording(recording)), results, _read_rrd(rrd)


def test_one_entry_per_frame(walk):
    """Log every entity once per frame, at the frame's index and time stamp."""
    _, frames, results, rows = walk
    assert [r["index"] for r in results] == [f.index for f in frames] == list(range(WALK.frame_count))
    assert all(r["ground"]["detected"] and "camera_pose" in r for r in results)
    for entity in PER_FRAME:
        assert [row["frame"] for row in rows[entity]] == [r["index"] for r in results], entity
        np.testing.assert_allclose([row["time"] for row in rows[entity]], [r["t"] for r in results], atol=1e-6)


def test_images_are_rgb_and_metric_depth(walk):
    """Log the colour in RGB order and the raw depth with its metres per unit, behind the depth's pinhole."""
    recording, frames, _, rows = walk
    k = frames[0].intrinsics
    for pinhole in rows["/world/camera/image"]:
        np.testing.assert_allclose(_matrix(pinhole["Pinhole:image_from_camera"][0]),
                                   [[k.fx, 0.0, k.ppx], [0.0, k.fy, k.ppy], [0.0, 0.0, 1.0]])
        assert pinhole["Pinhole:resolution"][0] == [k.width, k.height]
    entries = [json.loads(line) for line in (recording / "frames.jsonl").read_text().splitlines()]
    for frame, entry, rgb, depth in zip(frames, entries, rows["/world/camera/image/rgb"],
                                        rows["/world/camera/image/depth"]):
        shape = frame.depth.shape
        image = np.asarray(rgb["Image:buffer"][0], np.uint8).reshape(*shape, 3)
        # OpenCV decodes the PNG as BGR: the logged image is its channels reversed
        np.testing.assert_array_equal(image, cv2.imread(str(recording / entry["color"]), cv2.IMREAD_COLOR)[..., ::-1])
        assert rgb["Image:format"][0]["color_model"] == rr.ColorModel.RGB.value
        logged = np.frombuffer(bytes(depth["DepthImage:buffer"][0]), np.uint16).reshape(shape)
        np.testing.assert_array_equal(logged, cv2.imread(str(recording / entry["depth"]), cv2.IMREAD_UNCHANGED))
        assert depth["DepthImage:meter"][0] == pytest.approx(1.0 / WALK.depth_scale)


def test_points_are_the_valid_depth_pixels_coloured_by_plane(walk):
    """Log one point per valid depth pixel, back-projected, the ground's points in the ground colour."""
    _, frames, results, rows = walk
    assert WALK.width * WALK.height <= RerunViewConfig().max_points  # so every pixel is logged
    max_range = PerceptionConfig().max_range_m
    perception = Perception(device="cpu")  # the same stages again, for the labels the view coloured
    for frame, result, row in zip(frames, results, rows["/world/camera/points"]):
        z = frame.depth.astype(np.float64) * frame.depth_scale
        valid = (frame.depth > 0) & (z <= max_range)
        v, u = np.nonzero(valid)
        k = frame.intrinsics
        expected = np.stack([(u - k.ppx) * z[valid] / k.fx, (v - k.ppy) * z[valid] / k.fy, z[valid]], axis=-1)
        points = np.asarray(row["Points3D:positions"], np.float64)
        assert points.shape == (int(valid.sum()), 3)
        np.testing.assert_allclose(points, expected, atol=1e-5)

        perception.process(frame)
        labels = perception.ground_stage.planes.labels.numpy()[valid]
        colors = _rgb(row["Points3D:colors"])
        is_ground = (colors == GROUND_COLOR).all(axis=1)
        np.testing.assert_array_equal(is_ground, labels == perception.last_ground.ground.index)
        np.testing.assert_array_equal((colors == UNLABELLED_COLOR).all(axis=1), labels < 0)
        # independently of the labels: the ground's points are the floor's, in the scene's world frame
        heights = _to_world(points[is_ground], result["camera_pose"])[:, 2]
        assert is_ground.mean() > 0.5 and np.median(np.abs(heights)) < 0.01


def test_ground_outline_lies_on_the_floor(walk):
    """Log the ground's closed outlines, on the scene's floor."""
    _, _, results, rows = walk
    for result, row in zip(results, rows["/world/camera/ground"]):
        strips = [np.asarray(s, np.float64) for s in row["LineStrips3D:strips"]]
        assert strips
        for strip in strips:
            np.testing.assert_array_equal(strip[0], strip[-1])
            assert np.abs(_to_world(strip, result["camera_pose"])[:, 2]).max() < 0.02


def _gait_corners(obstacle: dict, ground: dict) -> np.ndarray:
    """The 8 corners (8, 3) [m] in the optical frame of an obstacle's gait-frame extents, through the
    ground as SPEC section 1 defines the gait frame."""
    up = np.asarray(ground["normal_camera"], np.float64)
    forward = np.array([0.0, 0.0, 1.0]) - up[2] * up
    forward /= np.linalg.norm(forward)
    left = np.cross(up, forward)
    below_camera = -ground["camera_height_m"] * up
    return np.array([below_camera + d * forward + lateral * left + h * up
                     for d in (obstacle["distance_min_m"], obstacle["distance_max_m"])
                     for lateral in (obstacle["lateral_min_m"], obstacle["lateral_max_m"])
                     for h in (0.0, obstacle.get("height_m", 0.0))])


def _sorted_rows(points: np.ndarray) -> np.ndarray:
    return points[np.lexsort(points.T[::-1])]


def test_boxes_are_the_results_obstacles(walk):
    """Log one box per placed obstacle, at its gait-frame extents, coloured by class and visibility."""
    _, _, results, rows = walk
    kinds = set()
    for result, boxes, gait in zip(results, rows["/world/camera/gait/obstacles"], rows["/world/camera/gait"]):
        placed = [o for o in result["obstacles"]
                  if "merged_from" not in o and ("distance_min_m" in o or "nearest_m" in o)]
        labels = boxes["Boxes3D:labels"]
        assert len(labels) == len(placed) == len(boxes["Boxes3D:centers"]) == len(boxes["Boxes3D:half_sizes"])
        by_id = {int(label.split()[0][1:]): i for i, label in enumerate(labels)}
        assert sorted(by_id) == sorted(o["id"] for o in placed)
        rotation, translation = _matrix(gait["Transform3D:mat3x3"][0]), np.asarray(gait["Transform3D:translation"][0])
        colors = _rgb(boxes["Boxes3D:colors"])
        for o in placed:
            i = by_id[o["id"]]
            centre, half = np.asarray(boxes["Boxes3D:centers"][i]), np.asarray(boxes["Boxes3D:half_sizes"][i])
            corners = centre + half * np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)])
            if "distance_min_m" in o:
                np.testing.assert_allclose(_sorted_rows(corners @ rotation.T + translation),
                                           _sorted_rows(_gait_corners(o, result["ground"])), atol=1e-5)
            else:  # flat on the ground from its nearest point, over its lateral footprint
                assert "unmeasured" in labels[i] and half[2] == 0.0
                np.testing.assert_allclose([centre[0] - half[0], centre[1] - half[1], centre[1] + half[1]],
                                           [o["nearest_m"], *o["footprint_lateral_m"]], atol=1e-5)
            visible = o.get("visible", True)
            expected = {(True, True): OBSTACLE_COLOR, (True, False): HIDDEN_OBSTACLE_COLOR,
                        (False, True): ARTEFACT_COLOR, (False, False): HIDDEN_ARTEFACT_COLOR}[o["is_obstacle"], visible]
            np.testing.assert_array_equal(colors[i], expected)
            assert ("out of view" in labels[i]) == (not visible)
            kinds.add((o["is_obstacle"], visible, "distance_min_m" in o))
    # the walk shows measured obstacles in and out of view and unmeasured artefacts
    assert {(True, True, True), (True, False, True), (False, True, False)} <= kinds


def test_the_floor_each_obstacle_hides_lies_flat_beyond_its_far_edge(walk):
    """Log, per tracked obstacle not yet crossed with ``track.hidden_beyond_m``, a flat box from its far
    edge that long, over its width; the walk's boxes hide some floor in every frame."""
    _, _, results, rows = walk
    for result, boxes in zip(results, rows["/world/camera/gait/hidden_floor"]):
        hiding = {o["id"]: o for o in result["obstacles"] if "merged_from" not in o and o["is_obstacle"]
                  and not o.get("crossed") and o.get("track", {}).get("hidden_beyond_m", 0.0) > 0.0
                  and "distance_max_m" in o}
        assert hiding, result["index"]
        labels = boxes["Boxes3D:labels"]
        assert sorted(int(label[1:]) for label in labels) == sorted(hiding)
        np.testing.assert_array_equal(_rgb(boxes["Boxes3D:colors"]), [HIDDEN_FLOOR_COLOR] * len(labels))
        for label, centre, half in zip(labels, boxes["Boxes3D:centers"], boxes["Boxes3D:half_sizes"]):
            o = hiding[int(label[1:])]
            centre, half = np.asarray(centre), np.asarray(half)
            far = o["distance_max_m"]
            np.testing.assert_allclose(
                [centre[0] - half[0], centre[0] + half[0], centre[1] - half[1], centre[1] + half[1]],
                [far, far + o["track"]["hidden_beyond_m"], o["lateral_min_m"], o["lateral_max_m"]], atol=1e-5)
            assert centre[2] == half[2] == 0.0


def test_camera_pose_and_trajectory(walk):
    """Log world_T_camera of each result and the growing strip of camera positions."""
    _, _, results, rows = walk
    positions = np.array([r["camera_pose"]["position"] for r in results])
    for n, (result, camera, trajectory) in enumerate(zip(results, rows["/world/camera"], rows["/world/trajectory"])):
        pose = result["camera_pose"]
        np.testing.assert_allclose(camera["Transform3D:translation"][0], pose["position"], atol=1e-6)
        w, x, y, z = pose["orientation_wxyz"]
        np.testing.assert_allclose(camera["Transform3D:quaternion"][0], [x, y, z, w], atol=1e-6)
        np.testing.assert_allclose(trajectory["LineStrips3D:strips"][0], positions[:n + 1], atol=1e-6)


def test_gait_state_is_the_path_decision(walk):
    """Log each frame's decision as text and its free length as a scalar."""
    _, _, results, rows = walk
    assert [row["TextLog:text"][0] for row in rows["/gait/decision"]] == [r["path"]["decision"] for r in results]
    np.testing.assert_allclose([row["Scalars:scalars"][0] for row in rows["/gait/free_length_m"]],
                               [r["path"]["free_length_m"] for r in results], atol=1e-9)
    assert len({r["path"]["decision"] for r in results}) > 1  # the walk turns, crosses and walks on


def _log_one(path, cloud: CloudLayers, result: dict, config: RerunViewConfig = RerunViewConfig()) -> dict:
    """Log one synthetic frame of the cloud's size with ``result`` into ``path``; its rows read back."""
    height, width = cloud.plane_labels.shape
    intrinsics = Intrinsics(width=width, height=height, fx=30.0, fy=30.0, ppx=(width - 1) / 2, ppy=(height - 1) / 2)
    frame = Frame(index=result["index"], t=result["t"], depth=np.full((height, width), 1000, np.uint16),
                  depth_scale=0.001, intrinsics=intrinsics)
    with RerunView(str(path), config=config) as view:
        view.log(frame, result, cloud)
    return _read_rrd(path)


def test_point_cap_keeps_a_regular_grid(tmp_path):
    """Cap the cloud at max_points by keeping every s-th pixel, s = ceil(sqrt(H W / max_points))."""
    height, width, cap = 30, 40, 500
    rng = np.random.default_rng(2345)
    points = rng.uniform(0.5, 2.0, (height, width, 3)).astype(np.float32)
    points[rng.random((height, width)) < 0.3] = np.nan
    labels = rng.integers(-1, 3, (height, width)).astype(np.int32)
    result = {"index": 7, "t": 1.25, "ground": {"detected": False}, "obstacles": [],
              "path": {"decision": "stop", "free_length_m": 0.0}}
    row, = _log_one(tmp_path / "cap.rrd", CloudLayers(points=points, plane_labels=labels, ground=None), result,
                    RerunViewConfig(max_points=cap))["/world/camera/points"]
    stride = math.ceil(math.sqrt(height * width / cap))
    kept = np.isfinite(points[::stride, ::stride]).all(axis=-1)
    logged = np.asarray(row["Points3D:positions"])
    assert len(logged) == kept.sum() <= cap
    np.testing.assert_array_equal(logged, points[::stride, ::stride][kept])
    expected = np.array([PLANE_COLORS[label] if label >= 0 else UNLABELLED_COLOR
                         for label in labels[::stride, ::stride][kept]])
    np.testing.assert_array_equal(_rgb(row["Points3D:colors"]), expected)


def test_merged_and_unplaced_obstacles_have_no_box(tmp_path):
    """Box a merged obstacle only as its parts, and leave out a track the result gives no place."""
    part = {"id": 1, "is_obstacle": True, "visible": True, "distance_min_m": 0.5, "distance_max_m": 0.6,
            "lateral_min_m": -0.1, "lateral_max_m": 0.1, "height_m": 0.05}
    merged = {**part, "id": 3, "distance_max_m": 0.9, "merged_from": [1, 2]}
    placeless = {"id": 4, "is_obstacle": False, "visible": False}
    result = {"index": 0, "t": 0.0, "ground": {"detected": True, "normal_camera": [0.0, -0.8, -0.6],
                                              "camera_height_m": 0.8},
              "obstacles": [part, merged, placeless], "path": {"decision": "cross", "free_length_m": 0.5}}
    cloud = CloudLayers(points=np.full((6, 8, 3), np.nan, np.float32), plane_labels=np.full((6, 8), -1, np.int32),
                        ground=None)
    row, = _log_one(tmp_path / "merged.rrd", cloud, result)["/world/camera/gait/obstacles"]
    assert row["Boxes3D:labels"] == ["#1 obstacle"]
    np.testing.assert_allclose(row["Boxes3D:half_sizes"], [[0.05, 0.1, 0.025]], atol=1e-6)


def test_missing_viz_extra(tmp_path, demo_fixture, monkeypatch, capsys):
    """Exit 2 with one line naming the extra to install when rerun-sdk is missing."""
    monkeypatch.setitem(sys.modules, "rerun", None)  # makes ``import rerun`` raise ImportError
    out = str(tmp_path / "r.jsonl")
    assert main(["run", str(demo_fixture), "--rerun", str(tmp_path / "x.rrd"), "--out", out, "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'exocross[viz]'" in err[0]
    assert not (tmp_path / "x.rrd").exists()


def test_destinations(tmp_path, demo_fixture, capsys):
    """Spawn without a destination, save to .rrd, connect to a URL or HOST:PORT; exit 2 on anything else."""
    assert sink_from_destination(None) == sink_from_destination("") == ("spawn", None)
    assert sink_from_destination("out/walk.RRD") == ("save", "out/walk.RRD")
    assert sink_from_destination("rerun+http://10.0.0.2:9876/proxy") == ("connect", "rerun+http://10.0.0.2:9876/proxy")
    assert sink_from_destination("viewer.local:9877") == ("connect", "rerun+http://viewer.local:9877/proxy")
    for bad in ("walk.mp4", "viewer.local:port", ":9876"):
        with pytest.raises(ConfigError, match="--rerun"):
            sink_from_destination(bad)
    out = str(tmp_path / "r.jsonl")
    assert main(["run", str(demo_fixture), "--rerun", str(tmp_path / "no" / "such" / "x.rrd"), "--out", out, "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--rerun" in err[0]
