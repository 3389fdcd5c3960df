#!/usr/bin/env bash
# Creates .venv (if missing) and installs the project (editable, every extra, the dev and docs
# ones included) with its torch,
# at the versions of requirements-lock.txt: the stack the tests were last run on. Sourced by
# scripts/main.sh, scripts/test.sh and scripts/docs.sh, so each command does its own set-up.
#
# FLEXARM_LATEST=1 (what `bash scripts/test.sh --latest` sets) uses .venv-latest instead and
# installs the newest releases that pyproject.toml allows, ignoring the lock file.
#
# torch is installed first, pinned to torch==2.13.0: left to the resolver, an unpinned torch
# can pull a multi-GB CUDA build. A version pin alone does not choose the CPU build on a
# public index; set FLEXARM_TORCH_INDEX_URL to the index that serves the build you want
# (for the CPU wheels, PyTorch's own "whl/cpu" index) and it is used for torch only.
#
# Last, it compiles the numba kernels once (flexarm_gym.warm_cache): their cache lives in the
# checkout's __pycache__ folders, where the tests and the scripts reuse it.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
lock="$root/requirements-lock.txt"
if [ -n "${FLEXARM_LATEST:-}" ]; then
  venv="$root/.venv-latest"
else
  venv="$root/.venv"
fi
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
if [ ! -x "$venv/bin/python" ]; then
  "$py" -m venv "$venv"
fi
stamp="$venv/.flexarm-installed"
# Reinstall only when the dependency list, the lock file or the torch index changed.
want="$(cat "$root/pyproject.toml" "$lock" <(echo "${FLEXARM_TORCH_INDEX_URL:-}") | sha1sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  pip=("$venv/bin/python" -m pip install -q)
  if [ -n "${FLEXARM_LATEST:-}" ]; then
    "${pip[@]}" --upgrade pip
    # Everything at its newest but torch, which stays the pinned build (a newer torch is a
    # CUDA build of several GB on the public index).
    echo "torch==2.13.0" > "$venv/torch-pin.txt"
    resolve=(--upgrade --upgrade-strategy eager -c "$venv/torch-pin.txt")
  else
    "${pip[@]}" "$(grep -E '^pip==' "$lock")"
    resolve=(-c "$lock")
  fi
  if [ -n "${FLEXARM_TORCH_INDEX_URL:-}" ]; then
    "${pip[@]}" "torch==2.13.0" --index-url "$FLEXARM_TORCH_INDEX_URL"
  else
    "${pip[@]}" "torch==2.13.0"
  fi
  "${pip[@]}" "${resolve[@]}" -e "$root[all,dev,docs]"
  echo "$want" > "$stamp"
fi
export PATH="$venv/bin:$PATH"
"$venv/bin/python" -m flexarm_gym.scripts.warm_cache
