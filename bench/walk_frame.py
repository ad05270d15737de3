"""Per-frame latency while walking: the demo walk, whose colour windows change size as the boxes come
nearer, so caches of per-size work (FFT plans, L0 graphs) are tried as a walk tries them.

    python bench/walk_frame.py [--device cuda:0] [--resolution 640x480] [--frames 100] [--graph-after 0,1,2,3]

``exocross bench`` repeats five frames of the standing demo, where every window size comes back; this
walks once. A fresh ``Perception`` per setting is warmed up on a walk of another seed (the kernels load,
the sizes that walk meets are seen), then times one walk: median, p90, p99 and max per stage [ms].
``--graph-after`` lists values of ``pipeline.similarity.L0_GRAPH_AFTER`` to compare (CUDA only; the
settings take turns in the same run).
"""

import argparse

import numpy as np
import warp as wp

import exocross.pipeline.similarity as similarity
from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception


def _walk(width: int, height: int, frames: int, seed: int) -> list:
    f = 385.0 * width / 640.0
    scene = DemoSceneConfig.walk(width=width, height=height, fx=f, fy=f, frame_count=frames, seed=seed)
    return list(FrameSourceDemo(scene, device="cpu"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--resolution", default="424x240", help="WIDTHxHEIGHT [px]")
    parser.add_argument("--frames", type=int, default=100)
    # getattr: an older tree benchmarked beside the current one (bench/gpu_session.sh) has no such setting
    parser.add_argument("--graph-after", default=str(getattr(similarity, "L0_GRAPH_AFTER", 0)),
                        help="comma-separated L0_GRAPH_AFTER values to compare")
    args = parser.parse_args()
    width, height = (int(v) for v in args.resolution.split("x"))
    wp.config.quiet = True
    wp.init()
    warm, timed = _walk(width, height, args.frames, seed=5), _walk(width, height, args.frames, seed=3)
    settings = [int(v) for v in args.graph_after.split(",")]
    print(f"{args.device} {args.resolution}, demo walk of {args.frames} frames (seed 3, warmed up on seed 5)")
    print(f"{'L0 graph after':>14} {'stage':<11} {'median':>7} {'p90':>7} {'p99':>7} {'max':>7}  [ms]")
    for after in settings:
        similarity.L0_GRAPH_AFTER = after
        perception = Perception(device=args.device)
        for frame in warm:
            perception.process(frame)
        stages: dict[str, list[float]] = {}
        for frame in timed:
            for stage, ms in perception.process(frame).timing_ms.items():
                stages.setdefault(stage, []).append(ms)
        for stage, ms in stages.items():
            median, p90, p99 = np.percentile(ms, [50, 90, 99])
            print(f"{after:>14} {stage:<11} {median:7.3f} {p90:7.3f} {p99:7.3f} {max(ms):7.3f}")


if __name__ == "__main__":
    main()
