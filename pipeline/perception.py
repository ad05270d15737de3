"""The per-frame orchestrator: uploads a frame once, runs the stages on the device, copies back once."""

import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from exocross.kernels import Distortion, normals_from_points, points_from_depth

from .errors import ConfigError
from .frame import Frame, Intrinsics
from .results import PerceptionResult

_DISTORTION = {"none": Distortion.NONE, "brown_conrady": Distortion.BROWN_CONRADY,
               "modified_brown_conrady": Distortion.BROWN_CONRADY,
               "inverse_brown_conrady": Distortion.INVERSE_BROWN_CONRADY}


@dataclass(frozen=True, kw_only=True)
class PerceptionConfig:
    """Settings of the perception stages. Later stages add their own nested configs here."""

    max_range_m: float = 4.0
    """Depth beyond this is treated as invalid [m] (D4xx error grows with the square of range)."""
    normal_stride_px: int = 2
    """Neighbour distance of the normal estimate [px]; 2 averages D4xx's ~1 cm depth noise at 424x240."""

    def __post_init__(self):
        if not 0.1 < self.max_range_m <= 20.0:
            raise ConfigError(f"max_range_m: expected 0.1 < value <= 20 m, got {self.max_range_m}")
        if not 1 <= self.normal_stride_px <= 16:
            raise ConfigError(f"normal_stride_px: expected 1..16, got {self.normal_stride_px}")


class Perception:
    """Runs the perception stages on frames of any size, on ``cpu`` or a CUDA device.

    Buffers are allocated for a frame size on its first frame and reused for the frames after it.

    Args:
        config: Stage settings; defaults to ``PerceptionConfig()``.
        device: Warp device, e.g. ``"cpu"`` or ``"cuda:0"``.
    """

    def __init__(self, config: PerceptionConfig | None = None, device: wp.DeviceLike = "cpu"):
        self.config = config or PerceptionConfig()
        self.device = wp.get_device(device)
        self._intrinsics: Intrinsics | None = None

    def _allocate(self, intrinsics: Intrinsics) -> None:
        shape = (intrinsics.height, intrinsics.width)
        self._depth = wp.empty(shape, dtype=wp.uint16, device=self.device)
        self._points = wp.empty(shape, dtype=wp.vec3, device=self.device)
        self._normals = wp.empty(shape, dtype=wp.vec3, device=self.device)
        self._coeffs = wp.array(np.asarray(intrinsics.coeffs, np.float32), device=self.device)
        self._k = wp.vec4(intrinsics.fx, intrinsics.fy, intrinsics.ppx, intrinsics.ppy)
        self._distortion = _DISTORTION[intrinsics.model] if intrinsics.has_distortion else Distortion.NONE
        self._intrinsics = intrinsics

    def process(self, frame: Frame) -> PerceptionResult:
        """Run every implemented stage on one frame and return its result (SPEC section 3)."""
        timing: dict[str, float] = {}
        start = stage_start = time.perf_counter()

        def lap(name: str) -> None:
            nonlocal stage_start
            wp.synchronize_device(self.device)
            now = time.perf_counter()
            timing[name] = (now - stage_start) * 1000.0
            stage_start = now

        if frame.intrinsics != self._intrinsics:
            self._allocate(frame.intrinsics)
        wp.copy(self._depth, wp.array(np.ascontiguousarray(frame.depth), dtype=wp.uint16, device="cpu"))
        lap("upload")
        points_from_depth(self._depth, frame.depth_scale, self._k, self._coeffs, model=self._distortion,
                          max_range=self.config.max_range_m, out=self._points)
        normals_from_points(self._points, stride=self.config.normal_stride_px, out=self._normals)
        lap("geometry")
        timing["total"] = (time.perf_counter() - start) * 1000.0
        return PerceptionResult(index=frame.index, t=frame.t, timing_ms=timing)
