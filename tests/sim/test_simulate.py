"""``exocross simulate``: randomised trials, the summary's SPEC keys, the plots, failures saved as recordings."""

import json

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("matplotlib")

from exocross.pipeline.cli import main  # noqa: E402
from exocross.pipeline.recording import FrameSourceRecording  # noqa: E402
from exocross.sim.cli import base_trial_config  # noqa: E402
from exocross.control.planner import crossable_from_window, crossing_window  # noqa: E402
from exocross.sim.courses import CourseConfig, crossable_for, random_trial  # noqa: E402
from exocross.sim.errors import SimConfigError  # noqa: E402
from exocross.sim.metrics import summarize  # noqa: E402

BASE = base_trial_config("cpu", "212x120", 10.0, None)


def test_trials_are_reproducible_and_within_the_ranges():
    """Draw the same trial for the same (seed, index), sizes within the issue's ranges, intent per scenario,
    every box meant to be crossed crossable by the exoskeleton with 2 cm of perception error."""
    config = CourseConfig()
    trials = [random_trial(i, 7, BASE, config) for i in range(40)]
    assert random_trial(5, 7, BASE, config) == trials[5]
    assert random_trial(5, 8, BASE, config).seed != trials[5].seed
    scenarios = {t.scenario for t in trials}
    assert scenarios == {"cross", "pair", "too_high", "too_long"}
    for trial in trials:
        boxes = trial.course.boxes
        assert len(boxes) == (2 if trial.scenario == "pair" else 1)
        assert all(trial.course.crossable) == (trial.scenario in ("cross", "pair"))
        for box in boxes:
            assert config.width_m[0] <= box.width <= config.width_m[1]
            if trial.scenario in ("cross", "pair"):
                assert 0.02 <= box.height <= 0.20 and 0.03 <= box.length <= 0.30
                assert crossable_for(BASE.exo, box.height, box.length, 0.02, 0.005)
        if trial.scenario == "too_high":
            assert boxes[0].height >= 0.30
        if trial.scenario == "too_long":
            assert boxes[0].length >= 0.80
        assert trial.config.body.camera_height_m == trial.config.perception.ground.mount_height_m
        assert 45.0 <= trial.config.body.camera_pitch_deg <= 60.0


def test_the_shadowed_scenario_is_drawn_only_when_asked():
    """The default mix never draws ``shadowed`` (and its trials are those of the mix without it);
    ``--scenarios shadowed`` draws a box 10-20 cm high with a low box 2-6 cm behind it, the two crossable
    in one step, the low one mostly hidden at the start."""
    from exocross.sim.cli import course_config
    from exocross.sim.courses import SCENARIOS

    assert {random_trial(i, 2026, BASE).scenario for i in range(60)} == set(SCENARIOS) - {"shadowed"}
    four = CourseConfig(scenario_weights=(0.55, 0.15, 0.15, 0.15))
    assert all(random_trial(i, 2026, BASE) == random_trial(i, 2026, BASE, four) for i in range(10))
    config = course_config("shadowed")
    trials = [random_trial(i, 2026, BASE, config) for i in range(12)]
    hidden = []
    for trial in trials:
        first, low = trial.course.boxes
        assert trial.scenario == "shadowed" and trial.course.crossable == (True, True)
        assert 0.10 <= first.height <= 0.20 and 0.02 <= low.height <= 0.05
        assert low.y == first.y and low.width <= first.width
        gap = (low.x - low.length / 2) - (first.x + first.length / 2)
        assert 0.02 <= gap <= 0.06
        assert crossable_for(BASE.exo, first.height, (low.x + low.length / 2) - (first.x - first.length / 2),
                             0.02, 0.005)
        hidden.append(trial.draws["shadow_hidden_share"])
    assert sum(h == 1.0 for h in hidden) >= 8
    assert course_config("cross,pair").scenario_weights == (1.0, 1.0, 0.0, 0.0, 0.0)
    assert CourseConfig(scenario_weights=(0.5, 0.5, 0.0, 0.0)).scenario_weights == (0.5, 0.5, 0.0, 0.0, 0.0)


