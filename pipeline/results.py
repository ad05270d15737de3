"""The per-frame result (SPEC section 3) and its JSON-lines writer."""

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from .errors import SourceError


@dataclass(kw_only=True)
class PerceptionResult:
    """What perception reports for one frame. Sections no stage has computed stay None and are
    left out of the JSON rather than filled with placeholders."""

    index: int
    """Frame index of the source."""
    t: float
    """Frame time [s]."""
    ground: dict | None = None
    """SPEC ``ground`` object."""
    obstacles: list[dict] | None = None
    """SPEC ``obstacles`` list."""
    path: dict | None = None
    """SPEC ``path`` object."""
    camera_pose: dict | None = None
    """SPEC ``camera_pose`` (world_T_camera used by positional tracking, with its ``source``)."""
    tracking: dict | None = None
    """*(ext)* the tracker's state this frame: pose source and confidence, live tracks, events."""
    timing_ms: dict[str, float] = field(default_factory=dict)
    """Wall time per stage and ``total`` [ms]."""
    faults: list[str] = field(default_factory=list)
    """*(ext)* this frame's sensor faults (``pipeline/faults.py``); left out of the JSON when none."""

    def to_json(self) -> dict:
        """The SPEC section 3 object."""
        out: dict = {"index": self.index, "t": self.t}
        for key in ("ground", "obstacles", "path", "camera_pose", "tracking"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        if self.faults:
            out["faults"] = list(self.faults)
        out["timing_ms"] = {k: round(v, 4) for k, v in self.timing_ms.items()}
        return out


class ResultWriter:
    """Writes one JSON line per result and flushes it, so a later failure loses nothing written.

    Args:
        target: Output path, or an open text stream (e.g. ``sys.stdout``).
        timing: Write each result's ``timing_ms``; without it the same input gives the same bytes.
    """

    def __init__(self, target: str | Path | IO[str], *, timing: bool = True):
        self.timing = timing
        if isinstance(target, (str, Path)):
            try:
                self._stream = open(target, "w", encoding="utf-8")
            except OSError as exc:
                raise SourceError(f"{target}: cannot open for writing ({exc.strerror})") from None
            self._owned = True
        else:
            self._stream, self._owned = target, False
        self.count = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def write(self, result: PerceptionResult) -> None:
        """Append one result line."""
        entry = result.to_json()
        if not self.timing:
            del entry["timing_ms"]
        self._stream.write(json.dumps(entry, allow_nan=False, default=_json_default) + "\n")
        self._stream.flush()
        self.count += 1

    def close(self) -> None:
        """Close the file if this writer opened it."""
        if self._owned:
            self._stream.close()


def hidden_floor_box(obstacle: dict) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
    """The floor a tracked obstacle hides from the camera as a flat gait-frame box beyond its far edge:
    corner of least coordinates and size [m] (along x forward, y left, z up); None when nothing is hidden (or
    not known: untracked results, artefacts, unmeasured obstacles; or no longer of use: crossed ones)."""
    o = obstacle
    hidden = o.get("track", {}).get("hidden_beyond_m", 0.0)
    if not o.get("is_obstacle") or o.get("crossed") or hidden <= 0.0 or "distance_max_m" not in o \
            or "lateral_min_m" not in o:
        return None
    return (o["distance_max_m"], o["lateral_min_m"], 0.0), (hidden, o["lateral_max_m"] - o["lateral_min_m"], 0.0)


def _json_default(value):
    # NumPy scalars and arrays that reach the writer
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")

