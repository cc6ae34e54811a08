#!/usr/bin/env bash
# Fresh machine -> set up, then run the main job: one push-pull episode
# (corner-corner, the Active Inference planner choosing push and pull).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/m3p2i run push-pull --case corner-corner --seed 0 --json results/quickstart.json "$@"
