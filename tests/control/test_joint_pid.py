"""Joint tracking on a simulated leg: MuJoCo built from the config is the plant, the controller runs
its own model (exact, or with deliberately wrong masses)."""

from dataclasses import replace

import numpy as np
import pytest

from exocross.control import JOINT_NAMES, ExoConfig, JointControlConfig, JointLimits, JointPID, LegConfig
from exocross.control import plan_crossing, step_trajectory
from exocross.control.trajectory import JointTrajectory

from .mjcf import legs_mjcf
from .world import standing_pose

mujoco = pytest.importorskip("mujoco")


def _scaled_masses(leg: LegConfig, factor: float) -> LegConfig:
    return replace(leg, thigh_mass_kg=leg.thigh_mass_kg * factor, shank_mass_kg=leg.shank_mass_kg * factor,
                   foot_mass_kg=leg.foot_mass_kg * factor)


def _run(trajectory: JointTrajectory, pid: JointPID, plant_leg: LegConfig, *, hold_s: float = 0.5):
    """Track ``trajectory`` on MuJoCo; returns (times, reference, measured, torques), each (T, 4)."""
    model = mujoco.MjModel.from_xml_string(legs_mjcf(plant_leg, sides=("left", "right")))
    data = mujoco.MjData(model)
    qpos = np.array([model.joint(name).qposadr[0] for name in JOINT_NAMES])
    dof = np.array([model.joint(name).dofadr[0] for name in JOINT_NAMES])
    ctrl = np.array([model.actuator(f"{name}_motor").id for name in JOINT_NAMES])
    data.qpos[qpos] = trajectory.sample(0.0)[0]
    mujoco.mj_forward(model, data)
    period = pid.config.control_period_s
    substeps = round(period / model.opt.timestep)
    times = np.arange(0.0, trajectory.duration_s + hold_s, period)
    reference, measured, torques = [], [], []
    for t in times:
        q_ref, qd_ref = trajectory.sample(t)
        torque = pid.torques(q_ref, qd_ref, data.qpos[qpos].copy(), data.qvel[dof].copy())
        data.ctrl[ctrl] = torque
        reference.append(q_ref)
        measured.append(data.qpos[qpos].copy())
        torques.append(torque)
        mujoco.mj_step(model, data, nstep=substeps)
    return times, np.array(reference), np.array(measured), np.array(torques)


def _crossing_trajectory(config: ExoConfig) -> JointTrajectory:
    start = standing_pose(config, config.crossing.abled_side)
    plan, why = plan_crossing(start, config.crossing.affected_side, config.leg.ankle_to_toe_m + 0.1, 0.15, 0.12, config,
                              error_m=0.01)
    assert plan is not None, why
    return plan.trajectory


def test_gravity_compensation_holds_a_static_pose():
    """Hold random static poses with gravity compensation alone (zero gains); without it the leg falls."""
    config = ExoConfig()
    rng = np.random.default_rng(5)
    no_feedback = JointControlConfig(kp_nm_per_rad=(0.0, 0.0), ki_nm_per_rad_s=(0.0, 0.0), kd_nm_s_per_rad=(0.0, 0.0))
    for _ in range(5):
        pose = np.array([rng.uniform(-0.4, 1.2), rng.uniform(0.1, 1.4), rng.uniform(-0.4, 1.2), rng.uniform(0.1, 1.4)])
        hold = JointTrajectory(np.array([0.0, 2.0]), np.stack([pose, pose]))
        pid = JointPID(no_feedback, config.limits, config.leg)
        _, _, measured, _ = _run(hold, pid, config.leg, hold_s=0.0)
        assert np.abs(measured - pose).max() < 1e-3
    falling = JointPID(no_feedback, config.limits, replace(config.leg, thigh_mass_kg=1e-6, shank_mass_kg=1e-6,
                                                            foot_mass_kg=1e-6))
    _, _, measured, _ = _run(hold, falling, config.leg, hold_s=0.0)
    assert np.abs(measured - pose).max() > 0.1


