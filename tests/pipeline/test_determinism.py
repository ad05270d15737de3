"""Determinism: the same input gives byte-identical results on the same device, twice; on another
device the same decisions and numbers within stated tolerances."""

import json

import pytest

from exocross.pipeline.cli import main

CROSS_DEVICE_HEIGHT_M = 0.005
"""Camera heights of the same frame on two devices agree within this [m]: float sums in another order."""
CROSS_DEVICE_DISTANCE_M = 0.01
"""... and obstacle distances within this [m]."""


def _run(source, out, *extra) -> bytes:
    assert main(["run", str(source), "--out", str(out), "--no-timing", "-q", *extra]) == 0
    return out.read_bytes()


@pytest.mark.parametrize("tracking", ["visual", "positional"])
def test_same_input_same_bytes(tmp_path, demo_fixture, tracking, device):
    """The fixture recording twice through fresh runs on one device: the same bytes, and no timing in
    them. On CUDA, sums whose order the threads decide must not change a digit."""
    first = _run(demo_fixture, tmp_path / "a.jsonl", "--tracking", tracking, "--device", device)
    second = _run(demo_fixture, tmp_path / "b.jsonl", "--tracking", tracking, "--device", device)
    assert first == second
    results = [json.loads(line) for line in first.splitlines()]
    assert results and all("timing_ms" not in r for r in results)
    assert any(r["obstacles"] for r in results)


@pytest.mark.realdata
def test_real_recording_same_bytes(tmp_path, realdata):
    """A real recording with its poses (positional tracking, odometry off): the same bytes twice."""
    source = realdata / "recordings" / "polylidar_d435_basement"
    assert _run(source, tmp_path / "a.jsonl", "--tracking", "positional") == \
        _run(source, tmp_path / "b.jsonl", "--tracking", "positional")


@pytest.mark.cuda
def test_cpu_and_cuda_agree(tmp_path, demo_fixture, device):
    """On a CUDA device the same decisions, ground found in the same frames, camera heights and
    obstacle distances within the stated tolerances of the CPU's."""
    if device == "cpu":
        pytest.skip("compares a CUDA device with the CPU")
    cpu = [json.loads(line) for line in _run(demo_fixture, tmp_path / "cpu.jsonl", "--device", "cpu").splitlines()]
    gpu = [json.loads(line) for line in _run(demo_fixture, tmp_path / "gpu.jsonl", "--device", device).splitlines()]
    assert [r["path"]["decision"] for r in cpu] == [r["path"]["decision"] for r in gpu]
    assert [r["ground"]["detected"] for r in cpu] == [r["ground"]["detected"] for r in gpu]
    for a, b in zip(cpu, gpu):
        if a["ground"]["detected"]:
            assert abs(a["ground"]["camera_height_m"] - b["ground"]["camera_height_m"]) < CROSS_DEVICE_HEIGHT_M
        near_a = sorted(o["distance_min_m"] for o in a["obstacles"] if o["is_obstacle"] and "distance_min_m" in o)
        near_b = sorted(o["distance_min_m"] for o in b["obstacles"] if o["is_obstacle"] and "distance_min_m" in o)
        assert len(near_a) == len(near_b)
        assert all(abs(x - y) < CROSS_DEVICE_DISTANCE_M for x, y in zip(near_a, near_b))
