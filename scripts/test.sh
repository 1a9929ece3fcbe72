#!/usr/bin/env bash
# Set up (first run: a few minutes), then run the test suite. Extra arguments go to pytest
# (e.g. `-m slow` for the long tests, `-k transform`).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
MUQI_BOOTSTRAP_BROWSER=1 source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
exec python -m pytest "$@"
