"""The live runtime loop (``pipeline/runtime.py``): capture on its own thread, the newest frame processed, the
dropped ones counted, results published in order, errors and shutdown; ``exocross run --realtime`` and
``exocross run realsense`` through it.

The fakes hand frames over on events, not on timers: which frames are dropped is fixed by the test's
schedule, so nothing here depends on how fast this machine is.
"""

import json
import shutil
import sys
import threading
from types import SimpleNamespace

import numpy as np
import pytest

from exocross.pipeline import (Frame, FrameRuntime, FrameSourceDemo, FrameSourceRealSense, Intrinsics,
                               PerceptionResult, SourceError, paced_frames, perceive)
from exocross.pipeline.cli import build_parser, main
from exocross.pipeline.runtime import report_subscriber_error
from tests.pipeline.test_live_faults import FLOOR, FakeRealSense, Unplug, frameset

WAIT_S = 30.0
"""Longest wait for the other thread in a test [s]: a bound against hanging, never reached when it works."""
INTRINSICS = Intrinsics(width=4, height=3, fx=3.0, fy=3.0, ppx=1.5, ppy=1.0)


def _frame(index: int) -> Frame:
    """A tiny frame at 15 fps whose accelerometer sample names its index (its z component)."""
    return Frame(index=index, t=index / 15.0, depth=np.full((3, 4), 1000, np.uint16), depth_scale=0.001,
                 intrinsics=INTRINSICS, accel=np.array([0.0, -9.81, 0.01 * index]))


def _result(frame: Frame) -> PerceptionResult:
    return PerceptionResult(index=frame.index, t=frame.t, timing_ms={"total": 0.0})


class BurstSource:
    """Frames in bursts: burst 0 at once, each later burst while the step works on the frame before it.

    The step (``BurstSource.step``) opens the next burst and returns once all of it has reached the
    runtime's hand-off, so the runtime must drop all but the burst's last frame.
    """

    def __init__(self, bursts: list[int]):
        self.bursts = bursts
        self.opened = [threading.Event() for _ in bursts]
        self.delivered = [threading.Event() for _ in bursts]
        self.opened[0].set()
        self.next_burst = 1
        self.processed: list[Frame] = []
        self.closed_on = None
        """The thread that closed the generator (the capture thread, when the runtime closes it)."""

    def __iter__(self):
        index = 0
        try:
            for k, count in enumerate(self.bursts):
                assert self.opened[k].wait(WAIT_S)
                for _ in range(count):
                    yield _frame(index)
                    index += 1
                # resumed after the burst's last yield: the runtime has put that frame in its hand-off
                self.delivered[k].set()
        finally:
            self.closed_on = threading.current_thread()

    def step(self, frame: Frame) -> PerceptionResult:
        self.processed.append(frame)
        if self.next_burst < len(self.bursts):
            k, self.next_burst = self.next_burst, self.next_burst + 1
            self.opened[k].set()
            assert self.delivered[k].wait(WAIT_S)
        return _result(frame)


@pytest.fixture
def bursts():
    return BurstSource([1, 3, 1, 4, 2])


def test_smoke(bursts):
    """Process the newest frame of each burst, count the others as dropped, publish in order."""
    published = []
    with FrameRuntime(bursts, bursts.step) as runtime:
        runtime.subscribe(published.append)
        yielded = list(runtime.results())
    last_of_each = [0, 3, 4, 8, 10]
    assert [f.index for f in bursts.processed] == last_of_each
    assert [r.frame.index for r in published] == last_of_each and published == yielded
    assert [r.dropped_frames for r in published] == [0, 2, 0, 3, 1]
    assert runtime.captured_count == 11 == runtime.processed_count + runtime.dropped_count
    assert runtime.dropped_count == sum(r.dropped_frames for r in published)
    assert not runtime.capturing and bursts.closed_on.name == "exocross-capture"


def test_timing_and_json_extension(bursts):
    """Add queued and capture_to_result to timing_ms, dropped_frames to the result line, keep the rest."""
    with FrameRuntime(bursts, bursts.step) as runtime:
        published = list(runtime.results())
    for live in published:
        timing = live.result.timing_ms
        assert timing["capture_to_result"] == pytest.approx((live.published_s - live.arrived_s) * 1000.0)
        assert 0.0 <= timing["queued"] <= timing["capture_to_result"]
        entry = live.to_json()
        assert entry["dropped_frames"] == live.dropped_frames
        assert entry == {**live.result.to_json(), "dropped_frames": live.dropped_frames}
        assert list(entry)[-1] == "timing_ms"


def test_each_frame_keeps_its_own_accelerometer_sample(bursts):
    """Give each processed frame the sample the source matched to it, never a dropped frame's or a newer one."""
    with FrameRuntime(bursts, bursts.step) as runtime:
        published = list(runtime.results())
    for live in published:
        np.testing.assert_array_equal(live.frame.accel, _frame(live.frame.index).accel)


