#!/usr/bin/env bash
# Builds the wheel, installs it (not editable) with its rl, plots and eval extras into a fresh venv,
# and from a directory outside the checkout runs the comparison console script on a short
# suite (the shipped policies included) and imports the package: what a user's
# `pip install flexarm-gym[rl,plots,eval]` gets. Run by scripts/test.sh when CI is set.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
echo "check_wheel: building the wheel in $work"
python -m pip wheel -q --no-deps -w "$work/dist" "$root"
wheel="$(ls "$work"/dist/flexarm_gym-*.whl)"
# Only one top-level import package, and the package data a user needs.
"$py" - "$wheel" <<'PY'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
top = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
listed = zipfile.ZipFile(sys.argv[1]).read(top).decode().split()
assert listed == ["flexarm_gym"], f"top_level.txt lists {listed}, expected only flexarm_gym"
roots = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
assert roots == {"flexarm_gym"}, f"the wheel installs {sorted(roots)}"
for member in ("flexarm_gym/py.typed", "flexarm_gym/agents/hyperparams/ppo.yml",
               "flexarm_gym/agents/hyperparams/zoo/ppo.yml",
               "flexarm_gym/agents/policies/ppo_compensated_s0/model.zip",
               "flexarm_gym/agents/policies/ppo_compensated_s0/config.json"):
    assert member in names, f"{member} is missing from the wheel"
print(f"check_wheel: {len(names)} files, top level {listed}")
PY
"$py" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q "$(grep -E '^pip==' "$root/requirements-lock.txt")"
if [ -n "${FLEXARM_TORCH_INDEX_URL:-}" ]; then
  "$work/venv/bin/python" -m pip install -q "torch==2.13.0" --index-url "$FLEXARM_TORCH_INDEX_URL"
else
  "$work/venv/bin/python" -m pip install -q "torch==2.13.0"
fi
# The wheel keeps open ranges; the check installs it at the locked versions (the newest ones
# with FLEXARM_LATEST set, as `scripts/test.sh --latest` does).
constraints=(-c "$root/requirements-lock.txt")
[ -n "${FLEXARM_LATEST:-}" ] && constraints=()
"$work/venv/bin/python" -m pip install -q "${constraints[@]}" "$wheel[rl,plots,eval]"
cd "$work"
"$work/venv/bin/python" -c "
import gymnasium as gym
import flexarm_gym
from flexarm_gym.agents import PDController
from flexarm_gym.agents.learned import shipped_policies
from flexarm_gym.wrappers import ResidualMonitor
assert flexarm_gym.__file__.startswith('$work/venv'), flexarm_gym.__file__
names = sorted(p.name for p in shipped_policies())
assert len(names) >= 4, names
env = ResidualMonitor(gym.make('Flexarm-v0', scenario='paper_case_1'))
obs, info = env.reset(seed=0)
obs, *_ = env.step(PDController(env).predict(obs)[0])
print('check_wheel: import ok, shipped policies', names)
"
"$work/venv/bin/flexarm-compare" --random 1 --duration 2 --jobs 1 --reps 200 --no-progress --out "$work/compare"
test -s "$work/compare/results.json" && test -s "$work/compare/protocol.json"
echo "check_wheel: wheel install and console script ok"
