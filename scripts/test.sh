#!/usr/bin/env bash
# The test command on a fresh Debian 12 machine: install what the tests need first (scripts/setup.sh:
# system packages, Mesa 25 lavapipe from bookworm-backports for SAPIEN's Vulkan, the venv with
# torch==2.13.0 installed before the rest), then run pytest with the venv, simulator tests included.
#   scripts/test.sh                 # the whole suite
#   scripts/test.sh -m sim -q       # only the simulator tests
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/scripts/setup.sh"
cd "$repo"
exec "$repo/.venv/bin/python" -m pytest "$@"
