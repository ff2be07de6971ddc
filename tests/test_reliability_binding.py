"""Issue 27 (reliability, third round), the binding's items: each failure as a test of its
class. URDF bounds (item 3), huge batches (4) and thread counts (5), ints of any size for float
parameters (10), ``PerMember`` errors naming the member (11), one ``InputError`` for every bad
``out=`` (12), and bools refused where a number is expected, ``locked`` values named and DOCTYPE
internal subsets (16). Whatever could kill the interpreter on a regression (a stack overflow, an
aborting allocation) runs in a child process.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import nsb

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
ROBOT = nsb.Robot()

# The documented bounds (Robot.from_urdf, ControllerBatch).
MAX_URDF_DEPTH = 100
MAX_URDF_BYTES = 16 * 2**20
MAX_MEMBERS = 2**20
MAX_THREADS = 256


def _child(script: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script)], capture_output=True, text=True, timeout=timeout
    )


# ---- item 3: URDF depth and size, on every entry point ---------------------------------------


PANDA_TEXT = Path(nsb.PANDA_URDF).read_text()
_FIXED_FINGER = '<joint name="panda_finger_joint1" type="fixed">'
assert PANDA_TEXT.count(_FIXED_FINGER) == 1
# The Panda with a movable finger (prismatic, 0 to 4 cm, as Franka's own URDF has it), to lock.
_MOVABLE_FINGER = (
    '<joint name="panda_finger_joint1" type="prismatic">'
    '<axis xyz="0 1 0"/><limit effort="20" lower="0.0" upper="0.04" velocity="0.2"/>'
)
MOVABLE_FINGER = PANDA_TEXT.replace(_FIXED_FINGER, _MOVABLE_FINGER)
FINGER = "panda_finger_joint1"


def _nested(levels: int, text: str = PANDA_TEXT) -> str:
    """The Panda with ``levels`` nested unknown elements right under ``<robot>`` (depth 1): the
    document nests ``levels + 1`` deep."""
    anchor = '<robot name="panda">'
    assert text.count(anchor) == 1
    return text.replace(anchor, anchor + "<x>" * levels + "</x>" * levels)


def _loaders(tmp_path: Path) -> dict[str, Callable[[str], nsb.Robot]]:
    def from_file(text: str) -> nsb.Robot:
        path = tmp_path / "robot.urdf"
        path.write_text(text)
        return nsb.Robot.from_urdf(path, nsb.PANDA_TCP)

    def from_string(text: str) -> nsb.Robot:
        return nsb.Robot.from_urdf_string(text, nsb.PANDA_TCP)

    def from_file_locked(text: str) -> nsb.Robot:
        path = tmp_path / "locked.urdf"
        path.write_text(text.replace(_FIXED_FINGER, _MOVABLE_FINGER))
        robot = nsb.Robot.from_urdf(str(path), nsb.PANDA_TCP, locked={FINGER: 0.0}, base="panda_link0")
        assert robot.locked_joints == {FINGER: 0.0}
        return robot

    return {"file": from_file, "string": from_string, "file, locked": from_file_locked}


@pytest.mark.parametrize("entry", ["file", "string", "file, locked"])
def test_nesting_at_just_below_and_beyond_the_bound(entry: str, tmp_path: Path) -> None:
    load = _loaders(tmp_path)[entry]
    reference = ROBOT.mass_matrix(Q0)
    for depth in (MAX_URDF_DEPTH - 1, MAX_URDF_DEPTH):
        robot = load(_nested(depth - 1))
        np.testing.assert_array_equal(robot.mass_matrix(Q0), reference)
    for depth in (MAX_URDF_DEPTH + 1, 2 * MAX_URDF_DEPTH, 5000):
        with pytest.raises(nsb.UrdfError, match=f"more than {MAX_URDF_DEPTH} deep"):
            load(_nested(depth - 1))


@settings(max_examples=60, deadline=None)
@given(
    branches=st.lists(st.integers(0, 2 * MAX_URDF_DEPTH), min_size=1, max_size=4),
    between=st.sampled_from(["", "<!-- <x><x> -->", "<![CDATA[<x>]]>", " text "]),
)
def test_random_nestings_load_exactly_within_the_bound(branches: list[int], between: str) -> None:
    """Chains of unknown elements under ``<robot>``, of random lengths, with comments, CDATA or
    text between the levels (which never nest): the document nests ``1 + max(branches)`` deep
    by construction, and loads exactly when that is within the bound."""
    chains = "".join(f"<x>{between}" * d + "</x>" * d for d in branches)
    text = PANDA_TEXT.replace('<robot name="panda">', '<robot name="panda">' + chains, 1)
    if 1 + max(branches) <= MAX_URDF_DEPTH:
        assert nsb.Robot.from_urdf_string(text, nsb.PANDA_TCP).name == "panda"
    else:
        with pytest.raises(nsb.UrdfError, match="MAX_URDF_DEPTH"):
            nsb.Robot.from_urdf_string(text, nsb.PANDA_TCP)


def test_the_issue_input_is_an_error_not_a_crash(tmp_path: Path) -> None:
    """On main: SIGSEGV at 30,000 levels (40,000 is the issue's 1 MB file). In a child process,
    on every entry point and through a batch over the loaded robot."""
    path = tmp_path / "deep.urdf"
    path.write_text(_nested(40_000))
    done = _child(
        f"""
        import nsb
        from pathlib import Path
        text = Path({str(path)!r}).read_text()
        for load in (
            lambda: nsb.Robot.from_urdf({str(path)!r}, nsb.PANDA_TCP),
            lambda: nsb.Robot.from_urdf_string(text, nsb.PANDA_TCP),
            lambda: nsb.ControllerBatch(nsb.Robot.from_urdf_string(text, nsb.PANDA_TCP), n=2),
            lambda: nsb.Robot.from_urdf_string('<robot name="r">' + "<x>" * 120_000, "tcp"),
        ):
            try:
                load()
            except nsb.UrdfError as e:
                assert "MAX_URDF_DEPTH" in str(e), str(e)
                print("refused")
        """
    )
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert done.stdout.split() == ["refused"] * 4


@pytest.mark.parametrize("entry", ["file", "string"])
def test_size_at_and_beyond_the_bound(entry: str, tmp_path: Path) -> None:
    load = _loaders(tmp_path)[entry]
    text = Path(nsb.PANDA_URDF).read_text()
    assert text.isascii()

    def padded(size: int) -> str:
        return text + "<!--" + " " * (size - len(text) - 7) + "-->"

    assert load(padded(MAX_URDF_BYTES)).name == "panda"
    with pytest.raises(nsb.UrdfError, match="MAX_URDF_BYTES"):
        load(padded(MAX_URDF_BYTES + 1))


def test_a_file_is_read_no_further_than_the_bound() -> None:
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero")
    started = time.monotonic()
    with pytest.raises(nsb.UrdfError, match="MAX_URDF_BYTES"):
        nsb.Robot.from_urdf("/dev/zero", nsb.PANDA_TCP)
    assert time.monotonic() - started < 30


# ---- item 16: DOCTYPE internal subsets -------------------------------------------------------


@pytest.mark.parametrize(
    "doctype",
    [
        "<!DOCTYPE robot [ <!ELEMENT robot ANY> ]>",
        '<!DOCTYPE robot [ <!ENTITY e "x"> ]>',
        '<!DOCTYPE robot SYSTEM "r.dtd" [ <!ENTITY e SYSTEM "file:///etc/hostname"> ]>',
    ],
)
@pytest.mark.parametrize("entry", ["file", "string"])
def test_doctype_internal_subset_is_refused_by_name(doctype: str, entry: str, tmp_path: Path) -> None:
    text = Path(nsb.PANDA_URDF).read_text().replace("<robot ", doctype + "\n<robot ", 1)
    with pytest.raises(nsb.UrdfError, match="internal subset"):
        _loaders(tmp_path)[entry](text)
    # Without the subset the same document loads, its external identifier never read.
    plain = doctype.split("[")[0].rstrip() + ">"
    _loaders(tmp_path)[entry](text.replace(doctype, plain.replace('"r.dtd"', '"/nonexistent/r.dtd"')))


# ---- items 4, 5: batch size and threads ----------------------------------------------------


def test_a_huge_batch_is_refused_under_an_address_space_limit() -> None:
    """On main ``ControllerBatch(n=10**6)`` under a 4 GB limit aborted (SIGABRT, a 5.5 GB
    allocation). Every size that does not fit is a ParameterError naming ``n``, the process
    lives on, and a batch that fits still steps."""
    done = _child(
        f"""
        import resource
        import numpy as np
        import nsb
        resource.setrlimit(resource.RLIMIT_AS, (4 * 2**30, 4 * 2**30))
        for kwargs in (
            dict(n=10**6),
            dict(n={MAX_MEMBERS}),
            dict(n=10**6, tank_max=30.0),
            dict(n=10**6, threads=2, beta_max=nsb.PerMember([1.5] * 10**6)),
            dict(n={MAX_MEMBERS + 1}),
            dict(n=10**30),
        ):
            try:
                nsb.ControllerBatch(**kwargs)
            except nsb.ParameterError as e:
                assert "`n`" in str(e), str(e)
                print("refused")
        batch = nsb.ControllerBatch(n=1000, threads=2)
        print(batch.step(np.zeros((1000, 7)), np.zeros((1000, 7))).shape)
        """,
        timeout=300,
    )
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert done.stdout.split() == ["refused"] * 6 + ["(1000,", "7)"]


@pytest.mark.parametrize("n", [-1, -(2**70), MAX_MEMBERS + 1, 2**64, 10**30])
def test_out_of_range_n_is_named(n: int) -> None:
    with pytest.raises(nsb.ParameterError, match="`n`"):
        nsb.ControllerBatch(n=n)


@pytest.mark.parametrize("threads", [-1, MAX_THREADS + 1, 10**4, 2**64, 10**30])
def test_out_of_range_threads_are_named_at_once(threads: int) -> None:
    """On main ``threads=10**4`` spent over 100 s starting 10,000 threads."""
    started = time.monotonic()
    with pytest.raises(nsb.ParameterError, match="`threads`"):
        nsb.ControllerBatch(n=4, threads=threads)
    assert time.monotonic() - started < 5


@pytest.mark.parametrize(("n", "threads", "runs"), [(4, 256, 4), (4, 5, 4), (4, 3, 3), (1, 2, 1), (3, None, None)])
def test_no_more_threads_run_than_members(n: int, threads: int | None, runs: int | None) -> None:
    """Capped at ``n`` (documented), and the capped batch steps as separate controllers do."""
    batch = nsb.ControllerBatch(n=n, threads=threads, nullspace_stiffness=nsb.PerMember([2.0 + i for i in range(n)]))
    if runs is None:  # one per core, at most one per member
        assert 1 <= batch.threads <= min(n, os.cpu_count() or 1)
    else:
        assert batch.threads == runs
    q = Q0 + 0.01 * np.arange(n)[:, None]
    dq = np.full((n, 7), 0.05)
    alone = [nsb.Controller(nullspace_stiffness=2.0 + i) for i in range(n)]
    for _ in range(3):
        tau = batch.step(q, dq)
        np.testing.assert_array_equal(tau, [c.step(q[i], dq[i]) for i, c in enumerate(alone)])


# ---- item 10: ints of any size for float parameters ------------------------------------------

# Every parameter the package names, with its default: floats, vectors, names.
DEFAULTS = nsb.Controller().params
FLOAT_PARAMS = sorted(name for name, value in DEFAULTS.items() if isinstance(value, float))
VECTOR_PARAMS = sorted(name for name, value in DEFAULTS.items() if isinstance(value, np.ndarray))
HUGE = [10**20, -(10**20), 2**63, 2**64 + 1, 10**308, 10**400, -(10**400), 2**1024]


def _outcome(make: Callable[[], Any]) -> tuple[str, Any]:
    """``("ok", params)`` or ``("ParameterError", message)``."""
    try:
        return "ok", make().params
    except nsb.ParameterError as e:
        return "ParameterError", str(e)


def _as_float(value: int) -> float:
    """The float an int rounds to, ±inf beyond the float64 range (the oracle of the int)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def test_the_parameter_lists_are_complete() -> None:
    assert "tank_max" in FLOAT_PARAMS and "q_desired" in VECTOR_PARAMS
    assert len(FLOAT_PARAMS) + len(VECTOR_PARAMS) == sum(not isinstance(v, str) for v in DEFAULTS.values())


@pytest.mark.parametrize("value", HUGE, ids=lambda v: f"{'-' if v < 0 else ''}{len(str(abs(v)))}digits")
@pytest.mark.parametrize("name", FLOAT_PARAMS + VECTOR_PARAMS)
def test_huge_ints_are_read_as_floats_or_refused_by_name(name: str, value: int) -> None:
    """On main ``tank_max=10**20`` was a ``TypeError ... got int``."""
    _check_int(name, value)


@settings(max_examples=150, deadline=None)
@given(
    name=st.sampled_from(FLOAT_PARAMS + VECTOR_PARAMS),
    value=st.integers(-(2**1100), 2**1100) | st.integers(-1000, 1000) | st.integers(-(2**70), 2**70),
)
def test_any_int_is_read_as_its_float(name: str, value: int) -> None:
    _check_int(name, value)


def _check_int(name: str, value: int) -> None:
    """An int is read as the float it rounds to: the outcome equals the float's (accepted alike,
    or refused naming the parameter); beyond the float64 range, a ParameterError naming it and
    the overflow."""
    as_vector = name in VECTOR_PARAMS
    given: Any = [value] * 7 if as_vector else value
    fl = _as_float(value)
    oracle: Any = [fl] * 7 if as_vector else fl
    got = _outcome(lambda: nsb.Controller(**{name: given}))
    if math.isinf(fl):
        assert got[0] == "ParameterError" and f"`{name}`" in got[1] and "overflow" in got[1], got
        return
    expected = _outcome(lambda: nsb.Controller(**{name: oracle}))
    assert got[0] == expected[0], (got, expected)
    if got[0] == "ok":
        np.testing.assert_array_equal(got[1][name], expected[1][name])
    else:
        assert f"`{name}`" in got[1], got


@pytest.mark.parametrize("name", FLOAT_PARAMS)
def test_small_ints_are_the_same_floats(name: str) -> None:
    value = int(DEFAULTS[name]) if DEFAULTS[name] >= 1 else 1
    got = _outcome(lambda: nsb.Controller(**{name: value}))
    expected = _outcome(lambda: nsb.Controller(**{name: float(value)}))
    assert got[0] == expected[0], (got, expected)
    if got[0] == "ok":
        for key in expected[1]:
            np.testing.assert_array_equal(got[1][key], expected[1][key])


# ---- item 16: bools are not numbers --------------------------------------------------------

BOOLS: list[Any] = [True, False, np.True_, np.bool_(False)]


@pytest.mark.parametrize("flag", BOOLS, ids=repr)
@pytest.mark.parametrize("name", FLOAT_PARAMS + VECTOR_PARAMS)
def test_bool_parameters_are_refused_by_name(name: str, flag: Any) -> None:
    for value in (flag, [flag] * 7, [1.0] * 6 + [flag], np.array([flag] * 7)):
        with pytest.raises(TypeError, match=f"`{name}`"):
            nsb.Controller(**{name: value})
        with pytest.raises(TypeError, match=f"`{name}`"):
            nsb.ControllerBatch(n=2, **{name: value})
        with pytest.raises(TypeError, match=f"member 1: parameter `{name}`"):
            nsb.ControllerBatch(n=2, **{name: nsb.PerMember([DEFAULTS[name], value])})


@pytest.mark.parametrize("value", [*BOOLS, 2.0, 1.5, "3", None, [2]], ids=repr)
@pytest.mark.parametrize("argument", ["n", "threads"])
def test_counts_must_be_integers(argument: str, value: Any) -> None:
    if argument == "threads" and value is None:
        assert nsb.ControllerBatch(n=2, threads=None).threads >= 1
        return
    with pytest.raises(TypeError, match=f"`{argument}`"):
        nsb.ControllerBatch(**{argument: value})


def test_numpy_integer_counts_are_accepted() -> None:
    batch = nsb.ControllerBatch(n=np.int64(3), threads=np.uint8(2))
    assert len(batch) == 3 and batch.threads == 2


@pytest.mark.parametrize("value", [*BOOLS, "0.001", [0.001], 1j], ids=repr)
def test_a_step_period_must_be_a_real_number(value: Any) -> None:
    """``dt=True`` was read as a 1 s period; a bool, str, list or complex is a TypeError naming
    ``dt``, and no member or controller steps."""
    c, batch = _stepped_controller(), _stepped_batch()
    before = _state(c), _state(batch)
    with pytest.raises(TypeError, match="`dt`"):
        c.step(Q0, DQ, dt=value)
    with pytest.raises(TypeError, match="`dt`"):
        batch.step(np.tile(Q0, (3, 1)), np.tile(DQ, (3, 1)), dt=value)
    assert (_state(c), _state(batch)) == before


@pytest.mark.parametrize("value", [1, 10**400, -(10**400), 0, np.float32(1e-3), np.int64(0)], ids=repr)
def test_a_step_period_is_read_as_its_float(value: Any) -> None:
    """Ints (any size) and NumPy numbers are periods as their floats are: the same torque, or the
    same InputError naming ``dt`` (±inf for an int beyond the float64 range)."""
    as_float = _as_float(value) if isinstance(value, int) else float(value)
    for make, call in (
        (_stepped_controller, lambda c, dt: c.step(Q0, DQ, dt=dt)),
        (_stepped_batch, lambda b, dt: b.step(np.tile(Q0, (3, 1)), np.tile(DQ, (3, 1)), dt=dt)),
    ):
        obj, twin = make(), make()
        try:
            expected = call(twin, as_float)
        except nsb.InputError as e:
            with pytest.raises(nsb.InputError, match="`dt`"):
                call(obj, value)
            assert "`dt`" in str(e)
        else:
            np.testing.assert_array_equal(call(obj, value), expected)


@pytest.mark.parametrize(
    ("value", "error", "words"),
    [
        (True, TypeError, "`locked`: joint 'panda_finger_joint1'.*bool"),
        (np.True_, TypeError, "`locked`: joint 'panda_finger_joint1'.*bool"),
        ("0", TypeError, "`locked`: joint 'panda_finger_joint1'.*str"),
        (None, TypeError, "`locked`: joint 'panda_finger_joint1'.*NoneType"),
        ([0.0], TypeError, "`locked`: joint 'panda_finger_joint1'.*list"),
        (1 + 0j, TypeError, "`locked`: joint 'panda_finger_joint1'.*complex"),
        (10**400, nsb.UrdfError, "joint 'panda_finger_joint1'.*overflow"),
        (-(10**20), nsb.UrdfError, "joint 'panda_finger_joint1'"),
        (1, nsb.UrdfError, "joint 'panda_finger_joint1'.*outside its limits"),
    ],
    ids=repr,
)
def test_locked_values_are_named(value: Any, error: type[Exception], words: str, tmp_path: Path) -> None:
    """On main ``locked={"j": "0"}`` was ``TypeError: must be real number, not str``, naming
    nothing, and ``True`` locked the joint at 1."""
    path = tmp_path / "finger.urdf"
    path.write_text(MOVABLE_FINGER)
    for load in (
        lambda: nsb.Robot.from_urdf(path, nsb.PANDA_TCP, locked={FINGER: value}),
        lambda: nsb.Robot.from_urdf_string(MOVABLE_FINGER, nsb.PANDA_TCP, locked={FINGER: value}),
    ):
        with pytest.raises(error, match=words):
            load()


def test_locked_accepts_ints_and_numpy_numbers() -> None:
    for value in (0, np.int32(0), np.float32(0.02), 0.02, np.float64(0.04)):
        robot = nsb.Robot.from_urdf_string(MOVABLE_FINGER, nsb.PANDA_TCP, locked={FINGER: value})
        assert robot.locked_joints == {FINGER: float(value)}
    with pytest.raises(TypeError, match="`locked`: expected a dict"):
        nsb.Robot.from_urdf_string(MOVABLE_FINGER, nsb.PANDA_TCP, locked=[(FINGER, 0.0)])  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="`locked`: joint names are str"):
        nsb.Robot.from_urdf_string(MOVABLE_FINGER, nsb.PANDA_TCP, locked={1: 0.0})  # type: ignore[dict-item]


