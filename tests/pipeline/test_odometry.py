"""RGB-D visual odometry (pipeline/odometry.py) against known motion, real mocap and bad input."""

import dataclasses

import numpy as np
import pytest

from exocross.pipeline import (ConfigError, DemoSceneConfig, Frame, FrameSourceDemo, FrameSourceRecording, Intrinsics,
                               Pose)
from exocross.pipeline._odometry_photometric import photometric_terms, select_points
from exocross.pipeline._odometry_solver import NoiseModel, adjust_window, exp_se3
from exocross.pipeline.geometry import matrix_from_quaternion_wxyz, quaternion_wxyz_from_matrix, world_from_camera
from exocross.pipeline.odometry import FrameOdometry, OdometryConfig

_INTRINSICS = Intrinsics(width=424, height=240, fx=215.0, fy=215.0, ppx=211.5, ppy=119.5)


def _matrix(pose: Pose) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = matrix_from_quaternion_wxyz(pose.orientation_wxyz)
    out[:3, 3] = pose.position
    return out


def _relative_errors(truth: list[np.ndarray], estimate: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame relative pose errors: translation [m] and rotation [deg], shape (N - 1,) each."""
    translation, rotation = [], []
    for k in range(1, len(truth)):
        error = np.linalg.inv(np.linalg.inv(truth[k - 1]) @ truth[k]) @ (np.linalg.inv(estimate[k - 1]) @ estimate[k])
        translation.append(np.linalg.norm(error[:3, 3]))
        rotation.append(np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    return np.array(translation), np.array(rotation)


def _ate_rmse(truth: list[np.ndarray], estimate: list[np.ndarray]) -> float:
    """RMSE [m] of camera positions after aligning the first frame: truth[0] @ estimate[0]^-1 @ estimate[k]."""
    align = truth[0] @ np.linalg.inv(estimate[0])
    return float(np.sqrt(np.mean([np.sum(((align @ e)[:3, 3] - t[:3, 3]) ** 2) for t, e in zip(truth, estimate)])))


def _ate_rmse_se3(truth: list[np.ndarray], estimate: list[np.ndarray]) -> float:
    """RMSE [m] of camera positions after the best rigid alignment of all of them (Horn / Umeyama, no scale)."""
    p, q = np.array([e[:3, 3] for e in estimate]), np.array([t[:3, 3] for t in truth])
    u, _, vt = np.linalg.svd((q - q.mean(axis=0)).T @ (p - p.mean(axis=0)))
    rotation = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return float(np.sqrt(np.mean(np.sum(((p - p.mean(axis=0)) @ rotation.T + q.mean(axis=0) - q) ** 2, axis=1))))


def _texture(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Grey value 30..230 of a random 4 cm checker on coordinates x, y [m]: sharp corners for ORB."""
    cells = np.random.default_rng(seed).integers(30, 230, size=(256, 256))
    return cells[np.floor(x / 0.04).astype(int) % 256, np.floor(y / 0.04).astype(int) % 256]


def _render_textured(world_T_camera: np.ndarray, *, with_box: bool, textured: bool, index: int) -> Frame:
    """Ray-cast a floor (z = 0) and optionally one box (0.3 x 0.4 x 0.15 m at x = 1.1 m), both
    textured with a random checker or both flat grey; depth with 1 mm noise at 1 m."""
    intr = _INTRINSICS
    v, u = np.indices((intr.height, intr.width), dtype=np.float64)
    rays_camera = np.stack([(u - intr.ppx) / intr.fx, (v - intr.ppy) / intr.fy, np.ones_like(u)], axis=-1)
    rays = rays_camera @ world_T_camera[:3, :3].T
    origin = world_T_camera[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hit = np.where(rays[..., 2] < -1e-6, -origin[2] / rays[..., 2], np.inf)
        on_box = np.zeros(u.shape, dtype=bool)
        if with_box:
            lo, hi = np.array([0.95, -0.2, 0.0]), np.array([1.25, 0.2, 0.15])
            t0, t1 = (lo - origin) / rays, (hi - origin) / rays
            t_near, t_far = np.minimum(t0, t1).max(axis=-1), np.maximum(t0, t1).min(axis=-1)
            on_box = (t_near <= t_far) & (t_near > 0.0) & (t_near < t_hit)
            t_hit = np.where(on_box, t_near, t_hit)
    hit = np.isfinite(t_hit) & (t_hit < 6.0)
    points = origin + rays * np.where(hit, t_hit, 0.0)[..., None]
    x, y, height = points[..., 0], points[..., 1], points[..., 2]
    # Each box face gets the checker of the two coordinates that vary across it.
    side = on_box & (height < 0.15 - 1e-6)
    across = np.where(side & (np.isclose(x, 0.95) | np.isclose(x, 1.25)), y, x)
    if textured:
        grey = np.where(on_box, 60 + 0.6 * _texture(across, np.where(side, height, y), 2), _texture(x, y, 1))
    else:
        grey = np.where(on_box, 90, 160)
    grey = np.where(hit, grey, 0).astype(np.uint8)
    z = (points - origin) @ world_T_camera[:3, :3][:, 2]
    noise = np.random.default_rng(100 + index).normal(0.0, 0.001, z.shape) * z ** 2
    depth = np.where(hit, np.round((z + noise) * 1000.0), 0).astype(np.uint16)
    accel = world_T_camera[:3, :3].T @ np.array([0.0, 0.0, 9.80665])
    pose = Pose(position=world_T_camera[:3, 3], orientation_wxyz=quaternion_wxyz_from_matrix(world_T_camera[:3, :3]))
    return Frame(index=index, t=index / 15.0, depth=depth, depth_scale=0.001, intrinsics=intr,
                 color=np.repeat(grey[..., None], 3, axis=-1), accel=accel, pose=pose)


def _walk(frame_count: int, *, with_box: bool = True, textured: bool = True) -> list[Frame]:
    """A hip camera 0.85 m high, pitched 50 deg down, walking 2 cm a frame while yawing 0.5 deg a frame."""
    frames = []
    for k in range(frame_count):
        yaw = np.radians(0.5 * k)
        turn = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        world_T_camera = np.eye(4)
        world_T_camera[:3, :3] = turn @ world_from_camera(np.radians(50.0), np.radians(3.0))
        world_T_camera[:3, 3] = (0.02 * k, 0.004 * k, 0.85 + 0.01 * np.sin(k / 3.0))
        frames.append(_render_textured(world_T_camera, with_box=with_box, textured=textured, index=k))
    return frames


def _track_all(frames: list[Frame], config: OdometryConfig | None = None):
    odometry = FrameOdometry(config)
    return [odometry.track(frame) for frame in frames]


def test_smoke():
    """Track the first frame as the world origin with full confidence."""
    estimate = FrameOdometry().track(_walk(1)[0])
    assert not estimate.lost and estimate.keyframe and estimate.confidence == 1.0
    np.testing.assert_allclose(estimate.pose.position, 0.0)
    np.testing.assert_allclose(estimate.pose.orientation_wxyz, [1.0, 0.0, 0.0, 0.0])


def test_exception():
    """Reject out-of-range settings with ConfigError naming the field."""
    with pytest.raises(ConfigError, match="ratio_test"):
        OdometryConfig(ratio_test=1.5)
    with pytest.raises(ConfigError, match="max_depth_m"):
        OdometryConfig(min_depth_m=2.0, max_depth_m=1.0)


def test_known_motion_textured_scene():
    """Recover every relative pose of a textured walk within 1 cm and 0.5 deg, confidently."""
    frames = _walk(24)
    estimates = _track_all(frames)
    assert not any(e.lost for e in estimates)
    assert min(e.confidence for e in estimates) > 0.5
    translation, rotation = _relative_errors([_matrix(f.pose) for f in frames], [_matrix(e.pose) for e in estimates])
    assert translation.max() < 0.01 and rotation.max() < 0.5, (translation.max(), rotation.max())


def test_demo_scene():
    """Follow the built-in demo scene (a floor with a 4 % weave, two boxes, D435-like depth noise)
    within 1 cm and 0.5 deg per frame: the boxes' corners and faces fix the in-plane motion."""
    config = DemoSceneConfig(width=424, height=240, fx=255.0, fy=255.0, frame_count=15)
    frames = list(FrameSourceDemo(config, device="cpu"))
    estimates = _track_all(frames)
    assert not any(e.lost for e in estimates)
    truth, estimate = [_matrix(f.pose) for f in frames], [_matrix(e.pose) for e in estimates]
    translation, rotation = _relative_errors(truth, estimate)
    assert _ate_rmse(truth, estimate) < 0.01 and translation.max() < 0.01 and rotation.max() < 0.5


def test_keyframe_adjustment_pulls_back_a_misplaced_keyframe():
    """Return a keyframe knocked 2 cm and 1 deg off to where its matches and depth put it."""
    odometry = FrameOdometry()
    for frame in _walk(8):
        odometry.track(frame)
    keyframes = odometry._keyframes
    assert len(keyframes) >= 2
    settled = keyframes[-1].world_T_camera.copy()
    keyframes[-1].world_T_camera = np.linalg.inv(exp_se3(np.array([0.0, 0.0175, 0.0, 0.02, 0.0, 0.0]))
                                                 @ np.linalg.inv(settled))
    cfg = odometry.config
    noise = NoiseModel(cfg.depth_noise_per_m2, cfg.huber_sigmas, cfg.icp_weight, cfg.icp_max_distance_m,
                       np.sin(np.radians(cfg.gravity_sigma_deg)), cfg.ransac_reprojection_px)
    adjust_window(keyframes[1:], None, np.array([[_INTRINSICS.fx, 0.0, _INTRINSICS.ppx],
                                                 [0.0, _INTRINSICS.fy, _INTRINSICS.ppy], [0.0, 0.0, 1.0]]), noise, 5)
    error = np.linalg.inv(settled) @ keyframes[-1].world_T_camera
    angle = np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
    assert np.linalg.norm(error[:3, 3]) < 0.003 and angle < 0.1, (error[:3, 3], angle)
    np.testing.assert_allclose(keyframes[-1].points_world[0], keyframes[-1].world_T_camera[:3, :3]
                               @ keyframes[-1].points_camera[0] + keyframes[-1].world_T_camera[:3, 3])


def test_edge_flat_textureless_floor():
    """Answer a flat, uniformly grey floor with no confident pose: nothing fixes the in-plane motion."""
    estimates = _track_all(_walk(4, with_box=False, textured=False))
    for estimate in estimates[1:]:
        assert estimate.confidence < 0.3 and estimate.reason
        assert estimate.lost == (estimate.pose is None)


def test_edge_zero_depth():
    """Answer all-zero depth as lost with a reason, also after a good frame."""
    odometry = FrameOdometry()
    good = _walk(2)
    odometry.track(good[0])
    estimate = odometry.track(dataclasses.replace(good[1], depth=np.zeros_like(good[1].depth)))
    assert estimate.lost and estimate.pose is None and estimate.confidence == 0.0 and "depth" in estimate.reason


def test_edge_no_color_no_accel():
    """Answer a frame without colour from depth alone at low confidence with a reason (floor and
    one box leave the sideways motion weak); a missing accelerometer changes nothing."""
    frames = _walk(3)
    odometry = FrameOdometry()
    odometry.track(frames[0])
    no_color = odometry.track(dataclasses.replace(frames[1], color=None))
    assert not no_color.lost and no_color.confidence < 0.3 and "colour" in no_color.reason
    no_accel = odometry.track(dataclasses.replace(frames[2], accel=None))
    assert not no_accel.lost and no_accel.confidence > 0.5
    translation, rotation = _relative_errors([_matrix(frames[0].pose), _matrix(frames[2].pose)],
                                             [np.eye(4), _matrix(no_accel.pose)])
    assert translation[0] < 0.01 and rotation[0] < 0.5


def test_reset():
    """Start a new world frame at the next frame after reset()."""
    frames = _walk(3)
    odometry = FrameOdometry()
    odometry.track(frames[0])
    odometry.reset()
    estimate = odometry.track(frames[2])
    assert estimate.keyframe
    np.testing.assert_allclose(estimate.pose.position, 0.0)


@pytest.mark.realdata
def test_tum_fr1_rpy_ate(realdata):
    """Keep the ATE RMSE on the real TUM fr1/rpy frames below 4.0 cm after aligning the first frame
    and below 2.5 cm after the best rigid alignment (measured 3.84 and 2.38: docs/odometry.md)."""
    frames = list(FrameSourceRecording(realdata / "recordings" / "tum_fr1_rpy_desk"))
    estimates = _track_all(frames)
    assert sum(e.lost for e in estimates) <= 2
    truth, estimate, last = [], [], None
    for frame, e in zip(frames, estimates):
        last = _matrix(e.pose) if e.pose is not None else last
        truth.append(_matrix(frame.pose))
        estimate.append(last)
    assert _ate_rmse(truth, estimate) < 0.040
    assert _ate_rmse_se3(truth, estimate) < 0.025


def test_photometric_terms_align_two_views():
    """Bring a pose knocked 1 cm and 0.9 deg off back within 1 mm and 0.05 deg on the grey values
    of two textured views alone (their Jacobian and sign), with the gain and offset of an exposure change."""
    frames = _walk(3)
    odometry = FrameOdometry()
    k = np.array([[_INTRINSICS.fx, 0.0, _INTRINSICS.ppx], [0.0, _INTRINSICS.fy, _INTRINSICS.ppy], [0.0, 0.0, 1.0]])
    levels = []
    for frame, gain in ((frames[0], 1.0), (frames[2], 0.8)):
        grey = np.clip(frame.color[..., 0] * gain + 10.0, 0, 255).astype(np.uint8)
        levels.append(odometry._intensity_level(grey, frame.depth * np.float32(frame.depth_scale), k, _INTRINSICS))
    reference = select_points(levels[0], 8.0, 3000, 0.03)
    truth = np.linalg.inv(_matrix(frames[2].pose)) @ _matrix(frames[0].pose)
    pose = exp_se3(np.array([0.01, -0.01, 0.005, 0.01, 0.0, -0.005])) @ truth
    for _ in range(10):
        _, p, d_grey, residual, sigma = photometric_terms(pose, reference, levels[1], 0.05)
        jac = np.hstack([np.cross(p, d_grey), d_grey])
        weight = np.minimum(1.0, 2.0 * sigma / np.maximum(np.abs(residual), 1e-12))
        pose = exp_se3(np.linalg.solve(jac.T @ (jac * weight[:, None]), -jac.T @ (weight * residual))) @ pose
    error = np.linalg.inv(truth) @ pose
    angle = np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
    assert len(residual) > 1000 and np.linalg.norm(error[:3, 3]) < 0.001 and angle < 0.05, (error[:3, 3], angle)
