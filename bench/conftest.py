"""Benchmark options: the Warp device to time on."""

import sys
from pathlib import Path

import pytest
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
wp.config.log_level = wp.LOG_WARNING


def pytest_addoption(parser):
    parser.addoption("--bench-device", default="cpu", help="Warp device for the benchmarks (default: cpu)")


@pytest.fixture(scope="session")
def bench_device(request):
    return request.config.getoption("--bench-device")
