#!/usr/bin/env bash
# The release check (a stage of scripts/test.sh; alone: after scripts/setup.sh): what an upload of
# the crate and of the Python distributions would meet, uploading nothing (docs/release.md).
# 1. cargo publish --dry-run of the core crate: packages it and builds it from the .crate file, so a
#    file the package misses fails here.
# 2. twine check --strict of the wheel (dist/wheels, from setup.sh) and of the sdist (maturin sdist).
# 3. The licence texts are inside all three packages, byte for byte the repository's.
# 4. The CLI's own install hint, taken from a fresh venv holding only the wheel and numpy, resolves
#    (pip install --dry-run --report, the package index plus dist/wheels) to this wheel, not to
#    another project; and the distribution's name is still free on the index.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PY="$ROOT/.venv/bin/python"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
NAME=nullspace-bypass   # the crate's package name and the Python distribution's
LICENCES=(LICENSE-MIT LICENSE-APACHE)
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
PIP=("$PY" -m pip --disable-pip-version-check --no-input)

# The workspace's version (pkgid: path+file:///…/crates/nsb-core#nullspace-bypass@0.1.0).
VERSION=$(cargo pkgid -p "$NAME" | sed 's/.*[@#]//')
WHEEL=$(ls "$ROOT"/dist/wheels/nullspace_bypass-"$VERSION"-*.whl)

echo "release: cargo publish --dry-run -p $NAME (--allow-dirty: a local run may have uncommitted files)"
cargo publish --dry-run --allow-dirty --quiet -p "$NAME"
# The same package again, unverified (seconds), where cargo package puts it, for step 3.
cargo package --no-verify --allow-dirty --quiet -p "$NAME"
CRATE="$CARGO_TARGET_DIR/package/$NAME-$VERSION.crate"

echo "release: maturin sdist, twine check --strict of the sdist and the wheel"
"$PY" -m maturin sdist --out "$OUT" >/dev/null
SDIST=$(ls "$OUT"/nullspace_bypass-"$VERSION".tar.gz)
"$PY" -m twine --no-color check --strict "$WHEEL" "$SDIST"

echo "release: the licence texts in the crate, the sdist and the wheel"
for licence in "${LICENCES[@]}"; do
    tar -xzOf "$CRATE" "$NAME-$VERSION/$licence" | cmp - "$licence"
    tar -xzOf "$SDIST" "nullspace_bypass-$VERSION/$licence" | cmp - "$licence"
    unzip -p "$WHEEL" "nullspace_bypass-$VERSION.dist-info/licenses/$licence" | cmp - "$licence"
    echo "  $licence: $NAME-$VERSION/$licence, nullspace_bypass-$VERSION/$licence," \
        "nullspace_bypass-$VERSION.dist-info/licenses/$licence"
done

echo "release: the CLI's install hint resolves to $(basename "$WHEEL")"
VENV="$OUT/venv"
"$PY" -m venv --without-pip "$VENV"
"${PIP[@]}" --python "$VENV/bin/python" install --quiet -c constraints.txt --no-deps "$WHEEL" numpy
# `nsb experiment` without the sim extra prints the hint and exits with 2.
STATUS=0
HINT=$("$VENV/bin/nsb" experiment 2>&1 >/dev/null) || STATUS=$?
echo "  hint (exit status $STATUS): $HINT"
if [ "$STATUS" != 2 ] || [[ $HINT != *": pip install "* ]]; then
    echo "release: no install hint from nsb experiment without the sim extra" >&2
    exit 1
fi
# Everything after "pip install ": the requirements the hint names, quoted for a shell.
mapfile -t REQUIREMENTS < <("$PY" -c 'import shlex, sys; print(*shlex.split(sys.argv[1].split(": pip install ", 1)[1]), sep="\n")' "$HINT")
# --ignore-installed: resolve the wheel too (it is installed in the venv), so the report says which
# file it came from; the index stays on, so a same-named project there would compete.
"${PIP[@]}" --python "$VENV/bin/python" install --quiet --dry-run --ignore-installed -c constraints.txt \
    --find-links "$ROOT/dist/wheels" --report "$OUT/report.json" "${REQUIREMENTS[@]}"
"$PY" - "$OUT/report.json" "$WHEEL" "$NAME" <<'PY'
import json, sys
from pathlib import Path
report, wheel, name = json.loads(Path(sys.argv[1]).read_text()), Path(sys.argv[2]), sys.argv[3]
chosen = [item for item in report["install"] if item["metadata"]["name"] == name]
assert len(chosen) == 1, [item["metadata"]["name"] for item in report["install"]]
url = chosen[0]["download_info"]["url"]
assert url == wheel.resolve().as_uri(), f"the hint resolves {name} to {url}, not to {wheel}"
names = {item["metadata"]["name"].lower() for item in report["install"]}
assert {"mujoco", "matplotlib", "mcap"} <= names, names  # the extra came along
print(f"  {name} {chosen[0]['metadata']['version']} from {wheel.name}, extras {chosen[0]['requested_extras']}")
PY

echo "release: $NAME is free on the package index (pip index versions)"
if INDEX=$("${PIP[@]}" index versions "$NAME" 2>&1); then
    echo "$INDEX"
    echo "release: $NAME is on the index now: once it is ours, check the index's version instead" >&2
    exit 1
fi
grep -q "No matching distribution found for $NAME" <<<"$INDEX" || { echo "$INDEX" >&2; exit 1; }
echo "  $(grep -o "No matching distribution found for $NAME" <<<"$INDEX")"
echo "release_check: passed"
