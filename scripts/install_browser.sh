#!/bin/sh
# Install Debian's headless-capable Chromium and its matching ChromeDriver for the explorer's
# browser tests (tests/test_explore_browser.py). Idempotent: does nothing when both exist.
# Needs root (or sudo) and apt; on other systems install chromium + chromedriver yourself.
set -eu
if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install_browser.sh: apt-get not found; install chromium and chromium-driver by hand" >&2
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo -n"; else
        echo "install_browser.sh: not root and no sudo; the browser tests will be skipped" >&2
        exit 0
    fi
fi
export DEBIAN_FRONTEND=noninteractive
# apt-get update only when the package lists do not know chromium yet
if ! apt-cache show chromium >/dev/null 2>&1; then
    $SUDO apt-get update -qq || true
fi
$SUDO apt-get install -y -qq chromium chromium-driver >/dev/null || {
    echo "install_browser.sh: apt-get install chromium chromium-driver failed; the browser tests will be skipped" >&2
    exit 0
}
