#!/usr/bin/env bash
# benchmarks/.venv-brax: Brax's own PPO trainer and MuJoCo Playground. Brax 0.14.2's trainers call
# jax.device_put_replicated, which jax 0.10 removed, so Brax PPO cannot run in pgjax's .venv.
# See setup_venv.sh (BRAX_VENV=... sets the location).
VENV="${BRAX_VENV:-${VENV:-}}" exec bash "$(dirname "$0")/setup_venv.sh" brax
