"""Fuzzing (issue 17 item 2, SAFETY.md): hypothesis over frames and recordings.

Whatever a frame holds, building it either raises ``FrameError`` (documented broken input) or gives a
frame whose result is valid JSON without NaN, in the safe state when it carries a fault; whatever
damage a recording has, ``exocross run`` exits 0, or 2 with one line naming a file, and keeps every
result before the damage.
"""

import itertools
import json
import math
import shutil
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, note, settings
from hypothesis import strategies as st

from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception, PerceptionConfig
from exocross.pipeline.cli import main, make_tracker
from exocross.pipeline.errors import FrameError
from exocross.pipeline.faults import STANDARD_GRAVITY, SensorFaultConfig
from exocross.pipeline.frame import DISTORTION_MODELS, Frame, Intrinsics
from exocross.pipeline.recording import RecordingWriter

# function-scoped fixtures (tmp_path, capsys) are reset by hand in each example, so the check is moot
FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
DECISIONS = {"walk", "cross", "turn", "stop"}
FAULT_LIMITS = SensorFaultConfig()
MAX_RANGE_M = PerceptionConfig().max_range_m


# ---------------------------------------------------------------------------------------------------
# Shared perception: the first frame of a size allocates (and on a GPU captures graphs), so examples of
# one size share one instance; whether it has seen colour is tracked here because it decides
# ``color_missing``, and depth-only examples get their own instance so they are not all faulted.

@dataclass
class SharedPerception:
    perception: Perception
    color_seen: bool = False


_PERCEPTIONS: dict[tuple[int, int, bool], SharedPerception] = {}


def shared_perception(shape: tuple[int, int], with_color: bool) -> SharedPerception:
    key = (*shape, with_color)
    if key not in _PERCEPTIONS:
        _PERCEPTIONS[key] = SharedPerception(Perception(PerceptionConfig(), device="cpu"))
    return _PERCEPTIONS[key]


# ---------------------------------------------------------------------------------------------------
# What a frame is built from, and whether that is broken input

@dataclass
class FrameInputs:
    """Keyword arguments of ``Intrinsics`` and ``Frame``, and why the input is broken (empty: it is not)."""

    intrinsics: dict
    frame: dict
    source_has_color: bool
    """The source gives colour (a frame of it may still lack it: the ``color_missing`` fault)."""
    broken: list[str] = field(default_factory=list)


def finite_floats(min_value=None, max_value=None, **kwargs):
    return st.floats(min_value, max_value, allow_nan=False, allow_infinity=False, **kwargs)


NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])


@st.composite
def focal_length(draw, size: int, broken: bool):
    """Around a RealSense's, at the edges of what ``Intrinsics`` accepts, or (``broken``) beyond them."""
    if broken:
        return draw(st.one_of(st.sampled_from([0.0, -0.0]), finite_floats(max_value=0.0), NON_FINITE))
    kind = draw(st.sampled_from(["typical"] * 6 + ["any_positive", "edge"]))
    if kind == "typical":
        return draw(st.floats(0.3 * size, 3.0 * size))
    if kind == "any_positive":
        return draw(finite_floats(min_value=0.0, exclude_min=True))
    return draw(st.sampled_from([5e-324, 1e-30, 1e-6, 1.0, 1e6, 1e30, 1.7e308]))


@st.composite
def principal_point(draw, size: int, broken: bool):
    """Any finite value is accepted: at the centre, inside the image, at its edges and far outside."""
    if broken:
        return draw(NON_FINITE)
    kind = draw(st.sampled_from(["centre"] * 4 + ["inside"] * 2 + ["edge", "any"]))
    if kind == "centre":
        return (size - 1) / 2.0
    if kind == "inside":
        return draw(st.floats(0.0, float(size)))
    if kind == "edge":
        return draw(st.sampled_from([0.0, -0.5, float(size), size + 0.5, -1e6, 1e6, -1.7e308, 1.7e308]))
    return draw(finite_floats())


