"""Obstacle tracking over synthetic walks with known truth: ids, filtered distances in and out of
view, crossing, turns, dropouts, the class rule, the step query, and real recordings."""

import copy
import functools
import math
from types import SimpleNamespace

import numpy as np
import pytest

from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception, open_source
from exocross.pipeline.cli import make_tracker
from exocross.pipeline.perception import PerceptionConfig
from exocross.pipeline.poses import PoseSample, RecordedPoses
from exocross.pipeline.results import PerceptionResult
from exocross.pipeline.tracking import Tracker, TrackingConfig, _covered_share

SMALL = dict(width=424, height=240, fx=255.0, fy=255.0)
TRAILING = TrackingConfig().trailing_foot_m
SELF_ZONE_M = PerceptionConfig().ground.self_zone_m
ODOMETRY_ATE_M = 0.05
"""TUM fr1/rpy trajectory error the odometry mode must stay under (4.4 cm measured, docs/odometry.md)."""


def _scene(**overrides) -> DemoSceneConfig:
    return DemoSceneConfig.walk(**{**SMALL, "frame_count": 60, "seed": 3, **overrides})


@functools.lru_cache(maxsize=None)
def _perceived(scene: DemoSceneConfig):
    """Frames of a walk and perception's untracked result for each (computed once per scene)."""
    perception = Perception(PerceptionConfig())
    return [(frame, perception.process(frame)) for frame in FrameSourceDemo(scene, device="cpu")]


def _track(scene: DemoSceneConfig, tracker: Tracker, steps: bool = False):
    """Run ``tracker`` over the walk; with ``steps``, feed it a step event (the true advance along
    the heading since the previous frame) before every frame, as an exoskeleton would."""
    out = []
    previous = None
    for frame, result in _perceived(scene):
        if steps and previous is not None:
            advance = np.linalg.norm(scene.camera_position(frame.index)[:2] - scene.camera_position(previous)[:2])
            # eq. (3)'s ankle-to-ankle length is not the hip's travel: the tracker must use the latter
            tracker.add_step(SimpleNamespace(t=frame.t, leg="left", step_length_m=1.5 * float(advance),
                                             hip_advance_m=float(advance), heading_rad=None))
        tracked = tracker.update(copy.deepcopy(result), frame).to_json()
        out.append((frame, tracked, tracker.query(frame.t)))
        previous = frame.index
    return out


def _positional(**config) -> Tracker:
    return make_tracker("positional", PerceptionConfig.from_dict({"tracking": config} if config else {}))


def _box_of(scene, frame, obstacle) -> int | None:
    """Which box an obstacle entry is (nearest footprint centre within 15 cm), or None."""
    truth = scene.box_footprints(frame.index)
    centre = np.array([(obstacle["distance_min_m"] + obstacle["distance_max_m"]) / 2,
                       (obstacle["lateral_min_m"] + obstacle["lateral_max_m"]) / 2])
    d = np.hypot(truth[:, :2].mean(axis=1) - centre[0], truth[:, 2:].mean(axis=1) - centre[1])
    return int(np.argmin(d)) if d.min() < 0.15 else None


def _assert_tracks_truth(scene, run, tolerance=0.02):
    """One id per box; distance_min within ``tolerance`` of the truth while the box is ahead of the
    trailing foot, in view and out of it; ``crossed`` within one frame of passing behind it."""
    ids = {k: set() for k in range(len(scene.boxes))}
    errors = {k: [] for k in range(len(scene.boxes))}
    out_of_view = 0
    crossed_at, passed_at = {}, {}
    for frame, result, _ in run:
        truth = scene.box_footprints(frame.index)
        for k in range(len(scene.boxes)):
            if truth[k, 1] < TRAILING:
                passed_at.setdefault(k, frame.index)
        for o in result["obstacles"]:
            if "merged_from" in o or not o["is_obstacle"] or "distance_min_m" not in o:
                continue
            k = _box_of(scene, frame, o)
            assert k is not None, f"frame {frame.index}: obstacle {o['id']} matches no box"
            ids[k].add(o["id"])
            if truth[k, 1] >= TRAILING:
                errors[k].append(o["distance_min_m"] - truth[k, 0])
                out_of_view += not o["visible"]
            if o["crossed"]:
                crossed_at.setdefault(k, frame.index)
    for k in ids:
        assert len(ids[k]) == 1, f"box {k} had ids {ids[k]}"
        assert errors[k] and np.max(np.abs(errors[k])) <= tolerance, f"box {k}: worst {np.max(np.abs(errors[k])):.3f} m"
    assert out_of_view > 0
    for k, frame_index in passed_at.items():
        assert abs(crossed_at[k] - frame_index) <= 1, (k, crossed_at, passed_at)
    return errors


def test_positional_walk_with_noise_and_dropouts():
    """Noisy recorded poses (2 mm, 0.15 deg, a T265's order), a pose dropout and two dropped frames:
    each box keeps one id and its tracked distance stays within 2 cm of the truth up to and past the
    feet. (With 3 mm and 0.2 deg the worst is 2.04 cm, on the far box's first frames at 1.1 m, where
    perception's own near edge reads 1.4 cm short: bench/tracking_report.py tabulates both.)"""
    scene = _scene(pose_noise_m=0.002, pose_noise_deg=0.15, pose_dropout=(20, 23), dropped_frames=(30, 31))
    run = _track(scene, _positional())
    errors = _assert_tracks_truth(scene, run)
    assert set(errors) == {0, 1}
    # the depth dropout on the floor is one artefact track (at the disc's near edge on the map,
    # which starts below the camera), never an obstacle
    x, y, r = scene.dropout
    on_disc = {(o["id"], o["is_obstacle"]) for _, res, _ in run for o in res["obstacles"] if "track" in o
               and np.hypot(o["track"]["map_xy_m"][0] - (x - r), o["track"]["map_xy_m"][1] - y) < 0.1}
    assert len(on_disc) == 1 and not next(iter(on_disc))[1]
    bridged = [r["index"] for _, r, _ in run if any("pose bridged" in e for e in r["tracking"]["events"])]
    assert bridged == [20, 21, 22]
    for _, r, q in run:
        assert r["camera_pose"]["source"] == "recorded"
        assert q.trustworthy == (r["index"] not in bridged), (r["index"], q.reasons)


def test_filter_reduces_noise_against_raw_measurement():
    """The filtered near edge is closer to the truth than the frame's own measurement on average."""
    scene = _scene(pose_noise_m=0.003)
    raw, filtered = [], []
    for frame, result, _ in _track(scene, _positional()):
        truth = scene.box_footprints(frame.index)
        for o in result["obstacles"]:
            if o["is_obstacle"] and "measured" in o and "border" in o and "near" not in o["border"]:
                k = _box_of(scene, frame, o)
                raw.append(abs(o["measured"]["distance_min_m"] - truth[k, 0]))
                filtered.append(abs(o["distance_min_m"] - truth[k, 0]))
    assert len(raw) > 20 and np.mean(filtered) < np.mean(raw)


def test_leg_odometry_keeps_obstacles_out_of_view():
    """Without any pose, executed steps alone carry the boxes past the camera's view."""
    scene = _scene()
    view = make_tracker("positional", PerceptionConfig()).view
    tracker = Tracker(pose_mode="legs", view=view)
    run = _track(scene, tracker, steps=True)
    _assert_tracks_truth(scene, run)
    assert all(r["camera_pose"]["source"] == "legs" for _, r, _ in run)
    # a step between frames moves what the next query reports by the step's length
    frame = run[-1][0]
    before = tracker.query(frame.t)
    assert before.obstacles
    # an interface that cannot tell the hip's travel: eq. (3)'s length stands in for it
    tracker.add_step(SimpleNamespace(t=frame.t + 0.01, leg="right", step_length_m=0.1, hip_advance_m=None,
                                     heading_rad=None))
    after = tracker.query(frame.t + 0.02)
    moved = {o.id: o.distance_min_m for o in after.obstacles}
    assert all(abs(moved[o.id] - (o.distance_min_m - 0.1)) < 1e-6 for o in before.obstacles)


def test_visual_tracking_ids_and_dropout_bridge():
    """Visual tracking: one id per box while in view, across two dropped frames, distances within
    2 cm; out of view a track coasts for max_missed_s, then is reported lost."""
    scene = _scene(dropped_frames=(12, 13))
    tracker = make_tracker("visual", PerceptionConfig())
    ids = {0: set(), 1: set()}
    lost = []
    for frame, result, query in _track(scene, tracker):
        truth = scene.box_footprints(frame.index)
        lost += [e for e in result["tracking"]["events"] if e.startswith("lost")]
        assert "camera_pose" not in result
        for o in result["obstacles"]:
            if o["is_obstacle"] and o["visible"] and "distance_min_m" in o and "merged_from" not in o:
                k = _box_of(scene, frame, o)
                ids[k].add(o["id"])
                # the near edge is seen (not cut by the image border or the self zone)
                if "near" not in o["border"] and truth[k, 0] > SELF_ZONE_M + TrackingConfig().view_margin_m:
                    assert abs(o["distance_min_m"] - truth[k, 0]) < 0.02
    assert all(len(v) == 1 for v in ids.values()), ids
    assert lost, "a box that left the view was never reported lost"


