"""Recording directories (SPEC section 2): a lazy reader and a writer that round-trips exactly."""

import json
import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from .errors import FrameError, SourceError
from .frame import Frame, Intrinsics, pose_reading

FORMAT = "exocross-recording"
VERSION = 1


class FrameSourceRecording:
    """Frames of a recording directory, read one at a time so a bad frame stops only what follows it.

    Args:
        path: The recording directory (holds ``meta.json`` and ``frames.jsonl``).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        meta_path = self.path / "meta.json"
        self.meta = _read_json(meta_path)
        if self.meta.get("format") != FORMAT or self.meta.get("version") != VERSION:
            raise SourceError(f"{meta_path}: expected format {FORMAT!r} version {VERSION}, "
                              f"got {self.meta.get('format')!r} version {self.meta.get('version')!r}")
        try:
            self.intrinsics = Intrinsics.from_json(self.meta["intrinsics"])
            self.depth_scale = float(self.meta["depth_scale"])
        except (KeyError, TypeError, ValueError) as exc:
            raise SourceError(f"{meta_path}: {exc if isinstance(exc, FrameError) else f'missing or bad key {exc}'}") from None
        # checked here, not first in frame 1, so that the error names the file that holds it
        if not (math.isfinite(self.depth_scale) and self.depth_scale > 0.0):
            raise SourceError(f"{meta_path}: depth_scale: expected a finite value > 0, got {self.depth_scale}")
        self.frames_path = self.path / "frames.jsonl"
        if not self.frames_path.is_file():
            raise SourceError(f"{self.frames_path}: no such file")
        with self.frames_path.open("rb") as fh:
            self.frame_count = sum(1 for line in fh if line.strip())

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def __iter__(self) -> Iterator[Frame]:
        # bytes, decoded line by line: a damaged byte is then that line's error, not the whole file's,
        # and lines are the ones frame_count counted
        with self.frames_path.open("rb") as fh:
            for line_no, line in enumerate(fh, start=1):
                if line.strip():
                    yield self._frame(line, line_no)

    def _frame(self, line: bytes, line_no: int) -> Frame:
        where = f"{self.frames_path}:{line_no}"
        try:
            try:
                text = line.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise SourceError(f"{where}: not UTF-8 text (byte {exc.start})") from None
            entry = json.loads(text)
            if not isinstance(entry, dict):
                raise ValueError("expected a JSON object")
            depth_path = self.path / entry["depth"]
            depth = read_image(depth_path, cv2.IMREAD_UNCHANGED)
            if depth.dtype != np.uint16 or depth.ndim != 2:
                raise SourceError(f"{depth_path}: expected a 16-bit single-channel PNG, got {_describe(depth)}")
            expected = (self.intrinsics.height, self.intrinsics.width)
            if depth.shape != expected:
                raise SourceError(f"{depth_path}: expected a {expected[1]}x{expected[0]} depth image "
                                  f"(meta.json), got {depth.shape[1]}x{depth.shape[0]}")
            color = None
            if entry.get("color"):
                color_path = self.path / entry["color"]
                bgr = read_image(color_path, cv2.IMREAD_COLOR)
                if bgr.shape[:2] != expected:
                    raise SourceError(f"{color_path}: expected a {expected[1]}x{expected[0]} colour image "
                                      f"like depth, got {bgr.shape[1]}x{bgr.shape[0]}")
                color = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            pose, faults = None, ()
            if entry.get("pose") is not None:
                pose = pose_reading(entry["pose"]["position"], entry["pose"]["orientation_wxyz"])
                faults = () if pose is not None else ("pose_lost",)
            extras = {k: v for k, v in entry.items() if k not in _FRAME_KEYS}
            for key in _RECTANGLE_EXTRAS:
                if extras.get(key) is not None:
                    _check_rectangles(key, extras[key])
            return Frame(
                index=int(entry["index"]), t=float(entry["t"]), depth=depth, depth_scale=self.depth_scale,
                intrinsics=self.intrinsics, color=color, accel=entry.get("accel"), pose=pose, extras=extras,
                faults=faults,
            )
        except SourceError:
            raise
        except FrameError as exc:
            raise SourceError(f"{where}: {exc}") from None
        except json.JSONDecodeError as exc:
            raise SourceError(f"{where}: not valid JSON ({exc.msg})") from None
        except KeyError as exc:
            raise SourceError(f"{where}: missing key {exc}") from None
        except (TypeError, ValueError, OverflowError) as exc:   # OverflowError: an index of Infinity
            raise SourceError(f"{where}: {exc}") from None


_FRAME_KEYS = {"index", "t", "depth", "color", "accel", "pose"}
_RECTANGLE_EXTRAS = ("feet_m", "legs_m", "legs_far_m")
"""Extras the simulator writes (sim/loop.py) and the tracker reads as floor it must not take for
obstacles: in a recording they are input like any other, so a wrong one is that line's error."""


