"""Joint trajectories for hip and knee of both legs: monotone cubic splines through a step's key poses.

Between key poses each joint follows a cubic Hermite segment; the rates at the key poses follow
Fritsch and Carlson (1980): zero where the joint turns, a weighted harmonic mean of the neighbouring
slopes elsewhere, zero at both ends. Such a spline never overshoots: the reference stays within the
range of its key poses, so key poses inside the joint limits keep the whole step inside them (an
ordinary C2 spline overshoots a sharp knee lift by several degrees). Poses broadcast: a trajectory
may carry many candidate swings at once, which the crossing search tests in one pass.
"""

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicHermiteSpline

from .config import GaitConfig, LegConfig
from .joint_pid import leg_slice
from .kinematics import angles_for_ankle, ankle_ahead_of_hip, hip_for_ankle_ahead, leg_points, terminal_pose

_LIFT_TIME = 0.35  # fractions of a normal step: the lift and reach poses of step_trajectory
_REACH_TIME = 0.7
# Descent poses between the reach and heel strike, evenly in time: the knee on its way to extension, the
# hip where it keeps the ankle above its landing spot. A spline from the reach pose straight to heel strike
# swung the foot up to 2 cm ahead of where it lands, and in simulation the toe of an approach step came
# within 1.9 cm of the box it then landed 5.5 cm before.
_DESCENT_POSES = 2
_LEAVE_TIME = 0.15  # the extra pose of a step that leaves forward (step_trajectory's leave_forward)
_LEAVE_HIP_SHARE, _LEAVE_KNEE_SHARE = 0.6, 0.4


@dataclass(frozen=True)
class JointTrajectory:
    """Reference joint angles through key poses.

    Attributes:
        times_s: Key-pose times from the start of the step [s], shape (K,), increasing, first 0.
        poses: Joint angles at those times [rad], shape (K, ..., 4) in ``JOINT_NAMES`` order.
    """

    times_s: np.ndarray
    poses: np.ndarray

    def __post_init__(self):
        if self.times_s.ndim != 1 or self.poses.shape[0] != self.times_s.shape[0] or self.poses.shape[-1] != 4:
            raise ValueError(f"JointTrajectory: expected times (K,) and poses (K, ..., 4), "
                             f"got {self.times_s.shape} and {self.poses.shape}")
        object.__setattr__(self, "_spline", CubicHermiteSpline(self.times_s, self.poses,
                                                                _monotone_rates(self.times_s, self.poses)))

    @property
    def duration_s(self) -> float:
        """Time of the last key pose [s]."""
        return float(self.times_s[-1])

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Angles [rad] and rates [rad/s] at ``t_s`` (a float or shape (T,)), held at the ends.

        Returns:
            Two arrays of shape t_s.shape + poses.shape[1:], newly allocated.
        """
        t = np.clip(t_s, 0.0, self.duration_s)
        inside = (np.asarray(t_s) >= 0.0) & (np.asarray(t_s) <= self.duration_s)
        rates = self._spline(t, 1)
        rates = rates * np.reshape(inside, np.shape(inside) + (1,) * (rates.ndim - np.ndim(inside)))
        return self._spline(t), rates


def _monotone_rates(times_s: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Fritsch-Carlson rates at the key poses [rad/s], shape of ``poses``, zero at both ends."""
    spans = np.diff(times_s).reshape((-1,) + (1,) * (poses.ndim - 1))
    slopes = np.diff(poses, axis=0) / spans
    rates = np.zeros_like(poses)
    before, after = slopes[:-1], slopes[1:]
    weight_before, weight_after = 2 * spans[1:] + spans[:-1], spans[1:] + 2 * spans[:-1]
    same_sign = before * after > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        harmonic = (weight_before + weight_after) / (weight_before / before + weight_after / after)
    rates[1:-1] = np.where(same_sign, harmonic, 0.0)
    return rates


def step_end_pose(start: np.ndarray, swing_side: str, mu: float, gait: GaitConfig) -> np.ndarray:
    """Joint angles at heel strike of a step of ``swing_side`` scaled by ``mu`` [rad], shape (4,)."""
    lead_hip, lead_knee, trail_hip, trail_knee = terminal_pose(mu, gait)
    end = np.array(start, dtype=float)
    stance_side = "right" if swing_side == "left" else "left"
    end[leg_slice(swing_side)] = (lead_hip, lead_knee)
    end[leg_slice(stance_side)] = (trail_hip, trail_knee)
    return end


