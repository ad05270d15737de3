"""The approach planner over many randomised approaches, each step replanned from a fresh noisy measurement."""

import math
from dataclasses import replace
import numpy as np
import pytest

from exocross.control import CrossingConfig, ExoConfig, GaitConfig, GaitController, GaitPhase, ImuReading, JointReading
from exocross.control import crossing_window, plan_approach_step
from exocross.control.crossing import crossing_step_length, plan_abled_after, plan_crossing
from exocross.control.planner import approach_target_gap, crossable_from_window
from exocross.control.kinematics import mu_for_step_length, step_length_range, toe_ahead_of_hip
from exocross.control.trajectory import step_end_pose

from .world import Box, obstacle, query

_STOP_REASONS = ("inside the safety buffer", "would end", "no room for a step")


def _random_case(rng, mode: str):
    scale = rng.uniform(0.7, 1.3)  # the user's nominal step, about 0.33 to 0.63 m
    gait = GaitConfig(hip_swing_rad=math.radians(20) * scale, hip_stance_rad=math.radians(10) * scale)
    config = ExoConfig(gait=gait, crossing=CrossingConfig(abled_mode=mode,
                                                          affected_side=str(rng.choice(["left", "right"]))))
    return config, rng.uniform(0.5, 3.0), rng.uniform(0.0, 0.06), rng.uniform(0.05, 0.25)


def _approach(rng, config: ExoConfig, gap_m: float, abled_deviation_m: float, depth_m: float):
    """Walk at the obstacle with the planner; returns (outcome, true gap, [true gaps after affected steps])."""
    planner = config.planner
    error = planner.perception_error_m
    window = crossing_window(depth_m, config, error)
    side = str(rng.choice(["left", "right"]))
    after_affected = []
    for _ in range(40):
        measured = gap_m + rng.uniform(-error, error)
        plan = plan_approach_step(measured, side, window, config)
        if plan.action != "step":
            return plan, gap_m, after_affected
        if side == config.crossing.affected_side:
            gap_m -= plan.step_length_m + rng.uniform(-planner.affected_step_error_m, planner.affected_step_error_m)
            after_affected.append(gap_m)
        else:
            gap_m -= plan.step_length_m + rng.uniform(-abled_deviation_m, abled_deviation_m)
        side = "right" if side == "left" else "left"
    raise AssertionError("no decision within 40 steps")


@pytest.mark.parametrize("mode, least_cross_rate", [("assist", 0.98), ("monitor", 0.75)])
def test_toe_in_window_when_crossing_starts(mode, least_cross_rate):
    """Start every crossing with the true toe gap in [buffer, d3 + e] (d3 bounds the measured gap), or stop
    with a reason (2000 approaches)."""
    rng = np.random.default_rng(2345)
    crossed, stops_without_deviation, gaps = 0, 0, []
    cases = 2000
    for _ in range(cases):
        config, start_gap, deviation, depth = _random_case(rng, mode)
        plan, gap, after_affected = _approach(rng, config, start_gap, deviation, depth)
        planner = config.planner
        # The exoskeleton's own steps never end inside the buffer.
        assert all(g >= planner.safety_buffer_m for g in after_affected), (after_affected, plan)
        if plan.action == "cross":
            crossed += 1
            gaps.append(gap)
            # the true gap lets the longest step land the heel the margin beyond the true far edge
            _, longest = step_length_range(config.leg, config.gait, config.limits)
            needed = crossing_step_length(config.leg.ankle_to_toe_m + gap, depth, config, 0.0)
            d3_true = planner.crossing_distance_m + planner.perception_error_m
            assert planner.safety_buffer_m <= gap <= d3_true and needed <= longest + 1e-9
        else:
            assert plan.action == "stop" and any(r in plan.reason for r in _STOP_REASONS), plan
            stops_without_deviation += deviation < 0.01
    assert crossed >= least_cross_rate * cases
    if mode == "assist":
        assert stops_without_deviation == 0
    assert min(gaps) >= 0.02 and max(gaps) <= 0.15 + planner.perception_error_m


def test_turn_when_no_window():
    """Turn when the obstacle is so long that no gap lets the crossing step land beyond it."""
    config = ExoConfig()
    window = crossing_window(0.40, config, 0.01)
    assert window[1] < window[0]
    plan = plan_approach_step(1.0, config.crossing.affected_side, window, config)
    assert plan.action == "turn" and "no crossing window" in plan.reason


