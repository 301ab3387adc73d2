#!/usr/bin/env bash
# Set everything up (scripts/setup.sh), annotate the bundled ClevrSkills samples into
# ./annotations/clevrskills, and validate the dataset it wrote.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/scripts/setup.sh"
"$repo/.venv/bin/annotate" clevrskills --overwrite
"$repo/.venv/bin/annotate" validate annotations/clevrskills
