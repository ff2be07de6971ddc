"""``out=`` on the dynamics methods of :class:`nsb.Robot` (MuJoCo-style writing into caller
arrays): the values equal those of the allocating call, ``out`` itself is returned, bad ``out``
arguments are rejected by name before anything is computed, and the ``out=`` path allocates
nothing (traced by tracemalloc, which numpy reports its buffers to)."""

from __future__ import annotations

import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import nsb

Q = np.array([0.31, -0.72, -0.18, -2.11, 0.42, 1.63, 0.87])
DQ = np.array([0.61, -0.35, 0.92, 0.27, -1.13, 0.58, 1.41])
DDQ = np.array([1.2, 2.3, -0.8, 0.5, 3.1, -2.2, 1.7])

# method, positional arguments, shape of the result
SINGLE = [
    ("mass_matrix", (Q,), (7, 7)),
    ("coriolis", (Q, DQ), (7, 7)),
    ("gravity", (Q,), (7,)),
    ("jacobian", (Q,), (6, 7)),
    ("jacobian_dot", (Q, DQ), (6, 7)),
    ("rnea", (Q, DQ, DDQ), (7,)),
]
ALL_TERMS_SHAPES = [(7, 7), (7, 7), (7,), (6, 7), (6, 7)]


@pytest.fixture(scope="module")
def robot() -> nsb.Robot:
    return nsb.Robot()


@pytest.mark.parametrize(("method", "args", "shape"), SINGLE)
def test_out_equals_the_allocating_call(
    robot: nsb.Robot, method: str, args: tuple[Any, ...], shape: tuple[int, ...]
) -> None:
    out = np.full(shape, np.nan)
    result = getattr(robot, method)(*args, out=out)
    assert result is out
    np.testing.assert_array_equal(out, getattr(robot, method)(*args))


def test_all_terms_out_tuple(robot: nsb.Robot) -> None:
    out = tuple(np.full(s, np.nan) for s in ALL_TERMS_SHAPES)
    result = robot.all_terms(Q, DQ, out=out)
    assert result is out
    for written, fresh in zip(out, robot.all_terms(Q, DQ)):
        np.testing.assert_array_equal(written, fresh)
    # Positional, as a simulation loop calls it.
    assert robot.all_terms(Q, DQ, out) is out


def test_tcp_pose_out_tuple(robot: nsb.Robot) -> None:
    out = (np.full(3, np.nan), np.full((3, 3), np.nan))
    assert robot.tcp_pose(Q, out=out) is out
    position, rotation = robot.tcp_pose(Q)
    np.testing.assert_array_equal(out[0], position)
    np.testing.assert_array_equal(out[1], rotation)


def _bad_outs(shape: tuple[int, ...]) -> list[tuple[object, type[BaseException], str]]:
    wide = np.zeros(shape[:-1] + (2 * shape[-1],))
    read_only = np.zeros(shape)
    read_only.flags.writeable = False
    return [
        (np.zeros(shape[:-1] + (shape[-1] + 1,)), nsb.InputError, "shape"),
        (np.zeros(shape, dtype=np.float32), nsb.InputError, "float64"),
        (np.zeros(shape, order="F") if len(shape) == 2 else wide[..., ::2], nsb.InputError, "contiguous"),
        (wide[..., ::2], nsb.InputError, "contiguous"),
        (read_only, nsb.InputError, "read-only"),
        ([0.0] * shape[0], TypeError, "float64"),
    ]


@pytest.mark.parametrize(("method", "args", "shape"), SINGLE)
def test_bad_out_is_rejected_by_name(
    robot: nsb.Robot, method: str, args: tuple[Any, ...], shape: tuple[int, ...]
) -> None:
    for out, exception, words in _bad_outs(shape):
        with pytest.raises(exception, match="`out`") as info:
            getattr(robot, method)(*args, out=out)
        assert words in str(info.value), str(info.value)