def test_edge_cross_only_on_the_affected_leg_turn():
    """Cross from inside the window on the affected leg's turn; step (not cross) on the abled leg's."""
    config = ExoConfig()
    window = crossing_window(0.1, config, 0.01)
    inside = 0.5 * (window[0] + window[1])
    assert plan_approach_step(inside, config.crossing.affected_side, window, config).action == "cross"
    abled = plan_approach_step(inside + 0.3, config.crossing.abled_side, window, config)
    assert abled.action == "step" and window[0] <= abled.predicted_gap_m <= window[1]


def test_a_narrow_window_is_aimed_at_its_centre():
    """A deep box's window is narrower than twice ``abled_step_error_m``: the abled step before the crossing
    aims at its centre, not at its near end, where a few millimetres of overshoot or re-measurement ended
    inside the buffer; a wide window is still aimed ``abled_step_error_m`` inside its far end."""
    config = ExoConfig()
    spread = config.planner.abled_step_error_m
    for depth, narrow in ((0.30, True), (0.10, False)):
        low, high = crossing_window(depth, config, config.planner.perception_error_m)
        assert (high - low < 2 * spread) == narrow
        plan = plan_approach_step(0.5, config.crossing.abled_side, (low, high), config)
        assert plan.action == "step"
        assert plan.predicted_gap_m == pytest.approx(0.5 * (low + high) if narrow else high - spread)


def test_the_crossing_may_start_up_to_the_error_beyond_the_window():
    """The window's far end lies the perception error inside what the crossing allows, the crossing step's
    reach (which holds that error in its landing margin) or d3: an abled step that fell up to that error
    short of the window crosses from there (its swing from the pose clearing the box) instead of shuffling
    up in shortest steps; never from a measured gap beyond d3 or beyond the reach."""
    config = ExoConfig()
    error, d3 = config.planner.perception_error_m, config.planner.crossing_distance_m
    affected = config.crossing.affected_side
    start = step_end_pose(np.zeros(4), config.crossing.abled_side, 1.0, config.gait)
    _, longest = step_length_range(config.leg, config.gait, config.limits)
    for depth, reach_bound in ((0.30, True), (0.10, False)):
        low, high = crossing_window(depth, config, error)
        assert (high < d3 - error) == reach_bound
        for beyond, action in ((0.5 * error, "cross"), (error - 1e-6, "cross"), (error + 0.002, "step")):
            plan = plan_approach_step(high + beyond, affected, (low, high), config)
            assert plan.action == action, (depth, beyond, plan)
            if action == "cross":
                near = config.leg.ankle_to_toe_m + high + beyond
                assert high + beyond <= d3
                # the longest step still lands the heel the margin beyond a far edge the error farther
                assert crossing_step_length(near, depth, config, error) <= longest + 1e-9
                swing, why = plan_crossing(start, affected, near, depth, 0.05, config,
                                           error_m=error, height_error_m=error)
                assert swing is not None, why


def _crosses(config: ExoConfig, gap: float, depth: float, height: float, error: float) -> bool:
    """Both swings from a nominal stance with the toe ``gap`` before the box: the affected leg's, then the
    abled leg's from where it lands."""
    start = step_end_pose(np.zeros(4), config.crossing.abled_side, 1.0, config.gait)
    near = config.leg.ankle_to_toe_m + gap
    plan = plan_crossing(start, config.crossing.affected_side, near, depth, height, config, error_m=error,
                         height_error_m=error)[0]
    return plan is not None and plan_abled_after(plan, near, depth, height, config, error_m=error,
                                                 height_error_m=error)[0] is not None


def test_advance_verdict_is_both_swings_from_both_ends_of_the_approach():
    """The advance check plans both swings from the nearest start the approach allows (the gap it aims at,
    less the overshoot asked for) and from the window's far end: a tall box that the swings clear from
    only one of them (the abled leg, left farther behind from the far end, is the one that fails there)
    is not called crossable."""
    config = ExoConfig()
    error, depth = config.planner.perception_error_m, 0.16
    window = crossing_window(depth, config, error)
    target = approach_target_gap(window, config)
    assert target == pytest.approx(window[1] - config.planner.abled_step_error_m)
    heights = np.arange(0.10, 0.25, 0.0025)
    one_end_only = [h for h in heights if _crosses(config, window[1], depth, h, error)
                    != _crosses(config, target, depth, h, error)]
    assert one_end_only, "expected boxes that the swings clear from one end of the approach only"
    for height in (one_end_only[0], one_end_only[-1]):
        assert not crossable_from_window(window, depth, height, config, error_m=error, height_error_m=error)[0]
    for height in heights:
        for overshoot in (0.0, 0.02):
            verdict = crossable_from_window(window, depth, height, config, error_m=error, height_error_m=error,
                                            overshoot_m=overshoot)[0]
            assert verdict == (_crosses(config, max(window[0], target - overshoot), depth, height, error)
                               and _crosses(config, window[1], depth, height, error))


