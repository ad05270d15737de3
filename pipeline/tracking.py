"""Stage 3 of the paper: obstacles tracked over frames, in view and out of it, until crossed.

Every frame's candidates (``PerceptionResult.obstacles``) are associated with the live tracks,
which keep stable SPEC ids and filter each obstacle's extent and height with a small Kalman
filter. Two ways to know how the user moved between frames:

- **visual** (no pose): tracks live in the current gait frame; each filter carries the obstacle's
  velocity relative to the camera, so a short dropout is bridged by prediction. An obstacle that
  leaves the view is kept only that long.
- **positional** (a pose per frame: recorded, RGB-D odometry, leg odometry or both fused): tracks
  live on the ground map (``exocross.pipeline.poses``), static; they are re-expressed in the current
  gait frame as the user walks, kept out of view (``visible: false``), marked ``crossed`` once
  behind the trailing foot, and forgotten on a turn or when the pose is lost.

A track's state is its footprint on the ground, [near, far, right, left] edges along its own axes
(the map's, turned by the heading it was born with), its height, and in visual mode the relative
forward speed. Edges a frame cannot see (the obstacle runs off the image's near, left or right
border; a dropout has no measured extent) are not updated from it.

Class rule: a track keeps the class of its first measured observation (one with a height measured
from points off the ground; before it, of its first observation) until
``class_switch_frames`` consecutive observations say otherwise, so one noisy frame cannot turn an
artefact into an obstacle or back. Unmeasured footprints (speckle-sized regions, which have too few
pixels for any histogram and so always read as noise) are no evidence against a measured obstacle,
nor is a look whose near edge the self zone or the image's near border cuts off against an obstacle.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np

from exocross.control import ObstacleAhead, StepQuery

from .errors import ConfigError, check_ranges
from .frame import Frame, Intrinsics
from .geometry import matrix_from_quaternion_wxyz
from .path import PathConfig, decide, is_crossable, merge_obstacles
from .poses import MapFrame, PlanarPose, PoseSample, gait_axes, wrap_angle
from .results import PerceptionResult

POSE_MODES = ("none", "recorded", "odometry", "legs", "fused")
"""Ego-motion of the tracker: none (visual tracking), a pose source, leg odometry, or odometry
falling back to the legs."""

_NEAR, _FAR, _RIGHT, _LEFT, _HEIGHT, _SPEED = range(6)
_GEOMETRY_KEYS = ("distance_min_m", "distance_max_m", "lateral_min_m", "lateral_max_m", "width_m", "height_m")
"""A frame's own measurement of an obstacle's extent and height."""
_MEASURED_KEYS = ("merged_into", *_GEOMETRY_KEYS, "crossable")
"""A frame's own measurement, replaced in the output by the track's filtered one."""
_PIXEL_KEYS = ("mask_centroid_px", "bbox_px", "pixel_count", "similarity", "similarity_samples", "similarity_evidence",
               "border", "nearest_m", "footprint_lateral_m", "ground_area_m2")
"""What only a frame that sees the obstacle can say."""
_EDGES = slice(_NEAR, _LEFT + 1)
_UNSEEN_EDGE_SIGMA_M = 0.5
"""Doubt of an edge no frame has seen yet, placed at one it saw [m]."""
_FRAGMENT_ALONG_SHARE = 0.5
"""Share of the shorter along-path extent two side-by-side parts of one obstacle have in common
(``Tracker._fuse_or_lose``): their union is the fused depth."""


@dataclass(frozen=True, kw_only=True)
class TrackingConfig:
    """Association, filtering and memory of the obstacle tracker."""

    gate_m: float = 0.15
    """A detection joins a track when their seen edges differ by less than this on average, plus
    three sigma of the track's uncertainty [m] (edges the track has never seen not counted)."""
    max_missed_frames: int = 5
    """A track expected in view but not detected for more than this many frames is lost."""
    max_missed_s: float = 0.5
    """... or for longer than this [s], whichever comes first; out of view, visual tracks coast
    this long, then are lost."""
    class_switch_frames: int = 3
    """Consecutive observations of the other class that flip a track between obstacle and artefact,
    or between crossable and not, or that restart its far edge (``far_growth_sigmas``); also the frames
    after a memory clear during which the step query is not trustworthy (the memory is being rebuilt)."""
    edge_sigma_m: float = 0.006
    """Measurement noise of an edge at the camera [m] (about 1 cm worst case measured at 0.25-0.8 m)."""
    range_sigma_per_m2: float = 0.004
    """Growth of the edge noise with the squared distance of that edge from the camera [1/m] (D4xx
    depth error)."""
    far_growth_sigmas: float = 3.0
    """A far edge seen beyond the track's by more than this many standard deviations of their
    difference in ``class_switch_frames`` frames in a row restarts the track's far edge there: the far
    side of a low box merges with the floor seen from afar, so early far edges are short, not noisy."""
    height_sigma_m: float = 0.004
    """Measurement noise of the height [m]."""
    drift_m2_per_s: float = 1.0e-5
    """Random walk of a tracked edge per second [m^2/s]: pose drift in positional mode."""
    speed_m2_per_s3: float = 0.25
    """Random walk of the relative speed in visual mode [m^2/s^3]: gait speeds up and slows down
    within each step."""
    initial_speed_sigma_m_s: float = 0.8
    """Prior uncertainty of a new visual track's relative speed [m/s]."""
    ground_jump_deg: float = 5.0
    """With a pose, a frame's ground plane whose normal, turned into the world by the pose, lies more
    than this from the last accepted frame's is another plane [deg] (when the last frame compared came
    less than ``max_pose_gap_s`` before); the same other plane in the frames of ``ground_change_s`` in a
    row is the ground now (a ramp).
    Such a frame is placed with the map's up, and its detections, measured against that plane, are not
    used: it is blind, as without ground, and its step query untrustworthy. One frame that took a
    patch 7 deg off the floor moved the gait frame by 11 cm and 7 deg, the constant-velocity
    prediction turned on with it, every good pose after it read as a jump, and the extrapolated turn
    cleared the memory of the box ahead (simulated trial 537 of seed 2026)."""
    ground_jump_m: float = 0.03
    """... or whose camera height differs by more than this from the camera's height above the last
    accepted frame's ground, where the pose puts the camera now [m]: a frame whose ground came out 6 cm
    high gave a box's track a 27 cm depth and the approach turned away from a 5 cm deep box (simulated
    trial 658 of seed 2026)."""
    ground_change_s: float = 1.0
    """How long the frames in a row must agree on one other ground plane for it to be the ground now [s]:
    a plane 6 cm above the floor, taken for the ground in three frames in a row, was the ground after
    0.3 s, the gait frame jumped with it and the memory was dropped (simulated trial 52 of seed 2026).
    Until then the user stands (the step query is untrustworthy)."""
    map_level_deg: float = 10.0
    """The map lies on the first posed frame's ground plane when that is within this of the
    accelerometer's up, else level with the accelerometer's up [deg] (the accelerometer includes
    the walk's own accelerations, the ground plane does not)."""
    turn_deg: float = 30.0
    """Positional memory is dropped when the heading has turned by more than this since it was
    started [deg]."""
    trailing_foot_m: float = -0.30
    """Where the trailing foot's heel is along gait x when the controller does not say [m]: an
    obstacle whose far edge lies behind it is crossed."""
    forget_behind_m: float = 1.0
    """Crossed tracks are dropped this far behind the trailing foot [m]."""
    max_pose_gap_s: float = 0.5
    """A missing or rejected pose is bridged this long (constant velocity, corrected by the
    obstacles in view); longer, and the pose is lost and positional memory dropped [s]."""
    jump_m: float = 0.15
    """A pose step that differs from the legs' (fused mode) or the constant-velocity prediction by more
    than this is a jump [m]: fused mode uses the legs instead, recorded poses are bridged (a relocalising
    T265) and, jumped for longer than ``max_pose_gap_s``, the memory is dropped and rebuilt."""
    min_pose_confidence: float = 0.3
    """Odometry poses below this confidence are not used; the step query calls such answers
    untrustworthy."""
    stale_s: float = 0.25
    """A step query whose newest frame is older than this is stale [s]."""
    view_margin_m: float = 0.05
    """A track counts as expected in view when its far edge lies this far inside the camera's
    ground footprint (and outside the self zone) [m]."""
    own_foot_margin_m: float = 0.05
    """A detection lying for the most part within this of one of the user's feet or of the floor a leg
    hides from the camera (the frame's ``extras["feet_m"]`` and ``extras["legs_m"]``, from the joint
    encoders) is the user's own body, not an obstacle [m]; one without height, also within this of the
    floor the legs' upper parts hide far out (``extras["legs_far_m"]``) or a measured obstacle hides."""
    revive_s: float = 2.0
    """With poses, a detection where a measured track was lost less than this ago brings that track
    back, its id and state, instead of starting a new one [s]: a low box that a few frames in a row
    miss is still the box the controller is approaching, not a new obstacle."""
    fuse_overlap: float = 0.3
    """Two measured tracks in view whose footprints share this fraction of the smaller one's area are
    one obstacle and are fused (two boxes cannot share floor); so are one kept out of view by
    positional memory and one seen with its near edge cut (the part of the box beyond the feet)."""
    fragment_gap_m: float = 0.30
    """A measured track about to be lost in view is fused into a measured track seen this frame at its
    distance (along the path they share half the shorter extent) lying at most this far beside it [m]:
    seen from afar, a low box's top splits across its width into parts with and without height, and the
    part still seen is the same box. Lost instead, the track the controller was
    approaching vanished and the approach stopped (simulated trial 606 of seed 2026: a box 57 cm wide
    and 4 cm high, its right part missed for 0.5 s while its left part was measured 27 cm beside it)."""

    def __post_init__(self):
        check_ranges("tracking", self, [
            ("gate_m", self.gate_m > 0.0), ("max_missed_frames", self.max_missed_frames >= 0),
            ("max_missed_s", self.max_missed_s >= 0.0), ("class_switch_frames", self.class_switch_frames >= 1),
            ("edge_sigma_m", self.edge_sigma_m > 0.0), ("range_sigma_per_m2", self.range_sigma_per_m2 >= 0.0),
            ("far_growth_sigmas", self.far_growth_sigmas > 0.0),
            ("height_sigma_m", self.height_sigma_m > 0.0), ("drift_m2_per_s", self.drift_m2_per_s >= 0.0),
            ("speed_m2_per_s3", self.speed_m2_per_s3 >= 0.0),
            ("initial_speed_sigma_m_s", self.initial_speed_sigma_m_s >= 0.0),
            ("ground_jump_deg", 0.0 < self.ground_jump_deg <= 180.0), ("ground_jump_m", self.ground_jump_m > 0.0),
            ("ground_change_s", self.ground_change_s > 0.0),
            ("map_level_deg", 0.0 <= self.map_level_deg <= 90.0), ("turn_deg", 0.0 < self.turn_deg <= 180.0),
            ("forget_behind_m", self.forget_behind_m >= 0.0),
            ("max_pose_gap_s", self.max_pose_gap_s >= 0.0), ("jump_m", self.jump_m > 0.0),
            ("min_pose_confidence", 0.0 <= self.min_pose_confidence <= 1.0), ("stale_s", self.stale_s > 0.0),
            ("view_margin_m", self.view_margin_m >= 0.0), ("own_foot_margin_m", self.own_foot_margin_m >= 0.0),
            ("fuse_overlap", 0.0 < self.fuse_overlap <= 1.0), ("fragment_gap_m", self.fragment_gap_m >= 0.0),
            ("revive_s", self.revive_s >= 0.0)])