def test_turn_clears_memory():
    """A 60 deg turn drops the positional memory once the heading has changed by more than 30 deg."""
    scene = _scene(frame_count=45, turn_deg=60.0, turn_start_s=1.0, turn_duration_s=1.5)
    run = _track(scene, _positional())
    cleared = [r["index"] for _, r, _ in run if any("turn" in e for e in r["tracking"]["events"])]
    assert cleared, "no turn detected"
    k = cleared[0]
    heading = lambda i: math.degrees(scene._heading(i / scene.fps))  # noqa: E731
    assert 30.0 < heading(k) < 30.0 + 60.0 / (1.5 * scene.fps) * 2.5
    before = {o["id"] for _, r, _ in run[:k] for o in r["obstacles"]}
    after = {o["id"] for _, r, _ in run[k:] for o in r["obstacles"]}
    assert before and not before & after
    # the fresh memory is not trusted until class_switch_frames frames have rebuilt it
    rebuilding = [r["index"] for _, r, q in run if "memory rebuilding" in q.reasons]
    assert rebuilding[:3] == [k, k + 1, k + 2] and run[k + 3][2].trustworthy


def test_long_pose_loss_drops_the_memory():
    """A pose dropout longer than max_pose_gap_s (0.5 s) loses the pose and the memory with it;
    the next pose starts a new map with new ids."""
    scene = _scene(frame_count=30, pose_dropout=(5, 15))
    run = _track(scene, _positional())
    cleared = [r["index"] for _, r, _ in run if any("pose lost" in e for e in r["tracking"]["events"])]
    gap = TrackingConfig().max_pose_gap_s
    assert cleared == [5 + math.floor(gap * scene.fps) + 1]
    lost = [r["index"] for _, r, _ in run if r["tracking"]["pose_source"] == "lost"]
    assert lost == list(range(cleared[0], 15))
    assert all("camera_pose" not in r for _, r, _ in run if r["index"] in lost)
    assert all("pose lost" in q.reasons for _, r, q in run if r["index"] in lost)
    before = {o["id"] for _, r, _ in run[:5] for o in r["obstacles"]}
    after = {o["id"] for _, r, _ in run[15:] for o in r["obstacles"]}
    assert before and after and not before & after


def _result(obstacles, t, ground=True):
    ground_json = ({"detected": True, "normal_camera": [0.0, -0.5736, -0.8192], "camera_height_m": 0.85}
                   if ground else {"detected": False, "reason": "no plane found"})
    return PerceptionResult(index=int(t * 10), t=t, ground=ground_json, obstacles=obstacles,
                            path={"decision": "walk", "free_length_m": 1.0}, timing_ms={"total": 1.0})


def _frame(t):
    return SimpleNamespace(t=t, index=int(t * 10), accel=None, pose=None,
                           intrinsics=DemoSceneConfig(**SMALL).intrinsics)


def _box(is_obstacle=True, near=1.0):
    return {"id": 0, "is_obstacle": is_obstacle, "in_path": True, "visible": True, "border": [],
            "distance_min_m": near, "distance_max_m": near + 0.2, "lateral_min_m": -0.1, "lateral_max_m": 0.1,
            "width_m": 0.2, "height_m": 0.1, "crossable": True}


def test_an_obstacle_without_depth_is_tracked_on_its_ground_footprint():
    """An obstacle without depth has its sides where its outermost rays pass its near edge (exact for a
    box); the tracker, and through it in_path and the controller, takes the wider ground its rays cover,
    which bounds one that widens behind its near face: here a 16 cm wide near face beside the corridor
    (half width 0.3 m) whose ground footprint reaches 5 cm into it."""
    tracker = Tracker(TrackingConfig())
    beside = {"id": 0, "is_obstacle": True, "in_path": True, "visible": True, "border": [],
              "distance_min_m": 0.9, "distance_max_m": 1.1, "lateral_min_m": 0.32, "lateral_max_m": 0.48,
              "width_m": 0.16, "nearest_m": 0.9, "footprint_lateral_m": [0.25, 0.52], "height_unknown": True,
              "measurement": "footprint", "crossable": False}
    result = tracker.update(_result([beside], 0.0), _frame(0.0))
    (o,) = result.obstacles
    assert o["lateral_min_m"] == pytest.approx(0.25) and o["lateral_max_m"] == pytest.approx(0.52)
    assert o["in_path"] and tracker.query(0.0).obstacles[0].in_path


def test_class_changes_only_on_repeated_evidence():
    """One frame saying "artefact" does not flip an obstacle; class_switch_frames in a row do."""
    tracker = Tracker(TrackingConfig(class_switch_frames=3))
    says = [True, True, False, True, False, False, True, False, False, False]
    classes = []
    for k, flag in enumerate(says):
        result = tracker.update(_result([_box(flag)], 0.1 * k), _frame(0.1 * k))
        (o,) = result.obstacles
        classes.append(o["is_obstacle"])
    assert classes == [True] * 9 + [False]
    assert len({t.id for t in tracker.tracks}) == 1


def test_a_look_cut_at_its_near_edge_does_not_make_an_obstacle_an_artefact():
    """Looks whose near edge the image's near border (or the self zone) cuts off show only the part
    beside the feet: any number of them saying "artefact" leave an obstacle one (a simulated 12 cm box
    flipped 0.4 m ahead and was walked into), while whole looks still flip it after class_switch_frames,
    and cut looks still turn an artefact into an obstacle."""
    cut = dict(_box(False), border=["near"])
    for first, looks, final in ((True, [cut] * 6, True), (True, [_box(False)] * 3, False),
                                (False, [dict(cut, is_obstacle=True)] * 3, True)):
        tracker = Tracker(TrackingConfig(class_switch_frames=3))
        for k, look in enumerate([_box(first), *looks]):
            (o,) = tracker.update(_result([look], 0.1 * k), _frame(0.1 * k)).obstacles
        assert o["is_obstacle"] == final and len({t.id for t in tracker.tracks}) == 1, (first, final)


def _speckle(is_obstacle=False, near=1.02):
    """A detection too small to measure: placed by its footprint only, no histogram, so "noise"."""
    return {"id": 5, "is_obstacle": is_obstacle, "in_path": True, "visible": True, "border": [],
            "nearest_m": near, "footprint_lateral_m": [-0.05, 0.0], "height_unknown": True, "crossable": False}


def test_first_measured_look_sets_the_class():
    """A low box first shows as a speckle-sized footprint ("noise": too few pixels for any histogram);
    its first measured look as an obstacle sets the class at once, and later unmeasured footprints are no
    evidence against it. Measured looks still need class_switch_frames in a row to flip it."""
    tracker = Tracker(TrackingConfig(class_switch_frames=3))
    looks = [_speckle(), _box(), _speckle(), _speckle(), _speckle(), _speckle(), _box(False), _box(False)]
    classes = []
    for k, look in enumerate(looks):
        (o,) = tracker.update(_result([look], 0.1 * k), _frame(0.1 * k)).obstacles
        classes.append(o["is_obstacle"])
    assert classes == [False] + [True] * 7
    assert len({t.id for t in tracker.tracks}) == 1
    tracker.update(_result([_box(False)], 0.8), _frame(0.8))
    assert not tracker.tracks[0].is_obstacle


def test_a_measured_look_without_evidence_does_not_set_the_class():
    """A low box first measured on a few dozen pixels (too few for any cue, so "noise" by default) and
    then seen as an obstacle on enough of them is an obstacle at once: the look without evidence decided
    nothing (it used to set "noise", which then took class_switch_frames obstacle looks to undo)."""
    tracker = Tracker(TrackingConfig(class_switch_frames=3))
    unjudged = {**_box(False), "height_m": 0.021, "similarity_evidence": False}
    looks = [unjudged, {**_box(), "similarity_evidence": True}, unjudged, {**_box(False), "similarity_evidence": True}]
    classes = []
    for k, look in enumerate(looks):
        (o,) = tracker.update(_result([look], 0.1 * k), _frame(0.1 * k)).obstacles
        classes.append(o["is_obstacle"])
    assert classes == [False, True, True, True]   # and one judged "noise" look does not flip it back
    assert len({t.id for t in tracker.tracks}) == 1


def test_a_track_missed_in_view_fuses_with_the_track_seen_over_it():
    """A low box's near part (id 0, the one the controller approaches) and its far part (id 1) are two
    tracks; the next frames see the box whole (its near edge a little nearer) and match it to the far
    part. The near part, missed, lies inside it: the two are fused into the older id, seen in this frame,
    not lost a few frames on."""
    tracker = Tracker(TrackingConfig(max_missed_frames=2))
    near_part = {**_box(near=1.0), "distance_max_m": 1.05}
    far_part = {**_box(near=1.2), "id": 1, "distance_max_m": 1.4}
    tracker.update(_result([near_part, far_part], 0.0), _frame(0.0))
    assert len(tracker.tracks) == 2
    for k in range(1, 5):
        whole = {**_box(near=0.95), "distance_max_m": 1.4}
        result = tracker.update(_result([whole], 0.1 * k), _frame(0.1 * k))
        if k == 1:
            assert "fused id 1 into id 0" in result.tracking["events"]
        (o,) = result.obstacles
        assert (o["id"], o["visible"]) == (0, True)
    (ahead,) = tracker.query(0.4).obstacles
    assert ahead.id == 0 and ahead.former_ids == (1,)
    assert [ahead.distance_min_m, ahead.distance_max_m] == pytest.approx([0.95, 1.4], abs=0.06)


