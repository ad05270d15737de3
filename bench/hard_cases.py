"""Generated hard cases of the measurement (issue 14), shared by bench/measure_report.py and the tests.

Each case is one demo scene with a target: the box whose near edge the controller needs.

- ``small_in_front``: a low box 0-8 cm in front of a large tall one (one region in the image).
- ``shadowed_pair``: a tall box with a low one in its occlusion shadow behind it; the target's
  far edge is the low box's far side.
- ``noise_touching``: a box with a speckle patch (depth spikes) touching its side.
- ``no_depth``: a coloured box that returns no depth at all (black, shiny or transparent).
- ``tall_close``: a tall, wide box close to the camera whose top is a larger level plane than the
  floor in view.
- ``foot_close``: a shoe-sized box standing where the user's foot is, its toe 3 cm from the target
  (the simulator's rendered feet are not used here).
"""

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np

from exocross.pipeline import DemoBox, DemoSceneConfig, FrameSourceDemo
from exocross.pipeline.path import PathConfig, landing_group

KINDS = ("small_in_front", "shadowed_pair", "noise_touching", "no_depth", "tall_close", "foot_close")
FLOOR = (165.0, 155.0, 135.0)


@dataclass
class HardCase:
    kind: str
    config: DemoSceneConfig
    target: DemoBox
    """The box whose near edge (and width) is checked."""
    far_m: float | None
    """Where the obstacle the controller must step over ends along the walking direction [m]; None
    where it may run out of view."""

    @property
    def near_m(self) -> float:
        return self.target.x - self.target.length / 2

    def frame(self):
        """The rendered frame; for ``no_depth`` the target's pixels return no depth."""
        frame = FrameSourceDemo(self.config, device="cpu").render(0)
        if self.kind != "no_depth":
            return frame
        floor = FrameSourceDemo(dataclasses.replace(self.config, boxes=()), device="cpu").render(0)
        # the box's pixels: where it changes the image (the floor scene has the same seeded noise)
        on_box = (frame.depth != floor.depth) | (frame.color != floor.color).any(axis=-1)
        depth = frame.depth.copy()
        depth[on_box] = 0
        return dataclasses.replace(frame, depth=depth)

    def target_px(self) -> np.ndarray:
        """The centre of the target's near face in the image (u, v) [px]."""
        return project(self.config, np.array([[self.near_m, self.target.y, self.target.height / 2]]))[0]


def project(config: DemoSceneConfig, world: np.ndarray) -> np.ndarray:
    """World points (N, 3) [m] to pixels (N, 2); NaN behind the camera."""
    cam = (world - config.camera_position(0)) @ config.world_from_camera()
    i = config.intrinsics
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([i.fx * cam[:, 0] / cam[:, 2] + i.ppx, i.fy * cam[:, 1] / cam[:, 2] + i.ppy], -1)
    uv[cam[:, 2] <= 0] = np.nan
    return uv


def _in_view(config: DemoSceneConfig, box: DemoBox) -> bool:
    corners = np.array([(box.x + sx * box.length / 2, box.y + sy * box.width / 2, z)
                        for sx, sy, z in itertools.product((-1, 1), (-1, 1), (0.0, box.height))])
    uv = project(config, corners)
    return bool(np.isfinite(uv).all() and (uv[:, 0] >= 1).all() and (uv[:, 0] < config.width - 1).all()
                and (uv[:, 1] >= 1).all() and (uv[:, 1] < config.height - 1).all())


