"""Regenerate docs/overlay.jpg, the README's picture: frame 10 of the built-in demo walk with its overlay
(``exocross run demo --overlay``): ``python docs/make_overlay.py``."""

from pathlib import Path

import cv2
import warp as wp

from exocross.pipeline import Perception, open_source
from exocross.pipeline.device import start_warp
from exocross.pipeline.overlay import draw_overlay, read_layers
from exocross.pipeline.cli import make_tracker
from exocross.pipeline.perception import PerceptionConfig

FRAME = 10


def main() -> None:
    wp.config.log_level = wp.LOG_WARNING
    start_warp()
    config = PerceptionConfig()
    perception, tracker = Perception(config), make_tracker("positional", config)
    for frame in open_source("demo"):
        seen = perception.process(frame)
        layers = read_layers(perception, seen.to_json())
        result = tracker.update(seen, frame)
        if frame.index == FRAME:
            image = draw_overlay(frame, result.to_json(), layers, config.similarity.corridor_width_m)
            # JPEG: the rendered floor's noise makes a PNG of this ten times the size
            cv2.imwrite(str(Path(__file__).resolve().parent / "overlay.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 85])
            return


if __name__ == "__main__":
    main()