def test_a_track_kept_out_of_view_fuses_with_the_track_seen_over_it():
    """A measured box the feet now cover in part is kept out of view by positional memory; beyond the
    feet a detection cut at its near edge, too long to join it, starts a track on the same floor. The
    two are one obstacle: fused into the older id with its measured near edge, not a second obstacle
    whose near edge has a metre of doubt (simulated trial 805 of seed 2026 waited for good on it)."""
    tracker = Tracker(TrackingConfig(), pose_mode="legs")
    box = {**_box(near=0.42), "distance_max_m": 0.47}
    for k in range(5):
        tracker.update(_result([box], 0.1 * k), _frame(0.1 * k))
    frame = _frame(0.5)
    frame.extras = {"feet_m": [[0.30, 0.40, -0.3, 0.3]]}
    cut = {**_box(near=0.44), "distance_max_m": 1.05, "border": ["near"]}
    result = tracker.update(_result([cut], 0.5), frame)
    assert "fused id 1 into id 0" in result.tracking["events"]
    (ahead,) = [o for o in tracker.query(0.5).obstacles if o.is_obstacle]
    assert (ahead.id, ahead.former_ids) == (0, (1,))
    assert [ahead.distance_min_m, ahead.distance_max_m] == pytest.approx([0.42, 1.05], abs=0.005)
    assert ahead.distance_sigma_m < 0.02


def test_a_track_fuses_with_the_detection_that_grew_over_it():
    """A tall box's front face (id 0, the one the controller approaches) and its top (id 1) are two tracks
    with floor between them; the next frame sees the box whole and matches it to the top, whose filtered
    near edge moves only part of the way. The whole box's detection covers the front face: the two are
    fused into the older id in that frame, seen, not left to be lost beside it (a simulated approach
    stopped on "obstacle lost")."""
    tracker = Tracker(TrackingConfig(max_missed_frames=2))
    face = {**_box(near=1.0), "distance_max_m": 1.03}
    top = {**_box(near=1.15), "id": 1, "distance_max_m": 1.22}
    for k in range(3):
        tracker.update(_result([face, top], 0.1 * k), _frame(0.1 * k))
    assert len(tracker.tracks) == 2
    whole = {**_box(near=1.0), "distance_max_m": 1.22}
    result = tracker.update(_result([whole], 0.3), _frame(0.3))
    assert "fused id 1 into id 0" in result.tracking["events"]
    (o,) = result.obstacles
    assert (o["id"], o["visible"]) == (0, True)
    (ahead,) = tracker.query(0.3).obstacles
    assert ahead.former_ids == (1,)
    assert [ahead.distance_min_m, ahead.distance_max_m] == pytest.approx([1.0, 1.22], abs=0.01)


def test_a_fused_edge_keeps_the_sigma_of_the_track_it_came_from():
    """A box seen for a second (id 0, its near edge settled) and a fragment of its top that a frame split off
    (id 1, new, its near edge farther, its far edge beyond the box's): fused, the near edge keeps the box's
    sigma and the far edge takes the fragment's, instead of the larger of both for every edge (a simulated
    box kept splitting and its near edge sat at a fragment's 1.4 cm, which closed its crossing window)."""
    tracker = Tracker(TrackingConfig())
    box = {**_box(near=1.0), "distance_max_m": 1.2}
    for k in range(10):
        tracker.update(_result([box], 0.1 * k), _frame(0.1 * k))
    (settled,) = tracker.query(0.9).obstacles
    fragment = {**_box(near=1.1), "id": 1, "distance_max_m": 1.25}
    result = tracker.update(_result([box, fragment], 1.0), _frame(1.0))
    assert "fused id 1 into id 0" in result.tracking["events"]
    (fused,) = tracker.query(1.0).obstacles
    young = Tracker(TrackingConfig())
    young.update(_result([fragment], 1.0), _frame(1.0))
    (alone,) = young.query(1.0).obstacles
    assert fused.distance_max_m == pytest.approx(1.25, abs=0.005)
    assert fused.distance_sigma_m <= settled.distance_sigma_m + 1e-4 < alone.distance_sigma_m
    (track,) = tracker.tracks
    far_sigma = np.sqrt(track.covariance[1, 1])
    assert far_sigma == pytest.approx(np.sqrt(young.tracks[0].covariance[1, 1]), rel=0.05)


@pytest.mark.parametrize("footprint_first", [False, True])
def test_a_footprint_never_grows_a_measured_obstacle(footprint_first):
    """A heightless obstacle (placed by its footprint: the ground's hole, running on over floor a leg
    hides) overlapping a measured box is fused with it into one track that keeps the box's measured
    extent, whichever is older; the union took a box's near edge 74 cm back in a simulated trial."""
    tracker = Tracker(TrackingConfig())
    box = _box(near=1.0)
    hole = {**_box(near=0.5), "distance_max_m": 1.1}
    del hole["height_m"]
    first, second = (hole, box) if footprint_first else (box, hole)
    tracker.update(_result([first], 0.0), _frame(0.0))
    result = tracker.update(_result([first, {**second, "id": 1}], 0.1), _frame(0.1))
    assert any(e.startswith("fused id") for e in result.tracking["events"])
    (fused,) = tracker.query(0.1).obstacles
    assert [fused.distance_min_m, fused.distance_max_m] == pytest.approx([1.0, 1.2], abs=0.01)
    assert fused.measured and fused.height_m == pytest.approx(0.1)


def test_fusion_compares_what_a_frame_saw():
    """A track seen in the frame takes part in fusion with that frame's footprint, not the filtered one
    (which can still be on its way from an old place) nor their union; one missed, with its filtered one."""
    from exocross.pipeline.tracking import _fusion_footprint

    tracker = Tracker(TrackingConfig())
    tracker.update(_result([_box(near=1.0)], 0.0), _frame(0.0))
    (track,) = tracker.tracks
    track.state[:4] = [0.5, 0.6, -0.9, -0.8]  # filtered, elsewhere
    track.seen_edges = np.array([1.0, 1.2, -0.1, 0.1])
    np.testing.assert_allclose(_fusion_footprint(track), [1.0, 1.2, -0.1, 0.1])
    track.seen_edges = None
    np.testing.assert_allclose(_fusion_footprint(track), [0.5, 0.6, -0.9, -0.8])


@pytest.mark.parametrize("seen_first", [False, True])
@pytest.mark.parametrize("gap_m, near, fused", [(0.27, 1.0, True), (0.40, 1.0, False), (0.27, 1.3, False)])
def test_a_track_missed_too_long_joins_the_part_of_its_obstacle_still_seen(gap_m, near, fused, seen_first):
    """A wide low box's right part and left part, its top split between them; then only the left part is
    seen. Missed too long, the right part is fused into the left one, which keeps its id whether it is the
    older or the younger (the controller finds the other id in ``former_ids``) and takes the union of
    both; a part farther beside it than ``fragment_gap_m`` (0.30 m), or at another distance, is lost."""
    tracker = Tracker(TrackingConfig(max_missed_frames=2))
    right = {**_box(near=near), "lateral_min_m": -0.24, "lateral_max_m": -0.10, "height_m": 0.04}
    left_min = -0.10 + gap_m
    left = {**_box(near=1.0), "id": 1, "lateral_min_m": left_min, "lateral_max_m": left_min + 0.08, "height_m": 0.04}
    tracker.update(_result([left, right] if seen_first else [right, left], 0.0), _frame(0.0))
    assert len(tracker.tracks) == 2
    right_id, left_id = (1, 0) if seen_first else (0, 1)
    events = []
    for k in range(1, 4):
        events += tracker.update(_result([left], 0.1 * k), _frame(0.1 * k)).tracking["events"]
    (ahead,) = [o for o in tracker.query(0.3).obstacles if o.visible]
    assert ahead.id == left_id
    assert (events == [f"fused id {right_id} into id {left_id}"]) == fused
    assert (events == [f"lost id {right_id}"]) == (not fused)
    assert ahead.former_ids == ((right_id,) if fused else ())
    expected_right = -0.24 if fused else left_min
    assert [ahead.lateral_min_m, ahead.lateral_max_m] == pytest.approx([expected_right, left_min + 0.08], abs=0.005)
    assert [ahead.distance_min_m, ahead.distance_max_m] == pytest.approx([1.0, 1.2], abs=0.005)


