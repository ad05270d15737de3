"""Joint tracking for hip and knee of both legs: PID plus gravity compensation, saturated, anti-windup."""

from dataclasses import dataclass, field

import numpy as np

from .config import JointControlConfig, JointLimits, LegConfig
from .dynamics import gravity_torques

JOINT_NAMES = ("left_hip", "left_knee", "right_hip", "right_knee")
"""Order of every joint array in ``control/``: shape (4,) = (left hip, left knee, right hip, right knee)."""
JOINT_COUNT = len(JOINT_NAMES)


def leg_slice(side: str) -> slice:
    """The (hip, knee) entries of ``side`` ("left" or "right") in a joint array of shape (4,)."""
    return slice(0, 2) if side == "left" else slice(2, 4)


class JointPID:
    """tau = clip(g_model(q) + s Kp e + Ki integral(s e) + Kd de/dt, -tau_max, tau_max), e = q_ref - q.

    ``g_model`` is the leg model's gravity torque at the measured pose (``dynamics.gravity_torques``
    with ``LegConfig``, both legs hanging from the hip: the swing-phase load). ``s`` scales the
    stiffness per joint (1 for the affected leg, ``abled_assist_gain`` or 0 for the abled leg); the
    damping stays, so a softly assisted leg is still well damped. The integrand is the scaled error,
    so a leg driven with s = 0 stores no integral, and when s changes (a hold after an assisted step)
    the integral's torque carries on unchanged instead of jumping by the ratio of the scales. Anti-
    windup: the error is integrated only while the output is unsaturated or the error drives it back
    from the limit, and the integral term is clamped to ``integral_limit_nm``. A reading that is not
    finite gets ``safe_torques`` and is never integrated.
    """

    @dataclass
    class State:
        """What the controller remembers between calls."""

        integral: np.ndarray = field(default_factory=lambda: np.zeros(JOINT_COUNT))
        """Integrated scaled joint error [rad·s], shape (4,)."""
        last_finite_angles: np.ndarray | None = None
        """The newest finite angle reading [rad], shape (4,): where ``safe_torques`` compensates gravity
        when the current reading is not finite. Kept by ``reset``: it is a measurement, not a gain state."""

        def reset(self, mask: np.ndarray | None = None) -> None:
            """Zero the integral, for the joints where ``mask`` (shape (4,), bool) is True or for all."""
            if mask is None:
                self.integral[:] = 0.0
                return
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != (JOINT_COUNT,):
                raise ValueError(f"JointPID.State.reset: expected a mask of shape (4,), got {mask.shape}")
            self.integral[mask] = 0.0

    def __init__(self, config: JointControlConfig, limits: JointLimits, leg: LegConfig):
        self.config = config
        self.limits = limits
        self.leg = leg
        self.kp = np.tile(config.kp_nm_per_rad, 2)
        self.ki = np.tile(config.ki_nm_per_rad_s, 2)
        self.kd = np.tile(config.kd_nm_s_per_rad, 2)
        self.torque_limit = np.tile([limits.hip_torque_max_nm, limits.knee_torque_max_nm], 2)
        self.state = JointPID.State()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """The model's gravity torques for both legs [N·m], shape (4,)."""
        return np.concatenate([gravity_torques(q[leg_slice(side)], self.leg) for side in ("left", "right")])

    def torques(self, q_ref: np.ndarray, qd_ref: np.ndarray, q: np.ndarray, qd: np.ndarray, *,
                dt_s: float | None = None, feedback_scale: np.ndarray | None = None) -> np.ndarray:
        """One control period: the joint torques to send.

        Args:
            q_ref: Wanted joint angles [rad], shape (4,) in ``JOINT_NAMES`` order.
            qd_ref: Wanted joint rates [rad/s], shape (4,).
            q: Measured joint angles [rad], shape (4,).
            qd: Measured joint rates [rad/s], shape (4,).
            dt_s: Time since the last call [s]; ``config.control_period_s`` when None.
            feedback_scale: Per-joint factor on the P term and on the error integrated, shape (4,); ones
                when None.

        Returns:
            Saturated torques [N·m], shape (4,), newly allocated; ``safe_torques`` when the reading is
            not finite or not of shape (4,).
        """
        dt_s = self.config.control_period_s if dt_s is None else dt_s
        scale = np.ones(JOINT_COUNT) if feedback_scale is None else np.asarray(feedback_scale, dtype=float)
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        if not _finite_joints(q, qd):
            return self.safe_torques(q, qd)
        self.state.last_finite_angles = q.copy()
        error = np.asarray(q_ref, dtype=float) - q
        integral_torque = np.clip(self.ki * self.state.integral, -self.config.integral_limit_nm,
                                  self.config.integral_limit_nm)
        wanted = self.gravity(q) + scale * self.kp * error + integral_torque + self.kd * (np.asarray(qd_ref) - qd)
        saturated = np.abs(wanted) >= self.torque_limit
        winding_up = saturated & (np.sign(error) == np.sign(wanted))
        self.state.integral += np.where(winding_up, 0.0, scale * error * dt_s)
        # Keep the stored integral where its torque is clamped, so it unwinds at once when the error turns.
        limit = np.divide(self.config.integral_limit_nm, self.ki, out=np.full(JOINT_COUNT, np.inf), where=self.ki > 0)
        self.state.integral = np.clip(self.state.integral, -limit, limit)
        return np.clip(wanted, -self.torque_limit, self.torque_limit)

    def safe_torques(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """What to send when tracking must not go on (a fault, a reading that is not finite): gravity
        compensation and damping, no stiffness, so the leg neither falls nor is driven anywhere.

        Gravity is compensated at ``q`` when it is finite, else at the newest finite reading; with none
        ever, nothing is known about the pose and the torques are zero (the vendor's own fault stop has
        to act). Damping uses ``qd`` only where it is finite: an old rate would be a constant push, not
        damping.

        Returns:
            Saturated torques [N·m], shape (4,), newly allocated.
        """
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        angles_ok = q.shape == (JOINT_COUNT,) and bool(np.isfinite(q).all())
        angles = q if angles_ok else self.state.last_finite_angles
        if angles is None:
            return np.zeros(JOINT_COUNT)
        rates = qd if qd.shape == (JOINT_COUNT,) else np.zeros(JOINT_COUNT)
        torques = self.gravity(angles) - self.kd * np.where(np.isfinite(rates), rates, 0.0)
        return np.clip(torques, -self.torque_limit, self.torque_limit)


def _finite_joints(q: np.ndarray, qd: np.ndarray) -> bool:
    """Angles and rates both of shape (4,) and finite."""
    shapes = q.shape == (JOINT_COUNT,) and qd.shape == (JOINT_COUNT,)
    return shapes and bool(np.isfinite(q).all() and np.isfinite(qd).all())
