"""similarity_histograms, reduced and windowed grey-world colour and strided gradients against NumPy."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import (ColorNormalization, HistogramCues, KernelError, SimilarityBuffers, channel_means,
                              depth_gradients, ground_sample_boxes, normalize_color, similarity_histograms)


def _ref_angle_bins(depth, stride, min_gradient, orientation_bins, normal_bins):
    """Sobel gradient with taps ``stride`` apart (replicated border), its orientation and normal
    angle (module docstring of exocross.kernels.gradients) and their equal-width bins, in NumPy."""
    h, w = depth.shape
    v, u = np.indices((h, w))
    gx = np.zeros((h, w))
    gy = np.zeros((h, w))
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            z = depth[np.clip(v + di * stride, 0, h - 1), np.clip(u + dj * stride, 0, w - 1)]
            gx += (2 if di == 0 else 1) * dj * z
            gy += (2 if dj == 0 else 1) * di * z
    gx, gy = gx / 8 / stride, gy / 8 / stride
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(gx) & np.isfinite(gy) & (gx * gx + gy * gy >= min_gradient ** 2)
        orientation = np.arctan(gy / np.where(gx == 0, np.inf, gx))
        orientation = np.where(gx == 0, np.where(gy > 0, np.pi / 2, -np.pi / 2) * (gy != 0), orientation)
        normal = np.arctan2(-gy, -gx)

    def bins(a, lo, hi, n):
        b = np.minimum(((a - lo) / (hi - lo) * n).astype(np.int64), n - 1)
        return np.where(valid, b, -1)

    with np.errstate(invalid="ignore"):
        return bins(orientation, -np.pi / 2, np.pi / 2, orientation_bins), bins(normal, -np.pi, np.pi, normal_bins)


def _ref_histograms(region, plane, points, normal, offset, ground, bbox, count, cbins, color_slots, f, obins, nbins,
                    margin, min_margin, min_elev, slots, nc, no, nn, sample_pixels=0):
    h, w = region.shape
    out = {k: np.zeros((slots, n), np.int64) for k, n in
           [("rc", nc), ("ro", no), ("rn", nn), ("gc", nc), ("go", no), ("gn", nn), ("re", 2)]}
    v, u = np.indices((h, w))
    cb = cbins[np.minimum(v // f, cbins.shape[0] - 1), np.minimum(u // f, cbins.shape[1] - 1)]
    height = points @ normal + offset
    for s in range(min(count, slots)):
        sel = region == s
        valid = sel & ~np.isnan(points[..., 2])
        out["re"][s, 1] = np.sum(np.abs(height[valid]) > min_elev)
        out["re"][s, 0] = valid.sum() - out["re"][s, 1]
        u0, v0, u1, v1 = bbox[s]
        if u1 < u0:
            continue
        mu, mv = max(int(margin * (u1 - u0 + 1)), min_margin), max(int(margin * (v1 - v0 + 1)), min_margin)
        area = (u1 - u0 + 1 + 2 * mu) * (v1 - v0 + 1 + 2 * mv)
        step = max(int(np.sqrt(area / sample_pixels)), 1) if sample_pixels else 1
        grid = ((v - (v0 - mv)) % step == 0) & ((u - (u0 - mu)) % step == 0)
        scb = cb if color_slots[s] else np.full_like(cb, -1)
        for key, bins, n in (("rc", scb, nc), ("ro", obins, no), ("rn", nbins, nn)):
            b = bins[sel]
            out[key][s] += np.bincount(b[b >= 0], minlength=n)
        sample = (plane == ground) & ~((region >= 0) & (region < min(count, slots))) & grid
        sample &= (u >= u0 - mu) & (u <= u1 + mu) & (v >= v0 - mv) & (v <= v1 + mv)
        for key, bins, n in (("gc", scb, nc), ("go", obins, no), ("gn", nbins, nn)):
            b = bins[sample]
            out[key][s] += np.bincount(b[b >= 0], minlength=n)
    return out


@pytest.mark.parametrize("stride, sample_pixels, split, run_px", [(1, 0, False, None), (3, 0, False, None),
                                                                  (1, 150, False, None), (3, 150, True, None),
                                                                  (1, 0, False, 7), (3, 150, True, 7)])
def test_histograms_match_numpy(device, stride, sample_pixels, split, run_px, monkeypatch):
    """Count region and ground-sample histograms of colour, depth-gradient orientation and normal
    angle, and elevation, like the NumPy reference chain; with ``sample_pixels`` the ground of the
    large boxes on their grid; ``split``: a colour pass, then a shape pass that leaves the colour's
    counts as they are, count what one pass does; ``run_px``: threads take runs of that many pixels
    of a row (as CUDA's take 32) instead of the device's, whose counted runs end at their borders."""
    if run_px is not None:
        monkeypatch.setattr("exocross.kernels.similarity.run_span", lambda device, width: run_px)
    rng = np.random.default_rng(20)
    h, w, slots = 60, 80, 4
    region = np.full((h, w), -1, np.int32)
    region[10:20, 10:30] = 0
    region[30:45, 40:50] = 1
    region[50:55, 70:78] = 2
    region[0:3, 0:3] = 5  # past the slots: not measured
    plane = np.where(region < 0, 0, -1).astype(np.int32)
    plane[rng.random((h, w)) < 0.2] = 1  # another plane, not ground
    v, u = np.indices((h, w))
    # a tilted floor with bumps and noise, so gradients point every way and some are too weak
    z = 1.0 + 0.004 * v + 0.02 * np.sin(u / 3.0) * (region >= 0) + rng.normal(0, 0.002, (h, w))
    points = np.stack([(u - 40) * z / 60.0, (v - 30) * z / 60.0, z], -1).astype(np.float32)
    points[rng.random((h, w)) < 0.05] = np.nan
    bbox = np.array([[10, 10, 29, 19], [40, 30, 49, 44], [70, 50, 77, 54], [1 << 30, 1 << 30, -1, -1],
                     [0, 0, 0, 0], [0, 0, 2, 2]], np.int32)
    cbins = rng.integers(-1, 8, (h // 2, w // 2)).astype(np.int32)
    color_slots = np.array([1, 0, 1, 1, 1, 1], np.int32)  # slot 1: colour not smoothed around it
    normal = np.array([0.0, -0.8, -0.6], np.float32)
    min_gradient = 0.002
    b = SimilarityBuffers(device, slots=slots, color_bins=8, orientation_bins=18, normal_bins=36)
    for arr in b.all():
        arr.fill_(7)  # poisoned: the call must zero them
    for cues in [HistogramCues.COLOR, HistogramCues.SHAPE] if split else [HistogramCues.ALL]:
        similarity_histograms(
            wp.array(region, device=device), wp.array(plane, device=device),
            wp.array(points, dtype=wp.vec3, device=device), wp.array(normal[None], dtype=wp.vec3, device=device),
            wp.array([0.02], dtype=wp.float32, device=device), wp.array([0], dtype=wp.int32, device=device),
            wp.array(bbox, device=device), wp.array([6], dtype=wp.int32, device=device),
            wp.array(cbins, device=device), wp.array(color_slots, device=device), b, color_factor=2,
            gradient_stride=stride, min_gradient=min_gradient, margin=0.5, min_margin=4, min_elevation=0.04,
            sample_pixels=sample_pixels, cues=cues)
    obins, nbins = _ref_angle_bins(points[..., 2].astype(np.float64), stride, min_gradient, 18, 36)
    want = _ref_histograms(region, plane, points.astype(np.float64), normal.astype(np.float64), 0.02, 0, bbox, 6,
                           cbins, color_slots, 2, obins, nbins, 0.5, 4, 0.04, slots, 8, 18, 36, sample_pixels)
    assert want["go"].sum() > 100 and (want["ro"] > 0).sum() > 10  # the case exercises many bins
    for key, got in zip(("rc", "ro", "rn", "gc", "go", "gn", "re"), b.all()):
        np.testing.assert_array_equal(got.numpy(), want[key], err_msg=key)


def test_ground_sample_boxes_match_the_rule():
    """Grow each side by margin times the size, at least min_margin pixels."""
    got = ground_sample_boxes(np.array([[10, 10, 29, 19], [5, 6, 5, 6]]), margin=0.5, min_margin=4)
    np.testing.assert_array_equal(got, [[0, 5, 39, 24], [1, 2, 9, 10]])


def test_reduced_window_matches_numpy(device):
    """Normalise a window of the image with the whole image's grey-world means, then average
    factor x factor blocks, dropping the incomplete last ones."""
    c = np.random.default_rng(21).integers(0, 256, (40, 50, 3)).astype(np.uint8)
    image = wp.array(c, device=device)
    means = channel_means(image)
    np.testing.assert_allclose(means.numpy(), c.reshape(-1, 3).mean(0), rtol=1e-6)
    got = normalize_color(image[5:18, 7:24], mode=ColorNormalization.GREY_WORLD, factor=3, means=means).numpy()
    normalised = np.minimum(c * 0.5 / c.reshape(-1, 3).mean(0), 1.0)[5:17, 7:22]
    want = normalised.reshape(4, 3, 5, 3, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_a_device_window_reduces_into_the_top_left_of_a_larger_buffer(device):
    """With a window (rows, cols, v0, u0) of the reduced grid, the whole image's pixels of that window
    are reduced into the buffer's top-left as a slice of the image gives them; the rest stays. On the
    CPU a window outside the grid, or larger than the buffer, is refused."""
    c = np.random.default_rng(29).integers(0, 256, (40, 50, 3)).astype(np.uint8)
    image = wp.array(c, device=device)
    means = channel_means(image)
    out = wp.full((9, 12, 3), 7.0, dtype=wp.float32, device=device)
    for rows, cols, v0, u0 in ((4, 5, 1, 2), (9, 12, 4, 4), (1, 1, 12, 15)):
        window = wp.array(np.array([rows, cols, v0, u0], np.int32), device=device)
        normalize_color(image, mode=ColorNormalization.GREY_WORLD, factor=3, means=means, out=out, window=window)
        want = normalize_color(image[v0 * 3:(v0 + rows) * 3, u0 * 3:(u0 + cols) * 3],
                               mode=ColorNormalization.GREY_WORLD, factor=3, means=means).numpy()
        got = out.numpy()
        np.testing.assert_array_equal(got[:rows, :cols], want)
        if rows == 4:
            assert (got[rows:] == 7.0).all() and (got[:, cols:] == 7.0).all()
    if device == "cpu":
        for bad in ((4, 5, 10, 0), (4, 5, 0, -1), (10, 5, 0, 0), (0, 5, 0, 0)):
            with pytest.raises(KernelError, match="window"):
                normalize_color(image, factor=3, out=out, window=wp.array(np.array(bad, np.int32), device=device))


def test_grey_world_matches_numpy(device):
    """Scale each channel so its image mean becomes 0.5, clamped at 1."""
    c = np.random.default_rng(22).integers(0, 256, (30, 40, 3)).astype(np.uint8)
    got = normalize_color(wp.array(c, device=device), mode=ColorNormalization.GREY_WORLD).numpy()
    want = np.minimum(c * 0.5 / c.reshape(-1, 3).mean(0), 1.0)
    np.testing.assert_allclose(got, want, rtol=1e-4)
    darker = normalize_color(wp.array((c // 2).astype(np.uint8), device=device),
                             mode=ColorNormalization.GREY_WORLD).numpy()
    np.testing.assert_allclose(darker, want, atol=0.02)  # a dimmer light changes little


@pytest.mark.parametrize("stride", [2, 3])
def test_strided_gradients_match_numpy(device, stride):
    """Spread the Sobel taps stride pixels apart and divide by the stride."""
    depth = np.random.default_rng(23).uniform(0.5, 3, (30, 40)).astype(np.float32)
    gx, gy = depth_gradients(wp.array(depth, device=device), stride=stride)
    h, w = depth.shape
    v, u = np.indices((h, w))
    want_x = np.zeros((h, w))
    want_y = np.zeros((h, w))
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            z = depth[np.clip(v + di * stride, 0, h - 1), np.clip(u + dj * stride, 0, w - 1)]
            want_x += (2 if di == 0 else 1) * dj * z
            want_y += (2 if dj == 0 else 1) * di * z
    np.testing.assert_allclose(gx.numpy(), want_x / 8 / stride, atol=1e-5)
    np.testing.assert_allclose(gy.numpy(), want_y / 8 / stride, atol=1e-5)
