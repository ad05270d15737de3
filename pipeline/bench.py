"""``exocross bench``: per-stage latency of the perception pipeline on the demo scene (SPEC section 4).

Each resolution renders ``frames`` demo frames once, warms the pipeline up on them, then times
every stage over ``repeats`` passes. The baseline is ``pipeline/baseline.py``, the same stages in
plain NumPy / OpenCV on the host, timed in the same run frame by frame in turn with the device, so
both see the same load: ``baseline_ratio`` is baseline time / device time for each stage and the
total, on every device, the CPU included (None for ``upload`` and ``readback``, which the baseline
does not have: its host work is inside its stages). On a CUDA device ``cpu_ratio`` adds the Warp CPU
device's time / the device's time.

With ``frame_stats`` every row also carries what one steady-state frame costs besides time (counted on
an untimed frame after the warm-up, which takes every frame twice): ``launches`` (Warp ``launch`` calls
from Python), ``graph_launches`` (captured graphs replayed, ``pipeline/replay.py`` and L0's) and
``graph_kernels`` (the kernels inside them),
``kernels`` (both together), ``host_peak_rss_mb`` (the process's peak resident memory while the
perception of that device and size was built and warmed up, from ``VmHWM`` reset through
``/proc/self/clear_refs``, else the process's lifetime peak from ``getrusage``) and on CUDA
``device_mem_mb`` (Warp's memory pool in use plus torch's allocations, the FFT's spectra).
"""

import json
import platform
import resource
import sys
import threading
import time
from pathlib import Path

import numpy as np
import warp as wp

from .baseline import PerceptionBaseline
from .demo import DemoSceneConfig, FrameSourceDemo
from .perception import Perception, PerceptionConfig

RESOLUTIONS = ((424, 240), (640, 480), (1024, 768))
"""Every bench resolution; 1024x768 is the issue's memory target (host <= 1 GB, device <= 512 MB)."""
SPEC_RESOLUTIONS = RESOLUTIONS[:2]
"""The resolutions ``exocross bench`` runs unless told otherwise."""
_BASELINE = "numpy"


class LaunchCounter:
    """Counts Warp launches inside ``with counter:``: Warp's ``launch`` called from Python, graph replays
    and the kernels captured in each graph (between ``wp.capture_begin`` and ``wp.capture_end``, which
    ``wp.ScopedCapture`` calls).

    Graphs are remembered across activations, so a graph captured during a warm-up is known when a
    later counted frame replays it; a replayed graph captured while the counter was off counts -1 kernels.
    """

    def __init__(self):
        self._graphs: dict[int, tuple[object, int]] = {}
        self._capturing: int | None = None
        self._lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        """Zero the per-frame counts."""
        self.launches = self.graph_launches = self.graph_kernels = 0

    def counts(self) -> dict[str, int]:
        """The counts since the last ``reset``."""
        return {"launches": self.launches, "graph_launches": self.graph_launches,
                "graph_kernels": self.graph_kernels, "kernels": self.launches + max(self.graph_kernels, 0)}

    def __enter__(self):
        self._saved = {name: getattr(wp, name) for name in ("launch", "capture_begin", "capture_end", "capture_launch")}
        saved = self._saved

        def launch(*args, **kwargs):
            with self._lock:  # the CPU's second thread launches too (``parallel_stages``)
                if self._capturing is not None:
                    self._capturing += 1
                else:
                    self.launches += 1
            return saved["launch"](*args, **kwargs)

        def capture_begin(*args, **kwargs):
            self._capturing = 0
            return saved["capture_begin"](*args, **kwargs)

        def capture_end(*args, **kwargs):
            graph = saved["capture_end"](*args, **kwargs)
            self._graphs[id(graph)] = (graph, self._capturing or 0)  # the graph is kept: its id stays unique
            self._capturing = None
            return graph

        def capture_launch(graph, *args, **kwargs):
            self.graph_launches += 1
            kernels = self._graphs.get(id(graph), (None, -1))[1]
            self.graph_kernels = -1 if kernels < 0 or self.graph_kernels < 0 else self.graph_kernels + kernels
            return saved["capture_launch"](graph, *args, **kwargs)

        for name, fn in (("launch", launch), ("capture_begin", capture_begin), ("capture_end", capture_end),
                         ("capture_launch", capture_launch)):
            setattr(wp, name, fn)
        return self

    def __exit__(self, *exc):
        for name, fn in self._saved.items():
            setattr(wp, name, fn)
        self._capturing = None


