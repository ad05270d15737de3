"""The perception orchestrator: frame sources, stages, results and the command line.

Importing this package opens no camera and starts no CUDA work.
"""

from .demo import DemoBox, DemoSceneConfig, FrameSourceDemo
from .drills import Drill, DrillSource
from .errors import ConfigError, FrameError, PipelineError, SourceError
from .frame import Frame, Intrinsics, Pose
from .ground import GroundConfig, GroundResult, GroundStage, Plane
from .measure import MeasureConfig, MeasureStage
from .odometry import FrameOdometry, OdometryConfig, OdometryEstimate
from .path import PathConfig, decide, is_crossable, merge_obstacles
from .perception import Perception, PerceptionConfig
from .realsense import FrameSourceBag, FrameSourceRealSense
from .recording import FrameSourceRecording, RecordingWriter
from .rerun_view import RerunView
from .results import PerceptionResult, ResultWriter
from .rosbag import FrameSourceRosbag
from .runtime import FrameRuntime, LiveResult, paced_frames, perceive
from .similarity import SimilarityConfig, SimilarityStage
from .sources import open_source
from .tracking import POSE_MODES, Tracker, TrackingConfig, ViewGeometry

__all__ = [
    "ConfigError",
    "DemoBox",
    "DemoSceneConfig",
    "Drill",
    "DrillSource",
    "Frame",
    "FrameError",
    "FrameOdometry",
    "FrameRuntime",
    "FrameSourceBag",
    "FrameSourceDemo",
    "FrameSourceRealSense",
    "FrameSourceRecording",
    "FrameSourceRosbag",
    "GroundConfig",
    "GroundResult",
    "GroundStage",
    "Intrinsics",
    "LiveResult",
    "MeasureConfig",
    "MeasureStage",
    "OdometryConfig",
    "OdometryEstimate",
    "POSE_MODES",
    "PathConfig",
    "Perception",
    "PerceptionConfig",
    "PerceptionResult",
    "PipelineError",
    "Plane",
    "Pose",
    "RecordingWriter",
    "RerunView",
    "ResultWriter",
    "SimilarityConfig",
    "SimilarityStage",
    "SourceError",
    "Tracker",
    "TrackingConfig",
    "ViewGeometry",
    "decide",
    "is_crossable",
    "merge_obstacles",
    "open_source",
    "paced_frames",
    "perceive",
]
