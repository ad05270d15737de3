"""The live runtime loop: capture on its own thread, perception on the newest frame, results to subscribers.

A live camera does not wait for perception. ``FrameRuntime`` reads the source on a capture thread and hands
each frame over through a slot that holds one frame: a frame that arrives while the previous one still
waits replaces it, and the replaced one is counted as dropped, never processed later. The processing thread
(the caller's) always takes the newest frame, runs the step (perception, then the tracker) on it, adds
``timing_ms["queued"]`` and ``timing_ms["capture_to_result"]`` (SPEC section 3, extended) and publishes a
``LiveResult`` to every subscriber, in frame order.

Each frame keeps what the source attached to it when it arrived (its accelerometer sample and pose, matched
to that frame by the source), so a dropped frame's readings never reach a later frame. ``pace=True`` plays
a recorded source at the rate of its frame time stamps (``exocross run --realtime``), so slow processing
drops frames as it would with a camera; a live camera is its own clock and is not paced.
"""

import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

from .frame import Frame
from .results import PerceptionResult

JOIN_TIMEOUT_S = 5.0
"""How long shutdown waits for the capture thread [s]: longer than a RealSense read may block (2 s)."""


@dataclass(frozen=True, kw_only=True, eq=False)
class LiveResult:
    """One processed frame as the runtime publishes it."""

    result: PerceptionResult
    """The step's result, ``timing_ms`` with ``queued`` and ``capture_to_result`` added [ms]."""
    frame: Frame
    """The frame it was computed from, with the accelerometer sample and pose the source gave it."""
    dropped_frames: int
    """Frames that arrived after the previous published one and before this one, never processed."""
    arrived_s: float
    """When the capture thread received the frame from the source, on the runtime's clock [s]."""
    published_s: float
    """When the result was handed to the subscribers, on the runtime's clock [s]."""

    def to_json(self) -> dict:
        """The SPEC section 3 object with the extension ``dropped_frames`` (written before ``timing_ms``)."""
        entry = self.result.to_json()
        timing = entry.pop("timing_ms")
        entry["dropped_frames"] = self.dropped_frames
        entry["timing_ms"] = timing
        return entry


def paced_frames(frames: Iterable[Frame], *, wait: Callable[[float], bool],
                 clock: Callable[[], float] = time.perf_counter) -> Iterator[Frame]:
    """``frames`` released at the rate of their time stamps, as a camera would deliver them.

    Frame k is released ``t_k - t_0`` after the first, on ``clock``. A frame the source itself gives late
    (slow to read or render) is released at once and the frames after it keep their recorded spacing from
    it: a stall of the source, not a burst of frames to catch up.

    Args:
        frames: The recorded frames, in time order.
        wait: Waits up to the given time [s]; True means stop (``threading.Event.wait`` of the stop event).
        clock: Host time [s].
    """
    anchor = None   # (frame time, host time) that later frames are due relative to
    for frame in frames:
        now = clock()
        if anchor is None:
            anchor = (frame.t, now)
        due = anchor[1] + (frame.t - anchor[0])
        if due > now:
            if wait(due - now):
                return
        else:
            anchor = (frame.t, now)
        yield frame


class _NewestFrame:
    """The hand-off from the capture thread: one frame at most, a newer one replaces (drops) it."""

    def __init__(self):
        self._changed = threading.Condition()
        self._frame: Frame | None = None
        self._arrived_s = 0.0
        self._dropped = 0
        self._ended = False
        self._error: BaseException | None = None

    def put(self, frame: Frame, arrived_s: float) -> None:
        with self._changed:
            if self._frame is not None:
                self._dropped += 1
            self._frame, self._arrived_s = frame, arrived_s
            self._changed.notify()

    def finish(self, error: BaseException | None) -> None:
        """No frame comes after this one; ``error`` is why, None at the source's end."""
        with self._changed:
            self._ended, self._error = True, error
            self._changed.notify()

    def take(self) -> tuple[Frame, float, int] | None:
        """The newest frame, its arrival time [s] and the frames dropped since the last take; None once the
        source has ended. A frame that came before the source failed is given first, then its error raised."""
        with self._changed:
            while self._frame is None and not self._ended:
                self._changed.wait()
            if self._frame is not None:
                taken = (self._frame, self._arrived_s, self._dropped)
                self._frame, self._dropped = None, 0
                return taken
            if self._error is not None:
                raise self._error
            return None


def report_subscriber_error(callback: Callable, live: LiveResult, error: Exception) -> None:
    """The default report of a subscriber that raised: one line on standard error."""
    name = getattr(callback, "__qualname__", repr(callback))
    print(f"exocross: warning: frame {live.frame.index}: subscriber {name} raised "
          f"{type(error).__name__}: {error}; the loop goes on", file=sys.stderr)


