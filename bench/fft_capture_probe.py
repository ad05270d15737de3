"""L0's FFT through torch (cuFFT) on CUDA, as the pipeline ran it before session 23: can it be captured
in a Warp CUDA graph, and what does a colour window size's first use cost?

First an rfft2 / filter / irfft2 round trip over an (H, W, 3) float32 Warp array on Warp's stream, eager
once (the reference and the cuFFT plan), then captured with ``wp.ScopedCapture`` and replayed: whether
capture worked, the replay's largest difference from the eager result, the time per round trip both
ways. A pass does not make it safe in a pipeline: the graph keeps the addresses of torch's temporaries,
which return to torch's pool after a Warp capture and are handed out again.

Then the first use of a window size: ``l0_smooth`` (now the Warp Fourier-basis solve) on a fresh shape
and again on the same buffers, against a bare cuFFT round trip on another fresh shape (its plans alone).
cuFFT's first use of a size (0.1-0.3 s on an H200) is why the pipeline solves in Warp kernels now.
CUDA only, with torch; run on the GPU machine (bench/gpu_session.sh)."""

import argparse
import time

import numpy as np
import torch
import warp as wp


def _first_use(device, shapes) -> None:
    """What a colour window size costs the first time: ``l0_smooth`` on a fresh shape, then once more
    on the same buffers, then a bare cuFFT round trip on another fresh shape (its plans alone) [ms]."""
    from exocross.kernels import L0Buffers, l0_smooth

    for rows, cols in shapes:
        image = wp.array(np.random.default_rng(rows).random((rows, cols, 3), dtype=np.float32), device=device)
        buffers, out = L0Buffers(image), wp.empty_like(image)
        times = []
        for _ in range(2):
            start = time.perf_counter()
            l0_smooth(image, lam=2e-2, kappa=4.0, out=out, buffers=buffers)
            wp.synchronize_device(device)
            times.append(1e3 * (time.perf_counter() - start))
        fresh = torch.rand((rows + 2, cols + 2, 3), device=wp.device_to_torch(device))
        start = time.perf_counter()
        torch.fft.irfft2(torch.fft.rfft2(fresh, dim=(0, 1)), s=fresh.shape[:2], dim=(0, 1))
        torch.cuda.synchronize()
        plan_ms = 1e3 * (time.perf_counter() - start)
        print(f"l0_smooth {rows}x{cols}: first {times[0]:.2f} ms, second {times[1]:.2f} ms; "
              f"a bare FFT round trip on a fresh {rows + 2}x{cols + 2}: {plan_ms:.2f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="424x240", help="WIDTHxHEIGHT of the colour window")
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    wp.init()
    device = wp.get_device("cuda:0")
    image = wp.array(np.random.default_rng(0).random((height, width, 3), dtype=np.float32), device=device)
    result = wp.zeros((height, width, 3), dtype=float, device=device)
    stream = wp.stream_to_torch(device)
    image_t, result_t = wp.to_torch(image), wp.to_torch(result)
    spectral_filter = torch.rand((height, width // 2 + 1, 3), device=image_t.device).to(torch.complex64)

    def round_trip() -> None:
        with torch.cuda.stream(stream):
            spectrum = torch.fft.rfft2(image_t, dim=(0, 1))
            result_t.copy_(torch.fft.irfft2(spectrum * spectral_filter, s=(height, width), dim=(0, 1)))

    round_trip()
    wp.synchronize_device(device)
    reference = result.numpy().copy()
    start = time.perf_counter()
    for _ in range(args.repeats):
        round_trip()
    wp.synchronize_device(device)
    print(f"eager round trip: {1e6 * (time.perf_counter() - start) / args.repeats:.1f} us")
    result.zero_()
    try:
        with wp.ScopedCapture(device=device) as capture:
            round_trip()
    except Exception as exc:  # what fails here is the answer this probe is for
        print(f"capture failed: {type(exc).__name__}: {exc}")
        return
    wp.capture_launch(capture.graph)
    wp.synchronize_device(device)
    difference = float(np.abs(result.numpy() - reference).max())
    start = time.perf_counter()
    for _ in range(args.repeats):
        wp.capture_launch(capture.graph)
    wp.synchronize_device(device)
    replay_us = 1e6 * (time.perf_counter() - start) / args.repeats
    print(f"captured: replay differs by {difference:.2e} at most, {replay_us:.1f} us a replay")
    _first_use(device, [(120, 144), (120, 150), (108, 180), (144, 160)])


if __name__ == "__main__":
    main()
