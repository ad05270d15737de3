"""Sagittal leg kinematics and the step-length model, paper eq. (3), with its inverse.

Per leg: the hip angle is flexion from straight down, the knee angle flexion; x forward, z up, origin
at the hip axes. In stance the sole lies flat on the ground. In the air the affected leg's passive
ankle (a spring orthosis) holds the foot at right angles to the shank, while the abled leg's own ankle
keeps the sole level.
"""

import math
from dataclasses import dataclass

import numpy as np

from .config import GaitConfig, JointLimits, LegConfig
from .errors import OutOfReachError


def step_length(mu: float, thigh_m: float, shank_m: float, hip_swing: float, hip_stance: float, knee_swing: float,
                knee_stance: float) -> float:
    """Eq. (3): the step length, ankle to ankle along the walking direction at heel strike [m].

    SL = Lt (sin(mu th_sw) + sin(mu th_st)) + Ls (sin(mu th_sw + thk_sw) + sin(mu th_st + thk_st)).

    Args:
        mu: Scaling of the terminal hip angles (1 for the nominal gait).
        thigh_m: Thigh length Lt [m].
        shank_m: Shank length Ls [m].
        hip_swing: Leading hip flexion at mu = 1 [rad].
        hip_stance: Trailing hip extension at mu = 1, positive [rad].
        knee_swing: Knee term of the leading leg [rad]: minus its knee flexion, so that
            mu·hip_swing + knee_swing is the leading shank's forward lean.
        knee_stance: Trailing knee flexion [rad]; mu·hip_stance + knee_stance is the trailing shank's
            backward lean.

    Returns:
        The step length [m]; works on NumPy arrays element-wise as well.
    """
    return (thigh_m * (np.sin(mu * hip_swing) + np.sin(mu * hip_stance))
            + shank_m * (np.sin(mu * hip_swing + knee_swing) + np.sin(mu * hip_stance + knee_stance)))


def gait_step_length(mu, leg: LegConfig, gait: GaitConfig):
    """Eq. (3) for this leg and gait [m]; ``mu`` a float or an array."""
    return step_length(mu, leg.thigh_length_m, leg.shank_length_m, gait.hip_swing_rad, gait.hip_stance_rad,
                       gait.knee_swing_rad, gait.knee_stance_rad)


def mu_max(gait: GaitConfig, limits: JointLimits) -> float:
    """Largest mu the hip limits allow, also kept below a shank lean of 90° where eq. (3) turns back."""
    lean_limit = min((math.pi / 2 - gait.knee_swing_rad) / gait.hip_swing_rad,
                     (math.pi / 2 - gait.knee_stance_rad) / gait.hip_stance_rad)
    return min(limits.hip_flexion_max_rad / gait.hip_swing_rad, limits.hip_extension_max_rad / gait.hip_stance_rad,
               lean_limit)


def step_length_range(leg: LegConfig, gait: GaitConfig, limits: JointLimits) -> tuple[float, float]:
    """Shortest and longest step [m] the joint limits and ``gait.max_step_length_m`` allow."""
    longest = min(float(gait_step_length(mu_max(gait, limits), leg, gait)), gait.max_step_length_m)
    return float(gait_step_length(gait.mu_min, leg, gait)), longest


def mu_for_step_length(step_length_m: float, leg: LegConfig, gait: GaitConfig, limits: JointLimits) -> float:
    """Invert eq. (3): the mu that gives ``step_length_m``.

    Eq. (3) rises monotonically in mu up to ``mu_max`` (each shank's lean stays below 90°), so a
    bisection finds the one solution to 1e-9 of mu.

    Raises:
        OutOfReachError: the step is shorter than mu_min gives, or longer than the joint limits or
            ``gait.max_step_length_m`` allow; the message gives the reachable range.
    """
    shortest, longest = step_length_range(leg, gait, limits)
    if not shortest <= step_length_m <= longest:
        raise OutOfReachError(f"step length: expected {shortest:.3f} to {longest:.3f} m within the joint limits, "
                              f"got {step_length_m:.3f} m (out of reach)")
    low, high = gait.mu_min, mu_max(gait, limits)
    while high - low > 1e-9:
        middle = 0.5 * (low + high)
        if gait_step_length(middle, leg, gait) < step_length_m:
            low = middle
        else:
            high = middle
    return 0.5 * (low + high)


