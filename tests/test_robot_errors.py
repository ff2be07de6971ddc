"""Errors raised by nsb.Robot: malformed URDFs, and bad arguments to every method.

Every URDF problem is an ``nsb.UrdfError`` naming the offending element; every bad argument is
a ``TypeError`` (wrong type or dtype) or an ``nsb.InputError`` (wrong length or shape, NaN/inf;
also a ``ValueError``) naming the argument.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import nsb

# --- the exception hierarchy -------------------------------------------------------------------


def test_exception_hierarchy() -> None:
    assert issubclass(nsb.NsbError, Exception)
    for cls in (nsb.UrdfError, nsb.ParameterError, nsb.InputError, nsb.NumericalError):
        assert issubclass(cls, nsb.NsbError)
    assert issubclass(nsb.InputError, ValueError)
    assert issubclass(nsb.ParameterError, ValueError)
    assert issubclass(nsb.NumericalError, ArithmeticError)
    assert not issubclass(nsb.UrdfError, ValueError)
    for cls in (nsb.NsbError, nsb.UrdfError, nsb.ParameterError, nsb.InputError):
        assert cls.__doc__


# --- malformed URDFs ---------------------------------------------------------------------------


def _edit(text: str, old: str, new: str) -> str:
    """``text`` with the one occurrence of ``old`` replaced (fails if not exactly one)."""
    assert text.count(old) == 1, old
    return text.replace(old, new)


def _link_block(text: str, link: str) -> str:
    """The ``<link name="link">...</link>`` element of ``text``."""
    m = re.search(rf'<link name="{link}">.*?</link>', text, flags=re.S)
    assert m is not None
    return m.group(0)


def _joint_block(text: str, joint: str) -> str:
    m = re.search(rf'<joint name="{joint}" .*?</joint>', text, flags=re.S)
    assert m is not None
    return m.group(0)


def _negative_mass(text: str) -> str:
    block = _link_block(text, "panda_link3")
    return _edit(text, block, re.sub(r'<mass value="[^"]*"/>', '<mass value="-1.0"/>', block))


def _non_pd_inertia(text: str) -> str:
    block = _link_block(text, "panda_link5")
    return _edit(text, block, re.sub(r'ixx="[^"]*"', 'ixx="-0.01"', block))


def _missing_limits(text: str) -> str:
    block = _joint_block(text, "panda_joint4")
    return _edit(text, block, re.sub(r"\s*<limit [^>]*/>", "", block))


def _six_joints(text: str) -> str:
    block = _joint_block(text, "panda_joint7")
    return _edit(text, block, block.replace('type="revolute"', 'type="fixed"'))


MALFORMED: dict[str, tuple[Callable[[str], str], str]] = {
    # case: (edit of the Panda URDF text, element the message must name)
    "negative mass": (_negative_mass, "panda_link3"),
    "non-PD inertia": (_non_pd_inertia, "panda_link5"),
    "missing limits": (_missing_limits, "panda_joint4"),
    "6-joint chain": (_six_joints, "panda_hand_tcp"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_urdf_string(case: str, panda_urdf_text: str) -> None:
    edit, element = MALFORMED[case]
    with pytest.raises(nsb.UrdfError, match=element):
        nsb.Robot.from_urdf_string(edit(panda_urdf_text), nsb.PANDA_TCP)


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_urdf_file(case: str, panda_urdf_text: str, tmp_path: Path) -> None:
    edit, element = MALFORMED[case]
    path = tmp_path / "robot.urdf"
    path.write_text(edit(panda_urdf_text))
    with pytest.raises(nsb.UrdfError, match=element):
        nsb.Robot.from_urdf(path, nsb.PANDA_TCP)


def test_six_joints_message_says_seven(panda_urdf_text: str) -> None:
    with pytest.raises(nsb.UrdfError, match="6 movable joints"):
        nsb.Robot.from_urdf_string(_six_joints(panda_urdf_text), nsb.PANDA_TCP)
    # A TCP before the end of the arm is a shorter chain too.
    with pytest.raises(nsb.UrdfError, match="panda_link6"):
        nsb.Robot.from_urdf(nsb.PANDA_URDF, "panda_link6")


def test_missing_tcp() -> None:
    with pytest.raises(nsb.UrdfError, match="no_such_link"):
        nsb.Robot.from_urdf(nsb.PANDA_URDF, "no_such_link")


def test_non_xml_bytes(tmp_path: Path) -> None:
    path = tmp_path / "garbage.urdf"
    path.write_bytes(b"\x00\xff\xfe<<not xml at all\x80")
    with pytest.raises(nsb.UrdfError, match="document"):
        nsb.Robot.from_urdf(path, "tcp")
    with pytest.raises(nsb.UrdfError, match="document"):
        nsb.Robot.from_urdf_string("<<not xml at all", "tcp")


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.urdf"
    path.write_text("")
    with pytest.raises(nsb.UrdfError, match="document"):
        nsb.Robot.from_urdf(path, "tcp")
    with pytest.raises(nsb.UrdfError, match="document"):
        nsb.Robot.from_urdf_string("", "tcp")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(nsb.UrdfError, match="missing.urdf"):
        nsb.Robot.from_urdf(tmp_path / "missing.urdf", "tcp")


def test_loader_argument_types() -> None:
    with pytest.raises(TypeError):
        nsb.Robot.from_urdf(42, nsb.PANDA_TCP)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        nsb.Robot.from_urdf_string(b"<robot/>", nsb.PANDA_TCP)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        nsb.Robot.from_urdf(nsb.PANDA_URDF, None)  # type: ignore[arg-type]
    # str and PathLike both work.
    assert nsb.Robot.from_urdf(str(nsb.PANDA_URDF), nsb.PANDA_TCP).name == "panda"


# --- bad arguments to every method -------------------------------------------------------------

Q = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.7]

# method name -> its argument names, in order
METHODS: dict[str, tuple[str, ...]] = {
    "mass_matrix": ("q",),
    "coriolis": ("q", "dq"),
    "gravity": ("q",),
    "jacobian": ("q",),
    "jacobian_dot": ("q", "dq"),
    "tcp_pose": ("q",),
    "rnea": ("q", "dq", "ddq"),
    "all_terms": ("q", "dq"),
}

CASES = [(method, arg) for method, args in sorted(METHODS.items()) for arg in args]


def _call(robot: nsb.Robot, method: str, bad_arg: str, bad_value: Any) -> Any:
    args = [bad_value if name == bad_arg else list(Q) for name in METHODS[method]]
    return getattr(robot, method)(*args)


@pytest.mark.parametrize(("method", "arg"), CASES)
def test_good_arguments(panda: nsb.Robot, method: str, arg: str) -> None:
    _call(panda, method, arg, np.array(Q))


@pytest.mark.parametrize("length", [0, 1, 6, 8, 14])
@pytest.mark.parametrize(("method", "arg"), CASES)
def test_wrong_length(panda: nsb.Robot, method: str, arg: str, length: int) -> None:
    with pytest.raises(nsb.InputError, match=rf"`{arg}` has length {length}, expected 7"):
        _call(panda, method, arg, [0.1] * length)
    with pytest.raises(ValueError, match=rf"`{arg}`"):
        _call(panda, method, arg, np.zeros(length))


@pytest.mark.parametrize(("method", "arg"), CASES)
def test_wrong_shape(panda: nsb.Robot, method: str, arg: str) -> None:
    for value in (np.zeros((7, 1)), np.zeros((1, 7)), [[0.0] * 7]):
        with pytest.raises(nsb.InputError, match=rf"`{arg}` has shape"):
            _call(panda, method, arg, value)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("index", [0, 3, 6])
@pytest.mark.parametrize(("method", "arg"), CASES)
def test_non_finite(panda: nsb.Robot, method: str, arg: str, index: int, bad: float) -> None:
    value = list(Q)
    value[index] = bad
    with pytest.raises(nsb.InputError, match=rf"`{arg}`\[{index}\] is not finite"):
        _call(panda, method, arg, value)
    with pytest.raises(nsb.InputError, match=rf"`{arg}`\[{index}\]"):
        _call(panda, method, arg, np.array(value))


WRONG_TYPES: list[Any] = [
    None,
    1.0,
    "abcdefg",
    b"1234567",
    {"q": 1.0},
    ["a"] * 7,
    [None] * 7,
    [1.0, 2.0, "x", 4.0, 5.0, 6.0, 7.0],
    np.zeros(7, dtype=complex),
    np.array(["1"] * 7),
    [True] * 7,
    object(),
]


@pytest.mark.parametrize("value", WRONG_TYPES, ids=lambda v: type(v).__name__)
@pytest.mark.parametrize(("method", "arg"), CASES)
def test_wrong_type(panda: nsb.Robot, method: str, arg: str, value: Any) -> None:
    with pytest.raises(TypeError, match=rf"`{arg}`"):
        _call(panda, method, arg, value)


def test_wrong_argument_count(panda: nsb.Robot) -> None:
    with pytest.raises(TypeError):
        panda.gravity()  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        panda.gravity(Q, Q)  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        nsb.Robot("panda")  # type: ignore[call-arg]


@settings(max_examples=200, deadline=None)
@given(
    value=st.lists(
        st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10)),
        max_size=10,
    )
)
def test_any_list_is_accepted_or_rejected_cleanly(value: list[float]) -> None:
    """Any list of numbers either works or raises InputError naming `q` (never panics)."""
    robot = _ROBOT
    ok = len(value) == 7 and all(math.isfinite(v) for v in value)
    if ok:
        assert np.all(np.isfinite(robot.gravity(value)))
    else:
        with pytest.raises(nsb.InputError, match="`q`"):
            robot.gravity(value)


_ROBOT = nsb.Robot()


def test_error_leaves_robot_usable(panda: nsb.Robot) -> None:
    before = panda.mass_matrix(Q)
    with pytest.raises(nsb.InputError):
        panda.mass_matrix([math.nan] * 7)
    np.testing.assert_array_equal(panda.mass_matrix(Q), before)
