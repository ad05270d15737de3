"""Per-frame latency while walking: the demo walk, whose colour windows change size as the boxes come
nearer, so whatever work depends on a window's size (spectral filters on the CPU; graphs per size, as
older code captured them on CUDA) is tried as a walk tries it.

    python bench/walk_frame.py [--device cuda:0] [--resolution 640x480] [--frames 100]

``exocross bench`` repeats five frames of the standing demo, where every window size comes back; this
walks once. A fresh ``Perception`` is warmed up on a walk of another seed (the kernels load, the sizes
that walk meets are seen), then times one walk: median, p90, p99 and max per stage [ms]. Older code is
compared by running this script with it first on ``PYTHONPATH`` (``bench/gpu_session.sh``, part ``walk``).
"""

import argparse

import numpy as np
import warp as wp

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
    args = parser.parse_args()
    width, height = (int(v) for v in args.resolution.split("x"))
    wp.config.quiet = True
    wp.init()
    warm, timed = _walk(width, height, args.frames, seed=5), _walk(width, height, args.frames, seed=3)
    print(f"{args.device} {args.resolution}, demo walk of {args.frames} frames (seed 3, warmed up on seed 5)")
    print(f"{'stage':<11} {'median':>7} {'p90':>7} {'p99':>7} {'max':>7}  [ms]")
    perception = Perception(device=args.device)
    for frame in warm:
        perception.process(frame)
    stages: dict[str, list[float]] = {}
    for frame in timed:
        for stage, ms in perception.process(frame).timing_ms.items():
            stages.setdefault(stage, []).append(ms)
    for stage, ms in stages.items():
        median, p90, p99 = np.percentile(ms, [50, 90, 99])
        print(f"{stage:<11} {median:7.3f} {p90:7.3f} {p99:7.3f} {max(ms):7.3f}")


if __name__ == "__main__":
    main()
