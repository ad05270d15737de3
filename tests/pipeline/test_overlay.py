"""Overlays (``exocross run --overlay``): what is drawn where, and the PNG and video writers."""

import math

import cv2
import numpy as np
import pytest

from exocross.pipeline import FrameSourceDemo, Perception
from exocross.pipeline.cli import main
from exocross.pipeline.overlay import (CORRIDOR, DECISION_COLORS, GREEN, HIDDEN_FLOOR, ORANGE, RED, OverlayConfig,
                                       OverlayWriter, draw_overlay, gait_to_pixels, read_layers)


def _demo_frame(index: int = 10):
    source = FrameSourceDemo(device="cpu")
    perception = Perception()
    frame = source.render(index)
    result = perception.process(frame).to_json()
    return source.config, frame, result, read_layers(perception, result)


def _has(image: np.ndarray, color, box=None) -> bool:
    if box is not None:
        u0, v0, u1, v1 = box
        image = image[v0:v1, u0:u1]
    return bool((image == np.array(color, np.uint8)).all(axis=-1).any())


def test_floor_points_project_where_the_camera_sees_them():
    """gait_to_pixels through the reported ground plane lands within 1.5 px of the demo camera's own
    projection of the same floor points (its pose, heading included)."""
    scene, frame, result, _ = _demo_frame()
    position = scene.camera_position(10)
    rotation = scene.world_from_camera(10 / scene.fps)
    heading = math.atan2(rotation[1, 2], rotation[0, 2])
    gait = np.array([[x, y, 0.0] for x in (0.5, 1.0, 1.8) for y in (-0.3, 0.0, 0.3)])
    c, s = math.cos(heading), math.sin(heading)
    world = np.stack([position[0] + c * gait[:, 0] - s * gait[:, 1], position[1] + s * gait[:, 0] + c * gait[:, 1],
                      np.zeros(len(gait))], axis=-1)
    cam = (world - position) @ rotation
    i = frame.intrinsics
    truth = np.stack([i.fx * cam[:, 0] / cam[:, 2] + i.ppx, i.fy * cam[:, 1] / cam[:, 2] + i.ppy], axis=-1)
    np.testing.assert_allclose(gait_to_pixels(gait, result["ground"], i), truth, atol=1.5)


def test_overlay_outlines_ground_and_obstacles_and_shows_the_decision():
    """Green ground outline and "Gr", an orange outline and a red box in each obstacle's box (labelled),
    the corridor where it meets the floor 1 m ahead, the decision's colour top right, and an inset."""
    _, frame, result, layers = _demo_frame()
    config = OverlayConfig()
    image = draw_overlay(frame, result, layers, corridor_width_m=0.6, config=config)
    scale = math.ceil(config.min_width_px / frame.intrinsics.width)
    height, width = scale * frame.intrinsics.height, scale * frame.intrinsics.width
    assert image.shape == (height, width + config.inset_px, 3) and image.dtype == np.uint8
    assert _has(image, GREEN, (0, 0, 60, 30))  # "Gr"
    assert _has(image[:, :width], GREEN)
    obstacles = [o for o in result["obstacles"] if o["is_obstacle"]]
    assert len(obstacles) == 2
    for o in obstacles:
        u0, v0, u1, v1 = (scale * c for c in o["bbox_px"])
        assert _has(image, ORANGE, (u0 - 3, v0 - 3, u1 + scale + 3, v1 + scale + 3))
        assert _has(image, RED, (u0, v0, u1 + scale + 1, v1 + scale + 1))
    (u, v), = gait_to_pixels(np.array([[1.0, 0.3, 0.0]]), result["ground"], frame.intrinsics) * scale
    assert _has(image, CORRIDOR, (int(u) - 3, int(v) - 3, int(u) + 4, int(v) + 4))
    assert _has(image, DECISION_COLORS[result["path"]["decision"]], (width - 260, 0, width, 30))
    assert image[:, width:].std() > 0  # the inset is drawn


def test_inset_shows_an_obstacle_out_of_view():
    """A tracked obstacle out of view appears in the top view only (dashed), not in the image."""
    _, frame, result, layers = _demo_frame()
    behind = {"id": 9, "is_obstacle": True, "visible": False, "crossed": False, "distance_min_m": 0.3,
              "distance_max_m": 0.5, "lateral_min_m": -0.2, "lateral_max_m": 0.2, "height_m": 0.1}
    config = OverlayConfig()
    width = math.ceil(config.min_width_px / frame.intrinsics.width) * frame.intrinsics.width
    without = draw_overlay(frame, {**result, "obstacles": []}, layers, 0.6, config)
    with_it = draw_overlay(frame, {**result, "obstacles": [behind]}, layers, 0.6, config)
    assert np.array_equal(without[:, :width], with_it[:, :width])
    assert _has(with_it[:, width:], RED) and not _has(without[:, width:], RED)


