"""The MJCF model built from ExoConfig: loads, is sized by LegConfig, and moves as control's kinematics."""

import math
from dataclasses import replace

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from exocross.control import ExoConfig, JointLimits, LegConfig, leg_points  # noqa: E402
from exocross.pipeline.geometry import world_from_camera  # noqa: E402
from exocross.sim.errors import SimConfigError  # noqa: E402
from exocross.sim.model import (CourseBox, SimModelConfig, build_mjcf, build_model,  # noqa: E402
                                standing_hip_height)

COURSE = (CourseBox(x=0.6, y=0.0, length=0.2, width=0.5, height=0.1),
          CourseBox(x=1.2, y=-0.1, length=0.15, width=0.3, height=0.2, color=(40.0, 80.0, 200.0)))


def test_smoke():
    """Build and compile the default model: every looked-up name exists."""
    model = build_model(ExoConfig())
    for side in ("left", "right"):
        for joint in ("hip", "knee", "ankle"):
            model.joint(f"{side}_{joint}")
        for part in ("thigh", "shank", "foot"):
            model.geom(f"{side}_{part}")
        for site in ("hip", "ankle", "heel", "toe"):
            model.site(f"{side}_{site}")
    model.site("camera"), model.sensor("camera_accel"), model.geom("floor"), model.body("pelvis")
    assert model.nu == 7  # two guide servos, four joint motors, the abled ankle's servo
    assert "<mujoco" in build_mjcf(ExoConfig())


@pytest.mark.parametrize("exo, config, course", [
    (ExoConfig(), SimModelConfig(), COURSE),
    (ExoConfig(leg=LegConfig.from_anthropometry(60.0, 1.55), limits=JointLimits(hip_torque_max_nm=50.0)),
     SimModelConfig(ankle_stiffness_nm_per_rad=None, camera_pitch_deg=35.0, camera_height_m=0.75,
                    camera_ahead_of_hip_m=0.1), COURSE[:1]),
    (ExoConfig(leg=LegConfig.from_anthropometry(95.0, 1.92)), SimModelConfig(timestep_s=0.002), ()),
])
def test_shape(exo, config, course):
    """Size geoms, ranges and motor limits from the configs, and place the obstacles and the camera."""
    model = build_model(exo, course, config=config)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    leg, limits = exo.leg, exo.limits
    np.testing.assert_allclose(model.geom("left_foot").size, [leg.foot_length_m / 2, config.foot_width_m / 2,
                                                              leg.ankle_height_m / 2])
    np.testing.assert_allclose(model.geom("right_thigh").size[:2], [config.thigh_radius_m, leg.thigh_length_m / 2])
    np.testing.assert_allclose(model.actuator("left_hip_motor").ctrlrange, [-limits.hip_torque_max_nm,
                                                                             limits.hip_torque_max_nm])
    np.testing.assert_allclose(model.actuator("right_knee_motor").ctrlrange, [-limits.knee_torque_max_nm,
                                                                               limits.knee_torque_max_nm])
    np.testing.assert_allclose(model.joint("left_hip").range,
                               [-limits.hip_extension_max_rad, limits.hip_flexion_max_rad])
    ankles = ((config.ankle_stiffness_nm_per_rad is not None)  # the affected one, welded without its spring
              + (config.ankle_stiffness_nm_per_rad is not None or config.abled_ankle_stiffness_nm_per_rad is not None))
    assert model.njnt == 6 + ankles
    for i, box in enumerate(course):
        np.testing.assert_allclose(data.geom(f"obstacle_{i}").xpos, [box.x, box.y, box.height / 2])
    # standing straight: soles on the floor, camera at its height, ahead of the hips, pitched down
    assert abs(data.site("left_heel").xpos[2]) < 1e-9 and abs(data.site("right_toe").xpos[2]) < 1e-9
    np.testing.assert_allclose(data.site("camera").xpos,
                               [config.camera_ahead_of_hip_m, 0.0, config.camera_height_m], atol=1e-9)
    np.testing.assert_allclose(data.site("camera").xmat.reshape(3, 3),
                               world_from_camera(math.radians(config.camera_pitch_deg)), atol=1e-9)
    assert abs(data.site("left_hip").xpos[2] - standing_hip_height(leg)) < 1e-9


def test_matches_control_kinematics():
    """Place knee, ankle, heel and toe where control's leg_points puts them for the same joint angles."""
    exo = ExoConfig()
    model = build_model(exo)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(123)
    for _ in range(5):
        hip, knee = rng.uniform(-0.4, 1.2), rng.uniform(0.0, 1.5)
        data.qpos[:] = 0.0
        data.qpos[model.joint("right_hip").qposadr[0]] = hip
        data.qpos[model.joint("right_knee").qposadr[0]] = knee
        mujoco.mj_forward(model, data)
        hip_point = data.site("right_hip").xpos
        want = leg_points(hip, knee, exo.leg)  # x forward, z up, from the hip; ankle at right angles
        for name, point in (("ankle", want.ankle), ("heel", want.heel), ("toe", want.toe)):
            got = data.site(f"right_{name}").xpos - hip_point
            np.testing.assert_allclose(got[[0, 2]], point, atol=1e-9, err_msg=name)
        np.testing.assert_allclose((data.body("right_shank").xpos - hip_point)[[0, 2]], want.knee, atol=1e-9)


def test_exception():
    """Reject a soft contact shorter than two steps, a negative ankle spring and a flat box."""
    with pytest.raises(SimConfigError, match="contact_time_constant_s"):
        SimModelConfig(timestep_s=0.004)
    with pytest.raises(SimConfigError, match="ankle_stiffness"):
        replace(SimModelConfig(), ankle_stiffness_nm_per_rad=-1.0)
    with pytest.raises(SimConfigError, match="course box"):
        CourseBox(x=0.0, y=0.0, length=0.2, width=0.2, height=0.0)
