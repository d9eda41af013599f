#!/usr/bin/env bash
# Debian packages for headless (EGL / Mesa llvmpipe) rendering with the PyPI vtk wheel
# (DESIGN.md section 2 item 8). Installs only what is missing; needs root (CI and these machines
# run as root). Elsewhere it prints the command to run.
set -euo pipefail
packages=(libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1)
missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
else
    echo "headless rendering needs: sudo apt-get install -y ${missing[*]}" >&2
fi