def test_shadow_hidden_share_matches_the_geometry():
    """A 20 cm box whose far edge is 1 m ahead of a camera 0.9 m up hides the floor for 1 x 0.2 / 0.7 =
    28.6 cm behind it, and the top of a 5 cm box for 1 x 0.15 / 0.7 = 21.4 cm."""
    from exocross.sim.courses import shadow_hidden_share
    from exocross.sim.model import CourseBox

    first = CourseBox(x=0.95, y=0.0, length=0.1, width=0.3, height=0.2)
    for start, length, share in ((0.05, 0.1, 1.0), (0.15 / 0.7 - 0.05, 0.1, 0.5), (0.25, 0.1, 0.0)):
        low = CourseBox(x=1.0 + start + length / 2, y=0.0, length=length, width=0.3, height=0.05)
        assert shadow_hidden_share(first, low, 0.0, 0.9) == pytest.approx(share, abs=1e-3)
    assert shadow_hidden_share(first, low, 0.0, 0.15) == 0.0  # a camera below the top sees no shadow


def test_summary_counts_obstacles():
    """success_rate over crossable obstacles, turn_correct_rate over the others, the smallest crossing clearance."""
    def obstacle(crossable, crossed, contact, clearance):
        success = (crossed if crossable else not crossed) and not contact
        return {"crossable": crossable, "crossed": crossed, "contact": contact, "success": success,
                "min_clearance_m": clearance, "detection_distance_m": 1.0, "depth_m": 0.1, "height_m": 0.1}

    def record(index, scenario, obstacles):
        return {"index": index, "scenario": scenario, "obstacles": obstacles,
                "success": all(o["success"] for o in obstacles),
                "artifact_crossings": 0, "steps": 4, "frame_ms": 20.0, "wall_s": 5.0, "sim_time_s": 9.0,
                "end_reason": "x"}

    records = [record(0, "cross", [obstacle(True, True, False, 0.04)]),
               record(1, "pair", [obstacle(True, True, False, 0.03), obstacle(True, False, True, -0.001)]),
               record(2, "too_high", [obstacle(False, False, False, 0.5)]),
               record(3, "too_long", [obstacle(False, True, False, 0.01)])]
    summary = summarize(records)
    assert summary["trials"] == 4
    assert summary["success_rate"] == pytest.approx(2 / 3)
    assert summary["turn_correct_rate"] == pytest.approx(1 / 2)
    assert summary["min_clearance_m"] == pytest.approx(0.03)
    assert summary["contacts"] == 1 and summary["artifact_crossings"] == 0


def test_simulate_command_writes_the_report(tmp_path):
    """Run two trials in two processes: summary.json with SPEC's keys, trials.jsonl, four plots, and every
    failed trial saved as a recording that reads back."""
    report, failures = tmp_path / "report", tmp_path / "failures"
    code = main(["simulate", "--trials", "2", "--workers", "2", "--seed", "3", "--report", str(report),
                 "--save-failures", str(failures), "--quiet"])
    assert code == 0
    summary = json.loads((report / "summary.json").read_text())
    for key in ("trials", "success_rate", "min_clearance_m", "artifact_crossings", "turn_correct_rate"):
        assert key in summary
    assert summary["trials"] == 2
    records = [json.loads(line) for line in (report / "trials.jsonl").read_text().splitlines()]
    assert [r["index"] for r in records] == [0, 1]
    for name in ("foot_paths.png", "clearance_histogram.png", "success_by_size.png", "frame_latency.png"):
        assert (report / name).stat().st_size > 1000
    for r in records:
        if not r["success"]:
            frames = list(FrameSourceRecording(r["saved_to"]))
            assert len(frames) == r["frames"]
            meta = json.loads((failures / f"trial_{r['index']:05d}" / "meta.json").read_text())
            assert meta["simulation"]["obstacles"] == r["obstacles"]


