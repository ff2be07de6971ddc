#!/usr/bin/env bash
# Instructions per controller step (and per compute_all_terms) of nsb-core, counted by
# valgrind's callgrind on the `replay` example (crates/nsb-core/examples/replay.rs), which
# reads "q dq [wrench]" lines on stdin and runs one Controller step per line.
#
#   bash bench/callgrind.sh            # N=200 K=1000 by default; N=.. K=.. to change
#
# For each variant, callgrind runs replay on the first N lines and on N+K lines of the same
# smooth trajectory (the one of tests/test_reference_controller.py):
#   whole program   (Ir(N+K) − Ir(N)) / K: one step plus replay's line parsing and printing;
#   step only       the same difference with --toggle-collect on Controller::step_impl
#                   (each code path of crates/nsb-core/src/cpu.rs in turn: portable, x86-64-v3)
#                   (inclusive: dynamics, null space, books, limits, report; `step` and
#                   `compute_all_terms` are inlined, step_impl is the outermost symbol left).
# compute_all_terms (M, C, g, J, dJ) is inlined everywhere, so it is counted in the criterion
# bench `dynamics` instead: its compute_all_terms benchmark alone in --profile-time mode under
# callgrind with --toggle-collect on criterion's Bencher::iter; Ir / iterations, the iteration
# count being the number of calls of the (not inlined) kernels it calls once each, e.g.
# fill_coriolis (the script checks that they all agree). That includes criterion's loop and
# black_box, a few instructions per iteration.
# The difference cancels start-up (URDF parsing, the first step) exactly; instruction counts do
# not depend on the machine's load. Needs valgrind; builds with CARGO_TARGET_DIR (default
# ./target) in the release profile.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}"
N="${N:-200}"
K="${K:-1000}"
TANK_SHARE="${TANK_SHARE:-paper}"  # the parameter tank_share (paper | implicit, spec §5c)
BOOKS="${BOOKS:-paper}"            # the parameter books (paper | sampled, spec §5b)
PACE="${PACE:-1}"                  # the trajectory at this pace (0.4: every joint below 30 % of
                                   # its velocity limit, where the envelope does not act)
ENVELOPE="${ENVELOPE:-robot}"      # the parameter envelope (robot | off | reduced, spec §8; builds
                                   # from before it ignore the flag)

cargo build --quiet --release -p nullspace-bypass --example replay
BIN="$CARGO_TARGET_DIR/release/examples/replay"
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

# q(t) = q0 + A sin(ω t), dq = A ω cos(ω t), t = k·1 ms, printed with 17 significant digits.
awk -v n=$((N + K)) -v pace="$PACE" 'BEGIN {
    split("0 -0.3 0 -2.2 0 2.0 0.785", q0, " "); split("1 0.8 0.6 0.5 0.7 0.4 0.9", a, " ");
    split("0.5 0.7 0.3 0.9 0.6 0.4 0.8", f, " "); pi = atan2(0, -1);
    for (k = 0; k < n; k++) {
        t = k * 0.001 * pace; line = "";
        for (i = 1; i <= 7; i++) { w = 2 * pi * f[i]; line = line sprintf("%.17g ", q0[i] + 0.3 * a[i] * sin(w * t)) }
        for (i = 1; i <= 7; i++) { w = 2 * pi * f[i]; line = line sprintf("%.17g ", pace * 0.3 * a[i] * w * cos(w * t)) }
        print line
    }
}' > "$WORK/all.txt"
head -n "$N" "$WORK/all.txt" > "$WORK/n.txt"

# Total Ir of one callgrind run: ir <input> <variant> [toggle-collect pattern]
ir() {
    local input=$1 variant=$2 toggle=${3:-} out="$WORK/cg.out"
    local extra=()
    if [ -n "$toggle" ]; then extra=(--toggle-collect="$toggle"); fi
    valgrind --tool=callgrind --callgrind-out-file="$out" "${extra[@]}" \
        "$BIN" --variant "$variant" --code-path "$CODE_PATH" --tank-share "$TANK_SHARE" --books "$BOOKS" --envelope "$ENVELOPE" < "$input" > "$WORK/torques.txt" 2> "$WORK/vg.log"
    if grep -q '^error' "$WORK/torques.txt"; then
        echo "replay rejected a step" >&2
        exit 1
    fi
    awk '/^(summary|totals):/ { print $2; exit }' "$out"
}

per_step() {  # per_step <variant> [toggle]
    local a b
    a=$(ir "$WORK/n.txt" "$@")
    b=$(ir "$WORK/all.txt" "$@")
    if [ "$b" -le "$a" ]; then
        echo "no instructions collected (pattern ${2:-} did not match?)" >&2
        exit 1
    fi
    echo $(((b - a) / K))
}

