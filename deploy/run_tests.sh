#!/usr/bin/env bash
# Build .venv if needed, then run the test suite. Extra arguments go to pytest.
#   deploy/run_tests.sh           the whole suite (what CI runs)
#   deploy/run_tests.sh --quick   the unit tests only: no process started, no network
#                                 namespace, no tmpfs (under 2 minutes on 2 cores)
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
cd "$repo_root"
if [ "${1:-}" = "--quick" ]; then
    shift
    exec "$PY" -m pytest -q -m "not integration and not processes and not root" "$@"
fi
exec "$PY" -m pytest -q "$@"
