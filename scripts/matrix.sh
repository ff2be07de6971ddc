#!/usr/bin/env bash
# The install matrix, run before each release (README: "Install"): what a user gets from the
# wheel and the sdist, on every Python the package claims.
#
# 1. The release artefacts: the manylinux2014 wheel that scripts/setup.sh builds (maturin --zig,
#    with the ziglang package from constraints.txt) and the sdist (into dist/release); prints
#    `auditwheel show` of the wheel, and checks that both hold the bundled Panda URDF once.
# 2. For every CPython 3.10-3.13 found (python3.X on PATH, else pyenv's), two fresh venvs with the
#    wheel and its `sim` extra: "oldest" resolves every direct requirement to the lowest version
#    the package's metadata allows that has a wheel for that Python (uv --resolution lowest-direct:
#    the lower bounds claimed), "newest" to the highest. In each: scripts/smoke.py (API smoke test)
#    and `nsb experiment --duration 3` (short experiment, plots included).
# 3. The sdist in a clean venv (python -m venv + pip install, as a user without a wheel would),
#    with the newest Python found: builds with cargo, then the same smoke test and experiment.
#
# Prints the Markdown table (also written to dist/matrix/matrix.md) and exits non-zero if any cell
# failed. A line per cell on stderr while it runs, unless --quiet. Logs: dist/matrix/<cell>/log.txt.
# Usage: bash scripts/matrix.sh [--quiet] [--pythons "3.10 3.13"]
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
export UV_PYTHON_DOWNLOADS=never PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1

QUIET=0
PYTHONS="3.10 3.11 3.12 3.13"
while [ $# -gt 0 ]; do
    case "$1" in
        --quiet) QUIET=1 ;;
        --pythons) PYTHONS="$2"; shift ;;
        *) echo "usage: $0 [--quiet] [--pythons \"3.10 3.13\"]" >&2; exit 2 ;;
    esac
    shift
done
say() { [ "$QUIET" = 1 ] || echo "matrix: $*" >&2; }

check_assets() {  # check_assets WHEEL-OR-SDIST: holds every file of assets/ once (at nsb/assets/), nothing else there
    "$PY" - "$1" "$ROOT/assets" <<'PY'
import os, sys, tarfile, zipfile
archive, assets = sys.argv[1:]
want = sorted(os.path.relpath(os.path.join(d, f), assets) for d, _, fs in os.walk(assets) for f in fs)
if archive.endswith(".whl"):
    names, prefix = zipfile.ZipFile(archive).namelist(), "nsb/assets/"
else:
    names = [m.name for m in tarfile.open(archive) if m.isfile()]
    prefix = names[0].split("/", 1)[0] + "/python/nsb/assets/"
have = sorted(n[len(prefix):] for n in names if n.startswith(prefix))
assert have == want, (archive, have, want)
assert len(names) == len(set(names)), f"{archive}: duplicate entries"
print(f"assets: {os.path.basename(archive)} holds {prefix}{{{', '.join(have)}}}")
PY
}

bash scripts/setup.sh >&2
PY=$ROOT/.venv/bin/python
"$PY" -m pip install --quiet -c constraints.txt uv
UV=$ROOT/.venv/bin/uv

OUT=$ROOT/dist/matrix
REL=$ROOT/dist/release
rm -rf "$OUT" "$REL"
mkdir -p "$OUT" "$REL"

# ---- 1. release artefacts
say "building the sdist"
"$PY" -m maturin sdist --out "$REL" > "$OUT/build.log" 2>&1 || { cat "$OUT/build.log"; exit 1; }
WHEEL=$(ls "$ROOT"/dist/wheels/nullspace_bypass-*.whl)
SDIST=$(ls "$REL"/nullspace_bypass-*.tar.gz)
"$ROOT/.venv/bin/auditwheel" show "$WHEEL" | tee "$OUT/auditwheel.txt"
grep -q "manylinux_2_17_x86_64" "$OUT/auditwheel.txt" || { echo "matrix: the wheel is not manylinux_2_17" >&2; exit 1; }
# The bundled assets in each artefact: the sdist holds them under python/nsb/assets (the symlink
# followed), which becomes nsb/assets in the wheel it builds (checked in step 3).
check_assets "$WHEEL" | tee -a "$OUT/build.log"
check_assets "$SDIST" | tee -a "$OUT/build.log"

# The direct requirements of the wheel with its sim extra (the ranges the metadata claims).
mapfile -t REQS < <("$PY" - "$WHEEL" <<'PY'
import re, sys, zipfile
z = zipfile.ZipFile(sys.argv[1])
meta = z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))).decode()
for line in meta.splitlines():
    if line.startswith("Requires-Dist:"):
        req, _, marker = line.split(":", 1)[1].partition(";")
        if not marker.strip() or re.search(r"extra\s*==\s*['\"]sim['\"]", marker):
            print(req.strip())
PY
)
say "requirements: ${REQS[*]}"

