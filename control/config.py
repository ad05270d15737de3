"""Every setting of the gait controller: one frozen dataclass per topic, gathered in ``ExoConfig``.

Angles are radians, lengths metres, masses kilograms, torques N·m (SPEC section 1). Defaults and where
they come from:

* Segment lengths, masses, centres of mass and radii of gyration: de Leva (1996), "Adjustments to
  Zatsiorsky-Seluyanov's segment inertia parameters", J. Biomech. 29(9), Table 4 (males), for a
  75 kg, 1.75 m user; ankle height from Winter (2009), "Biomechanics and Motor Control of Human
  Movement", 4th ed., Fig. 4.1 (0.039 x stature). Use ``LegConfig.from_anthropometry`` for a user.
* Exoskeleton link masses (added to the person's segments, centred on the segment): assumptions for a
  powered hip-knee orthosis; replace them with the vendor's CAD values.
* Joint limits: the exoskeleton's sagittal motion range in Table 2 of PMC10918848 (hip -30 deg to
  115 deg, knee 0 deg to 100 deg flexion). Torque limits are assumptions; take them from the actuator's
  data sheet.
* Terminal gait angles for eq. (3) at mu = 1: able-bodied initial contact (Winter 2009: about 30 deg
  hip flexion, 10 deg opposite hip extension) reduced to an exoskeleton's slower, shorter gait.
* Crossing distance, buffers and margins: the paper's scheme; the perception error is this project's
  measured worst case of about 1 cm (the paper's was 3.2 cm).
"""

import math
from dataclasses import dataclass, field, fields

from .errors import ConfigError

SIDES = ("left", "right")

# de Leva (1996) Table 4, males: segment length / stature, mass / body mass, centre of mass from the
# proximal end (foot: from the heel) / segment length, sagittal radius of gyration / segment length.
_DE_LEVA = {
    "thigh": (0.4222 / 1.741, 0.1416, 0.4095, 0.329),
    "shank": (0.4340 / 1.741, 0.0433, 0.4459, 0.255),
    "foot": (0.2581 / 1.741, 0.0137, 0.4415, 0.257),
}
_WINTER_ANKLE_HEIGHT = 0.039  # ankle axis above the sole / stature (Winter 2009, Fig. 4.1)


def _check(prefix: str, config, checks: list[tuple[str, bool]]) -> None:
    for name, ok in checks:
        if not ok:
            raise ConfigError(f"{prefix}.{name}: out of range, got {getattr(config, name)!r}")


def _combined(mass_a: float, com_a: float, inertia_a: float, mass_b: float, com_b: float, inertia_b: float):
    """Mass [kg], centre-of-mass distance [m] and inertia about that centre [kg·m²] of two point-aligned
    bodies on one segment axis (parallel-axis theorem)."""
    mass = mass_a + mass_b
    com = (mass_a * com_a + mass_b * com_b) / mass
    inertia = inertia_a + mass_a * (com_a - com) ** 2 + inertia_b + mass_b * (com_b - com) ** 2
    return mass, com, inertia


def _anthropometry(body_mass_kg: float, stature_m: float, exo_thigh_mass_kg: float, exo_shank_mass_kg: float,
                   exo_foot_mass_kg: float, ankle_to_heel_m: float) -> dict:
    """``LegConfig`` fields for a user from de Leva (1996), each exoskeleton link a uniform rod along
    its segment (the foot plate a point at the foot's centre of mass)."""
    if body_mass_kg <= 0.0 or stature_m <= 0.0:
        raise ConfigError(f"leg: expected body mass and stature > 0, got {body_mass_kg} kg, {stature_m} m")
    out = {}
    for segment, exo_mass in (("thigh", exo_thigh_mass_kg), ("shank", exo_shank_mass_kg)):
        length_ratio, mass_ratio, com_ratio, gyration_ratio = _DE_LEVA[segment]
        length = length_ratio * stature_m
        mass = mass_ratio * body_mass_kg
        total = _combined(mass, com_ratio * length, mass * (gyration_ratio * length) ** 2,
                          exo_mass, 0.5 * length, exo_mass * length**2 / 12.0)
        out[f"{segment}_length_m"] = length
        out[f"{segment}_mass_kg"], out[f"{segment}_com_m"], out[f"{segment}_inertia_kgm2"] = total
    length_ratio, mass_ratio, com_ratio, gyration_ratio = _DE_LEVA["foot"]
    foot_length = length_ratio * stature_m
    foot_mass = mass_ratio * body_mass_kg + exo_foot_mass_kg
    out.update(foot_length_m=foot_length, ankle_height_m=_WINTER_ANKLE_HEIGHT * stature_m,
               ankle_to_heel_m=ankle_to_heel_m, foot_mass_kg=foot_mass,
               foot_com_forward_m=com_ratio * foot_length - ankle_to_heel_m,
               foot_com_down_m=0.5 * _WINTER_ANKLE_HEIGHT * stature_m,
               foot_inertia_kgm2=foot_mass * (gyration_ratio * foot_length) ** 2)
    return out


