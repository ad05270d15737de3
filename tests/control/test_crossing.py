"""The crossing step: its length, the swing search's verdicts, the planned foot path."""

import numpy as np
import pytest

from exocross.control import ExoConfig, JointTrajectory, crossing_step_length, leg_points, plan_crossing
from exocross.control.crossing import _foot_heights, landed_pose
from exocross.control.joint_pid import leg_slice

from .world import standing_pose


def test_step_length_hand_computed():
    """Land the heel the far-edge margin plus the error beyond the far edge."""
    config = ExoConfig()
    # near 0.30, depth 0.10 -> far 0.40; + margin 0.05 + error 0.01 + heel 0.06 behind the ankle.
    assert crossing_step_length(0.30, 0.10, config, 0.01) == pytest.approx(0.40 + 0.05 + 0.01 + 0.06)


def test_planned_sole_clears_the_box():
    """Keep every sole point of the planned swing the clearance margin from the box, heel landing beyond it."""
    config = ExoConfig()
    start = standing_pose(config, "right")
    near, depth, height, error = config.leg.ankle_to_toe_m + 0.08, 0.15, 0.12, 0.01
    plan, why = plan_crossing(start, "left", near, depth, height, config, error_m=error, height_error_m=error)
    assert plan is not None, why
    q, _ = plan.trajectory.sample(np.linspace(0.0, plan.trajectory.duration_s, 400))
    stance, swing = q[:, leg_slice("right")], q[:, leg_slice("left")]
    stance_ankle = leg_points(stance[:, 0], stance[:, 1], config.leg).ankle
    hip = np.stack([-stance_ankle[:, 0], config.leg.ankle_height_m - stance_ankle[:, 1]], axis=-1)
    points = leg_points(swing[:, 0], swing[:, 1], config.leg)
    along = np.linspace(0.0, 1.0, 21)[:, None]
    sole = hip[:, None, :] + points.heel[:, None, :] + along * (points.toe - points.heel)[:, None, :]
    beside = np.maximum(np.maximum(near - sole[..., 0], sole[..., 0] - (near + depth)), 0.0)
    distance = np.hypot(beside, np.maximum(sole[..., 1] - height, 0.0))
    assert distance.min() >= config.crossing.clearance_margin_m + error - 0.003  # the search samples 80 instants
    assert plan.clearance_m >= config.crossing.clearance_margin_m + error
    # At heel strike the sole lies flat: its heel is ankle_to_heel behind the landing ankle.
    assert plan.step_length_m - config.leg.ankle_to_heel_m >= near + depth + config.crossing.far_edge_margin_m


@pytest.mark.parametrize("depth, height, reason", [
    (0.10, 0.26, "too high"),
    (0.35, 0.05, "too long"),
    (0.20, 0.22, "no swing within the joint limits"),
])
def test_refuses_with_reason(depth, height, reason):
    """Refuse an obstacle too high, too long, or beyond what a swing within the joint limits can clear."""
    config = ExoConfig()
    plan, why = plan_crossing(standing_pose(config, "right"), "left", config.leg.ankle_to_toe_m + 0.1, depth, height,
                              config, error_m=0.01)
    assert plan is None and why.startswith(reason)


@pytest.mark.parametrize("swing", ["left", "right"], ids=["affected", "abled"])
def test_search_sole_points_match_the_forward_kinematics(swing):
    """Place the swing search's sole points (its own fast kinematics) where ``leg_points`` puts them,
    the sole at right angles to the shank for the affected leg and level for the abled leg."""
    config = ExoConfig()
    rng = np.random.default_rng(4)
    poses = rng.uniform([-0.4, 0.0, -0.4, 0.0], [1.5, 1.6, 1.5, 1.6], size=(5, 9, 4))
    poses[:, :, leg_slice("right" if swing == "left" else "left")] = poses[:, :1, leg_slice(
        "right" if swing == "left" else "left")]  # one stance path for all candidates, as in the search
    trajectory = JointTrajectory(np.array([0.0, 0.3, 0.6, 1.0, 1.6]), poses)
    x, z, q, _ = _foot_heights(trajectory, swing, config)
    stance = q[..., leg_slice("right" if swing == "left" else "left")]
    stance_ankle = leg_points(stance[..., 0], stance[..., 1], config.leg).ankle
    points = leg_points(q[..., leg_slice(swing)][..., 0], q[..., leg_slice(swing)][..., 1], config.leg,
                        sole_level=swing != config.crossing.affected_side)
    along = np.linspace(0.0, 1.0, x.shape[-1])
    sole = points.heel[..., None, :] + along[:, None] * (points.toe - points.heel)[..., None, :]
    np.testing.assert_allclose(x, -stance_ankle[..., None, 0] + sole[..., 0], atol=1e-12)
    np.testing.assert_allclose(z, config.leg.ankle_height_m - stance_ankle[..., None, 1] + sole[..., 1], atol=1e-12)


