"""pytest-benchmark of the closed loop: ``python -m pytest bench/test_simulate.py --benchmark-only``.

One whole trial (a 9 cm x 12 cm box, crossed) at simulate's defaults, and one camera frame of it
(render, perception, tracking); ``--bench-device cuda`` times both on the GPU. The randomised
1000-trial run is ``exocross simulate --trials 1000 --workers N --report DIR``: see bench/sim_report.md.
"""

import pytest

pytest.importorskip("mujoco")

from exocross.sim.cli import base_trial_config  # noqa: E402
from exocross.sim.loop import Course, _Loop, run_trial  # noqa: E402
from exocross.sim.model import CourseBox  # noqa: E402

COURSE = Course(boxes=(CourseBox(x=1.4, y=0.0, length=0.12, width=0.5, height=0.09),), crossable=(True,))


def test_trial(benchmark, bench_device):
    config = base_trial_config(bench_device, "212x120", 10.0, None)
    result = benchmark.pedantic(run_trial, args=(COURSE, config, 1), rounds=2, iterations=1)
    assert result.obstacles[0].crossed


def test_frame(benchmark, bench_device):
    loop = _Loop(COURSE, base_trial_config(bench_device, "212x120", 10.0, None), seed=1)
    loop.sim.advance(0.3)  # the guide has taken the weight: the accelerometer reads gravity
    benchmark(loop._frame)
