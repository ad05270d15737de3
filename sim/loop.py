"""The closed loop: the MuJoCo exoskeleton walks a course with perception in the loop.

Every camera period a frame is rendered from the hip camera's current pose (``CameraMujoco``),
``Perception.process`` and the ``Tracker`` run on it exactly as on a real camera, and before every
step the gait controller gets only what ``Tracker.query`` publishes. The controller's commands are
tracked by ``execute_step`` through ``ExoInterfaceMujoco``; its ``wait`` is where physics advances,
the pelvis guide follows the stance leg and the camera frames are taken. See ``docs/sim.md``.
"""

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from exocross.control import ExoConfig, GaitController, GaitPhase, StepEvent, execute_step
from exocross.control.controller import StepCommand
from exocross.control.joint_pid import leg_slice
from exocross.control.kinematics import ankle_ahead_of_hip, leg_points
from exocross.control.trajectory import step_end_pose
from exocross.pipeline.path import landing_group
from exocross.pipeline.perception import Perception, PerceptionConfig
from exocross.pipeline.poses import RecordedPoses
from exocross.pipeline.tracking import Tracker, ViewGeometry

from .camera import CameraMujoco, SimCameraConfig
from .errors import SimConfigError
from .exo import ExoInterfaceMujoco
from .model import SIDES, CourseBox, SimModelConfig
from .user import AbledLeg, AbledLegConfig

_HOLD_PHASES = (GaitPhase.TURN, GaitPhase.STOP)
_CONTACT_M = 1e-3  # MuJoCo reports a contact from zero distance on; allow its solver's slack
_SHADOW_PIECES = 8  # a leg segment's shadow as this many rectangles (one would cover a fan of free floor)
_SHADOW_TOP = 0.8  # leg pieces reaching above this share of the camera's height shadow far out (leg_shadows_m)
_MATCH_M = 0.2  # a tracked near edge this close to a true one is that obstacle (detection, artefact checks)
_MATCH_LATERAL_M = 0.05  # ... where its lateral extent comes this close to the box's (first track)
TOE_CLOSE_M = 0.03  # the paper's failures came with the foot this close to the obstacle


@dataclass(frozen=True, kw_only=True)
class Course:
    """What the exoskeleton walks: obstacle boxes on the floor and, per box, whether it is meant to be crossed."""

    boxes: tuple[CourseBox, ...]
    """The obstacles, nearest first along +x; the body starts with its hips at x = 0."""
    crossable: tuple[bool, ...]
    """Per box: True when the exoskeleton can and should step over it; False when the right answer is
    to turn or stop before it."""

    def __post_init__(self):
        if len(self.boxes) != len(self.crossable):
            raise SimConfigError(f"course: {len(self.boxes)} boxes but {len(self.crossable)} crossable flags")


