"""nsb vs Pinocchio (and MuJoCo, for scale), from Python, in one process on the same states.

    .venv/bin/python bench/pinocchio_bench.py [--repeats 21] [--rust run|read|skip] [--json out.json]

Measures, each as the median over ``--repeats`` repeats of a ``time.perf_counter_ns`` loop over
many calls (per-call time = loop time / calls):

1. nsb: ``Robot.all_terms(q, dq)`` (one call returning M, C, g, J, dJ; and with ``out=``, five
   caller arrays) on random states, and ``Controller.step(q, dq)`` (and with ``out=``, and
   ``out=`` plus ``report_row(out=)`` into a preallocated table) along a smooth trajectory, both variants;
   plus the Rust-side criterion medians of ``compute_all_terms`` and ``Controller::step``
   (``--rust run``: runs ``cargo bench -p nullspace-bypass --bench dynamics --bench controller --
   --warm-up-time 1 --measurement-time 3`` first; ``--rust read`` (default): reads
   ``$CARGO_TARGET_DIR/criterion/*/new/estimates.json`` if present; the output says which).
2. Pinocchio on the same states: ``computeAllTerms`` + ``computeCoriolisMatrix`` +
   ``computeJointJacobiansTimeVariation`` + ``getFrameJacobian`` +
   ``getFrameJacobianTimeVariation`` (LOCAL_WORLD_ALIGNED); also a leaner set
   (``crba`` + ``computeCoriolisMatrix`` + ``computeGeneralizedGravity`` +
   ``computeJointJacobiansTimeVariation`` + the two frame calls); and the numpy + Pinocchio
   reference controller's step (``bench/reference_controller.py``) on the same trajectory.
3. MuJoCo ``mj_step`` of the Panda compiled from the same URDF (MjSpec, fusestatic off, as in
   ``tests/test_robot_mujoco.py``), 1 ms Euler step.

Needs the ``bench`` extra (``pip install -e '.[bench]'`` or ``pip install pin==4.1.0``) and the
``sim`` extra (mujoco).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pinocchio as pin

import nsb
from nsb.sim.plant import compile_urdf

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
import trajectory  # noqa: E402
from reference_controller import ReferenceController  # noqa: E402

DT = 1e-3


Loop = Callable[[], tuple[int, Callable[[], None]]]
"""A benchmark: returns ``(calls, run)``; ``run()`` makes ``calls`` calls. The setup before
returning (a fresh controller, say) is not timed."""


def measure(loops: dict[str, Loop], repeats: dict[str, int]) -> dict[str, dict[str, float]]:
    """Runs the benchmarks round-robin (repeat r of every benchmark, then repeat r + 1), so
    that a burst of load from other processes spreads over all of them instead of spoiling
    one. Each sample is a ``perf_counter_ns`` (wall) and a ``thread_time_ns`` (CPU time of this
    thread: robust to being descheduled) loop; per-call time = loop time / calls. Returns
    median and min of both per benchmark, in ns."""
    wall: dict[str, list[float]] = {k: [] for k in loops}
    cpu: dict[str, list[float]] = {k: [] for k in loops}
    for loop in loops.values():  # warm-up
        loop()[1]()
    for r in range(max(repeats.values())):
        for name, loop in loops.items():
            if r >= repeats[name]:
                continue
            n, run = loop()
            c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
            run()
            t1, c1 = time.perf_counter_ns(), time.thread_time_ns()
            wall[name].append((t1 - t0) / n)
            cpu[name].append((c1 - c0) / n)
    return {
        k: {
            "median": statistics.median(wall[k]),
            "min": min(wall[k]),
            "cpu_median": statistics.median(cpu[k]),
            "samples": len(wall[k]),
        }
        for k in loops
    }


def random_states(robot: nsb.Robot, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    lo, hi, v = robot.lower_limits, robot.upper_limits, robot.velocity_limits
    return [(rng.uniform(lo, hi), rng.uniform(-v, v)) for _ in range(n)]


def smooth_states(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The smooth joint trajectory of tests/test_reference_controller.py (bench/trajectory.py)."""
    return [(q, dq) for q, dq, _ in trajectory.smooth(n, dt=DT)]


def mujoco_panda() -> tuple[Any, Any]:
    # The co-simulation's plant model (fusestatic off, URDF inertials), stepped with Euler.
    model = compile_urdf(timestep=DT, integrator="Euler", site="nsb_tcp")
    return model, mujoco.MjData(model)