def _reset_peak_rss() -> bool:
    """Reset the process's peak resident memory (Linux ``clear_refs`` 5); False where it cannot."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _peak_rss_mb(reset_worked: bool) -> float:
    """Peak resident memory [MB] since the reset (else over the process's life)."""
    if reset_worked:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _device_mem_mb(device: wp.Device) -> float | None:
    """Device memory the process allocated on a CUDA device [MB]: Warp's memory pool plus torch's."""
    if not device.is_cuda:
        return None
    used = wp.get_mempool_used_mem_current(device) if wp.is_mempool_enabled(device) else 0
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_initialized():
        used += torch.cuda.memory_allocated(device.ordinal)
    return used / 2**20


def _prepare(runner, frames, counter: LaunchCounter, device: wp.Device | None) -> dict:
    """Warm ``runner`` up on the frames (each twice: every graph a frame replays on CUDA is then
    captured), then count one more untimed frame's launches and memory."""
    reset = _reset_peak_rss()
    with counter:
        for frame in frames * 2:
            runner.process(frame)
        counter.reset()
        runner.process(frames[3 % len(frames)])
    stats = {**counter.counts(), "host_peak_rss_mb": round(_peak_rss_mb(reset), 1)}
    if device is not None and device.is_cuda:
        wp.synchronize_device(device)
        stats["device_mem_mb"] = round(_device_mem_mb(device), 1)
    return stats


def _time_in_turn(runners: dict, frames, repeats: int, progress) -> dict[str, dict[str, np.ndarray]]:
    """Per-stage milliseconds of each runner over ``repeats`` passes, the runners taking turns frame by frame."""
    times: dict[str, dict[str, list[float]]] = {name: {} for name in runners}
    for _ in range(repeats):
        for frame in frames:
            for name, runner in runners.items():
                for stage, ms in runner.process(frame).timing_ms.items():
                    times[name].setdefault(stage, []).append(ms)
                progress.update(1)
    return {name: {stage: np.array(v) for stage, v in t.items()} for name, t in times.items()}


def run_bench(device: str, *, frames: int = 5, repeats: int = 4, config: PerceptionConfig | None = None,
              resolutions=SPEC_RESOLUTIONS, frame_stats: bool = False) -> dict:
    """Benchmark ``device`` against the NumPy baseline (and, on CUDA, the CPU device) at each resolution
    ((width, height) pairs [px]); the SPEC bench JSON, with launches and memory per row when ``frame_stats``."""
    from tqdm import tqdm

    config = config or PerceptionConfig()
    dev = wp.get_device(device)
    devices = [dev] if dev.is_cpu else [dev, wp.get_device("cpu")]
    results, baseline_ms, baseline_rss = [], {}, {}
    counter = LaunchCounter()
    total = len(resolutions) * (len(devices) + 1) * frames * repeats
    with tqdm(total=total, unit="frame", desc="exocross bench") as progress:
        for width, height in resolutions:
            f = 385.0 * width / 640.0
            scene = DemoSceneConfig(width=width, height=height, fx=f, fy=f, frame_count=frames)
            rendered = list(FrameSourceDemo(scene, device="cpu"))
            runners = {str(d): Perception(config, device=d) for d in devices}
            stats = {name: _prepare(p, rendered, counter, p.device) for name, p in runners.items()}
            runners[_BASELINE] = PerceptionBaseline(config)
            baseline_stats = _prepare(runners[_BASELINE], rendered, counter, None)
            baseline_rss[f"{width}x{height}"] = baseline_stats["host_peak_rss_mb"]
            measured = _time_in_turn(runners, rendered, repeats, progress)
            resolution = f"{width}x{height}"
            baseline_ms[resolution] = {s: round(float(np.median(t)), 4) for s, t in measured[_BASELINE].items()}
            for stage, t in measured[str(dev)].items():
                median = float(np.median(t))

                def ratio(name):
                    other = measured[name].get(stage)
                    return round(float(np.median(other)) / median, 3) if other is not None and median else None

                row = {"device": str(dev), "resolution": resolution, "stage": stage, "median_ms": round(median, 4),
                       "p99_ms": round(float(np.percentile(t, 99)), 4), "baseline_ratio": ratio(_BASELINE)}
                if dev.is_cuda:
                    row["cpu_ratio"] = ratio("cpu")
                if frame_stats:
                    row.update(stats[str(dev)])
                results.append(row)
    meta = {"device_name": dev.name, "warp": wp.config.version, "python": platform.python_version(),
            "machine": platform.machine(), "frames": frames, "repeats": repeats, "baseline": _BASELINE,
            "baseline_median_ms": baseline_ms,
            "baseline_peak_rss_mb": baseline_rss, "date": time.strftime("%Y-%m-%d")}
    return {"meta": meta, "results": results}


def format_bench(report: dict) -> str:
    """A table of the results: ``numpy/dev`` is the baseline ratio (with ``cpu/dev`` on CUDA), then the
    per-frame launches and memory when the report has them."""
    rows = report["results"]
    cuda = any("cpu_ratio" in r for r in rows)
    stats = any("launches" in r for r in rows)
    header = f"{'resolution':>10} {'stage':<11} {'median ms':>10} {'p99 ms':>9} {'numpy/dev':>10}"
    header += f" {'cpu/dev':>8}" * cuda + f" {'launches':>8} {'graphs':>6} {'kernels':>7} {'host MB':>8}" * stats
    header += f" {'dev MB':>7}" * (stats and cuda)
    lines = [header]

    def cell(value, width, fmt=""):
        return f"{'-' if value is None else format(value, fmt):>{width}}"

    for r in rows:
        line = (f"{r['resolution']:>10} {r['stage']:<11} {r['median_ms']:10.3f} {r['p99_ms']:9.3f} "
                f"{cell(r['baseline_ratio'], 10)}")
        if cuda:
            line += " " + cell(r.get("cpu_ratio"), 8)
        if stats:
            line += (f" {cell(r.get('launches'), 8)} {cell(r.get('graph_launches'), 6)} {cell(r.get('kernels'), 7)}"
                     f" {cell(r.get('host_peak_rss_mb'), 8)}")
            if cuda:
                line += " " + cell(r.get("device_mem_mb"), 7)
        lines.append(line)
    return "\n".join(lines)


def write_bench(report: dict, path: str | Path) -> None:
    """Write the JSON report."""
    Path(path).write_text(json.dumps(report, indent=1))
