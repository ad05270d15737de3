"""The frame model every source produces and every stage consumes (SPEC sections 1-2)."""

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import FrameError

DISTORTION_MODELS = ("none", "brown_conrady", "inverse_brown_conrady", "modified_brown_conrady")


@dataclass(frozen=True, kw_only=True)
class Intrinsics:
    """Pinhole intrinsics of the depth image, with optional Brown-Conrady coefficients."""

    width: int
    """Image width [px]."""
    height: int
    """Image height [px]."""
    fx: float
    """Focal length along u [px]."""
    fy: float
    """Focal length along v [px]."""
    ppx: float
    """Principal point u [px]."""
    ppy: float
    """Principal point v [px]."""
    model: str = "none"
    """Distortion model: one of ``DISTORTION_MODELS``."""
    coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Brown-Conrady (k1, k2, p1, p2, k3)."""

    def __post_init__(self):
        if not (isinstance(self.width, int) and isinstance(self.height, int)) or self.width <= 0 or self.height <= 0:
            raise FrameError(f"intrinsics: expected positive integer width/height, got {self.width}x{self.height}")
        values = (self.fx, self.fy, self.ppx, self.ppy, *self.coeffs)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise FrameError(f"intrinsics: expected finite fx, fy, ppx, ppy, coeffs, got {values}")
        if self.fx <= 0.0 or self.fy <= 0.0:
            raise FrameError(f"intrinsics: expected fx, fy > 0, got fx={self.fx}, fy={self.fy}")
        if len(self.coeffs) != 5:
            raise FrameError(f"intrinsics: expected 5 distortion coefficients, got {len(self.coeffs)}")
        if self.model not in DISTORTION_MODELS:
            raise FrameError(f"intrinsics: expected model in {DISTORTION_MODELS}, got {self.model!r}")

    @property
    def has_distortion(self) -> bool:
        """True when the model is not "none" and a coefficient is non-zero."""
        return self.model != "none" and any(c != 0.0 for c in self.coeffs)

    @classmethod
    def from_json(cls, data: dict) -> "Intrinsics":
        """Build from the SPEC ``meta.json`` ``intrinsics`` object."""
        try:
            return cls(
                width=int(data["width"]), height=int(data["height"]),
                fx=float(data["fx"]), fy=float(data["fy"]), ppx=float(data["ppx"]), ppy=float(data["ppy"]),
                model=str(data.get("model", "none")),
                coeffs=tuple(float(c) for c in data.get("coeffs", (0.0,) * 5)),
            )
        except (KeyError, TypeError, ValueError, OverflowError) as exc:   # OverflowError: a width of Infinity
            if isinstance(exc, FrameError):
                raise
            raise FrameError(f"intrinsics: expected width, height, fx, fy, ppx, ppy numbers ({exc})") from None

    def to_json(self) -> dict:
        """The SPEC ``meta.json`` ``intrinsics`` object."""
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "ppx": self.ppx, "ppy": self.ppy, "model": self.model, "coeffs": list(self.coeffs)}


@dataclass(frozen=True, kw_only=True, eq=False)
class Pose:
    """world_T_camera of the depth camera: position [m] and unit quaternion (w, x, y, z)."""

    position: np.ndarray
    """Camera centre in the world frame [m], shape (3,), float64."""
    orientation_wxyz: np.ndarray
    """Rotation world <- camera as a unit quaternion (w, x, y, z), shape (4,), float64."""

    def __post_init__(self):
        position = _finite_vector("pose.position", self.position, 3)
        quat = _finite_vector("pose.orientation_wxyz", self.orientation_wxyz, 4)
        if abs(np.linalg.norm(quat) - 1.0) > 1e-3:
            raise FrameError(f"pose.orientation_wxyz: expected a unit quaternion, got norm {np.linalg.norm(quat):.4f}")
        object.__setattr__(self, "position", position)
        object.__setattr__(self, "orientation_wxyz", quat)

    def to_json(self) -> dict:
        """The SPEC ``frames.jsonl`` ``pose`` object."""
        return {"position": self.position.tolist(), "orientation_wxyz": self.orientation_wxyz.tolist()}


def pose_reading(position, orientation_wxyz) -> Pose | None:
    """A pose tracker's sample as a ``Pose``, or None where the tracker had no pose to give: NaN or
    infinite numbers, or an all-zero quaternion (what a tracker that lost itself reports). That is the
    sensor fault ``pose_lost`` of one frame. Anything but 3 and 4 numbers, or a finite quaternion that
    is not of unit length, is broken input (``FrameError``)."""
    position = _vector("pose.position", position, 3)
    quat = _vector("pose.orientation_wxyz", orientation_wxyz, 4)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat))) or not np.any(quat):
        return None
    return Pose(position=position, orientation_wxyz=quat)


@dataclass(frozen=True, kw_only=True, eq=False)
class Frame:
    """One RGB-D(-IMU) frame, validated on construction.

    Depth stays in sensor units so it travels to the GPU at two bytes a pixel; the first kernel
    turns it into metres with ``depth_scale``.
    """

    index: int
    """Frame number in its source."""
    t: float
    """Capture time [s], monotonic within a source."""
    depth: np.ndarray
    """Depth along the optical axis in sensor units, shape (H, W), uint16; 0 = no return."""
    depth_scale: float
    """Metres per depth unit [m]."""
    intrinsics: Intrinsics
    """Intrinsics of the depth image; (height, width) must equal the depth shape."""
    color: np.ndarray | None = None
    """RGB colour registered to depth, shape (H, W, 3), uint8; None when the source has none."""
    accel: np.ndarray | None = None
    """Specific force [m/s^2] in the depth optical frame, shape (3,); points up at rest; None if absent."""
    pose: Pose | None = None
    """world_T_camera from a pose source, or None."""
    extras: dict = field(default_factory=dict)
    """Source-specific annotations kept with the frame (e.g. ``accel_source``); never required."""
    faults: tuple[str, ...] = ()
    """Sensor faults of this frame (``pipeline/faults.py`` lists the codes): what a working sensor can
    produce once (a NaN or all-zero accelerometer sample) is kept here, not raised; the reading
    itself is dropped (``accel`` None)."""

    def __post_init__(self):
        if not isinstance(self.depth, np.ndarray) or self.depth.ndim != 2 or self.depth.dtype != np.uint16:
            raise FrameError(f"depth: expected a (H, W) uint16 array, got {_describe(self.depth)}")
        expected = (self.intrinsics.height, self.intrinsics.width)
        if self.depth.shape != expected:
            raise FrameError(f"depth: expected shape {expected} from the intrinsics, got {self.depth.shape}")
        if not (math.isfinite(self.depth_scale) and self.depth_scale > 0.0):
            raise FrameError(f"depth_scale: expected a finite value > 0, got {self.depth_scale}")
        if not math.isfinite(self.t):
            raise FrameError(f"t: expected a finite time, got {self.t}")
        if self.color is not None:
            if self.color.dtype != np.uint8 or self.color.shape != (*expected, 3):
                raise FrameError(f"color: expected a {(*expected, 3)} uint8 array, got {_describe(self.color)}")
        if self.accel is not None:
            # three numbers or the input is broken; a NaN or zero sample is the sensor's fault, this frame's only
            accel = _vector("accel", self.accel, 3)
            fault = ("accel_nonfinite" if not np.all(np.isfinite(accel)) else
                     "accel_zero" if np.linalg.norm(accel) < 1e-6 else None)
            object.__setattr__(self, "accel", None if fault else accel)
            if fault:
                object.__setattr__(self, "faults", (*self.faults, fault))

    @property
    def shape(self) -> tuple[int, int]:
        """Image size (H, W) [px]."""
        return self.depth.shape


def _vector(name: str, value, length: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FrameError(f"{name}: expected {length} numbers, got {value!r}") from None
    if arr.shape != (length,):
        raise FrameError(f"{name}: expected {length} numbers, got {value!r}")
    return arr


def _finite_vector(name: str, value, length: int) -> np.ndarray:
    arr = _vector(name, value, length)
    if not np.all(np.isfinite(arr)):
        raise FrameError(f"{name}: expected {length} finite numbers, got {value!r}")
    return arr


def _describe(arr) -> str:
    if isinstance(arr, np.ndarray):
        return f"shape {arr.shape} dtype {arr.dtype}"
    return type(arr).__name__
