"""Every bad argument of the command line is one line on stderr and a non-zero status, no
traceback (issue 27, items 13, 14, 16).

- Table-driven: every numeric argument of every subcommand against the classes of bad value
  (negative, zero where a count or length must be positive, NaN, ±inf, overflowing, ``true``,
  huge, not a number): status 2 at parse time, one line that names the argument, nothing run or
  written.
- Values inside ``--param``/``--grid``/``--range``/``--lock`` and inside a guide script (NaN,
  Infinity, ``true``, a bad range), and semantic errors found before any run (a sweep point the
  controller refuses, a grid over the points limit): status 2, one line.
- ``nsb experiment --video`` at a place where it cannot be written: status 1 before the runs.
- ``nsb guide`` without a display, or with one GLFW cannot open: one line that says
  ``--headless`` / ``xvfb-run``, status 1, no log started.
- JSON the commands print is strict (no NaN/Infinity).
- End to end in a subprocess: a runtime failure is one line and status 1; with ``--debug`` the
  traceback.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nsb import cli

POSITIVE = ["-5", "0", "-0", "nan", "inf", "-inf", "1e400", "true", "abc", ""]
"""Bad values of an argument that must be a finite number > 0."""
NON_NEGATIVE = ["-1", "-1e-9", "nan", "inf", "-inf", "1e400", "true", "abc"]
"""Bad values of an argument that must be a finite number ≥ 0."""
COUNT = ["-3", "0", "1.5", "nan", "inf", "true", "abc", "1e3", "10000000000000000000000"]
"""Bad values of a positive whole number (the last over every limit)."""
HUGE_DURATION = ["1e12", "1e300"]
"""Finite but beyond any run the machine can hold."""

EXPERIMENT = ["experiment", "--no-plots", "--quiet"]
SWEEP = ["sweep", "--quiet", "--no-plots", "--grid", "nullspace_stiffness=1"]
GUIDE = ["guide", "--headless"]

CASES: list[tuple[list[str], str, list[str]]] = [
    (EXPERIMENT, "--duration", POSITIVE + HUGE_DURATION),
    (EXPERIMENT, "--side-length", POSITIVE),
    (EXPERIMENT, "--side-time", POSITIVE),
    (EXPERIMENT, "--hand-stiffness", NON_NEGATIVE),
    (EXPERIMENT, "--hand-damping", NON_NEGATIVE),
    (EXPERIMENT, "--hand-rotational-stiffness", NON_NEGATIVE),
    (EXPERIMENT, "--hand-rotational-damping", NON_NEGATIVE),
    (EXPERIMENT, "--q0", ["0,0,0", "nan,0,0,0,0,0,0", "inf,0,0,0,0,0,0", "true,0,0,0,0,0,0", "a"]),
    (EXPERIMENT, "--q-desired", ["0,0,0,0,0,0,0,0", "0,0,0,0,0,0,nan", "-inf,0,0,0,0,0,0"]),
    (
        EXPERIMENT,
        "--param",
        [
            "beta_max=nan",
            "beta_max=inf",
            "beta_max=true",
            "beta_max=NaN",
            "beta_max=Infinity",
            "q_desired=[0,0,0,0,0,0,NaN]",
            "beta_max=[true]",
            "beta_max=",
            "=3",
            "tank_share=bogus",
        ],
    ),  # fmt: skip
    (EXPERIMENT, "--lock", ["j=nan", "j=inf", "j=true", "j", "=1"]),
    (SWEEP, "--random", COUNT),
    (SWEEP, "--workers", COUNT),
    (SWEEP, "--seed", ["-1", "1.5", "nan", "true", "abc"]),
    (SWEEP, "--duration", POSITIVE + HUGE_DURATION),
    (
        SWEEP,
        "--grid",
        [
            "beta_max=nan",
            "beta_max=1,inf",
            "beta_max=true",
            "beta_max=",
            "beta_max",
            "q0=[0,0,0,0,0,0,NaN]",
            "q0=[true,0,0,0,0,0,0]",
        ],
    ),  # fmt: skip
    (
        SWEEP,
        "--range",
        ["beta_max=nan:2", "beta_max=1:inf", "beta_max=3:1", "beta_max=1", "beta_max=true:2", "=1:2"],
    ),  # fmt: skip
    (SWEEP, "--param", ["beta_max=nan", "beta_max=true"]),
    (GUIDE, "--duration", POSITIVE + HUGE_DURATION),
    (["guide"], "--timeout", POSITIVE + HUGE_DURATION),
    (GUIDE, "--param", ["beta_max=Infinity", "beta_max=false"]),
    (["info"], "--lock", ["j=nan", "j=-inf", "j=true"]),
]

PARSE_CASES = [
    pytest.param(command, option, value, id=f"{command[0]} {option} {value!r}")
    for command, option, values in CASES
    for value in values
]


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """``nsb ARGV`` in-process: its status (argparse's exit included) and stderr."""
    try:
        status = cli.main(argv)
    except SystemExit as exit_:
        status = exit_.code if isinstance(exit_.code, int) else 1
    return status, capsys.readouterr().err


def assert_one_line(err: str, *fragments: str) -> None:
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in err, (fragment, err)


@pytest.mark.parametrize(("command", "option", "value"), PARSE_CASES)
def test_bad_argument_is_one_line_and_status_2(
    command: list[str], option: str, value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    argv = [*command, f"{option}={value}"]
    if command[0] in ("experiment", "sweep"):
        argv += ["--out", str(out)]
    if command[0] == "guide":
        argv += ["--log", str(out / "g.mcap")]
    start = time.perf_counter()
    status, err = run(argv, capsys)
    assert status == 2, (status, err)
    assert_one_line(err, f"nsb {command[0]}: error: argument {option}")
    assert time.perf_counter() - start < 5.0  # refused at parse time, nothing ran
    assert not out.exists()


def test_inf_only_where_the_core_takes_it() -> None:
    """``tcp_speed_limit=inf`` means no limit (spec §8.2): let through, for those parameters only;
    NaN and -inf never. The names of ``envelope`` are names, like ``books``."""
    parser = cli._parser()
    for name in ("tcp_speed_limit", "tcp_angular_speed_limit"):
        assert dict(parser.parse_args(["experiment", "--param", f"{name}=inf"]).param) == {name: math.inf}
        assert dict(parser.parse_args(["sweep", "--grid", f"{name}=1,inf"]).grid) == {name: [1.0, math.inf]}
        for bad in ("nan", "-inf"):
            with pytest.raises(SystemExit):
                parser.parse_args(["experiment", "--param", f"{name}={bad}"])
    with pytest.raises(SystemExit):  # any other parameter: refused (and in the table above)
        parser.parse_args(["experiment", "--param", "beta_max=inf"])
    assert dict(parser.parse_args(["experiment", "--param", "envelope=off"]).param) == {"envelope": "off"}
    with pytest.raises(SystemExit):
        parser.parse_args(["experiment", "--param", "envelope=bogus"])


def test_the_limits_are_the_documented_ones() -> None:
    """The bounds the table above runs into are the constants, so the help's numbers hold."""
    from nsb.experiment_config import DURATION_MAX, SWEEP_POINTS_MAX

    parser = cli._parser()
    ok = parser.parse_args(["sweep", "--random", str(SWEEP_POINTS_MAX), "--duration", str(DURATION_MAX)])
    assert ok.random == SWEEP_POINTS_MAX and ok.duration == DURATION_MAX
    with pytest.raises(SystemExit):
        parser.parse_args(["sweep", "--random", str(SWEEP_POINTS_MAX + 1)])
    assert parser.parse_args(["--debug", "info"]).debug and parser.parse_args(["info", "--debug"]).debug
    assert not parser.parse_args(["info"]).debug


def test_huge_grid_is_refused_before_it_is_made(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    values = ",".join(str(v) for v in range(1, 101))
    axes = [arg for name in ("beta_max", "tank_max", "observer_gain", "hand_stiffness") for arg in
            ("--grid", f"{name}={values}")]  # fmt: skip
    start = time.perf_counter()
    status, err = run(["sweep", *axes, "--out", str(tmp_path / "out")], capsys)
    assert status == 2
    assert_one_line(err, "100000000 points", "limit of 100000")
    assert time.perf_counter() - start < 5.0
    assert not (tmp_path / "out").exists()


def test_sweep_point_refused_before_the_first_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A fixed tank_initial of 10 J with tank_max swept down to 5 J: the README's random sweep
    with the tank rule turned off by the --param. Refused before any run, naming the point."""
    out = tmp_path / "out"
    argv = ["sweep", "--random", "20", "--range", "tank_max=5:30", "--range", "beta_max=1.2:3", "--seed", "1",
            "--param", "tank_initial=10", "--out", str(out), "--quiet"]  # fmt: skip
    start = time.perf_counter()
    status, err = run(argv, capsys)
    assert status == 2
    assert_one_line(err, "nsb sweep: point ", "of 20", "tank_initial", "must not exceed tank_max")
    assert time.perf_counter() - start < 10.0
    assert not out.exists()
    # Settings are checked too: a negative hand stiffness, the third point of a grid.
    status, err = run(["sweep", "--grid", "hand_stiffness=100,200,-5", "--out", str(out)], capsys)
    assert status == 2
    assert_one_line(err, "point 3 of 3", "hand_stiffness")
    status, err = run(["sweep", "--grid", "duration=3,1e9", "--out", str(out)], capsys)
    assert status == 2
    assert_one_line(err, "point 2 of 2", "duration: at most 600 s")


@pytest.mark.parametrize(
    ("script", "fragment"),
    [
        ({"duration": math.inf, "pulls": []}, "duration must be a finite number > 0, got inf"),
        ({"duration": math.nan, "pulls": []}, "duration must be a finite number > 0"),
        ({"duration": True, "pulls": []}, "duration must be a finite number > 0, got True"),
        ({"duration": -1, "pulls": []}, "duration must be a finite number > 0, got -1"),
        ({"duration": "3", "pulls": []}, "duration must be a finite number > 0"),
        ([{"time": True, "wrench": [0, 0, 0, 0, 0, 0]}], "pull 0"),
        ([{"time": math.inf, "wrench": [0, 0, 0, 0, 0, 0]}], "pull 0"),
        ([{"time": 0, "wrench": [0, True, 0, 0, 0, 0]}], "pull 0"),
        ([{"time": 0, "wrench": [0, math.nan, 0, 0, 0, 0]}], "pull 0"),
        ({"duration": 0.0001, "pulls": []}, "at least one control step"),
        ({"duration": 1e300, "pulls": []}, "duration over 86400 s"),
    ],
)
def test_bad_guide_script_is_one_line_and_status_2(
    script: object, fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "script.json"
    path.write_text(json.dumps(script))  # NaN and Infinity as Python's json writes them
    status, err = run(["guide", "--headless", "--script", str(path), "--log", str(tmp_path / "g.mcap")], capsys)
    assert status == 2, err
    assert_one_line(err, "nsb guide: ", fragment)


def test_guide_json_is_strict(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "g.mcap"
    assert cli.main(["guide", "--headless", "--duration", "0.05", "--log", str(log)]) == 0
    summary = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))
    assert summary["steps"] == 50 and summary["tank_min"] > 0 and summary["friction"] == "gaz2019"
    assert cli.main(["guide", "--headless", "--duration", "0.05", "--log", str(log), "--no-friction"]) == 0
    assert json.loads(capsys.readouterr().out)["friction"] is None
    assert (
        cli._strict_json({"a": [math.inf, -math.inf, math.nan, 1.5], "b": (2,)})
        == '{"a": [null, null, null, 1.5], "b": [2]}'
    )


def test_guide_without_a_display(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    status, err = run(["guide", "--timeout", "1", "--log", str(tmp_path / "g.mcap")], capsys)
    assert status == 1
    assert_one_line(err, "nsb guide: no display", "--headless", "xvfb-run")
    assert not (tmp_path / "g.mcap").exists()
    # A display that does not answer: GLFW's failure, caught before the viewer (whose thread's
    # failure would end the process with MuJoCo's raw "could not initialize GLFW").
    monkeypatch.setenv("DISPLAY", ":31999")
    status, err = run(["guide", "--timeout", "1", "--log", str(tmp_path / "g.mcap")], capsys)
    assert status == 1
    assert_one_line(err, "nsb guide: cannot open the viewer's window", ":31999", "--headless", "xvfb-run")
    assert not (tmp_path / "g.mcap").exists()


@pytest.mark.parametrize("where", ["/proc/x.mp4", "no_such_folder/x.mp4", "."])
def test_video_place_checked_before_the_runs(
    where: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("imageio_ffmpeg")
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    start = time.perf_counter()
    status, err = run([*EXPERIMENT, "--duration", "2.5", "--video", where, "--out", str(out)], capsys)
    assert status == 1
    assert_one_line(err, f"nsb experiment: --video {where}")
    assert time.perf_counter() - start < 5.0
    assert not (out / "summary.json").exists()  # no run


def _nsb(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "nsb", *args], capture_output=True, text=True, timeout=120, cwd=cwd)


def test_runtime_failure_is_one_line_status_1_and_debug_shows_the_traceback(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "table.csv").write_bytes(bytes(range(256)) * 4)  # not a sweep table
    argv = ["sweep", "--grid", "nullspace_stiffness=1", "--out", str(out), "--quiet", "--no-plots"]
    plain = _nsb(*argv, cwd=tmp_path)
    assert plain.returncode == 1
    assert_one_line(plain.stderr, "not a sweep table (not UTF-8 text)")
    debug = _nsb("--debug", *argv, cwd=tmp_path)
    assert debug.returncode == 1 and "Traceback" in debug.stderr and "TableError" in debug.stderr
    usage = _nsb("sweep", "--workers", "-1", cwd=tmp_path)
    assert usage.returncode == 2
    assert_one_line(usage.stderr, "nsb sweep: error: argument --workers")
