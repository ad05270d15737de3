"""Where a perception frame's time goes on one device, and whether two fresh runs give the same bytes.

    python bench/profile_frame.py [--device cuda:0] [--resolution 424x240] [--frames 20] [--top 25] [--run-span N]

Renders the demo scene (as ``exocross bench`` does), warms a ``Perception`` up on it, then prints the
median of each stage's ``timing_ms`` and a cProfile of ``frames`` more frames: the functions with the
most time of their own, and the time spent inside each. On CUDA, kernels run asynchronously, so the
host time in ``wp.synchronize_device`` is the GPU work the host waits for; the rest is Python. On
CUDA it then times every Warp kernel and copy of the same frames on the device (``wp.timing_begin``,
graphs off so each kernel is seen), per frame: what the GPU itself spends, torch's FFT aside.
Last, the frames go through a second, fresh ``Perception`` and the JSON of both runs is compared:
same device, same bytes is what SPEC promises (issue 17). ``--run-span`` sets the pixels a CUDA thread
takes in the kernels that add runs of pixels into a few shared slots (``RUN_SPAN_CUDA_PX``, 32): fewer
give more threads to hide the loads' latency, more give fewer atomics on the same slots.
"""

import argparse
import cProfile
import io
import json
import pstats

import numpy as np
import warp as wp

from exocross.kernels import _launch
from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception, PerceptionConfig


def _differences(a: dict, b: dict, path: str = "") -> list[str]:
    """Paths of the JSON leaves where ``a`` and ``b`` differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _differences(a.get(k), b.get(k), f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {a} != {b}"]


def _print_device_activities(frames, device: str, top: int) -> None:
    """Device time of each Warp kernel and copy per frame [ms], the graphs off so each launch is timed."""
    perception = Perception(PerceptionConfig(graphs=False), device=device)
    for frame in frames[:3]:
        perception.process(frame)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    for frame in frames:
        perception.process(frame)
    activities = wp.timing_end()
    per_frame: dict[str, list[float]] = {}
    for activity in activities:
        per_frame.setdefault(activity.name, []).append(activity.elapsed / len(frames))
    ranked = sorted(((sum(v), len(v) / len(frames), name) for name, v in per_frame.items()), reverse=True)
    print(f"--- device time per frame: {sum(t for t, _, _ in ranked):.3f} ms in "
          f"{sum(n for _, n, _ in ranked):.0f} activities (graphs off) ---")
    for total, count, name in ranked[:top]:
        print(f"{total:8.4f} ms {count:5.1f}x  {name}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--resolution", default="424x240", help="WIDTHxHEIGHT [px]")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--run-span", type=int, help="pixels per CUDA thread of the run-span kernels [px]")
    args = parser.parse_args()
    if args.run_span is not None:
        _launch.RUN_SPAN_CUDA_PX = args.run_span  # read at each launch: every kernel of the frame takes it
    width, height = (int(v) for v in args.resolution.split("x"))
    wp.config.quiet = True
    wp.init()
    f = 385.0 * width / 640.0
    scene = DemoSceneConfig(width=width, height=height, fx=f, fy=f, frame_count=args.frames)
    frames = list(FrameSourceDemo(scene, device="cpu"))
    perception = Perception(device=args.device)
    for frame in frames[:3] * 2:
        perception.process(frame)
    profile = cProfile.Profile()
    profile.enable()
    results = [perception.process(frame) for frame in frames]
    profile.disable()
    stages = {s: float(np.median([r.timing_ms[s] for r in results])) for s in results[0].timing_ms}
    print(f"{perception.device} {args.resolution}, {len(frames)} frames, median ms under the profiler: "
          + ", ".join(f"{s} {ms:.3f}" for s, ms in stages.items()))
    for sort in ("tottime", "cumulative"):
        text = io.StringIO()
        pstats.Stats(profile, stream=text).sort_stats(sort).print_stats(args.top)
        body = text.getvalue()
        print(f"--- by {sort} ---")
        print(body[body.find("ncalls"):].rstrip())
    if perception.device.is_cuda:
        _print_device_activities(frames, args.device, args.top)
    again = Perception(device=args.device)
    first = [json.loads(json.dumps(r.to_json())) for r in results]
    for frame in frames[:3] * 2:
        again.process(frame)
    second = [json.loads(json.dumps(again.process(frame).to_json())) for frame in frames]
    for r in first + second:
        r.pop("timing_ms", None)
    differing = [(i, _differences(a, b)) for i, (a, b) in enumerate(zip(first, second))]
    differing = [(i, d) for i, d in differing if d]
    print(f"same bytes in a fresh run: {len(frames) - len(differing)}/{len(frames)} frames")
    for i, d in differing[:5]:
        print(f"  frame {i}: {len(d)} values differ, e.g. " + "; ".join(d[:4]))


if __name__ == "__main__":
    main()
