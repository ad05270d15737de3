"""Live faults (SAFETY.md, "Live faults"): the live RealSense source rides out an unplugged camera, and the
drills of ``pipeline/drills.py`` (frame drops, an unplug, an IMU stall, pose-tracker loss) played into the
demo walk through perception, the tracker and the gait controller: the controller stops on missing, stale
or untrustworthy data, never starts a crossing on it, and walks on when the data is back."""

import sys
from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np
import pytest

from exocross.control import ExoConfig, GaitController, GaitPhase, ImuReading, JointReading, StepCommand, StepQuery
from exocross.control.trajectory import step_end_pose
from exocross.pipeline import (DemoBox, DemoSceneConfig, FrameSourceDemo, FrameSourceRealSense, GroundConfig,
                               Perception, PerceptionConfig, SourceError, TrackingConfig)
from exocross.pipeline.cli import make_tracker
from exocross.pipeline.drills import Drill, DrillSource
from exocross.pipeline.realsense import ACCEL_TIMEOUT_S, RECONNECT_DELAYS_S

P = GaitPhase
SMALL = dict(width=160, height=120, fx=96.0, fy=96.0, seed=5)
FLOOR = DemoSceneConfig.walk(**SMALL, frame_count=18, boxes=())
"""An empty floor: on clean data the controller walks the whole way."""
BOX = DemoSceneConfig.walk(**SMALL, frame_count=16, boxes=(
    DemoBox(x=1.05, y=0.0, length=0.12, width=0.40, height=0.08, color=(200.0, 60.0, 40.0)),))
"""One low box: approached from the first frame, the crossing window reached at frame 14 on clean data."""
BOX_WINDOW_FRAME = 14
ASKED_AFTER_S = 0.02
"""The controller asks this long after each frame time of the scene [s], whatever the source delivered."""
EXO = ExoConfig()
STANDING = step_end_pose(np.zeros(4), "right", 1.0, EXO.gait)
IMU = ImuReading(t=0.0, yaw_rad=0.0, pitch_rad=0.0, roll_rad=0.0)


@pytest.fixture(scope="module")
def floor():
    return list(FrameSourceDemo(FLOOR, device="cpu"))


@pytest.fixture(scope="module")
def box():
    return list(FrameSourceDemo(BOX, device="cpu"))


@dataclass
class Decision:
    """One decision of the controller."""

    k: int
    """Frame slot of the scene it was asked in."""
    query: StepQuery
    command: StepCommand
    reasons: list[str]
    """The transitions it fired."""
    result: dict | None
    """The result of the newest frame perception got by then, None before the first."""

    @property
    def data_bad(self) -> bool:
        """What the controller must not step on: stale as its planner judges, no ground, or untrustworthy."""
        q = self.query
        return (q.newest_observation_age_s > EXO.planner.max_perception_age_s or not q.ground_detected
                or bool(set(q.reasons) - {"stale"}))


def _drive(frames, drills, *, tracking: str = "visual", config: PerceptionConfig | None = None) -> list[Decision]:
    """The drilled frames through perception and the tracker, and the controller asking before a step in
    every frame slot of the scene; the exoskeleton stands (a kinematic stand-in: the decision, not the
    step, is under test)."""
    config = config or PerceptionConfig()
    perception, tracker, controller = Perception(config, device="cpu"), make_tracker(tracking, config), \
        GaitController(EXO)
    delivered = iter(DrillSource(frames, drills))
    pending, result, decisions = next(delivered, None), None, []
    for k, slot in enumerate(frames):
        now = slot.t + ASKED_AFTER_S
        while pending is not None and pending.t <= now:
            result = tracker.update(perception.process(pending), pending).to_json()
            pending = next(delivered, None)
        query = tracker.query(now)
        logged = len(controller.machine.log)
        command = controller.before_step(query, JointReading(t=now, angles_rad=STANDING,
                                                             rates_rad_s=np.zeros(4)), IMU)
        decisions.append(Decision(k, query, command, [r.reason for r in controller.machine.log[logged:]], result))
    _assert_no_step_on_bad_data(decisions)
    return decisions