def test_trials_already_run_are_on_disk_when_a_run_is_cut_short(tmp_path, monkeypatch):
    """A run that ends early (here the second trial raises) leaves the first trial's record in trials.jsonl."""
    import exocross.sim.cli as sim_cli

    def run_one(index, *args):
        if index == 1:
            raise RuntimeError("worker died")
        return {"index": index, "success": True, "scenario": "cross", "end_reason": ""}, None, [20.0]

    monkeypatch.setattr(sim_cli, "_run_one", run_one)
    report = tmp_path / "report"
    with pytest.raises(RuntimeError, match="worker died"):
        main(["simulate", "--trials", "3", "--workers", "1", "--report", str(report), "--quiet"])
    records = [json.loads(line) for line in (report / "trials.jsonl").read_text().splitlines()]
    assert [r["index"] for r in records] == [0]


def _crossed_trial_record(index: int) -> dict:
    """A trial record as trial_record writes it, of one box crossed with 5 cm to spare (no simulation)."""
    box = {"crossable": True, "crossed": True, "contact": False, "success": True, "min_clearance_m": 0.05,
           "detection_distance_m": 1.2, "depth_m": 0.1, "height_m": 0.08, "x_m": 1.5}
    return {"index": index, "scenario": "cross", "obstacles": [box], "success": True, "artifact_crossings": 0,
            "steps": 6, "frame_ms": 20.0, "wall_s": 5.0, "sim_time_s": 9.0, "end_reason": "beyond"}


def test_an_interrupted_run_reports_the_trials_it_finished(tmp_path, monkeypatch, capsys):
    """Ctrl-C during a run (here while the third trial runs) still prints the table and writes the report
    of the trials finished, marked interrupted, and exits 130."""
    import exocross.sim.cli as sim_cli

    def run_one(index, *args):
        if index == 2:
            raise KeyboardInterrupt
        return _crossed_trial_record(index), None, [20.0, 22.0]

    monkeypatch.setattr(sim_cli, "_run_one", run_one)
    report = tmp_path / "report"
    code = main(["simulate", "--trials", "4", "--workers", "1", "--report", str(report), "--quiet"])
    assert code == 130
    summary = json.loads((report / "summary.json").read_text())
    assert (summary["trials"], summary["interrupted"], summary["trials_requested"]) == (2, True, 4)
    assert summary["success_rate"] == 1.0
    assert [json.loads(line)["index"] for line in (report / "trials.jsonl").read_text().splitlines()] == [0, 1]
    assert (report / "frame_latency.png").stat().st_size > 1000
    assert "interrupted after 2 of 4 trials" in capsys.readouterr().err


def test_summary_counts_where_crossing_heels_landed():
    """crossing_landings: crossing steps whose heels landed beyond the floor the obstacle hid from the
    camera, and those that landed on it (the controller's own words in each step's reason)."""
    from exocross.control.controller import BEYOND_HIDDEN_FLOOR, ON_FLOOR_NOT_SEEN

    reasons = [[f"in the crossing window; heels land beyond the 0.100 m {BEYOND_HIDDEN_FLOOR}", "affected leg over"],
               [f"in the crossing window; heels land 0.050 m beyond it, {ON_FLOOR_NOT_SEEN}: ...",
                f"affected leg over; heels land 0.050 m beyond it, {ON_FLOOR_NOT_SEEN}: ..."], []]
    records = [{**_crossed_trial_record(k), "crossing_reasons": r} for k, r in enumerate(reasons)]
    assert summarize(records)["crossing_landings"] == {"steps": 4, "beyond_hidden_floor": 1, "on_unseen_floor": 2}
    assert summarize([_crossed_trial_record(0)])["crossing_landings"]["steps"] == 0


