"""The approach planner: each step's length so that the crossing step starts with the leading toe
between the safety buffer and the crossing distance d3 before the obstacle.

The rule. Steps alternate; a step of length s moves the leading toe s ahead of the stance toe, so the
toe-to-obstacle gap g shrinks by s. The affected leg crosses first, from behind, so the crossing starts
on an affected-leg turn with the abled toe leading and the measured gap in the window
[buffer + e, d3' - e] (``crossing_window``; e the perception error, d3' = d3 or less when the obstacle
is long). The step before it is therefore the abled leg's, the least precise one: the plan aims that
step at g* = max((low + high) / 2, high - ``abled_step_error_m``), near the far end of the window (its
centre when narrow), so that an overshoot still ends inside it and a shortfall only costs one more pair
of steps; a crossing may also start up to the perception error beyond the far end (with the measured
gap within d3 and the crossing step's reach, the window's far end less that error), so an abled step that
fell a little short crosses from there if the swing planned from the measured pose fits. The remaining
distance g - g* is covered in the fewest pairs of steps no longer than the nominal step: on its turn
the affected leg takes what the pairs leave beyond nominal abled steps (so the abled leg's last step
before the crossing is a full one, and the affected foot starts the crossing a step behind, where
the swing needs least lift); on its turn the abled leg is assisted towards g* when a step can reach
it, else towards a step that leaves one affected step and one nominal abled step ("monitor" mode
predicts its nominal step instead). An affected
step never ends inside ``low + affected_step_error_m``. The plan is redone before every step from a
fresh query.
"""

import math
from dataclasses import dataclass

import numpy as np

from .config import ExoConfig
from .crossing import crossing_step_length, plan_crossing_pair
from .joint_pid import JOINT_COUNT
from .kinematics import gait_step_length, mu_for_step_length, step_length_range
from .trajectory import step_end_pose


@dataclass(frozen=True, kw_only=True)
class ApproachStep:
    """What the planner wants from the next step."""

    action: str
    """"step" (take ``step_length_m``), "cross" (start the crossing), "turn" or "stop"."""
    reason: str
    """Why, in words, with the numbers."""
    step_length_m: float | None = None
    """Planned (assist target or predicted) step length [m] for "step"."""
    mu: float | None = None
    """Eq. (3)'s hip scaling for that step."""
    predicted_gap_m: float | None = None
    """Toe-to-obstacle gap expected after the step [m]."""
    latches: bool = False
    """A "stop" that needs a person: the measured toe gap is under ``planner.safety_buffer_m`` itself, so
    the foot may be at or on the obstacle. A stop with the toe outside the buffer (within the perception
    error beyond it, or with no step that fits) resumes once a fresh query plans a step again."""


def crossing_window(depth_m: float, config: ExoConfig, error_m: float) -> tuple[float, float]:
    """Measured gaps [m] from which the crossing may start: (low, high); empty when high < low.

    ``high`` is d3 or, for a long obstacle, the largest gap from which the crossing step still lands
    beyond it within the longest step, each less ``error_m``.
    """
    leg = config.leg
    _, longest = step_length_range(leg, config.gait, config.limits)
    # The longest step that still lands beyond fixes the farthest the stance toe may be.
    reach_gap = longest - crossing_step_length(leg.ankle_to_toe_m, depth_m, config, error_m)
    return config.planner.safety_buffer_m + error_m, min(config.planner.crossing_distance_m, reach_gap) - error_m


def approach_target_gap(window_m: tuple[float, float], config: ExoConfig) -> float:
    """g*: the gap [m] the abled leg's step before the crossing aims at, ``abled_step_error_m`` inside
    the window's far end, or its centre where the window is narrower than twice that: a deep box's
    window is 3-4 cm wide, and an aim at its near end left the re-measured gap of an abled step a few
    millimetres long inside the buffer (simulated trials stopped there for good)."""
    low, high = window_m
    return max(0.5 * (low + high), high - config.planner.abled_step_error_m)


