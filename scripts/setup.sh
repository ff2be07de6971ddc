#!/usr/bin/env bash
# Creates .venv (python3 -m venv) and installs the package, built as a wheel by maturin from this
# tree, with its test extras (non-editable: tests run against the installed package).
# The wheel is the release wheel: manylinux2014 (glibc >= 2.17), linked by zig (the ziglang
# package, pinned in constraints.txt), so the tests run on what users install; auditwheel checks
# its tag in scripts/test.sh.
# Also installs clippy (rustup) if missing, for scripts/test.sh.
# Idempotent: rerunning rebuilds the extension incrementally and reinstalls it.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=.venv/bin/python
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}"

if [ ! -x "$PY" ] || ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null; then
    rm -rf .venv
    python3 -m venv .venv
fi
"$PY" -m pip install --quiet --disable-pip-version-check --no-input -c constraints.txt maturin ziglang auditwheel
if ! cargo clippy --version >/dev/null 2>&1; then
    rustup component add clippy
fi

# Build the wheel ourselves (cargo's incremental target dir makes rebuilds quick), then install it
# with the pinned test extras. --force-reinstall --no-deps refreshes nsb even at an equal version.
rm -rf dist/wheels
# --zig needs `python -m ziglang` of the venv: .venv/bin first on PATH.
PATH="$PWD/.venv/bin:$PATH" "$PY" -m maturin build --release --quiet --zig --compatibility manylinux2014 \
    --interpreter "$PY" --out dist/wheels
WHEEL=$(ls dist/wheels/nullspace_bypass-*.whl)
# The distribution was called `nsb` before (a name the index gives another project): a .venv set
# up then holds it too, with the same files, so it goes first.
"$PY" -m pip uninstall --quiet --quiet --disable-pip-version-check --yes nsb
"$PY" -m pip install --quiet --disable-pip-version-check --no-input -c constraints.txt "${WHEEL}[test]"
"$PY" -m pip install --quiet --disable-pip-version-check --no-input --force-reinstall --no-deps "$WHEEL"
echo "setup: installed $(basename "$WHEEL") into .venv"