def step_trajectory(start: np.ndarray, swing_side: str, mu: float, gait: GaitConfig, leg: LegConfig, *,
                    duration_s: float | None = None, leave_forward: bool = False) -> JointTrajectory:
    """A normal step: from the measured pose through a lift and a reach pose to heel strike.

    Lift (at 35 %): the knee folds to ``gait.swing_knee_flexion_rad`` with the hip at
    ``gait.swing_hip_flexion_rad``. Reach (at 70 %): the ankle ``gait.reach_lift_m`` above its
    heel-strike position (``kinematics.angles_for_ankle``); two descent poses (at 80 and 90 %: the knee
    on its way to extension, the hip keeping the ankle above that spot) bring the foot straight down,
    never ahead of where it lands.
    The passive ankle holds the affected foot at right angles to the shank, so a knee folded while the
    thigh hangs points the toe at the floor; this order keeps the sole off the floor from a quarter of
    the step on, for every step length (tests/control/test_trajectory.py checks it with
    ``kinematics.leg_points``). The stance leg moves linearly from its start to its end pose.

    Args:
        start: Measured joint angles at the start [rad], shape (4,).
        swing_side: The leg that steps, "left" or "right".
        mu: Eq. (3)'s hip scaling for this step.
        gait: Terminal angles, swing poses, step duration.
        leg: Segment lengths (for the reach pose).
        duration_s: Step duration [s]; ``gait.step_duration_s`` when None.
        leave_forward: Add a pose at 15 % with the hip 60 % and the knee 40 % of their way to the lift
            pose, so the foot leaves forward: the first step after a crossing, whose trailing foot stands
            just beyond the obstacle. Knee first, as in a normal step, the shank swings back while the
            toe is still on the floor, and the heel rises backwards: in simulation it came within
            0.8 cm of the far face of a 14.5 cm box it had landed 4 cm beyond. The hip is held back
            where that pose would put the foot ahead of its landing spot (a shortest step).
    """
    start = np.asarray(start, dtype=float)
    end = step_end_pose(start, swing_side, mu, gait)
    hip, knee = leg_slice(swing_side).start, leg_slice(swing_side).start + 1
    lift = start + _LIFT_TIME * (end - start)
    lift[hip], lift[knee] = gait.swing_hip_flexion_rad, gait.swing_knee_flexion_rad
    reach = start + _REACH_TIME * (end - start)
    landing = leg_points(end[hip], end[knee], leg).ankle
    reach[hip], reach[knee] = angles_for_ankle(float(landing[0]), float(landing[1]) + gait.reach_lift_m, leg)
    descent_times = np.linspace(_REACH_TIME, 1.0, _DESCENT_POSES + 2)[1:-1]
    descent = []
    for time in descent_times:
        pose = start + time * (end - start)
        share = (time - _REACH_TIME) / (1.0 - _REACH_TIME)
        pose[knee] = reach[knee] + share * (end[knee] - reach[knee])
        pose[hip] = hip_for_ankle_ahead(float(landing[0]), pose[knee], leg)
        descent.append(pose)
    times, poses = [0.0, _LIFT_TIME, _REACH_TIME, *descent_times, 1.0], [start, lift, reach, *descent, end]
    if leave_forward:
        leave = start + _LEAVE_TIME * (end - start)
        leave[hip] = start[hip] + _LEAVE_HIP_SHARE * (lift[hip] - start[hip])
        leave[knee] = start[knee] + _LEAVE_KNEE_SHARE * (lift[knee] - start[knee])
        # nor ahead of where it lands: a shortest step from feet side by side swung the toe 4.5 cm past it
        stance = leg_slice("right" if swing_side == "left" else "left")
        hip_behind = float(ankle_ahead_of_hip(leave[stance.start], leave[stance.start + 1], leg)
                           - ankle_ahead_of_hip(end[stance.start], end[stance.start + 1], leg))
        leave[hip] = min(leave[hip], hip_for_ankle_ahead(float(landing[0]) + hip_behind, leave[knee], leg))
        times.insert(1, _LEAVE_TIME)
        poses.insert(1, leave)
    duration = gait.step_duration_s if duration_s is None else duration_s
    return JointTrajectory(np.array(times) * duration, np.stack(poses))