def test_a_track_missed_too_long_joins_a_track_that_fusion_brought_into_view():
    """The box's near part (id 0, missed one frame), its right part (id 1, missed too long) and the box
    seen whole for the first time (id 2, too unlike either to match): the near part takes the whole box
    in (they overlap), and the right part, beside it, joins the near part's track instead of being lost,
    whatever the id order."""
    tracker = Tracker(TrackingConfig(max_missed_frames=2), pose_mode="legs")  # standing: no relative speed
    near_part = {**_box(near=1.0), "distance_max_m": 1.1, "lateral_min_m": -0.05, "lateral_max_m": 0.1}
    right = {**_box(near=1.0), "id": 1, "lateral_min_m": -0.3, "lateral_max_m": -0.2}
    tracker.update(_result([near_part, right], 0.0), _frame(0.0))
    for k in (1, 2):
        tracker.update(_result([near_part], 0.1 * k), _frame(0.1 * k))
    whole = {**_box(near=0.98), "id": 2, "distance_max_m": 1.7, "lateral_min_m": -0.15, "lateral_max_m": 0.25}
    events = tracker.update(_result([whole], 0.3), _frame(0.3)).tracking["events"]
    assert events == ["fused id 2 into id 0", "fused id 1 into id 0"]
    (track,) = tracker.tracks
    assert track.id == 0 and track.visible and set(track.former_ids) == {1, 2}
    assert track.state[2] == pytest.approx(-0.3, abs=0.005)


def test_tracks_missed_too_long_are_not_fused_with_each_other():
    """Two parts of a box both missed too long are lost, not fused into one track that lives on unseen."""
    tracker = Tracker(TrackingConfig(max_missed_frames=2))
    right = {**_box(near=1.0), "lateral_min_m": -0.24, "lateral_max_m": -0.10}
    left = {**_box(near=1.0), "id": 1, "lateral_min_m": 0.0, "lateral_max_m": 0.25}
    tracker.update(_result([right, left], 0.0), _frame(0.0))
    events = []
    for k in range(1, 4):
        events += tracker.update(_result([], 0.1 * k), _frame(0.1 * k)).tracking["events"]
    assert events == ["lost id 0", "lost id 1"] and not tracker.tracks


def test_overlapping_tracks_are_fused():
    """Two measured detections sharing floor (one box cut into two regions) become one track: the older
    id, the union of the footprints, the greater height, the other id in ``former_ids``; a box 2 cm
    beside it stays apart."""
    tracker = Tracker(TrackingConfig())
    part = {**_box(near=1.05), "id": 1, "distance_max_m": 1.15, "lateral_min_m": -0.05, "lateral_max_m": 0.15,
            "height_m": 0.12}
    beside = {**_box(near=1.0), "id": 2, "lateral_min_m": 0.17, "lateral_max_m": 0.3}
    result = tracker.update(_result([_box(near=1.0), part, beside], 0.0), _frame(0.0))
    assert len(result.obstacles) == 2 and "fused id 1 into id 0" in result.tracking["events"]
    fused, apart = sorted(tracker.query(0.0).obstacles, key=lambda o: o.lateral_min_m)
    assert (fused.id, fused.former_ids, apart.former_ids) == (0, (1,), ())
    assert [fused.distance_min_m, fused.distance_max_m, fused.lateral_min_m, fused.lateral_max_m] == \
        pytest.approx([1.0, 1.2, -0.1, 0.15])
    assert fused.height_m == pytest.approx(0.12)
    assert apart.lateral_min_m == pytest.approx(0.17)


@pytest.mark.parametrize("gap_s, near, revived", [(0.8, 1.0, True), (0.8, 1.5, False), (3.0, 1.0, False)])
def test_a_lost_track_comes_back_with_its_id(gap_s, near, revived):
    """With positional memory, a measured box lost in view (a low box a few frames miss) and seen again
    at its place within revive_s (2 s) is the same track; elsewhere, or later, a new one starts."""
    config = TrackingConfig(max_missed_frames=2, max_missed_s=10.0)
    tracker = Tracker(config, pose_mode="legs")
    tracker.update(_result([_box(near=1.0)], 0.0), _frame(0.0))
    for k in range(1, 4):
        tracker.update(_result([], 0.1 * k), _frame(0.1 * k))
    assert not tracker.tracks
    result = tracker.update(_result([_box(near=near)], gap_s), _frame(gap_s))
    assert (tracker.tracks[0].id == 0) == revived
    assert ("revived id 0" in result.tracking["events"]) == revived


def test_only_a_measured_look_revives_a_lost_track():
    """A speckle footprint where a measured track was lost starts a track of its own: it cannot vouch for
    the lost track's extent."""
    tracker = Tracker(TrackingConfig(max_missed_frames=2, max_missed_s=10.0), pose_mode="legs")
    tracker.update(_result([_box(near=1.0)], 0.0), _frame(0.0))
    for k in range(1, 4):
        tracker.update(_result([], 0.1 * k), _frame(0.1 * k))
    result = tracker.update(_result([_speckle(near=1.05)], 0.5), _frame(0.5))
    assert [t.id for t in tracker.tracks] == [1] and not result.tracking["events"]


@pytest.mark.parametrize("aside", [False, True])
def test_an_edge_a_track_never_saw_does_not_widen_its_gate(aside):
    """A footprint without height knows its near edge and has half a metre of doubt about its far one.
    A measured box on it joins it; one whose near edge lies as close but 1 m to the side is another
    obstacle: the far edge's doubt once opened the gate for all edges (simulated trial 68, seed 2026)."""
    tracker = Tracker(TrackingConfig(), pose_mode="legs")
    tracker.update(_result([_speckle(near=1.0)], 0.0), _frame(0.0))
    box = _box(near=1.05)
    if aside:
        box.update(distance_max_m=1.6, lateral_min_m=0.9, lateral_max_m=1.3, width_m=0.4)
    tracker.update(_result([box], 0.1), _frame(0.1))
    assert len(tracker.tracks) == (2 if aside else 1)
    assert any(t.id == 0 and t.measured != aside for t in tracker.tracks)


def test_crossability_changes_only_on_repeated_evidence():
    """One frame measuring the obstacle as not crossable does not turn the track away; three do."""
    tracker = Tracker(TrackingConfig(class_switch_frames=3))
    says = [True, False, True, True, False, False, False, True]
    crossable = []
    for k, flag in enumerate(says):
        box = {**_box(), "crossable": flag}
        (o,) = tracker.update(_result([box], 0.1 * k), _frame(0.1 * k)).obstacles
        crossable.append(o["crossable"])
    assert crossable == [True, True, True, True, True, True, False, False]


def test_far_border_gives_no_crossability_verdict():
    """Frames that cut the obstacle at the image's far border say nothing about its crossability: the query
    reports its far side unseen until a frame sees it whole, whose verdict then holds at once."""
    tracker = Tracker(TrackingConfig(class_switch_frames=3))
    cut = {**_box(near=1.6), "border": ["far"], "crossable": False}
    seen = []
    for k in range(4):
        tracker.update(_result([cut], 0.1 * k), _frame(0.1 * k))
        (o,) = tracker.query(0.1 * k).obstacles
        seen.append((o.far_side_seen, o.crossable))
    whole = {**_box(near=1.2), "crossable": True}
    tracker.update(_result([whole], 0.4), _frame(0.4))
    (o,) = tracker.query(0.4).obstacles
    seen.append((o.far_side_seen, o.crossable))
    assert seen == [(False, False)] * 4 + [(True, True)]


@pytest.mark.parametrize("cut_far, withdrawn", [(1.40, True), (1.21, False)])
def test_a_cut_look_beyond_the_far_edge_withdraws_the_verdict(cut_far, withdrawn):
    """A 96 cm box whose region stopped a row short of the far border in one frame looked 34 cm deep and
    crossable; the frames after it, cut by the border, reach beyond that far edge: the verdict is
    withdrawn (far side unseen, not crossable) until a whole look again. A cut look within the far edge
    (the border just at the box's end) leaves it."""
    tracker = Tracker(TrackingConfig(class_switch_frames=3))
    tracker.update(_result([{**_box(near=1.0), "crossable": True}], 0.0), _frame(0.0))   # far edge 1.2 m
    cut = {**_box(near=1.0), "distance_max_m": cut_far, "border": ["far"], "crossable": False}
    for k in range(1, 3):
        tracker.update(_result([cut], 0.1 * k), _frame(0.1 * k))
        (o,) = tracker.query(0.1 * k).obstacles
        assert (o.far_side_seen, o.crossable) == ((False, False) if withdrawn else (True, True))
    tracker.update(_result([{**_box(near=1.0), "crossable": True}], 0.3), _frame(0.3))
    (o,) = tracker.query(0.3).obstacles
    assert (o.far_side_seen, o.crossable) == (True, True)


def test_own_feet_are_not_tracked():
    """A detection lying on one of the user's feet (the frame's ``feet_m`` from the encoders) is no track,
    a box beside the foot is; the tracking section counts what it ignored."""
    tracker = Tracker(TrackingConfig())
    frame = _frame(0.1)
    frame.extras = {"feet_m": [[0.30, 0.56, 0.04, 0.14], [-0.2, 0.06, -0.14, -0.04]]}
    foot = {**_box(near=0.32), "distance_max_m": 0.55, "lateral_min_m": 0.05, "lateral_max_m": 0.15}
    box = {**_box(near=0.9), "id": 1}
    result = tracker.update(_result([foot, box], 0.1), frame)
    assert [o["distance_min_m"] for o in result.obstacles] == [pytest.approx(0.9)]
    assert result.tracking["own_feet_ignored"] == 1
    assert len(tracker.tracks) == 1


