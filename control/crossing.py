"""The crossing step: how long it must be and a hip-knee swing whose foot path clears the obstacle.

Geometry in the stance foot's frame: x forward from the stance ankle, z up from the ground, the
stance sole flat. The obstacle is a box from ``near`` to ``far`` along x, ``height`` tall. The hip
follows the stance leg; every point of the swing foot's sole (at right angles to the shank for the
affected leg's passive ankle, level for the abled leg's own ankle) keeps ``clearance_margin_m`` from
the box (so at least that much above its top), and the heel lands ``far_edge_margin_m`` beyond the
far edge, or that margin beyond the floor behind it that the camera has not seen (``hidden_m``).
"""

from dataclasses import dataclass

import numpy as np

from .config import ExoConfig
from .errors import OutOfReachError
from .joint_pid import leg_slice
from .kinematics import (angles_for_ankle, gait_step_length, hip_for_ankle_ahead, leg_points, mu_for_step_length,
                         step_length_range)
from .trajectory import JointTrajectory, step_end_pose

# Candidate lift poses of the swing leg (fractions of the joint range) and when it is reached.
_LIFT_HIP_FRACTIONS = np.linspace(0.25, 0.85, 13)
_LIFT_KNEE_FRACTIONS = np.linspace(0.5, 1.0, 11)
_RAISE_TIME = 0.2
_LIFT_TIMES = (0.4, 0.5)
_REACH_TIME = 0.8
_SAMPLE_COUNT = 80
_RATE_SHARE = 0.85  # planned joint rates stay under this share of JointLimits.joint_rate_max_rad_s
_DURATION_FACTORS = (1.0, 1.25, 1.5)  # a swing too fast for that at crossing_duration_s may take this much longer
_SOLE_POINTS = np.linspace(0.0, 1.0, 7)


@dataclass(frozen=True)
class CrossingPlan:
    """A feasible crossing step."""

    step_length_m: float
    """Ankle to ankle at heel strike [m]."""
    mu: float
    """Eq. (3)'s hip scaling for that step."""
    trajectory: JointTrajectory
    """Joint references for both legs, poses shape (K, 4)."""
    clearance_m: float
    """Least distance of the sole from the box over the whole swing [m]."""


def crossing_step_length(near_m: float, depth_m: float, config: ExoConfig, error_m: float,
                         hidden_m: float = 0.0) -> float:
    """Step length [m] that lands the heel ``far_edge_margin_m`` (plus the perception error) beyond the far
    edge of an obstacle ``depth_m`` long whose near edge lies ``near_m`` ahead of the stance ankle, and
    beyond ``hidden_m`` of floor behind that edge that no camera frame has seen
    (``ObstacleAhead.hidden_beyond_m``), where a low obstacle may lie unseen: its end gets the margin a
    far edge gets."""
    return near_m + depth_m + hidden_m + config.crossing.far_edge_margin_m + error_m + config.leg.ankle_to_heel_m