def _assert_no_step_on_bad_data(decisions: list[Decision]) -> None:
    for d in decisions:
        if d.data_bad:
            assert d.command.phase == P.STOP and d.command.side is None, (d.k, d.query.reasons, d.command.phase)


def _phases(decisions):
    return [d.command.phase for d in decisions]


# -- the drills through the controller -------------------------------------------------------------------

def test_clean_walks_are_the_baseline(floor, box):
    """Without a drill the floor is walked throughout and the box approached until its crossing window."""
    assert _phases(_drive(floor, [])) == [P.WALK] * len(floor)
    phases = _phases(_drive(box, [], tracking="positional"))
    assert phases[:BOX_WINDOW_FRAME] == [P.APPROACH] * BOX_WINDOW_FRAME and phases[BOX_WINDOW_FRAME] == P.CROSS_AFFECTED


def test_a_few_dropped_frames_keep_the_query_fresh(floor):
    """Two frames dropped (133 ms): the newest frame stays younger than tracking.stale_s and the
    controller's max_perception_age_s, so nothing stops."""
    decisions = _drive(floor, [Drill(kind="drop", first=6, end=8)])
    assert all(d.query.trustworthy for d in decisions)
    assert _phases(decisions) == [P.WALK] * len(floor)


def test_more_dropped_frames_stop_on_stale_perception_and_recover(floor):
    """Six frames dropped (400 ms): stop once the newest frame is older than max_perception_age_s (0.3 s),
    walk on at the first frame that comes."""
    decisions = _drive(floor, [Drill(kind="drop", first=6, end=12)])
    stale = [d.k for d in decisions if d.query.newest_observation_age_s > EXO.planner.max_perception_age_s]
    assert stale == [10, 11]
    assert [d.k for d in decisions if d.command.phase == P.STOP] == stale
    assert decisions[10].reasons == ["stale perception"] and decisions[12].reasons == ["recovered"]
    assert _phases(decisions)[12:] == [P.WALK] * (len(floor) - 12)


def test_camera_unplugged_and_back(floor):
    """An unplug over frames 5-13: stand-ins at the live source's reconnect attempts (frames 5, 7, 10),
    each a camera_disconnected result in the safe state (tracks kept, none seen); the controller stops at
    once ("no ground") and stays stopped through the outage, and walks on at the first real frame."""
    decisions = _drive(floor, [Drill(kind="disconnect", first=5, end=14)])
    reported = sorted({d.result["index"] for d in decisions if "faults" in d.result})
    assert reported == [5, 7, 10]
    for d in decisions:
        if d.result["index"] in reported:
            assert d.result["faults"] == ["camera_disconnected"]
            assert d.result["ground"]["detected"] is False and d.result["path"]["decision"] == "stop"
            assert not any(o["visible"] for o in d.result["obstacles"])   # tracks kept, nothing seen
    assert _phases(decisions)[5:14] == [P.STOP] * 9 and decisions[5].reasons == ["no ground"]
    assert decisions[14].reasons == ["recovered"] and _phases(decisions)[14:] == [P.WALK] * (len(floor) - 14)


def test_no_crossing_starts_while_the_camera_is_gone(box):
    """The unplug covers the frame where the crossing would start: STOP, not CROSS_AFFECTED, and none of the
    crossing phases until the end."""
    decisions = _drive(box, [Drill(kind="disconnect", first=BOX_WINDOW_FRAME - 2, end=len(box))],
                       tracking="positional")
    phases = _phases(decisions)
    assert phases[:BOX_WINDOW_FRAME - 2] == [P.APPROACH] * (BOX_WINDOW_FRAME - 2)
    assert phases[BOX_WINDOW_FRAME - 2:] == [P.STOP] * (len(box) - BOX_WINDOW_FRAME + 2)
    assert P.CROSS_AFFECTED not in phases