def test_summary_of_frames_with_a_toe_close():
    """toe_close: the share of frames with a toe within 3 cm that still reported the obstacle's first
    track, over all obstacles, and the median and largest of their worst near edge errors."""
    def box(frames, same, error):
        return {"crossable": True, "crossed": True, "contact": False, "success": True, "min_clearance_m": 0.05,
                "detection_distance_m": 1.2, "depth_m": 0.1, "height_m": 0.08, "toe_close_frames": frames,
                "toe_close_same_track": same, "toe_close_near_error_m": error}

    records = [{**_crossed_trial_record(0), "obstacles": [box(3, 3, 0.004), box(0, 0, None)]},
               {**_crossed_trial_record(1), "obstacles": [box(1, 0, None)]},
               {**_crossed_trial_record(2), "obstacles": [box(2, 2, 0.012)]}]
    stats = summarize(records)["toe_close"]
    assert (stats["obstacles"], stats["frames"]) == (3, 6)
    assert stats["same_track_rate"] == pytest.approx(5 / 6)
    assert stats["near_error_m"] == {"median": pytest.approx(0.008), "max": pytest.approx(0.012)}
    assert summarize([_crossed_trial_record(0)])["toe_close"] is None


def test_a_run_split_with_first_trial_merges_into_the_whole_run(tmp_path, monkeypatch):
    """bench/sim_merge.py: trials 0-1 and 2-4 of a seed, run apart, merge into the summary of trials 0-4 run
    at once (every outcome key equal); parts of another seed, or a trial in two parts, are refused."""
    import sys
    from pathlib import Path

    import exocross.sim.cli as sim_cli
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
    from sim_merge import merge_runs

    def run_one(index, seed, *args):
        record = _crossed_trial_record(index)
        record["obstacles"][0]["min_clearance_m"] = 0.03 + 0.01 * index
        return {**record, "frame_ms": 20.0 + index}, None, [20.0 + index]

    monkeypatch.setattr(sim_cli, "_run_one", run_one)

    def run(name, first, count, seed=4):
        assert main(["simulate", "--trials", str(count), "--first-trial", str(first), "--seed", str(seed),
                     "--report", str(tmp_path / name), "--quiet"]) == 0
        return tmp_path / name

    whole = json.loads((run("whole", 0, 5) / "summary.json").read_text())
    merged, records = merge_runs([run("b", 2, 3), run("a", 0, 2)])
    assert [r["index"] for r in records] == [0, 1, 2, 3, 4]
    for key in ("trials", "success_rate", "min_clearance_m", "turn_correct_rate", "artifact_crossings",
                "crossings_below_clearance_goal", "steps_mean", "frame_ms", "seed", "first_trial"):
        assert merged[key] == whole[key], key
    with pytest.raises(ValueError, match="seed differs"):
        merge_runs([tmp_path / "a", run("other", 2, 3, seed=5)])
    with pytest.raises(ValueError, match=r"more than one part: \[0, 1\]"):
        merge_runs([tmp_path / "a", tmp_path / "whole"])


def test_first_trial_runs_the_trials_from_that_index(tmp_path, monkeypatch):
    """--first-trial 5 --trials 3 runs trials 5, 6 and 7 of the seed (a long run split over machines)."""
    import exocross.sim.cli as sim_cli

    def run_one(index, seed, *args):
        return {**_crossed_trial_record(index), "seed": seed}, None, [20.0]

    monkeypatch.setattr(sim_cli, "_run_one", run_one)
    report = tmp_path / "report"
    assert main(["simulate", "--trials", "3", "--first-trial", "5", "--seed", "9", "--report", str(report),
                 "--quiet"]) == 0
    records = [json.loads(line) for line in (report / "trials.jsonl").read_text().splitlines()]
    assert [(r["index"], r["seed"]) for r in records] == [(5, 9), (6, 9), (7, 9)]
    summary = json.loads((report / "summary.json").read_text())
    assert (summary["trials"], summary["first_trial"]) == (3, 5)