@pytest.mark.parametrize("gravity", [[True, 0.0, -9.81], (0, 0, np.True_), [True] * 3, True])
def test_bool_gravity_is_refused_by_name(gravity: Any) -> None:
    with pytest.raises(TypeError, match="`gravity`"):
        nsb.Robot.from_urdf(nsb.PANDA_URDF, nsb.PANDA_TCP, gravity=gravity)


# ---- item 11: PerMember errors name the member --------------------------------------------


@pytest.mark.parametrize("index", [0, 1, 2])
@pytest.mark.parametrize(
    ("bad", "error"),
    [("x", TypeError), (None, TypeError), (True, TypeError), (object(), TypeError), (-5.0, nsb.ParameterError),
     ([1.0, 2.0], nsb.ParameterError), (10**400, nsb.ParameterError), (math.nan, nsb.ParameterError)],
    ids=repr,
)  # fmt: skip
def test_per_member_errors_name_the_member_and_parameter(index: int, bad: Any, error: type[Exception]) -> None:
    """On main ``PerMember([20, 'x', 30])`` named the parameter but not member 1."""
    values: list[Any] = [20.0, 30.0, 40.0]
    values[index] = bad
    with pytest.raises(error, match=rf"member {index}: parameter `nullspace_stiffness`"):
        nsb.ControllerBatch(n=3, nullspace_stiffness=nsb.PerMember(values))


