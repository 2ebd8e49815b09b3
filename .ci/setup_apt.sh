#!/usr/bin/env bash
# Install the Debian packages the browser and engine tests drive: chromium (the review page in a
# real headless browser), godot3 (engine import of a delivered glb) and xvfb (Godot's editor needs
# an X display). Idempotent: does nothing when every command is already there.
#
# Usage: bash .ci/setup_apt.sh   (as root, or with sudo available)
set -euo pipefail

packages=(chromium godot3 xvfb xauth)
commands=(chromium godot3 xvfb-run xauth)
missing=0
for c in "${commands[@]}"; do
    command -v "$c" >/dev/null 2>&1 || missing=1
done
if [[ $missing -eq 0 ]]; then
    echo "setup_apt: ${packages[*]} already installed" >&2
    exit 0
fi
sudo=""
if [[ $(id -u) -ne 0 ]]; then
    sudo="sudo"
fi
start=$(date +%s)
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends "${packages[@]}" >/dev/null
end=$(date +%s)
echo "setup_apt: installed ${packages[*]} in $((end - start)) s" >&2
