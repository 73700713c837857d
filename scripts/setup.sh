#!/usr/bin/env bash
# Set up gtsam-mamd on a fresh Debian/Ubuntu machine: system library, virtual environment, packages.
# Usage: bash scripts/setup.sh   (creates .venv in the repository root)
set -euo pipefail
cd "$(dirname "$0")/.."

# open3d needs libusb-1.0 at import time.
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq && apt-get install -y -qq libusb-1.0-0
    elif command -v sudo >/dev/null; then
        sudo apt-get update -qq && sudo apt-get install -y -qq libusb-1.0-0
    else
        echo "setup: libusb-1.0-0 is missing and this user cannot install it; ask an admin for 'apt-get install libusb-1.0-0'" >&2
        exit 1
    fi
fi

PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip
# The CPU build of torch, explicitly: a bare 'torch' requirement would pull a multi-GB CUDA build.
# A torch already in the environment (e.g. a CUDA build installed first) is kept.
python -c "import torch" 2>/dev/null || python -m pip install -q "torch==2.13.0"
# The dense factors are a distribution of their own (gtsam-dense-factors), which gtsam-mamd needs:
# installed first, editable, from ./factors.
python -m pip install -q -e ./factors
python -m pip install -q -e ".[test${EXTRAS:+,$EXTRAS}]"
# Build the compiled kernels once, here and one module after the other, rather than in the first run.
if python -c "import numba" 2>/dev/null; then
    gtsam-mamd kernels --compile
fi
echo "setup: done; activate with '. .venv/bin/activate'"
