"""Issue 12 (reliability, second round): one regression test per item, and property tests where
the class is larger than its example (random ``out=`` arrays, random restored states, random
parameters, extreme dynamics inputs). The log-reader items (3, 4, 6, 12, 16, 17) are in
``test_log_damage.py``. ``docs/testing.md`` ("Reliability: issue 12") lists every item and
where it is tested.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import nsb
from nsb import experiment
from nsb.sim import DivergenceError, HexagonPath, Person, Plant, simulate

Q0 = np.array(experiment.Q0)
ROBOT = nsb.Robot()


def stepped(n: int = 20, **params: Any) -> nsb.Controller:
    """A controller after ``n`` steps along a small, smooth motion."""
    c = nsb.Controller(**params)
    for k in range(n):
        c.step(Q0 + 0.001 * k, np.full(7, 0.01))
    return c


# ---- item 1: out= is validated before the step ------------------------------------------


def test_read_only_out_is_refused_before_the_step() -> None:
    c = stepped()
    before = c.state()
    out = np.zeros(7)
    out.flags.writeable = False
    with pytest.raises(nsb.InputError, match="`out`.*read-only"):
        c.step(Q0, np.zeros(7), out=out)
    assert c.state() == before  # on main: step_index 21 against 20
    assert not out.any()


def _out_candidates() -> st.SearchStrategy[Any]:
    dtypes = st.sampled_from([np.float64, np.float32, np.int64, np.complex128, object])
    shapes = st.sampled_from([(7,), (6,), (8,), (7, 1), (1, 7), (), (14,), (0,)])

    @st.composite
    def arrays(draw: Any) -> Any:
        dtype, shape = draw(dtypes), draw(shapes)
        a = np.zeros(shape, dtype=dtype)
        if shape == (14,) and draw(st.booleans()):
            a = a[::2]  # strided, length 7
        if draw(st.booleans()) and a.ndim:
            a = np.asfortranarray(a)
        if draw(st.booleans()):
            a.flags.writeable = False
        return a

    return st.one_of(arrays(), st.sampled_from([[0.0] * 7, (0.0,) * 7, 7, "out", None]))


@settings(max_examples=150, deadline=None)
@given(out=_out_candidates())
def test_any_out_is_used_or_refused_with_the_state_untouched(out: Any) -> None:
    c = stepped(3)
    before = c.state()
    ok = (
        isinstance(out, np.ndarray)
        and out.dtype == np.float64
        and out.shape == (7,)
        and out.flags.c_contiguous
        and out.flags.writeable
    )
    if out is None:
        ok = True
    if ok:
        tau = c.step(Q0, np.zeros(7), out=out)
        assert c.state().step_index == before.step_index + 1
        if out is not None:
            assert tau is out
        twin = stepped(3)
        np.testing.assert_array_equal(tau, twin.step(Q0, np.zeros(7)))
    else:
        snapshot = out.copy() if isinstance(out, np.ndarray) else None
        with pytest.raises((TypeError, nsb.InputError), match="`out`"):
            c.step(Q0, np.zeros(7), out=out)
        assert c.state() == before
        if snapshot is not None:
            np.testing.assert_array_equal(out, snapshot)


def test_report_row_out_is_validated_the_same_way() -> None:
    c = stepped(1)
    row = np.zeros(len(nsb.Report.COLUMNS))
    row.flags.writeable = False
    with pytest.raises(nsb.InputError, match="`out`.*read-only"):
        c.report_row(out=row)


# ---- item 2: logger allocation sizes are bounded ----------------------------------------


def test_logger_queue_capacity_is_bounded(tmp_path: Path) -> None:
    # In a child process: on main this aborts the interpreter ("memory allocation of
    # 704000000000000 bytes failed", rc 134).
    script = textwrap.dedent(
        f"""
        import nsb
        c = nsb.Controller()
        cases = [
            ("queue_capacity", 10**12), ("queue_capacity", 2**64), ("queue_capacity", -1),
            ("queue_capacity", 0), ("chunk_size", 10**19), ("chunk_size", 0),
            ("flush_interval", 0.0), ("start_time_ns", -5),
        ]
        for name, value in cases:
            try:
                nsb.Logger({str(tmp_path / "big.mcap")!r}, c, **{{name: value}})
            except nsb.ParameterError as e:
                assert name in str(e), (name, str(e))
                print("refused", name)
            else:
                raise SystemExit(f"{{name}}={{value}} accepted")
        for name, value in [("queue_capacity", True), ("queue_capacity", 1.5), ("chunk_size", "1")]:
            try:
                nsb.Logger({str(tmp_path / "typed.mcap")!r}, c, **{{name: value}})
            except TypeError as e:
                assert name in str(e), (name, str(e))
                print("refused", name)
            else:
                raise SystemExit(f"{{name}}={{value!r}} accepted")
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.count("refused") == 11