class FrameRuntime:
    """The live loop: ``source`` read on a capture thread, ``step`` run on the newest frame.

    Use it as a context manager (leaving it stops and joins the capture thread) and iterate ``results()``
    on the processing thread, or call ``run()`` when the subscribers are all there is. The caller opens and
    closes the source itself, after the runtime.

    Args:
        source: Any iterable of ``Frame`` (a source of ``open_source``).
        step: Frame to result: ``Perception.process`` and the tracker's ``update`` (``perceive``).
        pace: Release the frames at the rate of their time stamps (``paced_frames``): for recorded sources.
        clock: Host time [s] of arrivals, publications and pacing.
        on_subscriber_error: Told of every subscriber that raised (callback, result, error); the loop goes
            on. Default: ``report_subscriber_error``.
    """

    def __init__(self, source: Iterable[Frame], step: Callable[[Frame], PerceptionResult], *, pace: bool = False,
                 clock: Callable[[], float] = time.perf_counter,
                 on_subscriber_error: Callable[[Callable, LiveResult, Exception], None] = report_subscriber_error):
        self.source = source
        self.step = step
        self.pace = pace
        self.clock = clock
        self.on_subscriber_error = on_subscriber_error
        self.processing_lock = threading.Lock()
        """Held while ``step`` runs: another thread that asks the tracker (``Tracker.query``,
        ``Tracker.add_step``) takes it, so it never sees a tracker half way through a frame."""
        self.captured_count = 0
        """Frames the source gave."""
        self.processed_count = 0
        """Frames processed and published."""
        self.dropped_count = 0
        """Frames replaced by a newer one before processing could take them."""
        self.subscriber_error_count = 0
        """Subscriber calls that raised."""
        self._subscribers: list[Callable[[LiveResult], None]] = []
        self._slot = _NewestFrame()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def subscribe(self, callback: Callable[[LiveResult], None]) -> None:
        """Call ``callback(live_result)`` with every result, in frame order, on the processing thread: it
        should be quick (hand the result on), since the next frame waits for it."""
        self._subscribers.append(callback)

    def results(self) -> Iterator[LiveResult]:
        """Start the capture thread and yield each result after its subscribers had it, until the source
        ends; the source's error (a camera that failed, a broken file) is raised here, after the frame that
        arrived before it. Ending the iteration early stops the capture."""
        if self._thread is not None:
            raise RuntimeError("FrameRuntime.results: the runtime runs once")
        self._thread = threading.Thread(target=self._capture, name="exocross-capture", daemon=True)
        self._thread.start()
        try:
            while (taken := self._slot.take()) is not None:
                frame, arrived_s, dropped = taken
                started_s = self.clock()
                with self.processing_lock:
                    result = self.step(frame)
                published_s = self.clock()
                result.timing_ms["queued"] = (started_s - arrived_s) * 1000.0
                result.timing_ms["capture_to_result"] = (published_s - arrived_s) * 1000.0
                live = LiveResult(result=result, frame=frame, dropped_frames=dropped, arrived_s=arrived_s,
                                  published_s=published_s)
                self.processed_count += 1
                self.dropped_count += dropped
                self._publish(live)
                yield live
        finally:
            self.close()

    def run(self) -> int:
        """Process the source to its end for the subscribers; returns the number of frames processed."""
        for _ in self.results():
            pass
        return self.processed_count

    def close(self) -> None:
        """Stop the capture thread and wait for it (``JOIN_TIMEOUT_S``); safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(JOIN_TIMEOUT_S)

    @property
    def capturing(self) -> bool:
        """The capture thread is running."""
        return self._thread is not None and self._thread.is_alive()

    def _publish(self, live: LiveResult) -> None:
        for callback in self._subscribers:
            try:
                callback(live)
            except Exception as exc:   # a subscriber's bug must not stop perception for the others
                self.subscriber_error_count += 1
                self.on_subscriber_error(callback, live, exc)

    def _capture(self) -> None:
        source_frames = iter(self.source)
        frames = paced_frames(source_frames, wait=self._stop.wait, clock=self.clock) if self.pace else source_frames
        error = None
        try:
            try:
                for frame in frames:
                    if self._stop.is_set():
                        break
                    self.captured_count += 1
                    self._slot.put(frame, self.clock())
            finally:
                # generator sources (recordings) close their files here, on the thread that read them
                for iterator in (frames, source_frames):
                    close = getattr(iterator, "close", None)
                    if close is not None:
                        close()
        except BaseException as exc:   # KeyboardInterrupt too: the processing thread re-raises it
            error = exc
        finally:
            self._slot.finish(error)


def perceive(perception, tracker=None) -> Callable[[Frame], PerceptionResult]:
    """The step of ``FrameRuntime``: ``perception.process`` (a ``Perception``), then ``tracker.update``
    (a ``Tracker``) when one is given."""
    if tracker is None:
        return perception.process

    def perceive_and_track(frame: Frame) -> PerceptionResult:
        return tracker.update(perception.process(frame), frame)

    return perceive_and_track
