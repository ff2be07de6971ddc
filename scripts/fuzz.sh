#!/usr/bin/env bash
# Runs every cargo-fuzz target of fuzz/ for a bounded time and reports, per target, the
# executions and the findings (crash/timeout/oom artifacts). See docs/testing.md.
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET=30] [TARGET...]
#
# libFuzzer needs `-Z sanitizer` flags, i.e. nightly; on the stable toolchain this runs with
# RUSTC_BOOTSTRAP=1 (set FUZZ_TOOLCHAIN=nightly to use `cargo +nightly` instead). If no
# toolchain can build the targets it prints "SKIPPED: <reason>" and exits 0.
# Exit status: 0 when no target found anything (or SKIPPED), 1 when one did.
# Targets run with release optimisations and debug assertions (overflow checks) on: `-O -a`.
set -uo pipefail

CARGO_FUZZ_VERSION=0.13.2
seconds=${1:-30}
shift || true
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root/fuzz" || { echo "SKIPPED: no fuzz/ directory"; exit 0; }

if ! [[ $seconds =~ ^[0-9]+$ ]] || [ "$seconds" -lt 1 ]; then
    echo "usage: $0 [SECONDS_PER_TARGET] [TARGET...]" >&2
    exit 2
fi

# cargo-fuzz, pinned; installed if missing or of another version.
if ! cargo fuzz --version 2>/dev/null | grep -q "$CARGO_FUZZ_VERSION"; then
    echo "installing cargo-fuzz $CARGO_FUZZ_VERSION ..."
    if ! cargo install cargo-fuzz --version "$CARGO_FUZZ_VERSION" --locked >/tmp/cargo-fuzz-install.log 2>&1; then
        echo "SKIPPED: cannot install cargo-fuzz $CARGO_FUZZ_VERSION (see /tmp/cargo-fuzz-install.log)"
        exit 0
    fi
fi

if [ "${FUZZ_TOOLCHAIN:-}" = nightly ]; then
    fuzz=(cargo +nightly fuzz)
else
    export RUSTC_BOOTSTRAP=1
    fuzz=(cargo fuzz)
fi

mapfile -t targets < <("${fuzz[@]}" list 2>/dev/null)
[ $# -gt 0 ] && targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    echo "SKIPPED: cargo fuzz list found no targets"
    exit 0
fi

build_log=$(mktemp)
if ! "${fuzz[@]}" build -O -a >"$build_log" 2>&1; then
    reason=$(grep -m1 -E '^error' "$build_log" || tail -n 1 "$build_log")
    echo "SKIPPED: the toolchain cannot build the fuzz targets: $reason"
    exit 0
fi

logs=${FUZZ_LOG_DIR:-$(mktemp -d)}
mkdir -p "$logs"
found_any=0
printf '%-12s %8s %14s %10s  %s\n' target seconds executions findings artifacts
for target in "${targets[@]}"; do
    mkdir -p "corpus/$target" "artifacts/$target"
    before=$(find "artifacts/$target" -type f | wc -l)
    log="$logs/$target.log"
    # Every input kept in regressions/ for this target (named <target>-<what>) must still pass.
    mapfile -t kept < <(find regressions -maxdepth 1 -type f -name "$target-*" 2>/dev/null | sort)
    if [ ${#kept[@]} -gt 0 ] && ! "${fuzz[@]}" run -O -a "$target" "${kept[@]}" >"$logs/$target.regressions.log" 2>&1; then
        echo "$target: a kept regression input fails again (see $logs/$target.regressions.log)"
        found_any=1
    fi
    # -print_final_stats=1 prints stat::number_of_executed_units. libFuzzer adds what it finds to
    # the first corpus directory: a scratch one beside the logs, so that the tracked seeds in
    # corpus/ stay as committed (a long local run grows a corpus of thousands of files).
    mkdir -p "$logs/corpus/$target"
    "${fuzz[@]}" run -O -a "$target" "$logs/corpus/$target" "corpus/$target" -- \
        -max_total_time="$seconds" -print_final_stats=1 >"$log" 2>&1
    status=$?
    execs=$(grep -oE 'stat::number_of_executed_units: *[0-9]+' "$log" | grep -oE '[0-9]+$' | tail -n 1)
    [ -z "$execs" ] && execs=$(grep -oE '^#[0-9]+' "$log" | tail -n 1 | tr -d '#')
    after=$(find "artifacts/$target" -type f | wc -l)
    findings=$((after - before))
    if [ "$status" -ne 0 ] && [ "$findings" -eq 0 ]; then
        findings=1 # a failure libFuzzer did not write an artifact for
    fi
    [ "$findings" -gt 0 ] && found_any=1
    newest=$(find "artifacts/$target" -type f -newer "$build_log" 2>/dev/null | head -n 3 | tr '\n' ' ')
    printf '%-12s %8s %14s %10s  %s\n' "$target" "$seconds" "${execs:-?}" "$findings" "${newest:-none}"
done
echo "logs: $logs"
if [ "$found_any" -ne 0 ]; then
    echo "FINDINGS: reproduce with: RUSTC_BOOTSTRAP=1 cargo fuzz run -O -a <target> <artifact>"
    exit 1
fi
exit 0