# ---- item 7: restored states are validated against the parameters ----------------------


def test_restore_of_a_fuller_tank_is_refused() -> None:
    big = nsb.Controller(tank_max=1e7, tank_initial=1e6)
    big.step(Q0, np.zeros(7))
    c = stepped()
    before = c.state()
    with pytest.raises(nsb.InputError, match="`state`.*tank_energy.*tank_max"):
        c.restore(big.state())
    assert c.state() == before
    assert c.report.tank_energy <= 20.0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    source_tank=st.floats(0.5, 200.0),
    source_fill=st.floats(0.01, 1.0),
    target_tank=st.floats(0.5, 200.0),
    steps=st.integers(0, 30),
    variant=st.sampled_from(["bypass", "constant"]),
    same=st.booleans(),
)
def test_random_restored_states(
    source_tank: float, source_fill: float, target_tank: float, steps: int, variant: str, same: bool
) -> None:
    """A state from another controller is accepted exactly when that controller has this one's
    configuration (issue 27: here the same tank_max and tank_initial); a fuller tank than this
    one's capacity is refused naming tank_energy, any other naming the configuration. An
    accepted state steps on with the tank never above this controller's capacity."""
    source_params = {"tank_max": source_tank, "tank_initial": source_tank * source_fill}
    source = stepped(steps, variant=variant, **source_params)
    state = source.state()
    target_params = source_params if same else {"tank_max": target_tank, "tank_initial": target_tank / 2}
    target = nsb.Controller(variant=variant, **target_params)
    before = target.state()
    if target_params == source_params:
        target.restore(state)
        assert target.state() == state
        for k in range(10):
            target.step(Q0 + 0.001 * (steps + k), np.full(7, 0.01))
            assert target.report.tank_energy <= target_params["tank_max"]
    else:
        refusal = "tank_energy" if state.tank_energy > target_tank else "another configuration"
        with pytest.raises(nsb.InputError, match=f"`state`.*{refusal}"):
            target.restore(state)
        assert target.state() == before


# ---- item 9: absurd but finite parameters are refused -----------------------------------


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("virtual_mass", 1e-300),
        ("dt", 1.0),
        ("dt", 1e-9),
        ("observer_gain", 1e300),
        ("observer_gain", 5000.0),  # dt·K_O = 5 ≥ 2: the observer diverges
        ("virtual_damping", 1e12),
        ("tank_max", 1e300),
        ("torque_rate_max", 1e300),
        ("beta_max", 1e300),
        ("nullspace_stiffness", [1e-300] * 7),
        ("q_desired", [0, 0, 0, 1e9, 0, 0, 0]),
        ("velocity_limit_factor", 0.5),
        ("manipulability_min", 10.0),
    ],
)
def test_absurd_parameters_are_refused_by_name(name: str, value: Any) -> None:
    with pytest.raises(nsb.ParameterError, match=f"`{name}`"):
        nsb.Controller(**{name: value})


_PARAM_VALUES = st.one_of(
    st.floats(1e-320, 1e308).map(float),
    st.sampled_from([1e-300, 1e-12, 1e-9, 1e-3, 1.0, 1e3, 1e9, 1e12, 1e300]),
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(
        ["virtual_mass", "virtual_damping", "observer_gain", "task_velocity_gain",
         "task_position_gain", "nullspace_stiffness", "nullspace_damping", "tank_max",
         "beta_max", "dt", "torque_rate_max"]
    ),
    value=_PARAM_VALUES,
)  # fmt: skip
def test_accepted_parameters_never_make_a_benign_step_overflow(name: str, value: float) -> None:
    """The class of item 9: a parameter is refused by name, or a benign motion steps without a
    NumericalError (which would blame the inputs)."""
    params: dict[str, Any] = {name: value}
    if name == "tank_max":
        params["tank_initial"] = min(10.0, value)
    try:
        c = nsb.Controller(**params)
    except nsb.ParameterError as e:
        # Named, or (for a bound on a combination: dt·Λ̄⁻¹μ̄, dt·K_O) named in the message.
        assert name in str(e), str(e)
        return
    for k in range(50):
        c.step(Q0 + 0.0005 * k, np.full(7, 0.5), wrench=[5.0, -3.0, 2.0, 0.1, 0.0, 0.2])


