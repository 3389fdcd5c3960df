#!/usr/bin/env bash
# Creates .venv (if missing) and installs the project (editable, every extra) with its torch.
# Sourced by scripts/main.sh and scripts/test.sh, so each command does its own set-up.
#
# torch is installed first, pinned to torch==2.13.0: left to the resolver, an unpinned torch
# can pull a multi-GB CUDA build. A version pin alone does not choose the CPU build on a
# public index; set FLEXARM_TORCH_INDEX_URL to the index that serves the build you want
# (for the CPU wheels, PyTorch's own "whl/cpu" index) and it is used for torch only.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
if [ ! -x "$venv/bin/python" ]; then
  "$py" -m venv "$venv"
fi
stamp="$venv/.flexarm-installed"
# Reinstall only when the dependency list (or the torch index) changed.
want="$(cat "$root/pyproject.toml" <(echo "${FLEXARM_TORCH_INDEX_URL:-}") | sha1sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  "$venv/bin/python" -m pip install -q --upgrade pip
  if [ -n "${FLEXARM_TORCH_INDEX_URL:-}" ]; then
    "$venv/bin/python" -m pip install -q "torch==2.13.0" --index-url "$FLEXARM_TORCH_INDEX_URL"
  else
    "$venv/bin/python" -m pip install -q "torch==2.13.0"
  fi
  "$venv/bin/python" -m pip install -q -e "$root[all,dev]"
  echo "$want" > "$stamp"
fi
export PATH="$venv/bin:$PATH"
