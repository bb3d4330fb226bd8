#!/usr/bin/env bash
# One entry point for a fresh machine (Debian/Ubuntu x86_64, Python >= 3.11, no ROS):
#   bash tools/run.sh demo [ARGS...]   install everything, then run the main job
#   bash tools/run.sh test [ARGS...]   install everything, run the static gates (tools/gates.sh:
#                                      ruff, mypy; seconds), then the whole test suite on two
#                                      pytest-xdist workers (ARGS go to pytest; -n 0: one process)
# Installing is idempotent: a virtual environment `.venv` at the checkout root gets the pinned
# requirements (ROS 2 Jazzy wheels included) and this package in editable mode; it is redone
# only when requirements.txt, constraints.txt or setup.py change. `test` and `install` also
# install the pinned gate tools of requirements-dev.txt (ruff, mypy).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
venv="$root/.venv"

# shellcheck source=pick_python.sh
source "$root/tools/pick_python.sh"

ensure_venv() {
  if [ -x "$venv/bin/python" ]; then return 0; fi
  local py; py="$(pick_python)"
  if ! "$py" -m venv "$venv" 2>/dev/null; then
    rm -rf "$venv"
    # Debian/Ubuntu ship venv separately; install it when we may.
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
        "python3-venv" "$(basename "$py")-venv" >/dev/null 2>&1 ||
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
      "$py" -m venv "$venv"
    else
      echo "error: '$py -m venv' failed; install python3-venv (apt-get install python3-venv)" >&2
      exit 1
    fi
  fi
}

# stale STAMP FILE...: true (and the new hash in $want) when FILEs changed since STAMP was written
stale() {
  local stamp="$1"; shift
  want="$(cat "$@" | sha256sum | cut -d' ' -f1)"
  ! { [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; }
}

install_deps() {
  local stamp="$venv/.dmp_impedance-installed"
  stale "$stamp" requirements.txt constraints.txt setup.py package.xml || return 0
  echo "[run.sh] installing pinned dependencies into $venv ..." >&2
  "$venv/bin/python" -m pip install -q --disable-pip-version-check --upgrade "pip==25.3" \
    "setuptools==68.1.2" "wheel==0.45.1"
  "$venv/bin/python" -m pip install -q --disable-pip-version-check \
    -r requirements.txt -c constraints.txt
  "$venv/bin/python" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
  echo "$want" >"$stamp"
}

install_dev_deps() {
  local stamp="$venv/.dmp_impedance-dev-installed"
  stale "$stamp" requirements-dev.txt || return 0
  echo "[run.sh] installing the pinned gate tools (requirements-dev.txt) ..." >&2
  "$venv/bin/python" -m pip install -q --disable-pip-version-check --no-deps -r requirements-dev.txt
  echo "$want" >"$stamp"
}

cmd="${1:-}"
case "$cmd" in
  demo|test|install) shift ;;
  *) echo "usage: bash tools/run.sh {demo|test|install} [ARGS...]" >&2; exit 2 ;;
esac

ensure_venv
install_deps
if [ "$cmd" != demo ]; then install_dev_deps; fi
export PATH="$venv/bin:$PATH"
export MPLBACKEND=Agg
# the package's byte code, compiled once: where PYTHONDONTWRITEBYTECODE is set (this machine's
# environment has it) every node process of the test suite (~200) would otherwise compile the
# package's modules again when it imports them (0.02-0.05 CPU s each)
"$venv/bin/python" -m compileall -q -j 0 "$root/dmp_impedance" >/dev/null
case "$cmd" in
  install) echo "[run.sh] environment ready: $venv" ;;
  demo) exec "$venv/bin/dmp-impedance" demo "$@" ;;
  test)
    bash "$root/tools/gates.sh" || { echo "[run.sh] a static gate failed: tests not run" >&2; exit 1; }
    # two workers (pytest-xdist; `-n 0` in ARGS runs in this one process), whole modules each, in
    # the order test/conftest.py sets (which also keeps some modules from running side by side)
    exec "$venv/bin/python" -m pytest -n 2 --dist loadfile --no-loadscope-reorder "$@" ;;
esac
