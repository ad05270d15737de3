"""The user's abled leg: the muscles that move it, which the simulated exoskeleton lacks.

On hardware the user walks and the exoskeleton only assists the abled leg (``CrossingConfig.abled_mode``);
in simulation something has to take the user's place. Here the user's muscles track the step the
controller planned for that leg, as a cue-following user would, with a PD of their own, and miss the
planned length by a random amount each step (``AbledLegConfig.step_error_sd_m``), which is what the
planner's ``abled_step_error_m`` allows for, and follow the step's ``landing`` (a stance knee that yields
until a hovering heel lands). The exoskeleton's gravity compensation stays in place, so the muscles
only add the PD.
"""

from dataclasses import dataclass

import numpy as np

from exocross.control import ExoConfig
from exocross.control.controller import StepCommand
from exocross.control.joint_pid import leg_slice

from .errors import SimConfigError


@dataclass(frozen=True, kw_only=True)
class AbledLegConfig:
    """How the simulated user moves the abled leg."""

    stiffness_nm_per_rad: tuple[float, float] = (1400.0, 840.0)
    """The muscles' stiffness about the planned angles (hip, knee) [N·m/rad]: with the default assist
    (30 % of the exoskeleton's gains) the leg is held as stiffly as the affected one."""
    damping_nm_s_per_rad: tuple[float, float] = (60.0, 25.0)
    """The muscles' damping about the planned rates (hip, knee) [N·m·s/rad]."""
    step_error_sd_m: float = 0.02
    """Standard deviation of the user's miss of each planned abled step, ankle to ankle [m]."""

    def __post_init__(self):
        if (len(self.stiffness_nm_per_rad) != 2 or len(self.damping_nm_s_per_rad) != 2
                or min(self.stiffness_nm_per_rad + self.damping_nm_s_per_rad) < 0.0 or self.step_error_sd_m < 0.0):
            raise SimConfigError(f"abled leg: expected two gains >= 0 each and step_error_sd_m >= 0, got {self!r}")


class AbledLeg:
    """The user's torques on the abled hip and knee, step by step.

    Args:
        exo: The controller's settings (which side is abled, the leg lengths).
        config: The user's settings.
        rng: Draws each step's miss.
    """

    def __init__(self, exo: ExoConfig, config: AbledLegConfig, rng: np.random.Generator):
        self.exo, self.config, self.rng = exo, config, rng
        self.joints = leg_slice(exo.crossing.abled_side)
        self.command: StepCommand | None = None
        self.hip_miss_rad = 0.0
        self.step_miss_m = 0.0

    def begin(self, command: StepCommand) -> None:
        """A new step: when the abled leg swings, draw how far the user misses its planned length."""
        self.command = command
        self.step_miss_m = 0.0
        if command.side == self.exo.crossing.abled_side:
            self.step_miss_m = float(self.rng.normal(0.0, self.config.step_error_sd_m))
        leg = self.exo.leg
        # near upright a change of hip angle moves the ankle by the leg's length per radian
        self.hip_miss_rad = self.step_miss_m / (leg.thigh_length_m + leg.shank_length_m)

    def torques(self, t_s: float, angles_rad: np.ndarray, rates_rad_s: np.ndarray) -> np.ndarray:
        """Joint torques of the user's muscles [N·m], shape (4,) in ``JOINT_NAMES`` order (zero on the
        affected leg), ``t_s`` into the current step."""
        torques = np.zeros(4)
        if self.command is None:
            return torques
        trajectory = self.command.trajectory
        # with the landing: the user, too, sinks onto a heel that hovers (else the muscles would hold the
        # stance knee against it)
        q_ref, qd_ref = self.command.reference(t_s)
        progress = min(max(t_s / trajectory.duration_s, 0.0), 1.0)
        q_ref[self.joints.start] += self.hip_miss_rad * progress * progress * (3.0 - 2.0 * progress)
        stiffness, damping = np.array(self.config.stiffness_nm_per_rad), np.array(self.config.damping_nm_s_per_rad)
        torques[self.joints] = (stiffness * (q_ref[self.joints] - angles_rad[self.joints])
                                + damping * (qd_ref[self.joints] - rates_rad_s[self.joints]))
        return torques
