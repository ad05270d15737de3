"""Shared fixtures: Warp devices, the repository's fixtures/ and the optional shared real data."""

import os
from pathlib import Path

import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING
wp.init()

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"
REALDATA = Path(os.environ.get("EXOCROSS_REALDATA", ROOT.parent / "shared" / "realdata"))

_CUDA = [d.alias for d in wp.get_cuda_devices()]


@pytest.fixture(params=["cpu"] + [pytest.param(alias, marks=pytest.mark.cuda) for alias in _CUDA])
def device(request):
    """Every Warp device of this machine: CPU always, each CUDA device where there is one."""
    return request.param


@pytest.fixture
def realdata() -> Path:
    """The shared real recordings, or a skip when they are absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"real data not found at {REALDATA} (set EXOCROSS_REALDATA)")
    return REALDATA


@pytest.fixture
def demo_fixture() -> Path:
    """The small generated recording in fixtures/ (see fixtures/make_fixtures.py)."""
    return FIXTURES / "demo_160x120"