@dataclass(frozen=True, kw_only=True)
class TrialConfig:
    """One closed-loop trial's settings."""

    exo: ExoConfig = field(default_factory=ExoConfig)
    """The controller's settings; ``planner.camera_ahead_of_hip_m`` is replaced by the simulated mount's."""
    body: SimModelConfig = field(default_factory=SimModelConfig)
    """The simulated body and camera mount."""
    camera: SimCameraConfig = field(default_factory=SimCameraConfig)
    """The simulated depth camera (its seed is replaced by the trial's)."""
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    """Perception and tracking settings; ``path``'s foot length, longest step, clearance and margin are
    replaced by the exoskeleton's (``exo``), so that perception's crossability verdict is the exoskeleton's."""
    user: AbledLegConfig = field(default_factory=AbledLegConfig)
    """How the simulated user moves the abled leg."""
    camera_rate_hz: float = 15.0
    """Frames per second [1/s]."""
    settle_s: float = 0.2
    """Physics run before the first frame [s]: right after a reset the guide carries no weight and the
    accelerometer reads free fall."""
    weight_support: float | None = 0.8
    """Fraction of the body's weight the pelvis guide carries (``ExoInterfaceMujoco.set_weight_support``);
    None holds the hips at the stance leg's planned height instead."""
    max_steps: int = 16
    """The trial ends after this many commanded steps."""
    max_holds: int = 3
    """The trial ends after this many TURN or STOP decisions in a row (the pose held each time)."""
    max_time_s: float = 60.0
    """The trial ends at this simulated time [s]."""
    done_beyond_m: float = 0.3
    """The trial ends once both heels are this far beyond the last obstacle's far edge [m]."""
    accel_noise_m_s2: float = 0.0
    """Standard deviation of white noise on each accelerometer axis [m/s^2] (a D435i's is about 0.02)."""
    frame_drop_probability: float = 0.0
    """Chance that a camera frame is lost before perception (USB drops, a busy computer)."""
    keep_frames: bool = False
    """Keep every processed frame in ``TrialResult.kept_frames`` (to save a failed trial as a recording)."""
    foot_sample_period_s: float = 0.01
    """Period of the recorded foot paths (``TrialResult.foot_paths_m``) [s]."""
    device: str = "cpu"
    """Warp device of rendering and perception."""
    pose_mode: str = "recorded"
    """Tracker ego-motion: "recorded" (positional tracking on the simulator's true camera pose, as
    ``Frame.pose``) or "legs" (leg odometry from the heel strikes' ``hip_advance_m``)."""

    def __post_init__(self):
        if self.pose_mode not in ("recorded", "legs"):
            raise SimConfigError(f"trial.pose_mode: expected 'recorded' or 'legs', got {self.pose_mode!r}")
        if not 0.0 <= self.frame_drop_probability < 1.0 or self.accel_noise_m_s2 < 0.0:
            raise SimConfigError(f"trial: expected frame_drop_probability in [0, 1) and accel_noise_m_s2 >= 0, "
                                 f"got {self.frame_drop_probability!r}, {self.accel_noise_m_s2!r}")
        if not (self.camera_rate_hz > 0.0 and self.settle_s >= 0.0 and self.max_steps > 0 and self.max_holds > 0
                and self.max_time_s > 0.0 and self.foot_sample_period_s > 0.0):
            raise SimConfigError(f"trial: expected a positive camera rate, step and hold counts and time, got {self!r}")


@dataclass(frozen=True, kw_only=True)
class ObstacleOutcome:
    """What happened at one obstacle of the course."""

    crossable: bool
    """The course's intent (``Course.crossable``)."""
    crossed: bool
    """Both heels ended beyond its far edge."""
    contact: bool
    """A foot touched it."""
    min_clearance_m: float
    """Smallest signed distance of either foot to it over the trial [m] (1.0: never within 1 m)."""
    detection_distance_m: float | None
    """Its near edge ahead of the point below the camera in the first frame the tracker reported it
    [m], None if never."""
    toe_close_frames: int = 0
    """Frames with a toe within ``TOE_CLOSE_M`` before its near face, after it was first reported."""
    toe_close_same_track: int = 0
    """Of those, the frames that still reported the track first reported for it (its id, or the id of
    the older track it was fused into)."""
    toe_close_near_error_m: float | None = None
    """Largest |near edge error| of that track over those frames [m]; None without such a frame."""

    @property
    def success(self) -> bool:
        """Crossable: crossed without contact; not crossable: neither crossed nor touched."""
        return (self.crossed if self.crossable else not self.crossed) and not self.contact


