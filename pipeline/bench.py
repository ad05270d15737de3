"""``exocross bench``: per-stage latency of the perception pipeline on the demo scene (SPEC section 4).

Each resolution renders ``frames`` demo frames once, warms the pipeline up on them, then times
every stage over ``repeats`` passes. ``baseline_ratio`` compares with the same stage on the CPU
device measured in the same run (CPU time / device time; 1.0 when the device is the CPU).
"""

import json
import platform
from pathlib import Path

import numpy as np
import warp as wp

from .demo import DemoSceneConfig, FrameSourceDemo
from .perception import Perception, PerceptionConfig

RESOLUTIONS = ((424, 240), (640, 480))


def _stage_times(device, frames, config: PerceptionConfig, repeats: int, progress) -> dict[str, np.ndarray]:
    perception = Perception(config, device=device)
    for frame in frames[:3]:
        perception.process(frame)
    times: dict[str, list[float]] = {}
    for _ in range(repeats):
        for frame in frames:
            for stage, ms in perception.process(frame).timing_ms.items():
                times.setdefault(stage, []).append(ms)
            progress.update(1)
    return {stage: np.array(v) for stage, v in times.items()}


def run_bench(device: str, *, frames: int = 5, repeats: int = 4, config: PerceptionConfig | None = None) -> dict:
    """Benchmark ``device`` (and the CPU as baseline) at each resolution; the SPEC bench JSON."""
    from tqdm import tqdm

    config = config or PerceptionConfig()
    dev = wp.get_device(device)
    devices = [dev] if dev.is_cpu else [dev, wp.get_device("cpu")]
    results = []
    total = len(RESOLUTIONS) * len(devices) * frames * repeats
    with tqdm(total=total, unit="frame", desc="exocross bench") as progress:
        for width, height in RESOLUTIONS:
            f = 385.0 * width / 640.0
            scene = DemoSceneConfig(width=width, height=height, fx=f, fy=f, frame_count=frames)
            rendered = list(FrameSourceDemo(scene, device="cpu"))
            measured = {str(d): _stage_times(d, rendered, config, repeats, progress) for d in devices}
            cpu = measured["cpu"]
            for stage, t in measured[str(dev)].items():
                median = float(np.median(t))
                results.append({"device": str(dev), "resolution": f"{width}x{height}", "stage": stage,
                                "median_ms": round(median, 4), "p99_ms": round(float(np.percentile(t, 99)), 4),
                                "baseline_ratio": round(float(np.median(cpu[stage])) / median, 3) if median else None})
    meta = {"device_name": dev.name, "warp": wp.config.version, "python": platform.python_version(),
            "machine": platform.machine(), "frames": frames, "repeats": repeats, "baseline": "cpu"}
    return {"meta": meta, "results": results}


def format_bench(report: dict) -> str:
    """A table of the results."""
    lines = [f"{'resolution':>10} {'stage':<11} {'median ms':>10} {'p99 ms':>9} {'cpu/device':>11}"]
    for r in report["results"]:
        lines.append(f"{r['resolution']:>10} {r['stage']:<11} {r['median_ms']:10.3f} {r['p99_ms']:9.3f} "
                     f"{r['baseline_ratio'] if r['baseline_ratio'] is not None else '-':>11}")
    return "\n".join(lines)


def write_bench(report: dict, path: str | Path) -> None:
    """Write the JSON report."""
    Path(path).write_text(json.dumps(report, indent=1))
