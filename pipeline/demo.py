"""The built-in synthetic scene behind ``exocross run demo``: no files, no camera.

A hip-mounted camera walks forward over a floor with two boxes in the path and one patch where
the sensor returns no depth. Frames are ray-cast by a Warp kernel on the chosen device.
"""

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import warp as wp

from exocross.kernels import render_floor_boxes

from .errors import ConfigError
from .frame import Frame, Intrinsics, Pose
from .geometry import accel_from_rotation, quaternion_wxyz_from_matrix, world_from_camera


@dataclass(frozen=True, kw_only=True)
class DemoBox:
    """An axis-aligned box standing on the floor, in the world frame at the walk's start."""

    x: float
    """Centre along the walking direction [m]."""
    y: float
    """Centre to the left [m]."""
    length: float
    """Extent along x [m]."""
    width: float
    """Extent along y [m]."""
    height: float
    """Extent along z (up) [m]."""
    color: tuple[float, float, float] = (200.0, 60.0, 40.0)
    """RGB albedo in 0..255."""


@dataclass(frozen=True, kw_only=True)
class DemoSceneConfig:
    """The demo scene and its camera. Defaults resemble a D435 at 640x480 on an exoskeleton hip."""

    width: int = 640
    """Image width [px]."""
    height: int = 480
    """Image height [px]."""
    fx: float = 385.0
    """Focal length [px] (D435 depth at 640x480)."""
    fy: float = 385.0
    """Focal length [px]."""
    camera_height: float = 0.85
    """Camera centre above the floor [m]."""
    pitch_deg: float = 55.0
    """Optical axis below the horizon [deg]."""
    roll_deg: float = 0.0
    """Roll about the optical axis [deg]."""
    boxes: tuple[DemoBox, ...] = (
        DemoBox(x=0.75, y=0.02, length=0.20, width=0.40, height=0.10, color=(200.0, 60.0, 40.0)),
        DemoBox(x=1.25, y=-0.08, length=0.15, width=0.30, height=0.15, color=(50.0, 80.0, 190.0)),
    )
    """Obstacles in the walking path."""
    floor_color: tuple[float, float, float] = (165.0, 155.0, 135.0)
    """RGB albedo of the floor in 0..255."""
    dropout: tuple[float, float, float] = (0.45, 0.22, 0.07)
    """Floor disc (x, y, radius) [m] with no depth return: a sensing artefact, not an obstacle."""
    dropout_fill: float = 0.0
    """Fraction of the disc that still returns depth (0: a clean hole; about 0.5: speckle)."""
    dropout_noise: float = 0.0
    """Extra depth noise of those returns [m]."""
    noise_coeff: float = 0.004
    """Depth noise sigma per squared range [1/m] (about 4 mm at 1 m, as a D435 at 640x480)."""
    depth_scale: float = 0.001
    """Metres per depth unit [m]."""
    max_range: float = 4.0
    """Depth beyond this is returned as 0 [m]."""
    speed: float = 0.3
    """Walking speed along x [m/s]."""
    fps: float = 15.0
    """Frame rate [1/s]."""
    frame_count: int = 20
    """Frames to render."""
    seed: int = 7
    """Noise seed."""

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            raise ConfigError(f"demo: expected positive image size and focal lengths, got {self!r}")
        if not 0.0 < self.camera_height < 3.0 or not -90.0 <= self.pitch_deg <= 90.0:
            raise ConfigError(f"demo: expected 0 < camera_height < 3 m and |pitch| <= 90 deg, got "
                              f"{self.camera_height} m, {self.pitch_deg} deg")
        if self.frame_count < 1 or self.fps <= 0.0 or self.noise_coeff < 0.0 or self.depth_scale <= 0.0:
            raise ConfigError("demo: expected frame_count >= 1, fps > 0, noise_coeff >= 0, depth_scale > 0")

    @property
    def intrinsics(self) -> Intrinsics:
        """Pinhole intrinsics with the principal point at the image centre."""
        return Intrinsics(width=self.width, height=self.height, fx=self.fx, fy=self.fy,
                          ppx=(self.width - 1) / 2.0, ppy=(self.height - 1) / 2.0)

    def world_from_camera(self) -> np.ndarray:
        """Camera orientation, world <- optical frame, shape (3, 3)."""
        return world_from_camera(np.radians(self.pitch_deg), np.radians(self.roll_deg))

    def camera_position(self, frame_index: int) -> np.ndarray:
        """Camera centre at a frame [m], world frame."""
        return np.array([self.speed * frame_index / self.fps, 0.0, self.camera_height])


class FrameSourceDemo:
    """Frames of the demo scene, rendered on ``device`` and copied to the host once per frame.

    Args:
        config: The scene; defaults to ``DemoSceneConfig()``.
        device: Warp device to render on (None: Warp's default).
    """

    def __init__(self, config: DemoSceneConfig | None = None, *, device: wp.DeviceLike = None):
        self.config = config or DemoSceneConfig()
        self.device = wp.get_device(device)
        self.frame_count = self.config.frame_count
        self.intrinsics = self.config.intrinsics
        c = self.config
        boxes = c.boxes
        lo = [(b.x - b.length / 2, b.y - b.width / 2, 0.0) for b in boxes]
        hi = [(b.x + b.length / 2, b.y + b.width / 2, b.height) for b in boxes]
        self._box_min = wp.array(np.array(lo, dtype=np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)
        self._box_max = wp.array(np.array(hi, dtype=np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)
        self._box_color = wp.array(np.array([b.color for b in boxes], dtype=np.float32).reshape(-1, 3),
                                   dtype=wp.vec3, device=self.device)
        self._depth = wp.empty((c.height, c.width), dtype=wp.uint16, device=self.device)
        self._color = wp.empty((c.height, c.width, 3), dtype=wp.uint8, device=self.device)
        self._rotation = self.config.world_from_camera()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def render(self, index: int) -> Frame:
        """Render frame ``index`` of the walk."""
        c = self.config
        position = c.camera_position(index)
        intr = self.intrinsics
        render_floor_boxes(
            self._box_min, self._box_max, self._box_color,
            wp.vec4(intr.fx, intr.fy, intr.ppx, intr.ppy),
            wp.mat33(*self._rotation.astype(np.float32).ravel()), wp.vec3(*position.astype(np.float32)),
            shape=(c.height, c.width), floor_color=wp.vec3(*c.floor_color), dropout=wp.vec3(*c.dropout),
            dropout_fill=c.dropout_fill, dropout_noise=c.dropout_noise,
            noise_coeff=c.noise_coeff, depth_scale=c.depth_scale, max_range=c.max_range,
            seed=c.seed * 100003 + index, depth_out=self._depth, color_out=self._color,
        )
        pose = Pose(position=position, orientation_wxyz=quaternion_wxyz_from_matrix(self._rotation))
        return Frame(index=index, t=index / c.fps, depth=self._depth.numpy().copy(), depth_scale=c.depth_scale,
                     intrinsics=intr, color=self._color.numpy().copy(), accel=accel_from_rotation(self._rotation),
                     pose=pose, extras={"accel_source": "demo_ground_truth"})

    def __iter__(self) -> Iterator[Frame]:
        for index in range(self.frame_count):
            yield self.render(index)
