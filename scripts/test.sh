#!/usr/bin/env bash
# The test command of the README: sets up .venv, then runs ruff and the fast test suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/setup_env.sh"
cd "$root"
ruff check .
python -m pytest "$@"
