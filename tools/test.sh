#!/usr/bin/env bash
# Installs what the tests need into .venv, then runs the whole suite (CPU; CUDA tests skip without a GPU).
set -euo pipefail
source "$(dirname "$0")/env.sh"
cd "$(dirname "$0")/.."
exec python -m pytest -q -p no:cacheprovider "$@"