@pytest.mark.parametrize("mass_factor", [1.0, 0.8, 1.2])
def test_tracks_steps_with_wrong_masses(mass_factor):
    """Track a normal step and a crossing swing within 5 deg (RMS 0.6 deg) and settle within 0.1 deg in
    1 s, with the model's masses exact or 20 % off (measured: at most 4.7 deg, at the normal step's
    knee fold to 75 deg in 0.35 s, and RMS 0.55 deg)."""
    config = ExoConfig()
    pid = JointPID(config.joint_control, config.limits, _scaled_masses(config.leg, mass_factor))
    for trajectory in (step_trajectory(standing_pose(config, "left"), "right", 1.0, config.gait, config.leg),
                       _crossing_trajectory(config)):
        pid.state.reset()
        times, reference, measured, torques = _run(trajectory, pid, config.leg, hold_s=1.0)
        error = np.degrees(np.abs(reference - measured))
        moving = times <= trajectory.duration_s
        assert error.max() < 5.0
        assert np.sqrt(np.mean(error[moving] ** 2)) < 0.6
        assert error[-1].max() < 0.1
        assert (np.abs(torques) <= pid.torque_limit + 1e-12).all()


def test_integral_removes_the_model_error():
    """Leave a steady error with 20 % light masses and no integral; remove it with the integral."""
    config = ExoConfig()
    pose = np.radians([40.0, 60.0, 40.0, 60.0])
    hold = JointTrajectory(np.array([0.0, 1.5]), np.stack([pose, pose]))
    wrong = _scaled_masses(config.leg, 0.8)
    errors = {}
    for name, control in (("pd", replace(config.joint_control, ki_nm_per_rad_s=(0.0, 0.0))),
                          ("pid", config.joint_control)):
        _, _, measured, _ = _run(hold, JointPID(control, config.limits, wrong), config.leg)
        errors[name] = np.degrees(np.abs(measured[-1] - pose)).max()
    assert errors["pd"] > 0.1 and errors["pid"] < 0.05


class _PIDWithoutAntiWindup(JointPID):
    """The same law with a plain integrator, to show what the anti-windup is worth."""

    def torques(self, q_ref, qd_ref, q, qd, *, dt_s=None, feedback_scale=None):
        error = q_ref - q
        self.state.integral += error * self.config.control_period_s
        wanted = self.gravity(q) + self.kp * error + self.ki * self.state.integral + self.kd * (qd_ref - qd)
        return np.clip(wanted, -self.torque_limit, self.torque_limit)


def test_saturation_and_anti_windup():
    """Never exceed the torque limits; after saturating, overshoot less than half what a plain integrator does."""
    config = ExoConfig()
    limits = JointLimits(hip_torque_max_nm=40.0, knee_torque_max_nm=15.0)
    start, target = np.radians([0.0, 5.0, 0.0, 5.0]), np.radians([45.0, 60.0, 0.0, 5.0])
    # 0.3 s is too fast for these weak actuators: the hip saturates for about a third of the run.
    fast = JointTrajectory(np.array([0.0, 0.3]), np.stack([start, target]))
    overshoot, final = {}, {}
    for name, cls in (("anti_windup", JointPID), ("plain", _PIDWithoutAntiWindup)):
        pid = cls(config.joint_control, limits, config.leg)
        _, _, measured, torques = _run(fast, pid, config.leg, hold_s=2.0)
        assert (np.abs(torques[:, 0]) <= 40.0 + 1e-12).all() and (np.abs(torques[:, 1]) <= 15.0 + 1e-12).all()
        assert np.mean(np.abs(torques[:, 0]) >= 40.0 - 1e-9) > 0.2
        overshoot[name] = np.degrees(measured[:, :2] - target[:2]).max()
        final[name] = np.degrees(np.abs(measured[-1] - target)).max()
    assert overshoot["anti_windup"] < 1.2 and overshoot["plain"] > 2 * overshoot["anti_windup"]
    assert final["anti_windup"] < 0.05
    pid = JointPID(config.joint_control, limits, config.leg)
    _run(fast, pid, config.leg, hold_s=0.0)
    ki = np.tile(config.joint_control.ki_nm_per_rad_s, 2)
    assert (np.abs(ki * pid.state.integral) <= config.joint_control.integral_limit_nm + 1e-9).all()


def test_exception_reset_mask_shape():
    """Reject a reset mask of the wrong shape, naming both shapes."""
    config = ExoConfig()
    pid = JointPID(config.joint_control, config.limits, config.leg)
    pid.state.integral[:] = 1.0
    pid.state.reset(np.array([True, False, False, False]))
    np.testing.assert_array_equal(pid.state.integral, [0.0, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"shape \(4,\), got \(2,\)"):
        pid.state.reset(np.array([True, False]))
