#!/usr/bin/env bash
# Trees of the package as committed with variant patches applied, for an A/B on a GPU visit: the
# tuner of each runs beside this tree's (tools/gpu_visit.sh BASES).
#   bash tools/variant_trees.sh docs/bench/variants/ns.diff ...    -> .abtest/ns ... (ignored by git)
# An argument may chain patches with "+", applied in order and named after the last, for a
# variant made on top of another:
#   bash tools/variant_trees.sh docs/bench/variants/p6b.diff+docs/bench/variants/p8b.diff  -> .abtest/p8b
# then carry .abtest/<name> with the visit's second call and pass BASES=".abtest/ns ...".
# VARIANT_DIR: where the trees go instead of .abtest (a relative path is taken from the repository root).
# VARIANT_TESTS=1: the trees get tests/ as well, with the patches' tests applied (to run a
# variant's own suite there).
set -euo pipefail
cd "$(dirname "$0")/.."
root=${VARIANT_DIR:-.abtest}
parts=(backend tools)
[ "${VARIANT_TESTS:-0}" = 1 ] && parts+=(tests)
for chain in "$@"; do
  IFS=+ read -r -a patches <<< "$chain"
  name=$(basename "${patches[-1]}" .diff)
  dest=$root/$name
  rm -rf "$dest" && mkdir -p "$dest"
  git archive HEAD __init__.py __main__.py cli.py "${parts[@]}" | tar -x -C "$dest"
  include=()
  for part in "${parts[@]}"; do include+=("--include=$dest/$part/*"); done
  for patch in "${patches[@]}"; do
    # the patch's backend and tools only, unless VARIANT_TESTS (a variant meant to land carries its tests)
    git apply --unsafe-paths --directory="$dest" "${include[@]}" "$patch"
  done
  echo "$dest: HEAD ($(git rev-parse --short HEAD)) + ${patches[*]}"
done