def test_inset_fills_the_floor_an_obstacle_hides_beyond_it():
    """Beyond a tracked obstacle's far edge the top view fills the floor it hides from the camera
    (``track.hidden_beyond_m``), over the obstacle's width: rows between the far edge and the hidden
    floor's end at the inset's scale, nothing where none is hidden; a box lying in that floor keeps its
    outline."""
    _, frame, result, layers = _demo_frame()
    box = {"id": 9, "is_obstacle": True, "visible": True, "crossed": False, "distance_min_m": 0.8,
           "distance_max_m": 1.0, "lateral_min_m": -0.2, "lateral_max_m": 0.2, "height_m": 0.15}
    config = OverlayConfig()
    width = math.ceil(config.min_width_px / frame.intrinsics.width) * frame.intrinsics.width
    plain = draw_overlay(frame, {**result, "obstacles": [box]}, layers, 0.6, config)[:, width:]
    hiding = {**box, "track": {"id": 9, "hidden_beyond_m": 0.3}}
    inset = draw_overlay(frame, {**result, "obstacles": [hiding]}, layers, 0.6, config)[:, width:]
    camera_row = inset.shape[0] - 40
    metres = (camera_row - 20) / config.inset_range_m
    rows = np.flatnonzero((inset == np.array(HIDDEN_FLOOR, np.uint8)).all(axis=-1).any(axis=1))
    assert not _has(plain, HIDDEN_FLOOR)
    assert rows.min() == pytest.approx(camera_row - 1.3 * metres, abs=1.0)  # far edge + hidden
    assert rows.max() == pytest.approx(camera_row - 1.0 * metres, abs=3.0)  # the box's outline covers its edge
    columns = np.flatnonzero((inset == np.array(HIDDEN_FLOOR, np.uint8)).all(axis=-1).any(axis=0))
    assert columns.max() - columns.min() == pytest.approx(0.4 * metres, abs=4.0)
    low = {**box, "id": 10, "distance_min_m": 1.05, "distance_max_m": 1.15, "height_m": 0.03}
    both = draw_overlay(frame, {**result, "obstacles": [low, hiding]}, layers, 0.6, config)[:, width:]
    far_side = both[int(round(camera_row - 1.15 * metres)), both.shape[1] // 2]  # the low box's, straight ahead
    np.testing.assert_array_equal(far_side, RED)


def test_writers_make_pngs_and_a_video(tmp_path):
    """A directory gets one PNG per frame by index; a .mp4 becomes a video of every frame, at the rate of
    the frames' time stamps."""
    images = [np.full((48, 64, 3), 40 * k, np.uint8) for k in range(4)]
    with OverlayWriter(tmp_path / "pngs") as pngs:
        for k, image in enumerate(images):
            pngs.write(image, index=k + 10, t=k / 10.0)
    assert sorted(p.name for p in (tmp_path / "pngs").iterdir()) == [f"overlay_{k:06d}.png" for k in range(10, 14)]
    assert np.array_equal(cv2.imread(str(tmp_path / "pngs" / "overlay_000012.png")), images[2])
    with OverlayWriter(tmp_path / "walk.mp4") as video:
        for k, image in enumerate(images):
            video.write(image, index=k, t=k / 10.0)
    capture = cv2.VideoCapture(str(tmp_path / "walk.mp4"))
    assert capture.isOpened() or pytest.skip("this OpenCV cannot read MP4 back")
    assert capture.get(cv2.CAP_PROP_FPS) == pytest.approx(10.0, abs=0.1)
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 4


def test_run_writes_an_overlay_per_frame(tmp_path, demo_fixture):
    """exocross run SOURCE --overlay DIR writes one overlay per frame next to the results."""
    out = tmp_path / "overlays"
    assert main(["run", str(demo_fixture), "--overlay", str(out), "--out", str(tmp_path / "r.jsonl"), "-q"]) == 0
    written = sorted(out.glob("overlay_*.png"))
    assert len(written) == 4
    image = cv2.imread(str(written[0]))
    assert image.shape[0] >= 120 and image.shape[1] > OverlayConfig().min_width_px
