"""The per-frame orchestrator: uploads a frame once, runs the stages on the device, copies back once."""

import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from .errors import ConfigError
from .frame import Frame
from .results import PerceptionResult


@dataclass(frozen=True, kw_only=True)
class PerceptionConfig:
    """Settings of the perception stages. Later stages add their own nested configs here."""

    max_range_m: float = 4.0
    """Depth beyond this is treated as invalid [m] (D4xx error grows with the square of range)."""

    def __post_init__(self):
        if not 0.1 < self.max_range_m <= 20.0:
            raise ConfigError(f"max_range_m: expected 0.1 < value <= 20 m, got {self.max_range_m}")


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
        self._shape: tuple[int, int] | None = None

    def _allocate(self, shape: tuple[int, int]) -> None:
        self._depth = wp.empty(shape, dtype=wp.uint16, device=self.device)
        self._shape = shape

    def process(self, frame: Frame) -> PerceptionResult:
        """Run every implemented stage on one frame and return its result (SPEC section 3)."""
        start = time.perf_counter()
        if frame.shape != self._shape:
            self._allocate(frame.shape)
        wp.copy(self._depth, wp.array(np.ascontiguousarray(frame.depth), dtype=wp.uint16, device="cpu"))
        wp.synchronize_device(self.device)
        total = (time.perf_counter() - start) * 1000.0
        return PerceptionResult(index=frame.index, t=frame.t, timing_ms={"total": total})
