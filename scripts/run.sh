#!/usr/bin/env bash
# The main job: set everything up, then serve the app on the bundled demo scene at
# http://127.0.0.1:8080 (extra arguments go to `sldseg serve`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/sldseg serve "$@"
