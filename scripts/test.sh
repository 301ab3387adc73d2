#!/usr/bin/env bash
# Set everything up (scripts/setup.sh: system packages, software Vulkan, the venv with every
# extra), then run the whole test suite, simulator tests included. Extra arguments go to pytest.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/scripts/setup.sh"
cd "$repo"
exec "$repo/.venv/bin/python" -m pytest "$@"
