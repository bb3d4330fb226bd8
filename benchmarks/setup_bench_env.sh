#!/usr/bin/env bash
# Create the benchmark-only virtual environment benchmarks/.venv-bench (gitignored):
#   the project's pinned runtime (requirements.txt + constraints.txt), dmp_impedance in editable
#   mode, and the two anchors of benchmarks/dmp_bench.py, which are NOT project dependencies:
#     movement-primitives==0.9.1  (sdist only; its Cython extension dmp_fast is compiled here
#                                  against the project's numpy, with --no-build-isolation, so
#                                  the "rk4-cython"/"euler-cython" step functions exist)
#     pydmps==0.2                 (pure numpy wheel)
#   plus pytransform3d (imported by movement_primitives.dmp) and threadpoolctl (BLAS pinning).
# Idempotent: re-running re-installs only when requirements.txt, constraints.txt or this script
# change (or when the anchors or dmp_impedance stop importing).
# Usage: bash benchmarks/setup_bench_env.sh && benchmarks/.venv-bench/bin/python benchmarks/dmp_bench.py
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
venv="$here/.venv-bench"
cd "$root"

# anchors and their build/run helpers (benchmark only)
BENCH_PKGS=(
  "movement-primitives==0.9.1"
  "pydmps==0.2"
  "pytransform3d==3.17.0"
  "threadpoolctl==3.8.0"
)
BUILD_PKGS=("setuptools==68.1.2" "wheel==0.45.1" "cython==3.3.1")

# shellcheck source=../tools/pick_python.sh
source "$root/tools/pick_python.sh"

if [ ! -x "$venv/bin/python" ]; then
  py="$(pick_python python3.11 python3.12 python3.13 python3)"
  if ! "$py" -m venv "$venv"; then
    rm -rf "$venv"
    echo "error: '$py -m venv' failed; install python3-venv (apt-get install python3-venv)" >&2
    exit 1
  fi
fi

stamp="$venv/.bench-installed"
want="$( (cat requirements.txt constraints.txt "$here/setup_bench_env.sh"; printf '%s\n' "${BENCH_PKGS[@]}") | sha256sum | cut -d' ' -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] &&
  "$venv/bin/python" -c 'import movement_primitives.dmp_fast, pydmps, dmp_impedance.dmp.dmp' 2>/dev/null; then
  echo "[setup_bench_env] $venv is up to date" >&2
  exit 0
fi

pipi() { "$venv/bin/python" -m pip install -q --disable-pip-version-check "$@"; }
echo "[setup_bench_env] installing the project's pinned requirements into $venv ..." >&2
pipi --upgrade "pip==25.3" "${BUILD_PKGS[@]}"
pipi -r requirements.txt -c constraints.txt
pipi --no-deps --no-build-isolation -e "$root"

echo "[setup_bench_env] installing the anchors (benchmark only) ..." >&2
# movement_primitives declares no install_requires; its setup.py compiles dmp_fast.pyx only if
# Cython and numpy are importable at build time, hence --no-build-isolation (and the numpy of
# constraints.txt, so the extension is built against the numpy it runs with).
pipi --no-build-isolation -c constraints.txt "${BENCH_PKGS[@]}"

if ! "$venv/bin/python" -c 'import movement_primitives.dmp_fast' 2>/dev/null; then
  echo "[setup_bench_env] warning: movement_primitives' Cython extension did not build;" \
    "the benchmark will use its pure-Python rk4/euler step functions" >&2
fi
"$venv/bin/python" - <<'EOF'
import numpy, scipy, movement_primitives, pydmps, dmp_impedance.dmp.dmp
try:
    import movement_primitives.dmp_fast  # noqa: F401
    fast = "yes"
except ImportError:
    fast = "no"
print(f"[setup_bench_env] ok: numpy {numpy.__version__}, scipy {scipy.__version__}, "
      f"movement_primitives {movement_primitives.__version__} (cython: {fast}), pydmps 0.2")
EOF
echo "$want" >"$stamp"