@st.composite
def distortion(draw, broken: bool):
    """(model, coefficients): any model with coefficients from none to wild; broken: an unknown model or
    a non-finite coefficient."""
    model = draw(st.sampled_from(DISTORTION_MODELS))
    kind = draw(st.sampled_from(["zero", "zero", "small", "large"]))
    if kind == "zero":
        coeffs = [0.0] * 5
    elif kind == "small":
        coeffs = draw(st.lists(st.floats(-0.5, 0.5), min_size=5, max_size=5))
    else:
        coeffs = draw(st.lists(finite_floats(-1e6, 1e6), min_size=5, max_size=5))
    if broken:
        if draw(st.booleans()):
            model = draw(st.sampled_from(["kannala_brandt4", "", "None", "Brown_Conrady"]))
        else:
            coeffs[draw(st.integers(0, 4))] = draw(NON_FINITE)
    return model, tuple(coeffs)


def up_in_camera(pitch: float, roll: float) -> np.ndarray:
    """The unit up vector in the optical frame (x right, y down, z forward) of a camera pitched down by
    ``pitch`` and rolled about its optical axis by ``roll`` [rad]; a level camera's is (0, -1, 0)."""
    pitched = np.array([0.0, -math.cos(pitch), -math.sin(pitch)])
    c, s = math.cos(roll), math.sin(roll)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ pitched


def floor_depth(shape, intrinsics: dict, depth_scale: float, up_camera: np.ndarray, height_m: float) -> np.ndarray:
    """Depth units of a floor ``height_m`` below the camera (up = ``up_camera``), 0 where the ray misses it
    or the units do not fit 16 bits (any intrinsics, however odd, give some uint16 image)."""
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    with np.errstate(all="ignore"):
        rays = np.stack([(u - intrinsics["ppx"]) / intrinsics["fx"], (v - intrinsics["ppy"]) / intrinsics["fy"],
                         np.ones_like(u)], axis=-1)
        along_up = rays @ up_camera
        units = -height_m / along_up / depth_scale
    units = np.where(np.isfinite(units) & (along_up < 0.0) & (units < 65535.0), units, 0.0)
    return units.astype(np.uint16)


