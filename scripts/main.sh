#!/usr/bin/env bash
# The main command of the README: sets up .venv, then compares the PD baseline, the
# residual-compensating PD and the shipped learned policies over the paper's cases and 50
# random fault/contact scenarios, then aggregates the runs with the evaluation protocol
# (rliable: IQM, bootstrap CIs, probability of improvement; arguments pass through to
# scripts/compare.py, e.g. --resume after a kill, --ray or --address HOST:PORT).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/setup_env.sh"
cd "$root"
flexarm-compare "$@"
