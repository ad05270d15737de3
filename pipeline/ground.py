"""Stage 1 of the paper: planes, the ground plane, and obstacle candidates around it.

Runs on the device with the frame's point cloud and normals; ``read`` is the one copy back.
"""

import math
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from exocross.kernels import (BORDER_BOTTOM, BORDER_LEFT, BORDER_RIGHT, BORDER_TOP, CandidateBuffers, PlaneBuffers,
                              candidate_regions, detect_planes, raised_ground, select_ground)

from .errors import check_ranges
from .geometry import world_from_camera
from .replay import LaunchGraph


@dataclass(frozen=True, kw_only=True)
class GroundConfig:
    """Plane segmentation, ground selection and candidate extraction. Defaults suit D4xx/L515 depth at
    424x240 to 1024x768 (pixel counts are fractions of the image, distances metric)."""

    cluster_angle_deg: float = 12.0
    """Normals within this of a dominant normal form its cluster; also the angle below which two
    candidate planes are the same [deg]."""
    inlier_angle_deg: float = 45.0
    """Normal-angle bound of a plane's inliers [deg]; wide, since per-pixel normals of raw D4xx
    depth scatter by tens of degrees and the distance bound does the real work."""
    inlier_distance_m: float = 0.015
    """Point-to-plane bound of a plane's inliers at zero range [m]. With 2 cm a box 2-3 cm high stayed
    inside the floor's band from the feet on (the band is 2.7 cm at the 0.85 m a hip camera sees its
    feet from); at 1.5 cm the simulated 2-4 cm boxes were crossed in 11 of 16 trials (3 of 16 before),
    and bench/similarity_cases.py's 150 cases, speckle and dropouts included, were all still right."""
    inlier_distance_per_m2: float = 0.01
    """Growth of that bound with squared depth [1/m]: D4xx depth noise is about 0.004 z^2, so this
    keeps 2.5 sigma of it."""
    min_plane_fraction: float = 0.01
    """A plane needs at least this fraction of the image's pixels."""
    offset_bin_m: float = 0.02
    """Resolution of the plane-offset histogram [m]; parallel planes closer than ~2 bins merge."""
    merge_distance_m: float = 0.04
    """Planes within ``cluster_angle_deg`` whose offsets differ by less than this are one [m]."""
    fit_range_m: float = 2.0
    """Planes are found and fitted on points nearer than this [m] (D4xx depth error is ~1.6 cm at
    2 m and biased beyond); farther points are still labelled with the fitted planes."""
    refit_iterations: int = 2
    """Weighted least-squares refits of every plane on its inliers."""
    sample_stride: int = 2
    """Normals, plane finding and fitting take every n-th pixel along each axis: a quarter of the
    work at 2, with thousands of samples per plane left. Labelling and candidates read every
    pixel, each with the normal of its sample (a normal spans 2 ``normal_stride_px`` + 1 pixels, so
    the sample grid keeps what it resolves)."""
    max_planes: int = 8
    """Planes kept per frame, by support (at most 8: the per-pixel plane test is unrolled to 8)."""
    max_ground_angle_deg: float = 30.0
    """The ground's normal must be within this of the up vector (the paper's 30 deg) [deg]."""
    ground_tie_angle_deg: float = 5.0
    """Level planes within this of the most level one compete: the lowest of them is the floor, so
    a box top or a tread in view, however large, does not replace it [deg]."""
    mount_height_m: float | None = None
    """Camera height above the floor the user stands on [m]; None: unknown. With it the floor is
    the lowest level plane within ``ground_height_tolerance_m`` of it, so a plane below the floor
    (the landing of stairs down) does not replace the floor; without it, the lowest level plane."""
    ground_height_tolerance_m: float = 0.10
    """Level planes within this of ``mount_height_m`` agree with the mount; a ground this much
    higher or lower than the previous frame's is reported ``ambiguous`` [m]."""
    ground_memory_s: float = 1.0
    """The previous frame's ground counts for that comparison up to this long after it [s]."""
    gravity_time_constant_s: float = 0.0
    """Low-pass time constant of the accelerometer before it gives the up vector [s]; 0: each frame's
    reading alone. A heel strike or a jerky walk adds several m/s^2 to one reading, enough to tilt the
    up vector past ``max_ground_angle_deg``; 0.3 s removes such spikes while following the trunk's
    sway. The filter restarts after a gap longer than ``ground_memory_s``."""
    mount_pitch_deg: float | None = None
    """Camera pitch below the horizon for frames without an accelerometer [deg]; None: such frames
    report no ground."""
    mount_roll_deg: float = 0.0
    """Camera roll used with ``mount_pitch_deg`` [deg]."""
    self_zone_m: float = 0.20
    """Pixels whose ground point is nearer than this to the point below the camera are the user's
    own feet, never candidates, so an obstacle the foot touches stays separate from the foot [m]."""
    raised_radius_px: int = 2
    """Half side of the window whose mean height above the ground plane takes raised ground pixels
    off the ground [px]; 0: off. A box 2-3 cm high is inside the inlier band pixel by pixel (2.7 cm
    1 m ahead), but the mean of a 5 x 5 window shrinks the floor's depth noise fivefold."""
    raised_height_m: float = 0.008
    """A window whose ground pixels stand higher than this on average is raised, at zero depth [m]."""
    raised_height_per_m2: float = 0.002
    """Growth of that bound with the pixel's squared depth [1/m]: 1.2 cm at 1.4 m, where a 2 cm box
    1.1 m ahead of a hip camera is seen, and where the window's mean floor noise is about 1 mm;
    the plane's fit errors, which the mean does not shrink, grow with the distance."""
    min_neighbours: int = 4
    """A candidate pixel needs this many of its 8 neighbours to be candidates too: depth noise
    leaves isolated non-ground pixels, and one noisy normal of the sample grid (``sample_stride``
    2) fails the inlier test for a 2x2 block, whose pixels have 3 neighbours each."""
    cell_size_m: float = 0.025
    """Top-view grid cell in which candidate pixels are grouped into objects [m]."""
    min_cell_pixels: int = 3
    """A grid cell needs this many candidate pixels to count, so stray edge points do not bridge
    two objects. The same count at every resolution: at 212x120 a box top 1.2-1.5 m ahead holds one to
    three pixels a 2.5 cm cell and comes out in pieces there (whole once nearer), but fewer pixels a
    cell there traded that for other failures (1000 simulated trials, seed 2026: with 1, four turned or
    stopped before crossable boxes and one touched a box; with 2, two of the first 450 stopped)."""
    grid_length_m: float = 3.0
    """Forward extent of the top-view grid [m]."""
    grid_width_m: float = 4.0
    """Lateral extent of the top-view grid, centred on the walking direction [m]."""
    min_candidate_area_m2: float = 0.0015
    """Candidates covering less ground than this are dropped (about 4 x 4 cm) [m^2]."""
    max_candidate_distance_m: float = 2.5
    """Candidates whose nearest point is farther ahead than this are dropped [m]."""
    max_regions: int = 1024
    """Capacity of the candidate-region list per frame (speckle beyond it is ignored)."""

    def __post_init__(self):
        checks = [
            ("cluster_angle_deg", 0.0 < self.cluster_angle_deg < 45.0),
            ("inlier_angle_deg", 0.0 < self.inlier_angle_deg <= 90.0),
            ("inlier_distance_m", self.inlier_distance_m > 0.0),
            ("inlier_distance_per_m2", self.inlier_distance_per_m2 >= 0.0),
            ("min_plane_fraction", 0.0 < self.min_plane_fraction < 1.0),
            ("offset_bin_m", self.offset_bin_m > 0.0),
            ("merge_distance_m", self.merge_distance_m >= 0.0),
            ("fit_range_m", self.fit_range_m > 0.0),
            ("refit_iterations", self.refit_iterations >= 0),
            ("sample_stride", 1 <= self.sample_stride <= 8),
            ("max_planes", 1 <= self.max_planes <= 8),
            ("max_ground_angle_deg", 0.0 < self.max_ground_angle_deg < 90.0),
            ("ground_tie_angle_deg", self.ground_tie_angle_deg >= 0.0),
            ("mount_pitch_deg", self.mount_pitch_deg is None or -90.0 <= self.mount_pitch_deg <= 90.0),
            ("mount_height_m", self.mount_height_m is None or 0.0 < self.mount_height_m <= 5.0),
            ("ground_height_tolerance_m", self.ground_height_tolerance_m > 0.0),
            ("ground_memory_s", self.ground_memory_s >= 0.0),
            ("gravity_time_constant_s", self.gravity_time_constant_s >= 0.0),
            ("self_zone_m", self.self_zone_m >= 0.0),
            ("raised_radius_px", 0 <= self.raised_radius_px <= 8),
            ("raised_height_m", self.raised_height_m > 0.0),
            ("raised_height_per_m2", self.raised_height_per_m2 >= 0.0),
            ("min_neighbours", 0 <= self.min_neighbours <= 8),
            ("cell_size_m", 0.0 < self.cell_size_m <= 0.5),
            ("min_cell_pixels", self.min_cell_pixels >= 1),
            ("grid_length_m", 0.0 < self.grid_length_m <= 20.0),
            ("grid_width_m", 0.0 < self.grid_width_m <= 20.0),
            ("min_candidate_area_m2", self.min_candidate_area_m2 >= 0.0),
            ("max_candidate_distance_m", self.max_candidate_distance_m > 0.0),
            ("max_regions", self.max_regions >= 1),
        ]
        check_ranges("ground", self, checks)


