#!/usr/bin/env bash
# Fresh machine -> set up, then run the main job: the whole stack as local
# processes around an embedded Zenoh router (tcp/127.0.0.1:7447), one
# push-pull episode (box in one corner, goal in another, the AIP proposing
# push and pull, M3P2I blending them), then everything stops.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/m3p2i up push-pull --case corner-corner --seed 0 --until-done \
    --json results/quickstart.json "$@"
