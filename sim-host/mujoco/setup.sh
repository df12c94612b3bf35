#!/usr/bin/env bash
# Fetches MuJoCo 3.17.0 (the shared library and its headers) from PyPI's
# `mujoco==3.17.0` wheel into a cache folder, for the `mujoco` feature of
# phic-sim (crate mujoco-rs 7.0.0+mj-3.17.0, which links libmujoco.so.3.17.0).
#
# Usage:   eval "$(bash sim-host/mujoco/setup.sh)"
# It prints the two exports the build and the run need:
#   MUJOCO_DYNAMIC_LINK_DIR  (read by mujoco-rs' build script)
#   LD_LIBRARY_PATH          (read by the dynamic loader at run time)
# Cache folder: $PHIC_MUJOCO_DIR, default ~/.cache/phic-mujoco. Idempotent.
set -euo pipefail
version=3.17.0
dir="${PHIC_MUJOCO_DIR:-$HOME/.cache/phic-mujoco}/$version"
lib="$dir/lib/libmujoco.so.$version"
if [ ! -f "$lib" ]; then
    mkdir -p "$dir/wheel" "$dir/lib" "$dir/include"
    python3 -m pip download "mujoco==$version" --no-deps --only-binary=:all: \
        -d "$dir/wheel" >&2
    wheel=$(ls "$dir"/wheel/mujoco-"$version"-*.whl | head -n 1)
    rm -rf "$dir/unpacked"
    mkdir -p "$dir/unpacked"
    python3 -m zipfile -e "$wheel" "$dir/unpacked" >&2
    so=$(find "$dir/unpacked" -name "libmujoco.so.$version" | head -n 1)
    [ -n "$so" ] || { echo "libmujoco.so.$version not found in $wheel" >&2; exit 1; }
    cp "$so" "$lib"
    ln -sf "libmujoco.so.$version" "$dir/lib/libmujoco.so"
    inc=$(find "$dir/unpacked" -type d -path '*include/mujoco' | head -n 1)
    if [ -n "$inc" ]; then cp -r "$inc" "$dir/include/"; fi
    rm -rf "$dir/unpacked"
fi
echo "export MUJOCO_DYNAMIC_LINK_DIR=$dir/lib"
echo "export LD_LIBRARY_PATH=$dir/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
