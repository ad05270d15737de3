"""label_regions against OpenCV's connectedComponents; hole_regions on constructed masks."""

import cv2
import numpy as np
import pytest
import warp as wp

from exocross.kernels import BORDER_BOTTOM, BORDER_LEFT, BORDER_TOP, KernelError, hole_regions, label_regions


def _assert_same_partition(got, want_cv):
    """Same regions up to renumbering; ours numbered in raster order of first pixel."""
    fg = want_cv > 0
    np.testing.assert_array_equal(got >= 0, fg)
    pairs = np.unique(np.stack([got[fg], want_cv[fg]], -1), axis=0)
    assert len(np.unique(pairs[:, 0])) == len(pairs) == len(np.unique(pairs[:, 1]))
    flat = got.ravel()
    first = [np.flatnonzero(flat == k)[0] for k in range(flat.max() + 1)]
    assert first == sorted(first)


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("shape, density", [((1, 1), 1.0), ((64, 80), 0.45), ((240, 424), 0.6)])
def test_matches_opencv(device, connectivity, shape, density):
    """Partition random masks like cv2.connectedComponents, count included."""
    mask = (np.random.default_rng(11).random(shape) < density).astype(np.uint8)
    labels, count = label_regions(wp.array(mask, device=device), connectivity=connectivity,
                                  out=wp.full(shape, 55, dtype=wp.int32, device=device))
    n_cv, want = cv2.connectedComponents(mask, connectivity=connectivity)
    assert int(count.numpy()[0]) == n_cv - 1
    _assert_same_partition(labels.numpy(), want)


def test_edge_spirals(device):
    """Join a long spiral into one region (many union steps), empty masks into none."""
    mask = np.zeros((61, 61), np.uint8)
    lo, hi = 0, 60
    while lo <= hi:
        mask[lo, lo:hi + 1] = mask[lo:hi + 1, hi] = mask[hi, lo:hi + 1] = 1
        mask[lo + 2:hi + 1, lo] = 1
        mask[lo + 2, lo:lo + 3] = 1
        lo, hi = lo + 2, hi - 2
    labels, count = label_regions(wp.array(mask, device=device), connectivity=4)
    n_cv, want = cv2.connectedComponents(mask, connectivity=4)
    assert int(count.numpy()[0]) == n_cv - 1
    _assert_same_partition(labels.numpy(), want)
    _, none = label_regions(wp.zeros((5, 5), dtype=wp.uint8, device=device))
    assert int(none.numpy()[0]) == 0


def test_holes_and_border_regions(device):
    """Find interior holes (no border), a far-side region (top only) and the outside (other borders)."""
    inliers = np.zeros((40, 60), np.uint8)
    inliers[10:, 5:55] = 1           # the floor: left/right strips and the far rows are not floor
    inliers[20:26, 20:30] = 0        # hole 1
    inliers[30:33, 40:44] = 0        # hole 2
    inliers[0:15, 25:35] = 0         # obstacle entering from the top, joined to the far rows
    labels, count, border = hole_regions(wp.array(inliers, device=device))
    labels, count, border = labels.numpy(), int(count.numpy()[0]), border.numpy()
    assert count == 3  # outside (top rows + side strips + entering obstacle), hole 1, hole 2
    hole1, hole2, outside = labels[22, 25], labels[31, 41], labels[0, 0]
    assert border[hole1] == 0 and border[hole2] == 0
    assert border[outside] & BORDER_TOP and border[outside] & BORDER_LEFT and border[outside] & BORDER_BOTTOM
    assert (labels[inliers == 1] == -1).all()
    assert (border[count:] == 0).all()
    # close the sides: the top region now touches only the far border
    inliers[10:, :] = 1
    inliers[20:26, 20:30] = 0
    labels, count, border = hole_regions(wp.array(inliers, device=device))
    assert border.numpy()[labels.numpy()[0, 0]] == BORDER_TOP | 4 | 8  # top rows span left to right


def test_exception():
    """Reject connectivity other than 4 or 8."""
    with pytest.raises(KernelError, match="connectivity"):
        label_regions(wp.zeros((3, 3), dtype=wp.uint8, device="cpu"), connectivity=6)
