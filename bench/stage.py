"""The ground stage as issue 4 times it: a frame's upload, point cloud and normals, planes, ground and
candidates, synchronised, on the polylidar frames (424x240), or demo frames where they are absent."""

import time
from pathlib import Path

import numpy as np
import warp as wp

from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, FrameSourceRecording, Perception

ROOT = Path(__file__).resolve().parents[1]
REALDATA = ROOT.parent / "shared" / "realdata"
PARTS = ("upload", "geometry", "ground")


def stage_frames(realdata: Path = REALDATA) -> tuple[str, list]:
    """(source name, frames): the polylidar recording, else five demo frames at 424x240."""
    path = realdata / "recordings" / "polylidar_d435_basement"
    if path.is_dir():
        return "polylidar_d435_basement", list(FrameSourceRecording(path))
    config = DemoSceneConfig(width=424, height=240, fx=255.0, fy=255.0, frame_count=5)
    return "demo 424x240", list(FrameSourceDemo(config, device="cpu"))


def run_stage(perception: Perception, frame) -> None:
    """Upload, geometry and ground stage of one frame, finished on the device."""
    perception.upload(frame)
    perception.launch_geometry(frame)
    perception.launch_ground(frame)
    wp.synchronize_device(perception.device)


def time_stage(perceptions: dict[str, Perception], frames: list, repeats: int) -> dict[str, dict[str, np.ndarray]]:
    """Milliseconds per frame of each part and their total, for each named perception, over
    ``repeats`` passes of ``frames`` after two warm-up passes (the second captures the stage's
    graphs). The perceptions take turns frame by frame, so a ratio between them is measured under
    the same load."""
    for _ in range(2):
        for frame in frames:
            for perception in perceptions.values():
                run_stage(perception, frame)
    times = {name: {part: [] for part in (*PARTS, "total")} for name in perceptions}
    for _ in range(repeats):
        for frame in frames:
            for name, perception in perceptions.items():
                device = perception.device
                t0 = time.perf_counter()
                perception.upload(frame)
                wp.synchronize_device(device)
                t1 = time.perf_counter()
                perception.launch_geometry(frame)
                wp.synchronize_device(device)
                t2 = time.perf_counter()
                perception.launch_ground(frame)
                wp.synchronize_device(device)
                t3 = time.perf_counter()
                for part, seconds in zip((*PARTS, "total"), (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
                    times[name][part].append(seconds * 1000.0)
    return {name: {part: np.array(v) for part, v in parts.items()} for name, parts in times.items()}