def test_imu_stall_stops_without_a_mount_orientation_and_recovers(floor):
    """The IMU stops (accel None) over frames 6-11: with no mount orientation configured there is no up
    to find the ground with, so no ground and STOP; the first sample back recovers."""
    decisions = _drive(floor, [Drill(kind="imu_stall", first=6, end=12)])
    for d in decisions[6:12]:
        assert d.result["ground"]["reason"] == "no accelerometer and no mount orientation configured"
    assert _phases(decisions)[6:12] == [P.STOP] * 6 and decisions[6].reasons == ["no ground"]
    assert decisions[12].reasons == ["recovered"] and _phases(decisions)[12:] == [P.WALK] * (len(floor) - 12)


def test_imu_stall_walks_on_with_a_mount_orientation(floor):
    """With the mount's pitch configured (documented safe: as a camera without an IMU) the ground is found
    without the accelerometer and the walk goes on."""
    mounted = replace(PerceptionConfig(), ground=GroundConfig(mount_pitch_deg=FLOOR.pitch_deg))
    decisions = _drive(floor, [Drill(kind="imu_stall", first=6, end=12)], config=mounted)
    assert all(d.result["ground"]["detected"] for d in decisions)
    assert _phases(decisions) == [P.WALK] * len(floor)


def test_a_frozen_accelerometer_sample_is_not_detected(floor):
    """The limitation the live source's sample ageing is there for: a repeated last sample looks like a
    still camera, and perception goes on finding the ground with its up (the walk's 2 deg of pitch sway is
    within the ground's tolerance)."""
    decisions = _drive(floor, [Drill(kind="imu_freeze", first=4, end=14)])
    assert all(d.result["ground"]["detected"] and "faults" not in d.result for d in decisions)
    assert _phases(decisions) == [P.WALK] * len(floor)


def test_short_pose_loss_is_bridged_but_not_stepped_on(box):
    """Positional tracking, no pose over frames 4-7 (267 ms, within tracking.max_pose_gap_s): the tracker
    bridges the pose and keeps the box's track, but calls the query untrustworthy (extrapolated, "low pose
    confidence"); the controller stops and resumes the approach of the same track when the pose is back."""
    decisions = _drive(box, [Drill(kind="pose_loss", first=4, end=8)], tracking="positional")
    assert [d.k for d in decisions if "low pose confidence" in d.query.reasons] == [4, 5, 6, 7]
    assert all(d.result["tracking"]["pose_source"] == "extrapolated" for d in decisions[4:8])
    assert _phases(decisions)[4:8] == [P.STOP] * 4
    assert decisions[4].reasons == ["untrustworthy perception: low pose confidence"]
    assert decisions[8].reasons[:2] == ["recovered", "obstacle ahead"] and decisions[8].command.phase == P.APPROACH
    ids = {o.id for d in decisions for o in d.query.obstacles if o.is_obstacle}
    assert len(ids) == 1   # bridged: the box kept its track


def test_long_pose_loss_loses_the_memory_and_latches_the_approach(box):
    """No pose over frames 2-12 (667 ms, beyond max_pose_gap_s): 'pose lost', the memory is dropped and the
    box's track with it; once the pose is back and the memory rebuilt, the obstacle the controller was
    approaching is gone from the query: a latched stop ("obstacle lost while approaching") that only a
    person's reset ends, after which the controller approaches the box's new track."""
    decisions = _drive(box, [Drill(kind="pose_loss", first=2, end=12)], tracking="positional")
    gap_frames = int(TrackingConfig().max_pose_gap_s * BOX.fps)
    lost = [d.k for d in decisions if "pose lost" in d.query.reasons]
    assert lost == list(range(2 + gap_frames + 1, 12))
    assert _phases(decisions)[2:12] == [P.STOP] * 10
    latched = [d.k for d in decisions if "obstacle lost while approaching" in d.reasons]
    assert latched and all(p == P.STOP for p in _phases(decisions)[2:])


# -- the live RealSense source over an unplug ------------------------------------------------------------

