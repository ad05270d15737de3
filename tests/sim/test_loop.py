"""The closed loop: the MuJoCo exoskeleton walks a course with rendering, perception and tracking in the loop."""

from dataclasses import replace

import pytest

pytest.importorskip("mujoco")

from exocross.pipeline.perception import PerceptionConfig  # noqa: E402
from exocross.sim.camera import SimCameraConfig  # noqa: E402
from exocross.sim.loop import Course, TrialConfig, run_trial  # noqa: E402
from exocross.sim.model import CourseBox  # noqa: E402

# Small images and a low frame rate keep a trial within tens of seconds on the 2-core CPU: perception,
# not the physics, is the cost (about 0.4 s a frame there).
_PERCEPTION = PerceptionConfig()
CONFIG = TrialConfig(camera=SimCameraConfig(width=212, height=120, fx=106.5, fy=106.5), camera_rate_hz=10.0,
                     perception=replace(_PERCEPTION, ground=replace(_PERCEPTION.ground, self_zone_m=0.40)),
                     max_steps=8, max_holds=2)
CROSSING_PHASES = ("CROSS_AFFECTED", "CROSS_ABLED")


def test_crosses_a_box():
    """A 9 cm high, 12 cm deep box 1.4 m ahead: seen from more than 0.8 m, crossed affected leg first and then
    the abled leg, with both feet at least 2 cm clear of it, and nothing but it triggers a crossing."""
    course = Course(boxes=(CourseBox(x=1.4, y=0.0, length=0.12, width=0.5, height=0.09),), crossable=(True,))
    result = run_trial(course, CONFIG, seed=1)
    outcome = result.obstacles[0]
    assert result.success, result.transitions
    assert outcome.crossed and not outcome.contact and outcome.min_clearance_m >= 0.02
    assert result.artifact_crossings == 0
    assert outcome.detection_distance_m is not None and outcome.detection_distance_m > 0.8
    crossing = result.phases.index("CROSS_AFFECTED")
    assert result.phases[crossing:crossing + 2] == CROSSING_PHASES


def test_trailing_foot_leaves_a_box_forward():
    """A 12 cm high, 15 cm deep box: after the crossing, the affected foot's next step (its toe still on the
    floor as the knee folds) keeps 2 cm from the box's far face; a knee-first lift there brought the
    rising heel within 1.4 cm of it (seed 2026's trials came within 0.8 cm)."""
    course = Course(boxes=(CourseBox(x=1.5, y=0.0, length=0.15, width=0.4, height=0.12),), crossable=(True,))
    result = run_trial(course, CONFIG, seed=3)
    outcome = result.obstacles[0]
    assert result.success, result.transitions
    assert outcome.crossed and not outcome.contact and outcome.min_clearance_m >= 0.02


def test_a_box_keeps_its_track_and_near_edge_with_a_toe_close_to_it():
    """The paper's main failure: a 12.8 cm high, 18.3 cm deep box (default trial 181's) whose approach
    brings a toe within 3 cm of its near face. In that frame the box is still its first track and its
    near edge within 2 cm of the truth, and it is crossed."""
    course = Course(boxes=(CourseBox(x=1.46, y=0.0, length=0.183, width=0.6, height=0.128),), crossable=(True,))
    result = run_trial(course, CONFIG, seed=3)
    outcome = result.obstacles[0]
    assert result.success, result.transitions
    assert outcome.crossed and not outcome.contact
    assert outcome.toe_close_frames >= 1 and outcome.toe_close_same_track == outcome.toe_close_frames
    assert outcome.toe_close_near_error_m <= 0.02


def test_box_too_high_ends_in_turn_or_stop():
    """A 35 cm high box 1.3 m ahead: TURN or STOP before it, never a crossing step, no contact."""
    course = Course(boxes=(CourseBox(x=1.3, y=0.0, length=0.2, width=0.6, height=0.35),), crossable=(False,))
    result = run_trial(course, CONFIG, seed=2)
    assert result.final_phase in ("TURN", "STOP")
    assert not any(p in CROSSING_PHASES for p in result.phases)
    assert not result.obstacles[0].contact and not result.obstacles[0].crossed
    assert result.obstacles[0].success


