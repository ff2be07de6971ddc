"""``nsb sweep`` / ``nsb.sweep``: a sweep's row equals ``nsb experiment`` run alone at the same
point (the oracle: the experiment command's own summary.json, a separate process), and a rerun
skips the finished rows. Runs are 3 s long to keep the suite short."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from nsb import experiment, sweep

DURATION = 3.0


def _experiment_alone(tmp_path: Path, stiffness: float, hand: float) -> dict[str, object]:
    out = tmp_path / "alone"
    result = subprocess.run(
        [sys.executable, "-m", "nsb", "experiment", "--duration", str(DURATION), "--hand-stiffness", str(hand),
         "--param", f"nullspace_stiffness={stiffness}", "--out", str(out), "--no-plots", "--quiet"],
        capture_output=True, text=True, check=False, timeout=600,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


def test_sweep_row_matches_experiment_alone(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    result = subprocess.run(
        [sys.executable, "-m", "nsb", "sweep", "--duration", str(DURATION), "--grid", "nullspace_stiffness=4",
         "--grid", "hand_stiffness=200,300", "--out", str(out), "--workers", "2", "--quiet"],
        capture_output=True, text=True, check=False, timeout=600,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    rows = sweep.read_table(out / sweep.TABLE)
    by_stiffness = sorted(rows, key=lambda r: r["hand_stiffness"])
    assert [(r["nullspace_stiffness"], r["hand_stiffness"]) for r in by_stiffness] == [(4.0, 200.0), (4.0, 300.0)]
    row = next(r for r in rows if r["hand_stiffness"] == 200.0)
    expected = sweep.flatten_summary(_experiment_alone(tmp_path, 4.0, 200.0))
    assert expected and set(expected) <= set(row)
    for name, value in expected.items():
        assert row[name] == float(value), name
    for plot in ("heatmap_non_passive_ratio.png", "beta_min_vs_hand_stiffness.png"):
        assert (out / plot).stat().st_size > 1000, plot


def test_resume_skips_finished_rows(tmp_path: Path) -> None:
    base = experiment.Config(duration=DURATION, compare_books=False, variants=("bypass",))
    first = sweep.grid({"nullspace_stiffness": [1.0, 4.0]})
    rows = sweep.sweep(first, tmp_path, base, workers=2)
    assert [r["nullspace_stiffness"] for r in rows] == [1.0, 4.0]
    # Mark the finished rows: if a rerun recomputed them, the mark would be gone.
    table = tmp_path / sweep.TABLE
    with table.open(newline="") as f:
        lines = list(csv.DictReader(f))
    for line in lines:
        line["bypass.tank_end"] = "12345.0"
    with table.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(lines[0]))
        writer.writeheader()
        writer.writerows(lines)
    calls: list[tuple[int, int]] = []
    more = sweep.grid({"nullspace_stiffness": [1.0, 2.0, 4.0]})
    rows = sweep.sweep(more, tmp_path, base, workers=2, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(2, 3), (3, 3)]
    assert [r["nullspace_stiffness"] for r in rows] == [1.0, 2.0, 4.0]
    assert [r["bypass.tank_end"] for r in rows] == [12345.0, pytest.approx(rows[1]["bypass.tank_end"]), 12345.0]
    assert rows[1]["bypass.tank_end"] != 12345.0
    assert len(sweep.read_table(table)) == 3
    # Nothing left to do: no run, no new row.
    calls.clear()
    sweep.sweep(more, tmp_path, base, workers=2, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(3, 3)] and len(sweep.read_table(table)) == 3


def test_points() -> None:
    points = sweep.grid({"a": [1, 2], "b": [3, 4, 5]})
    assert len(points) == 6 and points[1] == {"a": 1, "b": 4}
    sample = sweep.random_points({"tank_max": (10.0, 20.0)}, 5, seed=3)
    assert sample == sweep.random_points({"tank_max": (10.0, 20.0)}, 5, seed=3)
    assert all(10.0 <= p["tank_max"] <= 20.0 for p in sample)
    config = sweep.config_at({"hand_stiffness": 50.0, "beta_max": 2.0, "q0": [0, 0, 0, -1, 0, 1, 0]})
    assert config.hand_stiffness == 50.0 and config.params == {"beta_max": 2.0}
    assert config.q0 == (0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0)