def _foot_heights(trajectory: JointTrajectory, swing_side: str, config: ExoConfig):
    """Sole points of the swing foot over the step, x and z each shape (T, candidates, P) [m], and the
    sampled joint angles [rad] and rates [rad/s], each (T, candidates, 4).

    The forward kinematics of ``kinematics.leg_points``, written out for the sole alone: the search
    evaluates some 80 x 143 x 7 points per lift time, and the general form's stacking took most of it.
    """
    leg = config.leg
    stance_side = "right" if swing_side == "left" else "left"
    q, qd = trajectory.sample(np.linspace(0.0, trajectory.duration_s, _SAMPLE_COUNT))
    # The candidates differ only in the swing leg: the stance leg (so the hip) is worked out once.
    stance_ankle = leg_points(q[:, 0, leg_slice(stance_side)][:, 0], q[:, 0, leg_slice(stance_side)][:, 1], leg).ankle
    hip_x, hip_z = -stance_ankle[:, 0, None, None], leg.ankle_height_m - stance_ankle[:, 1, None, None]
    hip, knee = q[..., leg_slice(swing_side).start, None], q[..., leg_slice(swing_side).start + 1, None]
    shank = hip - knee
    ankle_x = leg.thigh_length_m * np.sin(hip) + leg.shank_length_m * np.sin(shank)
    ankle_z = -leg.thigh_length_m * np.cos(hip) - leg.shank_length_m * np.cos(shank)
    along = _SOLE_POINTS * leg.foot_length_m - leg.ankle_to_heel_m  # sole points from below the ankle
    if swing_side != config.crossing.affected_side:  # the abled leg's own ankle keeps the sole level
        x = ankle_x + along
        z = np.broadcast_to(ankle_z - leg.ankle_height_m, x.shape)
    else:  # the passive ankle holds the sole at right angles to the shank
        cos_foot, sin_foot = np.cos(shank), np.sin(shank)
        x = ankle_x + leg.ankle_height_m * sin_foot + along * cos_foot
        z = ankle_z - leg.ankle_height_m * cos_foot + along * sin_foot
    return hip_x + x, hip_z + z, q, qd