def terminal_pose(mu: float, gait: GaitConfig) -> tuple[float, float, float, float]:
    """Joint angles at heel strike for a step scaled by ``mu``: (lead hip, lead knee, trail hip, trail knee)
    in this module's convention [rad] (hip flexion, knee flexion)."""
    return mu * gait.hip_swing_rad, -gait.knee_swing_rad, -mu * gait.hip_stance_rad, gait.knee_stance_rad


@dataclass(frozen=True)
class LegPoints:
    """Points of one leg relative to its hip axis, each shape (..., 2) as (x forward, z up) [m]."""

    knee: np.ndarray
    ankle: np.ndarray
    heel: np.ndarray
    """Back of the sole."""
    toe: np.ndarray
    """Front of the sole."""


def leg_points(hip, knee, leg: LegConfig, *, sole_level: bool = False) -> LegPoints:
    """Forward kinematics of one leg in the air.

    Args:
        hip: Hip flexion [rad], any shape (...).
        knee: Knee flexion [rad], the same shape.
        leg: Segment lengths.
        sole_level: Keep the sole level (a working ankle, the abled leg's) instead of at right angles to
            the shank (the affected leg's passive ankle).
    """
    hip, knee = np.asarray(hip, dtype=float), np.asarray(knee, dtype=float)
    shank_angle = hip - knee
    foot_angle = np.zeros_like(shank_angle) if sole_level else shank_angle
    thigh_dir = np.stack([np.sin(hip), -np.cos(hip)], axis=-1)
    shank_dir = np.stack([np.sin(shank_angle), -np.cos(shank_angle)], axis=-1)
    sole_dir = np.stack([np.cos(foot_angle), np.sin(foot_angle)], axis=-1)
    knee_point = leg.thigh_length_m * thigh_dir
    ankle = knee_point + leg.shank_length_m * shank_dir
    sole_centre = ankle + leg.ankle_height_m * np.stack([np.sin(foot_angle), -np.cos(foot_angle)], axis=-1)
    return LegPoints(knee=knee_point, ankle=ankle, heel=sole_centre - leg.ankle_to_heel_m * sole_dir,
                     toe=sole_centre + leg.ankle_to_toe_m * sole_dir)


def angles_for_ankle(x_m: float, z_m: float, leg: LegConfig) -> tuple[float, float]:
    """Inverse kinematics: the hip and knee flexion [rad] that put the ankle at (x forward, z up) [m] from
    the hip axes, knee flexed (never hyperextended); a point out of reach gives the straight leg
    pointing at it."""
    thigh, shank = leg.thigh_length_m, leg.shank_length_m
    squared = x_m * x_m + z_m * z_m
    knee = math.acos(min(max((squared - thigh * thigh - shank * shank) / (2.0 * thigh * shank), -1.0), 1.0))
    # the thigh leans forward of the hip-ankle line by the angle the folded knee opens
    return math.atan2(x_m, -z_m) + math.atan2(shank * math.sin(knee), thigh + shank * math.cos(knee)), knee


def hip_for_ankle_ahead(x_m: float, knee_rad: float, leg: LegConfig) -> float:
    """The hip flexion [rad] that puts the ankle ``x_m`` ahead of the hip axes with the knee flexed
    ``knee_rad``: ``ankle_ahead_of_hip`` solved for the hip (clamped where x is out of reach)."""
    # thigh sin(h) + shank sin(h - k) = a sin(h) - b cos(h) = r sin(h - phi)
    a, b = leg.thigh_length_m + leg.shank_length_m * math.cos(knee_rad), leg.shank_length_m * math.sin(knee_rad)
    r = math.hypot(a, b)
    return math.atan2(b, a) + math.asin(min(max(x_m / r, -1.0), 1.0))


def ankle_ahead_of_hip(hip, knee, leg: LegConfig):
    """Ankle axis ahead of the hip axes along x [m] (shape of ``hip``)."""
    return leg.thigh_length_m * np.sin(hip) + leg.shank_length_m * np.sin(np.asarray(hip) - knee)


def toe_ahead_of_hip(hip, knee, leg: LegConfig):
    """Toe tip ahead of the hip axes along x with the sole flat on the ground [m] (shape of ``hip``)."""
    return ankle_ahead_of_hip(hip, knee, leg) + leg.ankle_to_toe_m
