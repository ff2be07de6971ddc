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


def _experiment_alone(tmp_path: Path, hand: float, *params: str) -> dict[str, object]:
    """``nsb experiment`` in its own process, with ``--param`` for each of ``params``; its
    summary.json."""
    out = tmp_path / "alone"
    result = subprocess.run(
        [sys.executable, "-m", "nsb", "experiment", "--duration", str(DURATION), "--hand-stiffness", str(hand),
         *(arg for p in params for arg in ("--param", p)), "--out", str(out), "--no-plots", "--quiet"],
        capture_output=True, text=True, check=False, timeout=600,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


def _assert_row_is(row: dict[str, object], summary: dict[str, object]) -> dict[str, object]:
    """Every figure of ``summary`` (flattened) stands in ``row`` exactly; returns them."""
    expected = sweep.flatten_summary(summary)
    assert expected and set(expected) <= set(row)
    for name, value in expected.items():
        assert row[name] == float(value), name
    return expected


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
    _assert_row_is(row, _experiment_alone(tmp_path, 200.0, "nullspace_stiffness=4.0"))
    for plot in ("heatmap_non_passive_ratio.png", "beta_min_vs_hand_stiffness.png"):
        assert (out / plot).stat().st_size > 1000, plot


def test_named_axis_sweeps_tank_share(tmp_path: Path) -> None:
    """``--grid tank_share=paper,implicit``: an axis of names. The implicit row equals ``nsb
    experiment --param tank_share=implicit`` run alone; the paper row differs from it (a 2 J tank
    and a 1000 N/m hand: at the defaults the two rules' summaries are identical). The named axis
    labels the heatmaps and the line plots' lines, and swept alone gets bar charts. A name the
    core does not know is an argument error before anything runs."""
    out = tmp_path / "sweep"
    tank = ("tank_max=2", "tank_initial=1")
    command = [sys.executable, "-m", "nsb", "sweep", "--duration", str(DURATION), "--grid", "tank_share=paper,implicit",
               "--grid", "hand_stiffness=1000", *(arg for p in tank for arg in ("--param", p)), "--out", str(out),
               "--workers", "2", "--quiet"]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, check=False, timeout=600)
    assert result.returncode == 0, result.stderr
    rows = {r["tank_share"]: r for r in sweep.read_table(out / sweep.TABLE)}  # completion order: by name
    assert set(rows) == {"paper", "implicit"}
    expected = _assert_row_is(rows["implicit"], _experiment_alone(tmp_path, 1000.0, *tank, "tank_share=implicit"))
    assert any(rows["paper"][name] != rows["implicit"][name] for name in expected)
    for plot in ("heatmap_stored_energy_swing.png", "stored_energy_swing_vs_hand_stiffness.png"):
        assert (out / plot).stat().st_size > 1000, plot
    alone = sweep.plot(list(rows.values()), ["tank_share"], tmp_path / "alone_axis")
    assert sorted(alone) == sorted(f"{m.split('.', 1)[1]}_by_tank_share.png" for m in sweep.METRICS)
    assert all(p.stat().st_size > 1000 for p in alone.values())
    bad = subprocess.run([*command[:7], "tank_share=paper,bogus", "--out", str(tmp_path / "bad")],
                         capture_output=True, text=True, check=False, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "tank_share is one of paper, implicit, got 'bogus'" in bad.stderr, bad.stderr
    assert not (tmp_path / "bad").exists()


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
