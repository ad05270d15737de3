"""What ``exocross simulate`` writes: summary.json, trials.jsonl, the plots, and failed trials as recordings."""

import json
from pathlib import Path

import numpy as np

from exocross.pipeline.recording import RecordingWriter

from .courses import Trial
from .loop import TrialResult

FOOT_PATH_TRIALS = 40
"""At most this many crossings are drawn in the foot-path plot."""


def save_failure(directory: Path, trial: Trial, result: TrialResult, record: dict) -> Path:
    """Write a failed trial as a SPEC recording (its frames, with the true camera poses) plus its course
    in ``meta.json`` (key ``simulation``), so that ``exocross run DIR`` replays it.

    Returns:
        The recording's directory.
    """
    path = Path(directory) / f"trial_{trial.index:05d}"
    if not result.kept_frames:
        raise ValueError(f"trial {trial.index}: no frames kept (TrialConfig.keep_frames)")
    first = result.kept_frames[0]
    meta = {"source": "exocross simulate", "sensor": "simulated D4xx (Warp ray caster)", "simulation": record}
    with RecordingWriter(path, first.intrinsics, first.depth_scale, extra_meta=meta) as writer:
        for frame in result.kept_frames:
            writer.write(frame)
    return path


def write_report(directory: Path, summary: dict, records: list[dict], foot_paths: dict[int, np.ndarray],
                 frame_times_ms: list[float]) -> list[Path]:
    """Write summary.json, trials.jsonl and the plots into ``directory``.

    Args:
        directory: Created if absent.
        summary: ``metrics.summarize``.
        records: ``metrics.trial_record`` per trial.
        foot_paths: Trial index -> ``TrialResult.foot_paths_m`` for the trials to draw.
        frame_times_ms: Every processed frame's wall time [ms].

    Returns:
        The files written.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = [directory / "summary.json", directory / "trials.jsonl"]
    written[0].write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    with written[1].open("w", encoding="utf-8") as out:
        for record in records:
            out.write(json.dumps(record) + "\n")
    written += _plots(directory, records, foot_paths, frame_times_ms)
    return written


def _plots(directory: Path, records: list[dict], foot_paths: dict[int, np.ndarray],
           frame_times_ms: list[float]) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    written = []
    by_index = {r["index"]: r for r in records}

    # foot paths over the first obstacle, side view, x from its near edge
    figure, axes = plt.subplots(figsize=(8, 4))
    drawn = 0
    for index, path in foot_paths.items():
        record = by_index[index]
        box = record["obstacles"][0]
        if not box["crossed"] or drawn >= FOOT_PATH_TRIALS or path is None or not len(path):
            continue
        near = box["x_m"] - 0.5 * box["depth_m"]
        axes.add_patch(plt.Rectangle((0.0, 0.0), box["depth_m"], box["height_m"], fill=False, lw=0.6,
                                     color="0.5"))
        for side, color in ((0, "tab:blue"), (1, "tab:orange")):
            for point, style in ((0, "-"), (1, ":")):  # heel, toe
                axes.plot(path[:, side, point, 0] - near, path[:, side, point, 1], style, color=color, lw=0.6,
                          alpha=0.5)
        drawn += 1
    axes.set(xlim=(-0.8, 1.0), ylim=(0.0, 0.45), xlabel="along the path from the near edge [m]",
             ylabel="height [m]", title=f"Heel (solid) and toe (dotted) of both feet, {drawn} crossings "
                                        f"(blue left, orange right; boxes in grey)")
    axes.set_aspect("equal")
    written.append(_save(figure, directory / "foot_paths.png"))

    crossed = [o for r in records for o in r["obstacles"] if o["crossable"] and o["crossed"]]
    figure, axes = plt.subplots(figsize=(6, 4))
    if crossed:
        axes.hist([100 * o["min_clearance_m"] for o in crossed], bins=30, color="tab:green")
    axes.axvline(2.0, color="tab:red", lw=1, label="goal 2 cm")
    axes.set(xlabel="minimum foot clearance of a crossing [cm]", ylabel="crossings", title="Clearance")
    axes.legend()
    written.append(_save(figure, directory / "clearance_histogram.png"))

    figure, axes = plt.subplots(figsize=(6, 5))
    for ok, marker, color, label in ((True, "o", "tab:green", "success"), (False, "x", "tab:red", "failure")):
        points = [(100 * o["depth_m"], 100 * o["height_m"]) for r in records for o in r["obstacles"]
                  if o["success"] == ok]
        if points:
            axes.scatter(*zip(*points), marker=marker, color=color, label=label, s=16)
    axes.set(xlabel="obstacle depth [cm]", ylabel="obstacle height [cm]", title="Outcome by obstacle size")
    axes.legend()
    written.append(_save(figure, directory / "success_by_size.png"))

    figure, axes = plt.subplots(figsize=(6, 4))
    if frame_times_ms:
        axes.hist(frame_times_ms, bins=50, color="tab:purple")
    axes.set(xlabel="render + perception + tracking per frame [ms]", ylabel="frames", title="Per-frame latency")
    written.append(_save(figure, directory / "frame_latency.png"))
    return written


def _save(figure, path: Path) -> Path:
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(figure)
    return path
