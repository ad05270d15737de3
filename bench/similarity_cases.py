"""Generated evaluation cases of the noise-vs-obstacle metric (issue 5), shared by the report and
the tests: one object per scene, an obstacle (coloured box, floor-coloured box, low coloured box seen
from above) or a depth artefact on floor-coloured floor (clean dropout, speckle patch)."""

import itertools
from dataclasses import dataclass

import numpy as np

from exocross.pipeline import DemoBox, DemoSceneConfig, FrameSourceDemo

KINDS = ("box_colored", "box_floor_colored", "low_box_from_above", "dropout", "speckle")
OBSTACLE_KINDS = KINDS[:3]
FLOOR = (165.0, 155.0, 135.0)


@dataclass
class Case:
    kind: str
    config: DemoSceneConfig
    centre_world: tuple[float, float, float]

    @property
    def is_obstacle(self) -> bool:
        return self.kind in OBSTACLE_KINDS

    def frame(self):
        return FrameSourceDemo(self.config, device="cpu").render(0)

    def centre_px(self) -> np.ndarray:
        rot = self.config.world_from_camera()
        cam = (np.asarray(self.centre_world) - self.config.camera_position(0)) @ rot
        i = self.config.intrinsics
        return np.array([i.fx * cam[0] / cam[2] + i.ppx, i.fy * cam[1] / cam[2] + i.ppy])


def make_cases(count: int, *, seed: int = 5, width: int = 424, height: int = 240) -> list[Case]:
    """``count`` cases cycling through the kinds, with random camera and object placement."""
    rng = np.random.default_rng(seed)
    f = 385.0 * width / 640.0
    cases = []
    for n, kind in zip(range(count), itertools.cycle(KINDS)):
        pitch = rng.uniform(60, 75) if kind == "low_box_from_above" else rng.uniform(35, 75)
        cam_h = rng.uniform(0.7, 1.0)
        # keep the object in the lower two thirds of the view
        ground_at = cam_h / np.tan(np.radians(pitch))
        x = rng.uniform(max(0.3, ground_at - 0.15), ground_at + 0.35)
        y = rng.uniform(-0.2, 0.2)
        common = dict(width=width, height=height, fx=f, fy=f, pitch_deg=pitch, camera_height=cam_h,
                      roll_deg=rng.uniform(-5, 5), seed=int(rng.integers(1 << 30)), floor_color=FLOOR)
        if kind in OBSTACLE_KINDS:
            h = rng.uniform(0.05, 0.08) if kind == "low_box_from_above" else rng.uniform(0.06, 0.2)
            size = rng.uniform(0.12, 0.3, 2)
            color = FLOOR if kind == "box_floor_colored" else tuple(rng.uniform(30, 230, 3))
            box = DemoBox(x=x, y=y, length=size[0], width=size[1], height=h, color=color)
            config = DemoSceneConfig(boxes=(box,), dropout=(0.0, 0.0, 0.0), **common)
            centre = (x, y, h / 2)
        else:
            r = rng.uniform(0.04, 0.1)
            fill, noise = (0.0, 0.0) if kind == "dropout" else (rng.uniform(0.3, 0.6), rng.uniform(0.005, 0.02))
            config = DemoSceneConfig(boxes=(), dropout=(x, y, r), dropout_fill=fill, dropout_noise=noise, **common)
            centre = (x, y, 0.0)
        cases.append(Case(kind, config, centre))
    return cases


def evaluate(perception, case: Case) -> dict:
    """Run perception on a case: the candidate at the object's centre and its decision."""
    result = perception.process(case.frame()).to_json()
    u, v = case.centre_px()
    hits = [o for o in result["obstacles"]
            if o["bbox_px"][0] <= u <= o["bbox_px"][2] and o["bbox_px"][1] <= v <= o["bbox_px"][3]]
    hit = min(hits, key=lambda o: o["pixel_count"]) if hits else None
    others = [o for o in result["obstacles"] if o is not hit and o.get("is_obstacle")]
    return {"kind": case.kind, "candidate": hit is not None,
            "is_obstacle": bool(hit and hit["is_obstacle"]),
            "similarity": hit["similarity"] if hit else None,
            "spurious_obstacles": len(others),
            "correct": bool(hit and hit["is_obstacle"]) == case.is_obstacle}
