"""Per-trial records and the run's summary (SPEC section 4's summary.json keys and more)."""

import math

import numpy as np

from exocross.control.controller import BEYOND_HIDDEN_FLOOR, ON_FLOOR_NOT_SEEN
from .courses import SCENARIOS, Trial
from .loop import TrialResult

CLEARANCE_GOAL_M = 0.02
"""The issue's goal: every crossing keeps both feet at least this far from the obstacle [m]."""


def trial_record(trial: Trial, result: TrialResult) -> dict:
    """One trial as JSON-ready data: its draws, course, outcome per obstacle, decisions and timing."""
    return {
        "index": trial.index, "seed": trial.seed, "scenario": trial.scenario, "draws": trial.draws,
        "success": bool(result.success), "end_reason": result.end_reason,
        "obstacles": [{"x_m": box.x, "y_m": box.y, "depth_m": box.length, "width_m": box.width,
                       "height_m": box.height, "crossable": bool(o.crossable), "crossed": bool(o.crossed),
                       "contact": bool(o.contact), "success": bool(o.success),
                       "min_clearance_m": float(o.min_clearance_m),
                       "detection_distance_m": (None if o.detection_distance_m is None
                                                else float(o.detection_distance_m)),
                       "toe_close_frames": o.toe_close_frames, "toe_close_same_track": o.toe_close_same_track,
                       "toe_close_near_error_m": o.toe_close_near_error_m}
                      for box, o in zip(trial.course.boxes, result.obstacles)],
        "steps": result.steps, "turned": bool(result.turned), "stopped": bool(result.stopped),
        "final_phase": result.final_phase, "artifact_crossings": result.artifact_crossings,
        "frames": result.frames, "frames_dropped": result.frames_dropped, "sim_time_s": result.sim_time_s,
        "frame_ms": finite_or_none(result.frame_ms), "render_ms": finite_or_none(result.render_ms),
        "wall_s": result.wall_s,
        "crossing_errors_m": [list(e) for e in result.crossing_errors_m],
        "phases": list(result.phases), "transitions": list(result.transitions),
        "crossing_reasons": list(result.crossing_reasons),
    }


def _rate(hits: int, count: int) -> float | None:
    return hits / count if count else None


def summarize(records: list[dict], frame_times_ms: list[float] | None = None) -> dict:
    """The run's summary over trial records (``trial_record``).

    ``success_rate``: crossable obstacles crossed without contact, over all crossable obstacles;
    ``turn_correct_rate``: obstacles not to be crossed that were neither crossed nor touched, over all
    of them; ``min_clearance_m``: the smallest clearance of any crossing (None without one);
    ``artifact_crossings``: crossing steps started where no obstacle was.
    """
    obstacles = [o for r in records for o in r["obstacles"]]
    crossable = [o for o in obstacles if o["crossable"]]
    blocked = [o for o in obstacles if not o["crossable"]]
    crossed = [o for o in crossable if o["crossed"]]
    clearances = [o["min_clearance_m"] for o in crossed]
    detections = [o["detection_distance_m"] for o in obstacles if o["detection_distance_m"] is not None]
    frame_ms = np.asarray(frame_times_ms if frame_times_ms else [r["frame_ms"] for r in records
                                                                 if r["frame_ms"] is not None], dtype=float)
    frame_ms = frame_ms[np.isfinite(frame_ms)]
    by_scenario = {}
    for scenario in SCENARIOS:
        subset = [r for r in records if r["scenario"] == scenario]
        if subset:
            by_scenario[scenario] = {"trials": len(subset),
                                     "success_rate": sum(r["success"] for r in subset) / len(subset)}
    return {
        "trials": len(records),
        "success_rate": _rate(sum(o["crossed"] and not o["contact"] for o in crossable), len(crossable)),
        "min_clearance_m": min(clearances) if clearances else None,
        "artifact_crossings": sum(r["artifact_crossings"] for r in records),
        "turn_correct_rate": _rate(sum(o["success"] for o in blocked), len(blocked)),
        "trial_success_rate": _rate(sum(r["success"] for r in records), len(records)),
        "crossable_obstacles": len(crossable),
        "not_crossable_obstacles": len(blocked),
        "contacts": sum(o["contact"] for o in obstacles),
        "crossings_below_clearance_goal": sum(c < CLEARANCE_GOAL_M for c in clearances),
        "detection_distance_m": {"median": float(np.median(detections)), "min": float(min(detections))}
        if detections else None,
        "toe_close": _toe_close_stats(obstacles),
        "crossing_error_m": _error_stats([e for r in records for e in r.get("crossing_errors_m", [])]),
        "steps_mean": float(np.mean([r["steps"] for r in records])) if records else None,
        "frame_ms": {"median": float(np.median(frame_ms)), "p99": float(np.percentile(frame_ms, 99))}
        if frame_ms.size else None,
        "trial_wall_s_mean": float(np.mean([r["wall_s"] for r in records])) if records else None,
        "sim_time_s_mean": float(np.mean([r["sim_time_s"] for r in records])) if records else None,
        "by_scenario": by_scenario,
        "end_reasons": _count(_reason_kind(r["end_reason"]) for r in records if not r["success"]),
        "crossing_landings": _landing_counts([c for r in records for c in r.get("crossing_reasons", [])]),
    }