# ---- item 12: one InputError for every bad out= ---------------------------------------------


def _stepped_batch(n: int = 3) -> nsb.ControllerBatch:
    batch = nsb.ControllerBatch(n=n, threads=2)
    batch.step(np.tile(Q0, (n, 1)), np.full((n, 7), 0.01))
    return batch


def _stepped_controller() -> nsb.Controller:
    c = nsb.Controller()
    c.step(Q0, np.full(7, 0.01))
    return c


COLUMNS = len(nsb.Report.COLUMNS)
DQ = np.full(7, 0.02)
# method: (a fresh object to call it on, the call with `out`, the shapes of its out arrays)
OUT_METHODS: dict[str, tuple[Callable[[], Any], Callable[[Any, Any], Any], list[tuple[int, ...]]]] = {
    "Controller.step": (_stepped_controller, lambda c, out: c.step(Q0, DQ, out=out), [(7,)]),
    "Controller.report_row": (_stepped_controller, lambda c, out: c.report_row(out=out), [(COLUMNS,)]),
    "ControllerBatch.step": (
        _stepped_batch,
        lambda b, out: b.step(np.tile(Q0, (3, 1)), np.tile(DQ, (3, 1)), out=out),
        [(3, 7)],
    ),
    "ControllerBatch.report_rows": (_stepped_batch, lambda b, out: b.report_rows(out=out), [(3, COLUMNS)]),
    "Robot.mass_matrix": (nsb.Robot, lambda r, out: r.mass_matrix(Q0, out=out), [(7, 7)]),
    "Robot.coriolis": (nsb.Robot, lambda r, out: r.coriolis(Q0, DQ, out=out), [(7, 7)]),
    "Robot.gravity": (nsb.Robot, lambda r, out: r.gravity(Q0, out=out), [(7,)]),
    "Robot.jacobian": (nsb.Robot, lambda r, out: r.jacobian(Q0, out=out), [(6, 7)]),
    "Robot.jacobian_dot": (nsb.Robot, lambda r, out: r.jacobian_dot(Q0, DQ, out=out), [(6, 7)]),
    "Robot.rnea": (nsb.Robot, lambda r, out: r.rnea(Q0, DQ, DQ, out=out), [(7,)]),
    "Robot.tcp_pose": (nsb.Robot, lambda r, out: r.tcp_pose(Q0, out=out), [(3,), (3, 3)]),
    "Robot.all_terms": (nsb.Robot, lambda r, out: r.all_terms(Q0, DQ, out=out), [(7, 7), (7, 7), (7,), (6, 7), (6, 7)]),
}


