"""The MuJoCo exoskeleton behind control's ``ExoInterface``: joints, trunk IMU, torques or joint
targets, heel strikes; plus what only a simulator knows (the camera's pose and accelerometer, the
feet's clearance over the obstacles) and ``advance`` to step the physics."""

import math
from collections import deque

import mujoco
import numpy as np

from exocross.control import ExoConfig, ImuReading, JointReading, StepEvent
from exocross.control.joint_pid import JOINT_NAMES
from exocross.pipeline.frame import Pose
from exocross.pipeline.geometry import quaternion_wxyz_from_matrix

from .clearance import FootClearance, foot_clearance, worst_clearance
from .errors import SimConfigError
from .model import (CAMERA_ACCELEROMETER, CAMERA_SITE, PELVIS_BODY, SIDES, CourseBox, SimModelConfig, build_model,
                    LEVEL_ANKLE_DAMPING_S, foot_geom_ids, level_ankle, standing_hip_height)


_ACCEL_WINDOW_STEPS = 5  # physics steps between the three camera positions of camera_accel
_HOVER_SPEED_M_S = 0.02  # a sole within strike_tolerance_m moving slower than this has come to rest


class ExoInterfaceMujoco:
    """``ExoInterface`` on the MuJoCo model of ``build_model``.

    A heel strike (one ``StepEvent``) is a foot touching the floor or an obstacle (or its sole coming to
    rest within ``strike_tolerance_m`` of the floor) after at least ``min_swing_s`` without; its length is
    the stepping ankle's lead over the other ankle
    along the trunk's heading at that instant, its hip advance the stance ankle's lead over the hips at
    the previous strike (or ``reset``) minus its lead now.

    Args:
        exo: The exoskeleton's settings (the body is built from them).
        course: Obstacle boxes of the world.
        config: The simulated body's own settings; defaults to ``SimModelConfig()``.
        angles_rad: Initial joint angles [rad], shape (4,) in ``JOINT_NAMES`` order; default straight legs.
        pelvis_xz_m: Initial hip-axes position (x forward, z up) [m] in the world, also the guide's
            reference; default (0, the standing hip height).
        position_gains: (stiffness [N·m/rad], damping [N·m·s/rad]) of the emulated vendor position loop
            behind ``send_joint_targets`` (it adds MuJoCo's gravity and Coriolis torques).
        min_swing_s: A foot must have been in the air this long before its landing counts [s].
        strike_tolerance_m: A sole (heel or toe) at rest this close above the floor counts as on it [m]: the
            guided pelvis can neither drop nor tilt the last millimetres a body would, so a foot whose
            planned pose ends a few mm above the floor would otherwise never land.
    """

    def __init__(self, exo: ExoConfig, course: tuple[CourseBox, ...] | list[CourseBox] = (), *,
                 config: SimModelConfig | None = None, angles_rad: np.ndarray | None = None,
                 pelvis_xz_m: tuple[float, float] | None = None,
                 position_gains: tuple[float, float] = (600.0, 40.0), min_swing_s: float = 0.15,
                 strike_tolerance_m: float = 0.008):
        if min_swing_s <= 0.0 or min(position_gains) < 0.0 or strike_tolerance_m < 0.0:
            raise SimConfigError(f"exo: expected min_swing_s > 0 and gains >= 0, got {min_swing_s}, {position_gains}")
        self.exo = exo
        self.course = tuple(course)
        self.config = config or SimModelConfig()
        self.model = build_model(exo, self.course, config=self.config)
        self.data = mujoco.MjData(self.model)
        self.position_gains = position_gains
        self.min_swing_s = min_swing_s
        self.strike_tolerance_m = strike_tolerance_m
        self._qpos = np.array([self.model.joint(name).qposadr[0] for name in JOINT_NAMES])
        self._dofs = np.array([self.model.joint(name).dofadr[0] for name in JOINT_NAMES])
        self._motors = np.array([self.model.actuator(f"{name}_motor").id for name in JOINT_NAMES])
        self._guides = np.array([self.model.actuator(f"pelvis_{axis}_guide").id for axis in ("x", "z")])
        self._pelvis_qpos = np.array([self.model.joint(f"pelvis_{axis}").qposadr[0] for axis in ("x", "z")])
        self._pelvis_dofs = np.array([self.model.joint(f"pelvis_{axis}").dofadr[0] for axis in ("x", "z")])
        # per level-keeping ankle: its servo and the qpos addresses of its ankle, hip and knee
        self._level_ankles = [(self.model.actuator(f"{side}_ankle_servo").id,
                               *(self.model.joint(f"{side}_{joint}").qposadr[0] for joint in ("ankle", "hip", "knee")),
                               *(self.model.joint(f"{side}_{joint}").dofadr[0] for joint in ("hip", "knee")))
                              for side in SIDES if level_ankle(exo, self.config, side)]
        self._hip_height = standing_hip_height(exo.leg)
        self._feet = foot_geom_ids(self.model)
        self._world_geoms = np.flatnonzero(self.model.geom_bodyid == 0)
        self._pelvis = self.model.body(PELVIS_BODY).id
        self._camera = self.model.site(CAMERA_SITE).id
        # looked up once: the heel-strike check reads the soles every physics step
        self._sole_sites = np.array([[self.model.site(f"{side}_{point}").id for point in ("heel", "toe")]
                                     for side in SIDES])
        self._ankle_sites = np.array([self.model.site(f"{side}_ankle").id for side in SIDES])
        # the thigh body's origin is the hip axis, the shank body's the knee axis
        self._hip_knee_bodies = np.array([[self.model.body(f"{side}_{part}").id for part in ("thigh", "shank")]
                                          for side in SIDES])
        self._weight_support: float | None = None
        self.reset(np.zeros(len(JOINT_NAMES)) if angles_rad is None else angles_rad,
                   (0.0, self._hip_height) if pelvis_xz_m is None else pelvis_xz_m)

    def reset(self, angles_rad: np.ndarray, pelvis_xz_m: tuple[float, float]) -> None:
        """Place the body at rest: joint angles [rad], shape (4,), and hip axes at (x, z) [m]; ankles
        at right angles, commands zero, no pending events, the clearance record restarted."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qpos] = np.asarray(angles_rad, dtype=float)
        self.data.qpos[self._pelvis_qpos] = self._pelvis_joint_values(pelvis_xz_m)
        self.data.ctrl[self._guides] = self._pelvis_joint_values(pelvis_xz_m)
        for servo, ankle, hip, knee, _, _ in self._level_ankles:
            self.data.qpos[ankle] = self.data.ctrl[servo] = self.data.qpos[knee] - self.data.qpos[hip]
        self.targets: tuple[np.ndarray, np.ndarray] | None = None
        self.torques_nm = np.zeros(len(JOINT_NAMES))
        mujoco.mj_forward(self.model, self.data)
        self.events: list[StepEvent] = []
        # a landing counts only after a swing seen from here: a body placed a hair above the floor
        # must not report a step when it settles
        self._airborne_s = {side: 0.0 for side in SIDES}
        self._previous_soles = self.sole_points()
        self._ankles_ahead_at_strike = self._ankles_ahead_of_hips()
        self._clearance = foot_clearance(self.model, self.data, len(self.course))
        self._camera_history: deque = deque(maxlen=2 * _ACCEL_WINDOW_STEPS + 1)
        self.set_weight_support(self._weight_support)

    @property
    def t(self) -> float:
        """Simulation time [s]."""
        return float(self.data.time)

    # ExoInterface

    def read_joints(self) -> JointReading:
        return JointReading(t=self.t, angles_rad=self.data.qpos[self._qpos].copy(),
                            rates_rad_s=self.data.qvel[self._dofs].copy())

    def read_imu(self) -> ImuReading:
        # z-y-x Euler angles of the pelvis: yaw about up, pitch about left (forward lean positive)
        r = self.data.xmat[self._pelvis].reshape(3, 3)
        return ImuReading(t=self.t, yaw_rad=math.atan2(r[1, 0], r[0, 0]),
                          pitch_rad=math.asin(-max(-1.0, min(1.0, r[2, 0]))),
                          roll_rad=math.atan2(r[2, 1], r[2, 2]))

    def send_torques(self, torques_nm: np.ndarray) -> None:
        """Command joint torques [N·m], shape (4,); MuJoCo clamps them to the motors' torque limits."""
        self.torques_nm = np.array(torques_nm, dtype=float)
        self.targets = None

    def send_joint_targets(self, angles_rad: np.ndarray, rates_rad_s: np.ndarray) -> None:
        self.targets = (np.array(angles_rad, dtype=float), np.array(rates_rad_s, dtype=float))

    def poll_step_events(self) -> tuple[StepEvent, ...]:
        events, self.events = tuple(self.events), []
        return events

    # the simulator's side

    def advance(self, duration_s: float) -> None:
        """Step the physics for ``duration_s`` [s] (at least one step) under the last command."""
        for _ in range(max(1, round(duration_s / self.config.timestep_s))):
            torques = self.torques_nm if self.targets is None else self._position_loop()
            self.data.ctrl[self._motors] = torques
            for servo, _, hip, knee, hip_dof, knee_dof in self._level_ankles:
                # foot pitch is hip - knee + ankle; the servo's damping acts on the ankle rate alone, so
                # the target leads by the rate the level sole needs (kp (target - q) + kv (rate - qd))
                rate = self.data.qvel[knee_dof] - self.data.qvel[hip_dof]
                self.data.ctrl[servo] = self.data.qpos[knee] - self.data.qpos[hip] + LEVEL_ANKLE_DAMPING_S * rate
            mujoco.mj_step(self.model, self.data)
            self._detect_heel_strikes()
            self._camera_history.append(self.data.site_xpos[self._camera].copy())
            self._clearance = worst_clearance(self._clearance, foot_clearance(self.model, self.data, len(self.course)))

    def set_user_torques(self, torques_nm: np.ndarray) -> None:
        """Joint torques of the user's own muscles [N·m], shape (4,) in ``JOINT_NAMES`` order, added to the
        motors' from now on (not limited by them)."""
        self.data.qfrc_applied[self._dofs] = torques_nm

    def set_weight_support(self, fraction: float | None) -> None:
        """How the guide holds the pelvis up. None (the default): a stiff servo to the reference height.
        A fraction in [0, 1): a constant lift of that fraction of the body's weight, damped by
        ``SimModelConfig.support_damping_n_s_per_m``, with no height reference, like a treadmill's
        body-weight support; the legs carry the
        rest, so the hips ride on the stance leg and a swing heel comes down until it meets the floor.
        Kept across ``reset``."""
        z = self._guides[1]
        self._weight_support = fraction
        if fraction is None:
            self.model.actuator_gainprm[z, 0] = self.config.guide_stiffness_n_per_m
            self.model.actuator_biasprm[z, 1:3] = (-self.config.guide_stiffness_n_per_m,
                                                   -self.config.guide_damping_n_s_per_m)
            self.data.qfrc_applied[self._pelvis_dofs[1]] = 0.0
            return
        if not 0.0 <= fraction < 1.0:
            raise SimConfigError(f"weight support: expected a fraction in [0, 1), got {fraction!r}")
        self.model.actuator_gainprm[z, 0] = self.model.actuator_biasprm[z, 1] = 0.0
        self.model.actuator_biasprm[z, 2] = -self.config.support_damping_n_s_per_m
        weight = float(self.model.body_subtreemass[self._pelvis]) * -float(self.model.opt.gravity[2])
        self.data.qfrc_applied[self._pelvis_dofs[1]] = fraction * weight

    def set_pelvis_reference(self, x_m: float, z_m: float) -> None:
        """Move the guide's reference: hip axes at x forward, z up [m] in the world (z unused while
        ``set_weight_support`` holds a fraction)."""
        self.data.ctrl[self._guides] = self._pelvis_joint_values((x_m, z_m))

    def pelvis_position(self) -> np.ndarray:
        """Midpoint of the hip axes in the world [m], shape (3,)."""
        return self.data.xpos[self._pelvis].copy()

    def camera_accel(self) -> np.ndarray:
        """The camera's accelerometer [m/s^2] in the depth optical frame, shape (3,): specific force as a
        RealSense IMU reports it (SPEC section 1; points up at rest): the camera site's acceleration
        5 ms ago (from its last 11 positions) less gravity, in the site's current frame."""
        history = self._camera_history
        if len(history) < _ACCEL_WINDOW_STEPS * 2 + 1:  # just after a reset: at rest
            return self.data.sensor(CAMERA_ACCELEROMETER).data.copy()
        # MuJoCo's accelerometer misses the guide's implicit damping (it read 10 m/s^2 backwards at a
        # steady 0.36 m/s), so the site's own path gives the acceleration: a second difference over
        # 2 x 5 physics steps, centred 5 steps ago
        newest, middle, oldest = history[-1], history[-1 - _ACCEL_WINDOW_STEPS], history[-1 - 2 * _ACCEL_WINDOW_STEPS]
        h = _ACCEL_WINDOW_STEPS * self.config.timestep_s
        world = (newest - 2.0 * middle + oldest) / (h * h) - self.model.opt.gravity
        return self.camera_rotation().T @ world

    def camera_rotation(self) -> np.ndarray:
        """Rotation world <- optical frame (x right, y down, z forward), shape (3, 3)."""
        return self.data.site_xmat[self._camera].reshape(3, 3).copy()

    def camera_position(self) -> np.ndarray:
        """Camera centre in the world [m], shape (3,)."""
        return self.data.site_xpos[self._camera].copy()

    def camera_pose(self) -> Pose:
        """world_T_camera of the depth camera, quaternion (w, x, y, z)."""
        return Pose(position=self.camera_position(),
                    orientation_wxyz=quaternion_wxyz_from_matrix(self.camera_rotation()))

    def clearance(self) -> FootClearance:
        """The feet's smallest clearance over each obstacle, and any foot-obstacle contact, since the last
        ``reset_clearance`` (or ``reset``)."""
        return self._clearance

    def reset_clearance(self) -> None:
        """Restart the clearance record from the current instant (e.g. at the start of each step)."""
        self._clearance = foot_clearance(self.model, self.data, len(self.course))

    def sole_points(self) -> np.ndarray:
        """Heel and toe of both feet in the world's x-z plane [m], shape (2, 2, 2): side (``SIDES``
        order), point (heel, toe), (x, z)."""
        return self.data.site_xpos[self._sole_sites][..., [0, 2]]

    def ankle_positions(self) -> dict[str, np.ndarray]:
        """Each ankle axis's centre in the world [m], shape (3,), by side."""
        return {side: self.data.site_xpos[site].copy() for side, site in zip(SIDES, self._ankle_sites)}

    def leg_axes(self) -> np.ndarray:
        """Hip, knee and ankle axis centres of both legs in the world [m], shape (2, 3, 3): side (``SIDES``
        order), joint (hip, knee, ankle), xyz."""
        hips_knees = self.data.xpos[self._hip_knee_bodies]
        ankles = self.data.site_xpos[self._ankle_sites][:, None, :]
        return np.concatenate([hips_knees, ankles], axis=1)

    def _pelvis_joint_values(self, pelvis_xz_m: tuple[float, float]) -> np.ndarray:
        # the slides measure from the body's build position (x = 0, standing hip height)
        return np.array([pelvis_xz_m[0], pelvis_xz_m[1] - self._hip_height])

    def _position_loop(self) -> np.ndarray:
        stiffness, damping = self.position_gains
        angles, rates = self.targets
        bias = self.data.qfrc_bias[self._dofs]
        return bias + stiffness * (angles - self.data.qpos[self._qpos]) + damping * (rates - self.data.qvel[self._dofs])

    def _feet_touching(self) -> dict[str, bool]:
        pairs = self.data.contact.geom[: self.data.ncon]
        world_a, world_b = np.isin(pairs[:, 0], self._world_geoms), np.isin(pairs[:, 1], self._world_geoms)
        soles = self.sole_points()
        speed = np.linalg.norm(soles - self._previous_soles, axis=-1).max(axis=1) / self.config.timestep_s
        self._previous_soles = soles
        # hovering: within the tolerance and at rest, not a sole skimming past the floor mid-swing
        hovering = (soles[:, :, 1].min(axis=1) < self.strike_tolerance_m) & (speed < _HOVER_SPEED_M_S)
        return {side: bool(np.any((pairs[:, 0] == foot) & world_b | (pairs[:, 1] == foot) & world_a))
                or bool(hovering[k]) for k, (side, foot) in enumerate(zip(SIDES, self._feet))}

    def _ankles_ahead_of_hips(self) -> dict[str, float]:
        """Each ankle's distance ahead of the hip axes along the trunk's heading [m]."""
        heading = self.read_imu().yaw_rad
        forward = np.array([math.cos(heading), math.sin(heading), 0.0])
        hips = self.pelvis_position()
        return {side: float(forward @ (ankle - hips)) for side, ankle in self.ankle_positions().items()}

    def _detect_heel_strikes(self) -> None:
        touching = self._feet_touching()
        for side in SIDES:
            if not touching[side]:
                self._airborne_s[side] += self.config.timestep_s
                continue
            if self._airborne_s[side] >= self.min_swing_s:
                ahead = self._ankles_ahead_of_hips()
                stance = "right" if side == "left" else "left"
                # the hip advance as an exoskeleton's encoders see it (control's definition): the stance
                # ankle's lead over the hips at the previous strike (or the reset) minus its lead now
                self.events.append(StepEvent(t=self.t, leg=side, heading_rad=self.read_imu().yaw_rad,
                                             step_length_m=ahead[side] - ahead[stance],
                                             hip_advance_m=self._ankles_ahead_at_strike[stance] - ahead[stance]))
                self._ankles_ahead_at_strike = ahead
            self._airborne_s[side] = 0.0
