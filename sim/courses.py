"""Randomised courses and trial settings for ``exocross simulate``.

Each trial draws one scenario from ``CourseConfig``:

- **cross**: one box meant to be crossed, height, depth and width drawn from the issue's ranges
  (2-20 cm, 3-30 cm, 10-60 cm), sometimes the floor's colour;
- **pair**: two such boxes in a row, far enough apart for both feet to land between them;
- **too high** / **too long**: one box the exoskeleton must not cross (taller than the swing can clear
  with its margins, or longer than the longest step lands beyond) and has to turn or stop before;
- **shadowed** (drawn only when asked for: ``scenario_weights``' last entry, ``simulate --scenarios``):
  a box 10-20 cm high and, 2-6 cm behind it, a low box (2-5 cm high, 5-12 cm deep) in its occlusion
  shadow: no foot lands between them, so the step must carry the foot over both, and the second is
  hidden at the start (``draws["shadow_hidden_share"]``) until the approach brings it into view.

The sizes that are meant to be crossed and those that are not are kept apart by a gap (e.g. crossable
up to 20 cm high, not crossable from 30 cm), so that the intent is never a coin toss; a box meant to
be crossed is also redrawn until this exoskeleton can cross it, with its planner's perception error and
measured 5 mm taller and deeper, from every start between 2 cm nearer than the gap its approach aims at
and its crossing window's far end, and the abled leg's last step can land in that window
(``crossable_for``: a tall and deep box, 16 x 29 cm say, needs more hip flexion than the joint limits
give, and a 30 cm deep one leaves a window of 1 cm). Boxes crossable only from the ideal start are thus
not drawn at all. Every trial also draws its camera mount (height and pitch), accelerometer noise, the
user's abled-leg step error and the frame-drop rate. A trial is fully determined by (base seed, trial index).
"""

from dataclasses import dataclass, field, replace

import numpy as np

from exocross.control import ExoConfig
from exocross.control.planner import crossable_from_window, crossing_window

from .errors import SimConfigError
from .loop import Course, TrialConfig
from .model import CourseBox

SCENARIOS = ("cross", "pair", "too_high", "too_long", "shadowed")
_SPARE_OVERSHOOT_M = 0.02  # a box meant to be crossed is crossable with the toe this much beyond its target
# ... and measured this much taller and deeper (the tracked depth was 3-4 mm long on a 25 cm deep box)
_SPARE_SIZE_M = 0.005
_GAP_SPACING_M = 0.005  # the starts asked between the window's ends (``crossable_from_window``'s spacing_m)


@dataclass(frozen=True, kw_only=True)
class CourseConfig:
    """Ranges of the randomised courses; each (low, high) pair is drawn uniformly."""

    scenario_weights: tuple[float, ...] = (0.55, 0.15, 0.15, 0.15, 0.0)
    """Relative frequency of the ``SCENARIOS`` (cross, pair, too_high, too_long, shadowed); four weights
    (as before shadowed existed) leave shadowed out."""
    height_m: tuple[float, float] = (0.02, 0.20)
    """Height of a box meant to be crossed [m]."""
    depth_m: tuple[float, float] = (0.03, 0.30)
    """Extent along the walking direction of a box meant to be crossed [m]."""
    width_m: tuple[float, float] = (0.10, 0.60)
    """Extent across the walking direction [m]."""
    too_high_m: tuple[float, float] = (0.30, 0.45)
    """Height of a box too high to cross [m] (the swing clears at most ``CrossingConfig.max_clearance_m``,
    0.30 m, less the 5 cm margin)."""
    too_long_m: tuple[float, float] = (0.80, 1.20)
    """Depth of a box too long to cross [m] (the longest step is 0.70 m)."""
    near_edge_m: tuple[float, float] = (1.1, 1.8)
    """The first box's near edge ahead of the hips at the start [m]."""
    lateral_offset_m: tuple[float, float] = (-0.05, 0.05)
    """The box's centre to the left of the walking line [m]."""
    pair_gap_m: tuple[float, float] = (0.9, 1.3)
    """Free floor between the two boxes of a pair [m]: room to land, walk and approach again."""
    shadowed_gap_m: tuple[float, float] = (0.02, 0.06)
    """Floor between the two boxes of the shadowed scenario [m]: no foot lands there."""
    shadowed_height_m: tuple[float, float] = (0.02, 0.05)
    """Height of the shadowed scenario's low box [m]."""
    floor_colored_probability: float = 0.1
    """Chance that a box has nearly the floor's colour (found by its shape alone)."""
    camera_height_m: tuple[float, float] = (0.80, 0.90)
    """Camera above the floor standing [m]."""
    camera_pitch_deg: tuple[float, float] = (45.0, 60.0)
    """Optical axis below the horizon [deg]."""
    accel_noise_m_s2: tuple[float, float] = (0.0, 0.05)
    """Accelerometer noise per axis [m/s^2]."""
    abled_step_error_sd_m: tuple[float, float] = (0.0, 0.03)
    """Standard deviation of the user's abled-step error [m]."""
    frame_drop_probability: tuple[float, float] = (0.0, 0.1)
    """Share of camera frames lost."""

    def __post_init__(self):
        if len(self.scenario_weights) == len(SCENARIOS) - 1:  # given before "shadowed" existed: never drawn
            object.__setattr__(self, "scenario_weights", (*self.scenario_weights, 0.0))
        if len(self.scenario_weights) != len(SCENARIOS) or min(self.scenario_weights) < 0.0 \
                or sum(self.scenario_weights) <= 0.0:
            raise SimConfigError(f"courses.scenario_weights: expected {len(SCENARIOS)} weights >= 0, not all 0, "
                                 f"got {self.scenario_weights!r}")
        for name in ("height_m", "depth_m", "width_m", "too_high_m", "too_long_m", "near_edge_m", "lateral_offset_m",
                     "pair_gap_m", "shadowed_gap_m", "shadowed_height_m", "camera_height_m", "camera_pitch_deg",
                     "accel_noise_m_s2",
                     "abled_step_error_sd_m", "frame_drop_probability"):
            low, high = getattr(self, name)
            if not low <= high:
                raise SimConfigError(f"courses.{name}: expected (low, high) with low <= high, got {(low, high)!r}")
        if self.scenario_weights[SCENARIOS.index("shadowed")] > 0.0 and self.height_m[1] < 0.10:
            raise SimConfigError(f"courses.height_m: the shadowed scenario's first box is 10 cm or higher, so "
                                 f"height_m must reach 0.10, got {self.height_m!r}")


