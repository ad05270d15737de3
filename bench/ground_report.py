"""Evaluation table of the ground stage (issue 4): synthetic accuracy, real recordings, speed.

    python bench/ground_report.py [--device cpu|cuda:0] [--realdata DIR] [--repeats 20] [--speed-only]

Synthetic scenes: the demo renderer with D4xx-like noise, camera 0.7-1.0 m high, pitch 35-75 deg,
roll -5..5 deg; errors of the ground normal and camera height, and whether every box fully in view
and the dropout became a candidate. Real recordings: ground, angle to the recorded gravity, height,
the stage's time, and a NumPy RANSAC plane fit on the same points for agreement and time (ratio
measured in this run). Speed: the stage (upload, point cloud and normals, planes, ground and
candidates) per polylidar frame, with graph replay and, as the baseline in the same run, without.
"""

import argparse
import itertools
import math
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ransac import ransac_plane  # noqa: E402
from stage import PARTS, run_stage, stage_frames, time_stage  # noqa: E402

from exocross.pipeline import (DemoSceneConfig, FrameSourceDemo, FrameSourceRecording, Perception,  # noqa: E402
                               PerceptionConfig)

ROOT = Path(__file__).resolve().parents[1]


def _project(config, pts):
    rot = config.world_from_camera()
    cam = (np.asarray(pts, float) - config.camera_position(0)) @ rot
    i = config.intrinsics
    return np.stack([i.fx * cam[:, 0] / cam[:, 2] + i.ppx, i.fy * cam[:, 1] / cam[:, 2] + i.ppy], -1), cam[:, 2]


def _inside(bbox, uv):
    return bbox[0] <= uv[0] <= bbox[2] and bbox[1] <= uv[1] <= bbox[3]


def synthetic(perception) -> list[dict]:
    rows = []
    for pitch, height, roll in itertools.product((35, 45, 55, 65, 75), (0.7, 0.85, 1.0), (-5.0, 0.0, 5.0)):
        config = DemoSceneConfig(width=424, height=240, fx=255.0, fy=255.0, pitch_deg=pitch, camera_height=height,
                                 roll_deg=roll, seed=int(pitch * 10 + height * 100 + roll))
        frame = FrameSourceDemo(config, device="cpu").render(0)
        result = perception.process(frame).to_json()
        g = result["ground"]
        up = config.world_from_camera().T @ np.array([0.0, 0.0, 1.0])
        row = {"pitch": pitch, "height": height, "roll": roll, "detected": g["detected"]}
        if g["detected"]:
            row["normal_err_deg"] = math.degrees(math.acos(min(1.0, float(np.dot(g["normal_camera"], up)))))
            row["height_err_cm"] = 100 * (g["camera_height_m"] - height)
        in_view = found = 0
        for box in config.boxes:
            corners = [(box.x + sx * box.length / 2, box.y + sy * box.width / 2, z)
                       for sx, sy, z in itertools.product((-1, 1), (-1, 1), (0.0, box.height))]
            uv, z = _project(config, corners)
            if (z > 0).all() and (uv >= 0).all() and (uv[:, 0] < config.width).all() and (uv[:, 1] < config.height).all():
                in_view += 1
                centre, _ = _project(config, [(box.x, box.y, box.height / 2)])
                found += any(_inside(o["bbox_px"], centre[0]) for o in result["obstacles"])
        row["boxes"] = f"{found}/{in_view}"
        x, y, r = config.dropout
        rim, z = _project(config, [(x + r * math.cos(a), y + r * math.sin(a), 0.0) for a in np.linspace(0, 2 * math.pi, 16)])
        seen = rim[(z > 0) & (rim[:, 0] >= 0) & (rim[:, 1] >= 0) & (rim[:, 0] < config.width) & (rim[:, 1] < config.height)]
        if len(seen):
            lo, hi = seen.min(0), seen.max(0)
            row["dropout"] = any(o["bbox_px"][0] <= hi[0] and lo[0] <= o["bbox_px"][2] and o["bbox_px"][1] <= hi[1]
                                 and lo[1] <= o["bbox_px"][3] for o in result["obstacles"])
        rows.append(row)
    return rows


def _timed(fn, repeats):
    samples = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        samples.append((time.perf_counter() - t) * 1000)
    return out, float(np.median(samples))