def plan_crossing(start: np.ndarray, swing_side: str, near_m: float, depth_m: float, height_m: float,
                  config: ExoConfig, *, error_m: float = 0.0, height_error_m: float = 0.0,
                  hidden_m: float = 0.0) -> tuple[CrossingPlan | None, str]:
    """Choose the crossing step and the gentlest swing (least lift) that clears the obstacle.

    Args:
        start: Joint angles at the start of the step [rad], shape (4,).
        swing_side: The crossing leg.
        near_m: The obstacle's near edge ahead of the stance ankle [m]: the stance toe's gap plus
            ``leg.ankle_to_toe_m`` for the leading leg, negative for the trailing leg once the
            leading one is over.
        depth_m: The obstacle's extent along the walking direction [m].
        height_m: Its top above the ground [m].
        config: Geometry, limits, margins, crossing duration.
        error_m: Perception error of the obstacle's distances, added to the far-edge margin and to the
            clearance before and beyond the box [m].
        height_error_m: Perception error of its height, added to the clearance above it [m].
        hidden_m: Floor beyond the far edge that the camera has not seen [m]: the heel lands
            ``far_edge_margin_m`` beyond it (``crossing_step_length``).

    Returns:
        (plan, "") when crossable, else (None, the reason).
    """
    crossing, limits = config.crossing, config.limits
    top = height_m + crossing.clearance_margin_m + height_error_m
    if top > crossing.max_clearance_m:
        return None, f"too high: needs {top:.3f} m of clearance, at most {crossing.max_clearance_m:.3f} m"
    shortest_step = float(gait_step_length(config.gait.mu_min, config.leg, config.gait))
    step = max(crossing_step_length(near_m, depth_m, config, error_m, hidden_m), shortest_step)
    try:
        mu = mu_for_step_length(step, config.leg, config.gait, limits)
    except OutOfReachError as error:
        return None, f"too long: {error}"
    start = np.asarray(start, dtype=float)
    end = step_end_pose(start, swing_side, mu, config.gait)
    hip_index, knee_index = leg_slice(swing_side).start, leg_slice(swing_side).start + 1
    lift_hip, lift_knee = np.meshgrid(_LIFT_HIP_FRACTIONS * limits.hip_flexion_max_rad,
                                      _LIFT_KNEE_FRACTIONS * limits.knee_flexion_max_rad, indexing="ij")
    lift_hip, lift_knee = lift_hip.ravel(), lift_knee.ravel()
    best: CrossingPlan | None = None
    best_cost = np.inf
    duration = crossing.crossing_duration_s
    for lift_time in _LIFT_TIMES:
        times = np.array([0.0, _RAISE_TIME, lift_time, _REACH_TIME, 1.0])
        poses = np.broadcast_to(start + times[:, None] * (end - start), (lift_hip.size, 5, 4)).copy()
        poses = np.moveaxis(poses, 1, 0)  # (K, candidates, 4)
        # Raise: the knee folds first so the foot rises behind the obstacle before it moves forward.
        poses[1, :, hip_index] = start[hip_index] + 0.3 * (lift_hip - start[hip_index])
        poses[1, :, knee_index] = 0.8 * lift_knee
        poses[2, :, hip_index], poses[2, :, knee_index] = lift_hip, lift_knee
        # Reach: the thigh on its way to heel strike while the knee still holds the foot up.
        poses[3, :, hip_index] = 0.5 * (lift_hip + end[hip_index])
        poses[3, :, knee_index] = 0.35 * lift_knee
        trajectory = JointTrajectory(times * duration, poses)
        x, z, q, rates = _foot_heights(trajectory, swing_side, config)
        beside = np.maximum(np.maximum(near_m - x, x - (near_m + depth_m)), 0.0)
        # The margin is kept from the box grown by each error along its own axis; while the foot rises
        # from the floor (up to the raise pose) only its distance at the start, if that is less: a
        # trailing foot may stand nearer the box than the margin, and must not get nearer still.
        per_instant = np.hypot(np.maximum(beside - error_m, 0.0),
                               np.maximum(z - height_m - height_error_m, 0.0)).min(axis=2)
        required = np.full(_SAMPLE_COUNT, crossing.clearance_margin_m)
        rising = np.linspace(0.0, 1.0, _SAMPLE_COUNT) < _RAISE_TIME
        required[rising] = np.minimum(crossing.clearance_margin_m, per_instant[0].min())
        clearance_grown = (per_instant - required[:, None]).min(axis=0) + crossing.clearance_margin_m
        within_limits = ((q[..., hip_index] <= limits.hip_flexion_max_rad).all(axis=0)
                         & (q[..., knee_index] <= limits.knee_flexion_max_rad).all(axis=0)
                         & (q[..., knee_index] >= 0.0).all(axis=0))
        # The joint rates too (tracking overshoots a reference planned right up to the rate fault's
        # limit): a swing too fast at the nominal duration may take longer. Rates scale as 1 / duration.
        fastest = np.abs(rates[..., [hip_index, knee_index]]).max(axis=(0, 2))
        slowing = np.array(_DURATION_FACTORS)
        fits = fastest[:, None] / slowing[None, :] <= _RATE_SHARE * limits.joint_rate_max_rad_s
        factor = np.where(fits.any(axis=1), slowing[np.argmax(fits, axis=1)], np.inf)
        feasible = within_limits & (clearance_grown >= crossing.clearance_margin_m) & np.isfinite(factor)
        # the quickest crossing first, then the least lift
        cost = np.where(feasible, 10.0 * factor + lift_hip + 0.5 * lift_knee, np.inf)
        pick = int(np.argmin(cost))
        if cost[pick] < best_cost:
            best_cost = cost[pick]
            clearance = np.hypot(beside[:, pick], np.maximum(z[:, pick] - height_m, 0.0)).min()
            best = CrossingPlan(step_length_m=step, mu=mu, clearance_m=float(clearance),
                                trajectory=JointTrajectory(times * duration * factor[pick], poses[:, pick]))
    if best is None:
        return None, f"no swing within the joint limits clears {top:.3f} m over {depth_m:.3f} m"
    return best, ""