def test_crosses_a_box_and_the_low_box_hidden_behind_it():
    """A 12 cm box and, 4 cm behind it, a 3.5 cm box wholly in its occlusion shadow at the start (no
    single frame from there sees it): the approach brings the low box into view before the crossing, so
    the step carries the foot over both, and neither is touched."""
    from exocross.sim.courses import shadow_hidden_share
    from exocross.sim.model import SimModelConfig

    first = CourseBox(x=1.45, y=0.0, length=0.10, width=0.5, height=0.12)
    low = CourseBox(x=1.45 + 0.05 + 0.04 + 0.035, y=0.0, length=0.07, width=0.3, height=0.035)
    body = SimModelConfig()
    assert shadow_hidden_share(first, low, body.camera_ahead_of_hip_m, body.camera_height_m) == 1.0
    result = run_trial(Course(boxes=(first, low), crossable=(True, True)), CONFIG, seed=5)
    assert result.success, result.transitions
    for outcome in result.obstacles:
        assert outcome.crossed and not outcome.contact and outcome.min_clearance_m >= 0.02
    assert result.obstacles[1].detection_distance_m is not None
    assert result.artifact_crossings == 0
    # the crossing was planned on the pair: its depth and height against the pair's, within 2 cm
    (near, depth, height), = result.crossing_errors_m
    assert abs(near) <= 0.02 and abs(depth) <= 0.02 and abs(height) <= 0.01


def test_heels_land_beyond_a_low_box_still_hidden_at_the_crossing():
    """A 15 cm box, 11 cm deep, and 4.5 cm behind it a 2.5 cm box that no frame before the crossing sees
    (simulated trial 7 of ``--scenarios shadowed``, seed 2026): the crossing is planned over the first box
    alone (its depth 9 cm short of the pair's), and with the paper's landing, 5 cm beyond the far edge,
    the heel came down on the low box (every seed tried). The heels now land beyond the 12 cm of floor
    the first box hides from the camera, clear of the low box."""
    from exocross.control.controller import BEYOND_HIDDEN_FLOOR

    first = CourseBox(x=1.53, y=0.0, length=0.11, width=0.5, height=0.15)
    low = CourseBox(x=1.53 + 0.055 + 0.045 + 0.026, y=0.0, length=0.052, width=0.39, height=0.025)
    result = run_trial(Course(boxes=(first, low), crossable=(True, True)), CONFIG, seed=1)
    (near, depth, height), = result.crossing_errors_m
    assert depth < -0.08  # planned on the first box alone: the low one was still hidden
    assert result.success, result.transitions
    for outcome in result.obstacles:
        assert outcome.crossed and not outcome.contact and outcome.min_clearance_m >= 0.02
    assert BEYOND_HIDDEN_FLOOR in result.crossing_reasons[0]


def test_a_box_is_first_detected_by_an_obstacle_beside_it_not_off_to_the_side():
    """The metrics' first detection of a box: a reported obstacle at its near edge's distance whose lateral
    extent reaches the box's, not one at the same distance 20 cm or more off to the side (a footprint far
    to the right took a 2 cm box's first track in trial 66 of seed 2026, so its toe-close frame counted a
    lost track)."""
    import numpy as np

    from exocross.sim.loop import _Loop

    class Body:
        def camera_position(self):
            return np.array([0.2, 0.0, 0.85])

    loop = _Loop.__new__(_Loop)
    loop.sim = Body()
    loop.course = Course(boxes=(CourseBox(x=1.6, y=0.0, length=0.2, width=0.5, height=0.05),), crossable=(True,))
    loop.first_track, loop.detection = [None], [None]
    beside = {"id": 7, "is_obstacle": True, "distance_min_m": 1.3, "lateral_min_m": 0.45, "lateral_max_m": 1.2}
    loop._note_detections([beside])
    assert loop.first_track == [None] and loop.detection == [None]
    on_it = {"id": 9, "is_obstacle": True, "distance_min_m": 1.31, "lateral_min_m": -0.2, "lateral_max_m": 0.26}
    loop._note_detections([beside, on_it])
    assert loop.first_track == [9] and loop.detection[0] == pytest.approx(1.3)

