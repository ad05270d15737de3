"""Per-frame sensor faults: what a working sensor can produce now and then, told apart from broken input.

A fault is this frame's, not the run's: the frame's result lists it (``faults``), perception puts
the frame in the safe state (no ground, no obstacles, decision ``stop``) and the run goes on; the next
good frame recovers. Broken input (missing or truncated files, unreadable meta, wrong image sizes,
bad intrinsics, an accelerometer entry that is not three numbers, a finite quaternion that is not
of unit length) stays the SPEC's one-line error,
exit code 2. SAFETY.md has the table of both.

Codes:

- ``accel_nonfinite``: an accelerometer sample with NaN or infinity (set by ``Frame``; the sample is dropped).
- ``accel_zero``: an all-zero sample, what an IMU that has not started reports (set by ``Frame``).
- ``accel_implausible``: a sample whose magnitude is far from 1 g (``SensorFaultConfig``).
- ``depth_empty``: too few pixels with depth inside the range for any plane (a covered, saturated
  or blinded camera; all-zero depth).
- ``pose_lost``: a pose tracker's sample with NaN or infinity, or an all-zero quaternion: the tracker
  had no pose (set by the source through ``pose_reading``; the pose is dropped).
- ``color_missing``: no colour in a frame of a source that gave colour before: the appearance cue
  would silently go (an obstacle the colour of nothing else but shaped like the floor reads as noise).
- ``camera_disconnected``: no frame at all: the live camera stopped delivering (unplugged, USB reset) and
  its source is reconnecting. The source stands in an empty frame for the outage
  (``disconnected_frame``), so the results keep one line per report with its index and time.
"""

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .frame import Frame, Intrinsics

STANDARD_GRAVITY = 9.80665
"""[m/s^2]"""


@dataclass(frozen=True, kw_only=True)
class SensorFaultConfig:
    """When a frame's sensor data is a fault rather than a reading."""

    accel_min_g: float = 0.2
    """An accelerometer magnitude below this many g is implausible (a dead axis, a free fall): the
    walk's own accelerations at the hip take about 0.2 g off gravity at most (0.76 g seen handheld,
    TUM fr1/rpy; 0.83 g in the simulator)."""
    accel_max_g: float = 4.0
    """... and above this many g (a knock on the camera, a saturated axis); heel strikes reach 2.5 g
    at the simulated hip, so a bound near 1 g would stop the walk at every step."""
    min_depth_fraction: float = 0.01
    """A frame with fewer of its pixels holding depth inside ``max_range_m`` is empty."""

    def __post_init__(self):
        if not 0.0 <= self.accel_min_g < 1.0 < self.accel_max_g:
            raise ConfigError(f"faults: expected 0 <= accel_min_g < 1 < accel_max_g, got {self!r}")
        if not 0.0 <= self.min_depth_fraction < 1.0:
            raise ConfigError(f"faults.min_depth_fraction: expected 0..1, got {self.min_depth_fraction}")


def sensor_faults(frame: Frame, config: SensorFaultConfig, max_range_m: float, color_expected: bool) -> list[str]:
    """The fault codes of ``frame`` (its own ``faults`` first), in the order of the module's list.

    Args:
        frame: The frame; its depth is read on the host before it is uploaded.
        config: Fault thresholds.
        max_range_m: Depth beyond this is invalid [m] (``PerceptionConfig.max_range_m``).
        color_expected: The source gave colour in an earlier frame.
    """
    faults = list(frame.faults)
    if "camera_disconnected" in faults:
        return faults   # a stand-in, not a reading: its empty depth is no second fault
    if frame.accel is not None:
        g = float(np.linalg.norm(frame.accel)) / STANDARD_GRAVITY
        if not config.accel_min_g <= g <= config.accel_max_g:
            faults.append("accel_implausible")
    # the pixels with a reading (not 0) less those beyond the range, in whole sensor units: two passes over
    # the frame, compared as uint16, take 40 % of the time of the two masks and their product (OpenCV's
    # counts, fast alone, came out slower within a frame)
    max_units = math.floor(min(max_range_m / frame.depth_scale, np.iinfo(np.uint16).max))
    valid = np.count_nonzero(frame.depth) - np.count_nonzero(frame.depth > max_units)
    if valid < config.min_depth_fraction * frame.depth.size:
        faults.append("depth_empty")
    if color_expected and frame.color is None:
        faults.append("color_missing")
    return faults


def disconnected_frame(index: int, t: float, intrinsics: Intrinsics, depth_scale: float, why: str) -> Frame:
    """The frame a live source gives while its camera is gone: no depth, colour, accelerometer or pose, and
    the fault ``camera_disconnected``, so that perception reports the safe state at ``t`` [s, the source's
    clock] and the tracker keeps its tracks as over any faulted frame.

    Args:
        index: The frame number the source gives it (sources keep counting through an outage).
        t: When the source reported the outage [s].
        intrinsics: The camera's last intrinsics (the image size of the empty depth).
        depth_scale: The camera's last depth scale [m per unit].
        why: What the camera's SDK said, kept in ``extras["camera_disconnected"]``.
    """
    return Frame(index=index, t=t, depth=np.zeros((intrinsics.height, intrinsics.width), np.uint16),
                 depth_scale=depth_scale, intrinsics=intrinsics, faults=("camera_disconnected",),
                 extras={"camera_disconnected": why})
