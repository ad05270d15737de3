"""The frame's read-back (pipeline/transfer.py): arrays gathered into one buffer and copied back once."""

import numpy as np
import pytest
import warp as wp

from exocross.pipeline.transfer import HostMirror, _Pack


def _arrays(device, rng):
    """Arrays of the kinds the stages read back: a count, floats, vec3 rows, a strided column view."""
    table = wp.array(rng.integers(0, 100, (3, 4)).astype(np.int32), device=device)
    return [wp.array(np.array([7], np.int32), device=device),
            wp.array(rng.random(61).astype(np.float32), device=device),   # 244 bytes: the next one is padded
            wp.array(rng.random((5, 4, 3)).astype(np.float32), dtype=wp.vec3, device=device),
            table[:, 1]]


def test_a_pack_gives_each_array_back_aligned_and_refreshes_on_each_copy():
    """Each host view equals its array, starts 16-byte aligned in the one buffer, and follows new
    contents on the next copy (the buffer is reused, the views stay the same objects)."""
    rng = np.random.default_rng(3)
    arrays = _arrays("cpu", rng)
    pack = _Pack(arrays, graph=False)
    for round_ in range(2):
        pack.copy()
        for view, array in zip(pack.host_views, arrays):
            np.testing.assert_array_equal(view, array.numpy())
            assert view.ctypes.data % 16 == 0
        arrays[1].assign(rng.random(61).astype(np.float32))
        arrays[0].fill_(round_ + 11)
    assert not np.array_equal(pack.host_views[1], arrays[1].numpy())  # until the next copy


def test_a_pack_copies_what_the_gathering_kernel_cannot_one_by_one():
    """Arrays the one-launch gather refuses (an empty one, 7 bytes, a view from an odd address, a
    strided column) come back by their own copies beside the gathered ones, each equal to its array."""
    rng = np.random.default_rng(6)
    table = wp.array(rng.integers(0, 100, (3, 4)).astype(np.int32), device="cpu")
    raw = wp.array(rng.integers(0, 255, 16).astype(np.uint8), device="cpu")
    arrays = [wp.zeros(0, dtype=wp.int32, device="cpu"),
              wp.array(rng.integers(0, 255, 7).astype(np.uint8), device="cpu"), raw[1:9], table[:, 2],
              wp.array(rng.integers(-2 ** 40, 2 ** 40, 5), dtype=wp.int64, device="cpu"),
              wp.array(rng.random((2, 3)).astype(np.float32), dtype=wp.vec3, device="cpu")]
    pack = _Pack(arrays, graph=False)
    assert pack._gather is not None and len(pack._gather.sources) == 2  # the int64 and the vec3 rows
    pack.copy()
    for view, array in zip(pack.host_views, arrays):
        np.testing.assert_array_equal(view, array.numpy())


def test_the_mirror_reads_cpu_arrays_in_place():
    """On the CPU there is nothing to copy: the views are the arrays' own memory."""
    arrays = _arrays("cpu", np.random.default_rng(4))
    views = HostMirror().fetch(arrays)
    arrays[0].fill_(42)
    assert views[0][0] == 42


@pytest.mark.cuda
@pytest.mark.skipif(not wp.get_cuda_device_count(), reason="needs a CUDA device")
def test_the_mirror_on_cuda_follows_new_contents_through_its_graph():
    """On CUDA the first fetch copies directly, the second captures the copies, later ones replay
    them: every fetch gives the arrays' current contents."""
    rng = np.random.default_rng(5)
    arrays = _arrays("cuda:0", rng)
    mirror = HostMirror(graph=True)
    for round_ in range(4):
        arrays[1].assign(rng.random(61).astype(np.float32))
        arrays[0].fill_(round_)
        for view, array in zip(mirror.fetch(arrays), arrays):
            np.testing.assert_array_equal(view, array.numpy())
