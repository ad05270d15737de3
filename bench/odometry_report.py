"""Evaluation table of the RGB-D odometry (``--tracking odometry``): accuracy on real data, speed.

    python bench/odometry_report.py [--realdata DIR] [--json FILE]

TUM fr1/rpy (100 real Kinect frames at 10 Hz, 320x240, mocap ground truth): ATE RMSE of the camera
positions after aligning the first frame (truth[0] @ estimate[0]^-1 @ estimate[k]), also over frames
0-39 and 40-99 and with the per-frame position errors' median / p90 / max, the ATE RMSE after the
best rigid (SE(3), Horn / Umeyama without scale) alignment of the whole trajectory, per-frame
relative translation and rotation errors, and the time per frame, for ``FrameOdometry``, for it
without the keyframe adjustment (``window_keyframes=0``), without the adjustment's photometric
terms (``window_photometric_weight=0``), as a diagnostic without the adjustment but with every
keyframe placed at its mocap pose (how far a frame measured against a map that agrees with the
reference exactly still lands from it), for it with the ROS default Kinect intrinsics that TUM's own
tools use instead of the recording's (a calibration sensitivity check, not a result) and, as the
baseline measured in the same run, cv2.Odometry depth-only ICP (``OdometryAlgoType_COMMON``) chained
frame to frame. A check that needs no ground truth comes with it: the median depth disagreement
|dz| when each frame's depth is warped into the frame 10 later with the poses under test (with the
mocap poses too, which shows how far the reference itself can be trusted). Speed: ms per frame on
the demo walk at 424x240 and 640x480 (synthetic; the demo floor has only a faint weave).
"""

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import time
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np

from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, FrameSourceRecording
from exocross.pipeline.geometry import matrix_from_quaternion_wxyz
from exocross.pipeline.odometry import FrameOdometry, OdometryConfig

ROOT = Path(__file__).resolve().parents[1]
REALDATA = Path(os.environ.get("EXOCROSS_REALDATA", ROOT.parent / "shared" / "realdata"))
DEPTH_CHECK_GAP = 10
"""Frames between the two depth images of the ground-truth-free check."""
SPLIT_FRAME = 40
"""The ATE is also given over frames before and from this one: the first fast sweep out and back
(0-39) and the rest, which is tracked against the keyframes of that sweep."""
ROS_DEFAULT_INTRINSICS_320 = {"fx": 262.5, "fy": 262.5, "ppx": 159.75, "ppy": 119.75}
"""ROS default Kinect v1 intrinsics (525, 525, 319.5, 239.5 at 640x480, as TUM's own tools use them
for the registered depth), halved for 320x240."""


def _matrix(pose) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = matrix_from_quaternion_wxyz(pose.orientation_wxyz)
    out[:3, 3] = pose.position
    return out


def track_odometry(frames, config: OdometryConfig | None = None,
                   reference_map: list[np.ndarray] | None = None) -> tuple[list[np.ndarray], np.ndarray, int]:
    """world_T_camera per frame (the last pose held through lost frames), ms per frame (wall clock,
    and CPU time of this process, which other jobs on the machine disturb less), lost count.

    ``reference_map``: a diagnostic, not a method: each frame's reference pose in the odometry's world
    (the first frame's camera), at which a keyframe made from that frame is placed at once, so every
    frame is measured against a map that agrees with the reference exactly (use it with
    ``window_keyframes=0``, or the adjustment moves the keyframes again)."""
    odometry = FrameOdometry(config)
    poses, times, lost, last = [], [], 0, np.eye(4)
    for k, frame in enumerate(frames):
        t0, cpu0 = time.perf_counter(), time.process_time()
        estimate = odometry.track(frame)
        times.append(((time.perf_counter() - t0) * 1000.0, (time.process_time() - cpu0) * 1000.0))
        if reference_map is not None and estimate.keyframe:
            keyframe = odometry._keyframes[-1]  # the map's last keyframe: this frame's
            keyframe.world_T_camera = reference_map[k]
            keyframe.update_points()  # its features' world points move with it
        lost += estimate.lost
        last = _matrix(estimate.pose) if estimate.pose is not None else last
        poses.append(last)
    return poses, np.array(times), lost