def _landing_counts(reasons: list[str]) -> dict:
    """Crossing steps by where their heels landed: beyond the floor the obstacle hid from the camera, on
    that floor (the steps could not reach beyond it), or with nothing hidden beyond the margin."""
    beyond = sum(BEYOND_HIDDEN_FLOOR in r for r in reasons)
    unseen = sum(ON_FLOOR_NOT_SEEN in r for r in reasons)
    return {"steps": len(reasons), "beyond_hidden_floor": beyond, "on_unseen_floor": unseen}


def _toe_close_stats(obstacles: list[dict]) -> dict | None:
    """Frames with a toe within 3 cm before a reported obstacle: the share that still reported its first
    track, and the median and largest of each obstacle's largest |near edge error| of that track."""
    close = [o for o in obstacles if o.get("toe_close_frames")]
    if not close:
        return None
    frames = sum(o["toe_close_frames"] for o in close)
    errors = [o["toe_close_near_error_m"] for o in close if o["toe_close_near_error_m"] is not None]
    return {"obstacles": len(close), "frames": frames,
            "same_track_rate": sum(o["toe_close_same_track"] for o in close) / frames,
            "near_error_m": {"median": float(np.median(errors)), "max": float(max(errors))} if errors else None}


def _error_stats(errors: list) -> dict | None:
    """Median and largest absolute error of near edge, depth and height at the crossing decisions."""
    if not errors:
        return None
    values = np.abs(np.asarray(errors, dtype=float))
    return {name: {"median": float(np.median(values[:, k])), "max": float(values[:, k].max()),
                   "mean_signed": float(np.mean(np.asarray(errors)[:, k]))}
            for k, name in enumerate(("near", "depth", "height"))}


def _reason_kind(reason: str) -> str:
    """The end reason without its numbers, so that failures group."""
    return reason.split(":")[0]


def _count(items) -> dict:
    counts: dict = {}
    for item in items:
        counts[item] = counts.get(item, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def format_table(summary: dict) -> str:
    """The summary as a small terminal table."""
    def show(value, unit=""):
        if value is None:
            return "-"
        if isinstance(value, float):
            return f"{100 * value:.1f} %" if unit == "%" else f"{value:.3f}{unit}"
        return str(value)

    rows = [("trials", show(summary["trials"])),
            ("success (crossable crossed, no contact)", show(summary["success_rate"], "%")),
            ("correct turn / stop (not crossable)", show(summary["turn_correct_rate"], "%")),
            ("artefact-triggered crossings", show(summary["artifact_crossings"])),
            ("min foot clearance", show(summary["min_clearance_m"], " m")),
            (f"crossings under {100 * CLEARANCE_GOAL_M:.0f} cm clearance",
             show(summary["crossings_below_clearance_goal"])),
            ("foot-obstacle contacts", show(summary["contacts"])),
            ("crossing steps: beyond hidden floor / on unseen floor", _show_landings(summary.get("crossing_landings"))),
            ("detection distance (median)", show((summary["detection_distance_m"] or {}).get("median"), " m")),
            ("toe within 3 cm: same track / near edge |err| max", _show_toe_close(summary.get("toe_close"))),
            ("frame time median / p99", "-" if summary["frame_ms"] is None else
             f"{summary['frame_ms']['median']:.1f} / {summary['frame_ms']['p99']:.1f} ms"),
            ("wall time per trial (mean)", show(summary["trial_wall_s_mean"], " s"))]
    rows += [(f"  {name}", f"{show(s['success_rate'], '%')} of {s['trials']}")
             for name, s in summary["by_scenario"].items()]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _show_landings(landings: dict | None) -> str:
    if not landings:
        return "-"
    return f"{landings['beyond_hidden_floor']} / {landings['on_unseen_floor']} of {landings['steps']}"


def _show_toe_close(stats: dict | None) -> str:
    if stats is None:
        return "-"
    error = "-" if stats["near_error_m"] is None else f"{100 * stats['near_error_m']['max']:.1f} cm"
    return f"{100 * stats['same_track_rate']:.1f} % of {stats['frames']} frames / {error}"


def finite_or_none(value: float) -> float | None:
    """JSON has no NaN: None for a value that is not finite."""
    return value if math.isfinite(value) else None
