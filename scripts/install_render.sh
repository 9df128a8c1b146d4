#!/bin/sh
# Install Debian's EGL and Mesa software OpenGL for MuJoCo's offscreen rendering (the yarn
# task's overhead camera and GIFs; MUJOCO_GL=egl). Idempotent: does nothing when installed.
# Needs root (or sudo) and apt; elsewhere install libegl1 + Mesa yourself.
set -eu
if dpkg -s libegl1 libgl1-mesa-dri libegl-mesa0 >/dev/null 2>&1; then
    exit 0
fi
exec sh "$(dirname "$0")/apt_install.sh" "rendering tests" libegl1 libgl1-mesa-dri libegl-mesa0
