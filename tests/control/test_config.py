"""Config defaults from their sources and validation errors."""

import dataclasses
import math

import pytest

from exocross.control import (ConfigError, CrossingConfig, ExoConfig, GaitConfig, JointControlConfig, JointLimits,
                              LegConfig, PlannerConfig)


def test_defaults_follow_de_leva():
    """Give de Leva's (1996) male segment fractions for a 75 kg, 1.75 m user plus the assumed exoskeleton links."""
    leg = LegConfig()
    assert leg.thigh_length_m == pytest.approx(0.2425 * 1.75, abs=1e-3)
    assert leg.shank_length_m == pytest.approx(0.2493 * 1.75, abs=1e-3)
    assert leg.thigh_mass_kg == pytest.approx(0.1416 * 75 + 2.0)
    assert leg.shank_mass_kg == pytest.approx(0.0433 * 75 + 1.5)
    assert leg.foot_mass_kg == pytest.approx(0.0137 * 75 + 0.5)
    # The combined centre of mass lies between the person's (40.95 % down the thigh) and the link's (50 %).
    assert 0.4095 * leg.thigh_length_m < leg.thigh_com_m < 0.5 * leg.thigh_length_m
    assert LegConfig.from_anthropometry(75.0, 1.75) == leg


def test_joint_limits_from_the_data_sheet():
    """Give the exoskeleton range of PMC10918848 Table 2: hip -30..115 deg, knee 0..100 deg."""
    limits = JointLimits()
    assert math.degrees(limits.hip_flexion_max_rad) == pytest.approx(115.0)
    assert math.degrees(limits.hip_extension_max_rad) == pytest.approx(30.0)
    assert math.degrees(limits.knee_flexion_max_rad) == pytest.approx(100.0)


@pytest.mark.parametrize("make, match", [
    (lambda: LegConfig(thigh_length_m=0.0), r"leg\.thigh_length_m: out of range, got 0\.0"),
    (lambda: LegConfig(thigh_com_m=1.0), r"leg\.thigh_com_m"),
    (lambda: LegConfig.from_anthropometry(-1.0, 1.7), r"expected body mass and stature > 0"),
    (lambda: JointLimits(knee_torque_max_nm=-5.0), r"limits\.knee_torque_max_nm"),
    (lambda: GaitConfig(knee_swing_rad=0.2), r"gait\.knee_swing_rad"),
    (lambda: GaitConfig(mu_min=1.0), r"gait\.mu_min"),
    (lambda: PlannerConfig(crossing_distance_m=0.03), r"planner\.crossing_distance_m"),
    (lambda: PlannerConfig(max_perception_age_s=0.0), r"planner\.max_perception_age_s"),
    (lambda: PlannerConfig(turn_release_queries=0), r"planner\.turn_release_queries"),
    (lambda: CrossingConfig(affected_side="both"), r"expected 'left' or 'right', got 'both'"),
    (lambda: CrossingConfig(abled_mode="drive"), r"abled_mode"),
    (lambda: CrossingConfig(abled_assist_gain=1.5), r"crossing\.abled_assist_gain"),
    (lambda: JointControlConfig(kp_nm_per_rad=(1.0,)), r"expected two gains >= 0"),
    (lambda: ExoConfig(gait=GaitConfig(hip_stance_rad=math.radians(35.0))), r"within the joint limits"),
])
def test_exception(make, match):
    """Raise ConfigError naming the field and its value."""
    with pytest.raises(ConfigError, match=match):
        make()


def test_frozen():
    """Refuse to change a setting after construction."""
    with pytest.raises(dataclasses.FrozenInstanceError):
        PlannerConfig().safety_buffer_m = 0.0


def test_every_field_documented():
    """Give every config field a docstring with a unit or a meaning (read from the source)."""
    import ast
    import inspect

    from exocross.control import config as module
    tree = ast.parse(inspect.getsource(module))
    for cls in (n for n in tree.body if isinstance(n, ast.ClassDef)):
        body = cls.body
        for i, node in enumerate(body):
            if isinstance(node, ast.AnnAssign):
                doc = body[i + 1] if i + 1 < len(body) else None
                assert isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant), (cls.name, node.target.id)