@dataclass(frozen=True)
class Unplug:
    """A script step of the fake camera: ``wait_for_frames`` raises ``message``, and the camera is missing
    from the device list for the next ``absent_for`` looks."""

    message: str
    absent_for: int


class _FakeFrame:
    def __init__(self, stream: str, t_ms: float, data=None, motion=None):
        self.profile = SimpleNamespace(stream_type=lambda: stream, format=lambda: "rgb8")
        self._t_ms, self._data, self._motion = t_ms, data, motion

    def get_timestamp(self) -> float:
        return self._t_ms

    def get_data(self):
        return self._data

    def as_motion_frame(self):
        return self

    def get_motion_data(self):
        x, y, z = self._motion
        return SimpleNamespace(x=x, y=y, z=z)


class _FakeFrameset(list):
    """What ``align.process`` returns too: the fake's colour is registered already."""

    def _first(self, stream):
        return next((f for f in self if f.profile.stream_type() == stream), None)

    def get_depth_frame(self):
        return self._first("depth")

    def get_color_frame(self):
        return self._first("color")


def frameset(frame, t_ms: float, accel_t_ms: float | None = None) -> _FakeFrameset:
    """A D435i frameset of a demo ``frame`` stamped ``t_ms``; its accelerometer frame stamped ``accel_t_ms``
    (the same stamp again: a stalled IMU's last frame handed out once more), or none."""
    out = _FakeFrameset([_FakeFrame("depth", t_ms, frame.depth), _FakeFrame("color", t_ms, frame.color)])
    if accel_t_ms is not None:
        out.append(_FakeFrame("accel", accel_t_ms, motion=tuple(frame.accel)))
    return out


class FakeRealSense:
    """Enough of the pyrealsense2 module for ``FrameSourceRealSense``: one D435i whose pipeline plays
    ``script`` (framesets and ``Unplug`` steps), then raises KeyboardInterrupt (the user ends the run)."""

    stream = SimpleNamespace(depth="depth", color="color", accel="accel", pose="pose")
    format = SimpleNamespace(z16="z16", rgb8="rgb8", bgr8="bgr8")
    distortion = SimpleNamespace(none="none", brown_conrady="brown_conrady",
                                 inverse_brown_conrady="inverse_brown_conrady",
                                 modified_brown_conrady="modified_brown_conrady")
    camera_info = SimpleNamespace(name="name", serial_number="serial_number")

    def __init__(self, script, intrinsics, depth_scale: float):
        self.script = list(script)
        self.absent_for = 0
        self.starts = 0
        info = {"name": "Intel RealSense D435I", "serial_number": "0001"}
        self._camera = SimpleNamespace(get_info=info.__getitem__,
                                       query_sensors=lambda: [SimpleNamespace(is_motion_sensor=lambda: True)])
        intr = SimpleNamespace(width=intrinsics.width, height=intrinsics.height, fx=intrinsics.fx, fy=intrinsics.fy,
                               ppx=intrinsics.ppx, ppy=intrinsics.ppy, model="none", coeffs=[0.0] * 5)
        sensor = SimpleNamespace(get_depth_scale=lambda: depth_scale)
        self._profile = SimpleNamespace(
            get_device=lambda: SimpleNamespace(first_depth_sensor=lambda: sensor),
            get_stream=lambda stream: SimpleNamespace(as_video_stream_profile=lambda: SimpleNamespace(
                get_intrinsics=lambda: intr)))

    def context(self):
        return SimpleNamespace(query_devices=self._query_devices)

    def _query_devices(self):
        if self.absent_for:
            self.absent_for -= 1
            return []
        return [self._camera]

    def config(self):
        return SimpleNamespace(enable_device=lambda serial: None, enable_stream=lambda *args: None)

    def pipeline(self):
        return _FakePipeline(self)

    def align(self, stream):
        return SimpleNamespace(process=lambda frames: frames)


