#!/usr/bin/env bash
# Makes sure a wgpu adapter exists: installs Mesa's Vulkan driver (lavapipe)
# when no Vulkan ICD is present. If that is impossible, prints the GL fallback
# (Mesa llvmpipe over EGL, already on Debian) for the caller to export.
set -euo pipefail

have_vulkan() {
  compgen -G '/usr/share/vulkan/icd.d/*.json' >/dev/null || compgen -G '/etc/vulkan/icd.d/*.json' >/dev/null
}

if have_vulkan; then
  exit 0
fi
echo "setup: no Vulkan driver found, installing mesa-vulkan-drivers" >&2
SUDO=""
if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null 2>&1; then SUDO=sudo; fi
if command -v apt-get >/dev/null 2>&1 \
  && $SUDO apt-get update -qq >&2 \
  && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers >&2 \
  && have_vulkan; then
  echo "setup: installed lavapipe" >&2
else
  echo "setup: could not install a Vulkan driver; falling back to wgpu's GL backend" >&2
  echo "WGPU_BACKEND=gl"
fi
