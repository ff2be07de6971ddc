"""Torques of two builds of the `replay` example compared on the same input sequences.

    python bench/replay_compare.py OLD_REPLAY NEW_REPLAY [--new-args "--code-path portable"]

Build each side with `cargo build --release -p nullspace-bypass --example replay` (e.g. in a `git worktree`
of the older commit). Seven sequences (13,950 + 21,750 steps): a smooth motion, one pushed by a
measured wrench, a jerky random walk with a wrench every third step, a slow walk through the
singular stretched poses, and the reference test's trajectory with its wrench ×1, ×6, ×20 (the
budget empties in 29 % / 60 % / 73 % of the steps). Both variants, the paper's books (the only
ones before issue 19; `--books sampled` with `--new-args`/`--old-args` for newer pairs).

For each sequence: the largest per-step difference relative to max |τ| of the old build, the
number of steps above 1e-12, whether the same steps were refused, and, as the scale of what a
rounding change can do there, the old build against itself with every input `q` nudged by one ulp.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import trajectory  # bench/trajectory.py, beside this script

Q0 = trajectory.Q0


def sequences() -> dict[str, list[np.ndarray]]:
    amp, freq = np.array([1, 0.8, 0.6, 0.5, 0.7, 0.4, 0.9]), np.array([0.5, 0.7, 0.3, 0.9, 0.6, 0.4, 0.8])
    w = 2 * np.pi * freq
    out: dict[str, list[np.ndarray]] = {}
    out["smooth"] = [np.r_[q, dq] for q, dq, _ in trajectory.smooth(1200)]
    pushed = []
    for k in range(3000):
        t = k * 1e-3
        wrench = np.array([30 * np.sin(3 * t), -20 * np.cos(2 * t), 15, 2 * np.sin(5 * t), -1, 3 * np.cos(t)])
        pushed.append(
            np.r_[Q0 + 0.5 * amp * np.sin(w * t), 0.5 * amp * w * np.cos(w * t), wrench * (1 + 3 * (k > 1500))]
        )
    out["pushed"] = pushed
    rng = np.random.default_rng(7)
    lo, hi = np.array([-2.8, -1.7, -2.8, -3.0, -2.8, 0.0, -2.8]), np.array([2.8, 1.7, 2.8, -0.1, 2.8, 3.7, 2.8])
    q, jerky = Q0.copy(), []
    for k in range(2000):
        dq = rng.normal(0, 0.8, 7)
        q = np.clip(q + 1e-3 * dq + rng.normal(0, 2e-3, 7), lo, hi)
        jerky.append(np.r_[q, dq, rng.normal(0, 10, 6)] if k % 3 == 0 else np.r_[q, dq])
    out["jerky"] = jerky
    targets = [np.zeros(7), [0, 0, 0, -0.05, 0, 0, 0], [0.5, 0.3, 0, -1e-9, 0, 1.5, 0], Q0, [0, 0.4, 0, -0.3, 0, 0, 0]]
    q, singular = Q0.copy(), []
    for target in map(np.asarray, targets):
        for _ in range(1500):  # slow enough for the velocity bound (velocity_limit_factor)
            nxt = q + (target - q) * 0.003
            singular.append(np.r_[nxt, (nxt - q) / 1e-3])
            q = nxt
        singular += [np.r_[target, np.zeros(7)]] * 50
        q = target.astype(float)
    out["singular"] = singular
    # tests/test_reference_controller.py's trajectory, with its wrench scaled.
    for scale in (1, 6, 20):
        rows = [np.r_[q, dq, wrench] for q, dq, wrench in trajectory.smooth(4000, scale)]
        out[f"wrench x{scale}"] = rows
    return out


def write(path: Path, rows: list[np.ndarray]) -> None:
    path.write_text("".join(" ".join(repr(float(x)) for x in row) + "\n" for row in rows))


def run(binary: str, inputs: Path, variant: str, extra: list[str]) -> np.ndarray:
    text = subprocess.run(
        [binary, "--variant", variant, *extra], stdin=inputs.open(), capture_output=True, text=True, check=True
    ).stdout
    return np.array(
        [[np.nan] * 7 if line.startswith("error") else [float(x) for x in line.split()] for line in text.splitlines()]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("old")
    parser.add_argument("new")
    parser.add_argument("--old-args", default="")
    parser.add_argument("--new-args", default="")
    args = parser.parse_args()
    rng = np.random.default_rng(1)
    header = ["sequence", "variant", "steps", "max diff / max abs tau", "steps > 1e-12", "same refusals"]
    print("| " + " | ".join([*header, "old vs old, q nudged 1 ulp"]) + " |")
    print("|---|---|---:|---:|---:|---|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for name, rows in sequences().items():
            plain, nudged = Path(tmp, "in.txt"), Path(tmp, "nudged.txt")
            write(plain, rows)
            moved = [row.copy() for row in rows]
            for row in moved:
                row[:7] *= 1 + rng.choice([-1, 1], 7) * 2.0**-52
            write(nudged, moved)
            for variant in ("bypass", "constant"):
                old = run(args.old, plain, variant, shlex.split(args.old_args))
                new = run(args.new, plain, variant, shlex.split(args.new_args))
                self_nudged = run(args.old, nudged, variant, shlex.split(args.old_args))
                scale = np.nanmax(np.abs(old))
                both = np.isfinite(old[:, 0]) & np.isfinite(new[:, 0])
                diff = np.max(np.abs(new[both] - old[both]), axis=1) / scale
                both_n = np.isfinite(old[:, 0]) & np.isfinite(self_nudged[:, 0])
                nudge = np.max(np.abs(self_nudged[both_n] - old[both_n]), axis=1) / scale
                same = bool(np.array_equal(np.isnan(old[:, 0]), np.isnan(new[:, 0])))
                cells = [
                    name,
                    variant,
                    len(rows),
                    f"{diff.max():.2e}",
                    (diff > 1e-12).sum(),
                    same,
                    f"{nudge.max():.2e}",
                ]
                print("| " + " | ".join(map(str, cells)) + " |")


if __name__ == "__main__":
    main()