def test_own_leg_shadows_are_not_tracked():
    """A detection lying in the floor a leg hides from the camera (``legs_m``: a swinging shank seen
    against the floor lands well beyond the foot) is no track; counted apart from the feet."""
    tracker = Tracker(TrackingConfig())
    frame = _frame(0.1)
    frame.extras = {"feet_m": [[0.03, 0.29, 0.04, 0.14]], "legs_m": [[0.35, 0.70, 0.02, 0.16]]}
    shank = {**_box(near=0.52), "distance_max_m": 0.65, "lateral_min_m": 0.08, "lateral_max_m": 0.12}
    box = {**_box(near=0.9), "id": 1}
    result = tracker.update(_result([shank, box], 0.1), frame)
    assert [o["distance_min_m"] for o in result.obstacles] == [pytest.approx(0.9)]
    assert result.tracking["own_legs_ignored"] == 1 and "own_feet_ignored" not in result.tracking


@pytest.mark.parametrize("leg_key", ["legs_m", "legs_far_m"])
def test_a_hole_next_to_the_own_foot_and_leg_is_not_tracked(leg_key):
    """A detection without height lying partly on a foot and partly in a leg's shadow, near or far out
    (less than half on either, most of it on both), is floor hidden from the camera, not an obstacle; a
    measured detection with the same footprint is tracked."""
    extras = {"feet_m": [[0.30, 0.50, 0.00, 0.30]], leg_key: [[0.62, 0.75, 0.00, 0.30]]}
    hole = {"id": 0, "is_obstacle": True, "in_path": True, "visible": True, "border": [],
            "distance_min_m": 0.40, "distance_max_m": 1.00, "lateral_min_m": 0.00, "lateral_max_m": 0.30,
            "width_m": 0.30, "height_unknown": True, "crossable": False}
    assert max(_covered_share((0.40, 1.00, 0.00, 0.30), part, 0.05) for part in extras.values()) < 0.5
    tracker = Tracker(TrackingConfig())
    frame = _frame(0.1)
    frame.extras = extras
    result = tracker.update(_result([hole], 0.1), frame)
    assert result.obstacles == [] and not tracker.tracks
    assert result.tracking["shadows_ignored"] == 1
    measured = {**_box(near=0.40), "distance_max_m": 1.00, "lateral_min_m": 0.00, "lateral_max_m": 0.30}
    result = Tracker(TrackingConfig()).update(_result([measured], 0.1), frame)
    assert [o["distance_min_m"] for o in result.obstacles] == [pytest.approx(0.40)]


def test_the_far_shadow_of_a_raised_thigh_hides_only_detections_without_height():
    """The floor a thigh raised near the camera's height hides far out (``legs_far_m``) holds real
    obstacles ahead too: a measured box there is tracked, a detection without height is not."""
    frame = _frame(0.1)
    frame.extras = {"legs_far_m": [[0.40, 2.50, -0.30, 0.60]]}
    box = {**_box(near=0.9), "distance_max_m": 1.3}
    hole = {"id": 1, "is_obstacle": True, "in_path": True, "visible": True, "border": [],
            "distance_min_m": 1.5, "distance_max_m": 1.9, "lateral_min_m": 0.1, "lateral_max_m": 0.4,
            "width_m": 0.3, "height_unknown": True, "crossable": False}
    tracker = Tracker(TrackingConfig())
    result = tracker.update(_result([box, hole], 0.1), frame)
    assert [o["distance_min_m"] for o in result.obstacles] == [pytest.approx(0.9)]
    assert result.tracking["shadows_ignored"] == 1 and "own_legs_ignored" not in result.tracking


def test_a_tall_box_hides_the_floor_behind_it():
    """A detection without height (placed by its footprint) inside the floor a measured 16 cm box hides
    from a camera 0.85 m up (to 0.55 x 0.85 / 0.69 = 0.68 m) is the box seen through the ground's hole,
    not a second obstacle in its landing zone; one beyond that is tracked."""
    tracker = Tracker(TrackingConfig())
    box = {**_box(near=0.40), "distance_max_m": 0.55, "height_m": 0.16}
    tracker.update(_result([box], 0.0), _frame(0.0))
    footprint = {"id": 1, "is_obstacle": True, "in_path": True, "visible": True, "border": [],
                 "distance_min_m": 0.47, "distance_max_m": 0.65, "lateral_min_m": -0.08, "lateral_max_m": 0.08,
                 "width_m": 0.16, "height_unknown": True, "crossable": False}
    beyond = {**footprint, "id": 2, "distance_min_m": 0.75, "distance_max_m": 0.85}
    result = tracker.update(_result([box, footprint, beyond], 0.1), _frame(0.1))
    assert sorted(o["distance_min_m"] for o in result.obstacles) == [pytest.approx(0.40, abs=0.01),
                                                                    pytest.approx(0.75, abs=0.01)]
    assert result.tracking["shadows_ignored"] == 1


def test_the_floor_a_box_hides_is_its_shortest_shadow_so_far():
    """The floor a box hides beyond its far edge from a camera H = 0.85 m up is far x h / (H - h) (the
    ray over its top far edge meets the floor there). As the camera nears a 10 cm box the shadow shrinks,
    and the step query keeps the shortest one seen: from 1.2 m, 16 cm; from 0.8 m, 10.7 cm. A box
    reaching above the camera hides all the floor behind it (inf, left out of the result JSON)."""
    tracker = Tracker(TrackingConfig())
    t = 0.0
    for near in np.arange(1.0, 0.59, -0.05):
        result = tracker.update(_result([_box(near=float(near))], t), _frame(t))
        t += 0.1
    for near in (0.65, 0.7):  # farther again: the floor seen from nearer stays seen
        result = tracker.update(_result([_box(near=near)], t), _frame(t))
        t += 0.1
    (ahead,) = tracker.query(t).obstacles
    assert ahead.hidden_beyond_m == pytest.approx(0.8 * 0.1 / 0.75, abs=0.005)
    (entry,) = result.obstacles
    assert entry["track"]["hidden_beyond_m"] == pytest.approx(0.8 * 0.1 / 0.75, abs=0.005)
    tall = Tracker(TrackingConfig())
    result = tall.update(_result([{**_box(), "height_m": 0.9, "crossable": False}], 0.0), _frame(0.0))
    assert tall.query(0.0).obstacles[0].hidden_beyond_m == math.inf
    assert "hidden_beyond_m" not in result.obstacles[0]["track"]


def test_the_floor_hidden_behind_a_far_edge_that_restarts_is_measured_again():
    """Looks whose far edge was 15 cm short (a low box's top merging with the floor from afar) hid less
    floor behind it than the true far edge does: once the far edge restarts there (class_switch_frames
    looks in a row), the hidden floor is the new edge's, 1.0 x 0.1 / 0.75 m, not the short edge's
    0.85 x 0.1 / 0.75 m. A look cut by the image's far border shows no floor behind and counts nothing."""
    tracker = Tracker(TrackingConfig(class_switch_frames=3))
    t = 0.0
    for far in [0.85] * 10 + [1.0] * 4:
        tracker.update(_result([{**_box(near=0.8), "distance_max_m": far}], t), _frame(t))
        t += 0.1
    assert tracker.query(t).obstacles[0].hidden_beyond_m == pytest.approx(1.0 * 0.1 / 0.75, abs=0.005)
    cut = Tracker(TrackingConfig())
    cut.update(_result([{**_box(near=0.8), "distance_max_m": 1.0}], 0.0), _frame(0.0))
    cut.update(_result([{**_box(near=0.6), "distance_max_m": 0.8, "border": ["far"]}], 0.1), _frame(0.1))
    assert cut.query(0.1).obstacles[0].hidden_beyond_m == pytest.approx(1.0 * 0.1 / 0.75, abs=0.005)


@pytest.mark.parametrize("covered", [True, False])
def test_a_track_under_the_legs_is_hidden_not_missed(covered):
    """With positional memory (leg odometry here), a track that a leg's shadow covers is not expected in
    view: frames without its detection do not lose it. Uncovered, it is lost after max_missed_frames."""
    config = TrackingConfig(max_missed_frames=3, max_missed_s=10.0)
    tracker = Tracker(config, pose_mode="legs")
    tracker.update(_result([_box(near=0.9)], 0.0), _frame(0.0))
    for k in range(1, 8):
        frame = _frame(0.1 * k)
        frame.extras = {"legs_m": [[0.85, 1.15, -0.15, 0.15]] if covered else []}
        tracker.update(_result([], 0.1 * k), frame)
    assert (len(tracker.tracks) == 1) == covered


_LEG_OVER_PART = [0.85, 1.15, 0.10, 0.15]  # with the 5 cm margin it covers 3/7 of the footprint below
_LEG_OVER_ALL = [0.85, 1.15, -0.15, 0.15]


@pytest.mark.parametrize("measured, leg, kept", [
    (False, _LEG_OVER_PART, False), (False, _LEG_OVER_ALL, True), (True, _LEG_OVER_PART, True)])
