"""The hip camera of the simulated exoskeleton: MuJoCo's geoms ray-cast by ``render_scene`` into the
``Frame`` perception consumes, and MuJoCo's own ray caster as the cross-check.

Every box and capsule of the model is seen (the obstacles, the user's thighs, shanks and feet) except
those of the body that carries the camera; the floor plane is the kernel's z = 0. The pose is the
camera site's, whose frame is the optical frame (x right, y down, z forward).
"""

from dataclasses import dataclass

import mujoco
import numpy as np
import warp as wp

from exocross.kernels import SceneGeomType, render_scene
from exocross.pipeline.frame import Frame, Intrinsics, Pose
from exocross.pipeline.geometry import quaternion_wxyz_from_matrix

from .errors import SimConfigError
from .model import CAMERA_SITE, FLOOR_GEOM

_RENDERED_TYPES = {int(mujoco.mjtGeom.mjGEOM_BOX): SceneGeomType.BOX,
                   int(mujoco.mjtGeom.mjGEOM_CAPSULE): SceneGeomType.CAPSULE}


@dataclass(frozen=True, kw_only=True)
class SimCameraConfig:
    """The simulated depth camera. Defaults resemble a D435 at 424x240 (its 848x480 mode binned)."""

    width: int = 424
    """Image width [px]."""
    height: int = 240
    """Image height [px]."""
    fx: float = 213.0
    """Focal length along u [px]."""
    fy: float = 213.0
    """Focal length along v [px]."""
    ppx: float | None = None
    """Principal point u [px]; None: the image centre."""
    ppy: float | None = None
    """Principal point v [px]; None: the image centre."""
    noise_coeff: float = 0.004
    """Depth noise sigma per squared range [1/m] (about 4 mm at 1 m, as a D435)."""
    depth_scale: float = 0.001
    """Metres per depth unit [m]."""
    min_range_m: float = 0.1
    """Nearer than this the camera returns no depth [m] (a D4xx's minimum Z at low resolution)."""
    max_range_m: float = 4.0
    """Farther than this the camera returns no depth [m]."""
    dropout_discs: tuple[tuple[float, float, float, float], ...] = ()
    """Floor discs (x, y, radius [m], fill) that read badly, world frame: fill is the share of their
    pixels that still return depth (0: a hole, about 0.5: speckle)."""
    dropout_noise_m: float = 0.0
    """Extra depth noise of the returns inside those discs [m]."""
    seed: int = 0
    """Noise seed; frame ``index`` renders with seed * 100003 + index."""

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0 or self.fx <= 0.0 or self.fy <= 0.0:
            raise SimConfigError(f"camera: expected positive image size and focal lengths, got {self!r}")
        if self.noise_coeff < 0.0 or self.depth_scale <= 0.0 or not 0.0 <= self.min_range_m < self.max_range_m:
            raise SimConfigError("camera: expected noise_coeff >= 0, depth_scale > 0, 0 <= min_range_m < max_range_m, "
                                 f"got {self.noise_coeff}, {self.depth_scale}, {self.min_range_m}, {self.max_range_m}")
        for disc in self.dropout_discs:
            if len(disc) != 4 or disc[2] < 0.0 or not 0.0 <= disc[3] <= 1.0:
                raise SimConfigError(f"camera.dropout_discs: expected (x, y, radius >= 0, 0 <= fill <= 1), "
                                     f"got {disc!r}")

    @property
    def intrinsics(self) -> Intrinsics:
        """Pinhole intrinsics, no distortion."""
        return Intrinsics(width=self.width, height=self.height, fx=self.fx, fy=self.fy,
                          ppx=(self.width - 1) / 2.0 if self.ppx is None else self.ppx,
                          ppy=(self.height - 1) / 2.0 if self.ppy is None else self.ppy)


def camera_rays(intrinsics: Intrinsics) -> np.ndarray:
    """Each pixel's ray in the optical frame scaled to unit depth, (u - cx) / fx, (v - cy) / fy, 1,
    shape (H, W, 3): a distance along it is the optical-axis depth z [m]."""
    v, u = np.indices((intrinsics.height, intrinsics.width), dtype=np.float64)
    return np.stack([(u - intrinsics.ppx) / intrinsics.fx, (v - intrinsics.ppy) / intrinsics.fy,
                     np.ones_like(u)], axis=-1)