# A 75 kg, 1.75 m male with a 2.0 kg thigh link, 1.5 kg shank link and 0.5 kg foot plate (assumed).
_DEFAULT_LEG = _anthropometry(75.0, 1.75, 2.0, 1.5, 0.5, 0.06)


@dataclass(frozen=True, kw_only=True)
class LegConfig:
    """One leg (person plus exoskeleton) in the sagittal plane; both legs share it.

    Frames: x forward, z up. The hip angle is flexion from straight down (positive forward); the knee
    angle is flexion (positive bends the shank backward); the ankle is not actuated and holds the foot
    at right angles to the shank (a locked ankle-foot orthosis). Defaults: de Leva (1996) for a 75 kg,
    1.75 m male plus the assumed exoskeleton links; ``from_anthropometry`` scales them to a user.
    """

    thigh_length_m: float = _DEFAULT_LEG["thigh_length_m"]
    """Hip axis to knee axis [m]."""
    shank_length_m: float = _DEFAULT_LEG["shank_length_m"]
    """Knee axis to ankle axis [m]."""
    foot_length_m: float = _DEFAULT_LEG["foot_length_m"]
    """Heel to toe tip [m]."""
    ankle_height_m: float = _DEFAULT_LEG["ankle_height_m"]
    """Ankle axis above the sole [m]."""
    ankle_to_heel_m: float = _DEFAULT_LEG["ankle_to_heel_m"]
    """Heel behind the ankle axis along the sole [m] (assumption for an adult shoe; measure it)."""
    thigh_mass_kg: float = _DEFAULT_LEG["thigh_mass_kg"]
    """Thigh plus exoskeleton thigh link [kg]."""
    thigh_com_m: float = _DEFAULT_LEG["thigh_com_m"]
    """Thigh centre of mass from the hip axis along the thigh [m]."""
    thigh_inertia_kgm2: float = _DEFAULT_LEG["thigh_inertia_kgm2"]
    """Thigh moment of inertia about its centre of mass, sagittal axis [kg·m²]."""
    shank_mass_kg: float = _DEFAULT_LEG["shank_mass_kg"]
    """Shank plus exoskeleton shank link [kg]."""
    shank_com_m: float = _DEFAULT_LEG["shank_com_m"]
    """Shank centre of mass from the knee axis along the shank [m]."""
    shank_inertia_kgm2: float = _DEFAULT_LEG["shank_inertia_kgm2"]
    """Shank moment of inertia about its centre of mass [kg·m²]."""
    foot_mass_kg: float = _DEFAULT_LEG["foot_mass_kg"]
    """Foot plus shoe and foot plate [kg]."""
    foot_com_forward_m: float = _DEFAULT_LEG["foot_com_forward_m"]
    """Foot centre of mass ahead of the ankle axis, along the sole [m]."""
    foot_com_down_m: float = _DEFAULT_LEG["foot_com_down_m"]
    """Foot centre of mass below the ankle axis, at right angles to the sole [m]."""
    foot_inertia_kgm2: float = _DEFAULT_LEG["foot_inertia_kgm2"]
    """Foot moment of inertia about its centre of mass [kg·m²]."""

    @staticmethod
    def from_anthropometry(body_mass_kg: float, stature_m: float, *, exo_thigh_mass_kg: float = 2.0,
                           exo_shank_mass_kg: float = 1.5, exo_foot_mass_kg: float = 0.5,
                           ankle_to_heel_m: float = 0.06) -> "LegConfig":
        """A leg scaled from de Leva (1996) for a user, plus exoskeleton links.

        Args:
            body_mass_kg: The user's body mass [kg].
            stature_m: The user's standing height [m].
            exo_thigh_mass_kg: Exoskeleton thigh link [kg] (assumption; take the vendor's value).
            exo_shank_mass_kg: Exoskeleton shank link [kg].
            exo_foot_mass_kg: Foot plate and shoe [kg].
            ankle_to_heel_m: Heel behind the ankle axis [m].
        """
        return LegConfig(**_anthropometry(body_mass_kg, stature_m, exo_thigh_mass_kg, exo_shank_mass_kg,
                                          exo_foot_mass_kg, ankle_to_heel_m))

    @property
    def ankle_to_toe_m(self) -> float:
        """Toe tip ahead of the ankle axis along the sole [m]."""
        return self.foot_length_m - self.ankle_to_heel_m

    def __post_init__(self):
        positive = ("thigh_length_m", "shank_length_m", "foot_length_m", "ankle_height_m", "thigh_mass_kg",
                    "shank_mass_kg", "foot_mass_kg", "thigh_inertia_kgm2", "shank_inertia_kgm2", "foot_inertia_kgm2")
        _check("leg", self, [(name, getattr(self, name) > 0.0) for name in positive] + [
            ("ankle_to_heel_m", 0.0 <= self.ankle_to_heel_m < self.foot_length_m),
            ("thigh_com_m", 0.0 <= self.thigh_com_m <= self.thigh_length_m),
            ("shank_com_m", 0.0 <= self.shank_com_m <= self.shank_length_m),
            ("foot_com_down_m", self.foot_com_down_m >= 0.0)])