def test_spacing_asks_the_starts_between_the_window_ends():
    """A 14.7 x 25.2 cm box with 2 cm of perception error (simulated trial 367's second box): the swings
    clear it from the nearest start with 2 cm of overshoot and from the window's far end, not from starts
    in between (the swing search is a grid); with ``spacing_m`` the check asks those too, and its verdict
    is that of every start on a 5 mm grid."""
    config = ExoConfig()
    error, depth, height = 0.02, 0.2516, 0.1471
    window = crossing_window(depth, config, error)
    nearest = max(window[0], approach_target_gap(window, config) - 0.02)
    assert _crosses(config, nearest, depth, height, error) and _crosses(config, window[1], depth, height, error)
    between = np.linspace(nearest, window[1], 12)[1:-1]
    assert not all(_crosses(config, gap, depth, height, error) for gap in between)
    assert crossable_from_window(window, depth, height, config, error_m=error, height_error_m=error,
                                 overshoot_m=0.02)[0]
    verdict, reason = crossable_from_window(window, depth, height, config, error_m=error, height_error_m=error,
                                            overshoot_m=0.02, spacing_m=0.005)
    assert not verdict and "abled leg" in reason
    low = 0.05  # a low box of the same depth is crossed from every start
    assert crossable_from_window(window, depth, low, config, error_m=error, height_error_m=error, overshoot_m=0.02,
                                 spacing_m=0.005)[0]
    assert all(_crosses(config, gap, depth, low, error) for gap in between)


def test_a_deep_tall_box_the_abled_leg_cannot_follow_over_is_not_crossable():
    """From the window's far end the affected leg clears a 27 cm deep, 14 cm high box (with 2 cm of
    perception error), but the abled leg, left that much farther behind, finds no swing from where the
    affected foot lands: not crossable (simulated users were left straddling such a box)."""
    config = ExoConfig()
    error, depth, height = 0.02, 0.27, 0.14
    window = crossing_window(depth, config, error)
    start = step_end_pose(np.zeros(4), config.crossing.abled_side, 1.0, config.gait)
    near = config.leg.ankle_to_toe_m + window[1]
    affected, why = plan_crossing(start, config.crossing.affected_side, near, depth, height, config, error_m=error,
                                  height_error_m=error)
    assert affected is not None, why
    follow, why = plan_abled_after(affected, near, depth, height, config, error_m=error, height_error_m=error)
    assert follow is None and "abled leg" in why
    verdict, reason = crossable_from_window(window, depth, height, config, error_m=error, height_error_m=error)
    assert not verdict and "abled leg" in reason


@pytest.mark.parametrize("depth", [0.255, 0.26])
def test_the_abled_swing_is_asked_with_the_affected_step_landing_long(depth):
    """A 14 cm high box 25.5-26 cm deep, the toe 7.8 cm before it: the abled leg finds a swing from where
    the affected leg's plan lands, but none once that step lands ``affected_step_error_m`` (1 cm) long (the
    stance longer, the abled foot where it was), and that is what ``plan_abled_after`` asks (a simulated
    affected step landed 4.5 mm long and left the user straddling the box); with no step error allowed it
    is the planned landing's verdict."""
    from exocross.control.crossing import landed_pose

    config = ExoConfig()
    error, height = 0.02, 0.14
    start = step_end_pose(np.zeros(4), config.crossing.abled_side, 1.0, config.gait)
    near = config.leg.ankle_to_toe_m + 0.078
    affected, why = plan_crossing(start, config.crossing.affected_side, near, depth, height, config, error_m=error,
                                  height_error_m=error)
    assert affected is not None, why

    def abled_from(step):
        """The abled swing once the affected step landed ``step`` long: its stance, the box behind it."""
        mu = mu_for_step_length(step, config.leg, config.gait, config.limits)
        end = step_end_pose(start, config.crossing.affected_side, mu, config.gait)
        landed = landed_pose(end, config.crossing.affected_side, config)
        return plan_crossing(landed, config.crossing.abled_side, near - step, depth, height, config,
                             error_m=error, height_error_m=error)[0]
    assert abled_from(affected.step_length_m) is not None
    assert abled_from(affected.step_length_m + config.planner.affected_step_error_m) is None
    follow, why = plan_abled_after(affected, near, depth, height, config, error_m=error, height_error_m=error)
    assert follow is None and "abled leg" in why
    exact = replace(config, planner=replace(config.planner, affected_step_error_m=0.0))
    assert plan_abled_after(affected, near, depth, height, exact, error_m=error, height_error_m=error)[0] is not None