@dataclass(frozen=True, kw_only=True)
class TrialResult:
    """The outcome and timing of one trial."""

    success: bool
    """Every obstacle's ``ObstacleOutcome.success`` and no artefact-triggered crossing."""
    obstacles: tuple[ObstacleOutcome, ...]
    """Per course box."""
    steps: int
    """Steps commanded (TURN / STOP holds not counted)."""
    phases: tuple[str, ...]
    """The phase of every ``before_step`` decision, in order."""
    transitions: tuple[str, ...]
    """The controller's transition log, one line each: ``t source -> target (reason)``."""
    crossing_reasons: tuple[str, ...] = ()
    """The command reason of every crossing step (affected, then abled), in order: it says where the
    heels land when the floor behind the obstacle was hidden from the camera."""
    turned: bool
    """The controller entered TURN."""
    stopped: bool
    """The controller entered STOP."""
    final_phase: str
    """The phase of the last decision."""
    artifact_crossings: int
    """Crossing steps started with no course box near where the controller meant to cross."""
    frames: int
    """Camera frames rendered and processed."""
    sim_time_s: float
    """Simulated time [s]."""
    frame_ms: float
    """Median wall time per camera frame: render, perception and tracking [ms]."""
    render_ms: float
    """Median wall time of the render alone [ms]."""
    wall_s: float
    """Wall time of the whole trial [s]."""
    end_reason: str
    """Why the trial ended."""
    frames_dropped: int = 0
    """Camera frames lost before perception (``TrialConfig.frame_drop_probability``)."""
    frame_times_ms: tuple[float, ...] = ()
    """Wall time of every processed frame: render, perception and tracking [ms]."""
    foot_paths_m: np.ndarray | None = None
    """Heel and toe of both feet over the trial in the world's x-z plane [m], shape (S, 2, 2, 2): sample,
    side (``SIDES`` order), point (heel, toe), (x, z); one sample every ``foot_sample_period_s``."""
    crossing_errors_m: tuple[tuple[float, float, float], ...] = ()
    """Per crossing started on a course box: the errors of what it was planned on, (near edge, depth,
    height) measured minus true [m], the truth being the box and those following it closer than eq. 1's
    gap (what one step carries the foot over)."""
    kept_frames: tuple = ()
    """The processed frames (``pipeline.frame.Frame``) when ``TrialConfig.keep_frames``, else empty."""


def leg_shadows_m(sim: ExoInterfaceMujoco, body: SimModelConfig) -> tuple[list[list[float]], list[list[float]]]:
    """The floor the thighs, shanks and feet hide from the camera, as rectangles (near, far, right, left)
    in the gait frame [m]: each segment in ``_SHADOW_PIECES`` pieces projected from the camera onto the
    floor and widened by the segment's half width there (an exoskeleton knows them from its encoders and
    its mount). A swinging shank, or a foot lifted over an obstacle, seen against the floor otherwise
    makes a candidate well beyond the foot.

    Returns:
        (near, far): ``near`` the pieces wholly below ``_SHADOW_TOP`` of the camera's height (the
        frame's ``legs_m``); ``far`` the others, their corners projected as if at that height (the
        frame's ``legs_far_m``): their true shadow runs out to the horizon. A thigh raised for a crossing
        fills the lower image and the floor beside it came out as a 0.6 m candidate without height in the
        path; but such a shadow also covers real obstacles ahead in the path (a 1.14 m strip's far part
        was not seen, and the strip was crossed on its near part), so only detections without height
        count as hidden there.
    """
    camera = sim.camera_position()
    ankle_height = sim.exo.leg.ankle_height_m
    near, far = [], []

    def add(points: np.ndarray, radius: float) -> None:
        """``points`` (P, K, 3): each piece's corners."""
        for piece in points:
            high = piece[:, 2].max() >= _SHADOW_TOP * camera[2]
            # where the ray through each corner meets the floor
            scale = camera[2] / (camera[2] - np.minimum(piece[:, 2], _SHADOW_TOP * camera[2]))
            floor = (piece - camera) * scale[:, None]
            spread = radius * scale.max()
            rectangle = [float(floor[:, 0].min() - spread), float(floor[:, 0].max() + spread),
                         float(floor[:, 1].min() - spread), float(floor[:, 1].max() + spread)]
            (far if high else near).append(rectangle)

    steps = np.linspace(0.0, 1.0, _SHADOW_PIECES + 1)[:, None]
    ankles = sim.ankle_positions()
    for side, axes, sole in zip(SIDES, sim.leg_axes(), sim.sole_points()):
        for (top, bottom), radius in zip(((axes[0], axes[1]), (axes[1], axes[2])),
                                         (body.thigh_radius_m, body.shank_radius_m)):
            line = top + steps * (bottom - top)
            add(np.stack([line[:-1], line[1:]], axis=1), radius)
        # the foot: its sole from heel to toe and its top an ankle height above, across the foot's width
        heel, toe = (np.array([x, ankles[side][1], z]) for x, z in sole)
        along = toe - heel
        up = np.array([-along[2], 0.0, along[0]]) / max(np.linalg.norm(along), 1e-9)
        line = heel + steps * along
        add(np.stack([line[:-1], line[1:], line[:-1] + ankle_height * up, line[1:] + ankle_height * up], axis=1),
            0.5 * body.foot_width_m)
    return near, far


