#!/bin/sh
# Install Debian's headless-capable Chromium and its matching ChromeDriver for the explorer's
# browser tests (tests/test_explore_browser.py). Idempotent: does nothing when both exist.
# Needs root (or sudo) and apt; on other systems install chromium + chromedriver yourself.
set -eu
if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
    exit 0
fi
exec sh "$(dirname "$0")/apt_install.sh" "browser tests" chromium chromium-driver
