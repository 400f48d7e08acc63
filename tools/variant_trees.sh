#!/usr/bin/env bash
# Trees of the package as committed with one variant patch each applied, for an A/B on a GPU
# visit: the tuner of each runs beside this tree's (tools/gpu_visit.sh BASES).
#   bash tools/variant_trees.sh docs/bench/variants/ns.diff ...    -> .abtest/ns ... (ignored by git)
# then carry .abtest/<name> with the visit's second call and pass BASES=".abtest/ns ...".
set -euo pipefail
cd "$(dirname "$0")/.."
for patch in "$@"; do
  name=$(basename "$patch" .diff)
  dest=.abtest/$name
  rm -rf "$dest" && mkdir -p "$dest"
  git archive HEAD __init__.py __main__.py cli.py backend tools | tar -x -C "$dest"
  # the patch's backend and tools only (a variant meant to land may carry its tests too)
  git apply --unsafe-paths --directory="$dest" --include="$dest/backend/*" --include="$dest/tools/*" "$patch"
  echo "$dest: HEAD ($(git rev-parse --short HEAD)) + $patch"
done
