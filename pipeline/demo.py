"""The built-in synthetic scene behind ``exocross run demo``: no files, no camera.

A hip-mounted camera walks forward over a floor with two boxes in the path and one patch where
the sensor returns no depth. Frames are ray-cast by a Warp kernel on the chosen device. The walk
(``DemoSceneConfig.walk()``, the ``demo`` source) bobs, sways and varies its speed with each step
as a hip does, may turn, and reports a pose (optionally noisy, or dropped) and an accelerometer
reading (gravity plus the camera's own acceleration) per frame.
"""

import math

from collections.abc import Iterator
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np
import warp as wp

from exocross.kernels import render_floor_boxes

from .errors import ConfigError
from .frame import Frame, Intrinsics, Pose
from .geometry import accel_from_rotation, quaternion_wxyz_from_matrix, world_from_camera
from .replay import CPU_CAPTURE_LOCK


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
    step_length_m: float = 0.30
    """Gait step length [m]: the bobbing and sway repeat once per step (speed / step length)."""
    bob_m: float = 0.0
    """Vertical oscillation of the hip per step, amplitude [m] (about 1-2 cm in slow gait)."""
    pitch_sway_deg: float = 0.0
    """Pitch oscillation of the camera per step, amplitude [deg]."""
    lateral_sway_m: float = 0.0
    """Side-to-side hip motion, amplitude [m], once per stride (two steps)."""
    speed_variation: float = 0.0
    """Forward speed swings by this fraction of ``speed`` within each step."""
    turn_deg: float = 0.0
    """Heading change of the walk, left positive [deg]."""
    turn_start_s: float = 0.0
    """When the turn starts [s]."""
    turn_duration_s: float = 1.0
    """How long the turn takes (a smooth ramp) [s]."""
    pose_noise_m: float = 0.0
    """Sigma of the noise on each reported pose's position [m] (the rendering uses the true pose)."""
    pose_noise_deg: float = 0.0
    """Sigma of the noise on each reported pose's orientation, per axis [deg]."""
    pose_dropout: tuple[int, int] = (0, 0)
    """Frames [first, last) reported without a pose."""
    dropped_frames: tuple[int, ...] = ()
    """Frame indices the source never delivers (a frame dropout)."""

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            raise ConfigError(f"demo: expected positive image size and focal lengths, got {self!r}")
        if not 0.0 < self.camera_height < 3.0 or not -90.0 <= self.pitch_deg <= 90.0:
            raise ConfigError(f"demo: expected 0 < camera_height < 3 m and |pitch| <= 90 deg, got "
                              f"{self.camera_height} m, {self.pitch_deg} deg")
        if self.frame_count < 1 or self.fps <= 0.0 or self.noise_coeff < 0.0 or self.depth_scale <= 0.0:
            raise ConfigError("demo: expected frame_count >= 1, fps > 0, noise_coeff >= 0, depth_scale > 0")
        if self.step_length_m <= 0.0 or self.turn_duration_s <= 0.0 or min(self.pose_noise_m, self.pose_noise_deg) < 0.0:
            raise ConfigError("demo: expected step_length_m > 0, turn_duration_s > 0, pose noise >= 0")

    @classmethod
    def walk(cls, **overrides) -> "DemoSceneConfig":
        """The ``demo`` source: 5 s of slow exoskeleton gait (0.4 m/s, 0.3 m steps) over both boxes,
        with 1.5 cm of bob, 2 deg of pitch sway, 1 cm of lateral sway and 20 % speed swing."""
        walk = dict(speed=0.4, frame_count=75, bob_m=0.015, pitch_sway_deg=2.0, lateral_sway_m=0.01,
                    speed_variation=0.2)
        return cls(**{**walk, **overrides})

    def _heading(self, t: float) -> float:
        u = min(max((t - self.turn_start_s) / self.turn_duration_s, 0.0), 1.0)
        return math.radians(self.turn_deg) * 0.5 * (1.0 - math.cos(math.pi * u))

    def _phase(self, t: float) -> float:
        return 2.0 * math.pi * self.speed / self.step_length_m * t

    def _position(self, t: float) -> np.ndarray:
        # forward speed along the heading integrated numerically (the heading ramps, the speed swings)
        tau = np.linspace(0.0, t, max(2, int(abs(t) * 2000) + 2))
        phase = 2.0 * math.pi * self.speed / self.step_length_m * tau
        speed = self.speed * (1.0 + self.speed_variation * np.sin(phase))
        heading = np.array([self._heading(x) for x in tau])
        dt = np.diff(tau)
        x = float(np.sum(0.5 * dt * _pairs(speed * np.cos(heading))))
        y = float(np.sum(0.5 * dt * _pairs(speed * np.sin(heading))))
        sway = self.lateral_sway_m * math.sin(0.5 * self._phase(t))
        psi = self._heading(t)
        return np.array([x - sway * math.sin(psi), y + sway * math.cos(psi),
                         self.camera_height + self.bob_m * math.sin(self._phase(t))])

    @property
    def intrinsics(self) -> Intrinsics:
        """Pinhole intrinsics with the principal point at the image centre."""
        return Intrinsics(width=self.width, height=self.height, fx=self.fx, fy=self.fy,
                          ppx=(self.width - 1) / 2.0, ppy=(self.height - 1) / 2.0)

    def world_from_camera(self, t: float = 0.0) -> np.ndarray:
        """Camera orientation at time ``t`` [s], world <- optical frame, shape (3, 3)."""
        pitch = np.radians(self.pitch_deg + self.pitch_sway_deg * math.sin(self._phase(t)))
        c, s = math.cos(self._heading(t)), math.sin(self._heading(t))
        yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return yaw @ world_from_camera(pitch, np.radians(self.roll_deg))

    def camera_position(self, frame_index: int) -> np.ndarray:
        """Camera centre at a frame [m], world frame."""
        return self._position(frame_index / self.fps)

    def box_footprints(self, frame_index: int) -> np.ndarray:
        """Ground truth of every box in the gait frame at a frame: [near, far, right, left] along gait
        x and y (SPEC ``distance_min_m``, ``distance_max_m``, ``lateral_min_m``, ``lateral_max_m``) [m],
        shape (boxes, 4)."""
        position = self.camera_position(frame_index)
        forward = self.world_from_camera(frame_index / self.fps)[:, 2]
        heading = math.atan2(forward[1], forward[0])
        c, s = math.cos(heading), math.sin(heading)
        out = np.empty((len(self.boxes), 4))
        for k, b in enumerate(self.boxes):
            corners = np.array([[b.x + dx * b.length / 2, b.y + dy * b.width / 2] for dx in (-1, 1) for dy in (-1, 1)])
            rel = corners - position[:2]
            x, y = rel @ np.array([c, s]), rel @ np.array([-s, c])
            out[k] = (x.min(), x.max(), y.min(), y.max())
        return out

    def camera_acceleration(self, frame_index: int) -> np.ndarray:
        """Camera acceleration at a frame [m/s^2], world frame (central differences over 2 ms)."""
        if not (self.bob_m or self.lateral_sway_m or self.speed_variation or self.turn_deg):
            return np.zeros(3)   # a steady walk: exactly zero, not the differences' rounding
        t, h = frame_index / self.fps, 1e-3
        return (self._position(t + h) - 2.0 * self._position(t) + self._position(t - h)) / (h * h)


