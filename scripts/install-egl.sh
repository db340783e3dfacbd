#!/usr/bin/env bash
# Makes sure the machine can render headless: EGL with Mesa's software device (llvmpipe), or a
# GPU driver's EGL where one is installed. Installs Debian's libegl1, libegl-mesa0 and
# libgl1-mesa-dri with apt-get when they are missing (as root). Idempotent.
#   exit 0: EGL is there; exit 1: it is not, and cannot be installed here.
set -euo pipefail

have_egl() {
  ldconfig -p | grep -q 'libEGL.so.1 ' && ldconfig -p | grep -q 'libEGL_mesa.so.0 ' &&
    compgen -G '/usr/lib/*/dri/swrast_dri.so' >/dev/null
}

if have_egl; then
  exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing Mesa's EGL (libegl1 libegl-mesa0 libgl1-mesa-dri) for headless rendering" >&2
  apt-get update -qq >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >&2
fi
have_egl || { echo "no EGL: install libegl1 libegl-mesa0 libgl1-mesa-dri" >&2; exit 1; }
