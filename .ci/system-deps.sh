#!/usr/bin/env bash
# System libraries depthkit needs beyond Python: headless OpenGL (Mesa EGL) for the
# offscreen renderer. Installs them when run as root on Debian/Ubuntu; otherwise says what
# to install.
set -euo pipefail
PACKAGES=(libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libgles2 libglib2.0-0)
if ! command -v dpkg-query >/dev/null 2>&1; then
  echo "depthkit: not a Debian-like system; install headless OpenGL (Mesa EGL) yourself: ${PACKAGES[*]}"
  exit 0
fi
missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ]; then
  echo "depthkit: installing system packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  echo "depthkit: please install these system packages (as root): apt-get install ${missing[*]}"
fi