@dataclass(frozen=True, kw_only=True)
class ViewGeometry:
    """What bounds the camera's view of obstacles on the ground: image size and the candidate
    stage's self zone and range."""

    self_zone_m: float = 0.20
    """Ground nearer than this to the point below the camera is never a candidate [m]."""
    max_distance_m: float = 2.5
    """Candidates farther ahead than this are dropped [m]."""
    corridor_width_m: float = 0.6
    """Width of the walking corridor for ``in_path`` [m]."""


@dataclass
class _Observation:
    """One frame's candidate on the map."""

    obstacle: dict
    corners: np.ndarray      # (4, 2) footprint corners on the map [m]
    seen: np.ndarray         # (5,) bool: which of near, far, right, left, height the frame saw
    range_m: float           # distance of its near edge from the camera, for the noise [m]
    far_range_m: float       # ... of its far edge [m]

    def along(self, edges: np.ndarray) -> "_Detection":
        """This observation with its edges along some track's axes."""
        return _Detection(obstacle=self.obstacle, edges=edges, seen=self.seen, range_m=self.range_m,
                          far_range_m=self.far_range_m)


@dataclass
class _Detection:
    """One frame's candidate in the track axes of the track it is compared with."""

    obstacle: dict
    edges: np.ndarray        # (4,) near, far, right, left along the track axes [m]
    seen: np.ndarray         # (5,) bool: which of near, far, right, left, height the frame saw
    range_m: float           # distance of its near edge from the camera, for the noise [m]
    far_range_m: float       # ... of its far edge [m]


@dataclass
class Track:
    """One tracked obstacle: its filter state on the map and what the frames said of it."""

    id: int
    heading: float
    """Map heading of the track's axes [rad]."""
    state: np.ndarray
    """[near, far, right, left, height, speed] along the track axes [m, m/s]."""
    covariance: np.ndarray
    """(6, 6)."""
    is_obstacle: bool
    born_t: float
    last_seen_t: float
    frames_seen: int = 1
    missed_frames: int = 0
    missed_since_t: float | None = None
    class_streak: int = 0
    crossable_streak: int = 0
    far_growth_streak: int = 0
    """Consecutive frames that saw the far edge beyond what the track can explain; while any and the
    track is in view, the step query reports the far side unseen (no crossing verdict)."""
    far_pending_m: float | None = None
    """The farthest of those frames' far edges, along the track axes [m]: once the track is out of
    view, where no frame can settle the streak any more, the step query reports it as the far edge."""
    extent_measured: bool = False
    """A frame measured the footprint from points standing off the ground."""
    measured: bool = False
    """... and its height (an obstacle without valid depth on its top has none)."""
    class_judged: bool = False
    """A measured look with evidence for its class (``similarity_evidence``) has set ``is_obstacle``."""
    crossable: bool = False
    far_side_seen: bool = False
    """A frame saw it whole: its far side not cut by the image's far border, so its crossability is a
    verdict (perception calls a cut obstacle not crossable only because it cannot see its end)."""
    crossed: bool = False
    visible: bool = True
    last_update_t: float = 0.0
    """Time the filter was last predicted to [s]."""
    last_obstacle: dict = field(default_factory=dict)
    """The newest frame's result entry (similarity, pixels) of this track."""
    seen_map_xy: tuple[float, float] | None = None
    """Centre of the newest frame's footprint on the map [m]; None when not seen this frame."""
    seen_edges: np.ndarray | None = None
    """This frame's footprint [near, far, right, left] along the track axes [m], shape (4,), before the
    filter; None when not seen this frame."""
    cut_edges: np.ndarray | None = None
    """Which of those edges the frame did not see (cut by the image border or the self zone), shape
    (4,), bool: there the obstacle reaches at least as far out as ``seen_edges``."""
    former_ids: tuple[int, ...] = ()
    """Ids of the tracks fused into this one (``Tracker._fuse_overlapping``)."""
    shadow_look: tuple[float, float] | None = None
    """(far edge ahead of the point below the camera [m], camera height [m]) of the look whose occlusion
    shadow was the shortest so far (``Tracker._note_hidden_floor``); None before a whole, measured look.
    The floor it hides (``_hidden_beyond``) follows the filtered height from there."""


def _accel_up(frame: Frame, result: PerceptionResult) -> np.ndarray | None:
    """The accelerometer's up direction in the optical frame, or None without a plausible reading: none,
    or one the perception's sensor checks called ``accel_implausible`` (a magnitude of 1e200 made the
    up vector NaN and the extrapolated pose with it)."""
    if frame.accel is None or "accel_implausible" in (result.faults or []):
        return None
    norm = float(np.linalg.norm(frame.accel))
    return frame.accel / norm if math.isfinite(norm) and norm > 0.0 else None


