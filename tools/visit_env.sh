# Sourced by the GPU visit scripts (tools/gpu_visit.sh, docs/bench/variants/visit.sh), run in the
# repository root there: $out (results, $OUT), this tree as the package skeleton_blobs, one kernel
# cache, machine_header and in_tree.
out=${OUT:-/tmp/out}
mkdir -p /tmp/pkg "$out" && ln -sfn "$PWD" /tmp/pkg/skeleton_blobs
export PYTHONPATH=/tmp/pkg${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
export SKELETON_BLOBS_KERNEL_CACHE=/tmp/warp-cache
# in_tree DIR CMD...: CMD run in DIR with DIR as the package skeleton_blobs (instead of this tree)
# and a kernel cache of its own, kept between that tree's tuner and benchmark
in_tree() {
  local name
  name=$(basename "$1")
  mkdir -p "/tmp/pkgbase/$name" && ln -sfn "$(cd "$1" && pwd)" "/tmp/pkgbase/$name/skeleton_blobs"
  (cd "$1" && shift && PYTHONPATH="/tmp/pkgbase/$name:${PYTHONPATH#/tmp/pkg:}" \
     SKELETON_BLOBS_KERNEL_CACHE="/tmp/warp-cache-$name" "$@")
}
# machine_header FILE: the GPU, its driver and clock, numpy and Warp, as FILE's first lines in $out
machine_header() {
  nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv | tee "$out/$1"
  python3 -c 'import numpy, warp; print("numpy", numpy.__version__, "warp", warp.__version__)' | tee -a "$out/$1"
}
