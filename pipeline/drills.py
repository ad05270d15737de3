"""Fault drills: live faults played into any frame source on a schedule, for tests and for rehearsing
what the controller does (SAFETY.md, "Live faults").

``DrillSource`` wraps a source (anything iterable over ``Frame``; a context manager is entered with it) and,
while a ``Drill`` covers a frame, changes it as the fault would reach perception from a live RealSense
camera:

- ``drop``: the frame never comes (USB bandwidth, a busy host). Nothing is reported; the step query ages.
- ``disconnect``: the camera is unplugged. What the live source gives then (``pipeline/realsense.py``): a
  ``camera_disconnected`` stand-in (``faults.disconnected_frame``) at the first frame of the outage and
  then after each failed reconnect attempt (``realsense.RECONNECT_DELAYS_S``: 0.1 s, then twice the
  previous delay, at most 2 s); every other frame of the outage never comes. The real source notices the
  unplug only when its read times out (up to 2 s); the drill reports it at once.
- ``imu_stall``: the IMU stops sampling while depth goes on. The live source then gives ``accel`` None (a
  sample older than ``realsense.ACCEL_TIMEOUT_S`` is not used), which is what this drill does.
- ``imu_freeze``: the last accelerometer sample repeated, as a source that holds its last reading would
  give it (a recording made that way, or the live source before it aged its samples). Perception cannot
  tell a frozen sample from a still camera; this drill is there to show what that costs.
- ``pose_loss``: the pose tracker (T265, motion capture) stops answering: ``pose`` None.

A drill covers frames by index (``first <= index < end``) or by time (``first <= t < end`` [s]).
"""

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace

from .errors import ConfigError
from .faults import disconnected_frame
from .frame import Frame
from .realsense import RECONNECT_DELAYS_S

DRILL_KINDS = ("drop", "disconnect", "imu_stall", "imu_freeze", "pose_loss")


@dataclass(frozen=True, kw_only=True)
class Drill:
    """One fault over a span of frames."""

    kind: str
    """One of ``DRILL_KINDS``."""
    first: float
    """The first frame covered: an index, or a time [s] with ``by="t"``."""
    end: float
    """The first frame after the span (an index, or a time [s])."""
    by: str = "index"
    """"index": the span counts frame indices of the wrapped source; "t": frame times [s]."""

    def __post_init__(self):
        if self.kind not in DRILL_KINDS:
            raise ConfigError(f"drill: kind must be one of {DRILL_KINDS}, got {self.kind!r}")
        if self.by not in ("index", "t"):
            raise ConfigError(f"drill: by must be 'index' or 't', got {self.by!r}")
        if not self.first <= self.end:
            raise ConfigError(f"drill: expected first <= end, got {self.first} > {self.end}")

    def covers(self, frame: Frame) -> bool:
        """The frame lies in the span."""
        at = frame.index if self.by == "index" else frame.t
        return self.first <= at < self.end


class DrillSource:
    """``source`` with ``drills`` played into it (the module docstring says how each kind looks).

    Args:
        source: The frames to change: a source of ``open_source`` or any iterable of ``Frame``.
        drills: The faults; where spans overlap, every kind that covers a frame applies.
        reconnect_delays_s: First and longest delay between the live source's reconnect attempts [s]
            (``disconnect``: when its stand-ins are reported).
    """

    def __init__(self, source: Iterable[Frame], drills: Iterable[Drill], *,
                 reconnect_delays_s: tuple[float, float] = RECONNECT_DELAYS_S):
        self.source = source
        self.drills = tuple(drills)
        self.reconnect_delays_s = reconnect_delays_s
        self.frame_count = None   # the drills change how many frames come

    def __enter__(self):
        if hasattr(self.source, "__enter__"):
            self.source.__enter__()
        return self

    def __exit__(self, *exc):
        if hasattr(self.source, "__exit__"):
            return self.source.__exit__(*exc)
        return False

    def __iter__(self) -> Iterator[Frame]:
        held_accel = None   # the last sample before a freeze, repeated through it
        next_report_t = None   # disconnect: when the next stand-in is due [s], None while connected
        delay = 0.0
        for frame in self.source:
            kinds = {d.kind for d in self.drills if d.covers(frame)}
            if "disconnect" in kinds:
                if next_report_t is None:
                    next_report_t, delay = frame.t, self.reconnect_delays_s[0]
                if frame.t >= next_report_t:
                    yield disconnected_frame(frame.index, frame.t, frame.intrinsics, frame.depth_scale,
                                             "drill: camera unplugged")
                    next_report_t, delay = next_report_t + delay, min(2.0 * delay, self.reconnect_delays_s[1])
                continue
            next_report_t = None
            if "drop" in kinds:
                continue
            changes = {}
            if "imu_stall" in kinds:
                changes["accel"] = None
            elif "imu_freeze" in kinds:
                changes["accel"] = held_accel
            if "pose_loss" in kinds:
                changes["pose"] = None
            if "imu_freeze" not in kinds:
                held_accel = frame.accel
            yield replace(frame, **changes) if changes else frame
