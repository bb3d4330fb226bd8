#!/usr/bin/env bash
# Static gates, run by `bash tools/run.sh test` before pytest (a few seconds):
#   ruff  (rules in ruff.toml) over the package, tests, benchmarks and tools
#   mypy  (settings in mypy.ini) over the package dmp_impedance/
# Any failure stops the run with the gate's name; tools come pinned from requirements-dev.txt.
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bin="${VENV_BIN:-$root/.venv/bin}"
failed=()
run_gate() {
  local name="$1"; shift
  local t0=$SECONDS
  if "$@"; then
    echo "[gates] $name: ok ($((SECONDS - t0)) s)" >&2
  else
    echo "[gates] $name: FAILED ($*)" >&2
    failed+=("$name")
  fi
}
run_gate ruff "$bin/ruff" check --quiet .
run_gate mypy "$bin/mypy" --no-error-summary
if [ "${#failed[@]}" -gt 0 ]; then
  echo "[gates] FAILED: ${failed[*]}: fix the findings above (or see ruff.toml / mypy.ini) before the tests run" >&2
  exit 1
fi
