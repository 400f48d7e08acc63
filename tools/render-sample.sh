#!/usr/bin/env bash
# Installs what it needs into .venv, then renders the sample scene (the paper's mixed scene, a .blend)
# headless with bpy: out/paper_mixed/frame_0001.exr ... (multilayer: Combined, Depth, Normal,
# Object Index, BlobID) with a PNG preview beside each frame (through the scene's colour management).
set -euo pipefail
export SKELETON_BLOBS_NO_OLD_BLENDERS=1  # only the tests need Blender 5.0 and 4.2
source "$(dirname "$0")/env.sh"
cd "$(dirname "$0")/.."
python -m skeleton_blobs render sample_scenes/paper_mixed.blend --out out/paper_mixed --frames 1-3 --png "$@"