# Demangled names as callgrind sees them (legacy Rust mangling keeps the path).
STEP='nsb_core::controller::Controller::step_impl'

echo "callgrind, replay example, N=$N K=$K, tank_share=$TANK_SHARE: instructions per step = (Ir(N+K) − Ir(N)) / K"
echo "(code path: the copy of the step that runs, see crates/nsb-core/src/cpu.rs; the fastest one the"
echo " CPU supports is the default)"
printf '%-10s %-10s %24s %24s\n' variant "code path" "whole program (replay)" "Controller::step_impl"
for CODE_PATH in portable x86-64-v3; do
    if ! "$BIN" --code-path "$CODE_PATH" < /dev/null 2> "$WORK/path.log"; then
        printf '%-10s %-10s %s\n' - "$CODE_PATH" "not run: $(cat "$WORK/path.log")"
        continue
    fi
    for variant in bypass constant; do
        whole=$(per_step "$variant")
        step=$(per_step "$variant" "$STEP")
        printf '%-10s %-10s %24s %24s\n' "$variant" "$CODE_PATH" "$whole" "$step"
    done
done

DYN=$(cargo bench -p nullspace-bypass --bench dynamics --no-run 2>&1 | sed -n 's/.*Executable .*(\(.*\))/\1/p' | tail -n 1)
valgrind --tool=callgrind --callgrind-out-file="$WORK/dyn.out" \
    --toggle-collect='criterion::bencher::Bencher<M>::iter' \
    "$DYN" --bench 'compute_all_terms' --profile-time 2 > "$WORK/dyn.log" 2>&1
python3 - "$WORK/dyn.out" <<'PY'
import collections, re, sys
names, calls, total, cfn = {}, collections.Counter(), None, None
for line in open(sys.argv[1]):
    line = line.rstrip("\n")
    m = re.match(r"^(c?fn)=\((\d+)\)(?: (.*))?$", line)
    if m:
        kind, ident, name = m.groups()
        if name:
            names[ident] = name
        cfn = ident if kind == "cfn" else None
        continue
    m = re.match(r"^calls=(\d+)", line)
    if m and cfn is not None:
        calls[names[cfn]] += int(m.group(1))
    m = re.match(r"^(?:summary|totals): (\d+)", line)
    if m and total is None:
        total = int(m.group(1))
kernels = {k: v for k, v in calls.items() if k.startswith("nsb_core::dynamics::")}
counts = set(kernels.values())
assert total and len(counts) == 1, f"kernels called unequally often: {kernels}"
n = counts.pop()
print(f"compute_all_terms (criterion bench, {n} iterations): {total // n} instructions per call")
PY

# From Python (optional: PY_CG=0 to skip): the same difference for the loops of
# bench/pinocchio_bench.py, run under callgrind as `--count-loop NAME --calls N` with a pool of
# N+K states in both runs (identical setup, so it cancels): instructions per call including
# the interpreter, the bindings and, for Pinocchio, boost::python/eigenpy conversions.
# Slow (each run loads Python, numpy, nsb, Pinocchio and MuJoCo under valgrind).
PY="${PY:-$PWD/.venv/bin/python}"
if [ "${PY_CG:-1}" != 0 ] && "$PY" -c 'import pinocchio, mujoco, nsb' 2>/dev/null; then
    # A fixed hash seed and no BLAS/OpenMP worker threads (numpy's OpenBLAS starts spinning
    # workers): with the seed alone, two identical runs differed by 4.6M instructions (4.6k per
    # call at K = 1000); with one thread too, by 2.8k (3 per call).
    py_ir() {  # py_ir <loop> <calls> <pool>
        PYTHONHASHSEED=0 OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 valgrind --tool=callgrind --callgrind-out-file="$WORK/py.out" \
            "$PY" bench/pinocchio_bench.py --count-loop "$1" --calls "$2" --states "$3" \
            > "$WORK/py.log" 2>&1
        awk '/^(summary|totals):/ { print $2; exit }' "$WORK/py.out"
    }
    echo
    echo "from Python (bench/pinocchio_bench.py loops), instructions per call = (Ir(N+K) − Ir(N)) / K"
    PN=100
    for spec in "nsb all_terms (Python):1000" "nsb all_terms (Python, out=):1000" \
        "pin terms (computeAllTerms path):1000" "pin terms (lean path):1000" \
        "nsb step bypass (Python):1000" "nsb step bypass (Python, out=):1000" \
        "nsb step bypass + report_row (Python, out=):1000" "numpy+pin step bypass:100" "mujoco mj_step:1000"; do
        name=${spec%:*}
        PK=${spec##*:}
        a=$(py_ir "$name" "$PN" $((PN + PK)))
        b=$(py_ir "$name" $((PN + PK)) $((PN + PK)))
        printf '%-36s %12s\n' "$name" $(((b - a) / PK))
    done
fi
