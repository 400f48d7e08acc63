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
export PATH="$_root/.venv/bin:$PATH"
export SKELETON_BLOBS_KERNEL_CACHE=${SKELETON_BLOBS_KERNEL_CACHE:-$_root/.cache/warp}
set +e
