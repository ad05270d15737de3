#!/usr/bin/env bash
# Issue 15 and 17 on the GPU machine in one call: CUDA benchmark per resolution, the CUDA tests (the
# CPU-vs-CUDA determinism test among them), the L0 FFT capture probe and a profile of the frame
# (bench/profile_frame.py); results under $OUT. PARTS picks some of "bench tests profile" (default
# all three), TESTS the pytest paths (default tests).
#
# The GPU machine has no registry and takes 64 MiB a call, so three calls, back to back (warm ~30 s):
#   here:   PYTHON=.venv/bin/python ../shared/device/pack-warp      # .devcarry/warp.tar.xz.00 / .01
#           python -m pip download -q --only-binary=:all: --python-version 3.12 --no-deps \
#             --platform manylinux_2_17_x86_64 --platform any -d .whl kornia kornia_rs tqdm hypothesis \
#             sortedcontainers pytest-benchmark
#   call 1: carry .devcarry/warp.tar.xz.00:  mkdir -p ~/wc && cp .devcarry/warp.tar.xz.00 ~/wc/
#   call 2: carry .whl:                      mkdir -p ~/wc/whl && cp .whl/*.whl ~/wc/whl/
#   call 3: carry .devcarry/warp.tar.xz.01:  bash bench/gpu_session.sh
# Wheels (from ~/wc/whl, or the folder WHEELS names) go to /tmp/site, only those whose module the
# machine's Python lacks. Time limits per
# part [s]: FIRST_S, NEXT_S, TEST_S (default 150 + 2 x 60 + 150, inside a call's 600 s with the set-up).
set -u
out=${OUT:?set by the device machine}
mkdir -p ~/ws /tmp/site && cat ~/wc/warp.tar.xz.00 .devcarry/warp.tar.xz.01 | tar -xJ -C ~/ws
export PYTHONPATH=~/ws:/tmp/site
for wheel in ${WHEELS:-~/wc/whl}/*.whl; do
  module=$(basename "$wheel" | cut -d- -f1)  # these wheels are named as their modules
  python -c "import $module" 2>/dev/null || python -m pip install -q --no-deps --no-index --target /tmp/site "$wheel"
done
exocross=(python -m exocross.pipeline.cli)  # the machine's `pip` and `python` may be different environments
if ! python -m pip install -q --no-deps --no-build-isolation -e . > /tmp/pip.txt 2>&1; then
  # a read-only environment: the namespace's folders linked under /tmp/site, the CLI through -m
  tail -2 /tmp/pip.txt; mkdir -p /tmp/site/exocross
  for package in kernels pipeline control sim; do ln -sfn "$PWD/$package" "/tmp/site/exocross/$package"; done
fi
{ nvidia-smi --query-gpu=name,driver_version,clocks.max.sm --format=csv; date -u +%FT%TZ
  python -c "import warp as wp; wp.init(); print('warp', wp.__version__, wp.get_cuda_devices())" 2>&1 | tail -1
  timeout 60 python bench/fft_capture_probe.py 2>&1 | tail -3; } | tee "$out/gpu.txt"
parts=" ${PARTS:-bench tests profile} "
for resolution in 640x480 1024x768 424x240; do
  [[ $parts == *" bench "* ]] || break  # the first pays for compiling the kernels
  limit=${NEXT_S:-60}; [ "$resolution" = 640x480 ] && limit=${FIRST_S:-150}
  timeout "$limit" "${exocross[@]}" bench --device cuda:0 --resolutions "$resolution" --frame-stats --frames 5 \
    --repeats 4 --json "$out/gpu_$resolution.json" > "/tmp/bench_$resolution.txt" 2>&1
  echo "bench $resolution: exit $?" >> "/tmp/bench_$resolution.txt"
  grep -v "frame/s" "/tmp/bench_$resolution.txt" | tail -9 | tee -a "$out/bench.txt"
done
if [[ $parts == *" tests "* ]]; then
  # shellcheck disable=SC2086  # TESTS is a list of paths
  timeout "${TEST_S:-150}" python -m pytest -q -p no:cacheprovider -m cuda --ignore=tests/sim \
    --continue-on-collection-errors ${TESTS:-tests} > "$out/pytest_cuda.txt" 2>&1
  echo "pytest: exit $?" >> "$out/pytest_cuda.txt"
  tail -25 "$out/pytest_cuda.txt"
fi
if [[ $parts == *" profile "* ]]; then
  for resolution in 424x240 640x480; do
    timeout "${PROFILE_S:-60}" python bench/profile_frame.py --device cuda:0 --resolution "$resolution" \
      > "$out/profile_$resolution.txt" 2>&1
    echo "profile $resolution: exit $?" >> "$out/profile_$resolution.txt"
    head -1 "$out/profile_$resolution.txt"; tail -4 "$out/profile_$resolution.txt"
  done
fi