@dataclass
class Plane:
    """A plane found in a frame: n . p + d = 0 in the optical frame, n towards the camera."""

    normal: np.ndarray
    """Unit normal, shape (3,)."""
    offset: float
    """d: distance from the camera to the plane [m]."""
    pixel_count: int
    """Inlier pixels [px]."""
    area: float
    """Inlier area on the plane [m^2]."""
    index: int
    """Label of its inliers in the plane label image."""

    def polygons(self, labels: np.ndarray) -> list[tuple[np.ndarray, list[np.ndarray]]]:
        """Outline and interior holes of each connected inlier region, as (outer, [holes]) pixel
        contours (N, 2) in (u, v), from the plane label image ``labels`` (H, W)."""
        import cv2

        mask = (labels == self.index).astype(np.uint8)
        contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        if hierarchy is None:
            return []
        out = []
        for c, h in zip(contours, hierarchy[0]):
            if h[3] < 0:  # an outer boundary; its children are its holes
                holes, child = [], h[2]
                while child >= 0:
                    holes.append(contours[child][:, 0, :])
                    child = hierarchy[0][child][0]
                out.append((c[:, 0, :], holes))
        return out


@dataclass
class GroundResult:
    """Host-side result of the stage for one frame."""

    planes: list[Plane]
    ground: Plane | None
    up: np.ndarray | None
    reason: str = ""
    candidates: list[dict] = field(default_factory=list)
    ambiguous: bool = False
    """Another level plane could have been the floor (see ``select_ground``), or the ground moved by
    more than ``ground_height_tolerance_m`` from the previous frame's."""

    def ground_json(self) -> dict:
        """SPEC ``ground`` object (``reason``, ``plane_count`` and ``ambiguous`` are extensions)."""
        if self.ground is None:
            return {"detected": False, "reason": self.reason, "plane_count": len(self.planes)}
        angle = math.degrees(math.acos(min(1.0, float(self.ground.normal @ self.up))))
        return {"detected": True, "normal_camera": [round(float(x), 6) for x in self.ground.normal],
                "angle_to_gravity_deg": round(angle, 3), "camera_height_m": round(self.ground.offset, 4),
                "area_m2": round(self.ground.area, 4), "plane_count": len(self.planes), "ambiguous": self.ambiguous}


