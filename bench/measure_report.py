"""Accuracy of obstacle distance, height and width (issues 6 and 14): exact vs the paper's band method.

    python bench/measure_report.py [--scenes 150] [--hard 15] [--device cpu] [--realdata DIR]

1. Clean generated scenes: camera 0.7-1.0 m high, pitch 35-75 deg, roll -5..5 deg, one box 3-20 cm
   high whose near face is 0.25-1.0 m ahead, D4xx-like depth noise growing with range. Errors are
   reported for boxes fully in view, per range of the near face; the goal for the exact method is
   max |error| <= 1 cm for distance_min and height and <= 2 cm for width at 0.25-0.8 m.
2. Hard cases (bench/hard_cases.py), exact method, near faces 0.3-0.7 m: near-edge error (positive:
   reported farther than it is; goal |error| <= 1 cm and never more than 1 cm farther), width,
   far edge of what the controller steps over, camera height, per kind.
3. Real frames (polylidar basement): every measured obstacle's near edge against the nearest points
   standing 1.5 cm off the ground inside its mask (goal: within 3 cm).
"""

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hard_cases import KINDS, evaluate, make_hard_cases  # noqa: E402

from exocross.pipeline import (DemoBox, DemoSceneConfig, FrameSourceDemo, FrameSourceRecording, Perception,  # noqa: E402
                               PerceptionConfig)
from exocross.pipeline.measure import MeasureConfig  # noqa: E402

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def make_scenes(count: int, seed: int = 9, width: int = 424, height: int = 240):
    rng = np.random.default_rng(seed)
    f = 385.0 * width / 640.0
    scenes = []
    while len(scenes) < count:
        pitch, cam_h, roll = rng.uniform(35, 75), rng.uniform(0.7, 1.0), rng.uniform(-5, 5)
        near = rng.uniform(0.25, 1.0)
        h = rng.uniform(0.03, 0.20)
        length, wide = rng.uniform(0.1, 0.3), rng.uniform(0.15, 0.4)
        box = DemoBox(x=near + length / 2, y=rng.uniform(-0.15, 0.15), length=length, width=wide, height=h,
                      color=tuple(rng.uniform(30, 230, 3)))
        config = DemoSceneConfig(width=width, height=height, fx=f, fy=f, pitch_deg=pitch, camera_height=cam_h,
                                 roll_deg=roll, boxes=(box,), dropout=(0.0, 0.0, 0.0), seed=int(rng.integers(1 << 30)))
        if _fully_in_view(config, box):
            scenes.append((config, box))
    return scenes


def _fully_in_view(config, box) -> bool:
    rot = config.world_from_camera()
    corners = np.array([(box.x + sx * box.length / 2, box.y + sy * box.width / 2, z)
                        for sx, sy, z in itertools.product((-1, 1), (-1, 1), (0.0, box.height))])
    cam = (corners - config.camera_position(0)) @ rot
    i = config.intrinsics
    u = i.fx * cam[:, 0] / cam[:, 2] + i.ppx
    v = i.fy * cam[:, 1] / cam[:, 2] + i.ppy
    return bool((cam[:, 2] > 0).all() and (u >= 1).all() and (u < config.width - 1).all() and (v >= 1).all()
                and (v < config.height - 1).all())


def measure(scenes, method: str, device: str):
    perception = Perception(PerceptionConfig(measure=MeasureConfig(method=method)), device=device)
    rows = []
    for config, box in scenes:
        result = perception.process(FrameSourceDemo(config, device="cpu").render(0)).to_json()
        near = box.x - box.length / 2
        measured = [o for o in result["obstacles"] if "height_m" in o and "merged_from" not in o]
        # the candidate whose extent covers the box centre
        hit = [o for o in measured if o["distance_min_m"] - 0.1 <= box.x <= o["distance_max_m"] + 0.1
               and o["lateral_min_m"] - 0.1 <= box.y <= o["lateral_max_m"] + 0.1]
        row = {"near": near, "height": box.height, "found": bool(hit)}
        if hit:
            o = max(hit, key=lambda o: o["pixel_count"])
            row.update(d_err=o["distance_min_m"] - near, h_err=o["height_m"] - box.height, w_err=o["width_m"] - box.width)
        rows.append(row)
    return rows


def summary(rows, lo, hi) -> str:
    sel = [r for r in rows if lo <= r["near"] < hi]
    found = [r for r in sel if r["found"]]
    if not found:
        return f"{lo:.2f}-{hi:.2f} m: {len(sel)} boxes, none measured"
    d = np.abs([r["d_err"] for r in found]) * 100
    h = np.abs([r["h_err"] for r in found]) * 100
    w = np.abs([r["w_err"] for r in found]) * 100
    return (f"{lo:.2f}-{hi:.2f} m: {len(found)}/{len(sel)} measured | distance_min |err| median {np.median(d):.2f} "
            f"max {d.max():.2f} cm | height median {np.median(h):.2f} max {h.max():.2f} cm | width median "
            f"{np.median(w):.2f} max {w.max():.2f} cm")