def test_a_track_without_height_is_hidden_only_by_legs_over_most_of_it(measured, leg, kept):
    """With positional memory, a track without height that a leg's shadow covers only in part is expected
    in view and, not seen again, lost after max_missed_frames: a region of floor beside a swinging foot,
    seen once, was kept for ever and stopped the user between the feet (seed 2026 trial 56). Covered for
    the most part it is hidden, not missed; a measured track stays hidden by a partial cover."""
    config = TrackingConfig(max_missed_frames=3, max_missed_s=10.0)
    tracker = Tracker(config, pose_mode="legs")
    footprint = {"id": 0, "is_obstacle": True, "in_path": True, "visible": True, "border": [],
                 "distance_min_m": 0.9, "distance_max_m": 1.1, "lateral_min_m": -0.15, "lateral_max_m": 0.15,
                 "width_m": 0.3, "nearest_m": 0.9, "footprint_lateral_m": [-0.15, 0.15], "height_unknown": True,
                 "measurement": "footprint", "crossable": False}
    tracker.update(_result([_box(near=0.9) if measured else footprint], 0.0), _frame(0.0))
    assert len(tracker.tracks) == 1 and tracker.tracks[0].measured == measured
    assert 0.0 < _covered_share((0.9, 1.1, -0.15, 0.15), [_LEG_OVER_PART], config.own_foot_margin_m) < 0.5
    for k in range(1, 8):
        frame = _frame(0.1 * k)
        frame.extras = {"legs_m": [leg]}
        tracker.update(_result([], 0.1 * k), frame)
    assert (len(tracker.tracks) == 1) == kept


def _far_edges(fars, config=TrackingConfig(class_switch_frames=3)):
    tracker = Tracker(config)
    out = []
    for k, far in enumerate(fars):
        box = {**_box(near=0.8), "distance_max_m": far}
        (o,) = tracker.update(_result([box], 0.1 * k), _frame(0.1 * k)).obstacles
        out.append(o["distance_max_m"])
    return out


def test_far_edge_restarts_when_seen_farther_in_frames_in_a_row():
    """A low box's far side merges with the floor seen from afar: ten frames measure it 15 cm short,
    then the true far edge (1.0 m) appears. After class_switch_frames frames in a row beyond what the
    track explains it restarts at the new edge (a plain filter would still average in the short
    frames); a single frame reaching farther is a spike and moves nothing."""
    short, true = 0.85, 1.0
    far = _far_edges([short] * 10 + [true] * 4)
    assert far[10:12] == [pytest.approx(short, abs=1e-3)] * 2  # one or two frames: not yet evidence
    assert far[12:] == [pytest.approx(true, abs=0.005)] * 2
    spike = _far_edges([short] * 10 + [true] + [short] * 3)
    assert spike[10:] == [pytest.approx(short, abs=1e-3)] * 4
    plain = _far_edges([short] * 10 + [true] * 4, TrackingConfig(class_switch_frames=3, far_growth_sigmas=1e9))
    assert plain[13] < true - 0.03


def test_far_edge_held_out_of_the_filter_leaves_the_far_side_unseen():
    """While frames see the far edge beyond the track's (held out of the filter until class_switch_frames
    in a row), the step query gives no crossing verdict (``far_side_seen`` False): a 1.14 m strip first
    measured 7 cm deep must not be crossed on the 7 cm when it then leaves the view (seed 2026 trial
    256). A frame back at the track's edge settles it (a spike)."""
    tracker = Tracker(TrackingConfig(class_switch_frames=3))
    fars, queried = [0.87] * 6 + [1.05, 1.2, 0.87], []
    for k, far in enumerate(fars):
        box = {**_box(near=0.8), "distance_max_m": far}
        (o,) = tracker.update(_result([box], 0.1 * k), _frame(0.1 * k)).obstacles
        (q,) = tracker.query(0.1 * k).obstacles
        queried.append((o["distance_max_m"], q.distance_max_m, q.far_side_seen))
    assert [r for r, _, _ in queried] == [pytest.approx(0.87, abs=1e-3)] * 9
    assert [q for _, q, _ in queried] == [pytest.approx(0.87, abs=1e-3)] * 9
    assert [seen for _, _, seen in queried[5:]] == [True, False, False, True]


def test_far_edge_in_doubt_out_of_view_is_the_farthest_seen():
    """Out of view, no frame can settle a far edge held out of the filter: the step query then reports
    the farthest one seen, with a verdict (a 10.7 cm deep box tracked 2.2 cm deep stopped the user before
    it for good, seed 2026 trial 73; the 1.14 m strip of trial 256 is then too long to cross)."""
    config = TrackingConfig(class_switch_frames=3, max_missed_frames=3, max_missed_s=10.0)
    tracker = Tracker(config, pose_mode="legs")
    for k, far in enumerate([0.87] * 4 + [1.05, 1.2]):
        tracker.update(_result([{**_box(near=0.8), "distance_max_m": far}], 0.1 * k), _frame(0.1 * k))
    (in_view,) = tracker.query(0.5).obstacles
    assert in_view.visible and not in_view.far_side_seen
    assert in_view.distance_max_m == pytest.approx(0.87, abs=1e-3)
    frame = _frame(0.6)
    frame.extras = {"legs_m": [[0.75, 1.30, -0.15, 0.15]]}  # a leg hides it: not expected in view
    tracker.update(_result([], 0.6), frame)
    (hidden,) = tracker.query(0.6).obstacles
    assert not hidden.visible and hidden.far_side_seen
    assert hidden.distance_max_m == pytest.approx(1.2, abs=1e-3)


def test_step_query_refuses_stale_missing_and_groundless_answers():
    """The query is trustworthy only with a fresh frame, a ground plane and (positional) a pose."""
    tracker = Tracker()
    assert tracker.query(0.0).reasons == ("no frame yet",)
    tracker.update(_result([_box()], 0.0), _frame(0.0))
    fresh = tracker.query(0.1)
    assert fresh.trustworthy and fresh.nearest_in_path().distance_min_m == pytest.approx(1.0, abs=1e-6)
    assert tracker.query(1.0).reasons == ("stale",)
    tracker.update(_result([], 1.0, ground=False), _frame(1.0))
    assert "no ground" in tracker.query(1.05).reasons

    class NoPose:
        def sample(self, frame):
            return PoseSample(None, "recorded", 0.0, "tracking camera lost")

    positional = Tracker(pose_mode="recorded", pose_source=NoPose())
    result = positional.update(_result([_box()], 0.0), _frame(0.0))
    # the frame's obstacle is still reported, but nothing is kept without a pose
    assert [o["distance_min_m"] for o in result.obstacles] == [1.0] and not positional.tracks
    assert result.tracking["pose_source"] == "lost" and result.camera_pose is None
    assert result.tracking["pose_problem"] == "tracking camera lost"
    query = positional.query(0.05)
    assert not query.trustworthy and "pose lost" in query.reasons


def test_positional_memory_survives_frames_without_ground():
    """Frames that found no ground (an accelerometer shaken by the step, say) see nothing: the tracks
    are kept, not lost, the heading comes from the pose, not the shaken accelerometer, and the
    query says there is no ground."""
    scene = _scene(frame_count=12)
    tracker = _positional()
    run = []
    for frame, result in _perceived(scene):
        result = copy.deepcopy(result)
        if 4 <= frame.index < 11:
            result.ground, result.obstacles = {"detected": False, "reason": "no plane within 30 deg of the up vector"}, []
            frame = type(frame)(**{**frame.__dict__, "accel": np.array([0.0, 9.0, -14.0])})
        run.append((tracker.update(result, frame).to_json(), tracker.query(frame.t)))
    ids = lambda r: {o["id"] for o in r["obstacles"] if o["is_obstacle"] and "merged_from" not in o}  # noqa: E731
    assert ids(run[3][0]) and ids(run[3][0]) <= ids(run[10][0]) and ids(run[3][0]) <= ids(run[11][0])
    assert not any("turn" in e or "lost" in e for r, _ in run for e in r["tracking"]["events"])
    assert all("no ground" in q.reasons for r, q in run[4:11])
    # while blind, the boxes are still re-expressed as the walk goes on
    truth = scene.box_footprints(10)[0, 0]
    near = min(o["distance_min_m"] for o in run[10][0]["obstacles"] if o["is_obstacle"] and "distance_min_m" in o)
    assert near == pytest.approx(truth, abs=0.02)


