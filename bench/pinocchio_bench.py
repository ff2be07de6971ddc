"""nsb vs Pinocchio (and MuJoCo, for scale), from Python, in one process on the same states.

    .venv/bin/python bench/pinocchio_bench.py [--repeats 21] [--rust run|read|skip] [--json out.json]

Measures, each as the median over ``--repeats`` repeats of a ``time.perf_counter_ns`` loop over
many calls (per-call time = loop time / calls):

1. nsb: ``Robot.all_terms(q, dq)`` (one call returning M, C, g, J, dJ) on random states, and
   ``Controller.step(q, dq)`` (and with ``out=``) along a smooth trajectory, both variants;
   plus the Rust-side criterion medians of ``compute_all_terms`` and ``Controller::step``
   (``--rust run``: runs ``cargo bench -p nsb-core --bench dynamics --bench controller --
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

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
from reference_controller import ReferenceController  # noqa: E402

DT = 1e-3


def per_call_ns(loop: Callable[[], int | tuple[int, int]], repeats: int) -> tuple[float, float]:
    """Runs ``loop`` ``repeats`` times after one warm-up; returns (median, min) of the per-call
    time in ns. ``loop`` makes some calls and returns how many, or ``(calls, ns)`` when it
    times itself (to leave a setup out of the timed region)."""
    loop()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        got = loop()
        elapsed = time.perf_counter_ns() - t0
        if isinstance(got, tuple):
            n, elapsed = got
        else:
            n = got
        samples.append(elapsed / n)
    return statistics.median(samples), min(samples)


def random_states(robot: nsb.Robot, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    lo, hi, v = robot.lower_limits, robot.upper_limits, robot.velocity_limits
    return [(rng.uniform(lo, hi), rng.uniform(-v, v)) for _ in range(n)]


def trajectory(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The smooth joint trajectory of tests/test_reference_controller.py."""
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    amp = 0.3 * np.array([1.0, 0.8, 0.6, 0.5, 0.7, 0.4, 0.9])
    omega = 2 * np.pi * np.array([0.5, 0.7, 0.3, 0.9, 0.6, 0.4, 0.8])
    return [
        (q0 + amp * np.sin(omega * k * DT), amp * omega * np.cos(omega * k * DT))
        for k in range(n)
    ]


