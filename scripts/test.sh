#!/usr/bin/env bash
# The test command of the README: sets up .venv at the locked versions
# (requirements-lock.txt), then runs ruff and the fast test suite on both cores (pytest-xdist).
# Arguments pass through to pytest; `--latest` first tests the newest releases pyproject.toml
# allows instead, in .venv-latest. With CI set (as in CI), it also builds the wheel and checks
# a fresh, non-editable install of it (scripts/check_wheel.sh, about two minutes).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ "${1:-}" = "--latest" ]; then
  export FLEXARM_LATEST=1
  shift
fi
source "$root/scripts/setup_env.sh"
cd "$root"
ruff check .
ruff format --check .
python -m pytest -n "${FLEXARM_TEST_WORKERS:-2}" "$@"
if [ -n "${CI:-}" ]; then
  bash "$root/scripts/check_wheel.sh"
fi
