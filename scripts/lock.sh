#!/usr/bin/env bash
# Writes requirements-lock.txt: the versions a fresh resolve of the project (every extra, dev
# and docs included, the same extras scripts/setup_env.sh installs, with
# torch==2.13.0) gives today, in a throw-away venv. The set-up installs them by default; run
# this, then the tests, to move the project to newer releases (`bash scripts/test.sh --latest`
# tests the newest without changing the lock).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$py" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q --upgrade pip
"$work/venv/bin/python" -m pip install -q "torch==2.13.0"
"$work/venv/bin/python" -m pip install -q "$root[all,dev,docs]"
{
  echo "# The tested stack: pip constraints for scripts/setup_env.sh (made by scripts/lock.sh"
  echo "# on $(date -u +%Y-%m-%d), $("$work/venv/bin/python" --version), $(uname -m))."
  # The project itself is not pinned; torch's local build label (+cpu) is dropped so that the
  # constraint matches whichever build of 2.13.0 the set-up installed.
  "$work/venv/bin/python" -m pip freeze --all | grep -viE '^flexarm[-_]gym' | sed -E 's/^(torch==[^+]+)\+.*/\1/'
} > "$root/requirements-lock.txt"
echo "lock: $(grep -vc '^#' "$root/requirements-lock.txt") packages in requirements-lock.txt"
