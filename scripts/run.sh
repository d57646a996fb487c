#!/usr/bin/env bash
# The main job: set everything up, then reduce the bundled demo cloud to SLDs and print a summary.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/sldseg slds "$@"