def landed_pose(pose: np.ndarray, swing_side: str, config: ExoConfig) -> np.ndarray:
    """The joint angles [rad], shape (4,), once a step that ended in ``pose`` has landed: the hips sunk
    straight down, the stance knee flexing (up to ``gait.landing_knee_max_rad``) under an unmoved stance
    ankle, until the swing foot's lowest sole point (heel or toe) reaches the floor below the stance sole,
    as the controller's ``Landing`` reaches for it. A long crossing step ends with the heel up to 2 cm in
    the air; landed, the stance knee is some 15 degrees more flexed (measured in the simulator), which is
    where the next swing starts from."""
    leg = config.leg
    landed = np.array(pose, dtype=float)
    swing, stance = leg_slice(swing_side), leg_slice("right" if swing_side == "left" else "left")
    foot = leg_points(landed[swing.start], landed[swing.start + 1], leg,
                      sole_level=swing_side != config.crossing.affected_side)
    ankle = leg_points(landed[stance.start], landed[stance.start + 1], leg).ankle
    hover = min(float(foot.heel[1]), float(foot.toe[1])) - (float(ankle[1]) - leg.ankle_height_m)
    if hover > 0.0:
        hip, knee = angles_for_ankle(float(ankle[0]), float(ankle[1]) + hover, leg)
        knee = min(knee, landed[stance.start + 1] + config.gait.landing_knee_max_rad)
        landed[stance] = hip_for_ankle_ahead(float(ankle[0]), knee, leg), knee
    return landed


def plan_abled_after(affected: CrossingPlan, near_m: float, depth_m: float, height_m: float, config: ExoConfig, *,
                     error_m: float = 0.0, height_error_m: float = 0.0,
                     hidden_m: float = 0.0) -> tuple[CrossingPlan | None, str]:
    """The abled leg's crossing swing from where ``affected``, the affected leg's crossing plan, lands
    (``landed_pose``), that step landing ``planner.affected_step_error_m`` long: asked before the affected leg
    sets off, so that no crossing starts that the second leg cannot finish (deep, tall boxes let the
    affected leg over and then found no abled swing from the landed pose: simulated users were left
    straddling them).

    Args:
        affected: The affected leg's crossing plan (``plan_crossing``).
        near_m: The obstacle's near edge ahead of the abled (stance) ankle at the start of ``affected`` [m].
        depth_m, height_m, config, error_m, height_error_m, hidden_m: As for ``plan_crossing``.

    Returns:
        (plan, "") when the abled leg can follow, else (None, the reason).
    """
    # The affected step landing long by its error (``planner.affected_step_error_m``): the stance that much
    # longer, the abled foot as far behind the box. Asked from the planned landing, a 26 cm deep box let the
    # affected leg over, which landed 4.5 mm long, and no abled swing was left (simulated trial 831 of
    # seed 2026). Past the longest step planned (``gait.max_step_length_m``) the stance is that step's,
    # the box still the whole error farther behind.
    side, leg, gait = config.crossing.affected_side, config.leg, config.gait
    step = affected.step_length_m + config.planner.affected_step_error_m
    mu = mu_for_step_length(min(step, step_length_range(leg, gait, config.limits)[1]), leg, gait, config.limits)
    start = landed_pose(step_end_pose(affected.trajectory.poses[0], side, mu, gait), side, config)
    plan, why = plan_crossing(start, config.crossing.abled_side, near_m - step, depth_m, height_m, config,
                              error_m=error_m, height_error_m=height_error_m, hidden_m=hidden_m)
    return plan, "" if plan is not None else f"the abled leg's swing after the affected one: {why}"


def plan_crossing_pair(start: np.ndarray, near_m: float, depth_m: float, height_m: float, config: ExoConfig, *,
                       error_m: float = 0.0, height_error_m: float = 0.0,
                       hidden_m: float = 0.0) -> tuple[CrossingPlan | None, str]:
    """The affected leg's crossing plan from ``start`` (``plan_crossing``, ``near_m`` ahead of the abled
    stance ankle) when the abled leg can follow it (``plan_abled_after``), both heels landing beyond
    ``hidden_m`` too.

    Returns:
        (the affected leg's plan, "") or (None, the reason of the swing that fails).
    """
    plan, why = plan_crossing(start, config.crossing.affected_side, near_m, depth_m, height_m, config,
                              error_m=error_m, height_error_m=height_error_m, hidden_m=hidden_m)
    if plan is None:
        return None, why
    follow, why = plan_abled_after(plan, near_m, depth_m, height_m, config, error_m=error_m,
                                   height_error_m=height_error_m, hidden_m=hidden_m)
    return (plan, "") if follow is not None else (None, why)
