# Sourced by tools/run.sh and benchmarks/setup_bench_env.sh.
# pick_python [CANDIDATE...]: print the first of $PYTHON and the CANDIDATEs (default python3.13
# python3.12 python3.11 python3) that runs and is Python >= 3.11; status 1 and a message if none.
pick_python() {
  local py
  [ $# -gt 0 ] || set -- python3.13 python3.12 python3.11 python3
  for py in "${PYTHON:-}" "$@"; do
    [ -n "$py" ] || continue
    if command -v "$py" >/dev/null 2>&1 &&
      "$py" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null; then
      echo "$py"; return 0
    fi
  done
  echo "error: Python >= 3.11 is required (set PYTHON=/path/to/python3.11)" >&2
  return 1
}