class Tracker:
    """Keeps obstacles over frames (see the module docstring) and answers the controller's step query.

    Args:
        config: Tracker settings.
        pose_mode: One of ``POSE_MODES``.
        pose_source: ``RecordedPoses`` / ``OdometryPoses`` for "recorded", "odometry" and "fused".
        path: The exoskeleton's limits, for merging and crossability of tracked obstacles.
        view: Bounds of the candidate stage.
    """

    def __init__(self, config: TrackingConfig | None = None, *, pose_mode: str = "none", pose_source=None,
                 path: PathConfig | None = None, view: ViewGeometry | None = None):
        if pose_mode not in POSE_MODES:
            raise ConfigError(f"tracking: pose mode must be one of {POSE_MODES}, got {pose_mode!r}")
        if pose_mode in ("recorded", "odometry", "fused") and pose_source is None:
            raise ConfigError(f"tracking: pose mode {pose_mode!r} needs a pose source")
        self.config = config or TrackingConfig()
        self.pose_mode = pose_mode
        self.pose_source = pose_source
        self.path = path or PathConfig()
        self.view = view or ViewGeometry()
        self.tracks: list[Track] = []
        self._next_id = 0
        self._merged_ids: dict[frozenset, int] = {}
        self._lost: list[Track] = []
        """Measured tracks lost in view within ``revive_s`` (positional modes), newest last."""
        self._map: MapFrame | None = None
        self._planar: PlanarPose | None = None
        self._planar_t: float | None = None
        self._velocity = PlanarPose(0.0, 0.0, 0.0)   # motion per second in the gait frame
        self._velocity_known = False                  # measured from two poses of the current map
        self._memory_heading: float | None = None
        self._last_height = None
        self._ground_world: tuple[np.ndarray, float] | None = None
        """The ground plane in the world, normal and offset (n . p = offset) [m]: the newest accepted
        pose's, or the plane that became the ground (``ground_change_s``)."""
        self._ground_candidate: tuple[np.ndarray, float, float, float] | None = None
        """The other ground plane (normal, offset) [m] the rejected frames agree on, the time of the first
        and of the newest of them [s]."""
        self._ground_rejected: str | None = None
        """Why this frame's ground plane is not used (``ground_jump_deg``, ``ground_jump_m``), else None."""
        self._last_frame_t: float | None = None
        self._ground_detected = False
        self._free_length = 0.0
        self._pose_confidence = 0.0
        self._pose_label = "none"
        self._pose_lost_since: float | None = None
        self._pose_problem: str | None = None
        self._last_visual: PlanarPose | None = None
        self._leg_motion: PlanarPose | None = None
        self._leg_heading_offset: float | None = None
        self._rebuilding_frames = 0
        self.events: list[str] = []
        """What happened to the memory in the newest frame ("turn ...", "pose lost ...", "lost id N")."""

    # ----------------------------------------------------------------- ego-motion
    def add_step(self, event) -> None:
        """A step the exoskeleton executed (``exocross.control.StepEvent``): leg odometry for the
        "legs" and "fused" modes. The hip carries the camera, so the hip's travel
        (``hip_advance_m``) moves the gait frame; eq. (3)'s ankle-to-ankle ``step_length_m`` equals
        it only while consecutive steps are alike, and is used only when the interface cannot
        tell the hip's travel. ``heading_rad`` is the IMU's yaw, or None to keep the heading."""
        if self.pose_mode not in ("legs", "fused"):
            return
        hip_advance = getattr(event, "hip_advance_m", None)
        advance = event.step_length_m if hip_advance is None else hip_advance
        heading = self._planar.heading if self._planar is not None else 0.0
        if event.heading_rad is not None:
            if self._leg_heading_offset is None:
                self._leg_heading_offset = heading - event.heading_rad
            heading = wrap_angle(event.heading_rad + self._leg_heading_offset)
        base = self._planar or PlanarPose(0.0, 0.0, heading)
        stepped = PlanarPose(base.x + advance * math.cos(heading), base.y + advance * math.sin(heading), heading)
        step = stepped.relative_to(base)
        self._leg_motion = step if self._leg_motion is None else self._leg_motion.compose(step)
        if self.pose_mode == "legs" and self._planar is not None:
            self._planar = base.compose(step)

    def _frame_pose(self, frame: Frame, result: PerceptionResult) -> tuple[PlanarPose | None, dict | None,
                                                                          np.ndarray | None, float | None]:
        """This frame's gait pose on the map, the SPEC ``camera_pose`` it came from, and the up vector
        (optical frame) and camera height [m] it was placed with."""
        t = frame.t
        sample: PoseSample | None = None
        if self.pose_mode in ("recorded", "odometry", "fused"):
            sample = self.pose_source.sample(frame)
            result.timing_ms[sample.source] = sample.elapsed_ms
        usable = sample is not None and sample.pose is not None and sample.confidence >= self.config.min_pose_confidence
        ground = result.ground or {}
        self._ground_rejected = None
        if usable and self._map is not None and ground.get("detected"):
            self._ground_rejected = self._ground_jumped(sample.pose, ground, t)
            ground = {} if self._ground_rejected else ground
        up, height = self._frame_ground(frame, result, ground, sample.pose if usable else None)
        if self.pose_mode == "none":
            return PlanarPose(0.0, 0.0, 0.0), None, up, height
        if up is None or height is None:
            return (*self._bridge(t, "no ground plane and no accelerometer to place the camera"), up, height)
        if self.pose_mode == "legs":
            if self._map is None:
                self._map = MapFrame(origin=np.zeros(3), x_axis=np.array([1.0, 0.0, 0.0]),
                                     y_axis=np.array([0.0, 1.0, 0.0]), up=np.array([0.0, 0.0, 1.0]))
                self._planar = self._planar or PlanarPose(0.0, 0.0, 0.0)
            self._leg_motion = None
            self._pose_confidence, self._pose_label, self._pose_lost_since, self._pose_problem = 1.0, "legs", None, None
            return self._planar, self._pose_json(self._planar, up, height, "legs"), up, height
        if usable and self._map is None:
            self._map = MapFrame.at(sample.pose, self._map_up(frame, result, up), height)
            self._memory_heading, self._ground_world, self._ground_candidate = None, None, None
        if not usable:
            reason = sample.reason or f"pose confidence {sample.confidence:.2f} below the minimum"
            self._last_visual = None
            return (*self._bridge(t, reason, legs=self.pose_mode == "fused"), up, height)
        planar = self._map.planar(sample.pose, height, up if ground.get("detected") else None)
        label = sample.source
        if self.pose_mode == "fused":
            planar, label = self._fuse(planar, t)
        elif (self.pose_mode == "recorded" and self._velocity_known
              and t - self._planar_t <= self.config.max_pose_gap_s):
            # a pose tracker that relocalises jumps: moving the memory with it would put every obstacle
            # out of view where it is not; bridged instead, and past max_pose_gap_s the memory is rebuilt
            # (before two poses give a velocity, or frames farther apart than that: nothing to predict with)
            predicted = self._planar.compose(self._predicted_motion(t))
            jump = math.hypot(planar.x - predicted.x, planar.y - predicted.y)
            if jump > self.config.jump_m:
                return (*self._bridge(t, f"pose jumped {jump:.2f} m"), up, height)
        self._accept(planar, t)
        if ground.get("detected") and label != "legs":   # the ground of a pose accepted
            self._ground_world = _world_plane(sample.pose, up, height)
        self._pose_confidence, self._pose_label = sample.confidence, label
        self._pose_lost_since, self._pose_problem = None, None
        if label == sample.source:
            pose_json = {**sample.pose.to_json(), "source": label, "confidence": round(sample.confidence, 3)}
            return planar, pose_json, up, height
        return planar, self._pose_json(planar, up, height, label), up, height

    def _ground_jumped(self, pose, ground: dict, t: float) -> str | None:
        """Why this frame's ground plane is not the ground the last frames stood on (``ground_jump_deg``,
        ``ground_jump_m``), or None when it is: the same other plane for ``ground_change_s`` is the ground
        now. Frames without a ground or a pose in between pause that time; a pause longer than
        ``max_pose_gap_s``, or a plane unlike it, starts it again."""
        c = self.config
        # frames far apart (a recording of a few stills) have nothing to compare with
        if self._ground_world is None or self._last_frame_t is None or t - self._last_frame_t > c.max_pose_gap_s:
            self._ground_candidate = None
            return None
        plane = _world_plane(pose, np.asarray(ground["normal_camera"], np.float64), float(ground["camera_height_m"]))
        angle, rise = _plane_change(pose, self._ground_world, plane)
        if angle <= c.ground_jump_deg and abs(rise) <= c.ground_jump_m:
            self._ground_candidate = None
            return None
        why = f"ground plane {angle:.1f} deg and {100.0 * rise:+.1f} cm from the last frames'"
        candidate = self._ground_candidate
        if candidate is not None:
            turned, moved = _plane_change(pose, candidate[:2], plane)
            if turned > c.ground_jump_deg or abs(moved) > c.ground_jump_m or t - candidate[3] > c.max_pose_gap_s:
                candidate = None
        self._ground_candidate = (*plane, t if candidate is None else candidate[2], t)
        # the ground now, whatever becomes of the pose (the margin: frame times summed in floating point)
        if t - self._ground_candidate[2] >= c.ground_change_s - 1e-9:
            self._ground_world, self._ground_candidate = plane, None
            self.events.append(f"ground changed: {why}")
            return None
        return why

    def _map_up(self, frame: Frame, result: PerceptionResult, up: np.ndarray) -> np.ndarray:
        """The map's up in the optical frame of its first frame: the ground normal, unless it is
        farther than ``map_level_deg`` from the accelerometer's up (a ramp or a table taken for
        the ground), then the accelerometer's."""
        tilt = (result.ground or {}).get("angle_to_gravity_deg")
        accel_up = _accel_up(frame, result)
        if accel_up is not None and (tilt is None or tilt > self.config.map_level_deg):
            return accel_up
        return up

    def _fuse(self, visual: PlanarPose, t: float) -> tuple[PlanarPose, str]:
        """Fused mode: the visual pose's motion since the last frame, unless it disagrees with the
        legs (or, without steps, the constant-velocity prediction) by more than ``jump_m``."""
        previous_visual, self._last_visual = self._last_visual, visual
        legs, self._leg_motion = self._leg_motion, None
        if self._planar is None or previous_visual is None:
            return (visual if self._planar is None else self._planar.compose(legs or self._predicted_motion(t)),
                    "fused")
        motion = visual.relative_to(previous_visual)
        reference = legs or self._predicted_motion(t)
        if math.hypot(motion.x - reference.x, motion.y - reference.y) > self.config.jump_m:
            self.events.append(f"visual pose jumped {math.hypot(motion.x, motion.y):.2f} m: legs used")
            return self._planar.compose(reference), "legs"
        return self._planar.compose(motion), "fused"

    def _predicted_motion(self, t: float) -> PlanarPose:
        dt = t - self._planar_t if self._planar_t is not None else 0.0
        return PlanarPose(self._velocity.x * dt, self._velocity.y * dt, self._velocity.heading * dt)

    def _accept(self, planar: PlanarPose, t: float) -> None:
        if self._planar is not None and self._planar_t is not None and t > self._planar_t:
            motion, dt = planar.relative_to(self._planar), t - self._planar_t
            self._velocity = PlanarPose(motion.x / dt, motion.y / dt, motion.heading / dt)
            self._velocity_known = True
        self._planar, self._planar_t = planar, t

    def _bridge(self, t: float, reason: str, legs: bool = False) -> tuple[PlanarPose | None, dict | None]:
        """No usable pose this frame: predict it (the legs' steps, else constant velocity) for up to
        ``max_pose_gap_s``; past that the pose is lost and the memory with it."""
        if self._pose_lost_since is None:
            self._pose_lost_since = t
        self._pose_problem = reason
        if self._planar is None or t - self._pose_lost_since > self.config.max_pose_gap_s:
            if self.tracks or self._map is not None:
                self._clear(f"pose lost: {reason}")
            self._map, self._planar, self._planar_t, self._velocity_known = None, None, None, False
            self._pose_confidence, self._pose_label = 0.0, "lost"
            return None, None
        motion = (self._leg_motion if legs and self._leg_motion is not None else self._predicted_motion(t))
        self._leg_motion = None
        self._planar, self._planar_t = self._planar.compose(motion), t
        self._pose_confidence, self._pose_label = 0.5, "legs" if legs else "extrapolated"
        self.events.append(f"pose bridged: {reason}")
        return self._planar, None

    def _pose_json(self, planar: PlanarPose, up: np.ndarray, height: float, source: str) -> dict:
        pose = self._map.camera_pose(planar, up, height)
        return {**pose.to_json(), "source": source, "confidence": round(self._pose_confidence, 3)}

    # ----------------------------------------------------------------- per frame
    def update(self, result: PerceptionResult, frame: Frame) -> PerceptionResult:
        """Track this frame's obstacles; rewrite ``result`` in place with tracked ids, filtered extents,
        ``visible`` / ``crossed``, tracks kept out of view, the merged obstacles and the path
        decision recomputed over the tracks, ``camera_pose`` and a ``tracking`` section (SPEC section 3)."""
        start = time.perf_counter()
        self.events = []
        self._rebuilding_frames = max(0, self._rebuilding_frames - 1)
        planar, camera_pose, up, height = self._frame_pose(frame, result)
        ground = {} if self._ground_rejected else result.ground or {}
        pose_known = planar is not None
        if pose_known and self.pose_mode != "none":
            self._check_turn(planar)
        extras = getattr(frame, "extras", {})
        feet, legs = extras.get("feet_m") or (), extras.get("legs_m") or ()
        legs_far = extras.get("legs_far_m") or ()
        # measured against a plane that is not the ground, this frame's detections are not obstacles on it
        detections = [] if self._ground_rejected else _detections(result.obstacles or [])
        margin = self.config.own_foot_margin_m
        on_foot = [_mostly_within(o, feet, margin) for o in detections]
        on_leg = [not foot and _mostly_within(o, legs, margin) for o, foot in zip(detections, on_foot)]
        own_feet, own_legs = sum(on_foot), sum(on_leg)
        detections = [o for o, foot, leg in zip(detections, on_foot, on_leg) if not (foot or leg)]
        # A detection without height that mostly covers floor hidden from the camera, behind a measured
        # obstacle or by the user's own legs (the far shadow of the parts near the camera's height too)
        # and feet, all taken together, is a hole in the ground seen next to them, not an obstacle.
        shadows = self._occlusion_shadows(planar, height) if pose_known else []
        hidden_floor = [*shadows, *legs, *legs_far, *feet]
        in_shadow = ["height_m" not in o and _mostly_within(o, hidden_floor, margin) for o in detections]
        shadowed = sum(in_shadow)
        detections = [o for o, hidden in zip(detections, in_shadow) if not hidden]
        if not pose_known:
            # no pose: nothing can be placed or kept; report the frame's obstacles as seen, untracked
            planar = PlanarPose(0.0, 0.0, 0.0)
        self._predict(frame.t)
        if self._pose_label in ("extrapolated", "legs") and self.pose_mode != "legs":
            # a bridged pose: the obstacles in view say where the camera went
            planar = self._landmark_correction(detections, planar)
            self._planar = planar
        # a frame without the ground finds no candidates: it is blind, and misses nothing
        view = (_ground_view(frame.intrinsics, up, height, self.view) if up is not None and ground.get("detected")
                else None)
        matched = self._associate(detections, planar, frame.t)
        missed_in_view, losing = self._update_unmatched(matched, planar, view, frame.t, list(feet) + list(legs))
        self._fuse_overlapping(missed_in_view, losing)
        self._fuse_or_lose(losing)
        if pose_known and height is not None and math.isfinite(height) and height > 0.0:
            self._note_hidden_floor(planar, height)
        self._last_frame_t = frame.t
        self._ground_detected = bool(ground.get("detected"))
        obstacles, ahead = self._report(planar, frame.t)
        if not pose_known:
            self._clear(None)   # reported as seen; nothing is kept without a pose
        reach = (result.path or {}).get("ground_reach_m")
        result.obstacles = obstacles
        result.path = decide(self._ground_detected, ahead, reach, self.path)
        if reach is not None:
            result.path["ground_reach_m"] = reach
        self._free_length = result.path["free_length_m"]
        if camera_pose is None and pose_known and self._map is not None and up is not None and height is not None:
            # a bridged pose: the one this frame was placed with, marked as such
            source = {"extrapolated": self.pose_mode}.get(self._pose_label, self._pose_label)
            camera_pose = {**self._pose_json(planar, up, height, source), "bridged": True}
        if camera_pose is not None:
            result.camera_pose = camera_pose
        result.tracking = {"pose_source": self._pose_label, "pose_confidence": round(self._pose_confidence, 3),
                           "tracks": len(self.tracks), "events": list(self.events)}
        if own_feet:
            result.tracking["own_feet_ignored"] = own_feet
        if own_legs:
            result.tracking["own_legs_ignored"] = own_legs
        if shadowed:
            result.tracking["shadows_ignored"] = shadowed
        if self._pose_problem is not None:
            result.tracking["pose_problem"] = self._pose_problem
        if self._ground_rejected is not None:
            result.tracking["ground_rejected"] = self._ground_rejected
        result.timing_ms["tracking"] = (time.perf_counter() - start) * 1000.0
        result.timing_ms["total"] = result.timing_ms.get("total", 0.0) + result.timing_ms["tracking"]
        return result

    def _frame_ground(self, frame: Frame, result: PerceptionResult, ground: dict,
                      pose) -> tuple[np.ndarray | None, float | None]:
        """The frame's up vector in the optical frame and the camera height [m]: the ground plane's;
        without one, the map's up through this frame's pose (the accelerometer carries the walk's
        own accelerations, which is often why the ground was not found), else the accelerometer's."""
        accel_up = _accel_up(frame, result)
        if ground.get("detected"):
            up, height = np.asarray(ground["normal_camera"], np.float64), float(ground["camera_height_m"])
        elif pose is not None and self._map is not None:
            up, height = self._map.up_in_camera(pose), self._last_height
        elif accel_up is not None:
            up, height = accel_up, self._last_height
        else:
            up, height = None, self._last_height
        if height is not None:
            self._last_height = height
        return up, height

    def _check_turn(self, planar: PlanarPose) -> None:
        if self._memory_heading is None or not self.tracks:
            self._memory_heading = planar.heading
            return
        turned = abs(wrap_angle(planar.heading - self._memory_heading))
        if turned > math.radians(self.config.turn_deg):
            self._clear(f"turn of {math.degrees(turned):.0f} deg")
            self._memory_heading = planar.heading

    def _clear(self, reason: str | None) -> None:
        if reason is not None and self.tracks:
            self.events.append(f"memory cleared: {reason}")
            self._rebuilding_frames = self.config.class_switch_frames
        self.tracks = []
        self._lost = []
        self._merged_ids = {}

    def _predict(self, t: float) -> None:
        for track in self.tracks:
            self._predict_track(track, t)

    def _predict_track(self, track: Track, t: float) -> None:
        c = self.config
        dt = max(0.0, t - track.last_update_t)
        track.last_update_t = t
        if dt == 0.0:
            return
        f = np.eye(6)
        f[_NEAR, _SPEED] = f[_FAR, _SPEED] = dt
        q = np.zeros(6)
        q[:5] = c.drift_m2_per_s * dt
        if self.pose_mode == "none":
            q[_SPEED] = c.speed_m2_per_s3 * dt
        track.state = f @ track.state
        track.covariance = f @ track.covariance @ f.T + np.diag(q)

    def _observe(self, obstacle: dict, planar: PlanarPose) -> _Observation | None:
        """A result entry's footprint on the map and which of its edges the frame saw, or None when
        it has no finite position."""
        border = set(obstacle.get("border", []))
        measured = "distance_min_m" in obstacle
        if measured:
            edges = np.array([obstacle["distance_min_m"], obstacle["distance_max_m"],
                              obstacle["lateral_min_m"], obstacle["lateral_max_m"]], np.float64)
            if obstacle.get("measurement") == "footprint" and "footprint_lateral_m" in obstacle:
                # without depth its sides at the near edge are exact only for what is widest there (a
                # box); the ground its rays cover bounds anything that widens behind it: in_path and
                # the controller take that
                edges[2] = min(edges[2], obstacle["footprint_lateral_m"][0])
                edges[3] = max(edges[3], obstacle["footprint_lateral_m"][1])
            seen = np.array(["near" not in border, "far" not in border, "right" not in border, "left" not in border,
                             "far" not in border and "height_m" in obstacle])
        elif "nearest_m" in obstacle and "footprint_lateral_m" in obstacle:
            lo, hi = obstacle["footprint_lateral_m"]
            edges = np.array([obstacle["nearest_m"], obstacle["nearest_m"], lo, hi], np.float64)
            seen = np.array(["near" not in border, False, "right" not in border, "left" not in border, False])
        else:
            return None
        if not np.all(np.isfinite(edges)) or not math.isfinite(obstacle.get("height_m", 0.0)):
            return None
        # the self zone cuts what lies nearer away from every candidate: a near edge there is the cut
        seen[_NEAR] &= bool(edges[0] > self.view.self_zone_m + self.config.view_margin_m)
        corners = np.array([[edges[0], edges[2]], [edges[0], edges[3]], [edges[1], edges[2]], [edges[1], edges[3]]])
        height = self._last_height or 0.0
        return _Observation(obstacle=obstacle, corners=planar.to_map(corners), seen=seen,
                            range_m=math.hypot(edges[0], height), far_range_m=math.hypot(edges[1], height))

    def _pairs(self, detections: list[dict], planar: PlanarPose) -> list[tuple[int, Track, _Detection]]:
        """Greedy gated nearest neighbour on the seen edges: (detection index, track, detection) pairs."""
        observed = [(k, ob) for k, ob in enumerate(self._observe(o, planar) for o in detections) if ob is not None]
        if not observed or not self.tracks:
            return []
        headings = np.array([track.heading for track in self.tracks])
        edges = _edges_along(np.stack([ob.corners for _, ob in observed]), headings)   # (tracks, dets, 4)
        seen = np.stack([ob.seen[:4] for _, ob in observed]).astype(np.float64)          # (dets, 4)
        seen[seen.sum(axis=1) == 0] = 1.0
        states = np.stack([track.state[_EDGES] for track in self.tracks])
        variances = np.stack([np.diag(track.covariance)[_EDGES] for track in self.tracks])
        cost, gate = self._gate(edges, states[:, None, :], variances[:, None, :], seen)
        gated = np.argwhere(cost < gate)
        order = np.argsort(cost[gated[:, 0], gated[:, 1]], kind="stable")
        pairs, used_dets, used_tracks = [], set(), set()
        for i, j in gated[order]:
            k, ob = observed[j]
            if k not in used_dets and i not in used_tracks:
                used_dets.add(k)
                used_tracks.add(i)
                pairs.append((k, self.tracks[i], ob.along(edges[i, j])))
        return pairs

    def _gate(self, edges: np.ndarray, states: np.ndarray, variances: np.ndarray,
              seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """How far detection edges lie from track edges and how far they may: the mean difference over
        the seen edges [m], and ``gate_m`` plus three root-mean-square sigmas of the seen edges the
        track knows [m]. Arrays broadcast over their leading axes, the last is (near, far, right, left)
        [m], [m^2]; ``seen`` is 1.0 for an edge the frame saw (all four when it saw none). An edge the
        track has never seen (``_UNSEEN_EDGE_SIGMA_M`` of doubt) does not widen the gate for the
        others: it opened it by a metre, and a ground hole's footprint took a detection 1.5 m to the
        side, then the box 1.3 m beyond (simulated trial 68 of seed 2026). A track that knows none of
        the seen edges has only their doubt."""
        count = seen.sum(axis=-1)
        cost = (np.abs(edges - states) * seen).sum(axis=-1) / count
        known = seen * (variances < 0.5 * _UNSEEN_EDGE_SIGMA_M ** 2)
        known = np.where(known.sum(axis=-1, keepdims=True) > 0, known, seen)
        sigma = np.sqrt((variances * known).sum(axis=-1) / known.sum(axis=-1))
        return cost, self.config.gate_m + 3.0 * sigma

    def _landmark_correction(self, detections: list[dict], planar: PlanarPose) -> PlanarPose:
        """A predicted pose moved so the obstacles in view land where their tracks are: the mean offset
        of their seen edges on the map, weighted by the tracks' certainty (heading is kept)."""
        normal, rhs = np.zeros((2, 2)), np.zeros(2)
        for _, track, det in self._pairs(detections, planar):
            c, s = math.cos(track.heading), math.sin(track.heading)
            residual = det.edges - track.state[_EDGES]
            variance = np.diag(track.covariance)[_EDGES] + self._measurement_noise(det)[:4]
            for e, axis in ((_NEAR, (c, s)), (_FAR, (c, s)), (_RIGHT, (-s, c)), (_LEFT, (-s, c))):
                if det.seen[e]:
                    a = np.array(axis)
                    normal += np.outer(a, a) / variance[e]
                    rhs += a * residual[e] / variance[e]
        if not rhs.any():
            return planar
        # least squares over the edges; an axis no edge saw stays as predicted (the tiny prior)
        shift = np.linalg.solve(normal + 1e-9 * np.eye(2) * max(1.0, np.trace(normal)), rhs)
        return PlanarPose(planar.x - float(shift[0]), planar.y - float(shift[1]), planar.heading)

    def _associate(self, detections: list[dict], planar: PlanarPose, t: float) -> set[int]:
        """Update the tracks the detections match, start new tracks for the others; returns the ids of
        the tracks this frame saw."""
        used_dets, used_tracks = set(), set()
        for k, track, det in self._pairs(detections, planar):
            used_dets.add(k)
            used_tracks.add(track.id)
            self._correct(track, det, t)
        for k, obstacle in enumerate(detections):
            if k in used_dets:
                continue
            observed = self._observe(obstacle, planar)
            if observed is None:
                continue
            revived = self._revive(observed, t)
            if revived is None:
                det = observed.along(_edges_along(observed.corners[None], np.array([planar.heading]))[0, 0])
                revived = self._start(det, planar.heading, t)
            used_tracks.add(revived.id)
        return used_tracks

    def _revive(self, observed: _Observation, t: float) -> Track | None:
        """The lost track (``revive_s``) this measured detection falls on, brought back and corrected with
        it; None when there is none. Only a measured look revives: a speckle footprint near a lost track
        would keep its old extent alive with nothing to check it against."""
        self._lost = [track for track in self._lost if t - track.last_seen_t <= self.config.revive_s]
        seen = observed.seen[:4].astype(np.float64)
        if not self._lost or not seen.any() or "height_m" not in observed.obstacle:
            return None
        headings = np.array([track.heading for track in self._lost])
        edges = _edges_along(observed.corners[None], headings)[:, 0]                    # (lost, 4)
        states = np.stack([track.state[_EDGES] for track in self._lost])
        variances = np.stack([np.diag(track.covariance)[_EDGES] for track in self._lost])
        cost, gate = self._gate(edges, states, variances, seen)
        k = int(np.argmin(cost))
        if not cost[k] < gate[k]:
            return None
        track = self._lost.pop(k)
        self._predict_track(track, t)
        self._correct(track, observed.along(edges[k]), t)
        self.tracks.append(track)
        self.events.append(f"revived id {track.id}")
        return track

    def _measurement_noise(self, det: _Detection) -> np.ndarray:
        c = self.config
        edge = c.edge_sigma_m + c.range_sigma_per_m2 * det.range_m ** 2
        far = c.edge_sigma_m + c.range_sigma_per_m2 * det.far_range_m ** 2
        return np.array([edge, far, edge, edge, c.height_sigma_m]) ** 2

    def _start(self, det: _Detection, heading: float, t: float) -> Track:
        c = self.config
        state = np.zeros(6)
        state[_EDGES] = det.edges
        noise = self._measurement_noise(det)
        variance = np.zeros(6)
        variance[:5] = noise
        # an edge the frame did not see starts at the one it did, with a metre's doubt
        variance[:4][~det.seen[:4]] = _UNSEEN_EDGE_SIGMA_M ** 2
        measured = "height_m" in det.obstacle
        state[_HEIGHT] = det.obstacle.get("height_m", 0.0)
        if not measured:
            variance[_HEIGHT] = 1.0
        if self.pose_mode == "none":
            variance[_SPEED] = c.initial_speed_sigma_m_s ** 2
        whole = measured and "far" not in det.obstacle.get("border", ())
        track = Track(id=self._next_id, heading=heading, state=state, covariance=np.diag(variance),
                      is_obstacle=bool(det.obstacle.get("is_obstacle", True)), born_t=t, last_seen_t=t,
                      measured=measured, extent_measured="distance_min_m" in det.obstacle,
                      class_judged=measured and det.obstacle.get("similarity_evidence", True),
                      crossable=whole and bool(det.obstacle.get("crossable", False)), far_side_seen=whole,
                      last_update_t=t, last_obstacle=det.obstacle, seen_map_xy=_map_centre(det.edges, heading),
                      seen_edges=det.edges.copy(), cut_edges=~det.seen[:4])
        self._next_id += 1
        self.tracks.append(track)
        return track

    def _far_beyond(self, track: Track, det: _Detection, noise: np.ndarray) -> bool:
        """The detection's far edge lies beyond what the track can explain: ``far_growth_sigmas`` of the
        track's far-edge and the measurement's noise together."""
        far_sigma = math.sqrt(track.covariance[_FAR, _FAR] + noise[_FAR])
        return bool(det.edges[1] - track.state[_FAR] > self.config.far_growth_sigmas * far_sigma)

    def _correct(self, track: Track, det: _Detection, t: float) -> None:
        seen = det.seen
        z = np.append(det.edges, det.obstacle.get("height_m", 0.0))
        noise = self._measurement_noise(det)
        if seen[_FAR]:
            # A far edge beyond what the track can explain is either a spike or the far side that a
            # farther view missed (a low box's top merges with the floor at a grazing angle): held out
            # of the filter until class_switch_frames frames in a row say so, then the edge restarts there.
            beyond = self._far_beyond(track, det, noise)
            track.far_growth_streak = track.far_growth_streak + 1 if beyond else 0
            track.far_pending_m = max(track.far_pending_m or -math.inf, det.edges[1]) if beyond else None
            if track.far_growth_streak >= self.config.class_switch_frames:
                track.covariance[_FAR, :] = track.covariance[:, _FAR] = 0.0
                track.covariance[_FAR, _FAR] = _UNSEEN_EDGE_SIGMA_M ** 2
                # the floor seen hidden behind the old far edge says nothing of that behind the new one
                track.far_growth_streak, track.far_pending_m, track.shadow_look = 0, None, None
            elif beyond:
                seen = seen.copy()
                seen[_FAR] = False
        rows = np.flatnonzero(seen)
        if rows.size:
            h = np.eye(6)[rows]
            r = np.diag(noise[rows])
            p = track.covariance
            s = h @ p @ h.T + r
            gain = p @ h.T @ np.linalg.inv(s)
            track.state = track.state + gain @ (z[rows] - h @ track.state)
            track.covariance = (np.eye(6) - gain @ h) @ p
        # far must not pass near: a frame that saw only one edge cannot flip the footprint
        if track.state[_FAR] < track.state[_NEAR]:
            track.state[_FAR] = track.state[_NEAR]
        if track.state[_LEFT] < track.state[_RIGHT]:
            track.state[_LEFT] = track.state[_RIGHT]
        says_obstacle = bool(det.obstacle.get("is_obstacle", True))
        measured = "height_m" in det.obstacle
        judged = det.obstacle.get("similarity_evidence", True)
        if not judged:
            pass  # too few pixels for any cue: "noise" by default, no evidence either way
        elif measured and not track.class_judged:
            # the first measured look with evidence decides: a speckle-sized footprint (too few pixels
            # for any cue, so "noise") that a low box first showed as must not hold the box's class
            track.is_obstacle, track.class_streak, track.class_judged = says_obstacle, 0, True
        elif says_obstacle == track.is_obstacle:
            track.class_streak = 0
        elif track.measured and not measured and not says_obstacle:
            pass  # ... and such footprints are no evidence against a measured obstacle
        elif track.is_obstacle and not says_obstacle and not det.seen[_NEAR]:
            # Nor is a look whose near edge the self zone or the image's border cut off: only the part
            # beside the feet is left, too little for the cues (a simulated 12 cm high box flipped to an
            # artefact 0.4 m ahead and was walked into: trial 400 of seed 2026 with one-pixel grid cells).
            pass
        else:
            track.class_streak += 1
            if track.class_streak >= self.config.class_switch_frames:
                track.is_obstacle, track.class_streak = says_obstacle, 0
        track.extent_measured |= "distance_min_m" in det.obstacle
        if "height_m" in det.obstacle:
            track.measured = True
            says_crossable = bool(det.obstacle.get("crossable", False))
            if "far" in det.obstacle.get("border", ()):
                # Its end unseen: no verdict. Reaching beyond the far edge that a whole look gave, it
                # shows that look was cut short (a region one row short of the far border, seen so in
                # one frame): the verdict is withdrawn until a whole look again.
                if track.far_side_seen and self._far_beyond(track, det, noise):
                    track.far_side_seen, track.crossable, track.crossable_streak = False, False, 0
            elif not track.far_side_seen:
                track.crossable, track.far_side_seen, track.crossable_streak = says_crossable, True, 0
            else:
                # crossability follows the class rule: one noisy measurement cannot turn the user away
                # from an obstacle, nor make one crossable
                track.crossable_streak = 0 if says_crossable == track.crossable else track.crossable_streak + 1
                if track.crossable_streak >= self.config.class_switch_frames:
                    track.crossable, track.crossable_streak = says_crossable, 0
        track.frames_seen += 1
        track.last_seen_t = t
        track.missed_frames, track.missed_since_t = 0, None
        track.visible = True
        track.last_obstacle = det.obstacle
        track.seen_map_xy, track.seen_edges = _map_centre(det.edges, track.heading), det.edges.copy()
        track.cut_edges = ~det.seen[:4]

    def _update_unmatched(self, matched: set[int], planar: PlanarPose, view, t: float,
                          own_body: list) -> tuple[set[int], set[int]]:
        """Tracks not matched this frame: crossed, kept out of view, missed or lost. ``own_body``: the
        frame's feet and leg shadows (near, far, right, left) [m], which hide what lies under them.
        Returns the ids of the tracks kept that this frame missed in view, and of the measured tracks
        kept that it missed too long, for ``_fuse_or_lose``."""
        c = self.config
        kept = []
        missed_in_view, losing = set(), set()
        for track in self.tracks:
            edges = self._edges_now(track, planar)
            trailing = c.trailing_foot_m
            if edges[1] < trailing:
                track.crossed = True
            if track.id in matched:
                kept.append(track)
                continue
            track.visible, track.seen_map_xy, track.seen_edges = False, None, None
            far_mid = np.array([edges[1], 0.5 * (edges[2] + edges[3])])
            # A track the user's own legs or feet lie over is hidden by them, not missed. One without a
            # height only while they hide most of it: the floor beside a swinging foot or a box's far top
            # edge, seen once as a region without height, was kept with most of it in view, never seen
            # again and never missed, and stopped the user for good once it lay between the feet (seed
            # 2026 trial 56). The controller lets such tracks vanish; a measured one stays hidden by any
            # overlap, since its part beside a leg may be ignored as the leg's.
            covered = _covered_share(edges, own_body, c.own_foot_margin_m)
            hidden = covered >= _MOSTLY if not track.measured else covered > 0.0
            expected = view is not None and _in_view(far_mid, view, self.view, c.view_margin_m) and not hidden
            if self.pose_mode != "none" and not expected:
                if track.crossed and edges[1] < trailing - c.forget_behind_m:
                    self.events.append(f"forgot id {track.id}: crossed and {c.forget_behind_m:.1f} m behind")
                    continue
                kept.append(track)   # out of view: positional memory keeps it
                continue
            track.missed_frames += 1
            if track.missed_since_t is None:
                track.missed_since_t = track.last_seen_t
            if track.missed_frames > c.max_missed_frames or t - track.missed_since_t > c.max_missed_s:
                if not track.extent_measured:
                    self.events.append(f"lost id {track.id}")
                    continue
                losing.add(track.id)
            else:
                missed_in_view.add(track.id)
            kept.append(track)
        self.tracks = kept
        return missed_in_view, losing

    def _fuse_overlapping(self, missed_in_view: set[int], losing: set[int]) -> None:
        """Fuse measured tracks whose footprints overlap by ``fuse_overlap`` of the smaller one: two
        boxes cannot share floor, so they are one obstacle that two frames cut differently (a low box's
        top splits into two regions in one frame, one in the next). The older track keeps its id and
        takes the union of the footprints and the greater height, each entry with the variance of the
        track it came from; the obstacle class and crossability of either stay on the safe side
        (obstacle, not crossable). Pairs are taken
        in id order: each older track against all younger ones at once, again after each fusion grew it
        (younger tracks change only later, as the older of their own pairs). A track missed in view takes
        part too: the box whose near part it was is now seen whole as a younger track, and the older id,
        the one the controller approaches, lives on seen (not lost a few frames later). A track placed
        by its footprint alone (no height: the ground's hole, which runs on over floor a leg hides)
        fused with a measured one takes the measured extent, not the union: the union took a box's
        near edge 74 cm back, behind the foot about to cross it (simulated trial 17 of seed 2026). A
        track seen this frame takes part with this frame's footprint, not its filtered one: a filtered
        near edge lags a detection that has just grown over the older track by centimetres (a simulated
        box's front face, tracked alone for a few frames, was lost beside the whole box and the approach
        stopped). A track kept out of view by positional memory (not one missed too long, ``losing``: those
        join a neighbour in ``_fuse_or_lose``) takes part only against a track seen in
        this frame with its near edge cut (by the self zone or the image's border): the box whose near
        part the feet now hide, seen beyond them as a younger track, is the same box (simulated trial 805
        of seed 2026: the two alternated in being seen, and the young one's unmeasured near edge held the
        user for good). Against any track seen, memory fused the tracks of different desk objects on TUM
        fr1/rpy."""
        c = self.config
        tracks = sorted((tr for tr in self.tracks if tr.extent_measured), key=lambda tr: tr.id)
        if len(tracks) < 2:
            return
        current = [tr.visible or tr.id in missed_in_view for tr in tracks]
        memory = [not now and tr.id not in losing for tr, now in zip(tracks, current)]
        cut_near = [tr.visible and tr.cut_edges is not None and bool(tr.cut_edges[_NEAR]) for tr in tracks]

        def may_fuse(i: int, j: int) -> bool:
            return (current[i] and current[j]) or (cut_near[i] and memory[j]) or (cut_near[j] and memory[i])

        corners = np.stack([_corners(_fusion_footprint(tr), tr.heading) for tr in tracks])    # (N, 4, 2)
        fused: set[int] = set()
        for i, a in enumerate(tracks[:-1]):
            if a.id in fused:
                continue
            j = i + 1
            while j < len(tracks):
                others = _edges_along(corners[j:], np.array([a.heading]))[0]            # (N - j, 4)
                shares = _overlap_shares(_fusion_footprint(a), others)
                hits = [k for k in np.flatnonzero(shares >= c.fuse_overlap)
                        if tracks[j + k].id not in fused and may_fuse(i, j + k)]
                if not hits:
                    break
                j += hits[0]
                self._absorb(a, tracks[j], others[hits[0]])
                fused.add(tracks[j].id)
                j += 1
        self.tracks = [track for track in self.tracks if track.id not in fused]

    def _fuse_or_lose(self, losing: set[int]) -> None:
        """Tracks in ``losing`` (measured, missed in view too long): each is fused into the first measured
        track seen this frame, in id order, that lies beside it (``fragment_gap_m``; along the path they
        share ``_FRAGMENT_ALONG_SHARE`` of the shorter extent), which keeps its id, else lost (with poses,
        kept a while for ``_revive``). Only into a track seen: two unseen ones would be lost together, and
        an older id taking over the track seen moved an id from one desk object to the next (TUM fr1/rpy:
        a track's map positions 23 cm apart)."""
        c = self.config
        seen = sorted((tr for tr in self.tracks if tr.extent_measured and tr.visible), key=lambda tr: tr.id)
        gone: set[int] = set()
        for track in sorted((tr for tr in self.tracks if tr.id in losing), key=lambda tr: tr.id):
            corners = _corners(_fusion_footprint(track), track.heading)
            for keeper in seen:
                edges = _edges_along(corners[None], np.array([keeper.heading]))[0, 0]   # along keeper's axes
                if _side_by_side(_fusion_footprint(keeper), edges, _FRAGMENT_ALONG_SHARE, c.fragment_gap_m):
                    # the part of the obstacle still seen carries it on: the unseen part's id and extent join it
                    self._absorb(keeper, track, edges)
                    break
            else:
                self.events.append(f"lost id {track.id}")
                if self.pose_mode != "none":
                    self._lost.append(track)
            gone.add(track.id)
        self.tracks = [track for track in self.tracks if track.id not in gone]

    def _absorb(self, a: Track, b: Track, other: np.ndarray) -> None:
        """Fuse track ``b`` into track ``a`` (``_fuse_overlapping``); ``other``: b's footprint [near, far,
        right, left] along a's axes [m]."""
        # a footprint (no height) never widens a measured extent: the measured one is kept
        taken = np.zeros(6, dtype=bool)  # the state entries that come from b
        if b.measured and not a.measured:
            taken[_EDGES] = True
        elif a.measured == b.measured:
            taken[_EDGES] = [other[0] < a.state[_NEAR], other[1] > a.state[_FAR],
                             other[2] < a.state[_RIGHT], other[3] > a.state[_LEFT]]
        taken[_HEIGHT] = b.measured and (not a.measured or b.state[_HEIGHT] > a.state[_HEIGHT])
        a.state[_EDGES] = np.where(taken[_EDGES], other, a.state[_EDGES])
        a.state[_HEIGHT] = b.state[_HEIGHT] if taken[_HEIGHT] else a.state[_HEIGHT]
        # the shadow behind the far edge is that of the track the far edge came from (None: the next
        # whole look, in this very frame if it sees a whole, tells)
        a.shadow_look = b.shadow_look if taken[_FAR] else a.shadow_look
        # Each entry keeps the variance of the track it came from, uncorrelated with the rest: the
        # larger of both, as before, held a box's near edge at a young fragment's sigma (1.4 cm
        # instead of 0.4) as long as the box kept splitting, and that sigma closed its window.
        for k in np.flatnonzero(taken):
            a.covariance[k, :] = a.covariance[:, k] = 0.0
            a.covariance[k, k] = b.covariance[k, k]
        a.is_obstacle = a.is_obstacle or b.is_obstacle
        a.crossable = a.crossable and b.crossable
        a.far_side_seen = a.far_side_seen and b.far_side_seen
        if b.far_pending_m is not None:  # b's unsettled far edge, moved onto a's axes
            a.far_pending_m = max(a.far_pending_m or -math.inf, other[1] + b.far_pending_m - b.state[_FAR])
        a.far_growth_streak = max(a.far_growth_streak, b.far_growth_streak)
        a.measured = a.measured or b.measured
        a.class_judged = a.class_judged or b.class_judged
        a.frames_seen += b.frames_seen
        if b.visible and not a.visible:  # seen this frame as b
            a.visible, a.last_seen_t, a.last_obstacle = True, b.last_seen_t, b.last_obstacle
            a.seen_map_xy, a.missed_frames, a.missed_since_t = b.seen_map_xy, 0, None
            a.seen_edges, a.cut_edges = other.copy(), b.cut_edges
        a.former_ids = (*a.former_ids, b.id, *b.former_ids)
        self.events.append(f"fused id {b.id} into id {a.id}")

    def _note_hidden_floor(self, planar: PlanarPose, camera_height: float) -> None:
        """Keep, for each measured track seen whole this frame (its far edge in view, not in doubt), the
        look with the shortest occlusion shadow: the ray over its top far edge meets the floor far x top /
        (H - top) beyond it (far from the point below the camera, H the camera's height). The camera nears
        an obstacle as the user walks, so that look saw the most of the floor behind it. The far edge is
        taken along gait x and the shadow laid along the track's axes: the two differ by the cosine of
        the heading between them, which the turn rule keeps small."""
        for track in self.tracks:
            if not (track.visible and track.measured and track.far_side_seen and not track.far_growth_streak
                    and "far" not in track.last_obstacle.get("border", ())):
                continue
            far = float(self._edges_now(track, planar)[1])
            if far <= 0.0:
                continue
            look = (far, camera_height)
            if track.shadow_look is None or _shadow(look, track) < _shadow(track.shadow_look, track):
                track.shadow_look = look

    def _occlusion_shadows(self, planar: PlanarPose, camera_height: float | None) -> list[list[float]]:
        """The floor each measured obstacle track hides from the camera, (near, far, right, left) in the
        gait frame [m]: from its near edge to where the ray over its top far edge meets the floor. A
        detection there without any height (placed by its footprint) is that obstacle seen through the
        ground's hole, not a second obstacle behind it in the landing zone."""
        if not camera_height:
            return []
        shadows = []
        for track in self.tracks:
            top = track.state[_HEIGHT]
            if not (track.measured and track.is_obstacle and 0.0 < top < camera_height):
                continue
            near, far, right, left = self._edges_now(track, planar)
            scale = camera_height / (camera_height - top)
            shadows.append([near, max(far, far * scale), min(right, right * scale), max(left, left * scale)])
        return shadows

    def _edges_now(self, track: Track, planar: PlanarPose, far_m: float | None = None,
                   widen_cut: bool = False) -> np.ndarray:
        """The track's footprint [near, far, right, left] in the gait frame ``planar`` [m]; with
        ``far_m``, its far edge there instead (along the track axes). ``widen_cut``: where this frame's
        look was cut, out to where that look reached, if the filtered edge lies inside it: what is
        reported and queried, so a wide detection cut at the image border and matched to a track beside
        the corridor is not reported beside it (polylidar basement frame 3 was called free, --tracking
        visual); the filter itself keeps the edge, which would otherwise only ever grow."""
        edges = track.state[_EDGES] if far_m is None else np.array([track.state[_NEAR], far_m, *track.state[2:4]])
        if widen_cut and track.seen_edges is not None and track.cut_edges is not None:
            seen = track.seen_edges
            widened = np.array([min(edges[0], seen[0]), max(edges[1], seen[1]), min(edges[2], seen[2]),
                                max(edges[3], seen[3])])
            edges = np.where(track.cut_edges, widened, edges)
        local = planar.from_map(_corners(edges, track.heading))
        return np.array([local[:, 0].min(), local[:, 0].max(), local[:, 1].min(), local[:, 1].max()])

    # ----------------------------------------------------------------- output
    def _report(self, planar: PlanarPose, t: float) -> tuple[list[dict], list[dict]]:
        """The SPEC obstacle entries of every track and the merged ones, and those of them still
        ahead: not crossed, near edge in front of the point below the camera (the feet have not
        reached it), which merging and the path decision consider."""
        out, ahead = [], []
        half = self.view.corridor_width_m / 2.0
        for track in sorted(self.tracks, key=lambda tr: tr.id):
            edges = self._edges_now(track, planar, widen_cut=True)
            entry = {k: v for k, v in track.last_obstacle.items() if k not in _MEASURED_KEYS}
            if not track.visible:
                for k in _PIXEL_KEYS:
                    entry.pop(k, None)
            entry.update({"id": track.id, "is_obstacle": track.is_obstacle, "visible": track.visible,
                          "crossed": track.crossed,
                          "in_path": bool(edges[2] <= half and edges[3] >= -half)})
            if track.extent_measured:
                entry.update({"distance_min_m": round(float(edges[0]), 4), "distance_max_m": round(float(edges[1]), 4),
                              "lateral_min_m": round(float(edges[2]), 4), "lateral_max_m": round(float(edges[3]), 4),
                              "width_m": round(float(edges[3] - edges[2]), 4)})
                # an obstacle of unknown height is never crossable
                entry["crossable"] = False
            if track.measured:
                entry["height_m"] = round(float(track.state[_HEIGHT]), 4)
                entry["crossable"] = is_crossable({**entry, "border": []}, self.path) and track.crossable
            sigma = np.sqrt(np.diag(track.covariance))
            entry["track"] = {"age_frames": track.frames_seen, "age_s": round(t - track.born_t, 4),
                              "last_seen_t": track.last_seen_t, "missed_frames": track.missed_frames,
                              "distance_sigma_m": round(float(sigma[_NEAR]), 4),
                              "height_sigma_m": round(float(sigma[_HEIGHT]), 4)}
            hidden = _hidden_beyond(track)
            if track.shadow_look is not None and math.isfinite(hidden):
                entry["track"]["hidden_beyond_m"] = round(hidden, 4)
            if self.pose_mode == "none":
                entry["track"]["speed_m_s"] = round(float(track.state[_SPEED]), 4)
            else:
                entry["track"]["map_xy_m"] = [round(v, 4) for v in _map_centre(track.state[_EDGES], track.heading)]
                if track.seen_map_xy is not None:
                    entry["track"]["seen_map_xy_m"] = [round(v, 4) for v in track.seen_map_xy]
            if track.visible and "distance_min_m" in track.last_obstacle:
                entry["measured"] = {k: track.last_obstacle[k] for k in _GEOMETRY_KEYS if k in track.last_obstacle}
            out.append(entry)
            if not track.crossed and edges[0] > 0.0:
                ahead.append(entry)
        corridor = [o for o in ahead if o["is_obstacle"] and o["in_path"] and "height_m" in o]
        for merged in merge_obstacles(corridor, self.path, next_id=0):
            key = frozenset(merged["merged_from"])
            if key not in self._merged_ids:
                self._merged_ids[key] = self._next_id
                self._next_id += 1
            merged["id"] = self._merged_ids[key]
            merged["crossed"] = False
            merged["crossable"] = is_crossable(merged, self.path)
            for o in out:
                if o["id"] in merged["merged_from"]:
                    o["merged_into"] = merged["id"]
            out.append(merged)
            ahead.append(merged)
        return out, ahead

    # ----------------------------------------------------------------- step query
    def query(self, t: float, trailing_foot_m: float | None = None) -> StepQuery:
        """What lies ahead of the exoskeleton at time ``t`` [s, the source's clock], in the gait frame
        of the newest pose (with leg steps since the last frame applied); ``trailing_foot_m`` is the
        trailing heel along gait x from the controller's kinematics [m] (default: the config's)."""
        trailing = self.config.trailing_foot_m if trailing_foot_m is None else trailing_foot_m
        reasons = []
        age = math.inf if self._last_frame_t is None else max(0.0, t - self._last_frame_t)
        if self._last_frame_t is None:
            reasons.append("no frame yet")
        elif age > self.config.stale_s:
            reasons.append("stale")
        if self._last_frame_t is not None and not self._ground_detected:
            reasons.append("no ground")
        if self.pose_mode != "none":
            if self._planar is None:
                reasons.append("pose lost")
            elif self._pose_confidence < self.config.min_pose_confidence or self._pose_label == "extrapolated":
                reasons.append("low pose confidence")
            if self._rebuilding_frames:
                reasons.append("memory rebuilding")
        planar = self._planar if self.pose_mode != "none" and self._planar is not None else PlanarPose(0.0, 0.0, 0.0)
        if self.pose_mode == "fused" and self._leg_motion is not None:
            planar = planar.compose(self._leg_motion)   # the steps since the newest frame
        ahead = []
        for track in self.tracks:
            far_in_doubt = track.far_growth_streak > 0
            if far_in_doubt and not track.visible:
                # out of view no frame can settle the far edge: the farthest one seen, conservatively
                edges, far_in_doubt = self._edges_now(track, planar, max(track.far_pending_m, track.state[_FAR])), False
            else:
                edges = self._edges_now(track, planar, widen_cut=True)
            if self.pose_mode == "none":
                drift = track.state[_SPEED] * max(0.0, t - track.last_update_t)
                edges = edges + np.array([drift, drift, 0.0, 0.0])
            sigma = np.sqrt(np.diag(track.covariance))
            half = self.view.corridor_width_m / 2.0
            ahead.append(ObstacleAhead(
                id=track.id, is_obstacle=track.is_obstacle, distance_min_m=float(edges[0]),
                distance_max_m=float(edges[1]), lateral_min_m=float(edges[2]), lateral_max_m=float(edges[3]),
                height_m=float(track.state[_HEIGHT]) if track.measured else 0.0,
                distance_sigma_m=float(sigma[_NEAR]), height_sigma_m=float(sigma[_HEIGHT]), measured=track.measured,
                in_path=bool(edges[2] <= half and edges[3] >= -half), crossable=track.crossable and track.measured,
                # a far edge seen beyond the track's and not yet settled leaves the depth in doubt
                far_side_seen=track.far_side_seen and not far_in_doubt, visible=track.visible,
                crossed=track.crossed or bool(edges[1] < trailing),
                last_seen_s=track.last_seen_t, former_ids=track.former_ids,
                hidden_beyond_m=_hidden_beyond(track)))
        ahead.sort(key=lambda o: o.distance_min_m)
        return StepQuery(t=t, obstacles=tuple(ahead), ground_detected=self._ground_detected,
                         free_length_m=float(self._free_length), newest_observation_age_s=age,
                         pose_source=self._pose_label, pose_confidence=float(self._pose_confidence),
                         trustworthy=not reasons, reasons=tuple(reasons))


def _shadow(look: tuple[float, float], track: Track) -> float:
    """The floor [m] the track's top (its filtered height) hides beyond its far edge from ``look`` (far
    edge ahead of the point below the camera, camera height) [m]; inf when the top reaches the camera."""
    far, camera_height = look
    top = max(0.0, float(track.state[_HEIGHT]))
    return far * top / (camera_height - top) if top < camera_height else math.inf


def _hidden_beyond(track: Track) -> float:
    """Floor beyond the track's far edge that no frame has seen [m] (``ObstacleAhead.hidden_beyond_m``);
    0 before a whole, measured look."""
    return 0.0 if track.shadow_look is None or not track.measured else _shadow(track.shadow_look, track)


def _edges_along(corners: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """Footprints [near, far, right, left] of map corners (D, 4, 2) along axes of each map heading
    (T,) [rad]: shape (T, D, 4) [m]."""
    c, s = np.cos(headings)[:, None, None], np.sin(headings)[:, None, None]
    x = corners[None, :, :, 0] * c + corners[None, :, :, 1] * s
    y = -corners[None, :, :, 0] * s + corners[None, :, :, 1] * c
    return np.stack([x.min(axis=2), x.max(axis=2), y.min(axis=2), y.max(axis=2)], axis=2)


def _corners(edges: np.ndarray, heading: float) -> np.ndarray:
    """The four map corners (4, 2) of a footprint [near, far, right, left] along map heading ``heading`` [m]."""
    corners = np.array([[edges[0], edges[2]], [edges[0], edges[3]], [edges[1], edges[2]], [edges[1], edges[3]]])
    c, s = math.cos(heading), math.sin(heading)
    return corners @ np.array([[c, s], [-s, c]])


def _fusion_footprint(track: Track) -> np.ndarray:
    """The footprint [near, far, right, left] along the track axes [m] that ``Tracker._fuse_overlapping``
    compares: this frame's detection when one was seen, else the filtered one. Not their union: a
    filtered state still on its way from an old place (an artefact's footprint 0.6 m to the side that a
    box's top part was matched to) made a union spanning both, and the fusion put the box's near edge
    37 cm nearer (simulated trial 166 of seed 2026 turned: "too long")."""
    return track.state[_EDGES] if track.seen_edges is None else track.seen_edges


def _overlap_shares(a: np.ndarray, others: np.ndarray, floor_m: float = 0.01) -> np.ndarray:
    """Area footprint ``a`` [near, far, right, left] shares with each of ``others`` (M, 4), over the
    smaller one's, shape (M,); each side taken as at least ``floor_m`` (a footprint measured from one
    row of pixels has no depth)."""
    def grown(e):
        return _grown(e[..., [0, 2]], e[..., [1, 3]], floor_m)   # (..., 2) lower and upper (x, y)
    (a_lo, a_hi), (o_lo, o_hi) = grown(np.asarray(a)), grown(others)
    overlap = np.clip(np.minimum(a_hi, o_hi) - np.maximum(a_lo, o_lo), 0.0, None).prod(axis=-1)
    smaller = np.minimum((a_hi - a_lo).prod(axis=-1), (o_hi - o_lo).prod(axis=-1))
    return overlap / smaller


def _world_plane(pose, up_camera: np.ndarray, camera_height: float) -> tuple[np.ndarray, float]:
    """The ground plane of a camera at world_T_camera ``pose`` that sees it with normal ``up_camera``
    (optical frame) ``camera_height`` [m] below: its world normal n and offset d (n . p = d) [m]."""
    normal = matrix_from_quaternion_wxyz(pose.orientation_wxyz) @ (up_camera / np.linalg.norm(up_camera))
    return normal, float(normal @ pose.position) - camera_height


def _plane_change(pose, reference: tuple[np.ndarray, float], plane: tuple[np.ndarray, float]) -> tuple[float, float]:
    """How far ``plane`` lies from ``reference`` (world normal, offset): the angle between their normals
    [deg] and how much higher the camera at ``pose`` stands above ``plane`` than above ``reference`` [m]."""
    (ref_normal, ref_offset), (normal, offset) = reference, plane
    angle = math.degrees(math.acos(float(np.clip(normal @ ref_normal, -1.0, 1.0))))
    return angle, float(normal @ pose.position - offset) - float(ref_normal @ pose.position - ref_offset)


def _grown(lo, hi, floor_m: float):
    """Intervals [lo, hi] widened about their centres to at least ``floor_m`` [m] (arrays broadcast)."""
    centre, half = 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 0.5 * floor_m)
    return centre - half, centre + half


def _side_by_side(a: np.ndarray, b: np.ndarray, along_share: float, max_gap_m: float,
                  floor_m: float = 0.01) -> bool:
    """Whether footprints ``a`` and ``b`` [near, far, right, left] [m] lie side by side: their along-path
    extents share ``along_share`` of the shorter one (each at least ``floor_m`` deep) and the lateral gap
    between them is at most ``max_gap_m`` [m]."""
    (a_lo, a_hi), (b_lo, b_hi) = _grown(a[0], a[1], floor_m), _grown(b[0], b[1], floor_m)
    shared = max(min(a_hi, b_hi) - max(a_lo, b_lo), 0.0)
    gap = max(b[2] - a[3], a[2] - b[3])
    return bool(shared >= along_share * min(a_hi - a_lo, b_hi - b_lo) and gap <= max_gap_m)


def _map_centre(edges: np.ndarray, heading: float) -> tuple[float, float]:
    """Centre of a footprint [near, far, right, left] along axes of map heading ``heading`` [rad], on the map [m]."""
    a, b = 0.5 * (edges[0] + edges[1]), 0.5 * (edges[2] + edges[3])
    c, s = math.cos(heading), math.sin(heading)
    return float(c * a - s * b), float(s * a + c * b)


def _ground_view(intrinsics: Intrinsics, up: np.ndarray, height: float | None, view: ViewGeometry) -> np.ndarray | None:
    """The camera's footprint on the ground in the gait frame: a polygon (N, 2) [m] through the
    image border's rays, cut at the candidate range; None without a camera height."""
    if height is None or height <= 0.0:
        return None
    w, h = intrinsics.width, intrinsics.height
    border = ([(u, 0.0) for u in np.linspace(0, w - 1, 5)] + [(w - 1.0, v) for v in np.linspace(0, h - 1, 5)[1:]]
              + [(u, h - 1.0) for u in np.linspace(w - 1, 0, 5)[1:]]
              + [(0.0, v) for v in np.linspace(h - 1, 0, 5)[1:-1]])
    axes = gait_axes(up)
    points = []
    for u, v in border:
        ray = np.array([(u - intrinsics.ppx) / intrinsics.fx, (v - intrinsics.ppy) / intrinsics.fy, 1.0])
        down = -(ray @ axes[2])
        along = np.array([ray @ axes[0], ray @ axes[1]])
        if down <= 1e-6:
            # the ray misses the floor: the view reaches the candidate range along its direction
            norm = np.linalg.norm(along)
            points.append(along / max(norm, 1e-9) * view.max_distance_m)
            continue
        points.append(along * (height / down))
    return np.array(points)


def _in_view(point: np.ndarray, polygon: np.ndarray, view: ViewGeometry, margin: float) -> bool:
    """Whether a ground point lies inside the view polygon by ``margin``, beyond the self zone and
    within the candidate range."""
    if point[0] > view.max_distance_m - margin or np.hypot(*point) < view.self_zone_m + margin:
        return False
    edges = np.roll(polygon, -1, axis=0) - polygon
    rel = point - polygon
    cross = edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0]
    lengths = np.linalg.norm(edges, axis=1)
    valid = lengths > 1e-9
    signed = cross[valid] / lengths[valid]
    # the polygon's orientation depends on the image's handedness in the gait frame
    return bool(np.all(signed >= margin) or np.all(signed <= -margin))


