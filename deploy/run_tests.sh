#!/usr/bin/env bash
# Build .venv if needed, then run the whole test suite. Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
cd "$repo_root"
exec "$PY" -m pytest -q "$@"
