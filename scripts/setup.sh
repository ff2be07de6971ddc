#!/usr/bin/env bash
# Creates .venv (python3 -m venv) and installs the package, built as a wheel by maturin from this
# tree, with its test extras (non-editable: tests run against the installed package).
# Idempotent: rerunning rebuilds the extension incrementally and reinstalls it.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=.venv/bin/python
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}"

if [ ! -x "$PY" ] || ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
    rm -rf .venv
    python3 -m venv .venv
fi
"$PY" -m pip install --quiet --disable-pip-version-check --no-input -c constraints.txt maturin

# Build the wheel ourselves (cargo's incremental target dir makes rebuilds quick), then install it
# with the pinned test extras. --force-reinstall --no-deps refreshes nsb even at an equal version.
rm -rf dist/wheels
"$PY" -m maturin build --release --quiet --interpreter "$PY" --out dist/wheels
WHEEL=$(ls dist/wheels/nsb-*.whl)
"$PY" -m pip install --quiet --disable-pip-version-check --no-input -c constraints.txt "${WHEEL}[test]"
"$PY" -m pip install --quiet --disable-pip-version-check --no-input --force-reinstall --no-deps "$WHEEL"
echo "setup: installed $(basename "$WHEEL") into .venv"