@pytest.mark.parametrize("tilt_deg, rise_m", [(7.0, 0.0), (2.0, 0.06)])
@pytest.mark.parametrize("tilted_frames, change_s, rejected, changed", [
    (1, 1.0, [5], []), (3, 1.0, [5, 6, 7], []),
    (3, 0.1, [5, 6, 8, 9], [7, 10]),   # the ground after 0.13 s, and the floor after it a change back
])
def test_a_ground_plane_that_jumps_is_not_used(tilted_frames, change_s, rejected, changed, tilt_deg, rise_m):
    """Frames whose ground plane turned 7 deg, or rose 6 cm, against the last frame's (through the recorded
    pose: a patch off the floor taken for the ground), with detections measured against it (15 frames a
    second): blind (their detections ignored, the pose placed with the map's up, the query untrustworthy),
    and the recorded poses after them are no jumps; the same plane for ground_change_s is the ground now."""
    scene = _scene(frame_count=14)
    tracker = _positional(ground_change_s=change_s)
    tilted = range(5, 5 + tilted_frames)
    turn = math.radians(tilt_deg)
    c, s = math.cos(turn), math.sin(turn)
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    run = []
    for frame, result in _perceived(scene):
        result = copy.deepcopy(result)
        if frame.index in tilted:
            normal = rotation @ np.asarray(result.ground["normal_camera"])
            result.ground = {**result.ground, "normal_camera": normal.tolist(),
                             "camera_height_m": result.ground["camera_height_m"] + rise_m}
            result.obstacles = [{**_box(near=1.0 + 0.1 * k), "id": k, "lateral_min_m": -0.6 + 0.3 * k,
                                 "lateral_max_m": -0.5 + 0.3 * k} for k in range(4)]
        run.append((tracker.update(result, frame).to_json(), tracker.query(frame.t)))
    assert [k for k, (r, _) in enumerate(run) if "ground_rejected" in r["tracking"]] == rejected
    assert all("no ground" in q.reasons for k, (_, q) in enumerate(run) if k in rejected)
    recorded = [r["camera_pose"]["source"] == "recorded" and "pose_problem" not in r["tracking"] for r, _ in run]
    assert all(recorded[:7])
    assert [k for k, (r, _) in enumerate(run)
            if any(e.startswith("ground changed") for e in r["tracking"]["events"])] == changed
    ids = lambda r: {o["id"] for o in r["obstacles"] if "merged_from" not in o}  # noqa: E731
    if not changed:   # the junk measured against the tilted planes never became a track
        assert all(recorded)
        assert ids(run[-1][0]) <= ids(run[4][0]) | {max(ids(run[4][0]), default=-1) + 1}
        truth = scene.box_footprints(13)[0, 0]
        near = min(o["distance_min_m"] for o in run[-1][0]["obstacles"] if o["is_obstacle"] and "distance_min_m" in o)
        assert near == pytest.approx(truth, abs=0.02)


@pytest.mark.parametrize("pattern, rejected, changed", [
    ({5: 7.0, 6: 14.0, 7: 21.0}, [5, 6, 7], []),           # three other planes, each unlike the one before
    ({5: 7.0, 6: None, 7: 7.0, 8: 7.0}, [5, 9, 10], [7, 11]),  # a frame without ground pauses the time
    ({**dict.fromkeys(range(5, 14)), 14: 7.0}, [14], []),  # 0.6 s without ground: still compared
])
def test_only_the_same_other_plane_for_a_while_is_the_ground_now(pattern, rejected, changed):
    """Frames whose ground turned against the last accepted one by the tilts given (None: no ground found),
    ground_change_s 0.1 s at 15 frames a second: planes that disagree with each other never become the
    ground; frames without ground pause the time the same plane has been seen, and after them the ground
    is still compared with the last frames' (the pose is continuous); the floor after a change is a
    change back."""
    scene = _scene(frame_count=16)
    tracker = _positional(ground_change_s=0.1)
    run = []
    for frame, result in _perceived(scene):
        result = copy.deepcopy(result)
        if frame.index in pattern and pattern[frame.index] is None:
            result.ground, result.obstacles = {"detected": False, "reason": "no plane found"}, []
        elif frame.index in pattern:
            c, s = math.cos(math.radians(pattern[frame.index])), math.sin(math.radians(pattern[frame.index]))
            normal = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]) @ np.asarray(result.ground["normal_camera"])
            result.ground = {**result.ground, "normal_camera": normal.tolist()}
        run.append(tracker.update(result, frame).to_json())
    assert [k for k, r in enumerate(run) if "ground_rejected" in r["tracking"]] == rejected
    assert [k for k, r in enumerate(run) if any(e.startswith("ground changed") for e in r["tracking"]["events"])] \
        == changed


def test_fused_mode_rejects_a_visual_jump():
    """Fused mode: a 30 cm jump of the visual pose between frames is replaced by the legs' step."""
    scene = _scene(frame_count=30)

    class Jumpy(RecordedPoses):
        def sample(self, frame):
            sample = super().sample(frame)
            if frame.index >= 15:
                pose = sample.pose
                sample = PoseSample(type(pose)(position=pose.position + [0.3, 0.0, 0.0],
                                               orientation_wxyz=pose.orientation_wxyz), "odometry", 0.9)
            return sample

    view = make_tracker("positional", PerceptionConfig()).view
    run = _track(scene, Tracker(pose_mode="fused", pose_source=Jumpy(), view=view), steps=True)
    jumps = [r["index"] for _, r, _ in run if any("jumped" in e for e in r["tracking"]["events"])]
    assert jumps == [15]
    assert run[15][1]["camera_pose"]["source"] == "legs"
    for frame, result, _ in run:
        truth = scene.box_footprints(frame.index)
        for o in result["obstacles"]:
            if o["is_obstacle"] and "distance_min_m" in o and "merged_from" not in o and truth[0, 1] > TRAILING:
                k = _box_of(scene, frame, o)
                assert k is not None and abs(o["distance_min_m"] - truth[k, 0]) < 0.03


@pytest.mark.parametrize("jump_frames", [2, 30])
def test_a_recorded_pose_that_jumps_is_bridged_then_the_memory_rebuilt(jump_frames):
    """Recorded poses that jump 50 cm to the side (a T265 relocalising): the jumped frames are bridged,
    the obstacles stay where they are and the step query says the pose is not trustworthy; a jump that
    lasts past max_pose_gap_s drops the memory, which is rebuilt at the new pose and trusted again."""
    scene = _scene(frame_count=40)

    class Jumpy(RecordedPoses):
        def sample(self, frame):
            sample = super().sample(frame)
            if 15 <= frame.index < 15 + jump_frames:
                pose = sample.pose
                sample = PoseSample(type(pose)(position=pose.position + [0.0, 0.5, 0.0],
                                               orientation_wxyz=pose.orientation_wxyz), "recorded", 1.0)
            return sample

    view = make_tracker("positional", PerceptionConfig()).view
    run = _track(scene, Tracker(pose_mode="recorded", pose_source=Jumpy(), view=view))
    bridged = [r["index"] for _, r, _ in run if any("pose bridged: pose jumped" in e for e in r["tracking"]["events"])]
    gap_frames = int(TrackingConfig().max_pose_gap_s * scene.fps)
    assert bridged == list(range(15, 15 + min(jump_frames, gap_frames + 1)))
    assert all(not q.trustworthy for _, r, q in run if r["index"] in bridged)
    for frame, result, _ in run[:bridged[-1] + 1]:   # the bridged frames too: the obstacles stay put
        truth = scene.box_footprints(frame.index)
        for o in result["obstacles"]:
            if o["is_obstacle"] and "distance_min_m" in o and "merged_from" not in o and truth[0, 1] > TRAILING:
                k = _box_of(scene, frame, o)
                assert k is not None and abs(o["distance_min_m"] - truth[k, 0]) < 0.03
    lost = [r["index"] for _, r, _ in run if any("pose lost" in e for e in r["tracking"]["events"])]
    assert bool(lost) == (jump_frames > gap_frames + 1)
    if lost:
        assert run[-1][2].trustworthy and run[-1][1]["obstacles"]


def test_a_slow_camera_walking_fast_is_no_pose_jump():
    """3 frames a second at 0.6 m/s: 20 cm a frame from the first step on, which no velocity predicts
    before two poses have given one; smooth motion is never taken for a jump."""
    scene = _scene(frame_count=8, fps=3.0, speed=0.6)
    view = make_tracker("positional", PerceptionConfig()).view
    run = _track(scene, Tracker(pose_mode="recorded", pose_source=RecordedPoses(), view=view))
    assert not any("jumped" in e for _, r, _ in run for e in r["tracking"]["events"])
    assert all(r["camera_pose"]["source"] == "recorded" for _, r, _ in run)


def test_a_step_cut_does_not_change_what_is_tracked():
    """A low box whose top runs into a taller, wider box: perception cuts it at the step in some frames
    (the parts follow the whole, ``merged_by: "step"``); the tracker takes the whole, so every tracked
    frame is what it is with the step cut off."""
    from dataclasses import replace

    from exocross.pipeline import DemoBox

    small = DemoBox(x=1.2, y=0.0, length=0.10, width=0.16, height=0.05, color=(200.0, 60.0, 40.0))
    large = DemoBox(x=1.45, y=0.0, length=0.40, width=0.60, height=0.30, color=(40.0, 90.0, 200.0))
    scene = _scene(boxes=(small, large), frame_count=30)
    config = PerceptionConfig()
    uncut = replace(config, measure=replace(config.measure, split_step_height_m=0.0))
    runs, cuts = [], 0  # the frames cut within 0.8 m in the run with the step cut
    for perception_config in (config, uncut):
        perception, tracker = Perception(perception_config), _positional()
        tracked = []
        for frame in FrameSourceDemo(scene, device="cpu"):
            result = perception.process(frame)
            for whole in (o for o in result.obstacles if o.get("merged_by") == "step"):
                near, far = sorted((o for o in result.obstacles if o["id"] in whole["merged_from"]),
                                   key=lambda o: o["distance_min_m"])
                # the whole as wide as the pair; at 0.25-0.8 m (issue 14's range) each part as wide as its box
                assert whole["width_m"] > large.width - 0.02
                if near["distance_min_m"] <= 0.8:
                    # 2.1 cm worst in this walk (one frame at 0.38 m); 1.2 cm on the still hard cases
                    assert abs(near["width_m"] - small.width) <= 0.025 and far["width_m"] > large.width - 0.02
                    cuts += 1
            tracked.append(tracker.update(result, frame).to_json())
        runs.append(tracked)
    assert cuts >= 10
    for with_cut, without in zip(*runs):
        with_cut.pop("timing_ms", None)
        without.pop("timing_ms", None)
        assert with_cut == without