class _Loop:
    """One trial's state: the body, camera, perception, tracker and controller, and the records."""

    def __init__(self, course: Course, config: TrialConfig, seed: int):
        body = config.body
        # the controller's gait frame must sit below the camera, as the tracker's does
        self.exo = replace(config.exo, planner=replace(config.exo.planner,
                                                       camera_ahead_of_hip_m=body.camera_ahead_of_hip_m))
        self.config, self.course = config, course
        # mid-gait, the abled leg ahead: the affected leg's first step is a full one (from feet side by
        # side a short step drags the toe, which hangs at right angles to the shank, through the floor)
        self.start_angles = step_end_pose(np.zeros(4), self.exo.crossing.abled_side, 1.0, self.exo.gait)
        self.sim = ExoInterfaceMujoco(self.exo, course.boxes, config=body, angles_rad=self.start_angles,
                                      pelvis_xz_m=(0.0, _standing_hip_z(self.start_angles, self.exo)))
        self.sim.set_weight_support(config.weight_support)
        self.camera = CameraMujoco(self.sim.model, replace(config.camera, seed=seed), device=config.device)
        # perception's crossability verdict uses the exoskeleton's own limits, as a deployment's config would
        exo = self.exo
        p = replace(config.perception, path=replace(
            config.perception.path, foot_length_m=exo.leg.foot_length_m, max_step_length_m=exo.gait.max_step_length_m,
            max_clearance_m=exo.crossing.max_clearance_m, margin_m=exo.crossing.clearance_margin_m))
        self.perception = Perception(p, device=config.device)
        view = ViewGeometry(self_zone_m=p.ground.self_zone_m, max_distance_m=p.ground.max_candidate_distance_m,
                            corridor_width_m=p.similarity.corridor_width_m)
        source = RecordedPoses() if config.pose_mode == "recorded" else None
        self.tracker = Tracker(p.tracking, pose_mode=config.pose_mode, pose_source=source, path=p.path, view=view)
        self.controller = GaitController(self.exo)
        self.user = AbledLeg(self.exo, config.user, np.random.default_rng([seed, 1]))
        self.period = 1.0 / config.camera_rate_hz
        self.next_frame_t = 0.0
        self.frames = 0
        self.dropped = 0
        self.kept: list = []
        self.noise = np.random.default_rng([seed, 2])
        self.feet: list[np.ndarray] = []
        self.next_foot_t = 0.0
        self.frame_s: list[float] = []
        self.render_s: list[float] = []
        self.last_frame_t = -math.inf
        self.detection: list[float | None] = [None] * len(course.boxes)
        self.first_track: list[int | None] = [None] * len(course.boxes)
        self.toe_close = [[0, 0, None] for _ in course.boxes]  # frames, same track, largest |near error|
        # the guide follows the stance leg: its ankle stays where it was when the step began
        self.stance: str | None = None
        self.planted_ankle: np.ndarray | None = None
        self.command: StepCommand | None = None
        self.step_t = 0.0
        self.held_t: float | None = None  # while holding after a step: the time into it whose pose is held

    # -- the world between control periods

    def wait(self, duration_s: float) -> None:
        """One control period: the user's muscles, physics, the guide over the stance foot, and any camera
        frame due."""
        reading = self.sim.read_joints()
        self.sim.set_user_torques(self.user.torques(self._reference_t(), reading.angles_rad, reading.rates_rad_s))
        self.sim.advance(duration_s)
        self._follow_stance(duration_s)
        if self.sim.t >= self.next_foot_t:
            self.feet.append(self.sim.sole_points())
            self.next_foot_t += self.config.foot_sample_period_s
        while self.sim.t >= self.next_frame_t:
            self._frame()
            self.next_frame_t += self.period

    def _follow_stance(self, duration_s: float) -> None:
        if self.stance is None:
            return
        # from the reference, not the measured angles: a guide that follows the measured stance leg feeds
        # its own drift back (the hips move, the stance hip extends, the reference moves on) and runs away
        self.step_t += duration_s
        hip, knee = self.command.reference(self._reference_t())[0][leg_slice(self.stance)]
        ankle = leg_points(hip, knee, self.exo.leg).ankle  # (x, z) ahead of and below the hip axes
        self.sim.set_pelvis_reference(self.planted_ankle[0] - ankle[0], self.planted_ankle[1] - ankle[1])

    def _reference_t(self) -> float:
        """Time into the step whose reference the user and the guide follow."""
        return self.step_t if self.held_t is None else self.held_t

    def plant(self, command: StepCommand) -> None:
        """Fix the stance foot for the step about to start (a hold: the guide stays where it is)."""
        self.command, self.step_t, self.held_t = command, 0.0, None
        self.user.begin(command)
        if command.side is None:
            self.stance = None
            return
        self.stance = "right" if command.side == "left" else "left"
        ankle = self.sim.ankle_positions()[self.stance]
        self.planted_ankle = np.array([ankle[0], ankle[2]])

    def _frame(self) -> None:
        index = self.frames + self.dropped
        if self.noise.random() < self.config.frame_drop_probability:
            self.dropped += 1
            return
        start = time.perf_counter()
        accel = self.sim.camera_accel() + self.noise.normal(0.0, self.config.accel_noise_m_s2, 3)
        frame = self.camera.render(self.sim.data, index=index, t=self.sim.t, accel=accel)
        frame.extras["feet_m"] = self._feet_in_gait_frame()
        frame.extras["legs_m"], frame.extras["legs_far_m"] = leg_shadows_m(self.sim, self.config.body)
        rendered = time.perf_counter()
        if self.config.keep_frames:
            self.kept.append(frame)
        result = self.tracker.update(self.perception.process(frame), frame)
        self.frame_s.append(time.perf_counter() - start)
        self.render_s.append(rendered - start)
        self.frames += 1
        self.last_frame_t = frame.t
        self._note_detections(result.obstacles)
        self._note_toe_close(result.obstacles)

    def _feet_in_gait_frame(self) -> list[list[float]]:
        """Both feet's soles as (near, far, right, left) in the gait frame [m], as an exoskeleton knows them
        from its joint encoders (the heading is the world's x in this guided body)."""
        camera = self.sim.camera_position()
        soles = self.sim.sole_points()
        half = 0.5 * self.config.body.foot_width_m
        ankles = self.sim.ankle_positions()
        feet = []
        for k, side in enumerate(SIDES):
            y = float(ankles[side][1] - camera[1])
            xs = soles[k, :, 0] - camera[0]
            feet.append([float(xs.min()), float(xs.max()), y - half, y + half])
        return feet

    def _note_detections(self, obstacles: list[dict]) -> None:
        camera = self.sim.camera_position()
        nears = [box.x - 0.5 * box.length - camera[0] for box in self.course.boxes]
        for k, box in enumerate(self.course.boxes):
            if self.first_track[k] is not None:
                continue
            near = nears[k]
            # beside the box too: a near edge at the box's distance off to the side is something else;
            # and nearest to this box's near edge of all boxes (a box hidden close behind another is
            # not detected by the other's track)
            right, left = box.y - 0.5 * box.width - camera[1], box.y + 0.5 * box.width - camera[1]
            matches = [o for o in obstacles if o.get("is_obstacle") and "distance_min_m" in o
                       and abs(o["distance_min_m"] - near) < _MATCH_M
                       and min(range(len(nears)), key=lambda b: abs(o["distance_min_m"] - nears[b])) == k
                       and o["lateral_min_m"] < left + _MATCH_LATERAL_M
                       and o["lateral_max_m"] > right - _MATCH_LATERAL_M]
            if matches and self.detection[k] is None:
                self.detection[k] = near
            # a merged entry's id is the frame's, not a track's
            tracks = [o for o in matches if "merged_from" not in o]
            if tracks:
                self.first_track[k] = min(tracks, key=lambda o: abs(o["distance_min_m"] - near))["id"]

    def _note_toe_close(self, obstacles: list[dict]) -> None:
        """With a toe within ``TOE_CLOSE_M`` before a reported box: is its first track still reported, and
        how far off is that track's near edge (the paper's main failure)."""
        camera_x = self.sim.camera_position()[0]
        toes = self.sim.sole_points()[:, 1, 0]
        for k, box in enumerate(self.course.boxes):
            if self.first_track[k] is None:
                continue
            face = box.x - 0.5 * box.length
            if not any(0.0 <= face - toe <= TOE_CLOSE_M for toe in toes):
                continue
            record = self.toe_close[k]
            record[0] += 1
            # the first track, or the older one it was fused into (which carries its id in former_ids)
            first = self.first_track[k]
            ids = {tr.id for tr in self.tracker.tracks if tr.id == first or first in tr.former_ids}
            track = [o for o in obstacles if o["id"] in ids and "distance_min_m" in o and "merged_from" not in o]
            if track:
                record[1] += 1
                error = abs(track[0]["distance_min_m"] - (face - camera_x))
                record[2] = error if record[2] is None else max(record[2], error)

    # -- what the controller needs from the body

    def trailing_heel_m(self) -> float:
        """The trailing heel along gait x (ahead of the point below the camera) from the joint angles [m]."""
        q = self.sim.read_joints().angles_rad
        leg = self.exo.leg
        ahead = min(float(ankle_ahead_of_hip(*q[leg_slice(side)], leg)) for side in SIDES)
        return ahead - leg.ankle_to_heel_m - self.exo.planner.camera_ahead_of_hip_m

    def hold_until_frame_after(self, t: float, command: StepCommand, ended_s: float) -> None:
        """Keep the pose the step ended on (its landing's yield included: the stance knee that bent to
        let the heel down stays bent, as the user's does) until a frame newer than ``t`` exists: the
        controller starts no crossing on a frame older than the last heel strike."""
        pid = self.controller.pid
        q_end = command.reference(ended_s)[0]
        self.held_t = ended_s  # the user and the guide hold it too
        while self.last_frame_t <= t:
            reading = self.sim.read_joints()
            self.sim.send_torques(pid.torques(q_end, np.zeros_like(q_end), reading.angles_rad, reading.rates_rad_s,
                                              feedback_scale=command.feedback_scale))
            self.wait(pid.config.control_period_s)

    def hold(self, angles: np.ndarray, duration_s: float) -> None:
        """Hold ``angles`` with the controller's joint loop for ``duration_s``, the guide fixed."""
        pid = self.controller.pid
        for _ in range(max(1, round(duration_s / pid.config.control_period_s))):
            reading = self.sim.read_joints()
            self.sim.send_torques(pid.torques(angles, np.zeros(4), reading.angles_rad, reading.rates_rad_s))
            self.sim.advance(pid.config.control_period_s)

    def heels_beyond(self, x: float) -> bool:
        leg = self.exo.leg
        return all(a[0] - leg.ankle_to_heel_m > x for a in self.sim.ankle_positions().values())

    def crossing_target_x(self) -> float | None:
        """World x of the near edge the controller is crossing, from its crossing record and the abled ankle."""
        crossing = self.controller.state.crossing
        if crossing is None:
            return None
        return self.sim.ankle_positions()[self.exo.crossing.abled_side][0] + crossing.near_m


