"""``open_source``: one entry point for every SOURCE kind of the CLI (SPEC section 4)."""

import importlib
from pathlib import Path

import warp as wp

from .errors import SourceError


def open_source(spec: str | Path, *, device: wp.DeviceLike = None):
    """Open a frame source.

    Args:
        spec: ``"demo"`` or ``"demo:walk"`` (built-in synthetic walk), ``"realsense"`` (live camera), a path to a
            ``.bag`` (a RealSense-SDK bag, through pyrealsense2, or through rosbags when pyrealsense2 cannot be
            imported; a realsense-ros ROS 1 bag, through rosbags), a ROS 2 bag (a directory holding
            ``metadata.yaml``, or one of its ``.db3`` / ``.mcap`` files), or a recording directory (SPEC section 2).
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
        return _open_bag(path)
    if path.suffix.lower() in (".db3", ".mcap") or (path / "metadata.yaml").is_file():
        from .rosbag import FrameSourceRosbag

        bag = path.parent if (path.parent / "metadata.yaml").is_file() and path.is_file() else path
        return FrameSourceRosbag(bag)
    if path.is_dir():
        from .recording import FrameSourceRecording

        return FrameSourceRecording(path)
    if path.exists():
        raise SourceError(f"{path}: expected a recording directory, a .bag file or a ROS 2 bag")
    raise SourceError(f"{path}: no such recording directory or bag (or use 'demo' / 'realsense')")


def _open_bag(path: Path):
    """A ROS 1 ``.bag``: librealsense's own layout plays through pyrealsense2 when it imports; any other layout
    (realsense-ros), and librealsense's too without pyrealsense2 or libusb, through rosbags."""
    from .realsense import FrameSourceBag

    if not path.is_file():
        raise SourceError(f"{path}: no such file")
    sdk_playback = _importable("pyrealsense2")  # a missing libusb-1.0 fails this import too
    if not _importable("rosbags"):
        if sdk_playback:
            return FrameSourceBag(path)
        raise SourceError(f"{path}: reading a .bag needs rosbags (install exocross[ros]) "
                          "or pyrealsense2 (exocross[realsense])")
    from .rosbag import FrameSourceRosbag, is_realsense_sdk_bag

    if sdk_playback and is_realsense_sdk_bag(path):
        return FrameSourceBag(path)
    return FrameSourceRosbag(path)


def _importable(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True
