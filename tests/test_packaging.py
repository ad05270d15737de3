"""Packaging and layout rules: the wheel imports under exocross.*, kernels stay in kernels/."""

import re
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_imports_namespace(tmp_path):
    """Build a wheel and import exocross.kernels/pipeline/control from it, outside the checkout."""
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), str(ROOT)],
                   check=True, capture_output=True)
    wheel = next(tmp_path.glob("exocross-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for package in ("kernels", "pipeline", "control", "sim"):
        assert f"exocross/{package}/__init__.py" in names
    assert not any(n.startswith(("tests/", "bench/", "fixtures/")) for n in names)
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
                   check=True, capture_output=True)
    code = "import exocross.kernels, exocross.pipeline, exocross.control as c; print(exocross.pipeline.__file__)"
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env={"PYTHONPATH": str(site)},
                          capture_output=True, text=True, check=True)
    assert str(site) in proc.stdout


def test_launches_only_in_kernels():
    """Keep every wp.launch and Warp kernel decorator inside kernels/."""
    for folder in ("pipeline", "control", "sim"):
        for path in (ROOT / folder).rglob("*.py"):
            text = path.read_text()
            assert not re.search(r"wp\.launch|@wp\.(kernel|func|struct)", text), path


def test_control_needs_no_warp():
    """Keep control/ free of Warp, the camera, the pipeline and the simulator."""
    for path in (ROOT / "control").rglob("*.py"):
        text = path.read_text()
        assert not re.search(r"^\s*(import|from)\s+(warp|pyrealsense2|mujoco|exocross\.(kernels|pipeline|sim))", text,
                             re.M), path


def test_nothing_imports_the_simulator():
    """Only the simulator itself imports exocross.sim, and the ``simulate`` command's handler in
    pipeline/cli.py, inside the handler (so ``exocross`` runs without the sim extra)."""
    for folder in ("kernels", "pipeline", "control"):
        for path in (ROOT / folder).rglob("*.py"):
            text = path.read_text()
            if path == ROOT / "pipeline" / "cli.py":
                handler = re.search(r"^def _cmd_simulate\(.*?(?=^def )", text, re.S | re.M)
                assert handler is not None, "pipeline/cli.py: no _cmd_simulate"
                text = text.replace(handler.group(0), "")
            assert not re.search(r"^\s*(import|from)\s+exocross\.sim", text, re.M), path


def test_importing_starts_no_warp():
    """Import every package without starting Warp: its banner and CUDA probe (stdout and stderr) wait
    until the CLI has set how quiet Warp is, so a spawned simulate worker prints nothing either."""
    code = "import exocross.kernels, exocross.pipeline, exocross.control, exocross.sim.cli, exocross.pipeline.cli"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    # a started Warp says so: its banner on stdout, or without a CUDA driver its warning on stderr
    assert proc.stdout == "" and proc.stderr == ""