def _standing_hip_z(angles: np.ndarray, exo: ExoConfig) -> float:
    """Hip-axes height that puts the lower ankle ``ankle_height_m`` above the floor [m]."""
    lowest = min(float(leg_points(*angles[leg_slice(side)], exo.leg).ankle[1]) for side in SIDES)
    return exo.leg.ankle_height_m - lowest


def run_trial(course: Course, config: TrialConfig | None = None, seed: int = 0) -> TrialResult:
    """Walk ``course`` in closed loop and report what happened.

    Args:
        course: Obstacles and their intent.
        config: The trial's settings; defaults to ``TrialConfig()``.
        seed: Seeds the camera noise.
    """
    config = config or TrialConfig()
    started = time.perf_counter()
    loop = _Loop(course, config, seed)
    sim, controller, tracker = loop.sim, loop.controller, loop.tracker
    loop.hold(loop.start_angles, config.settle_s)
    loop.next_frame_t = sim.t
    loop.wait(controller.pid.config.control_period_s)  # the first frame
    last_far = max((b.x + 0.5 * b.length for b in course.boxes), default=0.0)
    events: tuple[StepEvent, ...] = ()
    fault = None
    phases: list[str] = []
    crossing_reasons: list[str] = []
    steps = holds = artifact_crossings = 0
    crossing_errors: list[tuple[float, float, float]] = []
    end_reason = "max steps"
    while steps < config.max_steps:
        if sim.t > config.max_time_s:
            end_reason = "max time"
            break
        for event in events:
            tracker.add_step(event)
        query = tracker.query(sim.t, trailing_foot_m=loop.trailing_heel_m())
        command = controller.before_step(query, sim.read_joints(), sim.read_imu(), events, step_fault=fault)
        phases.append(command.phase.name)
        if command.phase in (GaitPhase.CROSS_AFFECTED, GaitPhase.CROSS_ABLED) and command.side is not None:
            crossing_reasons.append(command.reason)
        if command.phase == GaitPhase.CROSS_AFFECTED and phases[-2:-1] != ["CROSS_AFFECTED"]:
            target = loop.crossing_target_x()
            box = min(course.boxes, key=lambda b: abs(b.x - 0.5 * b.length - target), default=None)
            if box is None or abs(box.x - 0.5 * box.length - target) >= _MATCH_M:
                artifact_crossings += 1
            else:  # what the crossing was planned on, against the truth: the box and those following it
                crossing = controller.state.crossing  # closer than eq. 1's gap, which one step crosses
                near = box.x - 0.5 * box.length
                group = landing_group([{"distance_min_m": b.x - 0.5 * b.length, "distance_max_m": b.x + 0.5 * b.length,
                                        "height_m": b.height} for b in course.boxes if b.x - 0.5 * b.length >= near],
                                      loop.perception.config.path)
                depth = max(g["distance_max_m"] for g in group) - near
                crossing_errors.append((target - near, crossing.depth_m - depth,
                                        crossing.height_m - max(g["height_m"] for g in group)))
        if command.phase in _HOLD_PHASES:
            holds += 1
            if holds >= config.max_holds:
                end_reason = f"{command.phase.name} held {holds} times: {command.reason}"
                break
        else:
            holds = 0
            steps += 1
        loop.plant(command)
        result = execute_step(sim, controller.pid, command, loop.wait)
        events, fault = result.events, result.fault
        if events:
            loop.hold_until_frame_after(max(e.t for e in events), command, result.ended_s)
        if course.boxes and loop.heels_beyond(last_far + config.done_beyond_m):
            end_reason = "beyond the last obstacle"
            break
    record = sim.clearance()
    outcomes = tuple(ObstacleOutcome(
        crossable=flag, crossed=loop.heels_beyond(box.x + 0.5 * box.length),
        # the record holds one contact flag for all obstacles: a touched box is one the feet reached
        contact=record.contact and record.min_clearance_m[k] <= _CONTACT_M,
        min_clearance_m=float(record.min_clearance_m[k]), detection_distance_m=loop.detection[k],
        toe_close_frames=loop.toe_close[k][0], toe_close_same_track=loop.toe_close[k][1],
        toe_close_near_error_m=loop.toe_close[k][2])
        for k, (box, flag) in enumerate(zip(course.boxes, course.crossable)))
    log = controller.machine.log
    return TrialResult(
        success=all(o.success for o in outcomes) and artifact_crossings == 0, obstacles=outcomes, steps=steps,
        phases=tuple(phases),
        transitions=tuple(f"{r.t:.3f} {r.source.name} -> {r.target.name} ({r.reason})" for r in log),
        crossing_reasons=tuple(crossing_reasons),
        turned=any(r.target == GaitPhase.TURN for r in log), stopped=any(r.target == GaitPhase.STOP for r in log),
        final_phase=phases[-1] if phases else GaitPhase.NONE.name, artifact_crossings=artifact_crossings,
        frames=loop.frames, sim_time_s=sim.t, frame_ms=1e3 * float(np.median(loop.frame_s)),
        render_ms=1e3 * float(np.median(loop.render_s)), wall_s=time.perf_counter() - started, end_reason=end_reason,
        frames_dropped=loop.dropped, frame_times_ms=tuple(1e3 * s for s in loop.frame_s),
        foot_paths_m=np.array(loop.feet), crossing_errors_m=tuple(crossing_errors), kept_frames=tuple(loop.kept))