def test_trailing_foot_nearer_than_the_margin_still_crosses():
    """The abled foot left 5.5 cm behind a 26 cm deep box (the margin is 5 cm plus 1 cm of error) still
    finds its swing: while rising from the floor it only must not get nearer than it stood, later it keeps
    the margin (found in the simulator: the check at the very first instant refused every swing)."""
    config = ExoConfig()
    start = np.radians([28.4, 5.0, -14.8, 13.3])  # the affected (left) foot over the box, the right behind it
    plan, why = plan_crossing(start, "right", -0.434, 0.264, 0.034, config, error_m=0.01, height_error_m=0.01)
    assert plan is not None, why
    x, z, _, _ = _foot_heights(JointTrajectory(plan.trajectory.times_s, plan.trajectory.poses[:, None, :]), "right",
                            config)
    beside = np.maximum(np.maximum(-0.434 - x, x - (-0.434 + 0.264)), 0.0)[:, 0]
    distance = np.hypot(np.maximum(beside - 0.01, 0.0), np.maximum(z[:, 0] - 0.044, 0.0)).min(axis=1)
    assert distance.min() >= distance[0] - 1e-9  # never nearer than at the start
    later = np.linspace(0.0, 1.0, len(distance)) >= 0.2
    assert distance[later].min() >= config.crossing.clearance_margin_m


@pytest.mark.parametrize("step_m, hovers", [(0.68, True), (0.30, False)])
def test_landed_pose_sinks_the_hips_until_the_hovering_foot_is_down(step_m, hovers):
    """A long step's end pose leaves the swing heel in the air; landed, the stance knee has flexed under an
    unmoved stance ankle until the swing foot's lowest sole point is level with the stance sole (forward
    kinematics); a step that ends with the foot at or below the floor is left as it is."""
    from exocross.control.kinematics import mu_for_step_length
    from exocross.control.trajectory import step_end_pose

    config = ExoConfig()
    leg, affected = config.leg, config.crossing.affected_side
    stance_side = config.crossing.abled_side
    mu = mu_for_step_length(step_m, leg, config.gait, config.limits)
    end = step_end_pose(standing_pose(config, stance_side), affected, mu, config.gait)

    def lowest_above_stance_sole(q):
        foot = leg_points(q[leg_slice(affected)][0], q[leg_slice(affected)][1], leg)
        ankle = leg_points(q[leg_slice(stance_side)][0], q[leg_slice(stance_side)][1], leg).ankle
        return min(foot.heel[1], foot.toe[1]) - (ankle[1] - leg.ankle_height_m), ankle

    hover, ankle = lowest_above_stance_sole(end)
    landed = landed_pose(end, affected, config)
    assert (hover > 0.005) == hovers
    np.testing.assert_array_equal(landed[leg_slice(affected)], end[leg_slice(affected)])
    if hovers:
        after, landed_ankle = lowest_above_stance_sole(landed)
        assert after == pytest.approx(0.0, abs=1e-9) and landed_ankle[0] == pytest.approx(ankle[0], abs=1e-9)
        assert landed[leg_slice(stance_side)][1] > end[leg_slice(stance_side)][1]
    else:
        np.testing.assert_array_equal(landed, end)
