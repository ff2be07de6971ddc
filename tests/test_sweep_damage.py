"""``nsb sweep``: resuming from a damaged or foreign table, the tank rule, and every point checked
before the first run (issue 27, item 13).

- A last row cut mid-line (what a killed sweep leaves): the rerun drops it, reruns that point
  only, and the table ends with whole rows equal to an uninterrupted sweep's. Cut at several
  places (mid-number, mid-point-JSON, just before the line end, the header itself).
- A table that is not a sweep's (a foreign CSV, random bytes, a damaged middle row, another
  sweep's table, one without the tank rule's column): an error naming the file, before anything
  runs; the file is left as it was.
- The tank rule: a point that sets ``tank_max`` alone gets ``tank_initial = tank_max / 2`` (the
  core's default fill, 10 J of 20 J, read from a fresh controller here), written in the row; a
  fixed or swept ``tank_initial`` wins. The README's random sweep (20 points, ``tank_max`` from
  5 J) passes the up-front check: every point makes a controller.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

import nsb
from nsb import experiment, sweep

BASE = experiment.Config(duration=2.2, compare_books=False, variants=("bypass",))
POINTS = sweep.grid({"nullspace_stiffness": [1.0, 4.0]})


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[dict[str, object]]]:
    """An uninterrupted two-point sweep: its table's bytes and rows."""
    out = tmp_path_factory.mktemp("whole")
    rows = sweep.sweep(POINTS, out, BASE, workers=2)
    return (out / sweep.TABLE).read_bytes(), rows


def _mark_first_row(table: Path) -> str:
    """Writes a mark into the first row (a rerun of that point would lose it); returns its point."""
    with table.open(newline="") as f:
        lines = list(csv.reader(f))
    lines[1][lines[0].index("bypass.tank_end")] = "12345.0"
    with table.open("w", newline="") as f:
        csv.writer(f).writerows(lines)
    return lines[1][lines[0].index("point")]


@pytest.mark.parametrize("keep", [0.5, 0.1, 0.9, -2])
def test_cut_last_row_is_rerun(keep: float, finished: tuple[bytes, list[dict[str, object]]], tmp_path: Path) -> None:
    whole, rows = finished
    table = tmp_path / sweep.TABLE
    table.write_bytes(whole)
    kept_point = _mark_first_row(table)
    marked = table.read_bytes()
    last = marked.rindex(b"\n", 0, len(marked) - 1) + 1  # start of the last row
    cut = last + int((len(marked) - last) * keep) if keep > 0 else len(marked) + keep  # -2: before "\r\n"
    table.write_bytes(marked[:cut])
    # The cut row does not read back (read_table leaves it out).
    assert [r["point"] for r in sweep.read_table(table)] == [kept_point]
    calls: list[tuple[int, int]] = []
    again = sweep.sweep(POINTS, tmp_path, BASE, workers=1, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, 2), (2, 2)]  # one point was done, one ran
    for row, whole_row in zip(again, rows):
        if row["point"] == kept_point:
            assert row["bypass.tank_end"] == 12345.0  # kept, not rerun
        else:
            assert row == whole_row  # the rerun point equals the uninterrupted run
    assert table.read_bytes() == marked  # whole rows only: the cut one replaced


def test_cut_header_starts_a_new_table(finished: tuple[bytes, list[dict[str, object]]], tmp_path: Path) -> None:
    whole, rows = finished
    table = tmp_path / sweep.TABLE
    table.write_bytes(whole[:40])
    assert sweep.sweep(POINTS, tmp_path, BASE, workers=2) == rows
    assert len(sweep.read_table(table)) == 2


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"name,value\r\nx,1\r\n", "no 'point' column"),
        (bytes(range(256)) * 8, "not UTF-8 text"),
        (b'point,a,b\r\n"{}",1\r\n"{}",1,2\r\n', "line 2 has 2 cells, the header 3"),
        (b'point,beta_max\r\n"{""beta_max"": 2.0}",2.0\r\n', "no column for nullspace_stiffness"),
    ],
    ids=["foreign-csv", "random-bytes", "damaged-middle-row", "another-sweep"],
)
def test_foreign_or_damaged_table_is_refused_untouched(content: bytes, message: str, tmp_path: Path) -> None:
    table = tmp_path / sweep.TABLE
    table.write_bytes(content)
    calls: list[tuple[int, int]] = []
    with pytest.raises(sweep.TableError, match=message) as caught:
        sweep.sweep(POINTS, tmp_path, BASE, workers=1, progress=lambda d, t: calls.append((d, t)))
    assert str(table) in str(caught.value) and "choose another --out" in str(caught.value)
    assert calls == [] and table.read_bytes() == content