def crossable_from_window(window_m: tuple[float, float], depth_m: float, height_m: float, config: ExoConfig, *,
                          error_m: float, height_error_m: float, overshoot_m: float = 0.0,
                          spacing_m: float = 0.0) -> tuple[bool, str]:
    """Whether an obstacle can be crossed at all, decided in advance for a non-empty ``crossing_window``:
    after a nominal abled step, the affected leg's swing and then the abled leg's from where it lands
    (``plan_crossing_pair``) clear it from both ends of the starts an approach makes: the nearest,
    ``abled_step_error_m`` inside the window's far end (where a wide window's approach aims,
    ``approach_target_gap``) less ``overshoot_m`` (an abled step that went that much long) but not nearer
    than the window's near end, and the window's far end. Each end is the harder one for one leg: the
    affected foot has less room to rise before a tall box's near edge from the nearest start, and the
    abled leg is left farther behind a deep one from the farthest (simulated users crossed with the
    affected leg from there and found no abled swing).

    ``spacing_m`` > 0 also asks the nearest start without the overshoot (the controller's own check) and
    every start between the nearest and the far end at most that far apart: the swings are searched on a
    grid of lifts, so a box near the joint limits can be crossed from both ends and not in between (a
    15 x 25 cm one from 4.9 and 9.9 cm but from none of 6.5-9.8 cm). The controller asks the two ends (its
    own verdict on the real swing comes from the measured pose); the simulator's courses ask them all.

    Returns:
        (True, "") or (False, the reason of the swing that fails).
    """
    low, high = window_m
    nearest = max(low, high - config.planner.abled_step_error_m - overshoot_m)
    gaps = [nearest, high]
    if spacing_m > 0.0:
        gaps.append(max(low, high - config.planner.abled_step_error_m))
        if high > nearest:
            gaps += np.linspace(nearest, high, int(math.ceil((high - nearest) / spacing_m)) + 1)[1:-1].tolist()
    start = step_end_pose(np.zeros(JOINT_COUNT), config.crossing.abled_side, 1.0, config.gait)
    for gap in dict.fromkeys(gaps):
        plan, why = plan_crossing_pair(start, config.leg.ankle_to_toe_m + gap, depth_m, height_m, config,
                                       error_m=error_m, height_error_m=height_error_m)
        if plan is None:
            return False, why
    return True, ""


def plan_approach_step(gap_m: float, next_side: str, window_m: tuple[float, float], config: ExoConfig) -> ApproachStep:
    """The next step of the approach (the module docstring gives the rule).

    Args:
        gap_m: Measured gap from the leading toe to the obstacle's near edge [m].
        next_side: The leg about to step, "left" or "right".
        window_m: ``crossing_window`` for this obstacle and error.
        config: Gait, planner and crossing settings.
    """
    planner, crossing = config.planner, config.crossing
    low, high = window_m
    if high < low:
        return ApproachStep(action="turn", reason=f"no crossing window: the gap would have to be in "
                                                  f"[{low:.3f}, {high:.3f}] m")
    affected_next = next_side == crossing.affected_side
    if gap_m < low:
        return ApproachStep(action="stop", latches=gap_m < planner.safety_buffer_m,
                            reason=f"toe {gap_m:.3f} m before the obstacle, inside the safety buffer plus "
                                   f"perception error {low:.3f} m")
    if affected_next and gap_m <= high:
        return ApproachStep(action="cross", reason=f"toe {gap_m:.3f} m before the obstacle, within "
                                                   f"[{low:.3f}, {high:.3f}] m")
    # The window's far end lies the perception error inside what the crossing allows (d3, or the crossing
    # step's reach, which holds that error in its landing margin): an abled step that fell up to that error
    # short of the window crosses from there, the swing planned from the measured pose deciding, rather
    # than after a shortest affected step, which leaves the feet side by side (deep and tall boxes then had
    # no swing left) and whose toe-down foot lands toe first, centimetres short.
    error = low - planner.safety_buffer_m
    start_end = min(high + error, planner.crossing_distance_m)
    if affected_next and gap_m <= start_end:
        return ApproachStep(action="cross", reason=f"toe {gap_m:.3f} m before the obstacle, within the perception "
                                                   f"error beyond the window's far end {high:.3f} m")
    shortest, longest = step_length_range(config.leg, config.gait, config.limits)
    nominal = min(float(gait_step_length(1.0, config.leg, config.gait)), longest)
    target = approach_target_gap(window_m, config)
    remaining = gap_m - target
    monitor = crossing.abled_mode == "monitor"
    if affected_next:
        # Leave the abled leg a nominal last step: a crossing from a short stance (feet together) needs
        # far more lift than one with the affected leg a full step behind.
        pairs = max(1, math.ceil(remaining / (2 * nominal) - 1e-9))
        length = remaining / pairs - nominal
        # The affected foot is placed precisely but must stay clear of the buffer itself.
        length = min(max(length, shortest), gap_m - low - planner.affected_step_error_m, nominal)
        if length < shortest:
            return ApproachStep(action="stop", reason=f"no room for a step: toe {gap_m:.3f} m before the "
                                                      f"obstacle, shortest step {shortest:.3f} m")
    else:
        # The last abled step takes what is left; an earlier one leaves the affected leg at least its
        # shortest step and the abled leg a nominal one after it.
        wanted = remaining if remaining <= nominal else remaining - nominal - shortest
        length = nominal if monitor else min(max(wanted, shortest), nominal)
        if gap_m - length < low:
            return ApproachStep(action="stop", reason=f"the abled step ({length:.3f} m) would end "
                                                      f"{gap_m - length:.3f} m before the obstacle, inside {low:.3f} m")
    mu = mu_for_step_length(length, config.leg, config.gait, config.limits)
    return ApproachStep(action="step", step_length_m=length, mu=mu, predicted_gap_m=gap_m - length,
                        reason=f"{next_side} step {length:.3f} m, toe then {gap_m - length:.3f} m before the obstacle")
