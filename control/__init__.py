"""Gait control: step-length model, crossing planner, joint control, exoskeleton interface.

Pure Python and NumPy: nothing here imports Warp, the camera, or ``exocross.pipeline``. Perception
reaches the controller only as data: the step query (``StepQuery``) that tracking answers.
"""

from .query import ObstacleAhead, StepQuery

__all__ = ["ObstacleAhead", "StepQuery"]
