"""The exocross command line: run on every source kind, and exit 2 with one line on bad input."""

import json
import shutil
import subprocess
import sys

import pytest

from exocross.pipeline import open_source
from exocross.pipeline.cli import main


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def _assert_results(results, count):
    assert len(results) == count
    assert [r["index"] for r in results] == sorted(r["index"] for r in results)
    for r in results:
        assert isinstance(r["t"], float) and r["timing_ms"]["total"] >= 0.0


def test_run_demo(tmp_path):
    """Run the built-in walk end to end with ``--tracking positional``: one valid line per rendered
    frame, the two boxes keep their ids, are kept once out of view, and every line has its pose."""
    out = tmp_path / "r.jsonl"
    assert main(["run", "demo", "--tracking", "positional", "--out", str(out), "--quiet"]) == 0
    results = _lines(out)
    _assert_results(results, open_source("demo").frame_count)
    boxes = [{o["id"] for o in r["obstacles"] if o["is_obstacle"] and "merged_from" not in o} for r in results]
    assert len(boxes[0]) == 2 and boxes[0] <= boxes[20]
    assert any(not o["visible"] and not o["crossed"] for r in results for o in r["obstacles"] if o["is_obstacle"])
    assert all(r["camera_pose"]["source"] == "recorded" for r in results)


def test_run_fixture_to_stdout(demo_fixture, capsys):
    """Write JSON lines alone on standard output when no --out is given."""
    assert main(["run", str(demo_fixture), "--quiet"]) == 0
    results = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    _assert_results(results, 4)


def test_run_realdata(tmp_path, realdata):
    """Run the polylidar recording and the librealsense .bag."""
    out = tmp_path / "r.jsonl"
    assert main(["run", str(realdata / "recordings" / "polylidar_d435_basement"), "--out", str(out), "--quiet"]) == 0
    _assert_results(_lines(out), 5)
    bag = realdata / "raw" / "librealsense" / "single_depth_color_640x480.bag"
    pytest.importorskip("pyrealsense2", exc_type=ImportError)
    assert main(["run", str(bag), "--out", str(out), "--quiet"]) == 0
    _assert_results(_lines(out), 1)


def _exocross(*args):
    return subprocess.run([sys.executable, "-m", "exocross.pipeline.cli", *args], capture_output=True, text=True)


def test_output_in_a_log_is_one_line_each(tmp_path, demo_fixture):
    """With stderr not a terminal: the device named once in exocross's words, no progress bar frames, no
    Warp message (its CUDA driver warning on a machine without one); --quiet: nothing; --verbose: Warp's
    start-up report on stderr, the JSON lines on stdout untouched."""
    out = tmp_path / "r.jsonl"
    proc = _exocross("run", str(demo_fixture), "--out", str(out))
    assert proc.returncode == 0 and "\r" not in proc.stderr and "Warp" not in proc.stderr
    device_line, done = proc.stderr.splitlines()
    assert device_line.startswith("exocross: run on cpu") and done == f"exocross: 4 frames -> {out}"
    proc = _exocross("run", str(demo_fixture), "--out", str(out), "--quiet")
    assert proc.returncode == 0 and proc.stderr == ""
    proc = _exocross("run", str(demo_fixture), "--verbose")
    assert proc.returncode == 0 and "Warp" in proc.stderr
    _assert_results([json.loads(line) for line in proc.stdout.splitlines()], 4)


def test_a_reader_that_stops_early_ends_the_run_quietly(demo_fixture):
    """`exocross run SOURCE | head -c 100`: the run stops when the pipe closes, without a traceback."""
    command = f"{sys.executable} -m exocross.pipeline.cli run {demo_fixture} -q | head -c 100"
    proc = subprocess.run(command, shell=True, capture_output=True, text=True)
    assert len(proc.stdout) == 100 and "Traceback" not in proc.stderr and "Error" not in proc.stderr


def test_exit_2_keeps_earlier_results(tmp_path, demo_fixture):
    """Exit 2 with one line naming the truncated PNG, keeping the results before it."""
    rec = tmp_path / "rec"
    shutil.copytree(demo_fixture, rec)
    png = rec / "depth" / "000002.png"
    png.write_bytes(png.read_bytes()[:100])
    out = tmp_path / "r.jsonl"
    proc = _exocross("run", str(rec), "--out", str(out), "--quiet")
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if line.startswith("exocross:")]
    assert len(errors) == 1 and "000002.png" in errors[0]
    assert "Traceback" not in proc.stderr
    _assert_results(_lines(out), 2)


@pytest.mark.parametrize("corrupt, name", [
    (lambda rec: shutil.rmtree(rec / "color"), "000000.png"),
    (lambda rec: (rec / "frames.jsonl").write_text("{oops\n"), "frames.jsonl:1"),
    (lambda rec: (rec / "meta.json").unlink(), "meta.json"),
])
def test_exit_2_bad_inputs(tmp_path, demo_fixture, corrupt, name):
    """Exit 2 with one line naming the bad file, no traceback."""
    rec = tmp_path / "rec"
    shutil.copytree(demo_fixture, rec)
    corrupt(rec)
    proc = _exocross("run", str(rec), "--quiet")
    assert proc.returncode == 2
    assert proc.stderr.count("exocross: error:") == 1 and name in proc.stderr
    assert "Traceback" not in proc.stderr


def test_exit_2_missing_source(tmp_path):
    """Exit 2 naming a source that does not exist."""
    proc = _exocross("run", str(tmp_path / "nothing"))
    assert proc.returncode == 2 and "nothing: no such recording" in proc.stderr


def test_exit_2_unknown_device():
    """Exit 2 naming a device Warp does not have."""
    proc = _exocross("run", "demo", "--device", "cuda:7")
    assert proc.returncode == 2 and "--device cuda:7: no such device" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_console_script_installed():
    """Install the exocross console script with the package."""
    exe = shutil.which("exocross") or pytest.skip("exocross script not on PATH")
    proc = subprocess.run([exe, "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "run" in proc.stdout and "record" in proc.stdout


def test_bench_json(tmp_path):
    """Write the SPEC bench JSON with a total stage per resolution."""
    out = tmp_path / "b.json"
    assert main(["bench", "--json", str(out), "--frames", "2", "--repeats", "1"]) == 0
    report = json.loads(out.read_text())
    rows = report["results"]
    assert {r["resolution"] for r in rows} == {"424x240", "640x480"}
    totals = [r for r in rows if r["stage"] == "total"]
    assert len(totals) == 2
    for r in rows:
        assert set(r) == {"device", "resolution", "stage", "median_ms", "p99_ms", "baseline_ratio"}
        assert r["device"] == "cpu" and r["p99_ms"] >= r["median_ms"] >= 0.0
