#!/usr/bin/env bash
# Fetches libmujoco.so.3.17.0 and its headers from the pinned PyPI wheel `mujoco==3.17.0`
# into third_party/mujoco (ignored by git). Idempotent: does nothing when the library is there.
# The Dockerfile runs this same script.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dest="${MUJOCO_DEST:-$here/third_party/mujoco}"
version=3.17.0
wheel_sha256=d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874
so_sha256=23496b023ee80fb61ab71167e94bc649f9941710fde96b18bb8204fb332523ad
python="${PYTHON:-python3}"

if [ -f "$dest/lib/libmujoco.so.$version" ] &&
   echo "$so_sha256  $dest/lib/libmujoco.so.$version" | sha256sum --check --status; then
  exit 0
fi

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
echo "fetching mujoco==$version wheel from PyPI" >&2
"$python" -m pip download --quiet --no-deps --only-binary=:all: \
  --python-version 3.11 --platform manylinux_2_28_x86_64 \
  "mujoco==$version" -d "$tmp/wheel"
whl="$(ls "$tmp"/wheel/mujoco-"$version"-*.whl)"
echo "$wheel_sha256  $whl" | sha256sum --check --status || {
  echo "sha256 mismatch for $whl" >&2; exit 1; }
"$python" -m zipfile -e "$whl" "$tmp/unz"
echo "$so_sha256  $tmp/unz/mujoco/libmujoco.so.$version" | sha256sum --check --status || {
  echo "sha256 mismatch for libmujoco.so.$version" >&2; exit 1; }

mkdir -p "$dest/lib" "$dest/include"
cp "$tmp/unz/mujoco/libmujoco.so.$version" "$dest/lib/"
ln -sf "libmujoco.so.$version" "$dest/lib/libmujoco.so"
ln -sf "libmujoco.so.$version" "$dest/lib/libmujoco.so.3"
rm -rf "$dest/include/mujoco"
cp -r "$tmp/unz/mujoco/include/mujoco" "$dest/include/"
echo "mujoco $version installed in $dest" >&2