# ---- item 10, 11: CLI paths ----------------------------------------------------------------


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    from nsb import cli

    try:
        rc = cli.main(argv)
    except SystemExit as e:  # argparse errors
        rc = int(e.code or 0)
    return rc, capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--duration", "1"], "duration"),
        (["--duration", "-5"], "--duration"),
        (["--duration", "nan"], "--duration"),
        (["--duration", "inf"], "--duration"),
        (["--hand-stiffness", "nan"], "--hand-stiffness"),
        (["--hand-damping", "-1"], "--hand-damping"),
        (["--side-time", "0"], "--side-time"),
        (["--param", "dt=true"], "dt"),
        (["--param", "dt=null"], "dt"),
        (["--param", "dt=1"], "dt"),
        (["--param", "varient=3"], "varient"),
        (["--param", "observer_gain=[1, 2]"], "observer_gain"),
        (["--param", "dt"], "name=value"),
        (["--param", "tank_share=explicit"], "tank_share"),
        (["--param", "books=exact"], "books"),
    ],
)
def test_cli_refuses_bad_arguments_cleanly(
    args: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, err = _cli(["experiment", "--quiet", "--no-plots", "--out", str(tmp_path), *args], capsys)
    assert rc != 0
    assert needle in err and "Traceback" not in err
    assert not list(tmp_path.glob("*.npz"))


def test_cli_passes_a_named_parameter(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--param tank_share=implicit`` (a name, not a number) reaches the controllers: the
    summary's config carries it, and the MCAP logs' parameters too."""
    rc, err = _cli(
        ["experiment", "--quiet", "--no-plots", "--duration", "2.1", "--out", str(tmp_path),
         "--param", "tank_share=implicit", "--param", "books=sampled"],
        capsys,
    )  # fmt: skip
    assert rc == 0, err
    config = json.loads((tmp_path / "summary.json").read_text())["config"]
    assert config["params"]["tank_share"] == "implicit" and config["params"]["books"] == "sampled"
    for log in sorted(tmp_path.glob("*.mcap")):
        assert nsb.read_log(log).params["tank_share"] == "implicit", log


def test_cli_unwritable_out_is_a_clean_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    rc, err = _cli(["experiment", "--quiet", "--duration", "2.1", "--out", str(blocker / "sub")], capsys)
    assert rc == 1 and "--out" in err and "Traceback" not in err


def test_cli_errors_of_other_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n")
    rc, err = _cli(["plot", str(bad), "--out", str(tmp_path)], capsys)
    assert rc == 1 and "bad.mcap" in err
    rc, err = _cli(["info", "--urdf", str(tmp_path / "missing.urdf"), "--tcp", "x"], capsys)
    assert rc == 1 and "missing.urdf" in err


def test_a_diverging_simulation_is_an_error_not_a_result() -> None:
    """Item 11: a stiff hand (1e9 N/m) makes the 1 ms co-simulation diverge; on main the run
    finished with a tank of −7e51 J. It must fail with a DivergenceError (an NsbError)."""
    robot = nsb.Robot()
    plant = Plant()
    path = HexagonPath(robot.tcp_pose(Q0)[0], t_start=0.0)
    person = Person(path, stiffness=1e9, damping=30.0)
    with pytest.raises(DivergenceError, match="diverged") as caught:
        simulate(nsb.Controller(robot), plant, person, duration=0.5, q0=Q0)
    # The run up to the divergence comes with the error: finite, and consistent with its step.
    # (Here the controller refuses |dq| at step 4: the recording holds steps 0–3.)
    rec = caught.value.recording
    assert rec is not None
    assert f"(step {len(rec)})" in str(caught.value)
    assert np.abs(rec.dq_end).max() > 10 * 2.61  # the state that was refused
    assert np.isfinite(rec.q).all() and np.isfinite(rec.tau).all() and np.isfinite(rec.q_end).all()
    np.testing.assert_array_equal(rec.t, np.arange(len(rec)) * plant.dt)


def test_mujoco_reset_is_detected() -> None:
    """MuJoCo resets a plant whose acceleration blows up (warning BADQACC) and carries on from
    its home pose; the plant reports it instead."""
    plant = Plant()
    plant.reset(Q0)
    with pytest.raises(DivergenceError, match="BADQACC|BADQVEL|BADQPOS"):
        for _ in range(3):
            plant.step(np.full(7, 1e30))


def test_person_refuses_a_nan_hand() -> None:
    with pytest.raises(ValueError, match="stiffness"):
        Person(HexagonPath(np.zeros(3)), stiffness=float("nan"))


# ---- item 12: results are written atomically ---------------------------------------------


def test_an_interrupted_npz_write_leaves_the_previous_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rec = simulate(nsb.Controller(), Plant(), None, duration=0.05, q0=Q0)
    path = experiment.write_npz(rec, tmp_path / "constant")
    real = np.savez_compressed

    def interrupted(file: Any, *args: Any, **kwargs: Any) -> None:
        target = open(file, "wb") if isinstance(file, (str, Path)) else file
        target.write(b"PK\x03\x04 half a zip")
        target.flush()
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", interrupted)
    with pytest.raises(KeyboardInterrupt):
        experiment.write_npz(rec, tmp_path / "constant")
    monkeypatch.setattr(np, "savez_compressed", real)
    back = experiment.read_npz(path)
    np.testing.assert_array_equal(back.q, rec.q)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["constant.npz"]


# ---- item 13: no dynamics call returns NaN -------------------------------------------------


def test_rnea_with_extreme_acceleration_raises() -> None:
    with pytest.raises(nsb.NumericalError, match="rnea"):
        ROBOT.rnea(Q0, np.zeros(7), np.full(7, 1e308))


_EXTREME = st.floats(-1e308, 1e308, allow_nan=False, allow_infinity=False) | st.sampled_from(
    [0.0, 1.0, -1.0, 1e154, -1e154, 1e200, 1e300, 1e308, 5e-324]
)
_VEC = st.lists(_EXTREME, min_size=7, max_size=7).map(np.array)


@settings(max_examples=200, deadline=None)
@given(q=_VEC, dq=_VEC, ddq=_VEC, method=st.sampled_from(
    ["mass_matrix", "coriolis", "gravity", "jacobian", "jacobian_dot", "tcp_pose", "rnea", "all_terms"]
))  # fmt: skip
def test_no_dynamics_call_returns_a_non_finite_value(
    q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, method: str
) -> None:
    args = {"mass_matrix": (q,), "gravity": (q,), "jacobian": (q,), "tcp_pose": (q,),
            "coriolis": (q, dq), "jacobian_dot": (q, dq), "all_terms": (q, dq),
            "rnea": (q, dq, ddq)}[method]  # fmt: skip
    try:
        result = getattr(ROBOT, method)(*args)
    except nsb.NumericalError:
        return
    parts = result if isinstance(result, tuple) else (result,)
    for part in parts:
        assert np.all(np.isfinite(part)), method


# ---- item 15: threads -----------------------------------------------------------------------


class SlowVector:
    """A joint vector whose conversion releases the GIL (as a device read might)."""

    def __init__(self, values: np.ndarray) -> None:
        self.values = values

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        time.sleep(0.0005)
        return np.asarray(self.values, dtype=dtype)


def test_one_controller_stepped_from_several_threads() -> None:
    """On main: ``RuntimeError: Already borrowed`` (not an NsbError). Each call must be atomic."""
    c = nsb.Controller()
    c.reset(Q0)
    errors: list[BaseException] = []
    calls = 25

    def worker() -> None:
        try:
            for _ in range(calls):
                c.step(SlowVector(Q0), SlowVector(np.zeros(7)))
                _ = c.report.tank_energy
                c.state()
        except BaseException as e:  # noqa: BLE001 - collected and asserted below
            errors.append(e)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors, errors[:3]
    assert c.state().step_index == 4 * calls


def test_controllers_on_two_threads_match_sequential_runs() -> None:
    rng = np.random.default_rng(12)
    inputs = [(Q0 + rng.normal(scale=0.01, size=7), rng.normal(scale=0.1, size=7)) for _ in range(300)]

    def run(variant: str, out: list[np.ndarray]) -> None:
        c = nsb.Controller(variant=variant)
        out.extend(c.step(q, dq).copy() for q, dq in inputs)

    sequential: dict[str, list[np.ndarray]] = {"bypass": [], "constant": []}
    for v in sequential:
        run(v, sequential[v])
    parallel: dict[str, list[np.ndarray]] = {"bypass": [], "constant": []}
    threads = [threading.Thread(target=run, args=(v, parallel[v])) for v in parallel]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    for v in parallel:
        np.testing.assert_array_equal(np.array(parallel[v]), np.array(sequential[v]))


# ---- item 16: messages ------------------------------------------------------------------------


def test_misspelt_parameter_is_named_as_unknown() -> None:
    with pytest.raises(nsb.ParameterError, match="`varient`.*unknown parameter"):
        nsb.Controller(varient="constant")


def test_not_a_robot_urdf_is_named() -> None:
    with pytest.raises(nsb.UrdfError, match="root element is <notarobot>"):
        nsb.Robot.from_urdf_string("<notarobot/>", "tcp")
    with pytest.raises(nsb.UrdfError, match="root element is <html>"):
        nsb.Robot.from_urdf_string('<?xml version="1.0"?>\n<!-- x -->\n<html></html>', "tcp")


def test_logger_extra_of_the_wrong_type_names_the_argument(tmp_path: Path) -> None:
    c = nsb.Controller()
    with pytest.raises(TypeError, match='`extra`.*"a".*int'):
        nsb.Logger(tmp_path / "x.mcap", c, {"a": 1})  # type: ignore[dict-item]
    with pytest.raises(TypeError, match="`extra`"):
        nsb.Logger(tmp_path / "x.mcap", c, ["a"])  # type: ignore[arg-type]


def test_disk_full_is_said_in_words() -> None:
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    with pytest.raises(nsb.LogError, match="disk is full"):
        nsb.Logger("/dev/full", nsb.Controller())


def test_file_too_large_is_said_in_words(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import resource, signal
        import numpy as np
        import nsb
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
        c = nsb.Controller()
        q = np.array({list(experiment.Q0)!r})
        log = nsb.Logger({str(tmp_path / "big.mcap")!r}, c, chunk_size=4096)
        for k in range(2000):
            c.step(q, np.zeros(7))
            log.push(c, q, np.zeros(7), block=True)
        try:
            log.finish()
        except nsb.LogError as e:
            print(e)
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "file is too large (EFBIG" in done.stdout, done.stdout


# ---- item 18: velocity policy and joint-limit flag ---------------------------------------


def test_a_velocity_spike_is_refused_and_leaves_the_state() -> None:
    c = stepped()
    before = c.state()
    dq = np.zeros(7)
    dq[3] = 1000.0
    with pytest.raises(nsb.InputError, match=r"`dq`\[3\].*velocity_limit_factor"):
        c.step(Q0, dq)
    assert c.state() == before
    # The limit is k × the URDF velocity limit, k = velocity_limit_factor (default 10).
    k = c.params["velocity_limit_factor"]
    assert k == 10.0
    limit = ROBOT.velocity_limits[3]
    dq[3] = 0.99 * k * limit
    c.step(Q0, dq)
    dq[3] = 1.01 * k * limit
    with pytest.raises(nsb.InputError, match=r"`dq`\[3\]"):
        c.step(Q0, dq)
    loose = nsb.Controller(velocity_limit_factor=1e3)
    dq[3] = 1000.0
    loose.step(Q0, dq)
    assert loose.params["velocity_limit_factor"] == 1e3


def test_q_beyond_the_limits_is_flagged() -> None:
    c = nsb.Controller()
    c.step(Q0, np.zeros(7))
    assert not c.report.beyond_joint_limits
    q = Q0.copy()
    q[0] = ROBOT.upper_limits[0] + 1e6
    c.step(q, np.zeros(7))
    assert c.report.beyond_joint_limits
    assert "beyond_joint_limits" in nsb.Report.COLUMNS
    assert json.loads(json.dumps(c.report.as_dict()["beyond_joint_limits"])) is True
