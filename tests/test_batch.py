"""``nsb.ControllerBatch``: n controllers over one shared model, stepped in parallel.

The oracle is n separate ``nsb.Controller`` objects with the same parameters fed the same rows:
the batch must match them bit for bit (torques and every report column), on one thread and on
two, and a bad member input must leave every member untouched.
"""

from __future__ import annotations

import numpy as np
import pytest

import nsb

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
N = 6
STIFFNESS = [5.0, 10.0, 20.0, 40.0, 10.0, 2.0]
BETA_MAX = [1.2, 1.5, 2.0, 1.5, 1.3, 1.5]


def _inputs(k: int) -> tuple[np.ndarray, np.ndarray]:
    rows = np.arange(N)[:, None]
    cols = np.arange(7)[None, :]
    q = Q0 + 0.02 * np.sin(0.1 * k + rows + 0.5 * cols)
    dq = 0.2 * np.cos(0.07 * k + 2 * rows + cols)
    return q, dq


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("variant", ["bypass", "constant"])
def test_batch_is_separate_controllers_bit_for_bit(threads: int, variant: str) -> None:
    robot = nsb.Robot()
    batch = nsb.ControllerBatch(
        robot,
        N,
        variant=variant,
        threads=threads,
        nullspace_stiffness=nsb.PerMember(STIFFNESS),
        beta_max=nsb.PerMember(BETA_MAX),
        virtual_damping=[10, 10, 10, 2, 2, 2],
    )
    assert len(batch) == N and batch.threads == threads and batch.variant == variant
    alone = [
        nsb.Controller(
            robot,
            variant=variant,
            nullspace_stiffness=STIFFNESS[i],
            beta_max=BETA_MAX[i],
            virtual_damping=[10, 10, 10, 2, 2, 2],
        )
        for i in range(N)
    ]
    out = np.empty((N, 7))
    for k in range(200):
        q, dq = _inputs(k)
        dt = 0.0012 if k % 7 == 3 else None
        tau = batch.step(q, dq, dt=dt, out=out) if k % 2 else batch.step(q, dq, dt=dt)
        expected = np.array([c.step(q[i], dq[i], dt=dt) for i, c in enumerate(alone)])
        assert np.array_equal(tau, expected), k
        rows = batch.report_rows()
        assert np.array_equal(rows, np.array([c.report_row() for c in alone])), k
    report = batch.report
    for name, value in alone[0].report.as_dict().items():
        column = report[name]
        expected_column = np.array([c.report.as_dict()[name] for c in alone])
        assert column.shape == expected_column.shape, name
        assert np.array_equal(column, expected_column), name
        assert column.dtype == (np.bool_ if isinstance(value, bool) else column.dtype), name
    assert report["beta"].shape == (N,) and report["torque"].shape == (N, 7)
    assert report["singular"].dtype == np.bool_ and report["step_index"].dtype == np.int64
    assert set(report) == set(alone[0].report.as_dict())
    for i in range(N):
        assert batch.state(i) == alone[i].state()


def test_bad_member_input_leaves_every_member_untouched() -> None:
    # Member 3 runs at 10 kHz: a measured period of 20 ms is too long for it alone.
    batch = nsb.ControllerBatch(n=4, threads=2, dt=nsb.PerMember([1e-3, 1e-3, 1e-3, 1e-4]))
    q = np.tile(Q0, (4, 1))
    dq = np.full((4, 7), 0.05)
    batch.step(q, dq)
    before_rows = batch.report_rows()
    before_states = [batch.state(i) for i in range(4)]
    out = np.full((4, 7), -1.0)
    bad = dq.copy()
    bad[2, 5] = np.nan
    with pytest.raises(nsb.InputError, match=r"member 2: argument `dq`\[5\]"):
        batch.step(q, bad, out=out)
    with pytest.raises(nsb.InputError, match=r"member 3: argument `dt`"):
        batch.step(q, dq, dt=0.02, out=out)
    with pytest.raises(nsb.InputError, match=r"argument `q` has shape \[3, 7\], expected \(4, 7\)"):
        batch.step(q[:3], dq, out=out)
    with pytest.raises(nsb.InputError, match="argument `out`"):
        batch.step(q, dq, out=np.zeros((4, 6)))
    with pytest.raises(TypeError, match="argument `q`"):
        batch.step("not an array", dq)
    read_only = np.full((4, 7), -1.0)
    read_only.flags.writeable = False
    with pytest.raises(nsb.InputError, match="argument `out` is read-only"):
        batch.step(q, dq, out=read_only)  # before the step (on main: after it, every member stepped)
    assert np.array_equal(out, np.full((4, 7), -1.0))
    assert np.array_equal(batch.report_rows(), before_rows)
    assert [batch.state(i) for i in range(4)] == before_states


def test_bad_parameters_name_the_member() -> None:
    with pytest.raises(nsb.ParameterError, match=r"member 1: parameter `beta_max`"):
        nsb.ControllerBatch(n=3, beta_max=nsb.PerMember([1.5, -1.0, 1.5]))
    with pytest.raises(nsb.ParameterError, match="one per member"):
        nsb.ControllerBatch(n=3, beta_max=nsb.PerMember([1.5, 1.5]))
    with pytest.raises(nsb.ParameterError, match="threads"):
        nsb.ControllerBatch(n=3, threads=0)