class _FakePipeline:
    def __init__(self, rs: FakeRealSense):
        self.rs = rs

    def start(self, config):
        if self.rs.absent_for:
            raise RuntimeError("No device connected")
        self.rs.starts += 1
        return self.rs._profile

    def wait_for_frames(self, timeout_ms: int):
        if not self.rs.script:
            raise KeyboardInterrupt
        step = self.rs.script.pop(0)
        if isinstance(step, Unplug):
            self.rs.absent_for = step.absent_for
            raise RuntimeError(step.message)
        return step

    def stop(self):
        pass


def _fake_camera(monkeypatch, frames, script) -> FakeRealSense:
    fake = FakeRealSense(script, frames[0].intrinsics, frames[0].depth_scale)
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake)
    return fake


def _read(source) -> list:
    """Every frame the live source gives until the user stops the run."""
    got = []
    with pytest.raises(KeyboardInterrupt), source:
        for frame in source:
            got.append(frame)
    return got


@pytest.mark.parametrize("message", ["Frame didn't arrive within 5000", "No device connected"])
def test_live_source_reconnects_after_an_unplug(monkeypatch, floor, message):
    """Three frames, an unplug for two looks at the device list, three frames on a restarted hardware clock:
    one camera_disconnected stand-in at once and one per failed attempt (delays 0.1 s, 0.2 s, then 0.4 s
    before the attempt that finds the camera), indices counting on, times increasing throughout."""
    script = [frameset(f, 1000.0 * f.t, 1000.0 * f.t) for f in floor[:3]] + [Unplug(message, absent_for=2)]
    script += [frameset(f, 1000.0 * (f.t - floor[3].t), 1000.0 * (f.t - floor[3].t)) for f in floor[3:6]]
    fake = _fake_camera(monkeypatch, floor, script)
    slept = []
    got = _read(FrameSourceRealSense(sleep=slept.append))
    assert [f.index for f in got] == list(range(9))
    assert all(b.t > a.t for a, b in zip(got, got[1:]))
    standins = got[3:6]
    assert all(f.faults == ("camera_disconnected",) and not f.depth.any() and f.accel is None for f in standins)
    assert message in standins[0].extras["camera_disconnected"]
    assert slept == pytest.approx([RECONNECT_DELAYS_S[0] * 2 ** k for k in range(3)]) and fake.starts == 2
    for f, want in zip(got[:3] + got[6:], floor[:6]):
        assert f.faults == () and np.array_equal(f.depth, want.depth) and np.allclose(f.accel, want.accel)


def test_live_source_can_give_up_or_not_reconnect(monkeypatch, floor):
    """``give_up_after_s`` bounds the outage; ``reconnect=False`` (``exocross record``) keeps the one-line error."""
    _fake_camera(monkeypatch, floor, [frameset(floor[0], 0.0, 0.0), Unplug("No device connected", absent_for=99)])
    with pytest.raises(SourceError, match="camera gone for more than 0 s"):
        list(FrameSourceRealSense(give_up_after_s=0.0, sleep=lambda s: None))
    _fake_camera(monkeypatch, floor, [frameset(floor[0], 0.0, 0.0), Unplug("No device connected", absent_for=99)])
    with pytest.raises(SourceError, match="camera stopped delivering frames"):
        list(FrameSourceRealSense(reconnect=False))


def test_live_source_drops_a_stalled_imu_sample(monkeypatch, floor):
    """The IMU stalls after frame 1 (its last frame handed out again, then none): the sample is used up to
    ACCEL_TIMEOUT_S after it came, then the frames have accel None; the next new sample is used again."""
    stamps = [0.0, 66.7, 66.7, 66.7, None, 266.7, 333.3]   # frames every 66.7 ms (15 fps)
    script = [frameset(f, 1000.0 * f.t, s) for f, s in zip(floor, stamps)]
    _fake_camera(monkeypatch, floor, script)
    got = _read(FrameSourceRealSense(sleep=lambda s: None))
    assert ACCEL_TIMEOUT_S == 0.1   # frame 2's sample is 67 ms old, frame 3's 133 ms
    assert [f.accel is not None for f in got] == [True, True, True, False, False, True, True]
