#!/usr/bin/env bash
# The documentation command of the README: sets up .venv at the locked versions (the docs
# extra included), then builds the site (Sphinx + MyST + furo, docs/conf.py) into
# docs/_build/html with warnings as errors, so a broken cross-reference, a missing page or a
# docstring that does not render fails the build. `--refresh` first copies the commands'
# generated tables into docs/results/ and the README (flexarm_gym.scripts.refresh_docs).
# Arguments after the options pass through to sphinx-build.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/setup_env.sh"
cd "$root"
if [ "${1:-}" = "--refresh" ]; then
  shift
  python -m flexarm_gym.scripts.refresh_docs
fi
# -E: a fresh environment every build. Sphinx does not note the pages' {include}d tables as
# dependencies, so an incremental build after --refresh kept the old tables (seen).
python -m sphinx -b html -E -W --keep-going -q docs docs/_build/html "$@"
echo "docs: docs/_build/html/index.html"
