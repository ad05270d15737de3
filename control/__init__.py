"""Gait control: step-length model, crossing planner, joint control, exoskeleton interface.

Pure Python and NumPy: nothing here imports Warp, the camera, or ``exocross.pipeline``. The gait
issues fill this package; until then it exports nothing.
"""

__all__: list[str] = []
