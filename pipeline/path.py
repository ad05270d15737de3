"""Merging of close obstacles (paper eq. 1-2), crossability, and the walk / cross / turn / stop decision."""

from dataclasses import dataclass

from .errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class PathConfig:
    """The exoskeleton's limits and the user's gait, as the crossing planner sees them."""

    foot_length_m: float = 0.26
    """Foot (shoe) length [m]."""
    step_length_m: float = 0.45
    """Nominal step length [m]."""
    max_step_length_m: float = 0.70
    """Longest step the exoskeleton can take [m]."""
    max_clearance_m: float = 0.20
    """Highest foot clearance over an obstacle [m]."""
    margin_m: float = 0.03
    """Safety margin kept from the obstacle's edges and top [m]."""

    def __post_init__(self):
        for name in ("foot_length_m", "step_length_m", "max_step_length_m", "max_clearance_m"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"path.{name}: expected > 0, got {getattr(self, name)}")
        if self.margin_m < 0.0:
            raise ConfigError(f"path.margin_m: expected >= 0, got {self.margin_m}")


def is_crossable(obstacle: dict, config: PathConfig) -> bool:
    """Whether one step can carry the foot over: the obstacle is low enough for the clearance and short
    enough along the walking direction for a step to land beyond it, margins included. An obstacle
    running off the far border of the image (its far side unseen) is never crossable."""
    if "far" in obstacle.get("border", []) or "height_m" not in obstacle:
        return False
    depth = obstacle["distance_max_m"] - obstacle["distance_min_m"]
    fits_over = obstacle["height_m"] + config.margin_m <= config.max_clearance_m
    fits_along = depth + config.foot_length_m + 2 * config.margin_m <= config.max_step_length_m
    return fits_over and fits_along


def merge_obstacles(obstacles: list[dict], config: PathConfig, next_id: int) -> list[dict]:
    """Combine obstacles o1, o2 (o2 the farther) when d_o1o2 < 1.5 x foot length and d_o2 < step length
    (paper eq. 1-2): d_o1o2 is the gap between them along the walking direction, d_o2 the distance to o2.

    Args:
        obstacles: Measured obstacles in the walking corridor.
        config: Foot and step lengths.
        next_id: First id for merged obstacles.

    Returns:
        The merged obstacles (each with ``merged_from``); obstacles merged into none are not repeated.
    """
    ordered = sorted(obstacles, key=lambda o: o["distance_min_m"])
    merged: list[dict] = []
    group: list[dict] = []
    for o in ordered:
        if group:
            gap = o["distance_min_m"] - max(g["distance_max_m"] for g in group)
            if gap < 1.5 * config.foot_length_m and o["distance_min_m"] < config.step_length_m:
                group.append(o)
                continue
            if len(group) > 1:
                merged.append(_combine(group, next_id + len(merged)))
        group = [o]
    if len(group) > 1:
        merged.append(_combine(group, next_id + len(merged)))
    return merged


def _combine(group: list[dict], obstacle_id: int) -> dict:
    out = {"id": obstacle_id, "is_obstacle": True, "in_path": True, "visible": all(g["visible"] for g in group),
           "merged_from": [g["id"] for g in group],
           "distance_min_m": min(g["distance_min_m"] for g in group),
           "distance_max_m": max(g["distance_max_m"] for g in group),
           "lateral_min_m": min(g["lateral_min_m"] for g in group),
           "lateral_max_m": max(g["lateral_max_m"] for g in group),
           "border": sorted({b for g in group for b in g.get("border", [])})}
    if all("height_m" in g for g in group):
        out["height_m"] = max(g["height_m"] for g in group)
    else:  # a member of unknown height makes the whole unknown
        out["height_unknown"] = True
    out["width_m"] = round(out["lateral_max_m"] - out["lateral_min_m"], 4)
    return out


def landing_group(obstacles: list[dict], config: PathConfig) -> list[dict]:
    """The nearest of measured ``obstacles`` and those following it closer together than eq. 1's 1.5
    foot lengths, nearest first: no foot lands between them, so they are stepped over together however
    far away they are (eq. 2 merges them only within a step)."""
    ordered = sorted(obstacles, key=lambda o: o["distance_min_m"])
    group = ordered[:1]
    for o in ordered[1:]:
        if o["distance_min_m"] - max(g["distance_max_m"] for g in group) >= 1.5 * config.foot_length_m:
            break
        group.append(o)
    return group


def decide(ground_detected: bool, obstacles: list[dict], ground_reach_m: float | None, config: PathConfig) -> dict:
    """SPEC ``path``: the decision for the obstacles ahead and the free length before the first one.

    ``stop`` without a ground plane or when an obstacle in the corridor cannot be measured; ``walk``
    when nothing in the corridor is an obstacle; else ``cross`` or ``turn`` for the nearest obstacle
    (merged where eq. 1-2 merge it), ``cross`` only if it is crossable together with the obstacles
    that follow it closer than 1.5 foot lengths (no landing between them, at any distance).
    ``free_length_m`` is the distance to that obstacle, or the farthest ground seen when the corridor
    is clear.
    """
    if not ground_detected:
        return {"decision": "stop", "free_length_m": 0.0}
    ahead = [o for o in obstacles if o.get("is_obstacle") and o.get("in_path") and "merged_into" not in o]
    if not ahead:
        return {"decision": "walk", "free_length_m": round(max(ground_reach_m or 0.0, 0.0), 4)}
    if any("distance_min_m" not in o for o in ahead):
        return {"decision": "stop", "free_length_m": 0.0}
    group = landing_group(ahead, config)
    nearest = group[0]
    crossable = nearest["crossable"] if len(group) == 1 else is_crossable(_combine(group, -1), config)
    decision = "cross" if crossable else "turn"
    return {"decision": decision, "free_length_m": round(max(nearest["distance_min_m"], 0.0), 4)}


def plan(ground_detected: bool, obstacles: list[dict], ground_reach_m: float | None, config: PathConfig) -> dict:
    """Crossability of each measured obstacle, merging (eq. 1-2) and the path decision (``decide``):
    ``obstacles`` gains ``crossable``, ``merged_into`` and the merged entries, in place."""
    # an obstacle placed without a height (too little depth) is merged and decided on, never crossable
    for o in obstacles:
        if "distance_min_m" in o:
            o["crossable"] = is_crossable(o, config)
    # the parts of an obstacle cut at a step (``merged_into`` it already) are decided on as that whole
    corridor = [o for o in obstacles if o.get("is_obstacle") and o.get("in_path") and "distance_min_m" in o
                and "merged_into" not in o]
    for merged in merge_obstacles(corridor, config, next_id=len(obstacles)):
        merged["crossable"] = is_crossable(merged, config)
        for o in obstacles:
            if o["id"] in merged["merged_from"]:
                o["merged_into"] = merged["id"]
        obstacles.append(merged)
    return decide(ground_detected, obstacles, ground_reach_m, config)