@dataclass(frozen=True, kw_only=True)
class Trial:
    """One randomised trial: what it is, its course and its settings."""

    index: int
    """Trial number within the run."""
    seed: int
    """Seed of everything random in the trial (the course, the camera noise, the user)."""
    scenario: str
    """One of ``SCENARIOS``."""
    course: Course
    """The obstacles and their intent."""
    config: TrialConfig
    """The trial's settings: the run's base settings with this trial's draws."""
    draws: dict = field(default_factory=dict)
    """The drawn values by name (for reports and saved failures)."""


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(*bounds))


def _box(rng: np.random.Generator, config: CourseConfig, near: float, height: float, depth: float,
         floor_color: tuple[float, float, float]) -> CourseBox:
    if rng.random() < config.floor_colored_probability:
        color = tuple(float(np.clip(c + rng.uniform(-8.0, 8.0), 0.0, 255.0)) for c in floor_color)
    else:
        color = tuple(float(c) for c in rng.uniform(20.0, 235.0, 3))
    return CourseBox(x=near + 0.5 * depth, y=_uniform(rng, config.lateral_offset_m), length=depth,
                     width=_uniform(rng, config.width_m), height=height, color=color)


def crossable_for(exo: ExoConfig, height_m: float, depth_m: float, overshoot_m: float = 0.0,
                  size_spare_m: float = 0.0) -> bool:
    """Whether the exoskeleton can step over a box of this height and depth grown by ``size_spare_m`` (a
    measurement that much too large), with its planner's perception error: the crossing window is at least
    ``abled_step_error_m`` wide (the abled leg's last step can land in it), the controller's own advance
    check (``planner.crossable_from_window``) passes, and so does every start from ``overshoot_m`` nearer
    the obstacle than the approach's target to the window's far end, 5 mm apart."""
    error = exo.planner.perception_error_m
    height, depth = height_m + size_spare_m, depth_m + size_spare_m
    window = crossing_window(depth, exo, error)
    if window[1] - window[0] < exo.planner.abled_step_error_m:
        return False
    return crossable_from_window(window, depth, height, exo, error_m=error, height_error_m=error,
                                 overshoot_m=overshoot_m, spacing_m=_GAP_SPACING_M)[0]


def _crossable_size(rng: np.random.Generator, config: CourseConfig, exo: ExoConfig) -> tuple[float, float]:
    """A (height, depth) drawn from the ranges that the exoskeleton can cross with 2 cm to spare: boxes
    it could cross only from its ideal start are not drawn (neither crossable nor too high)."""
    for _ in range(100):
        height, depth = _uniform(rng, config.height_m), _uniform(rng, config.depth_m)
        if crossable_for(exo, height, depth, _SPARE_OVERSHOOT_M, _SPARE_SIZE_M):
            return height, depth
    raise SimConfigError(f"courses: no box within height {config.height_m} and depth {config.depth_m} m that "
                         f"this exoskeleton can cross")