class GroundStage:
    """Planes, ground and candidates on the device; one read back per frame.

    Args:
        config: Stage settings.
        device: Warp device.
        graph: Replay the stage's launches as a captured graph after the first frame of a size.
    """

    def __init__(self, config: GroundConfig, *, device: wp.DeviceLike = None, graph: bool = True):
        self.config = config
        self.device = wp.get_device(device)
        self._shape: tuple[int, int] | None = None
        self._t: float | None = None
        self._graph = LaunchGraph(self.device, enabled=graph)
        # the frame's up vector reaches the kernels through a device array, so the graph stays valid
        self._up = wp.zeros(1, dtype=wp.vec3, device=self.device)
        self._up_host = wp.zeros(1, dtype=wp.vec3, device="cpu", pinned=self.device.is_cuda)
        # the camera height the mount gives (0: unknown)
        self._mount_height = wp.array([config.mount_height_m or 0.0], dtype=wp.float32, device=self.device)
        self._last_ground: tuple[float, float] | None = None  # (t [s], camera height [m])
        self._gravity: tuple[float, np.ndarray] | None = None  # (t [s], low-passed accelerometer [m/s^2])

    def _allocate(self, shape: tuple[int, int]) -> None:
        c = self.config
        self.planes = PlaneBuffers(shape, self.device, max_planes=c.max_planes)
        grid = (math.ceil(c.grid_length_m / c.cell_size_m), 2 * math.ceil(c.grid_width_m / c.cell_size_m / 2))
        self.candidates = CandidateBuffers(shape, self.device, max_regions=c.max_regions, grid_shape=grid)
        self._height_sums = wp.zeros(shape, dtype=wp.vec2, device=self.device)
        self._shape = shape

    def up_vector(self, accel: np.ndarray | None, t: float | None = None) -> np.ndarray | None:
        """Unit up vector in the optical frame from the accelerometer (low-passed over the frames
        when ``gravity_time_constant_s`` > 0; ``t`` is the frame's time [s]), else from the mount."""
        if accel is not None:
            accel = np.asarray(accel, dtype=float)
            previous = self._gravity
            tau = self.config.gravity_time_constant_s
            recent = t is not None and previous is not None and 0.0 < t - previous[0] <= self.config.ground_memory_s
            if tau > 0.0 and recent:
                accel = previous[1] + (1.0 - math.exp(-(t - previous[0]) / tau)) * (accel - previous[1])
            self._gravity = None if t is None else (t, accel)
            return accel / np.linalg.norm(accel)
        if self.config.mount_pitch_deg is not None:
            rot = world_from_camera(math.radians(self.config.mount_pitch_deg), math.radians(self.config.mount_roll_deg))
            return rot.T @ np.array([0.0, 0.0, 1.0])
        return None

    def previous_height(self, t: float | None) -> float | None:
        """The camera height above the previous frame's ground [m] when that frame was taken less than
        ``ground_memory_s`` before ``t`` (a frame at the same time or earlier is no continuation)."""
        if t is not None and self._last_ground is not None:
            last_t, height = self._last_ground
            if 0.0 < t - last_t <= self.config.ground_memory_s:
                return height
        return None

    def launch(self, points: wp.array, normals: wp.array, k: wp.vec4, up: np.ndarray | None, max_range: float,
               t: float | None = None) -> None:
        """Queue the stage's kernels for one frame taken at ``t`` [s] (no host synchronisation)."""
        if points.shape != self._shape:
            self._allocate(points.shape)
        self._up_host.numpy()[0] = (0.0, 0.0, 0.0) if up is None else up
        wp.copy(self._up, self._up_host)
        self._t = t
        self._graph.run(self._key(points, normals, k, max_range), lambda: self._launch(points, normals, k, max_range))

    @staticmethod
    def _key(points: wp.array, normals: wp.array, k: wp.vec4, max_range: float) -> tuple:
        """What the graph's capture depends on."""
        return points.ptr, normals.ptr, points.shape, tuple(k), max_range

    def captures_next(self, points: wp.array, normals: wp.array, k: wp.vec4, max_range: float) -> bool:
        """Whether ``launch`` with these arguments records the stage's graph: a CPU capture must run on its
        own, with no other thread launching on the device meanwhile."""
        return self._graph.captures(self._key(points, normals, k, max_range))

    def _launch(self, points: wp.array, normals: wp.array, k: wp.vec4, max_range: float) -> None:
        c = self.config
        detect_planes(points, normals, self.planes, k=k, normal_angle=math.radians(c.cluster_angle_deg),
                      inlier_angle=math.radians(c.inlier_angle_deg), inlier_distance=c.inlier_distance_m,
                      inlier_distance_per_sq_range=c.inlier_distance_per_m2,
                      min_plane_pixels=max(1, int(c.min_plane_fraction * points.shape[0] * points.shape[1])),
                      offset_bin_size=c.offset_bin_m, merge_distance=c.merge_distance_m,
                      fit_range=c.fit_range_m, refit_iterations=c.refit_iterations, sample_stride=c.sample_stride)
        b = self.planes
        ground = self.candidates.ground
        select_ground(b.normals, b.offsets, b.coverage.counts, b.count, self._up, self._mount_height,
                      max_angle=math.radians(c.max_ground_angle_deg), tie_angle=math.radians(c.ground_tie_angle_deg),
                      height_tolerance=c.ground_height_tolerance_m, out=ground,
                      ambiguous_out=self.candidates.ground_ambiguous)
        if c.raised_radius_px > 0:
            raised_ground(b.labels, points, ground, b.normals, b.offsets, radius=c.raised_radius_px,
                          min_height=c.raised_height_m, height_per_sq_range=c.raised_height_per_m2,
                          sums=self._height_sums, out=b.labels)
        candidate_regions(b.labels, points, ground, b.normals, b.offsets, b.coverage, k, self.candidates,
                          self_zone=c.self_zone_m, max_range=max_range, cell_size=c.cell_size_m,
                          min_cell_pixels=c.min_cell_pixels, min_neighbours=c.min_neighbours)

    @property
    def readback(self) -> list[wp.array]:
        """The stage's small outputs that ``read`` takes, in its order, to copy back with the frame's others."""
        b, cb = self.planes, self.candidates
        return [b.count, b.normals, b.offsets, b.coverage.counts, b.coverage.areas, cb.ground, cb.ground_ambiguous,
                cb.count, cb.pixel_count, cb.bbox, cb.centroid_sum, cb.area, cb.min_forward, cb.lateral_range,
                cb.bearing_range, cb.border]

    @staticmethod
    def boxes(host: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The candidates' count, pixel_count and bbox among the host copies of ``readback``: what
        ``SimilarityStage.launch`` plans its colour windows from."""
        count, pixel_count, bbox = host[_BOXES]
        return count, pixel_count, bbox

    def read(self, up: np.ndarray | None, host: list[np.ndarray]) -> GroundResult:
        """Build the host result from the host copies of ``readback``."""
        c = self.config
        cb = self.candidates
        (count, normals, offsets, support, areas, ground, ambiguous, region_count, pixel_count, bbox, centroid, area,
         min_forward, lateral, bearing, border) = host
        count = int(count[0])
        planes = [Plane(normal=normals[i].astype(np.float64), offset=float(offsets[i]), pixel_count=int(support[i]),
                        area=float(areas[i]), index=i) for i in range(count)]
        if up is None:
            return GroundResult(planes=planes, ground=None, up=None,
                                reason="no accelerometer and no mount orientation configured")
        g = int(ground[0])
        if g < 0:
            reason = (f"no plane within {c.max_ground_angle_deg:g} deg of the up vector" if planes
                      else "no plane found")
            return GroundResult(planes=planes, ground=None, up=up, reason=reason)
        # a floor that jumps from the previous frame's (not the walk's bob) may be a box top or a landing
        previous = self.previous_height(self._t)
        jumped = previous is not None and abs(planes[g].offset - previous) > c.ground_height_tolerance_m
        if self._t is not None:
            self._last_ground = (self._t, planes[g].offset)
        region_count = int(region_count[0])
        n = min(region_count, cb.max_regions)
        candidates = []
        for r in range(n):
            if area[r] < c.min_candidate_area_m2 or not min_forward[r] <= c.max_candidate_distance_m:
                continue
            candidates.append({
                "id": len(candidates),
                "mask_centroid_px": [round(float(x), 2) for x in centroid[r] / pixel_count[r]],
                "bbox_px": [int(x) for x in bbox[r]],
                "pixel_count": int(pixel_count[r]),
                "ground_area_m2": round(float(area[r]), 5),
                "nearest_m": round(float(min_forward[r]), 4),
                "border": _border_names(int(border[r])),
                "visible": True,
                "_region": r,
                "_lateral": (float(lateral[r, 0]), float(lateral[r, 1])),
                "_bearing": (float(bearing[r, 0]), float(bearing[r, 1])),
            })
        return GroundResult(planes=planes, ground=planes[g], up=up, candidates=candidates,
                            ambiguous=bool(ambiguous[0]) or jumped)


_BOXES = slice(7, 10)
"""Where ``GroundStage.readback`` lists the candidates' count, pixel_count and bbox."""


def _border_names(bits: int) -> list[str]:
    names = ((BORDER_TOP, "far"), (BORDER_BOTTOM, "near"), (BORDER_LEFT, "left"), (BORDER_RIGHT, "right"))
    return [name for bit, name in names if bits & int(bit)]