def test_edge_inside_buffer_stops():
    """Stop when the toe is already inside the buffer plus the perception error."""
    config = ExoConfig()
    window = crossing_window(0.1, config, 0.01)
    plan = plan_approach_step(window[0] - 0.001, config.crossing.affected_side, window, config)
    assert plan.action == "stop" and "safety buffer" in plan.reason


def test_only_a_toe_inside_the_buffer_itself_latches():
    """A stop latches (needs a person) when the measured toe is nearer than ``safety_buffer_m`` itself, the
    foot perhaps at the obstacle; within the perception error beyond the buffer it does not, so a fresh
    measurement in the window may start the crossing."""
    config = ExoConfig()
    buffer, side = config.planner.safety_buffer_m, config.crossing.affected_side
    window = crossing_window(0.1, config, 0.01)
    in_band = plan_approach_step(buffer + 0.005, side, window, config)
    inside = plan_approach_step(buffer - 0.001, side, window, config)
    on_it = plan_approach_step(-0.05, side, window, config)
    assert [p.action for p in (in_band, inside, on_it)] == ["stop"] * 3
    assert [p.latches for p in (in_band, inside, on_it)] == [False, True, True]
    assert not plan_approach_step(window[0] + 0.001, side, window, config).latches


def _joints_after(config: ExoConfig, lead_side: str, step_m: float) -> JointReading:
    shortest, longest = step_length_range(config.leg, config.gait, config.limits)
    mu = mu_for_step_length(min(max(step_m, shortest), longest), config.leg, config.gait, config.limits)
    return JointReading(t=0.0, angles_rad=step_end_pose(np.zeros(4), lead_side, mu, config.gait), rates_rad_s=np.zeros(4))


def test_controller_approaches_from_kinematics():
    """Reach CROSS_AFFECTED with the true toe gap in [buffer, d3 + e] through the whole controller (60 approaches).

    The toe comes from the joint angles (forward kinematics), the obstacle from a noisy query; the abled
    leg misses its planned step by up to 4 cm.
    """
    rng = np.random.default_rng(99)
    imu = ImuReading(t=0.0, yaw_rad=0.0, pitch_rad=0.0, roll_rad=0.0)
    outcomes = []
    for _ in range(60):
        config = ExoConfig()
        controller = GaitController(config)
        box_near = rng.uniform(0.5, 3.0)
        box = Box(box_near, box_near + rng.uniform(0.05, 0.2), rng.uniform(0.03, 0.12))
        joints = _joints_after(config, config.crossing.abled_side, 0.48)
        lead_ankle = 0.0
        for step in range(30):
            lead = np.asarray(joints.angles_rad)
            ahead = {s: float(toe_ahead_of_hip(*lead[[0, 1] if s == "left" else [2, 3]], config.leg))
                     for s in ("left", "right")}
            hip = lead_ankle + config.leg.ankle_to_toe_m - max(ahead.values())
            noise = rng.uniform(-config.planner.perception_error_m, config.planner.perception_error_m)
            command = controller.before_step(query((obstacle(box, hip, noise_m=noise),), t=float(step)), joints, imu)
            if command.phase != GaitPhase.APPROACH:
                break
            abled = command.side == config.crossing.abled_side
            deviation = 0.04 if abled else config.planner.affected_step_error_m
            executed = command.step_length_m + rng.uniform(-deviation, deviation)
            joints = _joints_after(config, command.side, executed)
            lead_ankle += float(np.clip(executed, *step_length_range(config.leg, config.gait, config.limits)))
        true_gap = box.near_m - (lead_ankle + config.leg.ankle_to_toe_m)
        outcomes.append(command.phase)
        if command.phase == GaitPhase.CROSS_AFFECTED:
            # d3 bounds the measured gap
            d3_true = config.planner.crossing_distance_m + config.planner.perception_error_m
            assert config.planner.safety_buffer_m <= true_gap <= d3_true
        else:
            # Refusals name their reason: an abled step that ended inside the buffer, or a swing that
            # cannot clear the obstacle from the stance the abled leg left.
            reason = controller.machine.log[-1].reason
            assert (command.phase == GaitPhase.STOP and reason.startswith("no safe approach")) or \
                (command.phase == GaitPhase.TURN and reason.startswith("not crossable")), reason
    assert outcomes.count(GaitPhase.CROSS_AFFECTED) >= 54