def _state(obj: Any) -> Any:
    if isinstance(obj, nsb.Controller):
        return obj.state(), obj.report_row().tolist()
    if isinstance(obj, nsb.ControllerBatch):
        return [obj.state(i) for i in range(len(obj))], obj.report_rows().tolist()
    return None


def _bad_arrays(shape: tuple[int, ...]) -> dict[str, tuple[np.ndarray, str]]:
    """Each bad kind of ``out`` array for ``shape``, with a word its message must hold."""
    read_only = np.full(shape, 7.0)
    read_only.flags.writeable = False
    wide = np.full(shape[:-1] + (2 * shape[-1],), 7.0)
    bigger = np.full(shape[:-1] + (shape[-1] + 1,), 7.0)
    return {
        "read-only": (read_only, "read-only"),
        "float32": (np.full(shape, 7.0, dtype=np.float32), "float32"),
        "int64": (np.full(shape, 7, dtype=np.int64), "int64"),
        "complex": (np.full(shape, 7.0, dtype=np.complex128), "complex128"),
        "wrong shape": (bigger, "shape"),
        "wrong ndim": (np.full((*shape, 1), 7.0), "shape"),
        "strided": (wide[..., ::2], "contiguous"),
        "fortran": (np.asfortranarray(np.full(shape, 7.0)) if len(shape) == 2 else wide[..., 1::2], "contiguous"),
    }


