#!/usr/bin/env bash
# Create .venv-omni: a separate venv holding NVIDIA's Omniverse Asset Validator
# (omniverse-asset-validator[usd,numpy], Apache-2.0, CLI `omni_asset_validate`). Its numpy extra
# pins numpy<2, so it cannot share the main numpy-2 environment (the `test` extra would downgrade
# numpy there); it gets the same usd-core as the main environment.
# Idempotent: does nothing when the venv already runs the pinned validator.
#
# Usage: bash .ci/setup_omni.sh [VENV_DIR]   (default: <repo>/.venv-omni)
# Prints the validator's path as its last line.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${1:-$repo/.venv-omni}"
py="$venv/bin/python"
cli="$venv/bin/omni_asset_validate"
OAV_VERSION="1.18.0"
usd_version="$(python3 -c 'import importlib.metadata as m; print(m.version("usd-core"))' 2>/dev/null || true)"
USD_SPEC="usd-core${usd_version:+==$usd_version}"

check() {
    "$py" -c "import importlib.metadata as m, sys; sys.exit(m.version('omniverse-asset-validator') != '$OAV_VERSION')" \
        >/dev/null 2>&1 && [[ -x "$cli" ]]
}

if [[ -x "$py" ]] && check; then
    echo "setup_omni: $venv already has omniverse-asset-validator $OAV_VERSION" >&2
    echo "$cli"
    exit 0
fi

start=$(date +%s)
base_python="${GANHEAD_BASE_PYTHON:-python3}"
if [[ -e "$venv" ]]; then
    if [[ ! -f "$venv/pyvenv.cfg" ]]; then
        echo "setup_omni: $venv exists and is not a venv; refusing to replace it" >&2
        exit 1
    fi
    rm -rf "$venv"
fi
"$base_python" -m venv "$venv"
"$py" -m pip install --quiet "omniverse-asset-validator[usd,numpy]==$OAV_VERSION" "$USD_SPEC"
if ! check; then
    echo "setup_omni: $venv was built but omniverse-asset-validator $OAV_VERSION is not runnable" >&2
    exit 1
fi
end=$(date +%s)
echo "setup_omni: installed omniverse-asset-validator $OAV_VERSION + $USD_SPEC into $venv in $((end - start)) s ($(du -sh "$venv" | cut -f1))" >&2
echo "$cli"
