"""Warp kernels and their launch wrappers: arrays in, arrays out, on ``cpu`` or ``cuda``.

Each public function here checks its arguments in Python, launches on the device of its first array
argument and accepts preallocated outputs, so a stage can allocate once and reuse buffers.
Invalid pixels travel as NaN (points, depth, angles) or -1 (labels, bins).
"""

from .candidates import CandidateBuffers, candidate_regions, raised_ground, select_ground, valid_depth_extents
from .color import ColorNormalization, L0Buffers, channel_means, l0_smooth, normalize_color
from .errors import DeviceError, KernelError, ShapeError
from .gather import GatherPlan, gather_plan, gather_words
from .gradients import GradientKernel, depth_from_points, depth_gradients, gradient_angles
from .gravity import band_compensation, elevated_labels, gait_from_plane, gait_from_points
from .normals import normals_from_points, sampled_shape, smooth_normals
from .planes import MAX_PLANES, PlaneCoverage, label_planes
from .pointcloud import Distortion, points_from_depth
from .reduce import (bin_indices, color_bin_indices, label_bin_extents, label_histograms, label_range_histograms,
                     label_stats, split_vec3)
from .regions import BORDER_BOTTOM, BORDER_LEFT, BORDER_RIGHT, BORDER_TOP, hole_regions, label_regions
from .render import render_floor_boxes
from .render_scene import SceneGeomType, render_scene
from .segmentation import PlaneBuffers, detect_planes
from .similarity import HistogramCues, SimilarityBuffers, ground_sample_boxes, similarity_histograms
from .support import supported_labels

__all__ = [
    "BORDER_BOTTOM",
    "BORDER_LEFT",
    "BORDER_RIGHT",
    "BORDER_TOP",
    "CandidateBuffers",
    "ColorNormalization",
    "MAX_PLANES",
    "DeviceError",
    "Distortion",
    "GatherPlan",
    "GradientKernel",
    "HistogramCues",
    "PlaneBuffers",
    "PlaneCoverage",
    "SceneGeomType",
    "KernelError",
    "L0Buffers",
    "ShapeError",
    "SimilarityBuffers",
    "band_compensation",
    "bin_indices",
    "candidate_regions",
    "channel_means",
    "color_bin_indices",
    "depth_from_points",
    "depth_gradients",
    "detect_planes",
    "elevated_labels",
    "gait_from_plane",
    "gait_from_points",
    "gather_plan",
    "gather_words",
    "gradient_angles",
    "ground_sample_boxes",
    "hole_regions",
    "l0_smooth",
    "label_bin_extents",
    "label_histograms",
    "label_planes",
    "label_range_histograms",
    "label_regions",
    "label_stats",
    "normalize_color",
    "normals_from_points",
    "points_from_depth",
    "raised_ground",
    "render_floor_boxes",
    "render_scene",
    "select_ground",
    "similarity_histograms",
    "sampled_shape",
    "smooth_normals",
    "split_vec3",
    "valid_depth_extents",
    "supported_labels",
]
