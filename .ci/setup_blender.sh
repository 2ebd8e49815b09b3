#!/usr/bin/env bash
# Create .venv-blender: a separate venv holding Blender as a Python module (bpy 5.0.1, the last
# cp311 build; it pins numpy<2, so it cannot share the main numpy-2 environment) plus usd-core.
# Idempotent: does nothing when the venv already imports bpy and pxr.
#
# Usage: bash .ci/setup_blender.sh [VENV_DIR]   (default: <repo>/.venv-blender)
# Prints the venv's python path as its last line.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${1:-$repo/.venv-blender}"
py="$venv/bin/python"
BPY_VERSION="5.0.1"
USD_SPEC="usd-core>=25.5"

check() {
    "$py" -c "import bpy, pxr, sys; assert bpy.app.version_string.startswith('$BPY_VERSION'), bpy.app.version_string" \
        >/dev/null 2>&1
}

if [[ -x "$py" ]] && check; then
    echo "setup_blender: $venv already has bpy $BPY_VERSION and usd-core" >&2
    echo "$py"
    exit 0
fi

start=$(date +%s)
base_python="${GANHEAD_BASE_PYTHON:-python3.11}"
if ! command -v "$base_python" >/dev/null 2>&1; then
    echo "setup_blender: $base_python not found; bpy $BPY_VERSION needs CPython 3.11" >&2
    exit 1
fi
if [[ -e "$venv" ]]; then
    if [[ ! -f "$venv/pyvenv.cfg" ]]; then
        echo "setup_blender: $venv exists and is not a venv; refusing to replace it" >&2
        exit 1
    fi
    rm -rf "$venv"  # a broken or outdated venv: rebuild it
fi
"$base_python" -m venv "$venv"
"$py" -m pip install --quiet "bpy==$BPY_VERSION" "$USD_SPEC"
if ! check; then
    echo "setup_blender: $venv was built but 'import bpy, pxr' fails" >&2
    exit 1
fi
end=$(date +%s)
size=$(du -sh "$venv" | cut -f1)
echo "setup_blender: installed bpy $BPY_VERSION + usd-core into $venv in $((end - start)) s ($size)" >&2
echo "$py"