find_python() {  # find_python 3.X -> path of that interpreter, or nothing
    local exe
    for exe in "python$1" "$(command -v pyenv >/dev/null && PYENV_VERSION=$(pyenv latest "$1" 2>/dev/null) pyenv which "python$1" 2>/dev/null)"; do
        [ -n "$exe" ] && "$exe" -c 'import sys; print(sys.executable)' 2>/dev/null && return 0
    done
    return 0
}

ROWS=()
FAILED=0
check_env() {  # check_env CELL PYTHON: smoke test and a short experiment; sets SMOKE, EXPERIMENT, VERSIONS
    local cell=$1 python=$2
    SMOKE=fail; EXPERIMENT=fail; VERSIONS="–"
    if (cd "$OUT/$cell" && "$python" "$ROOT/scripts/smoke.py") >> "$OUT/$cell/log.txt" 2>&1; then
        SMOKE=pass
    fi
    VERSIONS=$(sed -n 's/^smoke: ok //p' "$OUT/$cell/log.txt" | tail -1)
    if (cd "$OUT/$cell" && "$(dirname "$python")/nsb" experiment --duration 3 --quiet --out exp) >> "$OUT/$cell/log.txt" 2>&1 \
        && [ -s "$OUT/$cell/exp/summary.json" ] && [ -s "$OUT/$cell/exp/tank.png" ]; then
        EXPERIMENT=pass
    fi
}
record() {  # record LABEL KIND START
    local versions=${VERSIONS:-–}
    versions=${versions/python=/}
    ROWS+=("| $1 | $2 | $versions | $SMOKE | $EXPERIMENT |")
    if [ "$SMOKE" != pass ] || [ "$EXPERIMENT" != pass ]; then
        FAILED=1
        say "  FAILED, see ${OUT#"$ROOT"/}/$cell/log.txt:"; tail -5 "$OUT/$cell/log.txt" >&2
    fi
    say "  $1 $2: smoke $SMOKE, experiment $EXPERIMENT ($(( $(date +%s) - $3 )) s)"
}

# ---- 2. the wheel on every Python, oldest and newest dependencies
NEWEST_PY=""
for version in $PYTHONS; do
    python=$(find_python "$version")
    if [ -z "$python" ]; then
        say "no python$version here (neither on PATH nor in pyenv): skipped"
        ROWS+=("| $version | – | not found on this machine | – | – |")
        continue
    fi
    NEWEST_PY=$python
    for kind in oldest newest; do
        cell="py$version-$kind"; start=$(date +%s)
        mkdir -p "$OUT/$cell"
        say "$cell ($python)"
        resolution=highest; [ "$kind" = oldest ] && resolution=lowest-direct
        SMOKE=fail; EXPERIMENT=fail; VERSIONS="install failed"
        if "$UV" venv --quiet --python "$python" "$OUT/$cell/venv" >> "$OUT/$cell/log.txt" 2>&1 \
            && "$UV" pip install --quiet --python "$OUT/$cell/venv/bin/python" --only-binary :all: \
                --resolution "$resolution" "$WHEEL[sim]" "${REQS[@]}" >> "$OUT/$cell/log.txt" 2>&1; then
            check_env "$cell" "$OUT/$cell/venv/bin/python"
        fi
        record "$version" "$kind" "$start"
    done
done

# ---- 3. the sdist in a clean venv (pip builds it: cargo, maturin from the index)
if [ -n "$NEWEST_PY" ]; then
    cell=sdist; start=$(date +%s)
    mkdir -p "$OUT/$cell"
    say "sdist, clean venv ($NEWEST_PY; pip builds the extension)"
    SMOKE=fail; EXPERIMENT=fail; VERSIONS="install failed"
    # What `pip install nullspace_bypass-X.tar.gz` does, in two steps so that the wheel it builds is checked too.
    if "$NEWEST_PY" -m venv "$OUT/$cell/venv" >> "$OUT/$cell/log.txt" 2>&1 \
        && "$OUT/$cell/venv/bin/python" -m pip wheel --quiet --no-deps "$SDIST" -w "$OUT/$cell/wheel" >> "$OUT/$cell/log.txt" 2>&1 \
        && check_assets "$OUT/$cell"/wheel/nullspace_bypass-*.whl >> "$OUT/$cell/log.txt" 2>&1 \
        && "$OUT/$cell/venv/bin/python" -m pip install --quiet "$(ls "$OUT/$cell"/wheel/nullspace_bypass-*.whl)[sim]" >> "$OUT/$cell/log.txt" 2>&1; then
        check_env "$cell" "$OUT/$cell/venv/bin/python"
    fi
    record "$("$NEWEST_PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])') (sdist)" newest "$start"
fi

{
    echo "| Python | dependencies | installed | API smoke | experiment (3 s) |"
    echo "|---|---|---|---|---|"
    printf '%s\n' "${ROWS[@]}"
} | tee "$OUT/matrix.md"
exit "$FAILED"