def _check_rectangles(name: str, value) -> None:
    """Raise ``FrameError`` unless ``value`` is a list of finite (near, far, right, left) rectangles [m]."""
    try:
        boxes = np.asarray(value, dtype=np.float64)
        fits = isinstance(value, list) and (not value or (boxes.ndim == 2 and boxes.shape[1] == 4
                                                          and bool(np.all(np.isfinite(boxes)))))
    except (TypeError, ValueError):
        fits = False
    if not fits:
        raise FrameError(f"{name}: expected a list of [near, far, right, left] rectangles in metres, got {value!r}")


class RecordingWriter:
    """Writes frames as a recording directory that ``FrameSourceRecording`` reads back unchanged.

    Depth is a 16-bit PNG and colour a lossless PNG, so pixels round-trip exactly; floats go through
    JSON's shortest-repr encoding, which Python parses back to the same value.

    Args:
        path: Directory to create (must be empty or absent).
        intrinsics: Intrinsics of every frame.
        depth_scale: Metres per depth unit [m].
        extra_meta: Additional ``meta.json`` keys (sensor, source, notes).
    """

    def __init__(self, path: str | Path, intrinsics: Intrinsics, depth_scale: float, *, extra_meta: dict | None = None):
        self.path = Path(path)
        if self.path.exists() and any(self.path.iterdir()):
            raise SourceError(f"{self.path}: output directory is not empty")
        (self.path / "depth").mkdir(parents=True, exist_ok=True)
        (self.path / "color").mkdir(exist_ok=True)
        self.intrinsics = intrinsics
        self.depth_scale = float(depth_scale)
        meta = {"format": FORMAT, "version": VERSION, "depth_scale": self.depth_scale,
                "intrinsics": intrinsics.to_json(), "color_aligned_to_depth": True,
                "imu_frame": "depth_optical", **(extra_meta or {})}
        (self.path / "meta.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
        self._frames = (self.path / "frames.jsonl").open("w", encoding="utf-8")
        self._last_t = -math.inf
        self.frame_count = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def write(self, frame: Frame) -> None:
        """Append one frame; raise ``SourceError`` if it does not fit the recording."""
        if frame.intrinsics != self.intrinsics or frame.depth_scale != self.depth_scale:
            raise SourceError(f"{self.path}: frame {frame.index} has other intrinsics or depth scale than the recording")
        if frame.t < self._last_t:
            raise SourceError(f"{self.path}: frame {frame.index} goes back in time ({frame.t} < {self._last_t})")
        name = f"{self.frame_count:06d}.png"
        entry: dict = {"index": frame.index, "t": frame.t, "depth": f"depth/{name}"}
        _write_png(self.path / "depth" / name, frame.depth)
        if frame.color is not None:
            _write_png(self.path / "color" / name, cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
            entry["color"] = f"color/{name}"
        if frame.accel is not None:
            entry["accel"] = frame.accel.tolist()
        if frame.pose is not None:
            entry["pose"] = frame.pose.to_json()
        entry.update({k: v for k, v in frame.extras.items() if k not in _FRAME_KEYS})
        self._frames.write(json.dumps(entry) + "\n")
        self._frames.flush()
        self._last_t = frame.t
        self.frame_count += 1

    def close(self) -> None:
        """Flush and close ``frames.jsonl``."""
        self._frames.close()


def read_image(path: Path, flags: int) -> np.ndarray:
    """Decode an image file, raising ``SourceError`` naming it when it is missing or corrupt."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise SourceError(f"{path}: no such file") from None
    except OSError as exc:
        raise SourceError(f"{path}: cannot read ({exc.strerror})") from None
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise SourceError(f"{path}: not a readable image (corrupt or truncated)")
    return image


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SourceError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise SourceError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise SourceError(f"{path}: expected a JSON object")
    return data


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise SourceError(f"{path}: cannot write image")


def _describe(arr: np.ndarray) -> str:
    return f"{arr.ndim}-D {arr.dtype}"
