#!/usr/bin/env bash
# benchmarks/.venv-rejax: rejax 0.1.3's PPO, which needs gymnax 0.0.9 (it unpacks five values from
# gymnax 1.x's six-valued step) while pgjax's extra takes gymnax 1.0.1. See setup_venv.sh
# (REJAX_VENV=... sets the location).
VENV="${REJAX_VENV:-${VENV:-}}" exec bash "$(dirname "$0")/setup_venv.sh" rejax
