"""Sums that come out the same in any order: float quantities added as int64 fixed-point numbers.

CUDA threads that ``wp.atomic_add`` into one slot do so in whatever order they arrive, and float
addition rounds differently in each order: a float sum changes in its last bits from run to run, and a
plane fitted from such sums in its fifth digit. Integer addition is exact, so a sum of values first
rounded to a fixed grid is the same in any order and on any device: each value is added as
round(value * scale) to an int64 slot, and the slot read as slot / scale. Kernels that sum runs
of pixels in registers first (``run_span``) sum each run in float64 in the thread's fixed order and
add the run as one rounded value: the same in every run on one device, and only the run's boundaries
differ between the CPU (whole rows) and CUDA (32 pixels).

Each scale is a power of two chosen per quantity: the largest sum an accepted frame can produce stays
below 2^63, and the grid 1 / scale is far finer than the float32 rounding of the sums it replaced.
"""

import warp as wp

AREA_SCALE = 2.0**30
"""Grid steps per square metre of area sums (planes' inliers, regions' ground): a grid of 9.3e-10
m^2, against 1e-7 m^2 for one D435 pixel at 0.3 m. Sums stay exact up to 2^33 m^2 (8.6e9). With
each run's area at most ``MAX_RUN_AREA_M2`` (``area_to_fixed``), no frame of up to 1024x768 pixels
can pass that, even with a run per pixel."""

MAX_RUN_AREA_M2 = 1.0e4
"""The most one run of pixels adds to an area sum [m^2]. A pixel covers d^2 / (fx fy c^3) of a plane
at distance d whose normal makes c with its ray, so only a plane seen almost edge-on gives a run that
much: the bound keeps such a run from overflowing the sum and clips no floor a camera sees."""

UNIT_SCALE = 2.0**32
"""Grid steps per unit of sums of unit vectors (normals): exact up to 2^31 summands."""

MOMENT_SCALE = 2.0**29
"""Grid steps per unit of the plane fit's weighted moments: the weight w = 1 / max(z^2, 0.01)^2 [1/m^4],
w q and w q q^T for q within 3.4 z of the plane's foot point [m]. Each stays below 1e4 per sample, so a
sum of 786 432 samples (1024x768, every pixel) stays below 2^63 by 2x. The grid, 1.9e-9, lies
six orders below a far sample's weight (1/81 at 3 m)."""


@wp.func
def to_fixed(value: float, scale: float) -> wp.int64:
    """``value`` rounded to the grid 1 / ``scale``, as a count of grid steps."""
    return wp.int64(wp.round(wp.float64(value) * wp.float64(scale)))


@wp.func
def to_fixed64(value: wp.float64, scale: float) -> wp.int64:
    """A float64 ``value`` (a run's sum, summed in a thread's fixed order) rounded to the grid 1 / ``scale``."""
    return wp.int64(wp.round(value * wp.float64(scale)))


@wp.func
def area_to_fixed(area: float) -> wp.int64:
    """An area [m^2] on the ``AREA_SCALE`` grid, at most ``MAX_RUN_AREA_M2``."""
    return to_fixed(wp.min(area, MAX_RUN_AREA_M2), AREA_SCALE)


@wp.func
def from_fixed(steps: wp.int64, scale: float) -> wp.float64:
    """The value of ``steps`` grid steps of 1 / ``scale``."""
    return wp.float64(steps) / wp.float64(scale)
