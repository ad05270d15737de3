"""Gait control: step-length model, approach planner, crossing, state machine, joint control, and the
exoskeleton interface.

Pure Python and NumPy (scipy for one spline): nothing here imports Warp, the camera, a simulator or
``exocross.pipeline``. Perception reaches the controller only as data: the step query
(``StepQuery``) that tracking answers. See ``docs/control.md``.
"""

from .config import (CrossingConfig, ExoConfig, GaitConfig, JointControlConfig, JointLimits, LegConfig,
                     PlannerConfig)
from .controller import GaitController, StepCommand, StepResult, execute_step, reading_fault
from .crossing import CrossingPlan, crossing_step_length, plan_crossing
from .dynamics import gravity_torques
from .errors import ConfigError, ControlError, OutOfReachError
from .interface import ExoInterface, ImuReading, JointReading, StepEvent
from .joint_pid import JOINT_NAMES, JointPID
from .kinematics import leg_points, mu_for_step_length, step_length, step_length_range, toe_ahead_of_hip
from .planner import ApproachStep, crossing_window, plan_approach_step
from .query import ObstacleAhead, StepQuery
from .sim import ExoInterfaceSim
from .state_machine import TRANSITIONS, GaitPhase, GaitStateMachine, StepFacts, TransitionRecord
from .trajectory import JointTrajectory, step_trajectory

__all__ = [
    "ApproachStep", "ConfigError", "ControlError", "CrossingConfig", "CrossingPlan", "ExoConfig", "ExoInterface",
    "ExoInterfaceSim", "GaitConfig", "GaitController", "GaitPhase", "GaitStateMachine", "ImuReading",
    "JOINT_NAMES", "JointControlConfig", "JointLimits", "JointPID", "JointReading", "JointTrajectory", "LegConfig",
    "ObstacleAhead", "OutOfReachError", "PlannerConfig", "StepCommand", "StepEvent", "StepFacts", "StepQuery",
    "StepResult", "TRANSITIONS", "TransitionRecord", "crossing_step_length", "crossing_window", "execute_step",
    "gravity_torques", "leg_points", "mu_for_step_length", "plan_approach_step", "plan_crossing", "reading_fault",
    "step_length", "step_length_range", "step_trajectory", "toe_ahead_of_hip",
]
