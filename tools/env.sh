# Source me: creates/updates the project's virtual environment (.venv) and activates it.
# Installs requirements.txt once (re-installs only when it changes) and the package in editable mode.
set -e
_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
_py=${PYTHON:-$(command -v python3.11 || command -v python3)}
if [ ! -x "$_root/.venv/bin/python" ]; then
  "$_py" -m venv "$_root/.venv"
fi
_stamp="$_root/.venv/.requirements.sha"
_want=$(sha256sum "$_root/requirements.txt" "$_root/pyproject.toml" | sha256sum | cut -d' ' -f1)
if [ "$(cat "$_stamp" 2>/dev/null)" != "$_want" ]; then
  "$_root/.venv/bin/python" -m pip install -q --upgrade pip
  "$_root/.venv/bin/python" -m pip install -q -r "$_root/requirements.txt"
  "$_root/.venv/bin/python" -m pip install -q --no-deps -e "$_root"
  echo "$_want" > "$_stamp"
fi
# bpy 4.2 LTS (the manifest's blender_version_min) in a second environment, for one test
if [ "${SKELETON_BLOBS_NO_BPY42:-0}" != 1 ]; then
  _stamp42="$_root/.venv-bpy42/.requirements.sha"
  _want42=$(sha256sum "$_root/requirements-bpy42.txt" | cut -d' ' -f1)
  if [ "$(cat "$_stamp42" 2>/dev/null)" != "$_want42" ]; then
    [ -x "$_root/.venv-bpy42/bin/python" ] || "$_py" -m venv "$_root/.venv-bpy42"
    "$_root/.venv-bpy42/bin/python" -m pip install -q --upgrade pip
    "$_root/.venv-bpy42/bin/python" -m pip install -q -r "$_root/requirements-bpy42.txt"
    echo "$_want42" > "$_stamp42"
  fi
  export SKELETON_BLOBS_BPY42="$_root/.venv-bpy42/bin/python"
fi
export PATH="$_root/.venv/bin:$PATH"
export SKELETON_BLOBS_KERNEL_CACHE=${SKELETON_BLOBS_KERNEL_CACHE:-$_root/.cache/warp}
set +e