def track_cv_icp(frames) -> tuple[list[np.ndarray], np.ndarray, int]:
    """The baseline: cv2.Odometry depth ICP (COMMON) frame to frame, chained; a failed step keeps the
    pose. Times as ``track_odometry``."""
    intr = frames[0].intrinsics
    settings = cv2.OdometrySettings()
    settings.setCameraMatrix(np.array([[intr.fx, 0, intr.ppx], [0, intr.fy, intr.ppy], [0, 0, 1]], np.float32))
    odometry = cv2.Odometry(cv2.OdometryType_DEPTH, settings, cv2.OdometryAlgoType_COMMON)
    poses, times, failed, previous = [np.eye(4)], [], 0, None
    for frame in frames:
        t0, cpu0 = time.perf_counter(), time.process_time()
        current = cv2.OdometryFrame(frame.depth.astype(np.float32) * np.float32(frame.depth_scale))
        odometry.prepareFrame(current)
        if previous is not None:
            ok, current_T_previous = odometry.compute(previous, current)
            failed += not ok
            poses.append(poses[-1] @ (np.linalg.inv(current_T_previous) if ok else np.eye(4)))
        times.append(((time.perf_counter() - t0) * 1000.0, (time.process_time() - cpu0) * 1000.0))
        previous = current
    return poses, np.array(times[1:]), failed


def position_errors(truth, estimate) -> np.ndarray:
    """Per-frame position error [m] after aligning the first frame: truth[0] @ estimate[0]^-1 @ estimate[k]."""
    align = truth[0] @ np.linalg.inv(estimate[0])
    return np.array([np.linalg.norm((align @ e)[:3, 3] - t[:3, 3]) for t, e in zip(truth, estimate)])


def ate_rmse(truth, estimate) -> float:
    """ATE RMSE [m] after aligning the first frame."""
    return float(np.sqrt(np.mean(position_errors(truth, estimate) ** 2)))


def ate_rmse_se3(truth, estimate) -> float:
    """ATE RMSE [m] after the rigid motion that best maps the estimated positions onto the true ones
    (Horn / Umeyama, no scale), the usual TUM benchmark convention."""
    p = np.array([e[:3, 3] for e in estimate])
    q = np.array([t[:3, 3] for t in truth])
    u, _, vt = np.linalg.svd((q - q.mean(axis=0)).T @ (p - p.mean(axis=0)))
    rotation = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    residual = (p - p.mean(axis=0)) @ rotation.T + q.mean(axis=0) - q
    return float(np.sqrt(np.mean(np.sum(residual ** 2, axis=1))))


