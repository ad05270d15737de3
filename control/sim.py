"""A simulated exoskeleton on a test stand, for tests and for trying the controller without hardware.

The pelvis is fixed and both legs hang from it; each leg is the two-link model of ``dynamics``
(thigh; shank with the foot), integrated with semi-implicit Euler under the commanded torques. There
is no ground: a step counts as done (one ``StepEvent``) when the leg that was behind has come ahead of
the other and every joint has stayed below 0.03 rad/s for 0.1 s; its length is the ankle-to-ankle
distance from the joint angles (eq. 3 on the measured pose), its hip advance the stance ankle's
distance ahead of the hip at the previous heel strike (or at the start) less that at this one.
Faults and the IMU's heading are set by the test. The MuJoCo simulator of a later issue implements
the same protocol with a ground and a body.
"""

import numpy as np

from .config import LegConfig
from .dynamics import bias_torques, gravity_torques, mass_matrix
from .interface import ImuReading, JointReading, StepEvent
from .joint_pid import JOINT_COUNT, leg_slice
from .kinematics import ankle_ahead_of_hip

_SETTLED_RATE_RAD_S = 0.03
_SETTLED_FOR_S = 0.1  # the spline's own slow end must not count as settled


class ExoInterfaceSim:
    """``ExoInterface`` on a simulated test stand.

    Args:
        leg: The plant's true leg (it may differ from the controller's model, as a real one does).
        angles_rad: Initial joint angles [rad], shape (4,).
        time_step_s: Integration step [s].
        position_gains: (stiffness [N·m/rad], damping [N·m·s/rad]) of the emulated vendor position loop
            behind ``send_joint_targets``.
    """

    def __init__(self, leg: LegConfig, angles_rad: np.ndarray, *, time_step_s: float = 0.001,
                 position_gains: tuple[float, float] = (600.0, 40.0)):
        self.leg = leg
        self.time_step_s = time_step_s
        self.position_gains = position_gains
        self.t = 0.0
        self.q = np.array(angles_rad, dtype=float)
        self.qd = np.zeros(JOINT_COUNT)
        self.torques_nm = np.zeros(JOINT_COUNT)
        self.targets: tuple[np.ndarray, np.ndarray] | None = None
        self.yaw_rad = 0.0
        self.joint_fault: str | None = None
        self.imu_fault: str | None = None
        self.events: list[StepEvent] = []
        self.leading_side = self._side_ahead()
        self._strike_ankles = self._ankles()  # at the previous heel strike: the start counts as one
        self._settled_s = 0.0

    def read_joints(self) -> JointReading:
        return JointReading(t=self.t, angles_rad=self.q.copy(), rates_rad_s=self.qd.copy(), fault=self.joint_fault)

    def read_imu(self) -> ImuReading:
        return ImuReading(t=self.t, yaw_rad=self.yaw_rad, pitch_rad=0.0, roll_rad=0.0, fault=self.imu_fault)

    def send_torques(self, torques_nm: np.ndarray) -> None:
        self.torques_nm = np.array(torques_nm, dtype=float)
        self.targets = None

    def send_joint_targets(self, angles_rad: np.ndarray, rates_rad_s: np.ndarray) -> None:
        self.targets = (np.array(angles_rad, dtype=float), np.array(rates_rad_s, dtype=float))

    def poll_step_events(self) -> tuple[StepEvent, ...]:
        events, self.events = tuple(self.events), []
        return events

    def advance(self, duration_s: float) -> None:
        """Integrate the legs for ``duration_s`` [s] under the last command."""
        for _ in range(max(1, round(duration_s / self.time_step_s))):
            torques = self.torques_nm if self.targets is None else self._position_loop()
            for side in ("left", "right"):
                joints = leg_slice(side)
                bias = bias_torques(self.q[joints], self.qd[joints], self.leg)
                acceleration = np.linalg.solve(mass_matrix(self.q[joints], self.leg), torques[joints] - bias)
                self.qd[joints] += acceleration * self.time_step_s
            self.q += self.qd * self.time_step_s
            self.t += self.time_step_s
            self._detect_step()

    def _position_loop(self) -> np.ndarray:
        stiffness, damping = self.position_gains
        angles, rates = self.targets
        gravity = np.concatenate([gravity_torques(self.q[leg_slice(s)], self.leg) for s in ("left", "right")])
        return gravity + stiffness * (angles - self.q) + damping * (rates - self.qd)

    def _ankles(self) -> dict:
        return {side: float(ankle_ahead_of_hip(self.q[leg_slice(side)][0], self.q[leg_slice(side)][1], self.leg))
                for side in ("left", "right")}

    def _side_ahead(self) -> str:
        ankles = self._ankles()
        return "left" if ankles["left"] >= ankles["right"] else "right"

    def _detect_step(self) -> None:
        self._settled_s = self._settled_s + self.time_step_s if np.all(np.abs(self.qd) < _SETTLED_RATE_RAD_S) else 0.0
        if self._settled_s < _SETTLED_FOR_S:
            return
        ahead = self._side_ahead()
        if ahead != self.leading_side:
            ankles, stance = self._ankles(), self.leading_side
            self.events.append(StepEvent(t=self.t, leg=ahead, step_length_m=ankles[ahead] - ankles[stance],
                                         heading_rad=None if self.imu_fault else self.yaw_rad,
                                         hip_advance_m=self._strike_ankles[stance] - ankles[stance]))
            self.leading_side, self._strike_ankles = ahead, ankles
