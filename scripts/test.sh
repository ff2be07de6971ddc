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
echo "== [${SECONDS} s] cargo test --workspace --exclude nsb-py --release"
cargo test --workspace --exclude nsb-py --release

# tests/test_guide.py opens `nsb guide` in a real window on a private Xvfb server (Debian's
# xvfb); tests/test_video.py renders offscreen through EGL (MUJOCO_GL=egl, set by conftest.py).
if ! command -v Xvfb >/dev/null 2>&1; then
    echo "== [${SECONDS} s] installing xvfb (Debian) for the nsb guide window test"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq xvfb >/dev/null
fi

echo "== [${SECONDS} s] pytest (installed package)"
# Run from tests/ with importlib mode so that ./python can never shadow the installed nsb;
# tests/conftest.py also checks that nsb comes from site-packages.
cd "$ROOT/tests"
"$ROOT/.venv/bin/python" -m pytest --import-mode=importlib --rootdir="$ROOT/tests" -c /dev/null \
    -p no:cacheprovider -ra "$ROOT/tests"

echo "== [${SECONDS} s] mypy stubtest nsb._nsb"
cd /tmp
"$ROOT/.venv/bin/python" -m mypy.stubtest nsb._nsb

echo "== [${SECONDS} s] mypy --strict python/nsb (the package's own code, typed against the stubs)"
"$ROOT/.venv/bin/python" -m mypy --strict --ignore-missing-imports --no-incremental "$ROOT/python/nsb"

echo "== [${SECONDS} s] daemon: 10 s at 1 kHz on the simulated Panda, MCAP log read back"
cd "$ROOT"
DAEMON_LOG=$(mktemp -d)/daemon.mcap
cargo run --release -q -p nullspace-bypass --features franka --example daemon -- \
    --config crates/nsb-core/examples/daemon.toml --duration 10 --log "$DAEMON_LOG"
"$ROOT/.venv/bin/python" - "$DAEMON_LOG" <<'PY'
import sys
import nsb
log = nsb.read_log(sys.argv[1])
assert log.complete and len(log.t) == 10000, (log.complete, len(log.t))
print(f"daemon log: {len(log.t)} steps, tank {log.tank_energy[-1]:.3f} J, beta {log.beta[-1]:.3f}")
PY

echo "== [${SECONDS} s] daemon: errors, signals, faults; the franka backend against franka-sim on 127.0.0.1"
# franka-sim pins numpy 1.26 and mujoco 3.2: it gets its own venv, with nsb's `franka` extra.
FRANKA_VENV="$ROOT/.venv-franka"
[ -x "$FRANKA_VENV/bin/python" ] || python3 -m venv "$FRANKA_VENV"
"$FRANKA_VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-input \
    -c constraints-franka.txt "$(ls dist/wheels/nullspace_bypass-*.whl)[franka]"
timeout 900 "$ROOT/.venv/bin/python" scripts/daemon_checks.py \
    --daemon "$CARGO_TARGET_DIR/release/examples/daemon" --franka-python "$FRANKA_VENV/bin/python"

echo "== [${SECONDS} s] fuzz: every cargo-fuzz target, ${NSB_FUZZ_SECONDS:-15} s each, after its kept regressions (skips if the toolchain cannot build them)"
bash scripts/fuzz.sh "${NSB_FUZZ_SECONDS:-15}"

echo "== [${SECONDS} s] the installed wheel is manylinux2014 (auditwheel show)"
AUDIT=$("$ROOT/.venv/bin/auditwheel" show dist/wheels/nullspace_bypass-*.whl)
echo "$AUDIT"
# auditwheel wraps its text at the width of the wheel's name: join the lines before matching.
[[ "$(tr -s ' \n' '  ' <<<"$AUDIT")" == *'platform tag: "manylinux_2_17_x86_64"'* ]]

echo "== [${SECONDS} s] release check: cargo publish --dry-run, twine check, licences in the packages, the install hint"
bash scripts/release_check.sh

# Style and docs last, so that a finding there never hides a test result above.
echo "== [${SECONDS} s] ruff check, ruff format --check (configured in pyproject.toml)"
"$ROOT/.venv/bin/ruff" check "$ROOT"
"$ROOT/.venv/bin/ruff" format --check "$ROOT"

echo "== [${SECONDS} s] cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings

echo "== [${SECONDS} s] cargo doc --no-deps, warnings denied (nsb-py, which has no public API, with its private items)"
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps -p nullspace-bypass
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps -p nsb-py --document-private-items
echo "test.sh: all passed in ${SECONDS} s"