class FrameSourceDemo:
    """Frames of the demo scene, rendered on ``device`` and copied to the host once per frame.

    Args:
        config: The scene; defaults to ``DemoSceneConfig()``.
        device: Warp device to render on (None: Warp's default).
    """

    def __init__(self, config: DemoSceneConfig | None = None, *, device: wp.DeviceLike = None):
        self.config = config or DemoSceneConfig()
        self.device = wp.get_device(device)
        self.frame_count = self.config.frame_count - len({i for i in self.config.dropped_frames
                                                           if 0 <= i < self.config.frame_count})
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

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def render(self, index: int) -> Frame:
        """Render frame ``index`` of the walk."""
        c = self.config
        position = c.camera_position(index)
        rotation = c.world_from_camera(index / c.fps)
        intr = self.intrinsics
        # a live runtime renders on its capture thread: not into a CPU graph that perception records meanwhile
        with CPU_CAPTURE_LOCK if self._depth.device.is_cpu else nullcontext():
            render_floor_boxes(
                self._box_min, self._box_max, self._box_color,
                wp.vec4(intr.fx, intr.fy, intr.ppx, intr.ppy),
                wp.mat33(*rotation.astype(np.float32).ravel()), wp.vec3(*position.astype(np.float32)),
                shape=(c.height, c.width), floor_color=wp.vec3(*c.floor_color), dropout=wp.vec3(*c.dropout),
                dropout_fill=c.dropout_fill, dropout_noise=c.dropout_noise,
                noise_coeff=c.noise_coeff, depth_scale=c.depth_scale, max_range=c.max_range,
                seed=c.seed * 100003 + index, depth_out=self._depth, color_out=self._color,
            )
        accel = accel_from_rotation(rotation) + rotation.T @ c.camera_acceleration(index)
        return Frame(index=index, t=index / c.fps, depth=self._depth.numpy().copy(), depth_scale=c.depth_scale,
                     intrinsics=intr, color=self._color.numpy().copy(), accel=accel,
                     pose=self._reported_pose(index, position, rotation), extras={"accel_source": "demo_ground_truth"})

    def _reported_pose(self, index: int, position: np.ndarray, rotation: np.ndarray) -> Pose | None:
        """The pose as a tracking device would report it: with the configured noise, or none."""
        c = self.config
        if c.pose_dropout[0] <= index < c.pose_dropout[1]:
            return None
        if c.pose_noise_m > 0.0 or c.pose_noise_deg > 0.0:
            rng = np.random.default_rng([c.seed, index, 17])
            position = position + rng.normal(0.0, c.pose_noise_m, 3)
            angles = np.radians(rng.normal(0.0, c.pose_noise_deg, 3))
            rotation = rotation @ _small_rotation(angles)
        return Pose(position=position, orientation_wxyz=quaternion_wxyz_from_matrix(rotation))

    def __iter__(self) -> Iterator[Frame]:
        dropped = set(self.config.dropped_frames)
        for index in range(self.config.frame_count):
            if index not in dropped:
                yield self.render(index)


def _pairs(values: np.ndarray) -> np.ndarray:
    """Sums of neighbouring samples, for the trapezoidal rule (NumPy < 2 has no trapezoid)."""
    return values[1:] + values[:-1]


def _small_rotation(angles: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector [rad], shape (3,) -> (3, 3) (Rodrigues)."""
    theta = float(np.linalg.norm(angles))
    if theta < 1e-12:
        return np.eye(3)
    k = angles / theta
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * skew + (1.0 - math.cos(theta)) * skew @ skew
