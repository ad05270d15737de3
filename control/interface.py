"""The exoskeleton as the controller sees it: a small typed protocol a vendor SDK implements.

To plug in an exoskeleton, write a class with the methods of ``ExoInterface`` (no base class needed:
it is a ``typing.Protocol``) that talks to the vendor's SDK:

* ``read_joints`` returns the four joint angles and rates in ``JOINT_NAMES`` order (left hip, left
  knee, right hip, right knee), hip flexion and knee flexion positive, radians, plus the SDK's fault
  text if it reports one;
* ``read_imu`` returns the trunk's yaw, pitch and roll (rad) and an IMU fault text if any;
* ``send_torques`` (torque-controlled joints, ``JointPID``'s output) or ``send_joint_targets`` (a
  vendor position loop) commands the joints; an SDK that only has one raises ``NotImplementedError``
  in the other;
* ``poll_step_events`` returns the heel strikes since the last call, each a ``StepEvent`` with the
  executed step length and, where the SDK's joint angles at the heel strikes allow, the hip's
  forward travel (``hip_advance_m``): leg odometry in the tracker reads these.

Nothing in the planner or the state machine knows which implementation it drives.
"""

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True, kw_only=True)
class StepEvent:
    """One heel strike: which leg stepped and how far (the tracker's leg odometry reads these)."""

    t: float
    """Time of the heel strike [s, the exoskeleton's clock]."""
    leg: str  # "left"|"right"
    """The leg that stepped: "left" or "right"."""
    step_length_m: float
    """Executed step length, ankle to ankle along the walking direction [m]."""
    heading_rad: float | None  # IMU yaw, None if unknown
    """IMU yaw at the heel strike [rad], None if unknown."""
    hip_advance_m: float | None = None
    """The hip's forward travel since the previous heel strike [m], from the joint angles at the two heel
    strikes: the stance ankle's distance ahead of the hip before the step minus after it. None when the
    interface cannot tell. This, not ``step_length_m``, is how far the hips (and the camera) moved: the
    two differ whenever consecutive steps have different mu."""


@dataclass(frozen=True, kw_only=True)
class JointReading:
    """The joints at one instant."""

    t: float
    """Time of the reading [s]."""
    angles_rad: np.ndarray
    """Joint angles [rad], shape (4,) in ``JOINT_NAMES`` order: hip flexion, knee flexion."""
    rates_rad_s: np.ndarray
    """Joint rates [rad/s], shape (4,)."""
    fault: str | None = None
    """The SDK's joint or actuator fault, None when healthy."""


@dataclass(frozen=True, kw_only=True)
class ImuReading:
    """The trunk IMU at one instant."""

    t: float
    """Time of the reading [s]."""
    yaw_rad: float
    """Heading about the vertical [rad]."""
    pitch_rad: float
    """Forward lean [rad]."""
    roll_rad: float
    """Sideways lean [rad]."""
    fault: str | None = None
    """The IMU's fault, None when healthy."""


@runtime_checkable
class ExoInterface(Protocol):
    """What the gait controller needs from an exoskeleton (see the module docstring)."""

    def read_joints(self) -> JointReading:
        """The newest joint angles and rates."""
        ...

    def read_imu(self) -> ImuReading:
        """The newest IMU attitude."""
        ...

    def send_torques(self, torques_nm: np.ndarray) -> None:
        """Command joint torques [N·m], shape (4,) in ``JOINT_NAMES`` order."""
        ...

    def send_joint_targets(self, angles_rad: np.ndarray, rates_rad_s: np.ndarray) -> None:
        """Command joint angle [rad] and rate [rad/s] targets, each shape (4,), to the vendor's own loop."""
        ...

    def poll_step_events(self) -> tuple[StepEvent, ...]:
        """Heel strikes since the last call, oldest first."""
        ...
