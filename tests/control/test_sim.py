"""The simulated test stand against MuJoCo: the same legs, the same torques, the same motion."""

import numpy as np
import pytest

from exocross.control import JOINT_NAMES, ExoInterfaceSim, LegConfig

from .mjcf import legs_mjcf

mujoco = pytest.importorskip("mujoco")


def test_free_swing_matches_mujoco():
    """Swing both legs freely from a raised pose for 0.6 s, as MuJoCo does, within 0.01 rad."""
    leg = LegConfig()
    start = np.radians([60.0, 20.0, -20.0, 70.0])
    sim = ExoInterfaceSim(leg, start, time_step_s=0.0002)
    model = mujoco.MjModel.from_xml_string(legs_mjcf(leg, sides=("left", "right"), timestep_s=0.0002))
    data = mujoco.MjData(model)
    qpos = np.array([model.joint(name).qposadr[0] for name in JOINT_NAMES])
    data.qpos[qpos] = start
    constant = np.array([5.0, -2.0, 0.0, 3.0])
    sim.send_torques(constant)
    data.ctrl[[model.actuator(f"{name}_motor").id for name in JOINT_NAMES]] = constant
    for _ in range(6):
        sim.advance(0.1)
        mujoco.mj_step(model, data, nstep=500)
        np.testing.assert_allclose(sim.read_joints().angles_rad, data.qpos[qpos], atol=0.01)
    assert np.abs(sim.read_joints().angles_rad - start).max() > 0.5  # it did swing
