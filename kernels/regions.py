"""Connected regions of a mask, and the holes a plane's inlier mask encloses.

Labelling is union-find with atomics (Playne & Hawick, "A new algorithm for parallel connected-
component labelling on GPUs", 2018): every foreground pixel starts as its own root, each merges
with its already-visited 8-neighbours through atomic_min on the roots, then every pixel follows its
root. Three launches and a scan, no host loop, so it runs inside one frame on the device; on the CPU
the same kernels run serially and give the same labels.
"""

import warp as wp

from ._checks import check_array, output_array
from ._launch import row_span, span_dim, span_first
from .errors import KernelError

wp.set_module_options({"enable_backward": False})  # forward only: nothing here is differentiated

BORDER_TOP = wp.constant(1)
BORDER_BOTTOM = wp.constant(2)
BORDER_LEFT = wp.constant(4)
BORDER_RIGHT = wp.constant(8)


@wp.func
def _find(parent: wp.array[wp.int32], x: int) -> int:
    while parent[x] != x:
        x = parent[x]
    return x


@wp.func
def _union(parent: wp.array[wp.int32], a: int, b: int):
    done = bool(False)
    while not done:
        a = _find(parent, a)
        b = _find(parent, b)
        if a < b:
            old = wp.atomic_min(parent, b, a)
            done = old == b
            b = old
        elif b < a:
            old = wp.atomic_min(parent, a, b)
            done = old == a
            a = old
        else:
            done = True


@wp.kernel
def _init_parent_kernel(mask: wp.array2d[wp.uint8], span: int, parent_out: wp.array[wp.int32]):
    i, s = wp.tid()
    j0 = span_first(s, span)
    j = j0 - 1
    while j + 1 < wp.min(j0 + span, mask.shape[1]):
        j += 1
        idx = i * mask.shape[1] + j  # parent pointers index pixels linearly
        if mask[i, j] != wp.uint8(0):
            parent_out[idx] = idx
        else:
            parent_out[idx] = -1


@wp.kernel
def _merge_kernel(mask: wp.array2d[wp.uint8], connectivity: int, span: int, parent: wp.array[wp.int32]):
    i, s = wp.tid()
    w = mask.shape[1]
    j0 = span_first(s, span)
    j = j0 - 1
    while j + 1 < wp.min(j0 + span, w):
        j += 1
        if mask[i, j] == wp.uint8(0):
            continue
        idx = i * w + j
        if j > 0 and mask[i, j - 1] != wp.uint8(0):
            _union(parent, idx, idx - 1)
        if i > 0:
            if mask[i - 1, j] != wp.uint8(0):
                _union(parent, idx, idx - w)
            if connectivity == 8:
                if j > 0 and mask[i - 1, j - 1] != wp.uint8(0):
                    _union(parent, idx, idx - w - 1)
                if j + 1 < w and mask[i - 1, j + 1] != wp.uint8(0):
                    _union(parent, idx, idx - w + 1)


@wp.kernel
def _flatten_kernel(width: int, span: int, parent: wp.array[wp.int32], is_root_out: wp.array[wp.int32]):
    i, s = wp.tid()
    j0 = span_first(s, span)
    j = j0 - 1
    while j + 1 < wp.min(j0 + span, width):
        j += 1
        idx = i * width + j
        root = int(-1)
        if parent[idx] >= 0:
            root = _find(parent, idx)
            parent[idx] = root
        is_root_out[idx] = wp.where(root == idx, 1, 0)


@wp.kernel
def _compact_labels_kernel(parent: wp.array[wp.int32], root_rank: wp.array[wp.int32],
                           span: int, labels_out: wp.array2d[wp.int32], count_out: wp.array[wp.int32]):
    i, s = wp.tid()
    w = labels_out.shape[1]
    j0 = span_first(s, span)
    j = j0 - 1
    while j + 1 < wp.min(j0 + span, w):
        j += 1
        idx = i * w + j
        root = parent[idx]
        if root < 0:
            labels_out[i, j] = -1
        else:
            labels_out[i, j] = root_rank[root]  # exclusive scan: roots numbered 0, 1, ... in raster order
        if idx == parent.shape[0] - 1:
            last = int(0)
            if root == idx:
                last = 1
            count_out[0] = root_rank[idx] + last