def real(perception, realdata: Path, repeats: int) -> list[dict]:
    rows = []
    for name in ("polylidar_d435_basement", "stairs_kinect2_exoskeleton", "felix_d4xx_floor_boxes"):
        path = realdata / "recordings" / name
        if not path.is_dir():
            continue
        for frame in FrameSourceRecording(path):
            g = perception.process(frame).to_json()["ground"]
            run_stage(perception, frame)  # the frame's graphs are captured on this second call
            _, ours_ms = _timed(lambda: run_stage(perception, frame), repeats)
            row = {"recording": name.split("_")[0], "frame": frame.index, "detected": g["detected"],
                   "height_m": g.get("camera_height_m"), "angle_deg": g.get("angle_to_gravity_deg"),
                   "planes": g["plane_count"], "candidates": len(perception.last_ground.candidates),
                   "stage_ms": ours_ms}
            pts = perception._points.numpy().reshape(-1, 3)
            pts = pts[np.isfinite(pts[:, 2]) & (pts[:, 2] < perception.config.ground.fit_range_m)]
            if len(pts) > 100:
                (n, d, _), ransac_ms = _timed(lambda: ransac_plane(pts), max(1, repeats // 5))
                row["ransac_height_m"] = float(d)
                row["ransac_ms"] = ransac_ms
                if frame.accel is not None:
                    up = frame.accel / np.linalg.norm(frame.accel)
                    row["ransac_angle_deg"] = math.degrees(math.acos(min(1.0, abs(float(n @ up)))))
                if g["detected"]:
                    row["normals_agree_deg"] = math.degrees(math.acos(min(1.0, abs(float(np.dot(n, g["normal_camera"]))))))
            rows.append(row)
    return rows


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def _table(rows: list[dict]) -> str:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    widths = {k: max(len(k), *(len(_fmt(r.get(k, "-"))) for r in rows)) for k in keys}
    lines = ["  ".join(k.rjust(widths[k]) for k in keys)]
    lines += ["  ".join(_fmt(r.get(k, "-")).rjust(widths[k]) for k in keys) for r in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--realdata", type=Path, default=ROOT.parent / "shared" / "realdata")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--speed-only", action="store_true", help="only the speed table")
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    if args.speed_only:
        speed(args.device, args.realdata, args.repeats)
        return
    perception = Perception(device=args.device)
    rows = synthetic(perception)
    print(f"Synthetic scenes ({len(rows)}), device {args.device}")
    print(_table(rows))
    detected = [r for r in rows if r["detected"]]
    print(f"detected {len(detected)}/{len(rows)}; max |normal error| "
          f"{max(r['normal_err_deg'] for r in detected):.2f} deg; max |height error| "
          f"{max(abs(r['height_err_cm']) for r in detected):.2f} cm; boxes in view found "
          f"{sum(int(r['boxes'].split('/')[0]) for r in rows)}/{sum(int(r['boxes'].split('/')[1]) for r in rows)}; "
          f"dropouts in view found {sum(r.get('dropout') is True for r in rows)}/{sum('dropout' in r for r in rows)}")
    rows = real(perception, args.realdata, args.repeats)
    if rows:
        print(f"\nReal recordings ({args.realdata}), median of {args.repeats} runs per frame")
        print(_table(rows))
        timed = [r for r in rows if "ransac_ms" in r]
        ratio = np.median([r["ransac_ms"] / r["stage_ms"] for r in timed])
        print(f"ground stage (geometry, planes, ground, candidates) vs NumPy RANSAC plane fit (200 iterations, "
              f"one plane) on the same points: RANSAC / ours = {ratio:.2f} (median over frames)")
    speed(args.device, args.realdata, args.repeats)


def speed(device: str, realdata: Path, repeats: int) -> None:
    """Median and spread of the stage per frame, with graph replay and without (the baseline), in turns."""
    source, frames = stage_frames(realdata)
    print(f"\nGround stage speed, {source}, {frames[0].depth.shape[1]}x{frames[0].depth.shape[0]}, device "
          f"{device}, {repeats} passes of {len(frames)} frames")
    perceptions = {"graph replay": Perception(PerceptionConfig(graphs=True), device=device),
                   "every launch (baseline)": Perception(PerceptionConfig(graphs=False), device=device)}
    measured = time_stage(perceptions, frames, repeats)
    rows = []
    totals = {}
    for name, times in measured.items():
        totals[name] = float(np.median(times["total"]))
        row = {"launch": name}
        for part in (*PARTS, "total"):
            row[f"{part}_ms"] = float(np.median(times[part]))
        row["total_p10_ms"] = float(np.percentile(times["total"], 10))
        row["total_p90_ms"] = float(np.percentile(times["total"], 90))
        rows.append(row)
    print(_table(rows))
    graph, baseline = totals["graph replay"], totals["every launch (baseline)"]
    print(f"median per frame {graph:.2f} ms (goal on the 2-core CI CPU: <= 5 ms); baseline / graph replay = "
          f"{baseline / graph:.2f} (the two take turns frame by frame)")


if __name__ == "__main__":
    main()
