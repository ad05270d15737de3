"""Overlays of a frame's perception like the paper's Figs. 6 and 7, as PNGs or a video.

On the colour image (or the depth, shaded, without colour): the ground's outline in green with "Gr"
(or "No Gr") in the corner, every candidate's outline in orange, obstacles boxed and labelled with
their id, near / far distance [mm] and height [mm], artefacts outlined in grey with their similarity
values (colour, orientation, normal), the walking corridor on the floor, the decision, and an inset
top view of the tracked obstacles, those out of view dashed.
"""

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import ConfigError
from .poses import gait_axes
from .results import hidden_floor_box

GREEN = (0, 200, 0)
ORANGE = (0, 140, 255)
RED = (0, 0, 230)
GREY = (170, 170, 170)
WHITE = (255, 255, 255)
CORRIDOR = (255, 200, 0)
HIDDEN_FLOOR = (120, 60, 150)
"""BGR colours of the ground, candidates, obstacles, artefacts, text, the corridor and the floor an
obstacle hides from the camera."""
DECISION_COLORS = {"walk": GREEN, "cross": ORANGE, "turn": RED, "stop": RED}


@dataclass(frozen=True)
class OverlayConfig:
    """How overlays are drawn."""

    min_width_px: int = 640
    """Images narrower than this are enlarged by a whole factor first, so the labels stay legible [px]."""
    min_outline_px: int = 12
    """Outlines enclosing fewer pixels than this (of the frame's own size) are not drawn [px]."""
    inset_px: int = 160
    """Width of the top-view inset beside the image [px]."""
    inset_range_m: float = 2.5
    """Distance ahead the inset shows over the image's height [m]."""
    corridor_range_m: tuple[float, float] = (0.2, 2.5)
    """Distances along the walking direction between which the corridor is drawn [m]."""

    def __post_init__(self):
        if self.min_width_px < 1 or self.inset_px < 40 or self.inset_range_m <= 0.0:
            raise ConfigError(f"overlay: out of range, got {self!r}")


@dataclass
class OverlayLayers:
    """The label images an overlay outlines, copied from the device after a frame (only when drawing)."""

    plane_labels: np.ndarray
    """Plane index per pixel, shape (H, W), int32; -1 none."""
    ground_index: int | None
    """Label of the ground plane, None without ground."""
    candidate_labels: np.ndarray
    """Candidate region per pixel, shape (H, W), int32; -1 none."""
    candidate_regions: list[tuple[int, bool]]
    """This frame's candidates: (region label, is an obstacle)."""


def read_layers(perception, result: dict) -> OverlayLayers:
    """The label images of the frame ``perception`` processed last, ``result`` its untracked result JSON
    (whose candidate ids are the frame's own)."""
    if perception.last_faults:  # no stage ran on a faulted frame: nothing to outline
        nothing = np.full(perception.last_shape, -1, np.int32)
        return OverlayLayers(plane_labels=nothing, ground_index=None, candidate_labels=nothing, candidate_regions=[])
    ground = perception.last_ground
    is_obstacle = {o["id"]: o["is_obstacle"] for o in result["obstacles"]}
    regions = [(c["_region"], is_obstacle.get(c["id"], False)) for c in (ground.candidates if ground else [])]
    return OverlayLayers(plane_labels=perception.ground_stage.planes.labels.numpy(),
                         ground_index=None if ground is None or ground.ground is None else ground.ground.index,
                         candidate_labels=perception.ground_stage.candidates.labels.numpy(), candidate_regions=regions)


def gait_to_pixels(points_gait: np.ndarray, ground: dict, intrinsics) -> np.ndarray:
    """Gait-frame points (N, 3) [m] to pixels (N, 2) through the reported ground plane; NaN behind the
    camera. The gait frame: x forward along the optical axis projected on the floor, y left, z up, its
    origin the floor point below the camera (SPEC section 1)."""
    axes = gait_axes(ground["normal_camera"])   # rows: gait x, y, z in the optical frame
    cam = -ground["camera_height_m"] * axes[2] + np.asarray(points_gait, dtype=np.float64) @ axes
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([intrinsics.fx * cam[:, 0] / cam[:, 2] + intrinsics.ppx,
                       intrinsics.fy * cam[:, 1] / cam[:, 2] + intrinsics.ppy], axis=-1)
    uv[cam[:, 2] <= 0.05] = np.nan
    return uv


