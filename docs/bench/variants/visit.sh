#!/usr/bin/env bash
# One GPU visit that times this tree against the more-points variants of this folder (p6b, p8b,
# pf, p3) and the dilated tiles (dl, on top of p6b), the most telling runs first, so that a visit
# cut short still returns them: the tuners of p6b, dl (its dilations), this tree and p8b
# (P8_CAPS="--caps 255f" adds p8b uncapped), the benchmark's target cases in p6b, dl (its auto
# dilation), this tree and p8b, this tree's tuner again (drift), the tuners of pf and p3, and the
# CUDA tests of p6b and dl.
# Before: V=docs/bench/variants; VARIANT_TESTS=1 bash tools/variant_trees.sh $V/p6b.diff $V/p6b.diff+$V/{p3,p8b,pf,dl}.diff
# There (carry .gpu-warp/b and .abtest/{p6b,dl,p8b,pf,p3}):
#   source .gpu-warp/b/activate.sh && bash docs/bench/variants/visit.sh
# Everything lands in $OUT as it is produced: tune.txt, tune_base.txt, bench*.txt, bench.json, checks.txt.
set -uo pipefail
source "$(dirname "$0")/../../../tools/visit_env.sh"
# step FILE WHAT CMD...: CMD's output (its last TAIL lines if TAIL is set) appended to $out/FILE
# under a line with the time and WHAT
step() {
  local file=$1 what=$2
  shift 2
  echo "## $(date -u +%H:%M:%S) $what" | tee -a "$out/$file"
  "$@" 2>&1 | tail -n "${TAIL:-+1}" | tee -a "$out/$file"
}
machine_header tune.txt
# the kernel as built at the Renderer's block size, and no other register caps (the tuner's
# default builds three more, one compile each)
T=(--blocks 128 --caps none)
# p6b first: its 3x1 setting marches as HEAD does (in the rewritten code), so this one run, one
# compile, is already the A/B of 6 points against 3; HEAD next, for the rewrite itself
step tune_base.txt "tree p6b" in_tree .abtest/p6b python3 tools/gpu_tune.py "${T[@]}" --points 3x1,4x1,6x1
# dl: p6b with dilated tiles, a runtime setting, so one compile times them all against 1x1 (= p6b);
# its other columns are at its auto dilation (16x4 at 512x512, plain tiles at 1080p)
step tune_base.txt "tree dl" in_tree .abtest/dl python3 tools/gpu_tune.py "${T[@]}" --dilations 1x1,2x2,4x2,8x4,16x4,32x2,64x1
step tune.txt "HEAD tuner" python3 tools/gpu_tune.py "${T[@]}"
step tune_base.txt "tree p8b" in_tree .abtest/p8b python3 tools/gpu_tune.py "${T[@]}" ${P8_CAPS:-} --points 6x1,8x1,8x2
B=(--naive-budget 2 --only "50p+0l @512" --only 1080p)
step bench_p6b.txt "bench p6b" in_tree .abtest/p6b python3 -m skeleton_blobs bench --device cuda "${B[@]}"
step bench_dl.txt "bench dl" in_tree .abtest/dl python3 -m skeleton_blobs bench --device cuda "${B[@]}"
step bench.txt "HEAD bench" python3 -m skeleton_blobs bench --device cuda --json "$out/bench.json" "${B[@]}"
step bench_p8b.txt "bench p8b" in_tree .abtest/p8b python3 -m skeleton_blobs bench --device cuda "${B[@]}"
step tune.txt "HEAD tuner again" python3 tools/gpu_tune.py "${T[@]}"
for t in pf p3; do
  step tune_base.txt "tree $t" in_tree .abtest/$t python3 tools/gpu_tune.py "${T[@]}"
done
TAIL=15 step checks.txt "p6b CUDA tests" in_tree .abtest/p6b python3 -m pytest -q -p no:cacheprovider tests/test_cuda.py
TAIL=15 step checks.txt "dl CUDA tests" in_tree .abtest/dl python3 -m pytest -q -p no:cacheprovider tests/test_cuda.py -k "dilation or agree"
step checks.txt done true
