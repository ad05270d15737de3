"""bench/soak.py works as the soak benchmark needs: a row per window, every result on disk as it
comes (a killed run keeps all but the frame in flight), and a verdict that can say "not flat"."""

import importlib.util
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _soak_module():
    spec = importlib.util.spec_from_file_location("soak", ROOT / "bench" / "soak.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_soak_rows_and_results(tmp_path):
    soak = _soak_module()
    out = tmp_path / "results.jsonl"
    rows = soak.soak(frames=30, width=48, height=36, walk=8, window=12, out=out)
    assert [r["frames"] for r in rows] == [12, 24, 30]
    assert all(r["rss_mb"] > 0 and 0 < r["median_ms"] <= r["p99_ms"] for r in rows)
    results = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["index"] for r in results] == list(range(30))
    assert all(b["t"] > a["t"] for a, b in zip(results, results[1:]))


def test_verdict_flags_growth_and_slowdown():
    soak = _soak_module()
    start = {"frames": 10, "median_ms": 90.0, "p99_ms": 200.0, "rss_mb": 400.0}   # start-up: not the baseline
    steady = {"frames": 20, "median_ms": 10.0, "p99_ms": 12.0, "rss_mb": 500.0}
    assert soak.verdict([start, steady, {**steady, "frames": 30, "rss_mb": 515.0}], 20.0, 1.2)[0]
    assert not soak.verdict([start, steady, {**steady, "frames": 30, "rss_mb": 525.0}], 20.0, 1.2)[0]
    assert not soak.verdict([start, steady, {**steady, "frames": 30, "median_ms": 12.5}], 20.0, 1.2)[0]


def test_a_killed_run_keeps_every_result_but_the_one_in_flight(tmp_path):
    out = tmp_path / "results.jsonl"
    run = subprocess.Popen([sys.executable, str(ROOT / "bench" / "soak.py"), "--frames", "100000", "--size", "48x36",
                            "--walk", "8", "--window", "100000", "--out", str(out)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline and (not out.exists() or out.read_bytes().count(b"\n") < 15):
            time.sleep(0.2)
    finally:
        run.send_signal(signal.SIGKILL)
        run.wait()
    # the text after the last newline, if any, is the frame that was being written
    complete = out.read_bytes().split(b"\n")[:-1]
    assert len(complete) >= 15
    assert [json.loads(line)["index"] for line in complete] == list(range(len(complete)))
