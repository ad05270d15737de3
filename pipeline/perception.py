"""The per-frame orchestrator: uploads a frame once, runs the stages on the device, copies back once."""

import math
import time
from concurrent.futures import Future, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import warp as wp

from exocross.kernels import Distortion, normals_from_points, points_from_depth, sampled_shape

from .errors import ConfigError, PipelineError
from .faults import SensorFaultConfig, sensor_faults
from .frame import Frame, Intrinsics
from .ground import GroundConfig, GroundResult, GroundStage
from .measure import MeasureConfig, MeasureStage
from .path import PathConfig, plan
from .replay import LaunchGraph
from .results import PerceptionResult
from .similarity import SimilarityConfig, SimilarityStage
from .odometry import OdometryConfig
from .tracking import TrackingConfig
from .transfer import HostMirror

_DISTORTION = {"none": Distortion.NONE, "brown_conrady": Distortion.BROWN_CONRADY,
               "modified_brown_conrady": Distortion.BROWN_CONRADY,
               "inverse_brown_conrady": Distortion.INVERSE_BROWN_CONRADY}

_STAGES = ("upload", "geometry", "ground", "similarity", "measure", "readback")
"""The stages' ``timing_ms`` keys, in their order there."""

_GROUND_READBACK = "ground readback"
"""On CUDA, the span of the ground stage's own transfer, which ``readback`` includes."""

_MEASURE_READBACK = "measure readback"
"""On CUDA, the span of the measure stage's own transfer, which ``readback`` includes."""


@dataclass(frozen=True, kw_only=True)
class PerceptionConfig:
    """Settings of the perception stages, one nested config per stage."""

    max_range_m: float = 3.0
    """Depth beyond this is invalid [m]: D4xx error grows with range squared (about 4 cm at 3 m), and
    stepping needs the first 1.5 m."""
    normal_stride_px: int | None = None
    """Neighbour distance of the normal estimate [px]; None scales it with the focal length,
    max(2, round(fx / 85)) (3 at 424x240, 5 at 640x480, 7 at 1024x768 for a D435), so D4xx depth
    noise (about 4 mm at 1 m) tilts normals equally at every resolution."""
    parallel_stages: bool = True
    """On the CPU, run the measure stage on a second thread while the similarity stage runs, and after it
    the similarity stage's shape histograms (``SimilarityStage.launch_shape``) while the first thread
    smooths the colour: they only read the ground stage's buffers, and Warp's CPU kernels and scipy's FFT
    release Python's GIL, so on a 2-core CPU their time is mostly hidden. The stages' ``timing_ms`` then
    overlap (``measure`` is the measure stage's wall time, ``similarity`` the first thread's; ``total``
    the frame's). From the second frame of a size on, so the kernels are loaded one thread at a time,
    and not on the frame that captures the measure stage's graph (a CPU capture records every thread's
    launches); CUDA queues both on one stream either way. Before them, while the first thread launches
    the geometry and ground stages, the second copies the frame's colour, takes its grey-world means and
    normalises the whole reduced image (``SimilarityStage.stage_color``), which the colour windows are
    then copied from: that needs no stage's output (not on a frame where either graph captures)."""
    graphs: bool = True
    """Replay the geometry and ground stages' launches as captured graphs (CUDA graphs, or Warp's
    recorded operation stream on the CPU) from the second frame of a size on, the measure stage's too
    (``MeasureStage``), and on CUDA the colour windows' L0 smoothing (one graph for every size,
    ``L0Buffers``): each of their ~110 launches costs tens of microseconds of Python otherwise. False
    launches every kernel each frame."""
    ground: GroundConfig = field(default_factory=GroundConfig)
    """Planes, ground selection and obstacle candidates."""
    similarity: SimilarityConfig = field(default_factory=SimilarityConfig)
    """Noise-vs-obstacle metric of the candidates."""
    measure: MeasureConfig = field(default_factory=MeasureConfig)
    """Obstacle distances, extents and heights."""
    path: PathConfig = field(default_factory=PathConfig)
    """The exoskeleton's limits for merging, crossability and the path decision."""
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    """Obstacle tracking over frames (``exocross run --tracking``)."""
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    """RGB-D odometry, the pose source of ``--tracking odometry``."""
    faults: SensorFaultConfig = field(default_factory=SensorFaultConfig)
    """When a frame's sensor data is a fault that puts the frame in the safe state."""

    def __post_init__(self):
        if not 0.1 < self.max_range_m <= 20.0:
            raise ConfigError(f"max_range_m: expected 0.1 < value <= 20 m, got {self.max_range_m}")
        if self.normal_stride_px is not None and not 1 <= self.normal_stride_px <= 16:
            raise ConfigError(f"normal_stride_px: expected 1..16, got {self.normal_stride_px}")

    @classmethod
    def from_dict(cls, data: dict) -> "PerceptionConfig":
        """Build from a dict such as ``{"max_range_m": 3.0, "ground": {"self_zone_m": 0.25}}``; unknown
        keys and values of the wrong type raise ``ConfigError``."""
        from .settings import build_config

        return build_config(cls, data)

    @classmethod
    def from_file(cls, path: str | Path) -> "PerceptionConfig":
        """Read a settings file, TOML or JSON (``pipeline/settings.py``); its ``[exo]`` table is checked
        too but not part of the result."""
        from .settings import read_settings

        return read_settings(path).perception


