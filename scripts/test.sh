#!/usr/bin/env bash
# Runs every test: the Rust workspace tests, then pytest and mypy stubtest against the package
# installed in .venv (set up, or refreshed, by scripts/setup.sh first).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"

bash scripts/setup.sh

# nsb-py has no Rust tests (it is tested from Python below); leaving it out also keeps cargo from
# rebuilding pyo3 with another interpreter config than maturin's on every run.
echo "== cargo test --workspace --exclude nsb-py --release"
cargo test --workspace --exclude nsb-py --release

echo "== pytest (installed package)"
# Run from tests/ with importlib mode so that ./python can never shadow the installed nsb;
# tests/conftest.py also checks that nsb comes from site-packages.
cd "$ROOT/tests"
"$ROOT/.venv/bin/python" -m pytest --import-mode=importlib --rootdir="$ROOT/tests" -c /dev/null \
    -p no:cacheprovider -ra "$ROOT/tests"

echo "== mypy stubtest nsb._nsb"
cd /tmp
"$ROOT/.venv/bin/python" -m mypy.stubtest nsb._nsb
echo "test.sh: all passed"
