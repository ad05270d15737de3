"""gather_words (kernels/gather.py) against NumPy's byte copies."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import KernelError, gather_plan, gather_words

DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() else [])


def _sources(rng):
    """Host arrays of the read-back's kinds, one of them float32 with NaN payloads that a float copy
    might canonicalise, and a single word."""
    payloads = np.array([0x7FC00001, 0x7F800001, 0xFFC12345, 0x3F800000], np.uint32).view(np.float32)
    return [np.array([7], np.int32),
            rng.random(61).astype(np.float32),
            payloads,
            rng.standard_normal((5, 4, 3)).astype(np.float32),
            rng.integers(-2 ** 31, 2 ** 31 - 1, (64, 18), dtype=np.int64).astype(np.int32)]


def _device_arrays(host, device):
    return [wp.array(a, dtype=wp.vec3, device=device) if a.ndim == 3 else wp.array(a, device=device) for a in host]


@pytest.mark.parametrize("device", [pytest.param(d, marks=pytest.mark.cuda) if d != "cpu" else d for d in DEVICES])
def test_gather_places_each_array_bit_for_bit_at_its_offset(device):
    """Each source's bytes land at its destination offset, in the given (not sorted) order, and the
    words between destinations stay as they were."""
    rng = np.random.default_rng(11)
    host = _sources(rng)
    sizes = [a.nbytes for a in host]
    # destinations in reverse order, with gaps of 1, 3, 0, 1 and 2 words before them
    offsets, at = [], 0
    for size, gap in zip(reversed(sizes), [4, 12, 0, 4, 8]):
        at += gap
        offsets.append(at)
        at += size
    offsets = offsets[::-1]
    total_words = at // 4 + 2
    before = rng.integers(0, 2 ** 31 - 1, total_words).astype(np.int32)
    out = wp.array(before, device=device)
    plan = gather_plan(_device_arrays(host, device), offsets)  # the plan keeps the arrays alive
    assert plan.words == sum(sizes) // 4
    gather_words(plan, out)
    want = before.view(np.uint8).copy()
    for a, offset in zip(host, offsets):
        want[offset:offset + a.nbytes] = a.view(np.uint8).ravel()
    np.testing.assert_array_equal(out.numpy().view(np.uint8), want)


def test_gather_refuses_what_it_cannot_copy_as_words():
    """Strided views, sizes or offsets off the 4-byte grid and outputs too short are errors, not
    silent partial copies."""
    table = wp.array(np.arange(12, dtype=np.int32).reshape(3, 4), device="cpu")
    with pytest.raises(KernelError, match="contiguous"):
        gather_plan([table[:, 1]], [0])
    with pytest.raises(KernelError, match="4-byte"):
        gather_plan([wp.array(np.zeros(3, np.uint8), device="cpu")], [0])
    with pytest.raises(KernelError, match="4-byte"):
        gather_plan([table], [2])
    bytes_ = wp.array(np.zeros(12, np.uint8), device="cpu")
    with pytest.raises(KernelError, match="word-aligned"):
        gather_plan([bytes_[1:9]], [0])  # 8 bytes from an odd address
    with pytest.raises(KernelError, match="non-empty"):
        gather_plan([wp.zeros(0, dtype=wp.int32, device="cpu")], [0])
    with pytest.raises(KernelError, match="one destination per array"):
        gather_plan([table], [0, 64])
    plan = gather_plan([table], [16])
    with pytest.raises(KernelError, match="at least 16 words"):
        gather_words(plan, wp.zeros(15, dtype=wp.int32, device="cpu"))
