"""Inputs for the tracking benchmarks: perception results of many obstacles on a straight walk (made
without rendering, so only the tracker is timed), and the error of a tracker over a rendered walk."""

import copy
import math

import numpy as np

from exocross.pipeline import DemoSceneConfig, Frame, FrameSourceDemo, Perception, PerceptionConfig, Pose
from exocross.pipeline.geometry import accel_from_rotation, quaternion_wxyz_from_matrix, world_from_camera
from exocross.pipeline.results import PerceptionResult

SMALL = dict(width=424, height=240, fx=255.0, fy=255.0)
"""The benchmarks' image: a D435 at 424x240."""
CAMERA = DemoSceneConfig(**SMALL)


def grid_walk(obstacle_count: int, frames: int = 60, seed: int = 0) -> list[tuple[Frame, PerceptionResult]]:
    """A camera walking at 0.4 m/s (15 fps) towards ``obstacle_count`` 10 x 15 cm boxes on a grid
    0.6-3.0 m ahead, each measured with 5 mm noise while 0.3-2.5 m ahead and within 1.2 m of the
    walking line, with a recorded pose per frame."""
    rng = np.random.default_rng(seed)
    columns = max(1, min(obstacle_count, 5))
    rows = math.ceil(obstacle_count / columns)
    xs = np.linspace(0.6, 3.0, rows)
    ys = np.linspace(-1.0, 1.0, columns) if columns > 1 else np.zeros(1)
    boxes = [(x, y) for x in xs for y in ys][:obstacle_count]
    rotation = world_from_camera(math.radians(CAMERA.pitch_deg))
    up = rotation.T @ np.array([0.0, 0.0, 1.0])
    depth = np.zeros((CAMERA.height, CAMERA.width), np.uint16)
    out = []
    for k in range(frames):
        t = k / 15.0
        camera_x = 0.4 * t
        obstacles = []
        for x, y in boxes:
            near = x - 0.05 - camera_x
            if not 0.3 < near < 2.5 or abs(y) > 1.2:
                continue
            e = rng.normal(0.0, 0.005, 5)
            obstacles.append({"id": len(obstacles), "is_obstacle": True, "in_path": abs(y) < 0.4, "visible": True,
                              "border": [], "distance_min_m": near + e[0], "distance_max_m": near + 0.1 + e[1],
                              "lateral_min_m": y - 0.075 + e[2], "lateral_max_m": y + 0.075 + e[3],
                              "width_m": 0.15, "height_m": 0.1 + e[4], "crossable": True, "nearest_m": near})
        pose = Pose(position=np.array([camera_x, 0.0, CAMERA.camera_height]),
                    orientation_wxyz=quaternion_wxyz_from_matrix(rotation))
        frame = Frame(index=k, t=t, depth=depth, depth_scale=0.001, intrinsics=CAMERA.intrinsics,
                      accel=accel_from_rotation(rotation), pose=pose)
        ground = {"detected": True, "normal_camera": up.tolist(), "camera_height_m": CAMERA.camera_height,
                  "angle_to_gravity_deg": 0.0}
        out.append((frame, PerceptionResult(index=k, t=t, ground=ground, obstacles=obstacles,
                                            path={"decision": "walk", "free_length_m": 1.0}, timing_ms={})))
    return out


def walk_errors(scene: DemoSceneConfig, tracker, trailing_foot_m: float) -> dict[str, np.ndarray]:
    """Run perception and ``tracker`` over a rendered walk; the tracked distance_min_m minus the truth
    for every obstacle entry of a box still ahead of the trailing foot, split by ``visible``."""
    perception = Perception(PerceptionConfig())
    errors = {"in view": [], "out of view": []}
    for frame in FrameSourceDemo(scene, device="cpu"):
        result = tracker.update(copy.deepcopy(perception.process(frame)), frame).to_json()
        truth = scene.box_footprints(frame.index)
        for o in result["obstacles"]:
            if not o["is_obstacle"] or "merged_from" in o or "distance_min_m" not in o:
                continue
            centre = np.array([(o["distance_min_m"] + o["distance_max_m"]) / 2, (o["lateral_min_m"] + o["lateral_max_m"]) / 2])
            d = np.hypot(truth[:, :2].mean(axis=1) - centre[0], truth[:, 2:].mean(axis=1) - centre[1])
            k = int(np.argmin(d))
            if d[k] < 0.15 and truth[k, 1] >= trailing_foot_m:
                errors["in view" if o["visible"] else "out of view"].append(o["distance_min_m"] - truth[k, 0])
    return {key: np.array(v) for key, v in errors.items()}