def test_a_raising_subscriber_is_reported_and_the_loop_goes_on(bursts):
    """Report every call of a subscriber that raises, and keep publishing to it and to the others."""
    reported, good = [], []

    def broken(live):
        raise ValueError(f"controller bug at {live.frame.index}")

    with FrameRuntime(bursts, bursts.step,
                      on_subscriber_error=lambda cb, live, exc: reported.append((cb, live.frame.index, str(exc)))
                      ) as runtime:
        runtime.subscribe(broken)
        runtime.subscribe(good.append)
        runtime.run()
    assert [r.frame.index for r in good] == [0, 3, 4, 8, 10]
    assert reported == [(broken, i, f"controller bug at {i}") for i in (0, 3, 4, 8, 10)]
    assert runtime.subscriber_error_count == 5


def test_the_default_report_is_one_line(capsys):
    """Name the frame, the subscriber and its error on one line of standard error."""
    def controller(live):
        pass

    live = SimpleNamespace(frame=_frame(7))
    report_subscriber_error(controller, live, ValueError("no query"))
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "frame 7" in err and "controller" in err and "ValueError: no query" in err


def test_exception_source_error_reaches_the_processing_thread():
    """Raise the capture thread's SourceError from results(), after the frame that came before it."""
    def failing():
        yield _frame(0)
        yield _frame(1)
        raise SourceError("frames.jsonl: line 3: broken")

    runtime = FrameRuntime(failing(), _result)
    processed = []
    with pytest.raises(SourceError, match="^frames.jsonl: line 3: broken$"), runtime:
        for live in runtime.results():
            processed.append(live.frame.index)
    # frame 0 may have been replaced before it was taken; frame 1 was the newest when the source failed
    assert processed[-1] == 1 and len(processed) + runtime.dropped_count == 2
    assert not runtime.capturing


def test_stopping_early_joins_the_capture_thread():
    """Stop reading an endless source when the caller stops iterating; its generator closes on that thread."""
    closed_on = []

    def camera():
        index, tick = 0, threading.Event()
        try:
            while True:
                tick.wait(0.005)   # a camera's frame period, so the capture thread does not spin
                yield _frame(index)
                index += 1
        finally:
            closed_on.append(threading.current_thread().name)

    with FrameRuntime(camera(), _result) as runtime:
        for k, live in enumerate(runtime.results()):
            if k == 2:
                break
    assert not runtime.capturing and closed_on == ["exocross-capture"]
    assert runtime.processed_count == 3


def test_perceive_runs_perception_then_the_tracker():
    """Hand the tracker perception's result of the same frame."""
    calls = []
    perception = SimpleNamespace(process=lambda frame: calls.append(("process", frame.index)) or _result(frame))
    tracker = SimpleNamespace(
        update=lambda result, frame: calls.append(("update", result.index, frame.index)) or result)
    assert perceive(perception) is perception.process
    assert perceive(perception, tracker)(_frame(4)).index == 4
    assert calls == [("process", 4), ("update", 4, 4)]


def test_paced_frames_follow_the_time_stamps():
    """Release frames at their recorded spacing; after a source that was late, keep the spacing from it."""
    now = [100.0]
    waits = []

    def wait(seconds):
        waits.append(round(seconds, 9))
        now[0] += seconds
        return False

    def recording():
        for index, t in enumerate([0.0, 0.1, 0.2, 0.5, 0.6]):
            if index == 3:
                now[0] += 0.45   # reading frame 3 took 0.45 s: it is 0.15 s late
            yield Frame(index=index, t=t, depth=np.zeros((3, 4), np.uint16), depth_scale=0.001, intrinsics=INTRINSICS)

    released = []
    for frame in paced_frames(recording(), wait=wait, clock=lambda: now[0]):
        released.append((frame.index, round(now[0], 9)))
    assert waits == [0.1, 0.1, 0.1]
    assert released == [(0, 100.0), (1, 100.1), (2, 100.2), (3, 100.65), (4, 100.75)]


def test_paced_frames_stop_while_waiting():
    """End the pacing at once when the wait says stop."""
    frames = [_frame(0), _frame(1), _frame(2)]
    assert [f.index for f in paced_frames(frames, wait=lambda s: True, clock=lambda: 0.0)] == [0]


# -- through the command line ----------------------------------------------------------------------------

def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def _assert_live_results(results, frame_count):
    """Indices increasing, each result's dropped_frames the frames skipped since the one before, none lost."""
    indices = [r["index"] for r in results]
    assert indices == sorted(set(indices)) and indices[-1] == frame_count - 1
    previous = -1
    for r in results:
        assert r["dropped_frames"] == r["index"] - previous - 1
        previous = r["index"]
    assert len(results) + sum(r["dropped_frames"] for r in results) == frame_count


