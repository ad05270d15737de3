"""The simulated exoskeleton as MuJoCo data: an MJCF string built from ``ExoConfig`` and a course.

World frame: x forward (the walking direction), y left, z up, the floor the plane z = 0. The pelvis
hangs in a guide: two slide joints (x forward, z up) driven by stiff position servos to a reference
the caller sets, no rotation and no sideways motion, so balance is not simulated (docs/sim.md). Each
leg is thigh, shank and foot on hinge joints about the lateral axis: hip and knee with torque motors,
the ankle a stiff spring (a passive ankle-foot orthosis) or welded. Geometry and masses come from
``LegConfig``; joint ranges and motor limits from ``JointLimits``. The abled leg's ankle is a servo that
keeps its sole level (the user's own ankle, as control assumes). Joint signs follow
``exocross.control.kinematics``: hip flexion swings the thigh forward (+x), knee flexion swings the
shank back, ankle dorsiflexion lifts the toe. Every body, geom, joint, site, actuator and sensor the
code looks up has a name (``model.geom("left_foot")``).
"""

from dataclasses import dataclass

import mujoco
import numpy as np

from exocross.control import ExoConfig, LegConfig
from exocross.pipeline.geometry import GRAVITY, quaternion_wxyz_from_matrix, world_from_camera

from .errors import SimConfigError

SIDES = ("left", "right")
CAMERA_SITE = "camera"
"""Name of the site at the depth camera's optical centre; its frame is the optical frame."""
CAMERA_ACCELEROMETER = "camera_accel"
"""Name of the accelerometer sensor on the camera site."""
PELVIS_BODY = "pelvis"
"""Name of the guided pelvis body, which carries the camera."""
FLOOR_GEOM = "floor"
"""Name of the floor plane geom."""
LEVEL_ANKLE_DAMPING_S = 0.05
"""Damping of the abled ankle's servo as a fraction of its stiffness [s]."""

# Contact filter bits: legs touch the world (floor, obstacles), never each other or the pelvis.
_WORLD_BITS = 'contype="1" conaffinity="2"'
_LEG_BITS = 'contype="2" conaffinity="1"'


@dataclass(frozen=True, kw_only=True)
class CourseBox:
    """A static obstacle box standing on the floor, axis aligned in the world frame."""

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
    """RGB albedo in 0..255 (the camera renders it)."""

    def __post_init__(self):
        if min(self.length, self.width, self.height) <= 0.0:
            raise SimConfigError(f"course box: expected positive length, width, height, got {self!r}")