def test_bad_detections_are_ignored():
    """A candidate with NaN extents starts no track and breaks nothing."""
    tracker = Tracker()
    bad = _box()
    bad["distance_min_m"] = float("nan")
    result = tracker.update(_result([bad, _box(near=1.5)], 0.0), _frame(0.0))
    assert [o["distance_min_m"] for o in result.obstacles] == [1.5]


def test_unknown_height_is_never_crossable():
    """An obstacle measured without a height (no valid depth on its top) keeps its distances, has no
    height, is not crossable, and the decision does not cross it."""
    tracker = Tracker()
    box = _box()
    del box["height_m"]
    for k in range(3):
        result = tracker.update(_result([dict(box)], 0.1 * k), _frame(0.1 * k))
    (o,) = result.obstacles
    assert o["distance_min_m"] == pytest.approx(1.0, abs=1e-3) and "height_m" not in o
    assert o["crossable"] is False and result.path["decision"] == "turn"
    (ahead,) = tracker.query(0.25).obstacles
    assert not ahead.measured and not ahead.crossable


def test_config_validation():
    with pytest.raises(Exception, match="tracking.turn_deg"):
        PerceptionConfig.from_dict({"tracking": {"turn_deg": 0.0}})
    with pytest.raises(Exception, match="pose mode"):
        Tracker(pose_mode="gps")


def _map_positions(recording, **tracking):
    """Positional tracking with the recording's poses: per track id, the map position of every
    frame's own footprint centre, for the frames that saw the whole footprint (no ``border``: neither the
    image's nor where the depth ends)."""
    source = open_source(recording)
    perception = Perception()
    tracker = make_tracker("positional", PerceptionConfig.from_dict({"tracking": tracking}))
    seen = {}
    with source:
        for frame in source:
            result = tracker.update(perception.process(frame), frame).to_json()
            assert result["camera_pose"]["source"] == "recorded"
            for o in result["obstacles"]:
                if o["is_obstacle"] and "measured" in o and not o["border"]:
                    seen.setdefault(o["id"], []).append(o["track"]["seen_map_xy_m"])
    return {k: np.array(v) for k, v in seen.items()}


def _robust_spread(positions: np.ndarray) -> float:
    """Median distance of a track's positions from their median [m]: one wrong association in
    a dozen frames does not dominate it."""
    return float(np.median(np.linalg.norm(positions - np.median(positions, axis=0), axis=1)))


@pytest.mark.realdata
def test_tum_positional_world_positions_agree(realdata):
    """Mocap poses on TUM fr1/rpy (handheld, turning fast: the turn, pose-jump and ground-jump rules are
    off, as they are meant for walking): desk objects seen whole in 3 or more frames stay put on the map
    (Kinect v1 depth at 320x240, segmentation of desk clutter). Measured here: median 2.1 cm, upper
    quartile 3.3 cm, worst 4.5 cm over 7 tracks (2.4 / 4.5 / 4.9 before the trims of 9e5c76b). "Whole" excludes a look that reaches where the
    registered depth ends (no depth in rows 1-16 and columns 303-319): that look's footprint centre
    moves with the view, not with the object. Before such looks were flagged (``border``), the test
    counted 23 tracks seen whole 5 times, spread 4.1 / 6.0 / 12 cm, and its worst track was a cut
    fragment beside the right depth edge whose spread any small change of measurement moved to 17-20
    cm."""
    # handheld, turning fast: the turn, pose-jump and ground-jump rules are for walking (the rpy rotations
    # move the camera's place on the map up to 1 m within 0.6 s, and the ground's normal turned into the
    # world by the poses 5-16 deg between frames, which walking never does; with the ground rules on, the
    # plane taken for the ground switches between the desk and the floor 73 cm below so often that only 9
    # tracks were seen whole 5 times, spread 1.9 / 2.7 / 4.7 cm, before cut looks were flagged)
    seen = _map_positions(realdata / "recordings" / "tum_fr1_rpy_desk", turn_deg=180.0, jump_m=10.0,
                          ground_jump_deg=180.0, ground_jump_m=10.0)
    spreads = [_robust_spread(v) for v in seen.values() if len(v) >= 3]
    assert len(spreads) >= 5
    assert np.median(spreads) < 0.045, spreads
    assert np.percentile(spreads, 75) < 0.08, spreads
    assert max(spreads) < 0.15, spreads


@pytest.mark.realdata
def test_polylidar_obstacles_world_positions_agree(realdata):
    """T265 poses on the basement recording (5 frames seconds apart, pitch 3-33 deg): obstacles seen
    in several frames agree on the map within 10 cm; the T265-to-D435 mount is not recorded and
    taken as parallel, good to 2-3 deg, which is several cm at 2 m."""
    source = open_source(realdata / "recordings" / "polylidar_d435_basement")
    perception = Perception()
    tracker = make_tracker("positional", PerceptionConfig())
    seen = {}
    with source:
        for frame in source:
            result = tracker.update(perception.process(frame), frame).to_json()
            for o in result["obstacles"]:
                if o["is_obstacle"] and "measured" in o:
                    seen.setdefault(o["id"], []).append(o["track"]["seen_map_xy_m"])
    repeated = [np.array(v) for v in seen.values() if len(v) >= 3]
    assert repeated
    assert max(_robust_spread(v) for v in repeated) < 0.10


@pytest.mark.realdata
def test_tum_odometry_mode_poses_every_frame(realdata):
    """``--tracking odometry`` on TUM fr1/rpy with the mocap poses removed from the frames: every
    result carries the odometry pose it used, and that trajectory agrees with the mocap (ATE after
    aligning the first frame; docs/odometry.md has the full evaluation)."""
    import dataclasses

    from exocross.pipeline.geometry import matrix_from_quaternion_wxyz

    def matrix(pose):
        m = np.eye(4)
        m[:3, :3] = matrix_from_quaternion_wxyz(pose["orientation_wxyz"])
        m[:3, 3] = pose["position"]
        return m

    source = open_source(realdata / "recordings" / "tum_fr1_rpy_desk")
    perception = Perception()
    tracker = make_tracker("odometry", PerceptionConfig())
    truth, estimate = [], []
    with source:
        for frame in source:
            blind = dataclasses.replace(frame, pose=None)
            result = tracker.update(perception.process(blind), blind).to_json()
            assert result["camera_pose"]["source"] == "odometry"
            truth.append(matrix(frame.pose.to_json()))
            estimate.append(matrix(result["camera_pose"]))
    align = truth[0] @ np.linalg.inv(estimate[0])
    errors = [np.linalg.norm((align @ e)[:3, 3] - g[:3, 3]) for e, g in zip(estimate, truth)]
    assert len(errors) == 100 and math.sqrt(np.mean(np.square(errors))) < ODOMETRY_ATE_M


def test_an_edge_cut_by_the_border_widens_what_is_reported():
    """A wide detection cut at the right image border, matched to a track that lay left of the corridor:
    the obstacle reaches at least to where the frame saw it (a cut edge is a bound), so it is reported
    and queried in the corridor. Before, the unseen right edge kept the track's old value and the path
    was called free (polylidar basement frame 3, --tracking visual)."""
    tracker = Tracker(TrackingConfig())
    aside = {**_box(near=1.2), "distance_max_m": 1.6, "lateral_min_m": 0.5, "lateral_max_m": 1.0, "width_m": 0.5}
    (o,) = tracker.update(_result([aside], 0.0), _frame(0.0)).obstacles
    assert not o["in_path"]
    cut = {**aside, "border": ["right"], "lateral_min_m": -0.9, "width_m": 1.9}
    result = tracker.update(_result([cut], 0.1), _frame(0.1))
    (o,) = result.obstacles
    assert len(tracker.tracks) == 1
    assert o["lateral_min_m"] <= -0.9 + 1e-6 and o["lateral_max_m"] >= 0.95
    assert o["in_path"] and result.path["decision"] != "walk"
    (ahead,) = tracker.query(0.1).obstacles
    assert ahead.in_path and ahead.lateral_min_m <= -0.9 + 1e-6


@pytest.mark.realdata
def test_polylidar_tracked_decisions_agree_with_perception(realdata):
    """Visual tracking on the basement frames (seconds apart, the camera moving): the tracked path decision
    is perception's own, turn in every frame, the boxes about 1.2 m ahead in the corridor; tracks beside the
    corridor matched with wide border-cut regions once made it walk in frames 3-4."""
    source = open_source(realdata / "recordings" / "polylidar_d435_basement")
    perception = Perception()
    tracker = make_tracker("visual", PerceptionConfig())
    with source:
        for frame in source:
            result = perception.process(frame)
            own = result.path["decision"]
            assert tracker.update(result, frame).path["decision"] == own == "turn", frame.index