def cargo_target() -> Path:
    return Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))


RUST_BENCHES = {
    "compute_all_terms": "dynamics/compute_all_terms (M, C, g, J, dJ)",
    "step_bypass": "step_bypass",
    "step_constant_gain": "step_constant_gain",
}


def rust_medians(mode: str) -> tuple[dict[str, float], str]:
    """Criterion medians (ns) of the Rust benches, and a note on where they came from."""
    if mode == "skip":
        return {}, "Rust side skipped"
    if mode == "run":
        cmd = [
            "cargo",
            "bench",
            "-p",
            "nullspace-bypass",
            "--bench",
            "dynamics",
            "--bench",
            "controller",
            "--",
            "--warm-up-time",
            "1",
            "--measurement-time",
            "3",
        ]
        done = subprocess.run(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if done.returncode != 0:
            sys.exit(f"cargo bench failed:\n{done.stderr}")
        note = "criterion medians, measured now by `" + " ".join(cmd) + "`"
    else:
        note = "criterion medians read from an earlier `cargo bench` run"
    out: dict[str, float] = {}
    root = cargo_target() / "criterion"
    for key, name in RUST_BENCHES.items():
        # criterion keeps the id but replaces characters unsafe in paths.
        candidates = [root / name, root / name.replace("(", "_").replace(")", "_")]
        candidates += list(root.glob(name.split("/")[0] + "/compute_all_terms*")) if "/" in name else []
        for c in candidates:
            est = c / "new" / "estimates.json"
            if est.is_file():
                out[key] = json.loads(est.read_text())["median"]["point_estimate"]
                break
    if not out:
        note = f"no criterion results under {root}"
    else:
        note += f" ({root})"
    return out, note


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--states", type=int, default=500)
    ap.add_argument("--rust", choices=["run", "read", "skip"], default="read")
    ap.add_argument("--json", type=Path)
    ap.add_argument(
        "--count-loop",
        metavar="NAME",
        help="run only the loop NAME (a row of the table) once over the first "
        "--calls of the --states states, untimed: for bench/callgrind.sh",
    )
    ap.add_argument("--calls", type=int, default=0)
    args = ap.parse_args()
    R = args.repeats

    rust, rust_note = rust_medians("skip" if args.count_loop else args.rust)
    load_start = os.getloadavg()

    robot = nsb.Robot()
    states = random_states(robot, args.states)
    traj = smooth_states(args.states)

    # Pinocchio model (same URDF, TCP frame).
    pmodel = pin.buildModelFromUrdf(str(nsb.PANDA_URDF))
    pdata = pmodel.createData()
    fid = pmodel.getFrameId(nsb.PANDA_TCP)
    LWA = pin.LOCAL_WORLD_ALIGNED

    def nsb_terms() -> tuple[int, Callable[[], None]]:
        def run() -> None:
            f = robot.all_terms
            for q, dq in states:
                f(q, dq)

        return len(states), run

    term_buffers = (np.empty((7, 7)), np.empty((7, 7)), np.empty(7), np.empty((6, 7)), np.empty((6, 7)))

    def nsb_terms_out() -> tuple[int, Callable[[], None]]:
        def run() -> None:
            f = robot.all_terms
            out = term_buffers
            for q, dq in states:
                f(q, dq, out)

        return len(states), run

    def pin_terms() -> tuple[int, Callable[[], None]]:
        def run() -> None:
            for q, dq in states:
                pin.computeAllTerms(pmodel, pdata, q, dq)
                pin.computeCoriolisMatrix(pmodel, pdata, q, dq)
                pin.computeJointJacobiansTimeVariation(pmodel, pdata, q, dq)
                pdata.M, pdata.g  # noqa: B018 (the terms, as a user reads them)
                pin.getFrameJacobian(pmodel, pdata, fid, LWA)
                pin.getFrameJacobianTimeVariation(pmodel, pdata, fid, LWA)

        return len(states), run

    def pin_terms_lean() -> tuple[int, Callable[[], None]]:
        def run() -> None:
            for q, dq in states:
                pin.crba(pmodel, pdata, q)
                pin.computeCoriolisMatrix(pmodel, pdata, q, dq)
                pin.computeGeneralizedGravity(pmodel, pdata, q)
                pin.computeJointJacobiansTimeVariation(pmodel, pdata, q, dq)
                pin.getFrameJacobian(pmodel, pdata, fid, LWA)
                pin.getFrameJacobianTimeVariation(pmodel, pdata, fid, LWA)

        return len(states), run

    # Sanity: both sides compute the same terms on these states.
    # (Before the --count-loop cut, so that runs with different --calls do the same setup.)
    for q, dq in states[:20]:
        ours = robot.all_terms(q, dq)
        pin.computeAllTerms(pmodel, pdata, q, dq)
        C = pin.computeCoriolisMatrix(pmodel, pdata, q, dq)
        pin.computeJointJacobiansTimeVariation(pmodel, pdata, q, dq)
        M = np.triu(pdata.M) + np.triu(pdata.M, 1).T
        theirs = (
            M,
            C,
            pdata.g,
            pin.getFrameJacobian(pmodel, pdata, fid, LWA),
            pin.getFrameJacobianTimeVariation(pmodel, pdata, fid, LWA),
        )
        for a, b in zip(ours, theirs):
            assert np.allclose(a, b, rtol=1e-9, atol=1e-9)

    if args.count_loop:
        assert 0 < args.calls <= args.states
        states, traj = states[: args.calls], traj[: args.calls]

    def controller_loop(
        make: Callable[[], Any], inputs: list[Any], use_out: bool = False, record: bool = False
    ) -> Loop:
        """A new controller per sample (built outside the timed region), so that every sample
        sees the same inputs and edge rules. ``record``: also copy each step's report into a
        row of a preallocated table with ``report_row(out=)`` (the recording fast path)."""
        out = np.empty(7)
        table = np.empty((len(inputs), len(nsb.Report.COLUMNS)))

        def loop() -> tuple[int, Callable[[], None]]:
            controller = make()
            step = controller.step

            def run() -> None:
                if record:
                    report_row = controller.report_row
                    for k, (q, dq) in enumerate(inputs):
                        step(q, dq, None, out)
                        report_row(table[k])
                elif use_out:
                    for q, dq in inputs:
                        step(q, dq, None, out)
                else:
                    for q, dq in inputs:
                        step(q, dq)

            return len(inputs), run

        return loop

    # The reference step is slow: a tenth of the trajectory per sample.
    ref_traj = traj if args.count_loop else traj[: max(50, len(traj) // 10)]

    mj_model, mj_data = mujoco_panda()
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    n_mj = len(states)

    def mj_loop() -> tuple[int, Callable[[], None]]:
        mj_data.qpos[:] = q0
        mj_data.qvel[:] = 0.0
        mujoco.mj_forward(mj_model, mj_data)

        def run() -> None:
            step = mujoco.mj_step
            for _ in range(n_mj):
                step(mj_model, mj_data)

        return n_mj, run

    loops: dict[str, Loop] = {
        "nsb all_terms (Python)": nsb_terms,
        "nsb all_terms (Python, out=)": nsb_terms_out,
        "pin terms (computeAllTerms path)": pin_terms,
        "pin terms (lean path)": pin_terms_lean,
    }
    for variant in nsb.VARIANTS:

        def make(v: str = variant) -> Any:
            return nsb.Controller(variant=v)

        def make_ref(v: str = variant) -> Any:
            return ReferenceController(variant=v)

        loops[f"nsb step {variant} (Python)"] = controller_loop(make, traj)
        loops[f"nsb step {variant} (Python, out=)"] = controller_loop(make, traj, use_out=True)
        loops[f"nsb step {variant} + report_row (Python, out=)"] = controller_loop(make, traj, record=True)
        loops[f"numpy+pin step {variant}"] = controller_loop(make_ref, ref_traj)
    loops["mujoco mj_step"] = mj_loop

    # The Rust computations alone, timed inside the extension (std::time::Instant around a loop
    # of core calls) but sampled round-robin with the rows above, so they see the same load.
    def rust_loop(hook: Callable[[int], float]) -> Loop:
        def loop() -> tuple[int, Callable[[], None]]:
            n = len(states)
            return n, lambda: None if hook(n) else None

        return loop

    if not args.count_loop:
        q_s, dq_s = states[0]
        loops["Rust compute_all_terms (in-process)"] = rust_loop(lambda n: robot._bench_rust_all_terms(q_s, dq_s, n))
        for variant in ("bypass", "constant"):
            controller = nsb.Controller(variant=variant)

            def rust_step(n: int, c: Any = controller) -> float:
                return float(nsb._nsb._bench_rust_step(c, q0, 0.1 * np.ones(7), n))

            loops[f"Rust Controller::step {variant} (in-process)"] = rust_loop(rust_step)
    if args.count_loop:
        loops[args.count_loop]()[1]()
        return
    reps = {k: (max(5, R // 3) if k.startswith("numpy") else R) for k in loops}
    res = measure(loops, reps)
    load_end = os.getloadavg()

    def us(ns: float) -> str:
        return f"{ns / 1e3:.2f}"

    lines = [
        f"nsb {nsb.__version__}, pinocchio {pin.__version__}, mujoco {mujoco.__version__}, "
        f"numpy {np.__version__}, Python {sys.version.split()[0]}",
        f"load average (1/5/15 min) at start {load_start[0]:.2f}/{load_start[1]:.2f}/"
        f"{load_start[2]:.2f}, at end {load_end[0]:.2f}/{load_end[1]:.2f}/{load_end[2]:.2f}; "
        f"{R} repeats, {len(states)} states/steps per repeat",
        f"Rust side: {rust_note}",
        "",
        "| what | median µs/call (wall) | min µs/call (wall) | median µs/call (CPU) |",
        "|---|---:|---:|---:|",
    ]
    for k, v in res.items():
        lines.append(f"| {k} | {us(v['median'])} | {us(v['min'])} | {us(v['cpu_median'])} |")
    rust_rows = {
        "compute_all_terms": "Rust compute_all_terms (criterion)",
        "step_bypass": "Rust Controller::step bypass (criterion)",
        "step_constant_gain": "Rust Controller::step constant (criterion)",
    }
    for k, label in rust_rows.items():
        if k in rust:
            lines.append(f"| {label} | {us(rust[k])} | | |")
    t = {k: v["median"] for k, v in res.items()}
    c = {k: v["cpu_median"] for k, v in res.items()}

    def ratio(num: str, den: str, fmt: str = ".3f") -> str:
        return f"{t[num] / t[den]:{fmt}} | {c[num] / c[den]:{fmt}}"

    lines += [
        "",
        "| ratio of medians | wall | CPU |",
        "|---|---:|---:|",
        "| nsb all_terms / pin terms (computeAllTerms path) | "
        + ratio("nsb all_terms (Python)", "pin terms (computeAllTerms path)")
        + " |",
        "| nsb all_terms / pin terms (lean path) | " + ratio("nsb all_terms (Python)", "pin terms (lean path)") + " |",
        "| nsb all_terms out= / pin terms (computeAllTerms path) | "
        + ratio("nsb all_terms (Python, out=)", "pin terms (computeAllTerms path)")
        + " |",
    ]
    for variant in nsb.VARIANTS:
        lines.append(
            f"| numpy+pin step / nsb step, {variant} | "
            + ratio(f"numpy+pin step {variant}", f"nsb step {variant} (Python)", ".0f")
            + " |"
        )
        lines.append(
            f"| numpy+pin step / nsb step out=, {variant} | "
            + ratio(f"numpy+pin step {variant}", f"nsb step {variant} (Python, out=)", ".0f")
            + " |"
        )
    lines.append("| nsb step bypass / mj_step | " + ratio("nsb step bypass (Python)", "mujoco mj_step", ".2f") + " |")
    if "Rust compute_all_terms (in-process)" in t:
        lines.append(
            "| nsb all_terms out= (Python) / Rust compute_all_terms, in-process | "
            + ratio("nsb all_terms (Python, out=)", "Rust compute_all_terms (in-process)", ".2f")
            + " |"
        )
        lines.append(
            "| nsb step out= (Python) / Rust step, in-process, bypass | "
            + ratio("nsb step bypass (Python, out=)", "Rust Controller::step bypass (in-process)", ".2f")
            + " |"
        )
    if "compute_all_terms" in rust:
        lines.append(
            f"| nsb all_terms from Python / Rust compute_all_terms (criterion) | "
            f"{t['nsb all_terms (Python)'] / rust['compute_all_terms']:.2f} | |"
        )
    if "step_bypass" in rust:
        lines.append(
            f"| nsb step from Python / Rust step (criterion), bypass | "
            f"{t['nsb step bypass (Python)'] / rust['step_bypass']:.2f} | |"
        )
    print("\n".join(lines))
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "python_ns": res,
                    "rust_ns": rust,
                    "rust_note": rust_note,
                    "load_start": load_start,
                    "load_end": load_end,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