@dataclass(frozen=True, kw_only=True)
class SimModelConfig:
    """What the simulated body adds to ``ExoConfig``: shapes, the camera mount, the guide, contact."""

    timestep_s: float = 0.001
    """Physics step [s]."""
    hip_half_width_m: float = 0.09
    """Each hip joint's distance from the body's midline [m]."""
    thigh_radius_m: float = 0.06
    """Radius of the thigh capsule (leg plus exoskeleton cuff) [m]."""
    shank_radius_m: float = 0.045
    """Radius of the shank capsule [m]."""
    foot_width_m: float = 0.10
    """Width of the foot box (shoe) [m]; its length and height are ``LegConfig``'s foot length and
    ankle height."""
    ankle_stiffness_nm_per_rad: float | None = 30.0
    """Spring of the passive ankle, holding the foot at right angles to the shank [N·m/rad]; None welds
    the foot to the shank (a locked ankle)."""
    ankle_damping_nm_s_per_rad: float = 3.0
    """Damping of the passive ankle [N·m·s/rad]."""
    ankle_range_rad: float = 0.35
    """The passive ankle's range either way from right angles [rad] (about 20 deg)."""
    abled_ankle_stiffness_nm_per_rad: float | None = 300.0
    """The abled leg's own ankle: a position servo of this stiffness keeps its sole level, as control's
    kinematics assume (``leg_points(sole_level=True)``) [N·m/rad]; None gives it the passive ankle too."""
    abled_ankle_range_rad: float = 1.3
    """The abled ankle's range either way from right angles [rad]: a level sole under a shank leaning
    by up to this much (a human ankle does less and lifts the hip instead; not modelled)."""
    joint_damping_nm_s_per_rad: float = 0.5
    """Viscous friction of the hip and knee drives [N·m·s/rad]."""
    pelvis_mass_kg: float = 12.0
    """Pelvis, trunk share carried by the guide, exoskeleton hip frame and camera [kg]."""
    guide_stiffness_n_per_m: float = 1.0e6
    """Stiffness of the pelvis guide's x and z servos [N/m]."""
    guide_damping_n_s_per_m: float = 2.0e4
    """Damping of the pelvis guide's servos [N·s/m]."""
    support_damping_n_s_per_m: float = 500.0
    """Vertical damping of the pelvis while the guide only carries part of the weight
    (``ExoInterfaceMujoco.set_weight_support``) [N·s/m]."""
    camera_height_m: float = 0.85
    """Camera centre above the floor with the legs straight and the soles flat [m]."""
    camera_pitch_deg: float = 55.0
    """Optical axis below the horizon [deg]."""
    camera_ahead_of_hip_m: float = 0.15
    """Camera ahead of the hip axes [m], on the front of the hip belt, clear of the thighs. The
    controller's ``PlannerConfig.camera_ahead_of_hip_m`` must say the same for its gait frame to match."""
    friction: float = 1.0
    """Sliding friction coefficient of every contact."""
    contact_time_constant_s: float = 0.005
    """MuJoCo ``solref`` time constant of contacts [s]: how soft the floor is (at least 2 physics steps)."""
    leg_color: tuple[float, float, float] = (70.0, 70.0, 80.0)
    """RGB albedo of thighs and shanks in 0..255."""
    foot_color: tuple[float, float, float] = (30.0, 30.0, 35.0)
    """RGB albedo of the shoes in 0..255."""
    floor_color: tuple[float, float, float] = (165.0, 155.0, 135.0)
    """RGB albedo of the floor in 0..255."""

    def __post_init__(self):
        positive = ("timestep_s", "hip_half_width_m", "thigh_radius_m", "shank_radius_m", "foot_width_m",
                    "pelvis_mass_kg", "guide_stiffness_n_per_m", "camera_height_m", "ankle_range_rad")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise SimConfigError(f"sim.{name}: expected > 0, got {getattr(self, name)!r}")
        if self.ankle_stiffness_nm_per_rad is not None and self.ankle_stiffness_nm_per_rad <= 0.0:
            raise SimConfigError(f"sim.ankle_stiffness_nm_per_rad: expected > 0 or None, got "
                                 f"{self.ankle_stiffness_nm_per_rad!r}")
        if min(self.ankle_damping_nm_s_per_rad, self.joint_damping_nm_s_per_rad, self.guide_damping_n_s_per_m,
               self.support_damping_n_s_per_m,
               self.friction) < 0.0:
            raise SimConfigError(f"sim: expected damping and friction >= 0, got {self!r}")
        if not -90.0 <= self.camera_pitch_deg <= 90.0:
            raise SimConfigError(f"sim.camera_pitch_deg: expected within [-90, 90], got {self.camera_pitch_deg!r}")
        if self.contact_time_constant_s < 2.0 * self.timestep_s:
            raise SimConfigError(f"sim.contact_time_constant_s: expected >= 2 physics steps "
                                 f"({2.0 * self.timestep_s} s), got {self.contact_time_constant_s!r}")


def standing_hip_height(leg: LegConfig) -> float:
    """Hip axes above the floor with the legs straight and the soles flat [m]."""
    return leg.thigh_length_m + leg.shank_length_m + leg.ankle_height_m


def camera_mount(exo: ExoConfig, config: SimModelConfig) -> tuple[np.ndarray, np.ndarray]:
    """The camera on the pelvis: position [m], shape (3,), and rotation pelvis <- optical frame,
    shape (3, 3). The pelvis frame is parallel to the world's (the guide does not rotate it)."""
    position = np.array([config.camera_ahead_of_hip_m, 0.0, config.camera_height_m - standing_hip_height(exo.leg)])
    return position, world_from_camera(np.radians(config.camera_pitch_deg))


def _vec(values) -> str:
    return " ".join(f"{float(v):.15g}" for v in values)


def _rgba(color: tuple[float, float, float]) -> str:
    return _vec([c / 255.0 for c in color] + [1.0])


def _inertial(pos, mass_kg: float, inertia_kgm2: float) -> str:
    # Only the sagittal (y) inertia matters to hinges about y; the other two only need to be valid.
    return f'<inertial pos="{_vec(pos)}" mass="{mass_kg:.15g}" diaginertia="{_vec([inertia_kgm2] * 3)}"/>'


def level_ankle(exo: ExoConfig, config: SimModelConfig, side: str) -> bool:
    """Whether ``side``'s ankle is the servo that keeps the sole level (the abled leg's own ankle)."""
    return side == exo.crossing.abled_side and config.abled_ankle_stiffness_nm_per_rad is not None