def _shadowed_pair(rng: np.random.Generator, config: CourseConfig, near: float, exo: ExoConfig,
                   floor: tuple[float, float, float]) -> tuple[CourseBox, CourseBox]:
    """The shadowed scenario's boxes: a first one 10-20 cm high, and a low one 5-12 cm deep and no
    wider ``shadowed_gap_m`` behind it, the two together crossable in one step with the same spares as any
    box meant to be crossed (``crossable_for``)."""
    for _ in range(100):
        height, depth = _uniform(rng, (0.10, config.height_m[1])), _uniform(rng, (config.depth_m[0], 0.20))
        gap, low, low_depth = (_uniform(rng, config.shadowed_gap_m), _uniform(rng, config.shadowed_height_m),
                               _uniform(rng, (0.05, 0.12)))
        if crossable_for(exo, max(height, low), depth + gap + low_depth, _SPARE_OVERSHOOT_M, _SPARE_SIZE_M):
            first = _box(rng, config, near, height, depth, floor)
            second = _box(rng, config, near + depth + gap, low, low_depth, floor)
            # behind the first box's middle and no wider: hidden sideways as well as along
            return first, replace(second, y=first.y, width=min(second.width, first.width))
    raise SimConfigError("courses: no shadowed pair within the ranges that this exoskeleton can cross")


def shadow_hidden_share(first: CourseBox, second: CourseBox, camera_x: float, camera_height: float) -> float:
    """Share of ``second``'s top, along the walking direction, that ``first`` hides from a camera at
    ``camera_x`` [m] along the walking line, ``camera_height`` [m] above the floor."""
    far = first.x + 0.5 * first.length - camera_x
    if camera_height <= first.height or far <= 0.0:
        return 0.0
    # the ray over the first box's far top edge comes down to the second box's top height this far behind it
    hidden = far * (first.height - second.height) / (camera_height - first.height)
    start = second.x - 0.5 * second.length - (first.x + 0.5 * first.length)
    return float(np.clip((hidden - start) / second.length, 0.0, 1.0))


def random_trial(index: int, base_seed: int, base: TrialConfig, config: CourseConfig | None = None) -> Trial:
    """Draw trial ``index`` of the run seeded ``base_seed`` (the same pair always gives the same trial).

    Args:
        index: Trial number.
        base_seed: The run's seed.
        base: Settings every trial starts from (resolution, frame rate, device, limits).
        config: The ranges; defaults to ``CourseConfig()``.
    """
    config = config or CourseConfig()
    seed = int(np.random.SeedSequence([base_seed, index]).generate_state(1)[0])
    rng = np.random.default_rng(seed)
    weights = np.asarray(config.scenario_weights, dtype=float)
    scenario = SCENARIOS[int(rng.choice(len(SCENARIOS), p=weights / weights.sum()))]
    floor = base.body.floor_color
    near = _uniform(rng, config.near_edge_m)
    if scenario == "too_high":
        boxes = (_box(rng, config, near, _uniform(rng, config.too_high_m), _uniform(rng, config.depth_m), floor),)
    elif scenario == "too_long":
        boxes = (_box(rng, config, near, _uniform(rng, config.height_m), _uniform(rng, config.too_long_m), floor),)
    elif scenario == "shadowed":
        boxes = _shadowed_pair(rng, config, near, base.exo, floor)
    else:
        boxes = (_box(rng, config, near, *_crossable_size(rng, config, base.exo), floor),)
        if scenario == "pair":
            second = boxes[0].x + 0.5 * boxes[0].length + _uniform(rng, config.pair_gap_m)
            boxes += (_box(rng, config, second, *_crossable_size(rng, config, base.exo), floor),)
    crossable = scenario in ("cross", "pair", "shadowed")
    course = Course(boxes=boxes, crossable=(crossable,) * len(boxes))
    draws = {"camera_height_m": _uniform(rng, config.camera_height_m),
             "camera_pitch_deg": _uniform(rng, config.camera_pitch_deg),
             "accel_noise_m_s2": _uniform(rng, config.accel_noise_m_s2),
             "abled_step_error_sd_m": _uniform(rng, config.abled_step_error_sd_m),
             "frame_drop_probability": _uniform(rng, config.frame_drop_probability)}
    if scenario == "shadowed":
        draws["shadow_hidden_share"] = shadow_hidden_share(*boxes, base.body.camera_ahead_of_hip_m,
                                                           draws["camera_height_m"])
    ground = base.perception.ground
    trial_config = replace(
        base, body=replace(base.body, camera_height_m=draws["camera_height_m"],
                           camera_pitch_deg=draws["camera_pitch_deg"]),
        # the user states the mount height in the config, as on a real exoskeleton
        perception=replace(base.perception, ground=replace(ground, mount_height_m=draws["camera_height_m"])),
        user=replace(base.user, step_error_sd_m=draws["abled_step_error_sd_m"]),
        accel_noise_m_s2=draws["accel_noise_m_s2"], frame_drop_probability=draws["frame_drop_probability"])
    return Trial(index=index, seed=seed, scenario=scenario, course=course, config=trial_config, draws=draws)
