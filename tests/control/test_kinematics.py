"""Eq. (3), its inverse, and the leg kinematics."""

import math
from dataclasses import replace

import numpy as np
import pytest

from exocross.control import ExoConfig, GaitConfig, JointLimits, LegConfig, OutOfReachError
from exocross.control import leg_points, mu_for_step_length, step_length, step_length_range
from exocross.control.kinematics import (ankle_ahead_of_hip, gait_step_length, hip_for_ankle_ahead, mu_max,
                                         terminal_pose)

from .mjcf import legs_mjcf


@pytest.mark.parametrize("args, expected", [
    # mu, Lt, Ls, hip_sw, hip_st, knee_sw, knee_st: every sine is 0, 1/2 or 1 by construction.
    ((1.0, 0.4, 0.4, math.pi / 6, math.pi / 6, 0.0, 0.0), 0.4 * 1.0 + 0.4 * 1.0),
    ((0.5, 0.5, 0.3, math.pi / 3, math.pi / 3, math.pi / 3, -math.pi / 6), 0.5 * 1.0 + 0.3 * (1.0 + 0.0)),
    ((0.0, 0.42, 0.43, 0.3, 0.2, -math.pi / 6, math.pi / 2), 0.43 * (-0.5 + 1.0)),
    ((2.0, 1.0, 0.0, math.pi / 4, math.pi / 12, 0.0, 0.0), 1.0 + 0.5),
])
def test_step_length_hand_computed(args, expected):
    """Give the hand-computed step length of eq. (3)."""
    assert step_length(*args) == pytest.approx(expected, abs=1e-12)


def test_step_length_is_the_ankle_distance():
    """Equal the ankle-to-ankle distance of the heel-strike pose from the leg's forward kinematics."""
    rng = np.random.default_rng(2345)
    leg = LegConfig()
    for _ in range(100):
        gait = GaitConfig(hip_swing_rad=rng.uniform(0.1, 0.5), hip_stance_rad=rng.uniform(0.05, 0.3),
                          knee_swing_rad=-rng.uniform(0.0, 0.3), knee_stance_rad=rng.uniform(0.0, 0.4))
        mu = rng.uniform(0.0, 2.0)
        lead_hip, lead_knee, trail_hip, trail_knee = terminal_pose(mu, gait)
        distance = (leg_points(lead_hip, lead_knee, leg).ankle[0] - leg_points(trail_hip, trail_knee, leg).ankle[0])
        assert gait_step_length(mu, leg, gait) == pytest.approx(distance, abs=1e-12)


def test_inverse_round_trip_over_the_joint_range():
    """Recover mu from its step length over random gaits, legs and the whole reachable mu range."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(300):
        leg = LegConfig.from_anthropometry(rng.uniform(50, 110), rng.uniform(1.5, 2.0))
        gait = GaitConfig(hip_swing_rad=rng.uniform(0.2, 0.5), hip_stance_rad=rng.uniform(0.1, 0.3),
                          knee_swing_rad=-rng.uniform(0.0, 0.2), knee_stance_rad=rng.uniform(0.0, 0.3),
                          max_step_length_m=5.0)
        limits = JointLimits(hip_extension_max_rad=rng.uniform(0.35, 0.6))
        mu = rng.uniform(gait.mu_min, mu_max(gait, limits))
        found = mu_for_step_length(float(gait_step_length(mu, leg, gait)), leg, gait, limits)
        worst = max(worst, abs(found - mu))
    assert worst < 1e-7


def test_hip_for_ankle_ahead_inverts_the_ankle_position():
    """The hip that keeps the ankle at a given distance ahead for a given knee, over random legs and
    stance poses, put back through ``ankle_ahead_of_hip``."""
    rng = np.random.default_rng(11)
    for _ in range(200):
        leg = LegConfig.from_anthropometry(rng.uniform(50, 110), rng.uniform(1.5, 2.0))
        hip, knee = rng.uniform(-0.4, 0.5), rng.uniform(0.0, 0.8)
        x = float(ankle_ahead_of_hip(hip, knee, leg))
        new_knee = knee + rng.uniform(0.0, 0.35)
        assert float(ankle_ahead_of_hip(hip_for_ankle_ahead(x, new_knee, leg), new_knee, leg)) == pytest.approx(
            x, abs=1e-9)
        assert hip_for_ankle_ahead(x, knee, leg) == pytest.approx(hip, abs=1e-9)


def test_exception_out_of_reach():
    """Say "out of reach" beyond the longest step and below the shortest, naming the reachable range."""
    config = ExoConfig()
    shortest, longest = step_length_range(config.leg, config.gait, config.limits)
    assert longest == config.gait.max_step_length_m
    with pytest.raises(OutOfReachError, match=r"out of reach"):
        mu_for_step_length(longest + 0.01, config.leg, config.gait, config.limits)
    with pytest.raises(OutOfReachError, match=r"0\.038 to 0\.700 m"):
        mu_for_step_length(shortest - 0.01, config.leg, config.gait, config.limits)


def test_joint_limits_bound_the_inverse():
    """Refuse a step that would need more hip extension than the limit, though shorter than the step cap."""
    config = ExoConfig()
    gait = replace(config.gait, max_step_length_m=3.0)
    limits = JointLimits(hip_extension_max_rad=math.radians(15.0))  # mu <= 1.5 with 10 deg at mu = 1
    assert mu_max(gait, limits) == pytest.approx(1.5)
    reachable = float(gait_step_length(1.5, config.leg, gait))
    assert mu_for_step_length(reachable, config.leg, gait, limits) == pytest.approx(1.5, abs=1e-7)
    with pytest.raises(OutOfReachError):
        mu_for_step_length(reachable + 1e-4, config.leg, gait, limits)


def test_leg_points_match_mujoco():
    """Match MuJoCo's site positions for the knee-free points (ankle, heel, toe) at random poses."""
    mujoco = pytest.importorskip("mujoco")
    leg = LegConfig()
    model = mujoco.MjModel.from_xml_string(legs_mjcf(leg))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(11)
    for _ in range(50):
        q = np.array([rng.uniform(-0.5, 2.0), rng.uniform(0.0, 1.7)])
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        hip = data.site("left_hip").xpos
        points = leg_points(q[0], q[1], leg)
        for name in ("ankle", "heel", "toe"):
            site = data.site(f"left_{name}").xpos - hip
            np.testing.assert_allclose(getattr(points, name), site[[0, 2]], atol=1e-12)
        assert ankle_ahead_of_hip(q[0], q[1], leg) == pytest.approx(data.site("left_ankle").xpos[0] - hip[0], abs=1e-12)
