"""Float tests as plain comparisons, shared by the kernels."""

import warp as wp


@wp.func
def is_nan(x: float) -> bool:
    """Whether x is NaN, the only value unequal to itself. Warp's CPU backend compiles ``wp.isnan``
    to a call into its runtime (through a conversion to double), which costs about 1 ns a pixel in a
    row loop; the comparison is one instruction on either device."""
    return x != x
