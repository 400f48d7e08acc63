#!/usr/bin/env bash
# Installs what it needs into .venv, then renders the sample scene headless to out/.
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$(dirname "$0")/.."
mkdir -p out
python -m skeleton_blobs render sample_scenes/mixed.json --out out/mixed.exr --png out/mixed.png "$@"