@dataclass(frozen=True, kw_only=True)
class JointLimits:
    """What the exoskeleton's joints and actuators allow (PMC10918848 Table 2 for the angles)."""

    hip_flexion_max_rad: float = math.radians(115.0)
    """Largest hip flexion [rad]."""
    hip_extension_max_rad: float = math.radians(30.0)
    """Largest hip extension, as a positive angle [rad]."""
    knee_flexion_max_rad: float = math.radians(100.0)
    """Largest knee flexion [rad]; the knee never hyperextends (flexion >= 0)."""
    hip_torque_max_nm: float = 80.0
    """Hip actuator torque limit [N·m] (assumption; the actuator data sheet's continuous torque)."""
    knee_torque_max_nm: float = 60.0
    """Knee actuator torque limit [N·m] (assumption)."""
    joint_rate_max_rad_s: float = 6.0
    """A measured joint rate above this is a joint fault [rad/s]."""

    def __post_init__(self):
        _check("limits", self, [(f.name, getattr(self, f.name) > 0.0) for f in fields(self)])


@dataclass(frozen=True, kw_only=True)
class GaitConfig:
    """The nominal gait: eq. (3)'s terminal angles at mu = 1 and the step timing.

    Eq. (3) angle signs: ``hip_swing_rad`` is the leading hip's flexion, ``hip_stance_rad`` the trailing
    hip's extension; ``knee_swing_rad`` is minus the leading knee's flexion, ``knee_stance_rad`` the
    trailing knee's flexion, so that mu·theta_hip + theta_knee is each shank's lean away from the other leg.
    """

    hip_swing_rad: float = math.radians(20.0)
    """Leading hip flexion at heel strike for mu = 1 [rad]."""
    hip_stance_rad: float = math.radians(10.0)
    """Trailing hip extension at heel strike for mu = 1 [rad]."""
    knee_swing_rad: float = math.radians(-5.0)
    """Minus the leading knee's flexion at heel strike [rad] (eq. 3's sign)."""
    knee_stance_rad: float = math.radians(10.0)
    """Trailing knee flexion at heel strike [rad]."""
    mu_min: float = 0.0
    """Smallest hip scaling; 0 brings the swing foot beside the stance foot."""
    max_step_length_m: float = 0.70
    """Longest step the controller takes, ankle to ankle [m] (perception's ``path.max_step_length_m``)."""
    step_duration_s: float = 1.0
    """Duration of a normal step [s]."""
    swing_hip_flexion_rad: float = math.radians(35.0)
    """Hip flexion at the lift pose of a normal step (35 % of it) [rad]."""
    swing_knee_flexion_rad: float = math.radians(75.0)
    """Knee flexion at the lift pose of a normal step [rad]. More than a healthy knee's 60 deg (Winter
    2009): with the passive ankle at right angles to the shank, a folded knee points the toe down, and
    only a higher lift keeps it off the floor (``step_trajectory``)."""
    reach_lift_m: float = 0.10
    """At the reach pose (70 % of a normal step) the swing ankle is this far above its heel-strike position
    [m]: the foot comes down onto its landing spot from above instead of sweeping low over the floor
    (or touching down early, long)."""
    landing_delay_s: float = 0.5
    """A step whose heel has not struck this long after its trajectory ended reaches for the floor [s]."""
    landing_knee_rate_rad_s: float = 0.35
    """Reaching for the floor, the stance knee flexes at this rate (the stance hip turning with it to keep
    the ankle below the same point), so the hips sink straight down until the hovering heel lands
    [rad/s]: eq. (3)'s terminal pose does not put both feet at one height (a long step's leading heel
    stays up to 4 cm above the floor while the stance leg holds its angles)."""
    landing_knee_max_rad: float = 0.35
    """The stance knee flexes at most this much further while reaching for the floor [rad]."""

    def __post_init__(self):
        _check("gait", self, [("hip_swing_rad", self.hip_swing_rad > 0.0),
                              ("hip_stance_rad", self.hip_stance_rad > 0.0),
                              ("knee_swing_rad", -math.pi / 2 < self.knee_swing_rad <= 0.0),
                              ("knee_stance_rad", 0.0 <= self.knee_stance_rad < math.pi / 2),
                              ("mu_min", 0.0 <= self.mu_min < 1.0), ("max_step_length_m", self.max_step_length_m > 0.0),
                              ("step_duration_s", self.step_duration_s > 0.0),
                              ("swing_hip_flexion_rad", self.swing_hip_flexion_rad >= 0.0),
                              ("swing_knee_flexion_rad", self.swing_knee_flexion_rad > 0.0),
                              ("reach_lift_m", self.reach_lift_m >= 0.0),
                              ("landing_delay_s", self.landing_delay_s >= 0.0),
                              ("landing_knee_rate_rad_s", self.landing_knee_rate_rad_s >= 0.0),
                              ("landing_knee_max_rad", 0.0 <= self.landing_knee_max_rad < math.pi / 2)])


@dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """How the approach is planned: where the crossing step may start and how much error to allow for."""

    crossing_distance_m: float = 0.15
    """d3: the crossing step starts once the leading toe is closer than this to the obstacle [m]."""
    safety_buffer_m: float = 0.02
    """The toe never gets closer than this to the obstacle's near edge [m]."""
    perception_error_m: float = 0.01
    """Worst-case error of the obstacle's distance [m] (this project measures about 1 cm; the paper 3.2 cm).
    The planner also uses 3 x the track's ``distance_sigma_m`` where that is larger."""
    affected_step_error_m: float = 0.01
    """Worst-case error of a step the exoskeleton drives [m]."""
    abled_step_error_m: float = 0.03
    """Typical deviation of the user's abled-leg step from its plan [m]; the planner aims that far
    inside the crossing window."""
    approach_distance_m: float = 3.0
    """An obstacle in the path closer than this starts the approach [m]."""
    max_perception_age_s: float = 0.3
    """A step query whose newest frame is older than this is stale [s]. The controller's threshold is the
    authority: it ignores the tracker's own "stale" reason (``tracking.stale_s``) and judges
    ``newest_observation_age_s`` against this."""
    turn_release_queries: int = 3
    """TURN gives way to APPROACH once this many fresh, trustworthy step queries in a row find the
    obstacle ahead measured, crossable and with free landing ground: one noisy frame must not force a
    permanent turn, nor may one lucky frame end it."""
    camera_ahead_of_hip_m: float = 0.0
    """Camera ahead of the hip axes along gait x [m]: the gait frame's origin lies below the camera."""
    merge_foot_lengths: float = 1.5
    """Obstacles ahead are crossed as one when the gap between them is less than this many foot lengths
    (paper eq. 1-2: no foot fits between them); pieces of one box that perception saw apart are merged
    the same way."""

    def __post_init__(self):
        _check("planner", self, [(f.name, getattr(self, f.name) >= 0.0) for f in fields(self)
                                 if f.name != "camera_ahead_of_hip_m"] + [
            ("crossing_distance_m", self.crossing_distance_m > self.safety_buffer_m + 2 * self.perception_error_m),
            ("max_perception_age_s", self.max_perception_age_s > 0.0),
            ("turn_release_queries", isinstance(self.turn_release_queries, int) and self.turn_release_queries >= 1)])