@st.composite
def depth_images(draw, shape, intrinsics: dict, depth_scale: float, up_camera: np.ndarray):
    # hypothesis favours the first choice of a list: the realistic one comes first in each
    kind = draw(st.sampled_from(["floor"] * 4 + ["floor_with_box"] * 4 + ["zero", "saturated", "uniform", "tiny"]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if kind == "zero":
        return np.zeros(shape, np.uint16), kind
    if kind == "saturated":
        return np.full(shape, 65535, np.uint16), kind
    if kind == "uniform":
        return rng.integers(0, 65536, shape, dtype=np.uint16), kind
    if kind == "tiny":
        return rng.integers(0, 4, shape, dtype=np.uint16), kind
    depth = floor_depth(shape, intrinsics, depth_scale, up_camera, draw(st.floats(0.3, 1.5)))
    if kind == "floor_with_box":   # a box face: a block of the floor brought nearer
        v0, u0 = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        block = (slice(v0, v0 + shape[0] // 3 + 1), slice(u0, u0 + shape[1] // 4 + 1))
        depth[block] = (depth[block] * draw(st.floats(0.5, 0.95))).astype(np.uint16)
    for _ in range(draw(st.integers(0, 4))):   # holes: no return over a patch (a third of each side at most)
        v0, u0 = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        depth[v0:v0 + rng.integers(1, shape[0] // 3 + 2), u0:u0 + rng.integers(1, shape[1] // 3 + 2)] = 0
    depth[rng.random(shape) < draw(st.sampled_from([0.0, 0.0, 0.05, 0.5]))] = 0   # speckle dropouts
    return depth, kind


@st.composite
def accelerometer(draw, up_camera: np.ndarray, broken: bool):
    """What a source passes as ``accel``: absent, gravity plus the walk's accelerations, any numbers, and the
    samples SAFETY.md calls faults; broken: not three numbers."""
    if broken:
        return draw(st.one_of(st.builds(np.ones, st.sampled_from([0, 1, 2, 4, 9])),
                              st.sampled_from(["up", [1.0, "x", 2.0], {"x": 1.0}, [[0.0, -9.8, 0.0]]])))
    kind = draw(st.sampled_from(["gravity"] * 7 + ["none", "random", "nan", "inf", "zero", "huge", "tiny"]))
    if kind == "none":
        return None
    if kind == "gravity":   # the walk's own accelerations on top of gravity
        return up_camera * STANDARD_GRAVITY * draw(st.floats(0.5, 2.5))
    if kind == "random":
        return np.array(draw(st.lists(finite_floats(-1e3, 1e3), min_size=3, max_size=3)))
    if kind in ("nan", "inf"):
        sample = up_camera * STANDARD_GRAVITY
        sample[draw(st.integers(0, 2))] = math.nan if kind == "nan" else draw(st.sampled_from([math.inf, -math.inf]))
        return sample
    if kind == "zero":
        return np.zeros(3)
    if kind == "huge":
        return up_camera * draw(st.sampled_from([1e30, 1e154, 1e200, 1.7e308]))
    return up_camera * draw(st.sampled_from([5e-324, 1e-300, 1e-7, 1e-3]))


def expected_accel_faults(accel) -> list[str]:
    """SAFETY.md's table for one accelerometer sample, computed independently of ``pipeline/faults.py``."""
    if accel is None:
        return []
    values = [float(a) for a in accel]
    if not all(math.isfinite(a) for a in values):
        return ["accel_nonfinite"]
    magnitude = math.hypot(*values)
    if magnitude < 1e-6:
        return ["accel_zero"]
    g = magnitude / STANDARD_GRAVITY
    return [] if FAULT_LIMITS.accel_min_g <= g <= FAULT_LIMITS.accel_max_g else ["accel_implausible"]


def expected_depth_faults(depth: np.ndarray, depth_scale: float) -> list[str]:
    # compared in depth units, as the table's "inside max_range_m" is meant for the sensor's own numbers
    valid = np.count_nonzero((depth > 0) & (depth <= MAX_RANGE_M / depth_scale))
    return [] if valid >= FAULT_LIMITS.min_depth_fraction * depth.size else ["depth_empty"]


BROKEN_PARTS = ["focal length", "principal point", "distortion", "size", "depth scale", "depth array", "accel",
                "colour", "time"]
"""The parts of a frame that can be broken input, one at a time (which one refused a frame is then clear)."""


RECURRING_SHAPES = [(48, 64), (64, 48), (8, 96), (96, 8), (23, 31)]


@st.composite
def frame_inputs(draw, shape=None):
    """Everything a source could hand ``Frame``: small images of either orientation, and in about one
    example of four one part broken."""
    if shape is None:
        # a few sizes come back, so a shared perception sees frames after the first of its size (colour
        # that stops coming, reused buffers); the others are any size from 8 to 96 pixels a side
        shape = draw(st.one_of(st.sampled_from(RECURRING_SHAPES), st.tuples(st.integers(8, 96), st.integers(8, 96))))
    height, width = shape
    broken = draw(st.sampled_from(BROKEN_PARTS)) if draw(st.integers(0, 3)) == 3 else None
    fx = draw(focal_length(width, broken == "focal length"))
    if draw(st.integers(0, 3)) != 3 and math.isfinite(fx) and fx > 0:   # pixels square or nearly, as a RealSense's
        fy = fx * draw(st.sampled_from([1.0, 1.0, 0.98, 1.02]))
    else:
        fy = draw(focal_length(width, broken == "focal length"))
    ppx = draw(principal_point(width, broken == "principal point"))
    ppy = draw(principal_point(height, False))
    model, coeffs = draw(distortion(broken == "distortion"))
    intrinsics = dict(width=width, height=height, fx=fx, fy=fy, ppx=ppx, ppy=ppy, model=model, coeffs=coeffs)
    if broken == "size":
        intrinsics.update(draw(st.sampled_from([dict(width=width + 1), dict(height=height - 1), dict(width=0),
                                                dict(height=float(height)), dict(width=-width)])))

    if broken == "depth scale":
        depth_scale = draw(st.one_of(st.sampled_from([0.0, -1e-3]), finite_floats(max_value=0.0), NON_FINITE))
    elif draw(st.integers(0, 3)) != 3:
        depth_scale = draw(st.sampled_from([1e-3, 1e-4, 2.5e-4, 1e-2]))   # what RealSense cameras use
    else:
        depth_scale = draw(finite_floats(min_value=0.0, exclude_min=True))

    up_camera = up_in_camera(draw(st.floats(0.0, 1.2)), draw(st.floats(-0.3, 0.3)))
    # the floor uses the intrinsics as given, also when they will be refused: the image must still exist
    usable = all(math.isfinite(v) for v in (fx, fy, ppx, ppy)) and fx > 0 and fy > 0
    pinhole = intrinsics if usable else dict(fx=width, fy=width, ppx=width / 2, ppy=height / 2)
    depth, depth_kind = draw(depth_images(shape, pinhole, depth_scale if depth_scale > 0 else 1e-3, up_camera))
    if broken == "depth array":
        form = draw(st.sampled_from(["float32", "uint8", "int32", "3-D", "1-D", "list"]))
        depth = {"float32": depth.astype(np.float32), "uint8": depth.astype(np.uint8), "int32": depth.astype(np.int32),
                 "3-D": depth[..., None], "1-D": depth.ravel(), "list": depth.tolist()}[form]

    accel = draw(accelerometer(up_camera, broken == "accel"))
    source_has_color = draw(st.booleans())
    color = None
    if source_has_color or broken == "colour":
        color = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).integers(0, 256, (*shape, 3), dtype=np.uint8)
        if broken == "colour":
            color = draw(st.sampled_from([color[..., 0], color.astype(np.float32), color[:, :-1], color[..., :2]]))
        elif draw(st.integers(0, 4)) == 4:
            color = None   # a frame whose colour did not come
    t = draw(NON_FINITE if broken == "time" else finite_floats(-1e9, 1e9))
    note(f"depth {depth_kind}; accel {accel!r}; colour {None if color is None else color.shape}; broken: {broken}")
    frame = dict(index=draw(st.integers(0, 2**31)), t=t, depth=depth, depth_scale=depth_scale, color=color,
                 accel=accel)
    return FrameInputs(intrinsics=intrinsics, frame=frame, source_has_color=source_has_color,
                       broken=[broken] if broken else [])


def build_frame(inputs: FrameInputs) -> Frame | None:
    """The frame, or None when construction refused it with ``FrameError`` (nothing else may escape)."""
    try:
        return Frame(intrinsics=Intrinsics(**inputs.intrinsics), **inputs.frame)
    except FrameError:
        return None


# ---------------------------------------------------------------------------------------------------
# The invariants of every result

def finite_json(result_json: dict) -> str:
    """``result_json`` as strict JSON: a NaN or infinity anywhere fails here, as it would in ResultWriter."""
    return json.dumps(result_json, allow_nan=False)


def check_result(result_json: dict, *, after_tracker: bool = False) -> None:
    finite_json(result_json)
    path, ground, obstacles = result_json["path"], result_json["ground"], result_json["obstacles"]
    assert path["decision"] in DECISIONS, path
    assert math.isfinite(path["free_length_m"]) and path["free_length_m"] >= 0.0, path
    if result_json.get("faults"):
        assert path["decision"] == "stop" and ground["detected"] is False, result_json
        assert ground["reason"].startswith("sensor fault: "), ground
        # the tracker keeps earlier tracks out of view; nothing is seen in a faulted frame
        assert all(o.get("visible") is False for o in obstacles) if after_tracker else obstacles == [], obstacles
    if not ground["detected"]:
        assert path["decision"] == "stop", result_json
    for o in obstacles:
        for key in ("distance_min_m", "distance_max_m", "lateral_min_m", "lateral_max_m", "height_m", "width_m"):
            if key in o:
                assert isinstance(o[key], (int, float)) and math.isfinite(o[key]), (key, o)
        if "distance_min_m" in o:
            assert o["distance_min_m"] <= o["distance_max_m"] and o["lateral_min_m"] <= o["lateral_max_m"], o


# ---------------------------------------------------------------------------------------------------
# 1. Frames

@settings(max_examples=300, **FUZZ)
@given(inputs=frame_inputs())
def test_any_frame_is_refused_or_gives_a_safe_result(inputs):
    """Construction raises ``FrameError`` exactly for broken input; any frame built gives a strict-JSON
    result whose faults are SAFETY.md's for that frame, in the safe state."""
    frame = build_frame(inputs)
    assert (frame is None) == bool(inputs.broken), f"broken: {inputs.broken}; built: {frame is not None}"
    if frame is None:
        event("refused: FrameError")
        return
    shared = shared_perception(frame.shape, inputs.source_has_color)
    expected = expected_accel_faults(inputs.frame["accel"]) + expected_depth_faults(frame.depth, frame.depth_scale)
    if shared.color_seen and frame.color is None:
        expected.append("color_missing")
    result = shared.perception.process(frame).to_json()
    shared.color_seen |= frame.color is not None
    assert sorted(result.get("faults", [])) == sorted(expected)
    assert result["index"] == frame.index and result["t"] == frame.t
    check_result(result)
    event(f"faults: {sorted(result.get('faults', []))}")
    event(f"ground detected: {result['ground']['detected']}; decision {result['path']['decision']}")


# a walk with obstacles at two small sizes, one of them portrait: frames whose ground and boxes are found
WALKS = {(72, 96): dict(width=96, height=72, fx=58.0, fy=58.0), (96, 64): dict(width=64, height=96, fx=40.0, fy=40.0)}
_WALK_FRAMES: dict[tuple[int, int], list[Frame]] = {}


def walk_frames(shape) -> list[Frame]:
    if shape not in _WALK_FRAMES:
        scene = DemoSceneConfig.walk(**WALKS[shape], frame_count=24, seed=11)
        _WALK_FRAMES[shape] = list(FrameSourceDemo(scene, device="cpu"))
    return _WALK_FRAMES[shape]


FRAME_DAMAGE = ["none", "none", "none", "holes", "zero_depth", "saturated", "uniform_depth", "accel_nan",
                "accel_zero", "accel_huge", "accel_none", "color_off", "pose_none", "fuzzed"]


@st.composite
def walk_sequences(draw):
    """A short stretch of the walk, each frame left alone or given one fault or odd reading; colour
    may switch off from some frame on (and come back)."""
    shape = draw(st.sampled_from(sorted(WALKS)))
    frames = walk_frames(shape)
    length = draw(st.integers(2, 5))
    start = draw(st.integers(0, len(frames) - length))
    color_off_from = draw(st.one_of(st.none(), st.integers(1, length - 1)))
    color_back_at = draw(st.one_of(st.none(), st.integers(1, length)))
    sequence = []
    for i, frame in enumerate(frames[start:start + length]):
        damage = draw(st.sampled_from(FRAME_DAMAGE))
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        if damage == "holes":
            depth = frame.depth.copy()
            for _ in range(rng.integers(1, 5)):
                v0, u0 = rng.integers(0, shape[0]), rng.integers(0, shape[1])
                depth[v0:v0 + rng.integers(1, shape[0]), u0:u0 + rng.integers(1, shape[1])] = 0
            frame = replace(frame, depth=depth)
        elif damage in ("zero_depth", "saturated", "uniform_depth"):
            depth = {"zero_depth": np.zeros(shape, np.uint16), "saturated": np.full(shape, 65535, np.uint16),
                     "uniform_depth": rng.integers(0, 65536, shape, dtype=np.uint16)}[damage]
            frame = replace(frame, depth=depth)
        elif damage.startswith("accel"):
            accel = {"accel_nan": np.array([math.nan, -9.8, 0.0]), "accel_zero": np.zeros(3),
                     "accel_huge": frame.accel * 1e200, "accel_none": None}[damage]
            frame = replace(frame, accel=accel, faults=())
        elif damage == "color_off":
            frame = replace(frame, color=None)
        elif damage == "pose_none":
            frame = replace(frame, pose=None)
        elif damage == "fuzzed":   # any frame of this size
            inputs = draw(frame_inputs(shape=shape))
            frame = build_frame(inputs) or frame
        off = color_off_from is not None and color_off_from <= i and not (color_back_at and color_back_at <= i)
        if off:
            frame = replace(frame, color=None)
        note(f"frame {i} (walk {start + i}): {damage}{', colour off' if off else ''}")
        sequence.append(frame)
    return shape, sequence


@settings(max_examples=25, **FUZZ)
@given(case=walk_sequences())
def test_a_fuzzed_walk_stays_safe_through_the_tracker(case):
    """Frames of a walk with faults and odd readings among them, through perception and the positional
    tracker: every result, before and after the tracker, keeps the invariants; colour that stops coming
    is a fault of each frame without it."""
    shape, sequence = case
    shared = shared_perception(shape, with_color=True)
    tracker = make_tracker("positional", PerceptionConfig())
    for frame in sequence:
        seen = shared.perception.process(frame)
        seen_json = seen.to_json()
        check_result(seen_json)
        if shared.color_seen and frame.color is None:
            assert "color_missing" in seen_json.get("faults", [])
        shared.color_seen |= frame.color is not None
        tracked = tracker.update(seen, frame).to_json()
        check_result(tracked, after_tracker=True)


def test_an_overflowing_accelerometer_keeps_the_tracker_finite():
    """Found by the fuzzed walk: after a good frame, one without a pose or depth whose accelerometer
    reads 1e200 m/s^2 (a fault frame) left the positional tracker's extrapolated pose NaN, since the
    reading's norm overflowed and the up vector taken from it was NaN."""
    scene = DemoSceneConfig(width=96, height=72, fx=58.0, fy=58.0, frame_count=1)
    good = next(iter(FrameSourceDemo(scene, device="cpu")))
    bad = replace(good, depth=np.zeros_like(good.depth), color=None, pose=None, accel=np.array([0.0, -1e200, 0.0]))
    perception = Perception(PerceptionConfig(), device="cpu")
    tracker = make_tracker("positional", PerceptionConfig())
    for frame in (good, bad):
        seen = perception.process(frame)
        check_result(tracker.update(seen, frame).to_json(), after_tracker=True)
    assert "accel_implausible" in seen.faults


# ---------------------------------------------------------------------------------------------------
# 2. Recordings

RECORDING_FRAMES = 3


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    """A valid recording of a few walk frames with colour, accelerometer and poses."""
    scene = DemoSceneConfig.walk(width=48, height=36, fx=29.0, fy=29.0, frame_count=RECORDING_FRAMES, seed=3)
    frames = list(FrameSourceDemo(scene, device="cpu"))
    path = tmp_path_factory.mktemp("fuzz") / "pristine"
    with RecordingWriter(path, frames[0].intrinsics, frames[0].depth_scale) as writer:
        for frame in frames:
            writer.write(frame)
    return path


@dataclass
class Damage:
    """What was done to a recording and what ``exocross run`` may then do.

    ``frame`` is the first frame the damage can touch (0 for meta.json): the results before it must be
    the undamaged ones. ``names`` are the texts of which the error line must hold one (the damaged file,
    or ``frames.jsonl:LINE``). ``must_fail`` when no reader could make a frame of it; ``frames_if_ok``
    is the number of results of a run that succeeds.
    """

    description: str
    frame: int
    names: list[str]
    must_fail: bool = False
    frames_if_ok: int = RECORDING_FRAMES


def frame_lines(recording: Path) -> list[str]:
    return (recording / "frames.jsonl").read_text(encoding="utf-8").splitlines(keepends=True)


def write_lines(recording: Path, lines: list[str]) -> None:
    (recording / "frames.jsonl").write_text("".join(lines), encoding="utf-8")


@st.composite
def image_damage(draw):
    k = draw(st.integers(0, RECORDING_FRAMES - 1))
    kind = draw(st.sampled_from(["depth", "color"]))
    operation = draw(st.sampled_from(["truncate", "flip", "delete", "empty"]))
    cut = draw(st.floats(0.0, 1.0, exclude_max=True))
    flips = draw(st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 255)), min_size=1,
                          max_size=8))
    relative = f"{kind}/{k:06d}.png"

    def apply(recording: Path) -> Damage:
        image = recording / relative
        data = bytearray(image.read_bytes())
        if operation == "truncate":
            image.write_bytes(data[:int(cut * len(data))])
        elif operation == "flip":
            for where, mask in flips:
                data[int(where * len(data))] ^= mask
            image.write_bytes(bytes(data))
        elif operation == "delete":
            image.unlink()
        else:
            image.write_bytes(b"")
        # a cut in the trailing chunks or a flip in one libpng does not check may still decode
        return Damage(f"{operation} {relative}", k, [str(image)], must_fail=operation in ("delete", "empty"))

    return apply


@st.composite
def frames_file_damage(draw):
    operation = draw(st.sampled_from(["truncate", "flip", "delete", "empty"]))
    cut = draw(st.floats(0.0, 1.0))
    flips = draw(st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 255)), min_size=1,
                          max_size=4))

    def apply(recording: Path) -> Damage:
        path = recording / "frames.jsonl"
        data = bytearray(path.read_bytes())
        line_starts = [0] + [i + 1 for i, b in enumerate(data) if b == ord("\n")]
        line_of = lambda offset: sum(1 for s in line_starts[1:] if s <= offset)  # noqa: E731
        if operation == "truncate":
            end = int(cut * len(data))
            path.write_bytes(data[:end])
            complete = line_of(end)
            partial = end > line_starts[complete]
            # a line cut just before its newline still parses; any other cut one cannot
            newline_only = partial and data[end] == ord("\n")
            return Damage(f"truncate frames.jsonl at byte {end}", complete, [f"{path}:{complete + 1}"],
                          must_fail=partial and not newline_only, frames_if_ok=complete + newline_only)
        if operation == "flip":
            offsets = [int(where * len(data)) for where, _ in flips]
            for offset, (_, mask) in zip(offsets, flips):
                data[offset] ^= mask
            path.write_bytes(bytes(data))
            first = line_of(min(offsets))
            # a flipped path can name a missing image; a flipped newline can move the line numbers
            return Damage(f"flip frames.jsonl at {offsets}", first, [str(path), str(recording)])
        if operation == "delete":
            path.unlink()
            return Damage("delete frames.jsonl", 0, [str(path)], must_fail=True)
        path.write_bytes(b"")
        return Damage("empty frames.jsonl", 0, [str(path)], frames_if_ok=0)

    return apply


