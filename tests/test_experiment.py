"""The paper's experiment in simulation (experiment.md): the paper's claim, and the outputs.

One full run of the default experiment (30 s, both controllers, the spec's person and path) is
shared by every test (module fixture). The claim of the paper, as the spec states it: the bypass
shrinks the non-passive energy by an order of magnitude (here ≥ 10×) and the stored-energy swing
several-fold (≥ 5×), while the human's work (< 5 % apart at the end) and the joint error
(curves < 0.01 rad RMSE apart) stay the same; β stays in [0.5, 2] and the tank never empties.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nsb import experiment


@pytest.fixture(scope="module")
def result() -> experiment.Result:
    return experiment.run(experiment.Config())


@pytest.fixture(scope="module")
def written(result: experiment.Result, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return experiment.write(result, tmp_path_factory.mktemp("experiment"))


def _runs(result: experiment.Result) -> tuple[dict, dict, dict]:
    s = result.summary
    return s["runs"]["constant"], s["runs"]["bypass"], s["between"]


def test_bypass_shrinks_non_passive_energy_tenfold(result: experiment.Result) -> None:
    c, b, _ = _runs(result)
    assert c["non_passive_energy"] >= 10 * b["non_passive_energy"], experiment.format_table(result.summary)


def test_bypass_shrinks_stored_energy_swing_fivefold(result: experiment.Result) -> None:
    c, b, _ = _runs(result)
    assert c["stored_energy_swing"] >= 5 * b["stored_energy_swing"], experiment.format_table(result.summary)


def test_human_work_is_the_same(result: experiment.Result) -> None:
    c, b, between = _runs(result)
    assert c["human_work_end"] > 0 and b["human_work_end"] > 0
    assert between["human_work_rel_diff"] < 0.05, experiment.format_table(result.summary)


def test_joint_error_is_the_same(result: experiment.Result) -> None:
    _, _, between = _runs(result)
    assert between["joint_error_rmse"] < 0.01, experiment.format_table(result.summary)


def test_beta_stays_moderate(result: experiment.Result) -> None:
    beta = result.recordings["bypass"]["beta"]
    assert 0.5 <= beta.min() and beta.max() <= 2.0, (beta.min(), beta.max())
    assert np.all(result.recordings["constant"]["beta"] == 1.0)


def test_tank_never_empty(result: experiment.Result) -> None:
    for variant, rec in result.recordings.items():
        assert rec["tank_energy"].min() > 0.0, variant
        assert not np.any(rec["tank_empty"] > 0.5), variant


def test_the_run_is_clean(result: experiment.Result) -> None:
    # No joint limit, singularity or torque limit interfered; the person stayed in charge
    # (the TCP follows the hand to within a few cm).
    for variant, r in result.summary["runs"].items():
        assert r["joint_limit_steps"] == 0, variant
        assert r["singular_steps"] == 0, variant
        assert r["effort_limited_steps"] == 0, variant
        assert r["tcp_path_error_max"] < 0.05, variant


def test_outputs_are_written(result: experiment.Result, written: dict[str, Path]) -> None:
    out = written["summary.txt"].parent
    for name in ("tank", "beta", "stored_energy", "human_work", "joint_error", "path"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert png.stat().st_size > 10_000, name
    text = (out / "summary.txt").read_text()
    assert "non-passive energy" in text and "1.61 → 0.12" in text
    assert (out / "summary.md").read_text().startswith("| figure")
    doc = json.loads((out / "summary.json").read_text())
    assert doc["runs"]["bypass"]["tank_end"] == pytest.approx(result.summary["runs"]["bypass"]["tank_end"])
    assert doc["config"]["hand_stiffness"] == 300.0
    # The raw recordings read back identical.
    for variant in ("constant", "bypass"):
        back = experiment.read_npz(out / f"{variant}.npz")
        rec = result.recordings[variant]
        assert back.columns == rec.columns
        np.testing.assert_array_equal(back.report, rec.report)
        np.testing.assert_array_equal(back.work_h, rec.work_h)
        assert back.meta["variant"] == variant


def test_the_sampled_books_are_passive_in_the_experiment(result: experiment.Result) -> None:
    """Both book modes side by side (summary["books"]): robot + controller energy never exceeds
    the human's work in the sampled mode (to rounding), while the paper's books leak several mJ;
    the figures move by at most a few percent (measured: 1.5 %, the bypass's drawdown)."""
    books = result.summary["books"]
    for variant in experiment.VARIANTS:
        assert books["sampled"][variant]["energy_excess_max"] <= 1e-9, experiment.format_books(books)
        assert books["paper"][variant]["energy_excess_max"] > 1e-3, experiment.format_books(books)
    assert books["max_relative_change"] < 0.05, experiment.format_books(books)
