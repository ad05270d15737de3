"""The leg model's gravity torques, mass matrix and bias forces against MuJoCo built from the same config."""

import numpy as np
import pytest

from exocross.control.config import LegConfig
from exocross.control.dynamics import bias_torques, gravity_torques, mass_matrix

from .mjcf import legs_mjcf

mujoco = pytest.importorskip("mujoco")

_LEGS = [LegConfig(), LegConfig.from_anthropometry(55.0, 1.58), LegConfig.from_anthropometry(100.0, 1.95)]


def _model(leg):
    model = mujoco.MjModel.from_xml_string(legs_mjcf(leg))
    return model, mujoco.MjData(model)


@pytest.mark.parametrize("leg", _LEGS)
def test_gravity_matches_mujoco(leg):
    """Match MuJoCo's qfrc_bias at zero velocity over random poses within the joint range."""
    model, data = _model(leg)
    rng = np.random.default_rng(123)
    worst = 0.0
    for _ in range(200):
        q = np.array([rng.uniform(-0.52, 2.0), rng.uniform(0.0, 1.75)])
        data.qpos[:] = q
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(gravity_torques(q, leg), data.qfrc_bias, rtol=1e-9, atol=1e-9)
        worst = max(worst, float(np.max(np.abs(gravity_torques(q, leg) - data.qfrc_bias))))
    assert worst < 1e-9


def test_gravity_known_pose():
    """Give the hand-computed torques with the leg held horizontal forward, knee straight."""
    leg = LegConfig()
    g = 9.81
    shank_and_foot = (leg.shank_mass_kg * (leg.thigh_length_m + leg.shank_com_m)
                      + leg.foot_mass_kg * (leg.thigh_length_m + leg.shank_length_m + leg.foot_com_down_m))
    hip = g * (leg.thigh_mass_kg * leg.thigh_com_m + shank_and_foot)
    # The knee carries the shank and foot only; the foot's forward offset now points up, no lever.
    knee = -g * (leg.shank_mass_kg * leg.shank_com_m + leg.foot_mass_kg * (leg.shank_length_m + leg.foot_com_down_m))
    np.testing.assert_allclose(gravity_torques(np.array([np.pi / 2, 0.0]), leg), [hip, knee], rtol=1e-12)
    np.testing.assert_allclose(gravity_torques(np.array([0.0, 0.0]), leg),
                               [g * leg.foot_mass_kg * leg.foot_com_forward_m] * 2 * np.array([1, -1]), atol=1e-12)


@pytest.mark.parametrize("leg", _LEGS[:2])
def test_mass_matrix_and_bias_match_mujoco(leg):
    """Match MuJoCo's mass matrix and full bias forces at random poses and velocities (the sim's dynamics)."""
    model, data = _model(leg)
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = np.array([rng.uniform(-0.52, 2.0), rng.uniform(0.0, 1.75)])
        qd = rng.uniform(-4.0, 4.0, 2)
        data.qpos[:], data.qvel[:] = q, qd
        mujoco.mj_forward(model, data)
        full = np.zeros((2, 2))
        if hasattr(data, "qM"):  # MuJoCo 3.x; 4.x reads the sparse matrix from data itself
            mujoco.mj_fullM(model, full, data.qM)
        else:
            mujoco.mj_fullM(model, data, full)
        np.testing.assert_allclose(mass_matrix(q, leg), full, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(bias_torques(q, qd, leg), data.qfrc_bias, rtol=1e-9, atol=1e-9)
