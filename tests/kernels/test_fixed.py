"""The fixed-point sums of kernels/_fixed.py: the same bits in any order of addition, and accurate."""

import numpy as np
import warp as wp

from exocross.kernels._fixed import AREA_SCALE, from_fixed, to_fixed


@wp.kernel
def _sum_in_order(values: wp.array[float], order: wp.array[wp.int32], fixed_out: wp.array[wp.int64],
                  float_out: wp.array[float]):
    for t in range(order.shape[0]):
        v = values[order[t]]
        fixed_out[0] = fixed_out[0] + to_fixed(v, AREA_SCALE)
        float_out[0] = float_out[0] + v


@wp.kernel
def _read(steps: wp.array[wp.int64], out: wp.array[wp.float64]):
    out[0] = from_fixed(steps[0], AREA_SCALE)


def _sums(values: np.ndarray, order: np.ndarray) -> tuple[float, float]:
    fixed = wp.zeros(1, dtype=wp.int64, device="cpu")
    floats = wp.zeros(1, dtype=wp.float32, device="cpu")
    wp.launch(_sum_in_order, dim=1, inputs=[wp.array(values, device="cpu"), wp.array(order, device="cpu")],
              outputs=[fixed, floats], device="cpu")
    total = wp.zeros(1, dtype=wp.float64, device="cpu")
    wp.launch(_read, dim=1, inputs=[fixed], outputs=[total], device="cpu")
    return float(total.numpy()[0]), float(floats.numpy()[0])


def test_a_fixed_point_sum_is_the_same_in_any_order_where_a_float_sum_is_not():
    rng = np.random.default_rng(7)
    # pixel areas of a floor from 0.3 to 4 m away: 1e-7 to 1e-4 m^2, a mix whose float sum rounds by order
    values = (10.0 ** rng.uniform(-7, -4, 20000)).astype(np.float32)
    forward = np.arange(values.size, dtype=np.int32)
    orders = [forward, forward[::-1].copy(), rng.permutation(values.size).astype(np.int32)]
    fixed, floats = zip(*(_sums(values, order) for order in orders))
    assert len(set(floats)) > 1  # the reason for it: float32 sums of these values depend on the order
    assert len(set(fixed)) == 1
    exact = float(values.astype(np.float64).sum())
    assert abs(fixed[0] - exact) <= values.size * 0.5 / AREA_SCALE  # at most half a grid step per value