def label_regions(
    mask: wp.array,
    *,
    connectivity: int = 8,
    out: wp.array | None = None,
    count_out: wp.array | None = None,
    scratch: tuple[wp.array, wp.array, wp.array] | None = None,
) -> tuple[wp.array, wp.array]:
    """Connected regions of the non-zero pixels of a mask.

    Args:
        mask: Foreground where non-zero, shape (H, W), uint8.
        connectivity: 4 or 8.
        out: Label buffer, shape (H, W), int32.
        count_out: Region count buffer, shape (1,), int32.
        scratch: Three int32 buffers of shape (H * W,) reused across calls (allocated when None).

    Returns:
        (labels, count): labels 0..count-1 numbered in raster order of each region's first pixel, -1
        for background, shape (H, W); count, shape (1,), int32; both on ``mask.device``.
    """
    check_array("mask", mask, shape=("H", "W"), dtype=wp.uint8)
    if connectivity not in (4, 8):
        raise KernelError(f"connectivity: expected 4 or 8, got {connectivity}")
    device = mask.device
    pixel_count = mask.shape[0] * mask.shape[1]
    out = output_array("out", out, mask.shape, wp.int32, device)
    count_out = output_array("count_out", count_out, (1,), wp.int32, device)
    if scratch is None:
        scratch = tuple(wp.empty(pixel_count, dtype=wp.int32, device=device) for _ in range(3))
    for k, buffer in enumerate(scratch):
        check_array(f"scratch[{k}]", buffer, shape=(pixel_count,), dtype=wp.int32, device=device)
    parent, is_root, rank = scratch
    span = row_span(device, mask.shape[1])
    dim = span_dim(*mask.shape, span)
    wp.launch(_init_parent_kernel, dim=dim, inputs=[mask, span], outputs=[parent], device=device)
    wp.launch(_merge_kernel, dim=dim, inputs=[mask, int(connectivity), span], outputs=[parent], device=device)
    wp.launch(_flatten_kernel, dim=dim, inputs=[mask.shape[1], span], outputs=[parent, is_root], device=device)
    wp.utils.array_scan(is_root, rank, inclusive=False)
    wp.launch(_compact_labels_kernel, dim=dim, inputs=[parent, rank, span], outputs=[out, count_out], device=device)
    return out, count_out


@wp.kernel
def _not_inlier_kernel(inliers: wp.array2d[wp.uint8], mask_out: wp.array2d[wp.uint8]):
    i, j = wp.tid()
    if inliers[i, j] == wp.uint8(0):
        mask_out[i, j] = wp.uint8(1)
    else:
        mask_out[i, j] = wp.uint8(0)


@wp.func
def border_bits(i: int, j: int, height: int, width: int) -> int:
    """The image borders pixel (i, j) lies on, as ``BORDER_*`` bits (0 inside)."""
    bits = int(0)
    if i == 0:
        bits = bits | BORDER_TOP
    if i == height - 1:
        bits = bits | BORDER_BOTTOM
    if j == 0:
        bits = bits | BORDER_LEFT
    if j == width - 1:
        bits = bits | BORDER_RIGHT
    return bits


@wp.kernel
def _border_flags_kernel(labels: wp.array2d[wp.int32], flags_out: wp.array[wp.int32]):
    i, j = wp.tid()
    label = labels[i, j]
    if label < 0:
        return
    bits = border_bits(i, j, labels.shape[0], labels.shape[1])
    if bits != 0:
        wp.atomic_or(flags_out, label, bits)


def hole_regions(
    inliers: wp.array,
    *,
    connectivity: int = 8,
    labels_out: wp.array | None = None,
    count_out: wp.array | None = None,
    border_out: wp.array | None = None,
    scratch: tuple[wp.array, wp.array, wp.array, wp.array] | None = None,
) -> tuple[wp.array, wp.array, wp.array]:
    """Regions of the pixels that are not inliers of a plane, with the image borders each touches.

    A region touching no border is an interior hole of the inlier mask: every pixel around it is an
    inlier. A region touching only the top border (``BORDER_TOP``) is the far side of a downward-
    looking camera: an obstacle entering the view, not yet enclosed. The caller decides which to keep.

    Args:
        inliers: Plane inliers where non-zero, shape (H, W), uint8.
        connectivity: 4 or 8, for the non-inlier regions.
        labels_out: Buffer, shape (H, W), int32.
        count_out: Buffer, shape (1,), int32.
        border_out: Buffer of at least H * W entries, int32 (any region count fits).
        scratch: A uint8 (H, W) mask buffer and the three int32 (H * W,) buffers of ``label_regions``.

    Returns:
        (labels, count, border): region per pixel (-1 for inliers), shape (H, W); region count, shape (1,);
        border bits per region (``BORDER_TOP | BORDER_BOTTOM | BORDER_LEFT | BORDER_RIGHT``), shape (H * W,),
        entries past count are 0. All on ``inliers.device``.
    """
    check_array("inliers", inliers, shape=("H", "W"), dtype=wp.uint8)
    device = inliers.device
    pixel_count = inliers.shape[0] * inliers.shape[1]
    if scratch is None:
        mask = wp.empty(inliers.shape, dtype=wp.uint8, device=device)
        label_scratch = None
    else:
        mask, label_scratch = scratch[0], scratch[1:]
        check_array("scratch[0]", mask, shape=inliers.shape, dtype=wp.uint8, device=device)
    border_out = output_array("border_out", border_out, (pixel_count,), wp.int32, device)
    wp.launch(_not_inlier_kernel, dim=inliers.shape, inputs=[inliers], outputs=[mask], device=device)
    labels_out, count_out = label_regions(mask, connectivity=connectivity, out=labels_out, count_out=count_out,
                                          scratch=label_scratch)
    border_out.zero_()
    wp.launch(_border_flags_kernel, dim=inliers.shape, inputs=[labels_out], outputs=[border_out], device=device)
    return labels_out, count_out, border_out