@dataclass(frozen=True, kw_only=True)
class CrossingConfig:
    """The crossing step: which leg goes first, the margins kept around the obstacle, the abled leg's role."""

    affected_side: str = "left"
    """The leg the exoskeleton drives and that crosses first: "left" or "right"."""
    abled_mode: str = "assist"
    """"assist": the exoskeleton tracks the abled leg's planned steps with reduced stiffness; "monitor":
    gravity compensation and damping only on the abled leg, plus the check that it landed beyond."""
    abled_assist_gain: float = 0.3
    """Fraction of the joint stiffness (P and I gains) used on the abled leg in "assist" mode."""
    clearance_margin_m: float = 0.05
    """Every point of the swing sole keeps at least this distance from the obstacle, so passes at least
    this far above its top [m]."""
    far_edge_margin_m: float = 0.05
    """The heel lands at least this far beyond the obstacle's far edge [m]."""
    max_clearance_m: float = 0.30
    """Highest obstacle top plus margin the swing may be asked to clear [m]."""
    crossing_duration_s: float = 1.6
    """Duration of a crossing step [s]; a swing that would move a joint faster than 85 % of the rate fault's
    limit takes 1.25 or 1.5 times as long (a box near the height limit)."""

    def __post_init__(self):
        if self.affected_side not in SIDES:
            raise ConfigError(f"crossing.affected_side: expected 'left' or 'right', got {self.affected_side!r}")
        if self.abled_mode not in ("assist", "monitor"):
            raise ConfigError(f"crossing.abled_mode: expected 'assist' or 'monitor', got {self.abled_mode!r}")
        _check("crossing", self, [("abled_assist_gain", 0.0 <= self.abled_assist_gain <= 1.0),
                                  ("clearance_margin_m", self.clearance_margin_m >= 0.0),
                                  ("far_edge_margin_m", self.far_edge_margin_m >= 0.0),
                                  ("max_clearance_m", self.max_clearance_m > 0.0),
                                  ("crossing_duration_s", self.crossing_duration_s > 0.0)])

    @property
    def abled_side(self) -> str:
        """The other leg, which the user drives."""
        return "right" if self.affected_side == "left" else "left"


@dataclass(frozen=True, kw_only=True)
class JointControlConfig:
    """PID plus gravity compensation for each joint; gains are (hip, knee), tuned on the simulated test
    stand (``ExoInterfaceSim``, the default leg): retune them on the exoskeleton."""

    kp_nm_per_rad: tuple[float, float] = (2000.0, 1200.0)
    """Proportional gains (hip, knee) [N·m/rad]."""
    ki_nm_per_rad_s: tuple[float, float] = (2000.0, 1200.0)
    """Integral gains (hip, knee) [N·m/(rad·s)]."""
    kd_nm_s_per_rad: tuple[float, float] = (120.0, 50.0)
    """Derivative gains on the rate error (hip, knee) [N·m·s/rad]."""
    integral_limit_nm: float = 20.0
    """The integral term's torque never exceeds this [N·m] (anti-windup clamp)."""
    control_period_s: float = 0.002
    """Period of the joint loop [s]."""

    def __post_init__(self):
        for name in ("kp_nm_per_rad", "ki_nm_per_rad_s", "kd_nm_s_per_rad"):
            value = getattr(self, name)
            if len(value) != 2 or min(value) < 0.0:
                raise ConfigError(f"joint_control.{name}: expected two gains >= 0 (hip, knee), got {value!r}")
        _check("joint_control", self, [("integral_limit_nm", self.integral_limit_nm >= 0.0),
                                       ("control_period_s", self.control_period_s > 0.0)])


@dataclass(frozen=True, kw_only=True)
class ExoConfig:
    """All the controller's settings."""

    leg: LegConfig = field(default_factory=LegConfig)
    """Segment geometry and masses."""
    limits: JointLimits = field(default_factory=JointLimits)
    """Joint ranges, torque limits, fault thresholds."""
    gait: GaitConfig = field(default_factory=GaitConfig)
    """Nominal gait and step timing."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """Approach planning."""
    crossing: CrossingConfig = field(default_factory=CrossingConfig)
    """The crossing step."""
    joint_control: JointControlConfig = field(default_factory=JointControlConfig)
    """Joint tracking."""

    def __post_init__(self):
        if self.gait.hip_swing_rad > self.limits.hip_flexion_max_rad or \
                self.gait.hip_stance_rad > self.limits.hip_extension_max_rad:
            raise ConfigError(f"gait: expected the mu = 1 hip angles within the joint limits, got {self.gait!r}")