WRONG_VALUES = [None, "x", "", [], {}, True, -1, 0, 1.5, 10**30, math.nan, math.inf, -math.inf, [1, 2, 3],
                {"a": 1}]
META_KEYS = ["format", "version", "depth_scale", "intrinsics", "intrinsics.width", "intrinsics.height",
             "intrinsics.fx", "intrinsics.fy", "intrinsics.ppx", "intrinsics.ppy", "intrinsics.model",
             "intrinsics.coeffs"]


@st.composite
def meta_damage(draw):
    operation = draw(st.sampled_from(["wrong_type", "wrong_type", "missing_key", "delete", "empty", "not_object",
                                      "truncate"]))
    key = draw(st.sampled_from(META_KEYS))
    value = draw(st.sampled_from(WRONG_VALUES))
    cut = draw(st.floats(0.0, 1.0, exclude_max=True))

    def apply(recording: Path) -> Damage:
        path = recording / "meta.json"
        text = path.read_text(encoding="utf-8")
        meta = json.loads(text)
        owner, name = (meta["intrinsics"], key.split(".")[1]) if "." in key else (meta, key)
        if operation == "wrong_type":
            owner[name] = value
            path.write_text(json.dumps(meta), encoding="utf-8")   # NaN and Infinity as Python writes them
        elif operation == "missing_key":
            del owner[name]
            path.write_text(json.dumps(meta), encoding="utf-8")
        elif operation == "delete":
            path.unlink()
        elif operation == "empty":
            path.write_bytes(b"")
        elif operation == "not_object":
            path.write_text(json.dumps([meta]), encoding="utf-8")
        else:
            path.write_text(text[:int(cut * len(text.rstrip()))], encoding="utf-8")
        detail = f" {key} = {value!r}" if operation == "wrong_type" else f" {key}" if operation == "missing_key" else ""
        # a value of the wrong size shows only against the images, so frame 0's may be the file named
        return Damage(f"meta.json {operation}{detail}", 0,
                      [str(path), str(recording / "depth" / "000000.png"), str(recording / "color" / "000000.png")],
                      must_fail=operation in ("delete", "empty", "not_object", "truncate"))

    return apply