def relative_errors(truth, estimate) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame relative errors: translation [m], rotation [deg]."""
    translation, rotation = [], []
    for k in range(1, len(truth)):
        error = np.linalg.inv(np.linalg.inv(truth[k - 1]) @ truth[k]) @ (np.linalg.inv(estimate[k - 1]) @ estimate[k])
        translation.append(np.linalg.norm(error[:3, 3]))
        rotation.append(np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    return np.array(translation), np.array(rotation)


def depth_disagreement(frames, poses, gap: int = DEPTH_CHECK_GAP) -> float:
    """Median |dz| [m] of frame k's depth (0.3-3 m) warped into frame k + gap against that frame's
    depth, over all k; disagreements above 10 cm (occlusions) are left out."""
    intr = frames[0].intrinsics
    medians = []
    for a in range(len(frames) - gap):
        b = a + gap
        depth = frames[a].depth * frames[a].depth_scale
        v, u = np.nonzero((depth > 0.3) & (depth < 3.0))
        z = depth[v, u]
        points = np.stack([(u - intr.ppx) * z / intr.fx, (v - intr.ppy) * z / intr.fy, z], axis=1)
        b_T_a = np.linalg.inv(poses[b]) @ poses[a]
        q = points @ b_T_a[:3, :3].T + b_T_a[:3, 3]
        q = q[q[:, 2] > 0.1]
        ub = np.round(q[:, 0] / q[:, 2] * intr.fx + intr.ppx).astype(int)
        vb = np.round(q[:, 1] / q[:, 2] * intr.fy + intr.ppy).astype(int)
        inside = (ub >= 0) & (ub < intr.width) & (vb >= 0) & (vb < intr.height)
        seen = frames[b].depth[vb[inside], ub[inside]] * frames[b].depth_scale
        dz = np.abs(seen - q[inside, 2])[seen > 0]
        dz = dz[dz < 0.1]
        if len(dz) > 500:
            medians.append(np.median(dz))
    return float(np.median(medians))


def tum_rows(realdata: Path) -> list[dict]:
    frames = list(FrameSourceRecording(realdata / "recordings" / "tum_fr1_rpy_desk"))
    truth = [_matrix(f.pose) for f in frames]
    reference_map = [np.linalg.inv(truth[0]) @ t for t in truth]
    ros = dataclasses.replace(frames[0].intrinsics, **ROS_DEFAULT_INTRINSICS_320)
    methods = (("FrameOdometry", frames, track_odometry),
               ("FrameOdometry, no kf adjustment", frames,
                lambda f: track_odometry(f, OdometryConfig(window_keyframes=0))),
               ("FrameOdometry, no photometric terms", frames,
                lambda f: track_odometry(f, OdometryConfig(window_photometric_weight=0.0))),
               ("FrameOdometry, ROS intrinsics (*)", [dataclasses.replace(f, intrinsics=ros) for f in frames],
                track_odometry),
               ("same as 2nd, on the mocap's map (**)", frames,
                lambda f: track_odometry(f, OdometryConfig(window_keyframes=0), reference_map=reference_map)),
               ("cv2.Odometry depth COMMON f2f", frames, track_cv_icp))
    rows = []
    for method, inputs, track in methods:
        poses, times, failures = track(inputs)
        translation, rotation = relative_errors(truth, poses)
        errors = position_errors(truth, poses)
        rows.append({
            "method": method, "frames": len(frames), "failures": int(failures), "ate_rmse_m": ate_rmse(truth, poses),
            "ate_rmse_se3_m": ate_rmse_se3(truth, poses),
            "ate_split_m": [float(np.sqrt(np.mean(errors[:SPLIT_FRAME] ** 2))),
                            float(np.sqrt(np.mean(errors[SPLIT_FRAME:] ** 2)))],
            "position_error_m": [float(np.median(errors)), float(np.percentile(errors, 90)), float(errors.max())],
            "rel_t_mm": [float(np.median(translation) * 1e3), float(np.percentile(translation, 90) * 1e3),
                         float(translation.max() * 1e3)],
            "rel_r_deg": [float(np.median(rotation)), float(np.percentile(rotation, 90)), float(rotation.max())],
            "ms": [float(np.median(times[:, 0])), float(np.percentile(times[:, 0], 90))],
            "cpu_ms": float(np.median(times[:, 1])),
            "depth_dz_mm": depth_disagreement(frames, poses) * 1e3,
        })
    rows.append({"method": "mocap (reference)", "depth_dz_mm": depth_disagreement(frames, truth) * 1e3})
    return rows


def demo_speed() -> list[dict]:
    rows = []
    for width, height, focal in ((424, 240, 255.0), (640, 480, 385.0)):
        config = DemoSceneConfig(width=width, height=height, fx=focal, fy=focal, frame_count=20)
        frames = list(FrameSourceDemo(config, device="cpu"))
        poses, times, lost = track_odometry(frames)
        truth = [_matrix(f.pose) for f in frames]
        rows.append({"resolution": f"{width}x{height}", "frames": len(frames), "lost": int(lost),
                     "ms": [float(np.median(times[1:, 0])), float(np.percentile(times[1:, 0], 90))],
                     "cpu_ms": float(np.median(times[1:, 1])),
                     "ate_rmse_m": ate_rmse(truth, poses)})
    return rows


def _metadata() -> dict:
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True).stdout.strip()
    except OSError:
        commit = "unknown"
    return {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "commit": commit,
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
            "python": platform.python_version(), "opencv": cv2.__version__}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realdata", type=Path, default=REALDATA)
    parser.add_argument("--json", type=Path, help="also write the rows as JSON to this file")
    args = parser.parse_args()
    cv2.setNumThreads(os.cpu_count() or 1)
    report = {"meta": {**_metadata(), "load_average": os.getloadavg()}, "tum": [], "demo": demo_speed()}
    print(f"# odometry report  {report['meta']}")
    if (args.realdata / "recordings" / "tum_fr1_rpy_desk").is_dir():
        report["tum"] = tum_rows(args.realdata)
        print("\nTUM fr1/rpy, 100 frames 320x240 at 10 Hz (errors against the mocap; ATE cm: first-frame "
              "aligned, then over frames 0-39 / 40-99, then SE(3)-aligned)")
        print(f"{'method':36s} {'ATE':>5s} {'0-39/40-99':>11s} {'SE3':>5s} {'pos err cm med/p90/max':>22s} "
              f"{'rel t mm med/p90/max':>21s} {'rel r deg med/p90/max':>21s} {'ms med/p90':>11s} {'cpu ms':>6s} "
              f"{'fail':>4s} {'|dz| mm':>7s}")
        for row in report["tum"]:
            if "ate_rmse_m" in row:
                t, r, ms = row["rel_t_mm"], row["rel_r_deg"], row["ms"]
                e, split = row["position_error_m"], row["ate_split_m"]
                print(f"{row['method']:36s} {row['ate_rmse_m'] * 100:5.2f} {split[0] * 100:5.2f}/{split[1] * 100:5.2f} "
                      f"{row['ate_rmse_se3_m'] * 100:5.2f} {e[0] * 100:8.2f}/{e[1] * 100:5.2f}/{e[2] * 100:6.2f} "
                      f"{t[0]:6.1f}/{t[1]:6.1f}/{t[2]:6.1f} {r[0]:6.2f}/{r[1]:6.2f}/{r[2]:6.2f} "
                      f"{ms[0]:5.1f}/{ms[1]:5.1f} {row['cpu_ms']:6.1f} {row['failures']:4d} {row['depth_dz_mm']:7.1f}")
            else:
                print(f"{row['method']:36s} {'':>5s} {'':>11s} {'':>5s} {'':>22s} {'':>21s} {'':>21s} {'':>11s} "
                      f"{'':>6s} {'':>4s} {row['depth_dz_mm']:7.1f}")
        print("(*) not the recording's intrinsics: how much the calibration alone moves the result")
        print("(**) a diagnostic: every keyframe placed at its mocap pose, so each frame is measured against a "
              "map that agrees with the reference exactly")
    else:
        print(f"\n(no TUM recording under {args.realdata}; real-data rows skipped)")
    print("\nDemo walk (synthetic), FrameOdometry")
    print(f"{'resolution':>10s} {'ms med/p90':>12s} {'cpu ms':>6s} {'lost':>5s} {'ATE cm':>7s}")
    for row in report["demo"]:
        ms = row["ms"]
        print(f"{row['resolution']:>10s} {ms[0]:5.1f}/{ms[1]:5.1f} {row['cpu_ms']:6.1f} {row['lost']:5d} "
              f"{row['ate_rmse_m'] * 100:7.2f}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
