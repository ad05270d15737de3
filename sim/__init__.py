"""The closed loop: a MuJoCo exoskeleton behind the control interface, the camera rendered with the
kernels' ray caster, courses, metrics and reports. Nothing imports this package but the
``exocross simulate`` command. See ``docs/sim.md``."""

from .camera import CameraMujoco, SimCameraConfig, camera_rays
from .clearance import FootClearance, foot_clearance, worst_clearance
from .errors import SimConfigError, SimError
from .exo import ExoInterfaceMujoco
from .model import CourseBox, SimModelConfig, build_mjcf, build_model, camera_mount, standing_hip_height

__all__ = [
    "CameraMujoco", "CourseBox", "ExoInterfaceMujoco", "FootClearance", "SimCameraConfig", "SimConfigError", "SimError",
    "SimModelConfig", "build_mjcf", "build_model", "camera_mount", "camera_rays", "foot_clearance",
    "standing_hip_height", "worst_clearance",
]
