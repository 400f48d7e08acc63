#!/usr/bin/env bash
# One visit to the GPU machine (no bpy, Python 3.12, numpy 2): the tuning runs of this tree and of
# other trees (BASES, for A/B on the same warm machine) first (what the defaults should be), the
# tracer's per-ray work counted on the GPU (RAY_WORK_ARGS, tools/ray_work.py), the slowest warp
# taken apart (LONE_WARP_ARGS, tools/lone_warp.py), the per-warp profile, then the full benchmark,
# the CPU-against-CUDA picture tests and a CUDA render of the sample scene.
# Everything lands in $OUT as it is produced, so a visit cut short still returns what it finished;
# at most 8 files come back: tune.txt (GPU, tuner, profile), tune_base.txt, ray_work.txt (and lone_warp),
# bench.json, bench.txt, checks.txt (tests, render), and tune.json if TUNE_ARGS names it, or
# bench_<tree>.txt for each tree in BENCH_BASES (the benchmark run in that tree, last).
# Usage there: source .gpu-warp/b/activate.sh && bash tools/gpu_visit.sh [bench args]
set -uo pipefail
source "$(dirname "$0")/visit_env.sh"
machine_header tune.txt
# (no --plot: the plot is drawn afterwards from bench.json with backend.bench.plot_frame_times)
# tuning runs: block size, register cap, points per evaluation, launch overhead (tools/gpu_tune.py)
python3 tools/gpu_tune.py ${TUNE_ARGS:-} 2>&1 | tee -a "$out/tune.txt"
# the same tuning runs from other trees of the package (BASES="dir ...", e.g. earlier commits', for
# A/B in one visit; BASE_TUNE_ARGS: the options those trees' tuners take), all into one file
for base in ${BASES:-}; do
  [ -d "$base" ] || continue
  echo "## tree $base" >> "$out/tune_base.txt"
  in_tree "$base" python3 tools/gpu_tune.py ${BASE_TUNE_ARGS:-} 2>&1 | tee -a "$out/tune_base.txt"
done
# the tracer's work per ray and how many lanes of a warp run together, counted on the GPU
if [ -n "${RAY_WORK_ARGS:-}" ]; then
  python3 tools/ray_work.py --device cuda $RAY_WORK_ARGS 2>&1 | tee "$out/ray_work.txt"
fi
# the slowest warp taken apart: alone, its rays alone, eval_cell alone (tools/lone_warp.py), into
# the same file (LONE_WARP_ARGS, e.g. "--builds 128f")
if [ -n "${LONE_WARP_ARGS:-}" ]; then
  (cd tools && python3 lone_warp.py $LONE_WARP_ARGS) 2>&1 | tee -a "$out/ray_work.txt"
fi
# how long each warp traces: latency- or throughput-bound (tools/gpu_profile.py), into the same file
# (SKIP_PROFILE=1: not this visit)
[ "${SKIP_PROFILE:-0}" = 1 ] || python3 tools/gpu_profile.py 2>&1 | tee -a "$out/tune.txt"
python3 -m skeleton_blobs bench --device cuda --json "$out/bench.json" "$@" 2>&1 | tee "$out/bench.txt"
if [ "${SKIP_TESTS:-0}" != 1 ]; then
  # the picture agreement on the GPU (the ahead-of-time compile tests run in CI without one)
  python3 -m pytest -q -p no:cacheprovider tests/test_cuda.py -k "agree or same_bits or keeps_the_picture" 2>&1 | tee "$out/checks.txt" | tail -5
fi
python3 -m skeleton_blobs render sample_scenes/mixed.json --device cuda --out /tmp/mixed_cuda.exr \
  --png /tmp/mixed_cuda.png 2>&1 | tee -a "$out/checks.txt"
# the benchmark again with another build of the render kernel (BUILD2=128f: cap 128, fast math)
if [ -n "${BUILD2:-}" ]; then
  python3 -m skeleton_blobs bench --device cuda --build "$BUILD2" "$@" 2>&1 | tee "$out/bench_$BUILD2.txt"
fi
# the benchmark in other trees as well (BENCH_BASES="dir ...", e.g. a variant the tuners may favour),
# last, so that what came before is back even if the visit runs out of time here
for base in ${BENCH_BASES:-}; do
  [ -d "$base" ] || continue
  in_tree "$base" python3 -m skeleton_blobs bench --device cuda "$@" 2>&1 | tee "$out/bench_$(basename "$base").txt"
done
