"""Evaluation of the noise-vs-obstacle metric (issue 5).

    python bench/similarity_report.py [--cases 250] [--device cpu] [--realdata DIR] [--export DIR]

1. Generated cases (bench/similarity_cases.py): recall on obstacles, rejection of artefacts, with the
   default settings and with the paper's three cues alone.
2. Reduced colour path vs the full-resolution reference (colour at full size, kappa 2): decision
   agreement on the same cases and the similarity stage's median time, measured in this run.
3. Real recordings: each candidate with its distances, like the paper's Fig. 7.
``--export DIR`` writes the generated cases as a recording with a labels file for ``exocross calibrate``.
"""

import argparse
import dataclasses
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from similarity_cases import KINDS, OBSTACLE_KINDS, evaluate, make_cases  # noqa: E402

from exocross.pipeline import FrameSourceRecording, Perception, PerceptionConfig, RecordingWriter  # noqa: E402
from exocross.pipeline.similarity import SimilarityConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def run_cases(cases, config: PerceptionConfig, device: str):
    perception = Perception(config, device=device)
    rows, times = [], []
    for case in cases:
        rows.append(evaluate(perception, case))
        times.append(perception.process(case.frame()).timing_ms["similarity"])
    return rows, float(np.median(times))


def scores(rows) -> dict:
    by_kind = defaultdict(list)
    for r in rows:
        by_kind[r["kind"]].append(r)
    obstacles = [r for r in rows if r["kind"] in OBSTACLE_KINDS]
    artefacts = [r for r in rows if r["kind"] not in OBSTACLE_KINDS]
    return {"recall": np.mean([r["is_obstacle"] for r in obstacles]),
            "rejection": np.mean([not r["is_obstacle"] for r in artefacts]),
            "candidate_found": np.mean([r["candidate"] for r in rows]),
            "spurious_per_frame": np.mean([r["spurious_obstacles"] for r in rows]),
            "per_kind": {k: (sum(r["correct"] for r in v), len(v)) for k, v in by_kind.items()}}


def export(cases, out: Path) -> None:
    """The cases as one recording (a frame each) and a labels file at each object's centre."""
    first = cases[0].frame()
    with RecordingWriter(out / "recording", first.intrinsics, first.depth_scale,
                         extra_meta={"source": "bench/similarity_report.py --export"}) as writer:
        labels = []
        for n, case in enumerate(cases):
            f = case.frame()
            writer.write(dataclasses.replace(f, index=n, t=float(n)))
            u, v = case.centre_px()
            labels.append({"recording": "recording", "index": n, "u": round(float(u), 2), "v": round(float(v), 2),
                           "label": "obstacle" if case.is_obstacle else "artifact", "kind": case.kind})
    (out / "labels.jsonl").write_text("".join(json.dumps(x) + "\n" for x in labels))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=250)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--realdata", type=Path, default=ROOT.parent / "shared" / "realdata")
    parser.add_argument("--export", type=Path)
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    cases = make_cases(args.cases)
    if args.export:
        export(cases, args.export)
        print(f"exported {len(cases)} cases to {args.export}")
    variants = {
        "default (colour /2, kappa 4)": PerceptionConfig(),
        "paper cues only": PerceptionConfig(similarity=SimilarityConfig(elevation_cue=False)),
        "reference (colour full size, kappa 2)": PerceptionConfig(
            similarity=SimilarityConfig(color_scale=1, l0_kappa=2.0)),
        "colour /2, kappa 2": PerceptionConfig(similarity=SimilarityConfig(l0_kappa=2.0)),
    }
    results = {name: run_cases(cases, config, args.device) for name, config in variants.items()}
    print(f"{len(cases)} generated cases ({', '.join(KINDS)}), device {args.device}")
    print(f"{'variant':<40} {'recall':>7} {'reject':>7} {'found':>6} {'spurious/frame':>15} {'similarity ms':>14}")
    for name, (rows, ms) in results.items():
        s = scores(rows)
        print(f"{name:<40} {s['recall']:7.3f} {s['rejection']:7.3f} {s['candidate_found']:6.3f} "
              f"{s['spurious_per_frame']:15.3f} {ms:14.2f}")
    print("per kind (correct/total), default:", scores(results["default (colour /2, kappa 4)"][0])["per_kind"])
    reference = results["reference (colour full size, kappa 2)"][0]
    for name in ("default (colour /2, kappa 4)", "colour /2, kappa 2"):
        agree = np.mean([a["is_obstacle"] == b["is_obstacle"] for a, b in zip(results[name][0], reference)])
        ratio = results["reference (colour full size, kappa 2)"][1] / results[name][1]
        print(f"{name}: decisions equal to the reference on {agree:.3f} of cases, similarity stage {ratio:.1f}x faster")

    perception = Perception(device=args.device)
    for name in ("polylidar_d435_basement", "stairs_kinect2_exoskeleton", "felix_d4xx_floor_boxes"):
        path = args.realdata / "recordings" / name
        if not path.is_dir():
            continue
        print(f"\n{name}: candidates (distances colour / orientation / normal / elevation)")
        for frame in FrameSourceRecording(path):
            result = perception.process(frame).to_json()
            for o in result["obstacles"]:
                s = o["similarity"]
                print(f"  frame {frame.index} id {o['id']:2d} bbox {o['bbox_px']} px {o['pixel_count']:6d} "
                      f"nearest {o['nearest_m']:.2f} m  {s['color']:.2f} / {s['orientation']:.2f} / {s['normal']:.2f} "
                      f"/ {s['elevation']:.2f}  {'OBSTACLE' if o['is_obstacle'] else 'noise'}"
                      f"{'  in path' if o['in_path'] else ''}")
            if not result["obstacles"]:
                print(f"  frame {frame.index}: no candidates ({result['ground'].get('reason', 'none found')})")


if __name__ == "__main__":
    main()