@contextmanager
def _joined(work: Future | None):
    """Run the block, then wait for ``work`` (the second thread's, or None) however the block ends. Its
    exception is raised when the block raised none; the block's own exception is never replaced by it."""
    try:
        yield
    except BaseException:
        if work is not None:
            wait([work])
        raise
    if work is not None:
        work.result()


class Perception:
    """Runs the perception stages on frames of any size, on ``cpu`` or a CUDA device.

    Buffers are allocated for a frame size on its first frame and reused for the frames after it.

    Args:
        config: Stage settings; defaults to ``PerceptionConfig()``.
        device: Warp device, e.g. ``"cpu"`` or ``"cuda:0"``.
    """

    def __init__(self, config: PerceptionConfig | None = None, device: wp.DeviceLike = "cpu"):
        self.config = config or PerceptionConfig()
        self.device = wp.get_device(device)
        self.ground_stage = GroundStage(self.config.ground, device=self.device, graph=self.config.graphs)
        self._geometry_graph = LaunchGraph(self.device, enabled=self.config.graphs)
        self.similarity_stage = SimilarityStage(self.config.similarity, device=self.device, graph=self.config.graphs)
        self.measure_stage = MeasureStage(self.config.measure, device=self.device,
                                          slots=self.config.similarity.max_candidates, graph=self.config.graphs)
        self._intrinsics: Intrinsics | None = None
        self._mirror = HostMirror(graph=self.config.graphs)
        self._stage_marks: list[wp.Event] = []
        self._beside_thread: ThreadPoolExecutor | None = None
        self._warm_shape: tuple[int, int] | None = None   # a frame of this size ran every stage once
        self.last_ground: GroundResult | None = None
        self._color_seen = False
        self.last_faults: list[str] = []
        """Sensor faults of the last frame: when any, no stage ran on it and no buffer holds it."""
        self.last_shape: tuple[int, int] | None = None
        """(H, W) of the last frame [px]."""

    def _stage_mark(self, k: int) -> wp.Event:
        """The k-th timing event of a frame on CUDA (0: its start), made once."""
        while len(self._stage_marks) <= k:
            self._stage_marks.append(wp.Event(self.device, enable_timing=True))
        return self._stage_marks[k]

    @property
    def points(self) -> wp.array:
        """The last frame's point cloud in the camera frame, shape (H, W), vec3 [m] (NaN where no
        depth), on the device: for views that copy it only when they draw."""
        if self._intrinsics is None:
            raise PipelineError("perception: no frame processed yet")
        return self._points

    def _allocate(self, intrinsics: Intrinsics) -> None:
        shape = (intrinsics.height, intrinsics.width)
        self._depth = wp.empty(shape, dtype=wp.uint16, device=self.device)
        # the frame's depth is written straight into the CPU buffer, or into a pinned staging copy
        self._depth_host = (self._depth if self.device.is_cpu else
                            wp.empty(shape, dtype=wp.uint16, device="cpu", pinned=True))
        self._points = wp.empty(shape, dtype=wp.vec3, device=self.device)
        self._normals = wp.empty(sampled_shape(shape, self.config.ground.sample_stride), dtype=wp.vec3,
                                 device=self.device)
        self._coeffs = wp.array(np.asarray(intrinsics.coeffs, np.float32), device=self.device)
        self._k = wp.vec4(intrinsics.fx, intrinsics.fy, intrinsics.ppx, intrinsics.ppy)
        self._distortion = _DISTORTION[intrinsics.model] if intrinsics.has_distortion else Distortion.NONE
        self._normal_stride = self.config.normal_stride_px or max(2, round(intrinsics.fx / 85.0))
        measure = self.config.measure
        vertical_fov = 2.0 * math.atan(intrinsics.height / (2.0 * intrinsics.fy))
        self._band_step = (math.radians(measure.band_step_deg) if measure.band_step_deg is not None
                           else vertical_fov / measure.band_count)
        self._intrinsics = intrinsics

    def upload(self, frame: Frame) -> None:
        """Copy the frame's depth to the device (allocating buffers for a new frame size)."""
        if frame.intrinsics != self._intrinsics:
            self._allocate(frame.intrinsics)
        self._depth_host.numpy()[...] = frame.depth
        if self._depth_host is not self._depth:
            wp.copy(self._depth, self._depth_host)  # asynchronous from pinned memory

    def launch_geometry(self, frame: Frame) -> None:
        """Queue the point cloud and its normals (on the ground stage's sample grid) of the uploaded depth."""
        def launch():
            points_from_depth(self._depth, frame.depth_scale, self._k, self._coeffs, model=self._distortion,
                              max_range=self.config.max_range_m, out=self._points)
            normals_from_points(self._points, stride=self._normal_stride,
                                sample_stride=self.config.ground.sample_stride, out=self._normals)

        self._geometry_graph.run(self._geometry_key(frame), launch)

    def _geometry_key(self, frame: Frame) -> tuple:
        """What the geometry graph's capture depends on (the frame's buffers uploaded)."""
        return self._points.ptr, self._intrinsics, frame.depth_scale

    def _second_thread_may_run(self, frame: Frame) -> bool:
        """Whether ``parallel_stages`` work may run on the second thread for ``frame`` (besides no capture
        meanwhile): a frame of its size ran every stage (the kernels are loaded), and the similarity
        stage's buffers, which that work writes, are of its size."""
        return (self.config.parallel_stages and self._warm_shape == frame.shape
                and self.similarity_stage.allocated_for(frame.shape))

    def _second_thread(self) -> ThreadPoolExecutor:
        """The CPU's second thread of ``parallel_stages``, started on its first use."""
        if self._beside_thread is None:
            self._beside_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="exocross-beside")
        return self._beside_thread

    def launch_ground(self, frame: Frame) -> np.ndarray | None:
        """Queue stage 1 (planes, ground, candidates) on the geometry; return the up vector used."""
        up = self.ground_stage.up_vector(frame.accel, frame.t)
        self.ground_stage.launch(self._points, self._normals, self._k, up, self.config.max_range_m, t=frame.t)
        return up

    def process(self, frame: Frame) -> PerceptionResult:
        """Run every implemented stage on one frame and return its result (SPEC section 3)."""
        timing: dict[str, float] = {}
        start = stage_start = time.perf_counter()
        marks: list[tuple[str, wp.Event]] = []

        def lap(name: str) -> None:
            """End a stage: on the CPU its wall time; on CUDA a mark on the device's stream, whose span
            from the last mark is read after the frame's one synchronisation, so the host queues the
            next stage while the device works (a synchronisation per stage cost the overlap)."""
            nonlocal stage_start
            if self.device.is_cuda:
                marks.append((name, wp.record_event(self._stage_mark(len(marks) + 1))))
                return
            wp.synchronize_device(self.device)
            now = time.perf_counter()
            timing[name] = (now - stage_start) * 1000.0
            stage_start = now

        faults = sensor_faults(frame, self.config.faults, self.config.max_range_m, self._color_seen)
        self._color_seen |= frame.color is not None
        self.last_faults, self.last_shape = faults, frame.shape
        if faults:
            self.last_ground = None
            timing["total"] = (time.perf_counter() - start) * 1000.0
            return PerceptionResult(index=frame.index, t=frame.t, faults=faults, obstacles=[], timing_ms=timing,
                                    ground={"detected": False, "reason": "sensor fault: " + ", ".join(faults)},
                                    path={"decision": "stop", "free_length_m": 0.0})
        if self.device.is_cuda:
            wp.record_event(self._stage_mark(0))
        self.upload(frame)
        lap("upload")
        # the colour's copy, grey-world means and whole reduced image need no stage's output: on a warm CPU
        # frame they run on the second thread while this one launches the geometry and ground stages (whose
        # kernels and graph replays release the GIL), unless one of them captures (a CPU capture records
        # every thread's launches)
        color_staging = None
        if (self.device.is_cpu and frame.color is not None and self._second_thread_may_run(frame)
                and not self._geometry_graph.captures(self._geometry_key(frame))
                and not self.ground_stage.captures_next(self._points, self._normals, self._k, self.config.max_range_m)):
            color_staging = self._second_thread().submit(self.similarity_stage.stage_color, frame.color,
                                                          whole_image=True)
        with _joined(color_staging):  # its buffers are the similarity stage's, which reads them next
            self.launch_geometry(frame)
            lap("geometry")
            up = self.launch_ground(frame)
            lap("ground")
        planes = self.ground_stage.planes
        candidates = self.ground_stage.candidates
        # the ground stage's outputs come back first, in a transfer of their own: they plan the colour
        # windows, and on CUDA the host waits for them alone (after queuing the measure stage and the
        # colour's upload), then reads them while the device smooths and histograms
        ground_host = self._mirror.queue(self.ground_stage.readback)
        ground_ready = None
        if self.device.is_cuda:
            lap(_GROUND_READBACK)  # its span is the read-back's, and its mark tells the host the copy is done
            ground_ready = marks[-1][1]

        def launch_measure() -> float:
            measure_start = time.perf_counter()
            if up is not None:
                pitch = math.asin(max(-1.0, min(1.0, -float(up[2]))))
                self.measure_stage.launch(self._points, candidates.labels, candidates.forward, planes,
                                          candidates.ground, pitch, self._band_step)
            return (time.perf_counter() - measure_start) * 1000.0

        def launch_beside() -> float:
            """The measure stage, then the similarity stage's shape histograms: the second thread's work,
            which reads depth only while the first smooths the colour. Returns the measure stage's ms."""
            measure_ms = launch_measure()
            self.similarity_stage.launch_shape(self._points, planes.labels, planes.normals, planes.offsets,
                                               candidates, self._normal_stride)
            return measure_ms

        beside = None
        measure_host = measure_ready = None
        if self.device.is_cuda:
            launch_measure()
            lap("measure")
            if up is not None:
                # the measure stage's reductions come back in a transfer of their own too: the host measures
                # the candidates from them while the device smooths the colour
                measure_host = self._mirror.queue(self.measure_stage.readback)
                lap(_MEASURE_READBACK)
                measure_ready = marks[-1][1]
        elif (self._second_thread_may_run(frame)
              and not self.measure_stage.captures_next(self._points, candidates.labels, candidates.forward, planes,
                                                       candidates.ground)):
            beside = self._second_thread().submit(launch_beside)
        # the measure stage's launches end before anything else touches the frame's buffers
        with _joined(beside):
            self.similarity_stage.launch(self._points, frame.color, planes.labels, planes.normals, planes.offsets,
                                         candidates, self._normal_stride, boxes=self.ground_stage.boxes(ground_host),
                                         boxes_ready=ground_ready, shape_histograms=beside is None,
                                         color_staged=color_staging is not None)
            lap("similarity")
        measure_ms = beside.result() if beside is not None else None
        if measure_ms is not None:
            timing["measure"] = measure_ms
            stage_start = time.perf_counter()
        elif self.device.is_cpu:
            launch_measure()
            lap("measure")
        self._warm_shape = frame.shape
        if up is not None and measure_host is None:  # on the CPU the reductions are read in place
            measure_host = self._mirror.queue(self.measure_stage.readback)
        host = self._mirror.queue(self.similarity_stage.readback)
        if self.device.is_cuda:
            lap("readback")  # the transfer's end; the host's annotation after it is added to it
        if ground_ready is not None:
            wp.synchronize_event(ground_ready)  # done already where the similarity stage planned windows
        ground = self.ground_stage.read(up, ground_host)
        measurements, reach = {}, None
        if ground.ground is not None:
            if measure_ready is not None:
                wp.synchronize_event(measure_ready)
            reduced = self.measure_stage.read(measure_host)
            measurements = self.measure_stage.measure(reduced, [c["_region"] for c in ground.candidates],
                                                      ground.ground.offset)
            reach = float(reduced["reach"][ground.ground.index])
        wp.synchronize_device(self.device)
        annotate_start = time.perf_counter()
        self.similarity_stage.annotate(ground.candidates, tuple(host))
        if ground.ground is not None:
            self.measure_stage.annotate(ground.candidates, measurements)
        self.last_ground = ground
        if self.device.is_cuda:
            previous, spans = self._stage_marks[0], {}
            for name, mark in marks:
                spans[name] = wp.get_event_elapsed_time(previous, mark, synchronize=False)
                previous = mark
            # in the CPU's order: the stages' keys stay where readers of timing_ms have them
            timing.update({name: spans[name] for name in _STAGES})
            timing["readback"] += (spans[_GROUND_READBACK] + spans.get(_MEASURE_READBACK, 0.0)
                                   + (time.perf_counter() - annotate_start) * 1000.0)
        else:
            lap("readback")
        obstacles = [{**{k: v for k, v in c.items() if not k.startswith("_")},
                      "footprint_lateral_m": [round(c["_lateral"][0], 4), round(c["_lateral"][1], 4)]}
                     for c in ground.candidates]
        path = plan(ground.ground is not None, obstacles, reach, self.config.path)
        if reach is not None:
            path["ground_reach_m"] = round(max(reach, 0.0), 4)
        timing["total"] = (time.perf_counter() - start) * 1000.0
        return PerceptionResult(index=frame.index, t=frame.t, ground=ground.ground_json(), obstacles=obstacles,
                                path=path, timing_ms=timing)
