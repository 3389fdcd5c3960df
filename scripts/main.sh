#!/usr/bin/env bash
# The main command of the README: sets up .venv, then runs the demo (arguments pass through).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/setup_env.sh"
cd "$root"
python scripts/demo.py "$@"