BAD_KINDS = sorted(_bad_arrays((2, 3)))


@pytest.mark.parametrize("kind", BAD_KINDS)
@pytest.mark.parametrize("method", sorted(OUT_METHODS))
def test_every_bad_out_is_the_same_input_error(method: str, kind: str) -> None:
    """On main ``ControllerBatch.step`` refused a read-only ``out`` with a plain ValueError (and
    the Robot methods a float32 one with a TypeError) where ``Controller.step`` raised
    InputError. Every ``out=`` of every method: an InputError naming ``out`` (or the tuple's
    element), nothing written, no state changed."""
    make, call, shapes = OUT_METHODS[method]
    obj = make()
    for k, shape in enumerate(shapes):
        bad, words = _bad_arrays(shape)[kind]
        good = [np.full(s, 7.0) for s in shapes]
        out: Any = bad if len(shapes) == 1 else tuple(bad if i == k else g for i, g in enumerate(good))
        name = "out" if len(shapes) == 1 else f"out[{k}]"
        before, snapshot = _state(obj), bad.copy()
        with pytest.raises(nsb.InputError, match=f"`{re.escape(name)}`") as caught:
            call(obj, out)
        assert type(caught.value) is nsb.InputError
        assert words in str(caught.value), str(caught.value)
        assert _state(obj) == before
        np.testing.assert_array_equal(bad, snapshot)
        for g in good:
            assert np.all(g == 7.0)


@pytest.mark.parametrize("method", sorted(OUT_METHODS))
def test_out_that_is_not_an_array_is_a_type_error(method: str) -> None:
    make, call, shapes = OUT_METHODS[method]
    obj = make()
    for value in ([0.0] * 7, "out", 7):
        with pytest.raises(TypeError, match="`out"):
            call(obj, value if len(shapes) == 1 else tuple(value for _ in shapes))


@pytest.mark.parametrize("method", sorted(OUT_METHODS))
def test_a_good_out_is_written_and_returned(method: str) -> None:
    """The same calls with good arrays: the oracle is the allocating call on a twin."""
    make, call, shapes = OUT_METHODS[method]
    obj, twin = make(), make()
    out = [np.full(s, np.nan) for s in shapes]
    result = call(obj, out[0] if len(shapes) == 1 else tuple(out))
    fresh = call(twin, None)
    written = [result] if len(shapes) == 1 else list(result)
    expected = [fresh] if len(shapes) == 1 else list(fresh)
    for w, o, e in zip(written, out, expected):
        assert w is o
        np.testing.assert_array_equal(w, e)
