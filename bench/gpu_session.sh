#!/usr/bin/env bash
# Issue 15 and 17 on the GPU machine in one call: CUDA benchmark per resolution, the CUDA tests (the
# CPU-vs-CUDA determinism test among them), the L0 FFT capture probe and a profile of the frame
# (bench/profile_frame.py), the basis products' row blocks (bench/basis_products.py), and the demo walk's
# per-frame latency (bench/walk_frame.py); results under
# $OUT (the bench's JSON files in one archive, bench_json.tgz: a call brings back a few files only).
# PARTS picks some of "bench tests profile products walk spans settings" (default all but the last two;
# spans: the profile's device time at 640x480 for run spans of 4-32 px, SPANS; settings: the bench at
# 640x480 with L0 settings other than the defaults, whose decisions bench/similarity_report.py compares), TESTS the pytest paths (default tests),
# RESOLUTIONS the bench's; BASELINE_TREE (below) benchmarks older code beside the current.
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
parts=" ${PARTS:-bench tests profile products walk} "
# BASELINE_TREE: a source tree of older code (git archive), benchmarked before the current code at the
# resolutions in BASELINE_RESOLUTIONS on the same card, so the two can be compared
trees=(current)
if [[ -n ${BASELINE_TREE:-} ]]; then
  mkdir -p /tmp/baseline/exocross
  for package in kernels pipeline control sim; do
    ln -sfn "$(realpath "$BASELINE_TREE/$package")" "/tmp/baseline/exocross/$package"
  done
  trees=(baseline current)
fi
mkdir -p /tmp/bench_json
for resolution in ${RESOLUTIONS:-640x480 1024x768 424x240}; do
  [[ $parts == *" bench "* ]] || break
  for tree in "${trees[@]}"; do
    [[ $tree == baseline && " ${BASELINE_RESOLUTIONS:-424x240 640x480} " != *" $resolution "* ]] && continue
    path=$PYTHONPATH; [[ $tree == baseline ]] && path=/tmp/baseline:$PYTHONPATH
    limit=${NEXT_S:-60}; [[ ! -f /tmp/compiled_$tree ]] && limit=${FIRST_S:-150}  # the first compiles the kernels
    PYTHONPATH=$path timeout "$limit" "${exocross[@]}" bench --device cuda:0 --resolutions "$resolution" \
      --frame-stats --frames 5 --repeats 4 --json "/tmp/bench_json/gpu_${tree}_$resolution.json" > /tmp/bench.txt 2>&1
    code=$?; touch "/tmp/compiled_$tree"
    PYTHONPATH=$path python -c "import exocross.kernels as k; print('code:', k.__file__)" >> /tmp/bench.txt 2>&1
    { echo "bench $tree $resolution: exit $code"; grep -v "frame/s" /tmp/bench.txt | tail -8; } | tee -a "$out/bench.txt"
  done
done
[[ $parts == *" bench "* ]] && tar -czf "$out/bench_json.tgz" -C /tmp/bench_json .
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
if [[ $parts == *" products "* ]]; then
  timeout "${PRODUCTS_S:-150}" python bench/basis_products.py --device cuda:0 > "$out/products.txt" 2>&1
  echo "products: exit $?" >> "$out/products.txt"
  tail -5 "$out/products.txt"
fi
if [[ $parts == *" walk "* ]]; then
  for tree in "${trees[@]}"; do
    path=$PYTHONPATH; [[ $tree == baseline ]] && path=/tmp/baseline:$PYTHONPATH
    PYTHONPATH=$path timeout "${WALK_S:-90}" python bench/walk_frame.py --device cuda:0 --resolution 640x480 \
      > "/tmp/walk_$tree.txt" 2>&1
    echo "walk $tree: exit $?" >> "/tmp/walk_$tree.txt"
    { echo "== $tree"; cat "/tmp/walk_$tree.txt"; } | tee -a "$out/walk.txt"
  done
fi
if [[ $parts == *" spans "* ]]; then
  for span in ${SPANS:-4 8 16 32}; do
    timeout "${PROFILE_S:-60}" python bench/profile_frame.py --device cuda:0 --resolution 640x480 --run-span "$span" \
      --top 40 > "/tmp/spans_$span.txt" 2>&1
    { echo "== run span $span px: exit $?"; grep -E "device time per frame|accumulate_stats|similarity_histograms|plane_moments|label_planes|peak_normal|same bytes" "/tmp/spans_$span.txt"; } | tee -a "$out/spans.txt"
  done
fi
if [[ $parts == *" settings "* ]]; then
  for setting in "l0_kappa = 8.0" "color_scale = 4" "l0_kappa = 8.0
color_scale = 4"; do
    printf '[similarity]\n%s\n' "$setting" > /tmp/setting.toml
    timeout "${NEXT_S:-60}" "${exocross[@]}" bench --device cuda:0 --resolutions 640x480 --frames 5 --repeats 4 \
      --config /tmp/setting.toml > /tmp/setting.txt 2>&1
    { echo "== settings: ${setting//$'\n'/, }: exit $?"; grep -v "frame/s" /tmp/setting.txt | tail -8; } | tee -a "$out/settings.txt"
  done
fi