@pytest.mark.parametrize("text, side", [("[exo.crossing]\naffected_side = \"right\"\n", "right"),
                                        ("[ground]\ncluster_angle_deg = 11.0\n", "left")])
def test_a_settings_file_goes_on_top_of_the_simulator_defaults(tmp_path, monkeypatch, text, side):
    """``simulate --config`` with a file that sets one thing keeps the simulator's own self zone,
    accelerometer filter and planner error allowance, not the pipeline's defaults."""
    import exocross.sim.cli as sim_cli
    from exocross.pipeline.perception import PerceptionConfig

    seen = {}

    def simulate(args, perception, exo):
        seen.update(perception=perception, exo=exo)
        return 0

    monkeypatch.setattr(sim_cli, "simulate", simulate)
    settings = tmp_path / "exo.toml"
    settings.write_text(text)
    assert main(["simulate", "--trials", "1", "--config", str(settings), "--quiet"]) == 0
    perception, exo = seen["perception"], seen["exo"]
    default_perception, default_exo = sim_cli.simulator_defaults()
    zone = perception.ground.self_zone_m
    assert zone == default_perception.ground.self_zone_m != PerceptionConfig().ground.self_zone_m
    assert perception.ground.gravity_time_constant_s == default_perception.ground.gravity_time_constant_s
    assert exo.planner.perception_error_m == default_exo.planner.perception_error_m == 0.02
    assert exo.crossing.affected_side == side
    if "cluster_angle_deg" in text:
        assert perception.ground.cluster_angle_deg == 11.0


def test_exception_bad_arguments(capsys):
    """Exit 2 with one line for zero trials or a malformed camera size."""
    assert main(["simulate", "--trials", "0"]) == 2
    assert "trials" in capsys.readouterr().err
    assert main(["simulate", "--camera", "wide"]) == 2
    assert "--camera" in capsys.readouterr().err
    assert main(["simulate", "--first-trial", "-1"]) == 2
    assert "--first-trial" in capsys.readouterr().err
    assert main(["simulate", "--scenarios", "cross,stairs"]) == 2
    assert "--scenarios" in capsys.readouterr().err
    with pytest.raises(SimConfigError):
        CourseConfig(height_m=(0.3, 0.1))
    with pytest.raises(SimConfigError):
        CourseConfig(height_m=(0.02, 0.08), scenario_weights=(1.0, 0.0, 0.0, 0.0, 1.0))


def test_crossable_for_matches_the_geometry():
    """Low and short boxes are crossable, a box taller than the clearance or longer than the step is not."""
    exo = BASE.exo
    assert crossable_for(exo, 0.05, 0.10, 0.02)
    assert not crossable_for(exo, exo.crossing.max_clearance_m, 0.10, 0.0)
    assert not crossable_for(exo, 0.05, exo.gait.max_step_length_m, 0.0)


def test_a_box_crossable_only_from_some_starts_is_not_drawn_to_be_crossed():
    """Simulated trial 367's second box, 14.7 x 25.2 cm: the swings clear it from the two ends of its
    approach but from no start 6.5-9.8 cm before it, and measured 3 mm deeper (as the tracker did) the
    controller's own check fails: a course does not call it crossable (the controller turned before it)."""
    exo = BASE.exo
    assert crossable_from_window(crossing_window(0.2516, exo, 0.02), 0.2516, 0.1471, exo, error_m=0.02,
                                 height_error_m=0.02, overshoot_m=0.02)[0]
    assert not crossable_for(exo, 0.1471, 0.2516, 0.02)
    assert not crossable_for(exo, 0.1471, 0.2486, 0.0, 0.005)
    assert crossable_for(exo, 0.10, 0.23, 0.02, 0.005)  # the pair's first box, crossed
