"""The NumPy / OpenCV baseline of ``exocross bench`` (pipeline/baseline.py) does the work ``Perception``
does: same ground plane, same obstacles and decisions, the same measurements within 1-2 cm, so the
bench's ``baseline_ratio`` compares equal work (issue 15)."""

import numpy as np
import pytest

from exocross.pipeline import DemoSceneConfig, FrameSourceDemo, Perception
from exocross.pipeline.baseline import PerceptionBaseline, l0_smooth, normals_on_grid, rays_from_intrinsics
from exocross.pipeline.frame import Intrinsics


def _frames(width: int, height: int, count: int = 2):
    f = 385.0 * width / 640.0
    return list(FrameSourceDemo(DemoSceneConfig(width=width, height=height, fx=f, fy=f, frame_count=count),
                                device="cpu"))


@pytest.fixture(scope="module", params=["424x240", "640x480"])
def results(request):
    width, height = map(int, request.param.split("x"))
    perception, baseline = Perception(device="cpu"), PerceptionBaseline()
    return [(perception.process(f).to_json(), baseline.process(f).to_json()) for f in _frames(width, height)]


def test_smoke():
    """Give a SPEC-shaped result with per-stage timings for one small frame."""
    result = PerceptionBaseline().process(_frames(160, 120, 1)[0]).to_json()
    assert {"ground", "obstacles", "path", "timing_ms"} <= set(result)
    assert {"geometry", "ground", "similarity", "measure", "total"} <= set(result["timing_ms"])


def test_matches_ground(results):
    """Find the ground plane Perception finds: camera height within 1 cm, normal within 1 deg."""
    for warp_result, numpy_result in results:
        a, b = warp_result["ground"], numpy_result["ground"]
        assert a["detected"] and b["detected"]
        assert abs(a["camera_height_m"] - b["camera_height_m"]) <= 0.01
        assert np.degrees(np.arccos(np.clip(np.dot(a["normal_camera"], b["normal_camera"]), -1, 1))) <= 1.0


def test_matches_obstacles(results):
    """Find the same candidates with the same decisions, and measure them within 1-2 cm."""
    for warp_result, numpy_result in results:
        a, b = warp_result["obstacles"], numpy_result["obstacles"]
        assert len(a) == len(b)
        assert sum(o["is_obstacle"] for o in a) >= 2  # the demo's two boxes
        for oa, ob in zip(a, b):
            assert oa["is_obstacle"] == ob["is_obstacle"] and oa["in_path"] == ob["in_path"]
            assert np.abs(np.subtract(oa["bbox_px"], ob["bbox_px"])).max() <= 2
            assert ("distance_min_m" in oa) == ("distance_min_m" in ob) and ("height_m" in oa) == ("height_m" in ob)
            for key in ("distance_min_m", "distance_max_m", "lateral_min_m", "lateral_max_m"):
                if key in oa:
                    assert abs(oa[key] - ob[key]) <= 0.02, key
            if "height_m" in oa:
                assert abs(oa["height_m"] - ob["height_m"]) <= 0.01
        assert warp_result["path"]["decision"] == numpy_result["path"]["decision"]


def test_edge_brown_conrady():
    """Invert the Brown-Conrady model: the distorted ray of each undistorted ray is the pixel's."""
    intr = Intrinsics(width=64, height=48, fx=60.0, fy=61.0, ppx=31.5, ppy=23.5, model="brown_conrady",
                      coeffs=(0.1, -0.05, 0.001, -0.002, 0.01))
    x, y = (r.astype(np.float64) for r in rays_from_intrinsics(intr))
    k1, k2, p1, p2, k3 = intr.coeffs
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    u = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)) * intr.fx + intr.ppx
    v = (y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y) * intr.fy + intr.ppy
    want_v, want_u = np.indices((48, 64))
    np.testing.assert_allclose(u, want_u, atol=1e-3)
    np.testing.assert_allclose(v, want_v, atol=1e-3)


def test_edge_holes():
    """Give NaN normals at invalid points and one-sided normals next to them, facing the camera."""
    v, u = np.indices((20, 30), dtype=np.float32)
    points = np.stack([(u - 15) / 20, (v - 10) / 20, np.ones_like(u)], -1).astype(np.float32)
    points[5, 7] = np.nan
    normals = normals_on_grid(points, stride=1, sample_stride=1)
    assert np.isnan(normals[5, 7]).all()
    np.testing.assert_allclose(normals[5, 8], [0.0, 0.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(normals[0, 0], [0.0, 0.0, -1.0], atol=1e-6)


def test_l0_keeps_steps():
    """Flatten noise and keep a step edge in L0 smoothing."""
    rng = np.random.default_rng(123)
    image = np.zeros((32, 48, 3), np.float32)
    image[:, 24:] = 0.8
    smooth = l0_smooth(image + rng.normal(0, 0.02, image.shape).astype(np.float32), lam=0.02, kappa=4.0)
    assert smooth[:, 2:20].std() < 0.01 and smooth[:, 28:46].std() < 0.01
    assert abs(smooth[:, 28:46].mean() - smooth[:, 2:20].mean() - 0.8) < 0.05