def mujoco_panda() -> tuple[Any, Any]:
    spec = mujoco.MjSpec.from_file(str(nsb.PANDA_URDF))
    spec.compiler.fusestatic = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.balanceinertia = False
    spec.compiler.boundmass = 0.0
    spec.compiler.boundinertia = 0.0
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.timestep = DT
    site = spec.body(nsb.PANDA_TCP).add_site()
    site.name = "nsb_tcp"
    model = spec.compile()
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
        cmd = ["cargo", "bench", "-p", "nsb-core", "--bench", "dynamics", "--bench",
               "controller", "--", "--warm-up-time", "1", "--measurement-time", "3"]
        subprocess.run(cmd, cwd=REPO, check=True, stdout=subprocess.DEVNULL)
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
    args = ap.parse_args()
    R = args.repeats

    rust, rust_note = rust_medians(args.rust)
    load_start = os.getloadavg()

    robot = nsb.Robot()
    states = random_states(robot, args.states)
    traj = trajectory(args.states)

    # Pinocchio model (same URDF, TCP frame).
    pmodel = pin.buildModelFromUrdf(str(nsb.PANDA_URDF))
    pdata = pmodel.createData()
    fid = pmodel.getFrameId(nsb.PANDA_TCP)
    LWA = pin.LOCAL_WORLD_ALIGNED

    def nsb_terms() -> int:
        f = robot.all_terms
        for q, dq in states:
            f(q, dq)
        return len(states)

    def pin_terms() -> int:
        for q, dq in states:
            pin.computeAllTerms(pmodel, pdata, q, dq)
            C = pin.computeCoriolisMatrix(pmodel, pdata, q, dq)
            pin.computeJointJacobiansTimeVariation(pmodel, pdata, q, dq)
            M, g = pdata.M, pdata.g
            J = pin.getFrameJacobian(pmodel, pdata, fid, LWA)
            dJ = pin.getFrameJacobianTimeVariation(pmodel, pdata, fid, LWA)
        del C, M, g, J, dJ
        return len(states)

    def pin_terms_lean() -> int:
        for q, dq in states:
            M = pin.crba(pmodel, pdata, q)
            C = pin.computeCoriolisMatrix(pmodel, pdata, q, dq)
            g = pin.computeGeneralizedGravity(pmodel, pdata, q)
            pin.computeJointJacobiansTimeVariation(pmodel, pdata, q, dq)
            J = pin.getFrameJacobian(pmodel, pdata, fid, LWA)
            dJ = pin.getFrameJacobianTimeVariation(pmodel, pdata, fid, LWA)
        del C, M, g, J, dJ
        return len(states)

    # Sanity: both sides compute the same terms on these states.
    for q, dq in states[:20]:
        ours = robot.all_terms(q, dq)
        pin.computeAllTerms(pmodel, pdata, q, dq)
        C = pin.computeCoriolisMatrix(pmodel, pdata, q, dq)
        pin.computeJointJacobiansTimeVariation(pmodel, pdata, q, dq)
        M = np.triu(pdata.M) + np.triu(pdata.M, 1).T
        theirs = (M, C, pdata.g, pin.getFrameJacobian(pmodel, pdata, fid, LWA),
                  pin.getFrameJacobianTimeVariation(pmodel, pdata, fid, LWA))
        for a, b in zip(ours, theirs):
            assert np.allclose(a, b, rtol=1e-9, atol=1e-9)

    def controller_loop(make: Callable[[], Any], inputs: list[Any],
                        use_out: bool = False) -> Callable[[], tuple[int, int]]:
        """A new controller per repeat (built outside the timed region), so that every repeat
        sees the same inputs and edge rules."""
        out = np.empty(7)

        def loop() -> tuple[int, int]:
            step = make().step
            if use_out:
                t0 = time.perf_counter_ns()
                for q, dq in inputs:
                    step(q, dq, None, out)
            else:
                t0 = time.perf_counter_ns()
                for q, dq in inputs:
                    step(q, dq)
            return len(inputs), time.perf_counter_ns() - t0

        return loop

    ref_traj = traj[: max(50, len(traj) // 5)]  # the reference step is slow

    mj_model, mj_data = mujoco_panda()
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    n_mj = 2000

    def mj_loop() -> int:
        mj_data.qpos[:] = q0
        mj_data.qvel[:] = 0.0
        mujoco.mj_forward(mj_model, mj_data)
        step = mujoco.mj_step
        for _ in range(n_mj):
            step(mj_model, mj_data)
        return n_mj

    res: dict[str, tuple[float, float]] = {}
    res["nsb all_terms (Python)"] = per_call_ns(nsb_terms, R)
    res["pin terms (computeAllTerms path)"] = per_call_ns(pin_terms, R)
    res["pin terms (lean path)"] = per_call_ns(pin_terms_lean, R)
    for variant in ("bypass", "constant"):
        def make(v: str = variant) -> Any:
            return nsb.Controller(variant=v)

        def make_ref(v: str = variant) -> Any:
            return ReferenceController(variant=v)

        res[f"nsb step {variant} (Python)"] = per_call_ns(controller_loop(make, traj), R)
        res[f"nsb step {variant} (Python, out=)"] = per_call_ns(
            controller_loop(make, traj, use_out=True), R
        )
        res[f"numpy+pin step {variant}"] = per_call_ns(
            controller_loop(make_ref, ref_traj), max(5, R // 3)
        )
    res["mujoco mj_step"] = per_call_ns(mj_loop, R)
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
        "| what | median µs/call | min µs/call |",
        "|---|---:|---:|",
    ]
    for k, (med, mn) in res.items():
        lines.append(f"| {k} | {us(med)} | {us(mn)} |")
    rust_rows = {
        "compute_all_terms": "Rust compute_all_terms (criterion)",
        "step_bypass": "Rust Controller::step bypass (criterion)",
        "step_constant_gain": "Rust Controller::step constant (criterion)",
    }
    for k, label in rust_rows.items():
        if k in rust:
            lines.append(f"| {label} | {us(rust[k])} | |")
    t = {k: v[0] for k, v in res.items()}
    lines += [
        "",
        "| ratio (medians) | value |",
        "|---|---:|",
        f"| nsb all_terms / pin terms (computeAllTerms path) | "
        f"{t['nsb all_terms (Python)'] / t['pin terms (computeAllTerms path)']:.3f} |",
        f"| nsb all_terms / pin terms (lean path) | "
        f"{t['nsb all_terms (Python)'] / t['pin terms (lean path)']:.3f} |",
    ]
    for variant in ("bypass", "constant"):
        a = t[f"numpy+pin step {variant}"]
        lines.append(
            f"| numpy+pin step / nsb step, {variant} | {a / t[f'nsb step {variant} (Python)']:.1f}× |"
        )
        lines.append(
            f"| numpy+pin step / nsb step out=, {variant} | "
            f"{a / t[f'nsb step {variant} (Python, out=)']:.1f}× |"
        )
    if "compute_all_terms" in rust:
        lines.append(
            f"| nsb all_terms Python / Rust (binding overhead) | "
            f"{t['nsb all_terms (Python)'] / rust['compute_all_terms']:.2f} |"
        )
    if "step_bypass" in rust:
        lines.append(
            f"| nsb step Python / Rust, bypass | "
            f"{t['nsb step bypass (Python)'] / rust['step_bypass']:.2f} |"
        )
    lines.append(f"| nsb step bypass / mj_step | {t['nsb step bypass (Python)'] / t['mujoco mj_step']:.2f} |")
    print("\n".join(lines))
    if args.json:
        args.json.write_text(json.dumps(
            {"python_ns": {k: {"median": v[0], "min": v[1]} for k, v in res.items()},
             "rust_ns": rust, "rust_note": rust_note,
             "load_start": load_start, "load_end": load_end}, indent=2))


if __name__ == "__main__":
    main()