def test_table_without_the_derived_column_is_refused(tmp_path: Path) -> None:
    """A table written before the tank rule (a tank_max axis, no tank_initial column): its rows
    would not take the new ones; refused before any run."""
    table = tmp_path / sweep.TABLE
    content = b'point,tank_max,bypass.tank_end\r\n"{""tank_max"": 20.0}",20.0,1.0\r\n'
    table.write_bytes(content)
    with pytest.raises(sweep.TableError, match="no column for tank_initial"):
        sweep.sweep(sweep.grid({"tank_max": [20.0, 30.0]}), tmp_path, BASE, workers=1)
    assert table.read_bytes() == content


def _default_fill() -> float:
    params = nsb.Controller(nsb.Robot()).params
    return float(params["tank_initial"]) / float(params["tank_max"])


def test_tank_rule() -> None:
    assert _default_fill() == 0.5  # the paper's 10 J of 20 J
    assert sweep.config_at({"tank_max": 6.0}).params == {"tank_max": 6.0, "tank_initial": 3.0}
    assert sweep.config_at({"tank_max": 6.0, "tank_initial": 1.0}).params["tank_initial"] == 1.0
    fixed = experiment.Config(params={"tank_initial": 2.0})
    assert sweep.config_at({"tank_max": 6.0}, fixed).params == {"tank_initial": 2.0, "tank_max": 6.0}
    assert sweep.derived_params({"beta_max": 2.0}) == {}


def test_readme_random_sweep_passes_the_check() -> None:
    points = sweep.random_points({"tank_max": (5.0, 30.0), "beta_max": (1.2, 3.0)}, 20, seed=1)
    assert sum(p["tank_max"] < 10.0 for p in points) >= 3  # the points that failed before the rule
    sweep.validate_points(points, experiment.Config(compare_books=False))
    # Each point's controllers: a tank half full of its capacity.
    for p in points:
        config = sweep.config_at(p)
        params = nsb.Controller(nsb.Robot(), **config.params).params
        assert params["tank_initial"] == pytest.approx(p["tank_max"] * _default_fill())


def test_tank_max_grid_writes_tank_initial(tmp_path: Path) -> None:
    """``--grid tank_max=5,20`` (failed at its first point before the rule) runs, and its table
    says what each run's tank_initial was."""
    from nsb import cli

    argv = ["sweep", "--grid", "tank_max=5,20", "--duration", "2.2", "--variant", "bypass", "--workers", "2",
            "--out", str(tmp_path), "--quiet", "--no-plots"]  # fmt: skip
    assert cli.main(argv) == 0
    rows = sorted(sweep.read_table(tmp_path / sweep.TABLE), key=lambda r: r["tank_max"])
    assert [(r["tank_max"], r["tank_initial"]) for r in rows] == [(5.0, 2.5), (20.0, 10.0)]
    assert all(r["bypass.tank_end"] <= r["tank_max"] for r in rows)


def test_point_count_limit() -> None:
    from nsb.experiment_config import SWEEP_POINTS_MAX

    with pytest.raises(ValueError, match=f"grid: {10**8} points, more than the limit of {SWEEP_POINTS_MAX}"):
        sweep.grid({name: list(range(100)) for name in "abcd"})
    with pytest.raises(ValueError, match="random: the number of points must be a positive integer"):
        sweep.random_points({"a": (0.0, 1.0)}, -3)
    with pytest.raises(ValueError, match="range a: expected finite low ≤ high"):
        sweep.random_points({"a": (0.0, float("nan"))}, 3)
    with pytest.raises(ValueError, match="workers: expected a positive integer, got -1"):
        sweep.sweep(POINTS, "unused", BASE, workers=-1)
