"""normalize_color and l0_smooth against NumPy; L0 against a plain implementation of Xu et al. 2011."""

import numpy as np
import pytest
import warp as wp

from exocross.kernels import ColorNormalization, KernelError, l0_smooth, normalize_color


def test_normalize_matches_numpy(device):
    """Divide by 255, or by R + G + B with black mapped to grey."""
    c = np.random.default_rng(16).integers(0, 256, (20, 30, 3)).astype(np.uint8)
    c[0, 0] = 0
    unit = normalize_color(wp.array(c, device=device), mode=ColorNormalization.UNIT).numpy()
    np.testing.assert_allclose(unit, c / 255.0, rtol=1e-6)
    chroma = normalize_color(wp.array(c, device=device),
                             out=wp.full(c.shape, 9.0, dtype=wp.float32, device=device)).numpy()
    total = c.astype(np.float64).sum(-1, keepdims=True)
    want = np.where(total > 0, c / np.maximum(total, 1), 1.0 / 3.0)
    np.testing.assert_allclose(chroma, want, rtol=1e-6)
    # a uniformly dimmer light leaves chromaticity unchanged
    dim = (c.astype(np.float64) * 0.5).round().astype(np.uint8)
    bright = c[(total[..., 0] > 300)]
    half = normalize_color(wp.array(dim, device=device)).numpy()[(total[..., 0] > 300)]
    np.testing.assert_allclose(half, bright / bright.sum(-1, keepdims=True), atol=0.02)


def _psf2otf_forward_difference(shape, axis):
    """OTF of the [1, -1] kernel as MATLAB's psf2otf builds it (centre moved to the origin)."""
    psf = np.zeros(shape)
    if axis == 1:
        psf[0, 0], psf[0, -1] = -1.0, 1.0
    else:
        psf[0, 0], psf[-1, 0] = -1.0, 1.0
    return np.fft.fft2(psf)


def _ref_l0_smooth(image, lam, kappa, beta_max):
    """Xu et al. 2011, Algorithm 1, in the form of the authors' MATLAB code, float64."""
    s = image.astype(np.float64).copy()
    h_, w_ = image.shape[:2]
    otf_x = _psf2otf_forward_difference((h_, w_), 1)
    otf_y = _psf2otf_forward_difference((h_, w_), 0)
    normin1 = np.fft.fft2(s, axes=(0, 1))
    denormin2 = (np.abs(otf_x) ** 2 + np.abs(otf_y) ** 2)[..., None]
    beta = 2 * lam
    while beta < beta_max:
        h = np.roll(s, -1, axis=1) - s
        v = np.roll(s, -1, axis=0) - s
        small = (h**2 + v**2).sum(-1) < lam / beta
        h[small] = 0
        v[small] = 0
        normin2 = np.conj(otf_x)[..., None] * np.fft.fft2(h, axes=(0, 1)) + np.conj(otf_y)[..., None] * np.fft.fft2(v, axes=(0, 1))
        s = np.real(np.fft.ifft2((normin1 + beta * normin2) / (1 + beta * denormin2), axes=(0, 1)))
        beta *= kappa
    return s


