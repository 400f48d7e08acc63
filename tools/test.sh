#!/usr/bin/env bash
# Installs what the tests need into .venv, then runs the suite (CPU; CUDA tests skip without a GPU).
#   bash tools/test.sh            the whole suite: the CI gate
#   bash tools/test.sh --fast     the inner loop: without the tests marked slow (subprocesses,
#                                 extension builds, ahead-of-time CUDA compiles, bpy 4.2)
# Other arguments go to pytest.
set -euo pipefail
args=()
marker=()
for a in "$@"; do
  if [ "$a" = "--fast" ]; then
    export SKELETON_BLOBS_NO_OLD_BLENDERS=1  # the 4.2 and 5.0 environments serve slow tests only
    marker=(-m "not slow")
  else
    args+=("$a")
  fi
done
source "$(dirname "$0")/env.sh"
cd "$(dirname "$0")/.."
exec python -m pytest -q -p no:cacheprovider "${marker[@]}" "${args[@]}"
