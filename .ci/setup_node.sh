#!/usr/bin/env bash
# Install the node tools CI needs (the Khronos glTF validator) into .ci/node/node_modules from the
# lock file. Idempotent: skips `npm ci` when the pinned version is already installed.
#
# Usage: bash .ci/setup_node.sh
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/node" && pwd)"
cd "$here"

if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
    echo "setup_node: node and npm are required (node >= 18)" >&2
    exit 1
fi

want="$(node -p "require('./package-lock.json').packages['node_modules/gltf-validator'].version")"
have="$(node -p "try { require('./node_modules/gltf-validator/package.json').version } catch (e) { '' }")"
if [[ "$have" == "$want" ]]; then
    echo "setup_node: gltf-validator $have already installed in $here/node_modules" >&2
    exit 0
fi

start=$(date +%s)
npm ci --no-audit --no-fund --loglevel=error
end=$(date +%s)
echo "setup_node: installed gltf-validator $want in $((end - start)) s ($(du -sh node_modules | cut -f1))" >&2
