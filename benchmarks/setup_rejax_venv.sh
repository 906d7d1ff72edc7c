#!/usr/bin/env bash
# Create benchmarks/.venv-rejax: a separate virtual environment for rejax's PPO (the gymnax peer of
# benchmarks/suites.py).
#
# rejax 0.1.3 needs gymnax 0.0.9 (it unpacks five values from gymnax 1.x's six-valued step) while
# pgjax's extra takes gymnax 1.0.1, so the two cannot share a venv. This one installs the top-level
# pins of rejax_pins.sh with the full resolved set of constraints-rejax.txt.
#
# Idempotent: does nothing when the stamp file records the same pins and constraints. Override the
# interpreter with PYTHON=..., the location with REJAX_VENV=...
#     bash benchmarks/setup_rejax_venv.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${REJAX_VENV:-$here/.venv-rejax}"
python="${PYTHON:-python3}"
# shellcheck disable=SC1091
. "$here/rejax_pins.sh"
constraints="$here/constraints-rejax.txt"
want="$REJAX_PINS $(sha256sum "$constraints" | cut -c1-16)"
stamp="$venv/.installed"

if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$venv/bin/python" ]; then
  echo "rejax venv up to date: $venv"
  touch "$stamp"   # newer than this script, so a make rule on the stamp is satisfied
  exit 0
fi
echo "creating rejax venv at $venv ($REJAX_PINS)"
test -x "$venv/bin/python" || "$python" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
# shellcheck disable=SC2086  # the pins are separate words on purpose
"$venv/bin/python" -m pip install -q -c "$constraints" $REJAX_PINS
"$venv/bin/python" -c "import jax, gymnax, distrax, rejax; \
print('rejax venv ok: jax', jax.__version__)"
printf '%s' "$want" > "$stamp"