LINE_VALUES = {
    "index": [*WRONG_VALUES, 2**63, -(2**63)],
    "t": [*WRONG_VALUES, 1e308, -1e308],
    "depth": [*WRONG_VALUES, "depth", "../pristine/depth/000000.png", "depth/../../escape.png", "/nonexistent.png",
              "meta.json", "color/000000.png", "depth/999999.png"],
    "color": [*WRONG_VALUES, "depth/000000.png", "../escape.png", "meta.json"],
    "accel": [*WRONG_VALUES, [math.nan, -9.8, 0.0], [math.inf, 0, 0], [0, 0, 0], [1e308, 1e308, 1e308],
              [None, -9.8, 0], ["1", "2", "3"], [[1, 2, 3]], [True, True, True]],
    "pose": [*WRONG_VALUES, {"position": [0, 0, 0]}, {"position": [math.nan, 0, 0], "orientation_wxyz": [1, 0, 0, 0]},
             {"position": [0, 0, 0], "orientation_wxyz": [2, 0, 0, 0]},
             {"position": "abc", "orientation_wxyz": "wxyz"}],
    # extras the simulator writes and the tracker reads: rectangles (near, far, right, left) in the gait frame
    "feet_m": [*WRONG_VALUES, [[0.1, 0.3]], [[0.1, 0.3, -0.1, 0.1]], [["a", "b", "c", "d"]], [[math.nan] * 4]],
    "legs_m": [5, "x", [[1, 2, 3]]],
    "accel_source": WRONG_VALUES,
}
NON_OBJECT_LINES = ["[]", "null", "5", '"frame"', "{", "NaN", "{}", '{"index": 0}', "\x00", "{\"t\": 1e999}"]


