"""Can L0's FFT step (torch.fft on Warp's CUDA stream) be captured in a Warp CUDA graph and replayed?

Issue 15 needs the whole frame, L0 smoothing included, as one graph. This checks the one piece that is
not a Warp kernel: an rfft2 / filter / irfft2 round trip over an (H, W, 3) float32 Warp array, run on
Warp's stream, eager once (the reference and the cuFFT plan), then captured with ``wp.ScopedCapture``
and replayed. Prints whether capture worked, the replay's largest difference from the eager result and
the time per round trip both ways. CUDA only; run on the GPU machine (bench/gpu_session.sh).

What a pass does not yet show for the pipeline: the graph keeps the addresses of torch's temporaries
(the spectra), which return to torch's pool after capture; this probe allocates nothing between
replays, the pipeline would have to keep them (or capture through ``torch.cuda.graph`` with Warp's
capture on the same stream). And L0's spectral filters are made lazily with a host-to-device copy,
which a capture forbids: they would have to exist before it."""

import argparse
import time

import numpy as np
import torch
import warp as wp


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


if __name__ == "__main__":
    main()
