#!/bin/sh
# apt_install.sh WHAT PACKAGE...: install Debian packages for the tests named WHAT, as root or
# through sudo -n; where that is impossible, say so and exit 0 (those tests are then skipped).
set -eu
what="$1"; shift
if ! command -v apt-get >/dev/null 2>&1; then
    echo "apt_install.sh: apt-get not found; install $* by hand, or the $what will be skipped" >&2
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo -n"; else
        echo "apt_install.sh: not root and no sudo; the $what will be skipped" >&2
        exit 0
    fi
fi
export DEBIAN_FRONTEND=noninteractive
# apt-get update only when the package lists do not know the first package yet
if ! apt-cache show "$1" >/dev/null 2>&1; then
    $SUDO apt-get update -qq || true
fi
$SUDO apt-get install -y -qq "$@" >/dev/null || {
    echo "apt_install.sh: apt-get install $* failed; the $what will be skipped" >&2
    exit 0
}