def test_run_realtime_recording(tmp_path, demo_fixture):
    """Play the fixture at its recorded rate: valid result lines with dropped_frames and capture_to_result."""
    out = tmp_path / "r.jsonl"
    assert main(["run", str(demo_fixture), "--realtime", "--tracking", "positional", "--out", str(out), "-q"]) == 0
    results = _lines(out)
    _assert_live_results(results, 4)
    for r in results:
        timing = r["timing_ms"]
        assert timing["capture_to_result"] >= timing["queued"] >= 0.0 and timing["total"] > 0.0
        assert r["ground"]["detected"] and r["camera_pose"]["source"] == "recorded"
    # without timing the dropped-frame count stays: it says what the controller did not see
    assert main(["run", str(demo_fixture), "--realtime", "--no-timing", "--out", str(out), "-q"]) == 0
    assert all("timing_ms" not in r and r["dropped_frames"] >= 0 for r in _lines(out))


def test_run_realtime_broken_recording_is_the_same_one_line_error(tmp_path, demo_fixture, capsys):
    """A broken frame read on the capture thread: exit 2 and the same error line as without --realtime."""
    recording = tmp_path / "broken"
    shutil.copytree(demo_fixture, recording)
    (recording / "depth" / "000002.png").write_bytes(b"not a png")
    errors = []
    for extra in ([], ["--realtime"]):
        out = tmp_path / f"r{len(errors)}.jsonl"
        assert main(["run", str(recording), "--out", str(out), "-q", *extra]) == 2
        errors.append(capsys.readouterr().err)
        assert out.read_text().count("\n") >= 1   # a result before the bad frame was kept
    assert errors[0] == errors[1] and errors[0].count("\n") == 1 and "000002.png" in errors[0]


def test_realtime_flag_parses_for_the_demo():
    """Accept --realtime on every source, the demo among them."""
    args = build_parser().parse_args(["run", "demo", "--realtime", "--out", "r.jsonl"])
    assert args.realtime and args.source == "demo"


@pytest.fixture(scope="module")
def floor():
    return list(FrameSourceDemo(FLOOR, device="cpu"))[:8]


def test_live_camera_frames_keep_their_framesets_sample(monkeypatch, floor):
    """The live source through the runtime: each processed frame carries its own frameset's accelerometer
    sample (the newest one librealsense delivered with that frameset), however many frames were dropped."""
    script = [frameset(f, 1000.0 * f.t, 1000.0 * f.t) for f in floor]
    monkeypatch.setitem(sys.modules, "pyrealsense2", FakeRealSense(script, floor[0].intrinsics, floor[0].depth_scale))
    source = FrameSourceRealSense(sleep=lambda s: None)
    processed = []
    with pytest.raises(KeyboardInterrupt), source, FrameRuntime(source, _result) as runtime:
        for live in runtime.results():
            processed.append(live.frame)
    assert processed[-1].index == len(floor) - 1
    for frame in processed:
        np.testing.assert_allclose(frame.accel, floor[frame.index].accel)


def test_run_realsense_uses_the_runtime(monkeypatch, tmp_path, floor):
    """``exocross run realsense`` over an unplug, the fake camera giving frames faster than perception: the
    newest frame processed, dropped_frames counting the rest, every frame and stand-in accounted for, times
    increasing, a stand-in that is processed in the safe state, the last frame's ground found; the user's
    stop (raised on the capture thread) is exit 130 with every line written."""
    script = [frameset(f, 1000.0 * f.t, 1000.0 * f.t) for f in floor[:4]]
    script += [Unplug("Frame didn't arrive within 2000", absent_for=1)]
    script += [frameset(f, 1000.0 * f.t, 1000.0 * f.t) for f in floor[4:8]]
    monkeypatch.setitem(sys.modules, "pyrealsense2", FakeRealSense(script, floor[0].intrinsics, floor[0].depth_scale))
    out = tmp_path / "live.jsonl"
    assert main(["run", "realsense", "--out", str(out), "--device", "cpu", "-q"]) == 130
    results = _lines(out)
    _assert_live_results(results, 10)   # 8 frames and 2 stand-ins (at once, and after the failed attempt)
    assert all(b["t"] > a["t"] for a, b in zip(results, results[1:]))
    for r in results:
        assert "capture_to_result" in r["timing_ms"]
        if r["index"] in (4, 5):
            assert r["faults"] == ["camera_disconnected"] and r["path"]["decision"] == "stop"
            assert r["ground"]["detected"] is False and all(not o["visible"] for o in r["obstacles"])
        else:
            assert "faults" not in r
    assert results[-1]["ground"]["detected"]