@st.composite
def line_damage(draw):
    k = draw(st.integers(0, RECORDING_FRAMES - 1))
    operation = draw(st.sampled_from(["set", "set", "set", "remove", "replace_line", "insert_line"]))
    key = draw(st.sampled_from(sorted(LINE_VALUES)))
    value = draw(st.sampled_from(LINE_VALUES[key]))
    removed = draw(st.sampled_from(["index", "t", "depth", "color", "accel", "pose"]))
    replacement = draw(st.sampled_from(NON_OBJECT_LINES))

    def apply(recording: Path) -> Damage:
        lines = frame_lines(recording)
        entry = json.loads(lines[k])
        names = [f"{recording / 'frames.jsonl'}:{k + 1}"]
        if operation in ("set", "remove"):
            if operation == "set":
                entry[key] = value
                if key in ("depth", "color") and isinstance(value, str):
                    names.append(str(recording / value))   # the image it names is the file at fault
            else:
                entry.pop(removed, None)
            lines[k] = json.dumps(entry) + "\n"
        elif operation == "replace_line":
            lines[k] = replacement + "\n"
        else:
            lines.insert(k, replacement + "\n")
        write_lines(recording, lines)
        detail = {"set": f" {key} = {value!r}", "remove": f" without {removed}"}.get(operation, f" {replacement!r}")
        # a line that is no frame object, or one without a required key, is no frame
        must_fail = (operation in ("replace_line", "insert_line")
                     or (operation == "remove" and removed in ("index", "t", "depth")))
        return Damage(f"line {k + 1} {operation}{detail}", k, names, must_fail=must_fail)

    return apply