def _leg_xml(exo: ExoConfig, config: SimModelConfig, side: str) -> str:
    leg, limits = exo.leg, exo.limits
    lateral = config.hip_half_width_m if side == "left" else -config.hip_half_width_m
    joint_damping = f'damping="{config.joint_damping_nm_s_per_rad:.15g}"'
    if level_ankle(exo, config, side):
        ankle_joint = (f'<joint name="{side}_ankle" type="hinge" axis="0 -1 0" limited="true" '
                       f'range="{-config.abled_ankle_range_rad:.15g} {config.abled_ankle_range_rad:.15g}" '
                       f'damping="{config.ankle_damping_nm_s_per_rad:.15g}"/>')
    elif config.ankle_stiffness_nm_per_rad is None:
        ankle_joint = ""
    else:
        ankle_joint = (f'<joint name="{side}_ankle" type="hinge" axis="0 -1 0" limited="true" '
                       f'range="{-config.ankle_range_rad:.15g} {config.ankle_range_rad:.15g}" '
                       f'stiffness="{config.ankle_stiffness_nm_per_rad:.15g}" '
                       f'damping="{config.ankle_damping_nm_s_per_rad:.15g}"/>')
    foot_centre = (0.5 * (leg.ankle_to_toe_m - leg.ankle_to_heel_m), 0.0, -0.5 * leg.ankle_height_m)
    foot_half = (0.5 * leg.foot_length_m, 0.5 * config.foot_width_m, 0.5 * leg.ankle_height_m)
    return f"""
    <body name="{side}_thigh" pos="0 {lateral:.15g} 0">
      <joint name="{side}_hip" type="hinge" axis="0 -1 0" limited="true" {joint_damping}
             range="{-limits.hip_extension_max_rad:.15g} {limits.hip_flexion_max_rad:.15g}"/>
      {_inertial((0.0, 0.0, -leg.thigh_com_m), leg.thigh_mass_kg, leg.thigh_inertia_kgm2)}
      <geom name="{side}_thigh" type="capsule" fromto="0 0 0 0 0 {-leg.thigh_length_m:.15g}"
            size="{config.thigh_radius_m:.15g}" rgba="{_rgba(config.leg_color)}" {_LEG_BITS}/>
      <site name="{side}_hip" pos="0 0 0"/>
      <body name="{side}_shank" pos="0 0 {-leg.thigh_length_m:.15g}">
        <joint name="{side}_knee" type="hinge" axis="0 1 0" limited="true" {joint_damping}
               range="0 {limits.knee_flexion_max_rad:.15g}"/>
        {_inertial((0.0, 0.0, -leg.shank_com_m), leg.shank_mass_kg, leg.shank_inertia_kgm2)}
        <geom name="{side}_shank" type="capsule" fromto="0 0 0 0 0 {-leg.shank_length_m:.15g}"
              size="{config.shank_radius_m:.15g}" rgba="{_rgba(config.leg_color)}" {_LEG_BITS}/>
        <body name="{side}_foot" pos="0 0 {-leg.shank_length_m:.15g}">
          {ankle_joint}
          {_inertial((leg.foot_com_forward_m, 0.0, -leg.foot_com_down_m), leg.foot_mass_kg, leg.foot_inertia_kgm2)}
          <geom name="{side}_foot" type="box" pos="{_vec(foot_centre)}" size="{_vec(foot_half)}"
                rgba="{_rgba(config.foot_color)}" {_LEG_BITS}/>
          <site name="{side}_ankle" pos="0 0 0"/>
          <site name="{side}_heel" pos="{-leg.ankle_to_heel_m:.15g} 0 {-leg.ankle_height_m:.15g}"/>
          <site name="{side}_toe" pos="{leg.ankle_to_toe_m:.15g} 0 {-leg.ankle_height_m:.15g}"/>
        </body>
      </body>
    </body>"""


