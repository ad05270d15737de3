"""What the gait controller asks perception before every step: the step query.

Tracking (``exocross.pipeline.tracking``) fills these frozen records; the controller reads them as
plain data and never touches the perception stages. All positions are in the *current* gait frame
(SPEC section 1: origin on the ground below the camera, x forward along the walking direction,
y left, z up), re-expressed at the time of the query, so an obstacle that left the camera's view
still has a current distance while positional tracking keeps it.
"""

from dataclasses import dataclass, field


@dataclass(frozen=True, kw_only=True)
class ObstacleAhead:
    """One tracked obstacle (or artefact) as it lies relative to the exoskeleton now."""

    id: int
    """Track id, the SPEC result's ``id``: stable while the track lives."""
    is_obstacle: bool
    """False: classified as depth noise; such tracks are reported so nothing steps on a flip-flop."""
    distance_min_m: float
    """Near edge along gait x from the point below the camera [m]."""
    distance_max_m: float
    """Far edge along gait x [m]."""
    lateral_min_m: float
    """Right edge along gait y [m]."""
    lateral_max_m: float
    """Left edge along gait y [m]."""
    height_m: float
    """Top above the ground [m]; 0 when never measured."""
    distance_sigma_m: float
    """One-sigma uncertainty of ``distance_min_m`` from the track's filter [m]."""
    height_sigma_m: float
    """One-sigma uncertainty of ``height_m`` [m]."""
    measured: bool
    """True once a frame measured its extent and height (a depth dropout has no points to measure)."""
    in_path: bool
    """Overlaps the walking corridor."""
    crossable: bool
    """The exoskeleton's clearance and longest step can carry a foot over it (perception's verdict;
    no verdict while ``far_side_seen`` is False)."""
    visible: bool
    """Seen in the newest frame; False while positional tracking keeps it out of view."""
    crossed: bool
    """Lies behind the trailing foot."""
    last_seen_s: float
    """Time of the newest frame that observed it [s, the source's clock]."""
    far_side_seen: bool = True
    """A frame saw its far side (not cut by the image's far border). Until then its depth is a lower
    bound and ``crossable`` no verdict: the controller approaches it but starts no crossing."""
    former_ids: tuple[int, ...] = ()
    """Ids of tracks the tracker found to be this obstacle and fused into it: an obstacle approached
    under one of them is this one, not lost."""
    hidden_beyond_m: float = 0.0
    """Floor beyond the far edge that no frame has seen [m]: the occlusion shadow of the obstacle's top
    at the nearest look so far (a hip camera never sees the floor just behind a tall box; a low
    obstacle can lie there unseen). 0 for an obstacle not measured; inf when its top is above the camera."""


@dataclass(frozen=True, kw_only=True)
class StepQuery:
    """The answer to "what is ahead of my toes now?", asked before every step.

    The controller must not start a crossing unless ``trustworthy`` is True (the "stale" reason aside:
    see ``newest_observation_age_s``).
    """

    t: float
    """Time the query was answered for [s, the source's clock]."""
    obstacles: tuple[ObstacleAhead, ...]
    """Every live track, nearest first."""
    ground_detected: bool
    """The newest frame found the ground plane."""
    free_length_m: float
    """Clear ground ahead before the nearest obstacle in the corridor [m] (0 when unknown)."""
    newest_observation_age_s: float
    """Age of the newest perception frame at ``t`` [s]; inf before the first frame. The controller judges
    staleness from this against ``planner.max_perception_age_s`` itself (the authority), ignoring the
    "stale" entry of ``reasons``, which follows ``tracking.stale_s``."""
    pose_source: str
    """Where the ego-motion comes from: "none" (visual tracking), "recorded", "odometry", "legs" or "fused";
    "extrapolated" while no pose source answered and the tracker predicts the pose at constant velocity
    for up to ``tracking.max_pose_gap_s`` (confidence 0.5; the query is then untrustworthy, "low pose
    confidence"); "lost" once that gap is exceeded (confidence 0, memory cleared, "pose lost")."""
    pose_confidence: float
    """0..1 trust in the current pose; 1 for recorded poses, 0 when the pose is lost."""
    trustworthy: bool
    """True when no entry of ``reasons`` applies."""
    reasons: tuple[str, ...] = field(default_factory=tuple)
    """Why the answer is not to be acted on: "no frame yet", "stale", "no ground", "pose lost",
    "low pose confidence"."""

    def nearest_in_path(self) -> ObstacleAhead | None:
        """The nearest obstacle (not artefact) in the corridor that is not yet crossed, or None."""
        ahead = [o for o in self.obstacles if o.is_obstacle and o.in_path and not o.crossed]
        return min(ahead, key=lambda o: o.distance_min_m, default=None)
