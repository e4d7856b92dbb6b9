#!/usr/bin/env bash
# deploy/launch_swarm.sh N [options]: build .venv if needed, then launch a swarm of N agent
# processes with a world server and an observer; prints the run directory at the end.
# Options: python -m experiments swarm --help
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
cd "$repo_root"
exec "$PY" -m experiments swarm "$@"
