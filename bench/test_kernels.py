"""pytest-benchmark per kernel: ``python -m pytest bench/ --benchmark-only [--bench-device cuda:0]``."""

import pytest
import warp as wp

from cases import RESOLUTIONS, make_cases

NAMES = [c.name for c in make_cases(32, 24, "cpu")]


@pytest.fixture(scope="module", params=[f"{w}x{h}" for w, h in RESOLUTIONS])
def cases(request, bench_device):
    width, height = map(int, request.param.split("x"))
    return {c.name: c for c in make_cases(width, height, bench_device)}


@pytest.mark.parametrize("name", NAMES)
def test_kernel(benchmark, cases, name, bench_device):
    """Time one kernel call, synchronised, after a warm-up."""
    case = cases[name]

    def run():
        case.run()
        wp.synchronize_device(bench_device)

    run()
    benchmark(run)
