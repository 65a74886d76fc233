#!/usr/bin/env bash
# Idempotent set-up: Debian's libusb (open3d needs it), .venv with torch 2.13.0 (CPU wheel) and
# every rndf package in editable mode. Re-runs are cheap: a stamp records the inputs' hash.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
VENV=.venv
STAMP=$VENV/.rndf-setup
inputs_hash=$(cat scripts/setup.sh requirements-dev.txt protocol/pyproject.toml clients/pyproject.toml clients/harness/pyproject.toml services/*/pyproject.toml | sha256sum | cut -c1-16)
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$inputs_hash" ]; then
  exit 0
fi
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "setup: installing Debian's libusb-1.0-0 (open3d needs it)"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq libusb-1.0-0 libgomp1 >/dev/null
fi
[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q torch==2.13.0
# open3d's CPU build (a quarter of the size: no CUDA libraries) replaces the full one, which
# installs into the same folder
if "$VENV/bin/python" -m pip show -q open3d >/dev/null 2>&1; then "$VENV/bin/python" -m pip uninstall -q -y open3d; fi
"$VENV/bin/python" -m pip install -q -r requirements-dev.txt \
  -e protocol -e clients -e clients/harness \
  -e services/perception -e services/descriptor -e services/solver \
  -e services/grasp -e services/planner -e services/sim
echo "$inputs_hash" > "$STAMP"
echo "setup: done ($VENV)"
