"""``open_source``: one entry point for every SOURCE kind of the CLI (SPEC section 4)."""

from pathlib import Path

import warp as wp

from .errors import SourceError


def open_source(spec: str | Path, *, device: wp.DeviceLike = None):
    """Open a frame source.

    Args:
        spec: ``"demo"`` or ``"demo:walk"`` (built-in synthetic walk), ``"realsense"`` (live camera), a path to a
            RealSense ``.bag``, or a recording directory (SPEC section 2).
        device: Warp device for sources that compute (the demo renderer).

    Returns:
        An iterable of ``Frame`` that is also a context manager; ``frame_count`` is the number of
        frames when known up front, else None.
    """
    text = str(spec)
    if text in ("demo", "demo:walk"):
        from .demo import DemoSceneConfig, FrameSourceDemo

        return FrameSourceDemo(DemoSceneConfig.walk(), device=device)
    if text == "realsense":
        from .realsense import FrameSourceRealSense

        return FrameSourceRealSense()
    path = Path(text)
    if path.suffix.lower() == ".bag":
        from .realsense import FrameSourceBag

        return FrameSourceBag(path)
    if path.is_dir():
        from .recording import FrameSourceRecording

        return FrameSourceRecording(path)
    if path.exists():
        raise SourceError(f"{path}: expected a recording directory or a .bag file")
    raise SourceError(f"{path}: no such recording directory or .bag file (or use 'demo' / 'realsense')")
