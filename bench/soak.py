"""Soak benchmark (issue 17): perception, tracking and result writing over many synthetic frames on one
device, printing resident memory and per-frame latency per window of frames.

    python bench/soak.py --frames 100000 --size 160x120 --out /tmp/soak.jsonl

The frames are a rendered demo walk (``--walk`` frames, rendered once) played over and over with time
running on, so the tracker keeps starting and losing tracks as the walk restarts. Every result is
written and flushed as it comes (``ResultWriter``), so a crash loses at most the frame in flight.
Flat means: resident memory after the last window within ``--rss-slack-mb`` of that after the second
(the first holds the start-up), and the last window's median latency within ``--latency-slack`` times
the second's.
"""

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE")


def resident_mb() -> float:
    """This process's resident memory now [MB] (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * _PAGE_BYTES / 1e6


def soak(frames: int, width: int, height: int, walk: int, window: int, out: str | Path, device: str = "cpu",
         progress=None) -> list[dict]:
    """Run ``frames`` frames and return one row per ``window`` frames: ``frames`` (count so far),
    ``median_ms``, ``p99_ms`` (per-frame latency of perception, tracking and writing) and ``rss_mb``
    (resident memory at the window's end)."""
    import warp as wp

    from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception, PerceptionConfig
    from exocross.pipeline.cli import make_tracker
    from exocross.pipeline.results import ResultWriter

    wp.config.log_level = wp.LOG_WARNING
    scene = DemoSceneConfig.walk(width=width, height=height, fx=width * 0.6, fy=width * 0.6, frame_count=walk)
    rendered = list(FrameSourceDemo(scene, device=device))
    period = rendered[1].t - rendered[0].t
    config = PerceptionConfig()
    perception = Perception(config, device=device)
    tracker = make_tracker("visual", config)
    rows, latencies = [], []
    with ResultWriter(out) as writer:
        for index in range(frames):
            # the poses of a restarted walk jump back: this is a pose-less stream, as a camera without a T265
            frame = dataclasses.replace(rendered[index % walk], index=index, t=index * period, pose=None)
            start = time.perf_counter()
            writer.write(tracker.update(perception.process(frame), frame))
            latencies.append((time.perf_counter() - start) * 1000.0)
            if len(latencies) == window or index == frames - 1:
                rows.append({"frames": index + 1, "median_ms": float(np.median(latencies)),
                             "p99_ms": float(np.percentile(latencies, 99)), "rss_mb": resident_mb()})
                latencies = []
                if progress:
                    progress(rows[-1])
    return rows


def verdict(rows: list[dict], rss_slack_mb: float, latency_slack: float) -> tuple[bool, str]:
    """Whether memory and latency stayed flat from the second window to the last, and a line saying so:
    the first holds the start-up (kernel loads, buffers of the frame size, the first graph captures)."""
    first, last = rows[min(1, len(rows) - 1)], rows[-1]
    growth = last["rss_mb"] - first["rss_mb"]
    ratio = last["median_ms"] / first["median_ms"]
    flat = growth <= rss_slack_mb and ratio <= latency_slack
    return flat, (f"resident memory {first['rss_mb']:.0f} -> {last['rss_mb']:.0f} MB ({growth:+.1f} MB, slack "
                  f"{rss_slack_mb:.0f}); median latency {first['median_ms']:.2f} -> {last['median_ms']:.2f} ms "
                  f"(x{ratio:.2f}, slack x{latency_slack:.2f}): {'flat' if flat else 'NOT flat'}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--size", default="160x120", help="WIDTHxHEIGHT of the synthetic frames")
    parser.add_argument("--walk", type=int, default=60, help="frames of the rendered walk that is played over")
    parser.add_argument("--window", type=int, default=10_000, help="frames per table row")
    parser.add_argument("--out", default="soak_results.jsonl", help="results JSON lines")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--rss-slack-mb", type=float, default=20.0)
    parser.add_argument("--latency-slack", type=float, default=1.2)
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    print(f"soak: {args.frames} frames of {width}x{height} on {args.device}, a row every {args.window}")
    print(f"{'frames':>9} {'median ms':>10} {'p99 ms':>8} {'RSS MB':>8}")

    def show(row):
        print(f"{row['frames']:>9} {row['median_ms']:>10.2f} {row['p99_ms']:>8.2f} {row['rss_mb']:>8.1f}", flush=True)

    rows = soak(args.frames, width, height, args.walk, args.window, args.out, args.device, progress=show)
    flat, line = verdict(rows, args.rss_slack_mb, args.latency_slack)
    print(line)
    return 0 if flat else 1


if __name__ == "__main__":
    sys.exit(main())