_COVER_SAMPLES = 7  # per side of the grid that measures how much of a footprint some rectangles cover
_MOSTLY = 0.5  # the share of a footprint some rectangles must cover for it to lie mostly within them


def _detections(obstacles: list[dict]) -> list[dict]:
    """A frame's obstacles as the tracker takes them: not the merged entries (eq. 1-2 merges the tracks
    again), and an obstacle cut at a step (``merged_by: "step"``) whole, in place of its parts: the cut
    comes and goes between frames, and a track flipping between a whole and its parts would be lost
    and born again."""
    wholes = {o["id"] for o in obstacles if o.get("merged_by") == "step"}
    out = []
    for o in obstacles:
        if o["id"] in wholes:
            out.append({k: v for k, v in o.items() if k not in ("merged_from", "merged_by")})
        elif "merged_from" not in o and o.get("merged_into") not in wholes:
            out.append(o)
    return out


def _covered_share(footprint, parts, margin_m: float) -> float:
    """The share of a ground footprint (near, far, right, left) lying within ``margin_m`` of the union
    of the rectangles ``parts`` (the user's soles, the floor a leg or an obstacle hides), each (near,
    far, right, left) in the gait frame [m], on a grid of points over the footprint (a leg's shadow
    comes as several rectangles)."""
    if not len(parts):
        return 0.0
    near, far, right, left = footprint
    xs, ys = np.linspace(near, far, _COVER_SAMPLES), np.linspace(right, left, _COVER_SAMPLES)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 1, 2)
    boxes = np.asarray(parts, dtype=np.float64) + np.array([-margin_m, margin_m, -margin_m, margin_m])
    inside = ((grid[..., 0] >= boxes[:, 0]) & (grid[..., 0] <= boxes[:, 1])
              & (grid[..., 1] >= boxes[:, 2]) & (grid[..., 1] <= boxes[:, 3])).any(axis=1)
    return float(inside.mean())


def _mostly_within(obstacle: dict, parts, margin_m: float) -> bool:
    """Whether at least half of a detection's ground footprint lies on the rectangles ``parts``
    (``_covered_share``)."""
    if "distance_min_m" in obstacle:
        footprint = (obstacle["distance_min_m"], obstacle["distance_max_m"],
                     obstacle["lateral_min_m"], obstacle["lateral_max_m"])
    elif "nearest_m" in obstacle and "footprint_lateral_m" in obstacle:
        footprint = (obstacle["nearest_m"], obstacle["nearest_m"], *obstacle["footprint_lateral_m"])
    else:
        return False
    return _covered_share(footprint, parts, margin_m) >= _MOSTLY
