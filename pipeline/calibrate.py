"""``exocross calibrate``: distance distributions of labelled candidates and the thresholds that
separate them, since the paper's thresholds fit its own obstacles and lighting.

Labels are JSON lines, one labelled image point each:
``{"recording": "DIR", "index": 3, "u": 212.0, "v": 150.5, "label": "obstacle" | "artifact"}``;
``recording`` is relative to the labels file unless absolute. The candidate whose region covers the
point (or, failing that, whose bounding box holds it) carries the label.
"""

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .errors import SourceError
from .perception import Perception
from .recording import FrameSourceRecording

CUES = ("color", "orientation", "normal", "elevation")
LABELS = ("obstacle", "artifact")


def read_labels(path: str | Path) -> list[dict]:
    """Parse a labels file, raising ``SourceError`` naming the file and line."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise SourceError(f"{path}: no such file") from None
    labels = []
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
            item = {"recording": Path(entry["recording"]), "index": int(entry["index"]),
                    "u": float(entry["u"]), "v": float(entry["v"]), "label": entry["label"]}
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise SourceError(f"{path}:{n}: expected recording, index, u, v, label ({exc})") from None
        if item["label"] not in LABELS:
            raise SourceError(f"{path}:{n}: label must be one of {LABELS}, got {item['label']!r}")
        if not item["recording"].is_absolute():
            item["recording"] = path.parent / item["recording"]
        labels.append(item)
    return labels


def candidate_at(perception: Perception, u: float, v: float) -> dict | None:
    """The candidate of the last processed frame at pixel (u, v), if any."""
    candidates = perception.last_ground.candidates if perception.last_ground else []
    labels = perception.ground_stage.candidates.labels.numpy()
    i, j = int(round(v)), int(round(u))
    if 0 <= i < labels.shape[0] and 0 <= j < labels.shape[1]:
        for c in candidates:
            if c["_region"] == labels[i, j]:
                return c
    inside = [c for c in candidates if c["bbox_px"][0] <= u <= c["bbox_px"][2] and c["bbox_px"][1] <= v <= c["bbox_px"][3]]
    return min(inside, key=lambda c: c["pixel_count"]) if inside else None


def measure(perception: Perception, labels: list[dict]) -> list[dict]:
    """Distances of the candidate under each label (``None`` where no candidate is there); each
    recording is read once."""
    out = []
    by_recording: dict[Path, dict[int, list[dict]]] = {}
    for item in labels:
        by_recording.setdefault(item["recording"], {}).setdefault(item["index"], []).append(item)
    for recording, by_index in by_recording.items():
        for frame in FrameSourceRecording(recording):
            items = by_index.pop(frame.index, None)
            if items is None:
                continue
            perception.process(frame)
            for item in items:
                cand = candidate_at(perception, item["u"], item["v"])
                out.append({**item, "similarity": cand.get("similarity") if cand else None,
                            "is_obstacle": cand["is_obstacle"] if cand else None})
        if by_index:
            raise SourceError(f"{recording}: no frame with index {min(by_index)}")
    return out


def best_threshold(obstacle: np.ndarray, artifact: np.ndarray) -> tuple[float, float]:
    """Threshold t (obstacle when value > t) with the best balanced accuracy, and that accuracy."""
    values = np.unique(np.concatenate([obstacle, artifact]))
    cuts = np.concatenate([[values[0] - 1e-6], (values[:-1] + values[1:]) / 2, [values[-1]]]) if len(values) else [0.0]
    best = (float(cuts[0]), 0.0)
    for t in cuts:
        recall = np.mean(obstacle > t) if len(obstacle) else 1.0
        rejection = np.mean(artifact <= t) if len(artifact) else 1.0
        score = (recall + rejection) / 2
        if score > best[1]:
            best = (float(t), float(score))
    return best


def summarize(measured: Iterable[dict]) -> dict:
    """Per cue and class: count, min, median, max; the separating threshold; the rule's accuracy."""
    measured = [m for m in measured if m["similarity"] is not None]
    report: dict = {"labelled": len(measured), "cues": {}}
    for cue in CUES:
        values = {lab: np.array([m["similarity"][cue] for m in measured if m["label"] == lab]) for lab in LABELS}
        stats = {lab: ({"count": int(len(v)), "min": float(v.min()), "median": float(np.median(v)),
                        "max": float(v.max())} if len(v) else {"count": 0}) for lab, v in values.items()}
        threshold, score = best_threshold(values["obstacle"], values["artifact"])
        report["cues"][cue] = {**stats, "separating_threshold": threshold, "balanced_accuracy": score}
    obstacles = [m for m in measured if m["label"] == "obstacle"]
    artifacts = [m for m in measured if m["label"] == "artifact"]
    report["current_rule"] = {
        "recall": float(np.mean([m["is_obstacle"] for m in obstacles])) if obstacles else None,
        "rejection": float(np.mean([not m["is_obstacle"] for m in artifacts])) if artifacts else None,
    }
    return report


def format_report(report: dict) -> str:
    """A table for the terminal."""
    lines = [f"labelled candidates found: {report['labelled']}",
             f"{'cue':<12} {'class':<9} {'n':>4} {'min':>7} {'median':>7} {'max':>7}   threshold  balanced acc."]
    for cue, r in report["cues"].items():
        for lab in LABELS:
            s = r[lab]
            row = f"{cue:<12} {lab:<9} {s['count']:>4}"
            row += f" {s['min']:7.3f} {s['median']:7.3f} {s['max']:7.3f}" if s["count"] else f" {'-':>7} {'-':>7} {'-':>7}"
            if lab == "obstacle":
                row += f"   {r['separating_threshold']:9.3f}  {r['balanced_accuracy']:.3f}"
            lines.append(row)
    rule = report["current_rule"]
    lines.append(f"current thresholds: recall {rule['recall']}, rejection {rule['rejection']}")
    return "\n".join(lines)
