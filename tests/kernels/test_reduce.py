"""bin_indices, color_bin_indices, label_histograms and label_stats against NumPy."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import KernelError, bin_indices, color_bin_indices, label_histograms, label_stats


def _ref_bins(values, lo, hi, n):
    valid = ~np.isnan(values) & (values >= lo) & (values <= hi)
    b = np.floor((np.where(valid, values, lo) - lo) / (hi - lo) * n).astype(np.int64)
    return np.where(valid, np.minimum(b, n - 1), -1)


@pytest.mark.parametrize("bin_count, lo, hi", [(18, -np.pi / 2, np.pi / 2), (36, -np.pi, np.pi), (1, 0.0, 1.0)])
def test_bins_match_numpy(device, bin_count, lo, hi):
    """Bin like the NumPy reference; hi itself in the last bin, NaN and out of range -1."""
    v = np.random.default_rng(12).uniform(lo - 0.3, hi + 0.3, (30, 40)).astype(np.float32)
    v[0, :3] = [np.nan, lo, hi]
    got = bin_indices(wp.array(v, device=device), lo=lo, hi=hi, bin_count=bin_count,
                      out=wp.full(v.shape, 99, dtype=wp.int32, device=device)).numpy()
    want = _ref_bins(v.astype(np.float32), np.float32(lo), np.float32(hi), bin_count)
    assert (got == want).mean() > 0.999  # float32 rounding at bin edges
    assert got[0, 0] == -1 and got[0, 1] == 0 and got[0, 2] == bin_count - 1


def test_histograms_match_numpy(device):
    """Count bins per region like np.add.at, skipping -1 labels and bins."""
    rng = np.random.default_rng(13)
    labels = rng.integers(-1, 5, (60, 80)).astype(np.int32)
    bins = rng.integers(-1, 18, (60, 80)).astype(np.int32)
    got = label_histograms(wp.array(labels, device=device), wp.array(bins, device=device), label_count=5,
                           bin_count=18, out=wp.full((5, 18), 3, dtype=wp.int32, device=device)).numpy()
    want = np.zeros((5, 18), np.int64)
    ok = (labels >= 0) & (bins >= 0)
    np.add.at(want, (labels[ok], bins[ok]), 1)
    np.testing.assert_array_equal(got, want)


def test_color_bins_match_numpy(device):
    """Index joint colour bins (b0 * n + b1) * n + b2 like NumPy."""
    c = np.random.default_rng(14).uniform(0, 1, (20, 30, 3)).astype(np.float32)
    c[0, 0] = (1.0, 0.0, 0.5)
    c[0, 1, 1] = np.nan
    got = color_bin_indices(wp.array(c, device=device), bins_per_channel=4).numpy()
    b = np.clip((np.nan_to_num(c) * 4).astype(np.int64), 0, 3)
    want = (b[..., 0] * 4 + b[..., 1]) * 4 + b[..., 2]
    want[0, 1] = -1
    np.testing.assert_array_equal(got, want)


def test_color_bins_of_a_device_window_land_in_its_place(device):
    """With a window (rows, cols, v0, u0), the top-left rows x cols of the colour are binned into
    out[v0:v0 + rows, u0:u0 + cols] as the slice alone bins; the rest of out stays."""
    c = np.random.default_rng(17).uniform(0, 1, (6, 9, 3)).astype(np.float32)
    c[1, 2, 0] = np.nan
    c[0, 3, 2] = np.nan
    color = wp.array(c, device=device)
    out = wp.full((10, 20), 99, dtype=wp.int32, device=device)
    window = wp.array(np.array([5, 7, 3, 11], np.int32), device=device)
    color_bin_indices(color, bins_per_channel=4, out=out, window=window)
    want = np.full((10, 20), 99, np.int32)
    want[3:8, 11:18] = color_bin_indices(wp.array(np.ascontiguousarray(c[:5, :7]), device=device),
                                         bins_per_channel=4).numpy()
    np.testing.assert_array_equal(out.numpy(), want)
    assert want[4, 13] == -1 and want[3, 14] == -1


def test_stats_match_numpy(device):
    """Give count, min, max, sum and mean per region like NumPy, skipping NaN; empty regions flagged."""
    rng = np.random.default_rng(15)
    labels = rng.integers(-1, 4, (50, 60)).astype(np.int32)
    labels[labels == 2] = 1  # region 2 stays empty
    values = rng.uniform(0.2, 1.5, (50, 60)).astype(np.float32)
    values[rng.random(values.shape) < 0.1] = np.nan
    count, vmin, vmax, vsum, vmean = (a.numpy() for a in label_stats(
        wp.array(labels, device=device), wp.array(values, device=device), label_count=4))
    for k in range(4):
        sel = (labels == k) & ~np.isnan(values)
        assert count[k] == sel.sum()
        if sel.any():
            assert vmin[k] == values[sel].min() and vmax[k] == values[sel].max()
            np.testing.assert_allclose(vsum[k], values[sel].sum(dtype=np.float64), rtol=1e-4)
            np.testing.assert_allclose(vmean[k], values[sel].mean(dtype=np.float64), rtol=1e-4)
    assert count[2] == 0 and np.isnan(vmean[2]) and vmin[2] == np.inf and vmax[2] == -np.inf


def test_exception():
    """Reject empty bin ranges and mismatched shapes."""
    v = wp.zeros((2, 2), dtype=wp.float32, device="cpu")
    with pytest.raises(KernelError, match="lo < hi"):
        bin_indices(v, lo=1.0, hi=1.0, bin_count=4)
    with pytest.raises(KernelError, match="bins"):
        label_histograms(wp.zeros((2, 2), dtype=wp.int32, device="cpu"), wp.zeros((2, 3), dtype=wp.int32, device="cpu"),
                         label_count=1, bin_count=1)