_copies = itertools.count()


def strict_json(line: str):
    def refuse(constant):
        raise ValueError(f"{constant} in a result line")
    return json.loads(line, parse_constant=refuse)


@settings(max_examples=120, **FUZZ)
@given(damage_of=st.one_of(image_damage(), frames_file_damage(), meta_damage(), line_damage()))
def test_a_damaged_recording_is_exit_0_or_one_line_naming_the_file(pristine, tmp_path, capsys, damage_of):
    """``exocross run`` on a recording with one kind of damage: exit 0 with a result per frame, or exit 2
    with one ``exocross: error:`` line naming the damaged file and the undamaged frames' results kept."""
    recording = tmp_path / f"damaged{next(_copies)}"
    shutil.copytree(pristine, recording)
    original = [json.loads(line)["index"] for line in frame_lines(pristine)]
    damage = damage_of(recording)
    note(damage.description)
    out = Path(tempfile.mkdtemp(dir=tmp_path)) / "results.jsonl"
    capsys.readouterr()
    code = main(["run", str(recording), "--out", str(out), "--device", "cpu", "-q"])
    stdout, stderr = capsys.readouterr()
    results = [strict_json(line) for line in out.read_text(encoding="utf-8").splitlines()] if out.exists() else []
    for result in results:
        check_result(result, after_tracker=True)
    assert code in (0, 2), (code, stderr)
    assert stdout == ""
    # the frames before the damage come out as they are
    assert [r["index"] for r in results[:damage.frame]] == original[:min(damage.frame, len(results))]
    if code == 0:
        assert not damage.must_fail, f"exit 0 on {damage.description}"
        assert stderr == "" and len(results) == damage.frames_if_ok
        return
    lines = stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("exocross: error: "), stderr
    assert any(name in lines[0] for name in damage.names), (lines[0], damage.names)
    if damage.description.startswith("flip frames.jsonl"):
        # a flip can leave its line valid JSON, and the error come from a later flip
        assert damage.frame <= len(results) < RECORDING_FRAMES, stderr
    else:
        assert len(results) == damage.frame, (len(results), stderr)
