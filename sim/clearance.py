"""Foot clearance over the obstacles and foot-obstacle contact, from MuJoCo's own geometry.

Clearance is the signed distance between a foot's box and an obstacle's box (``mj_geomDistance``:
positive apart, negative in penetration); contact is MuJoCo's contact list. Both are what the crossing
metrics of ``exocross simulate`` count.
"""

from dataclasses import dataclass

import mujoco
import numpy as np

from .model import foot_geom_ids, obstacle_geom_ids

_FAR_M = 1.0  # beyond this a foot is "far"; mj_geomDistance stops searching and returns this value


@dataclass(frozen=True, kw_only=True, eq=False)
class FootClearance:
    """Clearance of both feet over every obstacle at one instant, or its minimum over a stretch of time."""

    min_clearance_m: np.ndarray
    """Smallest signed distance of either foot to each obstacle [m], shape (obstacles,), float64;
    capped at 1 m (a foot farther away reads 1.0); negative in penetration."""
    contact: bool
    """Whether any foot touched any obstacle."""


def foot_clearance(model: mujoco.MjModel, data: mujoco.MjData, obstacle_count: int) -> FootClearance:
    """Clearance of the feet over obstacles ``obstacle_0`` .. ``obstacle_<obstacle_count - 1>`` now.

    Args:
        model: A model from ``build_model``.
        data: Its state after ``mj_forward`` or ``mj_step`` (geom poses and the contact list current).
        obstacle_count: Number of obstacles in the course.

    Returns:
        The clearance and whether a foot-obstacle contact is in ``data.contact``.
    """
    feet = foot_geom_ids(model)
    obstacles = obstacle_geom_ids(model, obstacle_count)
    clearance = np.full(obstacle_count, _FAR_M)
    for k, obstacle in enumerate(obstacles):
        for foot in feet:
            distance = mujoco.mj_geomDistance(model, data, int(foot), int(obstacle), _FAR_M, None)
            clearance[k] = min(clearance[k], distance)
    contact = False
    if data.ncon:
        pairs = data.contact.geom[: data.ncon]
        contact = bool(np.any(np.isin(pairs[:, 0], feet) & np.isin(pairs[:, 1], obstacles)
                              | np.isin(pairs[:, 1], feet) & np.isin(pairs[:, 0], obstacles)))
    return FootClearance(min_clearance_m=clearance, contact=contact)


def worst_clearance(a: FootClearance, b: FootClearance) -> FootClearance:
    """The smaller clearance per obstacle and either contact: the record of two stretches of time."""
    return FootClearance(min_clearance_m=np.minimum(a.min_clearance_m, b.min_clearance_m),
                         contact=a.contact or b.contact)
