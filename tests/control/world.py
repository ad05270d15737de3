"""A walk along a line for the controller tests: obstacles as boxes, the step query a tracker would
answer, and the simulated exoskeleton carried forward by its own step events."""

from dataclasses import dataclass, replace

import numpy as np

from exocross.control import ExoConfig, ObstacleAhead, StepQuery
from exocross.control.joint_pid import leg_slice
from exocross.control.kinematics import ankle_ahead_of_hip


@dataclass(frozen=True)
class Box:
    """An obstacle on the walking line [m]."""

    near_m: float
    far_m: float
    height_m: float
    crossable: bool = True
    measured: bool = True


def obstacle(box: Box, camera_x_m: float, *, id: int = 1, noise_m: float = 0.0, sigma_m: float = 0.003,
             is_obstacle: bool = True, hidden_m: float = 0.0) -> ObstacleAhead:
    """The tracker's record of ``box`` seen from a camera at world x ``camera_x_m``, hiding ``hidden_m``
    of floor beyond its far edge."""
    return ObstacleAhead(id=id, is_obstacle=is_obstacle, distance_min_m=box.near_m - camera_x_m + noise_m,
                         distance_max_m=box.far_m - camera_x_m + noise_m, lateral_min_m=-0.3, lateral_max_m=0.3,
                         height_m=box.height_m, distance_sigma_m=sigma_m, height_sigma_m=0.003,
                         measured=box.measured, in_path=True, crossable=box.crossable, visible=True,
                         crossed=box.far_m < camera_x_m - 0.05, last_seen_s=0.0, hidden_beyond_m=hidden_m)


def query(obstacles: tuple[ObstacleAhead, ...], *, t: float = 0.0, age_s: float = 0.05, ground: bool = True,
          reasons: tuple[str, ...] = (), free_length_m: float | None = None) -> StepQuery:
    """A step query; trustworthy exactly when ``reasons`` is empty. The free length is, as in
    ``pipeline.path``, the distance to the nearest obstacle in the path or 5 m of ground seen."""
    if free_length_m is None:
        free_length_m = max(min((o.distance_min_m for o in obstacles if o.is_obstacle and o.in_path), default=5.0), 0.0)
    return StepQuery(t=t, obstacles=tuple(sorted(obstacles, key=lambda o: o.distance_min_m)), ground_detected=ground,
                     free_length_m=free_length_m, newest_observation_age_s=age_s, pose_source="legs",
                     pose_confidence=1.0, trustworthy=not reasons, reasons=reasons)


def hip_x(lead_ankle_x_m: float, angles_rad: np.ndarray, config: ExoConfig) -> float:
    """World x of the hip axes with the leading ankle at ``lead_ankle_x_m`` and the legs at ``angles_rad``."""
    ahead = {s: float(ankle_ahead_of_hip(*angles_rad[leg_slice(s)], config.leg)) for s in ("left", "right")}
    return lead_ankle_x_m - max(ahead.values())


def standing_pose(config: ExoConfig, leading: str) -> np.ndarray:
    """Double support after a nominal step of ``leading``, shape (4,) [rad]."""
    from exocross.control.trajectory import step_end_pose
    return step_end_pose(np.zeros(4), leading, 1.0, config.gait)


def with_abled_mode(config: ExoConfig, mode: str) -> ExoConfig:
    """``config`` with another abled-leg mode."""
    return replace(config, crossing=replace(config.crossing, abled_mode=mode))