def draw_overlay(frame, result: dict, layers: OverlayLayers, corridor_width_m: float,
                 config: OverlayConfig = OverlayConfig()) -> np.ndarray:
    """The overlay of one frame.

    Args:
        frame: The ``Frame`` (its colour, or its depth where it has none, and intrinsics).
        result: The frame's result JSON (SPEC section 3), tracked or not.
        layers: ``read_layers`` of the same frame.
        corridor_width_m: Width of the walking corridor [m].
        config: Drawing settings.

    Returns:
        BGR image, shape (s H, s W + inset, 3) with s the enlargement, uint8.
    """
    if frame.color is not None:
        image = cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR)
    else:
        depth = frame.depth.astype(np.float32) * frame.depth_scale
        shade = np.clip(255.0 * (1.0 - depth / 3.0), 0, 255).astype(np.uint8)
        image = cv2.cvtColor(np.where(frame.depth > 0, shade, 0).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    height, width = image.shape[:2]
    scale = max(1, math.ceil(config.min_width_px / width))
    image = cv2.resize(image, (width * scale, height * scale), interpolation=cv2.INTER_NEAREST)
    ground = result["ground"]

    def outline(mask: np.ndarray, color, thickness: int = 2) -> None:
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        # speckle holes in the ground would pepper the image with rings
        contours = [c for c in contours if cv2.contourArea(c) >= config.min_outline_px]
        cv2.drawContours(image, [c * scale + scale // 2 for c in contours], -1, color, thickness)

    if layers.ground_index is not None:
        outline(layers.plane_labels == layers.ground_index, GREEN)
        _corridor(image, ground, frame.intrinsics, corridor_width_m, scale, config)
    for region, is_obstacle in layers.candidate_regions:
        outline(layers.candidate_labels == region, ORANGE if is_obstacle else GREY)
    seen = [o for o in result["obstacles"] if o.get("visible", True) and "bbox_px" in o and "merged_from" not in o]
    for o in seen:
        u0, v0, u1, v1 = (scale * c for c in o["bbox_px"])
        if o["is_obstacle"]:
            cv2.rectangle(image, (u0, v0), (u1 + scale, v1 + scale), RED, 1)
            _label(image, _obstacle_text(o), (u0, v0 - 4), RED)
        else:
            s = o.get("similarity", {})
            text = f"noise c{s.get('color', 0):.2f} o{s.get('orientation', 0):.2f} n{s.get('normal', 0):.2f}"
            _label(image, text, (u0, v1 + scale + 12), GREY)
    _label(image, "Gr" if ground["detected"] else "No Gr", (8, 22), GREEN if ground["detected"] else RED, 0.7)
    decision = result["path"]["decision"]
    text = f"{decision.upper()}  free {1000 * result['path']['free_length_m']:.0f} mm"
    (w, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.6, 2)
    _label(image, text, (image.shape[1] - w - 8, 22), DECISION_COLORS[decision], 0.6)
    return np.concatenate([image, _inset(result, image.shape[0], corridor_width_m, config)], axis=1)


def _obstacle_text(o: dict) -> str:
    if "distance_min_m" not in o:
        return f"#{o['id']} unmeasured"
    height = f"h {1000 * o['height_m']:.0f}" if "height_m" in o else "h ?"
    return f"#{o['id']} {1000 * o['distance_min_m']:.0f}-{1000 * o['distance_max_m']:.0f} mm {height}"


def _label(image: np.ndarray, text: str, origin: tuple[int, int], color, size: float = 0.45) -> None:
    """Text with a dark outline, legible on any background."""
    x, y = max(2, int(origin[0])), max(12, int(origin[1]))
    cv2.putText(image, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, size, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(image, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, size, color, 1, cv2.LINE_AA)


def _corridor(image: np.ndarray, ground: dict, intrinsics, width_m: float, scale: int, config: OverlayConfig) -> None:
    """The corridor's two edges on the floor."""
    xs = np.linspace(*config.corridor_range_m, 24)
    for side in (-0.5, 0.5):
        points = np.stack([xs, np.full_like(xs, side * width_m), np.zeros_like(xs)], axis=-1)
        uv = gait_to_pixels(points, ground, intrinsics)
        uv = uv[np.isfinite(uv).all(axis=1)] * scale
        if len(uv) > 1:
            cv2.polylines(image, [np.round(uv).astype(np.int32)], False, CORRIDOR, 2)


def _inset(result: dict, height: int, corridor_width_m: float, config: OverlayConfig) -> np.ndarray:
    """Top view of the tracked obstacles in the gait frame: forward up, left to the left; the camera at
    the bottom centre; obstacles out of view dashed; beyond an obstacle, the floor it hides from the
    camera (``track.hidden_beyond_m``: where the crossing heels land beyond), filled."""
    side = config.inset_px
    panel = np.full((height, side, 3), 30, np.uint8)
    camera_row = height - 40  # room below for what the feet passed
    metres = (camera_row - 20) / config.inset_range_m  # px per metre

    def px(x: float, y: float) -> tuple[int, int]:
        return int(round(side / 2 - y * metres)), int(round(camera_row - x * metres))

    for y in (-0.5 * corridor_width_m, 0.5 * corridor_width_m):
        cv2.line(panel, px(0.0, y), px(config.inset_range_m, y), CORRIDOR, 1)
    cv2.circle(panel, px(0.0, 0.0), 4, WHITE, -1)
    shown = [o for o in result["obstacles"]
             if "distance_min_m" in o and "merged_from" not in o and not o.get("crossed")]
    for o in shown:  # first, so that no band covers another obstacle's outline (a low box in a shadow)
        if (band := hidden_floor_box(o)) is not None:
            (far, right, _), (hidden, width, _) = band
            cv2.rectangle(panel, px(far + hidden, right + width), px(far, right), HIDDEN_FLOOR, -1)
    for o in shown:
        color = RED if o["is_obstacle"] else GREY
        corners = [px(o["distance_min_m"], o["lateral_max_m"]), px(o["distance_max_m"], o["lateral_min_m"])]
        if o.get("visible", True):
            cv2.rectangle(panel, corners[0], corners[1], color, 2 if o["is_obstacle"] else 1)
        else:
            _dashed_rectangle(panel, corners[0], corners[1], color)
        cv2.putText(panel, str(o["id"]), (corners[0][0], corners[0][1] - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    color, 1, cv2.LINE_AA)
    cv2.putText(panel, "top view", (6, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, WHITE, 1, cv2.LINE_AA)
    return panel


def _dashed_rectangle(image: np.ndarray, a: tuple[int, int], b: tuple[int, int], color, dash: int = 4) -> None:
    (u0, v0), (u1, v1) = a, b
    for p, q in (((u0, v0), (u1, v0)), ((u1, v0), (u1, v1)), ((u1, v1), (u0, v1)), ((u0, v1), (u0, v0))):
        length = max(abs(q[0] - p[0]), abs(q[1] - p[1]), 1)
        for s in range(0, length, 2 * dash):
            e = min(s + dash, length)
            cv2.line(image, (p[0] + (q[0] - p[0]) * s // length, p[1] + (q[1] - p[1]) * s // length),
                     (p[0] + (q[0] - p[0]) * e // length, p[1] + (q[1] - p[1]) * e // length), color, 1)


class OverlayWriter:
    """Writes overlays to a directory of PNGs (``overlay_000000.png``, by frame index) or, for a path
    ending in ``.mp4`` / ``.avi``, to a video through OpenCV's VideoWriter, at the rate of the first two
    frames' time stamps.

    Raises:
        ConfigError: The directory cannot be made or the video cannot be opened for writing.
    """

    VIDEO_CODECS = {".mp4": "mp4v", ".avi": "MJPG"}
    DEFAULT_FPS = 15.0

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.count = 0
        self._video: cv2.VideoWriter | None = None
        self._first: tuple[np.ndarray, float] | None = None
        self.is_video = self.path.suffix.lower() in self.VIDEO_CODECS
        if not self.is_video:
            try:
                self.path.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ConfigError(f"--overlay {self.path}: cannot make the directory ({exc})") from None

    def write(self, image: np.ndarray, index: int, t: float) -> None:
        """One frame's overlay; ``index`` names its PNG, ``t`` [s] times the video."""
        self.count += 1
        if not self.is_video:
            if not cv2.imwrite(str(self.path / f"overlay_{index:06d}.png"), image):
                raise ConfigError(f"--overlay {self.path}: cannot write overlay_{index:06d}.png")
        elif self._video is None and self._first is None:
            self._first = (image, t)  # the rate comes with the second frame
        else:
            if self._video is None:
                self._open(self._first[0].shape, t - self._first[1])
                self._video.write(self._first[0])
            self._video.write(image)

    def _open(self, shape: tuple[int, ...], dt: float) -> None:
        fps = 1.0 / dt if 1.0 / 120.0 <= dt <= 1.0 else self.DEFAULT_FPS
        fourcc = cv2.VideoWriter_fourcc(*self.VIDEO_CODECS[self.path.suffix.lower()])
        self._video = cv2.VideoWriter(str(self.path), fourcc, fps, (shape[1], shape[0]))
        if not self._video.isOpened():
            raise ConfigError(f"--overlay {self.path}: this OpenCV build cannot write that video here; "
                              "give a directory for PNGs instead")

    def close(self) -> None:
        if self._video is None and self._first is not None:  # a single frame
            self._open(self._first[0].shape, 1.0 / self.DEFAULT_FPS)
            self._video.write(self._first[0])
        if self._video is not None:
            self._video.release()
        self._video, self._first = None, None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