def _case(kind: str, rng: np.random.Generator, width: int, height: int) -> HardCase | None:
    f = 385.0 * width / 640.0
    common = dict(width=width, height=height, fx=f, fy=f, pitch_deg=rng.uniform(45, 65),
                  camera_height=rng.uniform(0.75, 0.95), roll_deg=rng.uniform(-3, 3), seed=int(rng.integers(1 << 30)),
                  floor_color=FLOOR, dropout=(0.0, 0.0, 0.0))
    color = tuple(rng.uniform(30, 230, 3))
    near = rng.uniform(0.3, 0.7)
    y = rng.uniform(-0.1, 0.1)
    boxes, view = [], []
    dropout = {}
    if kind == "small_in_front":
        small = DemoBox(x=near + 0.05, y=y, length=0.10, width=rng.uniform(0.12, 0.2), height=rng.uniform(0.03, 0.06),
                        color=color)
        big_near = near + 0.10 + rng.uniform(0.0, 0.08)
        big = DemoBox(x=big_near + 0.2, y=y, length=0.4, width=0.6, height=rng.uniform(0.25, 0.4),
                      color=tuple(rng.uniform(30, 230, 3)))
        target, boxes, view, far = small, [small, big], [small], None
    elif kind == "shadowed_pair":
        tall = DemoBox(x=near + 0.06, y=y, length=0.12, width=0.3, height=rng.uniform(0.15, 0.25), color=color)
        low = DemoBox(x=near + 0.12 + rng.uniform(0.02, 0.06) + 0.1, y=y, length=0.2, width=0.3,
                      height=rng.uniform(0.04, 0.08), color=tuple(rng.uniform(30, 230, 3)))
        target, boxes, view, far = tall, [tall, low], [tall], low.x + low.length / 2
    elif kind in ("noise_touching", "no_depth"):
        length, wide = rng.uniform(0.12, 0.25), rng.uniform(0.15, 0.3)
        target = DemoBox(x=near + length / 2, y=y, length=length, width=wide, height=rng.uniform(0.04, 0.15),
                         color=color)
        if kind == "noise_touching":
            r = rng.uniform(0.05, 0.08)
            side = rng.choice((-1.0, 1.0))
            dropout = dict(dropout=(target.x, y + side * (wide / 2 + r - 0.01), r), dropout_fill=rng.uniform(0.3, 0.6),
                           dropout_noise=rng.uniform(0.01, 0.02))
        boxes, view, far = [target], [target], near + length
    elif kind == "tall_close":
        target = DemoBox(x=near + 0.4, y=y, length=0.8, width=1.2, height=rng.uniform(0.3, 0.45), color=color)
        boxes, view, far = [target], [], None
    else:  # foot_close: the toe 3 cm before the target
        target = DemoBox(x=near + 0.08, y=y, length=0.16, width=0.25, height=rng.uniform(0.05, 0.12), color=color)
        foot = DemoBox(x=near - 0.03 - 0.13, y=y + 0.02, length=0.26, width=0.10, height=0.08, color=(40.0, 40.0, 45.0))
        boxes, view, far = [foot, target], [target], near + 0.16
    config = DemoSceneConfig(boxes=tuple(boxes), **{**common, **dropout})
    if not all(_in_view(config, b) for b in view):
        return None
    return HardCase(kind, config, target, far)


def make_hard_cases(per_kind: int, *, seed: int = 14, width: int = 424, height: int = 240,
                    kinds: tuple[str, ...] = KINDS) -> list[HardCase]:
    """``per_kind`` cases of each kind, in view, with random camera and placement."""
    rng = np.random.default_rng(seed)
    cases = []
    for kind in kinds:
        made = 0
        while made < per_kind:
            case = _case(kind, rng, width, height)
            if case is not None:
                cases.append(case)
                made += 1
    return cases


def evaluate(perception, case: HardCase) -> dict:
    """Run perception on a case: the obstacle at the target's image position (of a split candidate,
    the part spanning the target), its near edge and width against the truth (positive: reported
    farther than it is), and the far edge of what the controller steps over with it: the obstacles
    following it closer than eq. 1's 1.5 foot lengths."""
    result = perception.process(case.frame()).to_json()
    u, v = case.target_px()
    hits = [o for o in result["obstacles"] if "merged_from" not in o and "distance_min_m" in o
            and o["bbox_px"][0] <= u <= o["bbox_px"][2] and o["bbox_px"][1] <= v <= o["bbox_px"][3]]
    row = {"kind": case.kind, "found": bool(hits), "camera_height_err": None,
           "decision": result["path"]["decision"]}
    if result["ground"]["detected"]:
        row["camera_height_err"] = result["ground"]["camera_height_m"] - float(case.config.camera_position(0)[2])
        row["ambiguous"] = result["ground"].get("ambiguous", False)
    if hits:
        # a split candidate's parts share its pixels: the part that spans the target's own extent
        on_target = [h for h in hits if h["distance_min_m"] - 0.02 <= case.near_m + case.target.length / 2
                     and h["distance_max_m"] + 0.02 >= case.near_m]
        o = min(on_target or hits, key=lambda o: o["pixel_count"])
        # what the controller steps over: the obstacles that follow the target closer than eq. 1's 1.5
        # foot lengths (no landing between them), merged by eq. 1-2 within a step or not
        following = [m for m in result["obstacles"] if "merged_from" not in m and "distance_min_m" in m
                     and m.get("is_obstacle") and m["distance_min_m"] > o["distance_min_m"]]
        chain_far = max(m["distance_max_m"] for m in landing_group([o, *following], PathConfig()))
        row.update(near_err=o["distance_min_m"] - case.near_m,
                   far_err=None if case.far_m is None else chain_far - case.far_m,
                   width_err=o["width_m"] - case.target.width,
                   height_unknown="height_m" not in o, crossable=bool(o.get("crossable")),
                   separate=len({h["id"] for h in result["obstacles"] if "merged_from" not in h
                                 and h.get("is_obstacle") and "distance_min_m" in h}))
    return row
