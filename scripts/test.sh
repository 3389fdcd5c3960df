#!/usr/bin/env bash
# The test command of the README: sets up .venv, then runs ruff and the fast test suite.
# With CI set (as in CI), it also builds the wheel and checks a fresh, non-editable install
# of it (scripts/check_wheel.sh, about two minutes).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/setup_env.sh"
cd "$root"
ruff check .
ruff format --check .
python -m pytest "$@"
if [ -n "${CI:-}" ]; then
  bash "$root/scripts/check_wheel.sh"
fi
