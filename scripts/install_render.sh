#!/bin/sh
# Install Debian's EGL and Mesa software OpenGL for MuJoCo's offscreen rendering (the yarn
# task's overhead camera and GIFs, robot GIFs; MUJOCO_GL=egl). Idempotent: does nothing when
# they are installed. Needs root (or sudo) and apt; elsewhere install libegl1 + Mesa yourself.
set -eu
if dpkg -s libegl1 libgl1-mesa-dri libegl-mesa0 >/dev/null 2>&1; then
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install_render.sh: apt-get not found; install EGL + Mesa (libegl1 libgl1-mesa-dri) by hand" >&2
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo -n"; else
        echo "install_render.sh: not root and no sudo; the rendering tests will be skipped" >&2
        exit 0
    fi
fi
export DEBIAN_FRONTEND=noninteractive
if ! apt-cache show libegl1 >/dev/null 2>&1; then
    $SUDO apt-get update -qq || true
fi
$SUDO apt-get install -y -qq libegl1 libgl1-mesa-dri libegl-mesa0 >/dev/null || {
    echo "install_render.sh: apt-get install libegl1 libgl1-mesa-dri failed; the rendering tests will be skipped" >&2
    exit 0
}
