#!/usr/bin/env bash
# Set up sldseg on this machine: system libraries, the virtual environment in .venv/ and the
# Python packages. Safe to run again: each step is skipped when already done.
# Usage: scripts/setup.sh [--test]   (--test adds what the test suite needs)
set -euo pipefail
cd "$(dirname "$0")/.."

want_test=0
[ "${1:-}" = "--test" ] && want_test=1

apt_packages=()
have_lib() { /sbin/ldconfig -p 2>/dev/null | grep -q "$1" || ldconfig -p 2>/dev/null | grep -q "$1"; }
# open3d links these at import time (libusb above all; the GL/X11 ones are on most desktops
# and on this project's machines, but not on a slim server image).
have_lib 'libusb-1.0.so.0' || apt_packages+=(libusb-1.0-0)
have_lib 'libGL.so.1' || apt_packages+=(libgl1)
have_lib 'libEGL.so.1' || apt_packages+=(libegl1)
have_lib 'libX11.so.6' || apt_packages+=(libx11-6)
have_lib 'libgomp.so.1' || apt_packages+=(libgomp1)
# The browser tests drive Debian's headless Chromium (never a downloaded browser).
[ "$want_test" -eq 1 ] && [ ! -x /usr/bin/chromium ] && apt_packages+=(chromium)
# ... with a colour emoji font, so the legends' swatches show in screenshots.
[ "$want_test" -eq 1 ] && [ ! -f /usr/share/fonts/truetype/noto/NotoColorEmoji.ttf ] && apt_packages+=(fonts-noto-color-emoji)
if [ "${#apt_packages[@]}" -gt 0 ]; then
    if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
        echo "setup: installing system packages: ${apt_packages[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${apt_packages[@]}" >/dev/null
    else
        echo "setup: please install these system packages first: ${apt_packages[*]}" >&2
        exit 1
    fi
fi

python=${PYTHON:-python3}
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    echo "setup: sldseg needs Python 3.11 or newer; $python is $("$python" --version 2>&1)" >&2
    exit 1
fi
[ -x .venv/bin/python ] || "$python" -m venv .venv

extras=""
[ "$want_test" -eq 1 ] && extras="[test]"
stamp=".venv/.sldseg-installed${extras}"
digest=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$digest" ]; then
    echo "setup: installing Python packages into .venv (first run takes a minute)"
    # pip's own chatter goes to a log, shown only when the install fails.
    if ! { .venv/bin/python -m pip install --disable-pip-version-check --upgrade pip &&
           .venv/bin/python -m pip install --disable-pip-version-check -e ".${extras}"; } > .venv/pip.log 2>&1; then
        cat .venv/pip.log >&2
        echo "setup: pip install failed (log above, also in .venv/pip.log)" >&2
        exit 1
    fi
    echo "$digest" > "$stamp"
fi
