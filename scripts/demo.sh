#!/usr/bin/env bash
# The main job on the embedded default: set up (first run: a few minutes), then simulate a
# survey mission in the built-in basement and report on it. Extra arguments go to `muqi demo`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
exec muqi demo "$@"