def hard_summary(rows) -> list[str]:
    """Median / worst per kind, in cm."""
    lines = []
    for kind in KINDS:
        sel = [r for r in rows if r["kind"] == kind]
        found = [r for r in sel if r["found"]]
        line = f"{kind:15s} {len(found):2d}/{len(sel):2d} found"
        if found:
            near = np.array([r["near_err"] for r in found]) * 100
            far = np.array([r["far_err"] for r in found if r["far_err"] is not None]) * 100
            width = np.abs([r["width_err"] for r in found]) * 100
            line += (f" | near err median {np.median(near):+.2f} worst farther {near.max():+.2f} worst nearer "
                     f"{near.min():+.2f} cm, {np.mean(near > 1.0):.0%} > 1 cm farther | width |err| median "
                     f"{np.median(width):.2f} max {width.max():.2f}"
                     + (f" | far err median {np.median(far):+.2f} worst short {far.min():+.2f} cm"
                        if far.size else "") +
                     f" | height unknown {np.mean([r['height_unknown'] for r in found]):.0%}, crossable "
                     f"{np.mean([r['crossable'] for r in found]):.0%}")
        cam = [abs(r["camera_height_err"]) * 100 for r in sel if r["camera_height_err"] is not None]
        if cam:
            line += f" | camera height |err| max {max(cam):.2f} cm"
            line += f", ambiguous {np.mean([r['ambiguous'] for r in sel if 'ambiguous' in r]):.0%}"
        lines.append(line)
    return lines


def realdata_table(root: Path, device: str) -> list[str]:
    """Each measured obstacle of the polylidar frames: reported near edge vs the nearest points standing
    1.5 cm off (above or below) the ground inside its mask (the 1st and the 3rd nearest, in NumPy)."""
    perception = Perception(device=device)
    lines = ["index  id  pixels  measurement  reported  nearest  3rd nearest  reported - 3rd [cm]"]
    for frame in FrameSourceRecording(root / "recordings" / "polylidar_d435_basement"):
        result = perception.process(frame).to_json()
        labels = perception.ground_stage.candidates.labels.numpy()
        gait = perception.measure_stage.gait.numpy()
        step_cut = {o["id"] for o in result["obstacles"] if o.get("merged_by") == "step"}
        for cand, o in zip(perception.last_ground.candidates, result["obstacles"]):
            if "distance_min_m" not in o or o.get("merged_into") in step_cut:
                continue  # a part cut at a step: its candidate's mask is the whole's, listed
            off = (labels == cand["_region"]) & (np.abs(np.nan_to_num(gait[..., 2])) >= 0.015)
            x = np.sort(gait[off][:, 0])
            truth = (f"{x[0]:7.3f}  {x[min(2, len(x) - 1)]:11.3f}  {(o['distance_min_m'] - x[min(2, len(x) - 1)]) * 100:+8.1f}"
                     if len(x) else "      -            -         -")
            parts = f"  cut at a step into {o['merged_from']}" if o["id"] in step_cut else ""
            lines.append(f"{frame.index:5d} {o['id']:3d} {o['pixel_count']:7d}  {o.get('measurement', '-'):11s} "
                         f"{o['distance_min_m']:8.3f}  {truth}{parts}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=150)
    parser.add_argument("--hard", type=int, default=15, help="hard cases per kind")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--realdata", type=Path, default=REALDATA)
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    scenes = make_scenes(args.scenes)
    for method in ("exact", "band"):
        rows = measure(scenes, method, args.device)
        print(f"\n{method} method, {len(scenes)} boxes fully in view")
        for lo, hi in ((0.25, 0.8), (0.8, 1.0), (0.25, 1.0)):
            print("  " + summary(rows, lo, hi))
    if args.hard:
        perception = Perception(device=args.device)
        rows = [evaluate(perception, case) for case in make_hard_cases(args.hard)]
        print(f"\nhard cases, exact method, {args.hard} per kind (near err > 0: reported farther than it is)")
        for line in hard_summary(rows):
            print("  " + line)
    if (args.realdata / "recordings" / "polylidar_d435_basement").is_dir():
        print("\npolylidar basement: near edge vs the nearest points 1.5 cm off the ground in the mask [m]")
        for line in realdata_table(args.realdata, args.device):
            print("  " + line)


if __name__ == "__main__":
    main()