class CameraMujoco:
    """Renders the camera site's view of a MuJoCo model into ``Frame`` s.

    Args:
        model: A model from ``build_model`` (any model with a floor plane at z = 0, a ``camera`` site
            and only boxes and capsules otherwise).
        config: The camera; defaults to ``SimCameraConfig()``.
        device: Warp device to render on (None: Warp's default).
    """

    def __init__(self, model: mujoco.MjModel, config: SimCameraConfig | None = None, *, device: wp.DeviceLike = None):
        self.model = model
        self.config = config or SimCameraConfig()
        self.device = wp.get_device(device)
        self.intrinsics = self.config.intrinsics
        self._site = model.site(CAMERA_SITE).id
        self.camera_body = int(model.site_bodyid[self._site])
        """The body carrying the camera; its geoms are not rendered (the lens sits inside them)."""
        floor = model.geom(FLOOR_GEOM).id
        seen = [g for g in range(model.ngeom) if g != floor and model.geom_bodyid[g] != self.camera_body]
        for g in seen:
            if int(model.geom_type[g]) not in _RENDERED_TYPES:
                raise SimConfigError(f"camera: geom {model.geom(g).name!r} has type {model.geom_type[g]}; "
                                     "expected a box or capsule")
        self.geom_ids = np.array(seen, dtype=int)
        """Ids of the geoms rendered besides the floor, shape (G,)."""
        kinds = np.array([int(_RENDERED_TYPES[int(model.geom_type[g])]) for g in seen], dtype=np.int32)
        colors = (model.geom_rgba[self.geom_ids, :3] * 255.0).astype(np.float32).reshape(-1, 3)
        self._floor_color = wp.vec3(*(model.geom_rgba[floor, :3] * 255.0).astype(np.float32))
        count = len(seen)
        self._geom_type = wp.array(kinds, dtype=wp.int32, device=self.device)
        self._geom_position = wp.zeros(count, dtype=wp.vec3, device=self.device)
        self._geom_rotation = wp.zeros(count, dtype=wp.mat33, device=self.device)
        self._geom_size = wp.array(model.geom_size[self.geom_ids].astype(np.float32).reshape(-1, 3), dtype=wp.vec3,
                                   device=self.device)
        self._geom_color = wp.array(colors, dtype=wp.vec3, device=self.device)
        discs = np.array(self.config.dropout_discs, dtype=np.float32).reshape(-1, 4)
        self._discs = wp.array(discs, dtype=wp.vec4, device=self.device)
        c = self.config
        self._depth = wp.empty((c.height, c.width), dtype=wp.uint16, device=self.device)
        self._color = wp.empty((c.height, c.width, 3), dtype=wp.uint8, device=self.device)

    def pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """world_T_camera now: rotation world <- optical frame, shape (3, 3), and position [m], shape (3,)."""
        return data.site_xmat[self._site].reshape(3, 3).copy(), data.site_xpos[self._site].copy()

    def render(self, data: mujoco.MjData, *, index: int, t: float, accel: np.ndarray) -> Frame:
        """The frame the camera sees in ``data``'s state (geom poses as of the last step or forward).

        Args:
            data: The simulation state.
            index: Frame number; it also picks the noise seed.
            t: Capture time [s].
            accel: The camera's accelerometer [m/s^2] in the optical frame, shape (3,)
                (``ExoInterfaceMujoco.camera_accel``).

        Returns:
            Depth, colour, intrinsics, accelerometer and the true pose (``extras["pose_source"]`` says so).
        """
        self._geom_position.assign(data.geom_xpos[self.geom_ids].astype(np.float32).reshape(-1, 3))
        self._geom_rotation.assign(data.geom_xmat[self.geom_ids].astype(np.float32).reshape(-1, 3, 3))
        rotation, position = self.pose(data)
        c, k = self.config, self.intrinsics
        render_scene(
            self._geom_type, self._geom_position, self._geom_rotation, self._geom_size, self._geom_color,
            wp.vec4(k.fx, k.fy, k.ppx, k.ppy), wp.mat33(*rotation.astype(np.float32).ravel()),
            wp.vec3(*position.astype(np.float32)), shape=(c.height, c.width), floor_color=self._floor_color,
            dropout_discs=self._discs, dropout_noise=c.dropout_noise_m, noise_coeff=c.noise_coeff,
            depth_scale=c.depth_scale, min_range=c.min_range_m, max_range=c.max_range_m,
            seed=c.seed * 100003 + index, depth_out=self._depth, color_out=self._color,
        )
        return Frame(index=index, t=t, depth=self._depth.numpy().copy(), depth_scale=c.depth_scale, intrinsics=k,
                     color=self._color.numpy().copy(), accel=accel,
                     pose=Pose(position=position, orientation_wxyz=quaternion_wxyz_from_matrix(rotation)),
                     extras={"accel_source": "mujoco_accelerometer", "pose_source": "simulation_ground_truth"})

    def mujoco_depth(self, data: mujoco.MjData, *, max_range_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's own depth image of the same view (``mj_multiRay`` per pixel, no OpenGL), for checks.

        Returns:
            (depth, geom): optical-axis depth [m], shape (H, W), float64, NaN where no geom lies within
            ``max_range_m`` (default: the camera's), and the geom id each pixel sees, shape (H, W), -1
            for none. Noise, rounding and the minimum range are not applied.
        """
        rotation, position = self.pose(data)
        rays = (camera_rays(self.intrinsics) @ rotation.T).reshape(-1, 3)
        count = rays.shape[0]
        geom_hit = np.empty(count, dtype=np.int32)
        distance = np.empty(count, dtype=np.float64)
        cutoff = self.config.max_range_m if max_range_m is None else max_range_m
        # rays scaled to unit optical depth: MuJoCo's distance along them (pnt + dist * vec) is z itself
        mujoco.mj_multiRay(self.model, data, position, rays.ravel(), None, 1, self.camera_body, geom_hit, distance,
                           None, count, 10.0 * cutoff)
        seen = (geom_hit >= 0) & (distance >= 0.0) & (distance < cutoff)
        shape = (self.intrinsics.height, self.intrinsics.width)
        return np.where(seen, distance, np.nan).reshape(shape), np.where(seen, geom_hit, -1).reshape(shape)