def test_all_terms_bad_out_names_the_element(robot: nsb.Robot) -> None:
    good = [np.zeros(s) for s in ALL_TERMS_SHAPES]
    for k, shape in enumerate(ALL_TERMS_SHAPES):
        for bad, exception, words in _bad_outs(shape):
            out = tuple(bad if i == k else a for i, a in enumerate(good))
            with pytest.raises(exception, match=rf"`out\[{k}\]`") as info:
                robot.all_terms(Q, DQ, out=out)
            assert words in str(info.value), str(info.value)
    for out in (good, tuple(good[:4]), good[0]):
        with pytest.raises(TypeError, match="`out`: expected a tuple of 5"):
            robot.all_terms(Q, DQ, out=out)


def test_bad_out_leaves_earlier_arrays_untouched(robot: nsb.Robot) -> None:
    """Every array is checked before anything is written."""
    out = [np.full(s, 7.0) for s in ALL_TERMS_SHAPES]
    out[4] = np.zeros((6, 8))
    with pytest.raises(nsb.InputError):
        robot.all_terms(Q, DQ, out=tuple(out))
    for a in out[:4]:
        assert np.all(a == 7.0)


def test_overlapping_outs_are_refused_by_name(robot: nsb.Robot) -> None:
    """Two outputs of one call that share memory (the same array twice, or overlapping views of
    one buffer) would have one result overwrite the other: an InputError naming both, before
    anything is written. Disjoint views of one buffer are fine."""
    mass, gravity = np.full((7, 7), 7.0), np.full(7, 7.0)
    buffer = np.full((13, 7), 7.0)  # rows 0-5 and 6-11 disjoint; rows 1-6 overlap both
    cases = [
        ((mass, mass, gravity, buffer[0:6], buffer[6:12]), r"`out\[1\]` shares memory with `out\[0\]`"),
        ((mass, np.zeros((7, 7)), gravity, buffer[0:6], buffer[1:7]), r"`out\[4\]` shares memory with `out\[3\]`"),
    ]
    for out, message in cases:
        with pytest.raises(nsb.InputError, match=message):
            robot.all_terms(Q, DQ, out=out)
        assert np.all(mass == 7.0) and np.all(gravity == 7.0) and np.all(buffer == 7.0)
    terms = robot.all_terms(Q, DQ, out=(np.zeros((7, 7)), np.zeros((7, 7)), gravity, buffer[0:6], buffer[6:12]))
    np.testing.assert_array_equal(terms[3], robot.jacobian(Q))
    np.testing.assert_array_equal(terms[4], robot.jacobian_dot(Q, DQ))
    flat = np.zeros(12)  # position and rotation in one buffer, overlapping by 3
    with pytest.raises(nsb.InputError, match=r"`out\[1\]` shares memory with `out\[0\]`"):
        robot.tcp_pose(Q, out=(flat[0:3], flat[0:9].reshape(3, 3)))


def _peak_bytes(call: Callable[[], object], n: int = 2000) -> int:
    """Peak traced memory above the starting level over ``n`` calls."""
    call()
    tracemalloc.start()
    try:
        start, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for _ in range(n):
            call()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak - start


def test_out_path_allocates_nothing(robot: nsb.Robot) -> None:
    terms = tuple(np.zeros(s) for s in ALL_TERMS_SHAPES)
    controller = nsb.Controller()
    torque = np.zeros(7)
    row = np.zeros(len(nsb.Report.COLUMNS))
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    dq0 = np.zeros(7)
    baseline = _peak_bytes(lambda: None)  # the loop's and tracemalloc's own bookkeeping
    # The allocating calls, so that the measurement can fail: each creates arrays.
    assert _peak_bytes(lambda: robot.all_terms(Q, DQ)) > baseline + 1000
    assert _peak_bytes(lambda: controller.step(q0, dq0)) > baseline + 50
    # The out= paths: nothing above that baseline.
    assert _peak_bytes(lambda: robot.all_terms(Q, DQ, terms)) <= baseline
    assert _peak_bytes(lambda: robot.mass_matrix(Q, out=terms[0])) <= baseline
    assert _peak_bytes(lambda: controller.step(q0, dq0, out=torque)) <= baseline
    assert _peak_bytes(lambda: controller.report_row(out=row)) <= baseline
