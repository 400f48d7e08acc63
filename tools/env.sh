# Source me: creates/updates the project's virtual environments and activates the main one.
#   .venv         Python 3.13, bpy 5.2 LTS (requirements.txt): the command line, the benchmark, the tests
#   .venv-bpy50   Python 3.11, bpy 5.0.1    (requirements-bpy50.txt) } where the extension zip must install
#   .venv-bpy42   Python 3.11, bpy 4.2.0    (requirements-bpy42.txt) } and render (SKELETON_BLOBS_NO_OLD_BLENDERS=1: skip)
# Each installs once, and again only when its requirements change.
set -e
_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

_find_python() {  # _find_python 3.13: a Python of that version (python3.13, or pyenv's)
  local c
  for c in "python$1" "$(pyenv root 2>/dev/null)"/versions/"$1"*/bin/"python$1" /root/.pyenv/versions/"$1"*/bin/"python$1"; do
    if [ -n "$c" ] && "$c" -c "import sys; sys.exit(sys.version_info[:2] != tuple(map(int, '$1'.split('.'))))" 2>/dev/null; then
      echo "$c"
      return 0
    fi
  done
  echo "tools/env.sh: Python $1 is needed (install it, or set PYTHON$2 to one)" >&2
  return 1
}

_version() { "$1" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null; }

_venv() {  # _venv DIR PYTHON REQUIREMENTS [editable]: DIR has REQUIREMENTS installed with PYTHON's version
  local dir=$1 py=$2 req=$3 stamp want
  want=$(sha256sum "$req" "$_root/pyproject.toml" | sha256sum | cut -d' ' -f1)
  stamp="$dir/.requirements.sha"
  if [ -x "$dir/bin/python" ] && [ "$(_version "$dir/bin/python")" != "$(_version "$py")" ]; then
    rm -rf "$dir"  # made with another Python (the main environment was 3.11 before 5.2 LTS): start again
  fi
  if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    [ -x "$dir/bin/python" ] || "$py" -m venv "$dir"
    "$dir/bin/python" -m pip install -q --upgrade pip
    "$dir/bin/python" -m pip install -q -r "$req"
    [ "${4:-}" != editable ] || "$dir/bin/python" -m pip install -q --no-deps -e "$_root"
    echo "$want" > "$stamp"
  fi
}

_py=${PYTHON:-$(_find_python 3.13 "")}
_venv "$_root/.venv" "$_py" "$_root/requirements.txt" editable
if [ "${SKELETON_BLOBS_NO_OLD_BLENDERS:-${SKELETON_BLOBS_NO_BPY42:-0}}" != 1 ]; then
  _py311=${PYTHON311:-$(_find_python 3.11 311)}
  _venv "$_root/.venv-bpy50" "$_py311" "$_root/requirements-bpy50.txt"
  _venv "$_root/.venv-bpy42" "$_py311" "$_root/requirements-bpy42.txt"
  export SKELETON_BLOBS_BPY50="$_root/.venv-bpy50/bin/python" SKELETON_BLOBS_BPY42="$_root/.venv-bpy42/bin/python"
fi
export PATH="$_root/.venv/bin:$PATH"
export SKELETON_BLOBS_KERNEL_CACHE=${SKELETON_BLOBS_KERNEL_CACHE:-$_root/.cache/warp}
set +e
