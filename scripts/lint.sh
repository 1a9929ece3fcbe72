#!/usr/bin/env bash
# Set up (first run: a few minutes), then the checks CI runs before the tests: ruff's lint rules,
# ruff's formatting and mypy's types (configured in pyproject.toml).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
echo "[lint] ruff check" >&2
ruff check muqi_graph cli tests bench
echo "[lint] ruff format --check" >&2
ruff format --check muqi_graph cli tests bench
echo "[lint] mypy" >&2
mypy muqi_graph cli
