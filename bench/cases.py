"""Benchmark cases of the kernel layer: each a Warp call and a host baseline doing the same work.

Inputs are a rendered demo frame (floor, boxes, dropout) scaled to the resolution, so the kernels
see realistic valid/invalid patterns. Baselines are NumPy or OpenCV on the CPU.
"""

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import warp as wp

import exocross.kernels as K
from exocross.pipeline import DemoSceneConfig, FrameSourceDemo

RESOLUTIONS = [(424, 240), (640, 480), (1024, 768)]


@dataclass
class Case:
    """One benchmark: ``run`` launches on the device (no sync), ``baseline`` is the host equivalent."""

    name: str
    run: Callable[[], object]
    baseline: Callable[[], object] | None


def _frame(width: int, height: int):
    f = 385.0 * width / 640.0
    config = DemoSceneConfig(width=width, height=height, fx=f, fy=f, frame_count=1)
    return FrameSourceDemo(config, device="cpu").render(0)


def make_cases(width: int, height: int, device: str) -> list[Case]:
    """All cases at one resolution on one device, inputs and outputs preallocated."""
    frame = _frame(width, height)
    intr = frame.intrinsics
    k = wp.vec4(intr.fx, intr.fy, intr.ppx, intr.ppy)
    shape = frame.shape
    depth = wp.array(frame.depth, device=device)
    coeffs = wp.zeros(5, dtype=wp.float32, device=device)
    points = K.points_from_depth(depth, frame.depth_scale, k, coeffs)
    normals = K.normals_from_points(points, stride=2)
    sampled_normals = K.normals_from_points(points, stride=2, sample_stride=2)
    z = K.depth_from_points(points)
    gx, gy = K.depth_gradients(z)
    orientation, normal_angle = K.gradient_angles(gx, gy)
    up = frame.accel / np.linalg.norm(frame.accel)
    plane_n = wp.array(np.asarray([up], np.float32), dtype=wp.vec3, device=device)
    plane_d = wp.array(np.asarray([0.85], np.float32), device=device)
    labels_plane = K.label_planes(points, normals, plane_n, plane_d, max_distance=0.02, max_angle=0.3)
    inliers = wp.array((labels_plane.numpy() == 0).astype(np.uint8), device=device)
    color_u8 = wp.array(frame.color, device=device)
    color = K.normalize_color(color_u8)
    hole_scratch = (wp.empty(shape, dtype=wp.uint8, device=device),
                    *(wp.empty(shape[0] * shape[1], dtype=wp.int32, device=device) for _ in range(3)))
    hole_labels, hole_count, border = K.hole_regions(inliers, scratch=hole_scratch)
    bins = K.bin_indices(orientation, lo=-np.pi / 2, hi=np.pi / 2, bin_count=18)
    region_count = max(int(hole_count.numpy()[0]), 1)
    hist = wp.zeros((region_count, 18), dtype=wp.int32, device=device)
    stats = (wp.empty(region_count, dtype=wp.int32, device=device),
             *(wp.empty(region_count, dtype=wp.float32, device=device) for _ in range(4)))
    plane_buffers = K.PlaneBuffers(shape, device)
    candidate_buffers = K.CandidateBuffers(shape, device)

    def detect():
        return K.detect_planes(points, sampled_normals, plane_buffers, k=k, normal_angle=0.21, inlier_angle=0.79,
                               inlier_distance=0.02, inlier_distance_per_sq_range=0.01,
                               min_plane_pixels=shape[0] * shape[1] // 100, offset_bin_size=0.02,
                               merge_distance=0.04, fit_range=2.0, refit_iterations=2, sample_stride=2)

    detect()
    ground = K.select_ground(plane_buffers.normals, plane_buffers.offsets, plane_buffers.support,
                             plane_buffers.count, wp.array([up], dtype=wp.vec3, device=device), max_angle=0.52,
                             tie_angle=0.09)

    def candidates():
        b = plane_buffers
        return K.candidate_regions(b.labels, points, ground, b.normals, b.offsets, b.coverage, k, candidate_buffers,
                                   self_zone=0.2, max_range=3.0, cell_size=0.025, min_cell_pixels=3)

    buffers = {name: wp.empty_like(arr) for name, arr in
               [("points", points), ("normals", normals), ("smooth", normals), ("gx", gx), ("gy", gy),
                ("o", orientation), ("a", normal_angle), ("gait", points), ("d", z), ("h", z),
                ("labels", labels_plane), ("color", color), ("l0", color)]}

    depth_np = frame.depth
    z_np = z.numpy()
    points_np = points.numpy()
    mask_np = inliers.numpy()
    v, u = np.indices(shape)
    fx, fy, cx, cy = intr.fx, intr.fy, intr.ppx, intr.ppy

    def numpy_points():
        zz = depth_np * frame.depth_scale
        return np.stack([(u - cx) / fx * zz, (v - cy) / fy * zz, zz], -1)

    def numpy_normals():
        du = np.roll(points_np, -2, 1) - np.roll(points_np, 2, 1)
        dv = np.roll(points_np, -2, 0) - np.roll(points_np, 2, 0)
        n = np.cross(du, dv)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    return [
        Case("points_from_depth", lambda: K.points_from_depth(depth, frame.depth_scale, k, coeffs,
                                                              out=buffers["points"]), numpy_points),
        Case("normals_from_points", lambda: K.normals_from_points(points, stride=2, out=buffers["normals"]),
             numpy_normals),
        Case("smooth_normals", lambda: K.smooth_normals(points, normals, radius=2, out=buffers["smooth"]), None),
        Case("depth_gradients", lambda: K.depth_gradients(z, gx_out=buffers["gx"], gy_out=buffers["gy"]),
             lambda: (cv2.Sobel(z_np, cv2.CV_32F, 1, 0), cv2.Sobel(z_np, cv2.CV_32F, 0, 1))),
        Case("gradient_angles", lambda: K.gradient_angles(gx, gy, orientation_out=buffers["o"],
                                                          normal_angle_out=buffers["a"]), None),
        Case("gait_from_points", lambda: K.gait_from_points(points, wp.vec3(*up), 0.85, out=buffers["gait"]), None),
        Case("band_compensation", lambda: K.band_compensation(z, band_count=9, pitch=0.96, band_step=0.1,
                                                              camera_height=0.85, distance_out=buffers["d"],
                                                              height_out=buffers["h"]), None),
        Case("label_planes", lambda: K.label_planes(points, normals, plane_n, plane_d, max_distance=0.02,
                                                    max_angle=0.3, out=buffers["labels"]), None),
        Case("hole_regions", lambda: K.hole_regions(inliers, labels_out=hole_labels, count_out=hole_count,
                                                    border_out=border, scratch=hole_scratch),
             lambda: cv2.connectedComponents(1 - mask_np, connectivity=8)),
        Case("label_histograms", lambda: K.label_histograms(hole_labels, bins, label_count=region_count,
                                                            bin_count=18, out=hist), None),
        Case("label_stats", lambda: K.label_stats(hole_labels, z, label_count=region_count, out=stats), None),
        Case("normalize_color", lambda: K.normalize_color(color_u8, out=buffers["color"]), None),
        Case("l0_smooth", lambda: K.l0_smooth(color, out=buffers["l0"]), None),
        Case("detect_planes", detect, None),
        Case("candidate_regions", candidates, None),
    ]
