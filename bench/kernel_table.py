"""Print per-kernel latency at 424x240, 640x480 and 1024x768 with the host baseline's ratio.

    python bench/kernel_table.py [--device cpu|cuda:0] [--repeats 30] [--json FILE]

Each case is warmed up (compiles and caches the module), then timed ``repeats`` times with
``wp.ScopedTimer(synchronize=True)``; the table gives median and p99 [ms] and baseline/kernel
(how many times faster than the NumPy/OpenCV baseline, measured in the same run).
"""

import argparse
import json
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cases import RESOLUTIONS, make_cases  # noqa: E402


def _time(fn, repeats: int, device) -> np.ndarray:
    fn()
    wp.synchronize_device(device)
    samples = []
    for _ in range(repeats):
        with wp.ScopedTimer("case", print=False, synchronize=True) as timer:
            fn()
        samples.append(timer.elapsed)
    return np.array(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    device = wp.get_device(args.device)
    rows = []
    with wp.ScopedDevice(device):
        for width, height in RESOLUTIONS:
            for case in make_cases(width, height, str(device)):
                t = _time(case.run, args.repeats, device)
                row = {"device": str(device), "resolution": f"{width}x{height}", "stage": case.name,
                       "median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99))}
                if case.baseline is not None:
                    b = _time(case.baseline, max(args.repeats // 3, 3), "cpu")
                    row["baseline_ms"] = float(np.median(b))
                    row["baseline_ratio"] = row["baseline_ms"] / row["median_ms"]
                rows.append(row)
    print(f"{'resolution':>10} {'kernel':<20} {'median ms':>10} {'p99 ms':>9} {'baseline ms':>12} {'x faster':>9}")
    for r in rows:
        base = f"{r['baseline_ms']:12.3f} {r['baseline_ratio']:9.1f}" if "baseline_ms" in r else f"{'-':>12} {'-':>9}"
        print(f"{r['resolution']:>10} {r['stage']:<20} {r['median_ms']:10.3f} {r['p99_ms']:9.3f} {base}")
    if args.json:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        meta = {"device": str(device), "device_name": device.name, "warp": wp.config.version,
                "python": platform.python_version(), "machine": platform.machine(), "commit": commit}
        args.json.write_text(json.dumps({"meta": meta, "results": rows}, indent=1))


if __name__ == "__main__":
    main()
