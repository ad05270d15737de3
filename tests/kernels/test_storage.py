"""ArrayGroup (kernels/_storage.py): views of one buffer, cleared together."""

import numpy as np
import warp as wp

from exocross.kernels._storage import ArrayGroup


def test_group_views_are_aligned_independent_and_cleared_together():
    """Each array has its shape and dtype, starts 16-byte aligned, holds its own values without
    touching its neighbours, and one zero_ or fill_ resets them all."""
    group = ArrayGroup("cpu", [((3,), wp.int32), ((2, 3), wp.int64), ((5,), wp.vec3), ((1,), wp.int32)])
    counts, sums, points, last = group.arrays
    assert [a.shape for a in group.arrays] == [(3,), (2, 3), (5,), (1,)]
    assert [a.dtype for a in group.arrays] == [wp.int32, wp.int64, wp.vec3, wp.int32]
    assert all(a.ptr % 16 == 0 and a.is_contiguous for a in group.arrays)
    assert all(not a.numpy().any() for a in group.arrays)  # allocated zeroed
    counts.assign(np.array([1, 2, 3], np.int32))
    sums.assign(np.full((2, 3), -2 ** 40, np.int64))
    points.fill_(wp.vec3(1.5, -2.0, 3.0))
    last.fill_(9)
    np.testing.assert_array_equal(counts.numpy(), [1, 2, 3])
    np.testing.assert_array_equal(sums.numpy(), np.full((2, 3), -2 ** 40))
    np.testing.assert_array_equal(last.numpy(), [9])
    group.zero_()
    assert all(not a.numpy().any() for a in group.arrays)
    group.fill_(-1)
    np.testing.assert_array_equal(counts.numpy(), [-1, -1, -1])
    np.testing.assert_array_equal(sums.numpy(), np.full((2, 3), -1))  # every word -1: the int64 is -1 too


def test_a_view_outlives_its_group():
    """An array taken from a group stays valid when the group object is gone: it holds the buffer."""
    import gc

    group = ArrayGroup("cpu", [((1000,), wp.int32), ((4,), wp.float32)])
    kept = group.arrays[0]
    kept.fill_(7)
    del group
    gc.collect()
    ArrayGroup("cpu", [((2000,), wp.int32)]).fill_(-5)  # memory a freed buffer would be handed to
    np.testing.assert_array_equal(kept.numpy(), np.full(1000, 7))