def _piecewise_image(shape, rng):
    img = np.zeros((*shape, 3))
    img[:, : shape[1] // 3] = (0.8, 0.2, 0.1)
    img[:, shape[1] // 3:] = (0.2, 0.5, 0.7)
    img[shape[0] // 2:, shape[1] // 2:] = (0.9, 0.9, 0.2)
    return (img + rng.normal(0, 0.04, img.shape)).astype(np.float32)


@pytest.mark.parametrize("shape, lam", [((32, 48), 2e-2), ((45, 61), 5e-3)])
def test_l0_matches_reference(device, shape, lam):
    """Match the float64 reference of the published algorithm on a noisy piecewise-constant image."""
    pytest.importorskip("torch")
    img = _piecewise_image(shape, np.random.default_rng(17))
    got = l0_smooth(wp.array(img, device=device), lam=lam).numpy()
    want = _ref_l0_smooth(img, lam, 2.0, 1e5)
    # the threshold is a hard switch: allow a handful of float32 flips near it
    close = np.abs(got - want) < 1e-3
    assert close.mean() > 0.99
    assert np.abs(got - want).mean() < 2e-3


def test_l0_buffers_follow_a_new_schedule(device):
    """Kept buffers give what fresh ones give when lambda and kappa change between calls, and keep the
    spectral filters of one beta schedule only (memory stays bounded across schedules)."""
    from exocross.kernels import L0Buffers

    img = wp.array(_piecewise_image((24, 40), np.random.default_rng(21)), device=device)
    kept = L0Buffers(img)
    for lam, kappa in ((2e-2, 4.0), (5e-3, 2.0), (2e-2, 4.0)):
        np.testing.assert_array_equal(l0_smooth(img, lam=lam, kappa=kappa, buffers=kept).numpy(),
                                      l0_smooth(img, lam=lam, kappa=kappa).numpy())
    if kept.transform == "fft":  # ... and only the last schedule's filters are kept: 2 lam * 4^k < 1e5, k = 0..10
        assert len(kept.solver._filters[(24, 40)][1]) == 11


def _ref_fourier_basis(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The real orthonormal Fourier basis of length n (columns: the constant; for k = 1 .. (n - 1) // 2
    the pair sqrt(2 / n) cos(2 pi k t / n), sqrt(2 / n) sin(2 pi k t / n); for even n the alternating
    (-1)^t / sqrt(n)) and the eigenvalues 2 - 2 cos(2 pi k / n) of D^T D on it, float64."""
    t = np.arange(n)[:, None]
    pairs = np.arange(1, (n - 1) // 2 + 1)
    columns, frequencies = [np.full((n, 1), 1.0 / np.sqrt(n))], [np.zeros(1)]
    if pairs.size:
        angle = 2.0 * np.pi * t * pairs[None, :] / n
        trig = np.empty((n, 2 * pairs.size))
        trig[:, 0::2], trig[:, 1::2] = np.cos(angle), np.sin(angle)
        columns.append(np.sqrt(2.0 / n) * trig)
        frequencies.append(np.repeat(pairs, 2))
    if n % 2 == 0:
        columns.append(np.where(t % 2 == 0, 1.0, -1.0) / np.sqrt(n))
        frequencies.append(np.array([n // 2]))
    k = np.concatenate(frequencies)
    return np.concatenate(columns, axis=1), 2.0 - 2.0 * np.cos(2.0 * np.pi * k / n)


def test_the_reference_basis_diagonalises_the_circular_laplacian():
    """Q is orthonormal and Q^T (D^T D) Q is diagonal with 2 - 2 cos(2 pi k / n), for odd and even n."""
    for n in (1, 2, 7, 12, 45):
        q, eigenvalues = _ref_fourier_basis(n)
        difference = np.roll(np.eye(n), 1, axis=1) - np.eye(n)  # (D x)[t] = x[t + 1] - x[t]
        np.testing.assert_allclose(q.T @ q, np.eye(n), atol=1e-12)
        np.testing.assert_allclose(q.T @ difference.T @ difference @ q, np.diag(eigenvalues), atol=1e-12)


def test_the_basis_kernel_makes_the_reference_basis_of_the_devices_size(device):
    """The kernel fills the top-left n x n of larger buffers with the reference basis in float32, its
    transpose and the eigenvalues, for the length the size array gives on each axis; the rest stays."""
    from exocross.kernels.color import _fourier_basis_kernel

    for rows, cols in ((7, 12), (45, 2), (1, 30)):
        size = wp.array(np.array([rows, cols], np.int32), device=device)
        for axis, n in enumerate((rows, cols)):
            q, q_t = (wp.full((48, 48), 9.0, dtype=float, device=device) for _ in range(2))
            eigenvalues = wp.full(48, 9.0, dtype=float, device=device)
            wp.launch(_fourier_basis_kernel, dim=q.shape, inputs=[size, axis], outputs=[q, q_t, eigenvalues],
                      device=device)
            want_q, want_eigenvalues = _ref_fourier_basis(n)
            got = q.numpy()
            np.testing.assert_allclose(got[:n, :n], want_q.astype(np.float32), rtol=0, atol=1e-7)
            np.testing.assert_array_equal(q_t.numpy()[:n, :n], got[:n, :n].T)
            np.testing.assert_allclose(eigenvalues.numpy()[:n], want_eigenvalues.astype(np.float32), rtol=0, atol=1e-6)
            assert (got[n:, :] == 9.0).all() and (got[:, n:] == 9.0).all() and (eigenvalues.numpy()[n:] == 9.0).all()


def test_the_basis_solve_is_the_reference_basis_products_in_the_top_left(device):
    """One solve of the basis transform, Q_H [(Q_H^T R Q_W) / (1 + beta (l_H (+) l_W))] Q_W^T with the
    image's own constant mode, against float64 NumPy on the top-left size of larger buffers, for sizes
    whose rows fill no whole block of a thread's rows (and fewer than one); the rest of ``out`` stays."""
    from exocross.kernels.color import _FourierBasisSolve, _pixels

    rng = np.random.default_rng(31)
    beta = 0.37
    for rows, cols in ((17, 25), (23, 30), (2, 9), (21, 1)):
        image, rhs = (rng.random((23, 30, 3)).astype(np.float32) for _ in range(2))
        size = wp.array(np.array([rows, cols], np.int32), device=device)
        image_device, rhs_device = wp.array(image, device=device), wp.array(rhs, device=device)
        out = wp.full((23, 30, 3), 9.0, dtype=wp.float32, device=device)
        solver = _FourierBasisSolve(image_device, size)
        solver.begin(_pixels(image_device))
        solver.solve(_pixels(rhs_device), _pixels(out), beta, (2e-2, 4.0, 1e5))
        q_rows, l_rows = _ref_fourier_basis(rows)
        q_cols, l_cols = _ref_fourier_basis(cols)
        spectrum = np.einsum("ti,tsc,sj->ijc", q_rows, rhs[:rows, :cols].astype(np.float64), q_cols)
        spectrum /= 1.0 + beta * (l_rows[:, None, None] + l_cols[None, :, None])
        spectrum[0, 0] = image[:rows, :cols].astype(np.float64).sum(axis=(0, 1)) / np.sqrt(rows * cols)
        want = np.einsum("ti,ijc,sj->tsc", q_rows, spectrum, q_cols)
        got = out.numpy()
        np.testing.assert_allclose(got[:rows, :cols], want, rtol=0, atol=2e-6)
        assert (got[rows:] == 9.0).all() and (got[:, cols:] == 9.0).all()


@pytest.mark.parametrize("transform", ["fft", "basis"])
def test_l0_smooths_the_top_left_size_of_larger_buffers_as_an_image_of_that_size(transform):
    """With buffers for a larger shape and their size set, the top-left part is smoothed bit for bit as
    the same pixels alone, whatever the rest of the buffers holds, for sizes that come and go."""
    from exocross.kernels import L0Buffers

    rng = np.random.default_rng(27)
    big = wp.array(rng.random((40, 64, 3)).astype(np.float32) * 9.0, device="cpu")  # garbage around the image
    out = wp.empty_like(big)
    buffers = L0Buffers(big, transform=transform)
    for rows, cols in ((30, 48), (40, 64), (17, 25), (30, 48)):
        image = _piecewise_image((rows, cols), rng)
        big.numpy()[:rows, :cols] = image
        buffers.size.assign(np.array([rows, cols], np.int32))
        l0_smooth(big, lam=2e-2, kappa=4.0, out=out, buffers=buffers)
        alone = wp.array(image, device="cpu")
        want = l0_smooth(alone, lam=2e-2, kappa=4.0, buffers=L0Buffers(alone, transform=transform)).numpy()
        np.testing.assert_array_equal(out.numpy()[:rows, :cols], want)


@pytest.mark.parametrize("shape", [(96, 120), (45, 61), (120, 212)])
def test_the_direct_pocketfft_calls_are_scipy_fft_bit_for_bit(shape):
    """The CPU solve's FFT pair, scipy.fft's pocketfft binding called directly, gives the bytes of
    scipy.fft.rfft2 and irfft2 (which L0's results were made with), on the top-left window of a larger
    buffer as the solve takes it."""
    import scipy.fft

    from exocross.kernels.color import _POCKETFFT, _irfft2, _rfft2

    if _POCKETFFT is None:
        pytest.skip("this scipy has no usable pocketfft binding: the solve calls scipy.fft itself")

    rows, cols = shape
    window = np.random.default_rng(29).random((120, 212, 3)).astype(np.float32)[:rows, :cols]
    spectrum = _rfft2(window)
    want = scipy.fft.rfft2(window, axes=(0, 1))
    assert spectrum.dtype == want.dtype and spectrum.shape == want.shape
    np.testing.assert_array_equal(spectrum, want)
    back = _irfft2(spectrum, cols)
    want_back = scipy.fft.irfft2(want, s=shape, axes=(0, 1))
    assert back.dtype == want_back.dtype and back.shape == want_back.shape
    np.testing.assert_array_equal(back, want_back)


@pytest.mark.parametrize("shape", [(32, 48), (45, 61)])
def test_l0_basis_solve_matches_the_fft_solve(shape):
    """The Fourier-basis solve (CUDA's, here on the CPU) smooths as the float64 reference does, closer
    than the FFT solve (whose float32 constant mode drifts by about 3e-5), and agrees with it."""
    from exocross.kernels import L0Buffers

    image = _piecewise_image(shape, np.random.default_rng(25))
    img = wp.array(image, device="cpu")
    by_fft = l0_smooth(img, lam=2e-2, kappa=4.0, buffers=L0Buffers(img, transform="fft")).numpy()
    by_basis = l0_smooth(img, lam=2e-2, kappa=4.0, buffers=L0Buffers(img, transform="basis")).numpy()
    want = _ref_l0_smooth(image, 2e-2, 4.0, 1e5)
    # the gradient threshold is a hard switch: a handful of pixels may flip on float32 rounding
    assert (np.abs(by_basis - want) < 3e-5).mean() > 0.99
    assert np.abs(by_basis - want).mean() <= np.abs(by_fft - want).mean()
    assert (np.abs(by_basis - by_fft) < 1e-4).mean() > 0.99


@pytest.mark.cuda
@pytest.mark.skipif(not wp.get_cuda_device_count(), reason="needs a CUDA device")
def test_l0_graph_replay_matches_direct_launches():
    """The Fourier-basis smoothing captured as a graph (as the similarity stage replays it) gives what
    direct launches on the image alone give, bit for bit, for new contents and sizes in the same
    buffers, with other shapes smoothed between the replays."""
    from functools import partial

    from exocross.kernels import L0Buffers
    from exocross.pipeline.replay import LaunchGraph

    rng = np.random.default_rng(23)
    image = wp.empty((30, 48, 3), dtype=wp.float32, device="cuda:0")
    out = wp.empty_like(image)
    buffers, graph = L0Buffers(image), LaunchGraph("cuda:0")
    # one graph for every size up to the buffers': the size is read on the device at each replay
    for k, (rows, cols) in enumerate([(30, 48), (20, 36), (30, 48), (12, 48), (29, 17)]):
        alone = np.ascontiguousarray(_piecewise_image((rows, cols), rng)[::-1 if k % 2 else 1])
        host = image.numpy()
        host[:rows, :cols] = alone
        image.assign(host)
        buffers.size.assign(np.array([rows, cols], np.int32))
        graph.run((image.ptr, out.ptr), partial(l0_smooth, image, lam=2e-2, kappa=4.0, out=out, buffers=buffers))
        assert (graph._graph is not None) == (k > 0)  # direct once, captured on the second call
        alone_device = wp.array(alone, device="cuda:0")
        want = l0_smooth(alone_device, lam=2e-2, kappa=4.0, buffers=L0Buffers(alone_device)).numpy()
        np.testing.assert_array_equal(out.numpy()[:rows, :cols], want)
        other = wp.array(_piecewise_image((40, 36), rng), device="cuda:0")
        assert np.isfinite(l0_smooth(other, lam=2e-2, kappa=4.0).numpy()).all()


def test_l0_refuses_a_size_beyond_its_buffers_on_the_cpu():
    """The FFT solve reads the size on the host: one past the buffers, or an empty one, is an error."""
    from exocross.kernels import L0Buffers

    image = wp.zeros((8, 12, 3), dtype=wp.float32, device="cpu")
    buffers = L0Buffers(image)
    for size in ((9, 12), (8, 13), (0, 12)):
        buffers.size.assign(np.array(size, np.int32))
        with pytest.raises(KernelError, match="buffers.size"):
            l0_smooth(image, buffers=buffers)


def test_l0_buffers_refuse_an_unknown_or_cpu_only_transform():
    """A transform other than "basis" / "fft" is refused, and "fft" on CUDA (scipy reads host memory)."""
    from exocross.kernels import L0Buffers

    with pytest.raises(KernelError, match="transform"):
        L0Buffers(wp.zeros((8, 8, 3), dtype=wp.float32, device="cpu"), transform="dct")
    if wp.get_cuda_device_count():
        with pytest.raises(KernelError, match="transform"):
            L0Buffers(wp.zeros((8, 8, 3), dtype=wp.float32, device="cuda:0"), transform="fft")


def test_l0_flattens_noise(device):
    """Remove the noise inside regions while keeping the step between them."""
    img = _piecewise_image((40, 60), np.random.default_rng(18))
    got = l0_smooth(wp.array(img, device=device)).numpy()
    assert got[:, :15].std(axis=(0, 1)).max() < 0.01 < img[:, :15].std(axis=(0, 1)).max()
    assert np.abs(got[5, 5] - got[5, 45]).max() > 0.3


def test_exception():
    """Reject kappa <= 1 and an output aliasing the input."""
    img = wp.zeros((4, 4, 3), dtype=wp.float32, device="cpu")
    with pytest.raises(KernelError, match="kappa"):
        l0_smooth(img, kappa=1.0)
    with pytest.raises(KernelError, match="alias"):
        l0_smooth(img, out=img)


def test_one_graph_of_a_device_window_reduces_smooths_and_bins_every_window_as_slices_do():
    """The similarity stage's per-window graph on the CPU: reduction, basis L0 smoothing and binning of
    the window in a device array (its first two entries the L0 size), captured once and replayed for
    windows of other sizes and places, gives the bins that the window's slice reduced, smoothed and
    binned alone gives, in its place of the grid; the rest of the grid stays."""
    from exocross.kernels import L0Buffers, channel_means, color_bin_indices

    rng = np.random.default_rng(3)
    factor, grid = 2, (45, 60)
    color = wp.array(rng.integers(0, 256, (90, 120, 3)).astype(np.uint8), device="cpu")
    means = channel_means(color)
    reduced = wp.zeros((*grid, 3), dtype=wp.float32, device="cpu")
    smoothed = wp.zeros_like(reduced)
    window = wp.zeros(4, dtype=wp.int32, device="cpu")
    buffers = L0Buffers(reduced, transform="basis", size=window[:2])
    bins = wp.full(grid, -1, dtype=wp.int32, device="cpu")

    def smooth_window():
        normalize_color(color, mode=ColorNormalization.GREY_WORLD, factor=factor, means=means, out=reduced,
                        window=window)
        l0_smooth(reduced, lam=2e-2, kappa=4.0, out=smoothed, buffers=buffers)
        color_bin_indices(smoothed, bins_per_channel=4, out=bins, window=window)

    windows = [(20, 30, 0, 0), (45, 60, 0, 0), (7, 13, 38, 47), (1, 1, 44, 59), (33, 5, 3, 50)]
    window.assign(np.array(windows[0], np.int32))
    smooth_window()  # loads the modules, as a capture must not
    with wp.ScopedCapture(device="cpu") as capture:
        smooth_window()
    want = np.full(grid, -1, np.int32)
    for rows, cols, v0, u0 in windows:
        window.assign(np.array([rows, cols, v0, u0], np.int32))
        wp.capture_launch(capture.graph)
        alone = normalize_color(color[v0 * factor:(v0 + rows) * factor, u0 * factor:(u0 + cols) * factor],
                                mode=ColorNormalization.GREY_WORLD, factor=factor, means=means)
        alone = l0_smooth(alone, lam=2e-2, kappa=4.0, buffers=L0Buffers(alone, transform="basis"))
        want[v0:v0 + rows, u0:u0 + cols] = color_bin_indices(alone, bins_per_channel=4).numpy()
        np.testing.assert_array_equal(bins.numpy(), want)
