#!/usr/bin/env bash
# Install the node tools CI needs from their lock files: the Khronos glTF validator into
# .ci/node/node_modules, and three.js + esbuild into tools/review_viewer/node_modules (a test
# rebuilds the review page's vendored viewer bundle from them and compares bytes). Idempotent:
# skips `npm ci` where the pinned version is already installed.
#
# Usage: bash .ci/setup_node.sh
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
    echo "setup_node: node and npm are required (node >= 18)" >&2
    exit 1
fi

# install DIR PACKAGE: `npm ci` in DIR unless node_modules/PACKAGE has the locked version
install() {
    local dir="$1" package="$2" want have start end
    want="$(cd "$dir" && node -p "require('./package-lock.json').packages['node_modules/$package'].version")"
    have="$(cd "$dir" && node -p "try { require('./node_modules/$package/package.json').version } catch (e) { '' }")"
    if [[ "$have" == "$want" ]]; then
        echo "setup_node: $package $have already installed in $dir/node_modules" >&2
        return 0
    fi
    start=$(date +%s)
    (cd "$dir" && npm ci --no-audit --no-fund --loglevel=error)
    end=$(date +%s)
    echo "setup_node: installed $package $want in $dir in $((end - start)) s ($(du -sh "$dir/node_modules" | cut -f1))" >&2
}

install "$repo/.ci/node" gltf-validator
install "$repo/tools/review_viewer" three
