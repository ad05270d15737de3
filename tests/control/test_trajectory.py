"""Spline trajectories: through the key poses, at rest at both ends, never beyond the key poses' range."""

import numpy as np
import pytest

from exocross.control import ExoConfig, JointTrajectory, plan_crossing, step_trajectory
from exocross.control.kinematics import leg_points
from exocross.control.trajectory import step_end_pose

from .world import standing_pose


def test_passes_key_poses_and_rests_at_ends():
    """Pass every key pose and start and end with zero rate."""
    rng = np.random.default_rng(2345)
    times = np.array([0.0, 0.3, 0.5, 1.1])
    poses = rng.uniform(-1.0, 1.5, (4, 4))
    trajectory = JointTrajectory(times, poses)
    q, qd = trajectory.sample(times)
    np.testing.assert_allclose(q, poses, atol=1e-12)
    np.testing.assert_allclose(qd[[0, -1]], 0.0, atol=1e-12)
    q_after, qd_after = trajectory.sample(np.array([-0.5, 2.0]))
    np.testing.assert_allclose(q_after, poses[[0, -1]], atol=1e-12)
    np.testing.assert_allclose(qd_after, 0.0)


def test_never_overshoots():
    """Stay within each segment's key-pose values (a C2 spline would overshoot the sharp ones)."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        times = np.cumsum(rng.uniform(0.05, 0.5, 5)) - 0.05
        times[0] = 0.0
        poses = rng.uniform(-1.0, 1.5, (5, 4))
        trajectory = JointTrajectory(times, poses)
        t = np.linspace(0.0, times[-1], 2000)
        q, _ = trajectory.sample(t)
        segment = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        low = np.minimum(poses[segment], poses[segment + 1]) - 1e-12
        high = np.maximum(poses[segment], poses[segment + 1]) + 1e-12
        assert ((q >= low) & (q <= high)).all()


def test_rates_match_finite_differences():
    """Give rates that are the derivative of the angles (between key poses: the second derivative jumps there)."""
    config = ExoConfig()
    trajectory = step_trajectory(standing_pose(config, "left"), "right", 1.2, config.gait, config.leg)
    t = np.linspace(0.013, 0.987, 50)
    q_plus, _ = trajectory.sample(t + 1e-6)
    q_minus, _ = trajectory.sample(t - 1e-6)
    np.testing.assert_allclose(trajectory.sample(t)[1], (q_plus - q_minus) / 2e-6, atol=1e-5)


def test_crossing_swing_within_joint_limits():
    """Keep the planned crossing swing inside the joint limits at every instant."""
    config = ExoConfig()
    plan, why = plan_crossing(standing_pose(config, "right"), "left", config.leg.ankle_to_toe_m + 0.1, 0.2, 0.14,
                              config, error_m=0.01)
    assert plan is not None, why
    q, _ = plan.trajectory.sample(np.linspace(0.0, plan.trajectory.duration_s, 3000))
    limits = config.limits
    assert (q[:, [0, 2]] <= limits.hip_flexion_max_rad).all() and (q[:, [0, 2]] >= -limits.hip_extension_max_rad).all()
    assert (q[:, [1, 3]] <= limits.knee_flexion_max_rad).all() and (q[:, [1, 3]] >= 0.0).all()


def test_crossing_swing_within_the_rate_limit():
    """Keep a tall box's crossing swing under 85 % of the joint-rate fault's limit, taking longer where it
    must (a 19 cm box's swing planned up to the limit made the tracked knee trip the fault at 6.01 rad/s
    in the simulator)."""
    config = ExoConfig()
    for height in (0.10, 0.15, 0.19):
        plan, why = plan_crossing(standing_pose(config, "right"), "left", config.leg.ankle_to_toe_m + 0.1, 0.16,
                                  height, config, error_m=0.01, height_error_m=0.01)
        assert plan is not None, why
        rates = plan.trajectory.sample(np.linspace(0.0, plan.trajectory.duration_s, 3000))[1]
        assert np.abs(rates).max() <= 0.85 * config.limits.joint_rate_max_rad_s + 0.05
        assert plan.trajectory.duration_s in (1.6, 2.0, 2.4)  # slowed down only as far as needed


@pytest.mark.parametrize("leave_forward", [False, True])
def test_normal_step_sole_clears_the_floor(leave_forward):
    """With the affected leg's passive ankle (sole at right angles to the shank) and the abled leg's level
    sole, heel and toe of a normal step stay 4 mm above the floor from 30 % of the step to the reach pose at
    70 % (measured 4.8 mm at worst: a short step after a long one), the reach pose holds the ankle
    ``reach_lift_m`` straight above its landing spot, and no joint moves faster than 85 % of the rate
    fault's limit; for short to long steps after short to long ones (the hips ride on the flat stance foot),
    and for the first step after a crossing, which leaves forward."""
    config = ExoConfig()
    leg, gait = config.leg, config.gait
    t = np.linspace(0.3, 0.7, 41) * gait.step_duration_s
    for swing, stance in (("left", "right"), ("right", "left")):
        passive = swing == config.crossing.affected_side
        swing_cols = slice(0, 2) if swing == "left" else slice(2, 4)
        stance_cols = slice(2, 4) if swing == "left" else slice(0, 2)
        for mu_before in (0.0, 0.5, 1.0, 1.5):
            start = step_end_pose(np.zeros(4), stance, mu_before, gait)
            for mu in (0.0, 0.3, 0.7, 1.0, 1.5):
                trajectory = step_trajectory(start, swing, mu, gait, leg, leave_forward=leave_forward)
                q, _ = trajectory.sample(t)
                hip_z = leg.ankle_height_m - leg_points(*q[:, stance_cols].T, leg).ankle[:, 1]
                foot = leg_points(*q[:, swing_cols].T, leg, sole_level=not passive)
                lowest = hip_z + np.minimum(foot.heel[:, 1], foot.toe[:, 1])
                assert lowest.min() > 0.004, (swing, mu_before, mu, lowest.min())
                rates = trajectory.sample(np.linspace(0.0, trajectory.duration_s, 500))[1]
                assert np.abs(rates).max() < 0.85 * config.limits.joint_rate_max_rad_s
                reach, end = trajectory.sample(np.array([0.7, 1.0]))[0]
                above = leg_points(*reach[swing_cols], leg).ankle - leg_points(*end[swing_cols], leg).ankle
                np.testing.assert_allclose(above, [0.0, gait.reach_lift_m], atol=1e-9)


@pytest.mark.parametrize("leave_forward", [False, True])
def test_normal_step_toe_never_passes_its_landing_spot(leave_forward):
    """The swing toe of a normal step (the hips riding on the flat stance foot) never gets more than 3 mm
    ahead of where it is at heel strike: the last approach step lands the toe a few centimetres before a
    box, and with only the reach pose between lift and heel strike the toe swung up to 2 cm past its
    landing spot (a simulated approach step came within 1.9 cm of the box it then landed 5.5 cm before)."""
    config = ExoConfig()
    leg, gait = config.leg, config.gait
    t = np.linspace(0.0, 1.0, 401) * gait.step_duration_s
    worst = 0.0
    for swing, stance in (("left", "right"), ("right", "left")):
        swing_cols = slice(0, 2) if swing == "left" else slice(2, 4)
        stance_cols = slice(2, 4) if swing == "left" else slice(0, 2)
        for mu_before in (0.0, 0.5, 1.0, 1.5):
            start = step_end_pose(np.zeros(4), stance, mu_before, gait)
            for mu in (0.0, 0.3, 0.7, 1.0, 1.5):
                q, _ = step_trajectory(start, swing, mu, gait, leg, leave_forward=leave_forward).sample(t)
                hip_x = -leg_points(*q[:, stance_cols].T, leg).ankle[:, 0]
                foot = leg_points(*q[:, swing_cols].T, leg, sole_level=swing != config.crossing.affected_side)
                toe_x = hip_x + foot.toe[:, 0]
                worst = max(worst, float(toe_x.max() - toe_x[-1]))
    assert worst <= 0.003, worst