def build_mjcf(exo: ExoConfig, course: tuple[CourseBox, ...] | list[CourseBox] = (), *,
               config: SimModelConfig | None = None) -> str:
    """MJCF text of the exoskeleton standing at the world origin (legs straight, soles on the floor)
    and the course's obstacles.

    Args:
        exo: The controller's settings: segment geometry, masses, joint and torque limits, camera offset.
        course: Obstacle boxes; geom ``obstacle_<i>`` is ``course[i]``.
        config: The simulated body's own settings; defaults to ``SimModelConfig()``.

    Returns:
        The model as an MJCF string (``mujoco.MjModel.from_xml_string`` loads it).
    """
    config = config or SimModelConfig()
    hip_height = standing_hip_height(exo.leg)
    camera_position, camera_rotation = camera_mount(exo, config)
    limits = exo.limits
    obstacles = "".join(
        f'\n    <geom name="obstacle_{i}" type="box" pos="{_vec((b.x, b.y, 0.5 * b.height))}" '
        f'size="{_vec((0.5 * b.length, 0.5 * b.width, 0.5 * b.height))}" rgba="{_rgba(b.color)}" {_WORLD_BITS}/>'
        for i, b in enumerate(course))
    motors = "".join(
        f'\n    <motor name="{side}_{joint}_motor" joint="{side}_{joint}" ctrllimited="true" '
        f'ctrlrange="{-torque:.15g} {torque:.15g}"/>'
        for side in SIDES for joint, torque in (("hip", limits.hip_torque_max_nm), ("knee", limits.knee_torque_max_nm)))
    guide = f'kp="{config.guide_stiffness_n_per_m:.15g}" kv="{config.guide_damping_n_s_per_m:.15g}"'
    motors += "".join(
        f'\n    <position name="{side}_ankle_servo" joint="{side}_ankle" '
        f'kp="{config.abled_ankle_stiffness_nm_per_rad:.15g}" '
        f'kv="{LEVEL_ANKLE_DAMPING_S * config.abled_ankle_stiffness_nm_per_rad:.15g}"/>'
        for side in SIDES if level_ankle(exo, config, side))
    solref = f"{config.contact_time_constant_s:.15g} 1"
    legs = "".join(_leg_xml(exo, config, side) for side in SIDES)
    return f"""<mujoco model="exocross_exoskeleton">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{config.timestep_s:.15g}" gravity="0 0 {-GRAVITY:.15g}" integrator="implicitfast"/>
  <default>
    <geom friction="{config.friction:.15g} 0.005 0.0001" solref="{solref}"/>
  </default>
  <worldbody>
    <geom name="{FLOOR_GEOM}" type="plane" size="0 0 0.05" rgba="{_rgba(config.floor_color)}" {_WORLD_BITS}/>{obstacles}
    <body name="{PELVIS_BODY}" pos="0 0 {hip_height:.15g}">
      <joint name="pelvis_x" type="slide" axis="1 0 0"/>
      <joint name="pelvis_z" type="slide" axis="0 0 1"/>
      <inertial pos="0 0 0.1" mass="{config.pelvis_mass_kg:.15g}" diaginertia="0.2 0.2 0.2"/>
      <geom name="pelvis" type="box" pos="0 0 0.08" size="0.08 {config.hip_half_width_m + 0.04:.15g} 0.1"
            rgba="0.4 0.4 0.45 1" contype="0" conaffinity="0"/>
      <site name="{CAMERA_SITE}" pos="{_vec(camera_position)}"
            quat="{_vec(quaternion_wxyz_from_matrix(camera_rotation))}"/>{legs}
    </body>
  </worldbody>
  <actuator>
    <position name="pelvis_x_guide" joint="pelvis_x" {guide}/>
    <position name="pelvis_z_guide" joint="pelvis_z" {guide}/>{motors}
  </actuator>
  <sensor>
    <accelerometer name="{CAMERA_ACCELEROMETER}" site="{CAMERA_SITE}"/>
  </sensor>
</mujoco>
"""


def build_model(exo: ExoConfig, course: tuple[CourseBox, ...] | list[CourseBox] = (), *,
                config: SimModelConfig | None = None) -> mujoco.MjModel:
    """The compiled ``mujoco.MjModel`` of ``build_mjcf(exo, course, config=config)``."""
    return mujoco.MjModel.from_xml_string(build_mjcf(exo, course, config=config))


def obstacle_geom_ids(model: mujoco.MjModel, course_length: int) -> np.ndarray:
    """Geom ids of ``obstacle_0`` .. ``obstacle_<course_length - 1>``, shape (course_length,), int."""
    return np.array([model.geom(f"obstacle_{i}").id for i in range(course_length)], dtype=int)


def foot_geom_ids(model: mujoco.MjModel) -> np.ndarray:
    """Geom ids of the feet in ``SIDES`` order (left, right), shape (2,), int."""
    return np.array([model.geom(f"{side}_foot").id for side in SIDES], dtype=int)
