"""Tracking: cost per frame with 1, 10 and 50 tracked obstacles (against perception's own per-frame
time at 424x240, measured in the same run), and the tracked distance error over rendered walks.

    python bench/tracking_report.py [--frames 60] [--skip-walks]
"""

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
wp.config.log_level = wp.LOG_WARNING

from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception, PerceptionConfig  # noqa: E402
from exocross.pipeline.cli import make_tracker  # noqa: E402
from exocross.pipeline.tracking import Tracker, TrackingConfig  # noqa: E402
from tracking_cases import SMALL, grid_walk, walk_errors  # noqa: E402


def time_tracker(mode: str, walk) -> np.ndarray:
    """Milliseconds of ``Tracker.update`` per frame over the walk (after one warm-up pass)."""
    times = []
    for attempt in range(2):
        tracker = make_tracker(mode, PerceptionConfig())
        for frame, result in walk:
            copied = copy.deepcopy(result)
            start = time.perf_counter()
            tracker.update(copied, frame)
            if attempt:
                times.append((time.perf_counter() - start) * 1000.0)
    return np.array(times)


def time_perception(frames: int) -> np.ndarray:
    """Milliseconds of ``Perception.process`` per demo frame at 424x240 (the baseline)."""
    perception = Perception()
    rendered = list(FrameSourceDemo(DemoSceneConfig(**SMALL, frame_count=frames), device="cpu"))
    for frame in rendered[:2]:
        perception.process(frame)
    times = []
    for frame in rendered:
        start = time.perf_counter()
        perception.process(frame)
        times.append((time.perf_counter() - start) * 1000.0)
    return np.array(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--skip-walks", action="store_true", help="only the cost table")
    args = parser.parse_args()

    baseline = np.median(time_perception(10))
    print(f"perception per frame, demo 424x240, this CPU: {baseline:.1f} ms (baseline)\n")
    print("| tracked obstacles | mode | median ms | p99 ms | share of perception |")
    print("|---|---|---|---|---|")
    for count in (1, 10, 50):
        walk = grid_walk(count, frames=args.frames)
        live = max(len(r.obstacles) for _, r in walk)
        for mode in ("visual", "positional"):
            ms = time_tracker(mode, walk)
            print(f"| {count} ({live} in view at most) | {mode} | {np.median(ms):.2f} | {np.percentile(ms, 99):.2f} "
                  f"| {np.median(ms) / baseline:.3f} |")
    if args.skip_walks:
        return
    trailing = TrackingConfig().trailing_foot_m
    print("\nTracked distance_min_m minus truth over rendered walks (424x240, 60 frames, two boxes), cm:\n")
    print("| walk | mode | in view: median abs / worst | out of view: median abs / worst |")
    print("|---|---|---|---|")
    walks = [("clean poses", {}), ("pose noise 2 mm, 0.15 deg", dict(pose_noise_m=0.002, pose_noise_deg=0.15)),
             ("pose noise 3 mm, 0.2 deg", dict(pose_noise_m=0.003, pose_noise_deg=0.2)),
             ("pose noise 5 mm, 0.3 deg", dict(pose_noise_m=0.005, pose_noise_deg=0.3)),
             ("3 mm + pose dropout 0.2 s + 2 dropped frames",
              dict(pose_noise_m=0.003, pose_noise_deg=0.2, pose_dropout=(20, 23), dropped_frames=(30, 31)))]
    view = make_tracker("positional", PerceptionConfig()).view
    for name, overrides in walks:
        scene = DemoSceneConfig.walk(**SMALL, frame_count=60, seed=3, **overrides)
        for mode, tracker in (("positional", make_tracker("positional", PerceptionConfig())),
                              ("visual", Tracker(view=view))):
            if mode == "visual" and overrides:
                continue
            errors = walk_errors(scene, tracker, trailing)
            cells = [f"{100 * np.median(np.abs(e)):.2f} / {100 * np.max(np.abs(e)):.2f}" if e.size else "-"
                     for e in (errors["in view"], errors["out of view"])]
            print(f"| {name} | {mode} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
