"""The measured control period, the gravitational potential and the sampled energy books
(issue 11; ``docs/spec/controller.md`` §5, *Sampled books*), through the installed wheel.

Oracles: Pinocchio's ``computePotentialEnergy`` and MuJoCo's ``data.energy[0]`` for
``Robot.potential_energy``; the plain step's bit patterns for ``dt=None`` vs the nominal
period.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin  # in the test extra
import pytest

import nsb
from nsb.sim import compile_urdf

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])


def test_potential_energy_matches_pinocchio_and_mujoco() -> None:
    robot = nsb.Robot()
    model = pin.buildModelFromUrdf(nsb.PANDA_URDF)
    data = model.createData()
    mj_model = compile_urdf()
    mj_model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    mj_data = mujoco.MjData(mj_model)
    rng = np.random.default_rng(5)
    ours, theirs, mj = [], [], []
    for _ in range(100):
        q = rng.uniform(robot.lower_limits, robot.upper_limits)
        ours.append(robot.potential_energy(q))
        theirs.append(pin.computePotentialEnergy(model, data, q))
        mj_data.qpos[:] = q
        mujoco.mj_forward(mj_model, mj_data)
        mj.append(mj_data.energy[0])
    ours_a, theirs_a, mj_a = np.array(ours), np.array(theirs), np.array(mj)
    # Up to a constant (the zero of the potential): the same here, but only differences count.
    for name, other in (("Pinocchio", theirs_a), ("MuJoCo", mj_a)):
        offset = np.mean(ours_a - other)
        err = np.max(np.abs(ours_a - other - offset))
        assert err <= 1e-9 * (1 + np.max(np.abs(other))), f"{name}: max |ΔU − c| = {err:e}"
    assert np.max(np.abs(ours_a - theirs_a)) <= 1e-9  # and the constant agrees with Pinocchio's


def test_potential_energy_rejects_bad_q() -> None:
    robot = nsb.Robot()
    with pytest.raises(nsb.InputError, match="`q`"):
        robot.potential_energy([0.0] * 6)
    with pytest.raises(nsb.InputError, match="`q`"):
        robot.potential_energy([0.0, 0.0, np.nan, 0.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("variant", ["bypass", "constant"])
def test_dt_none_and_the_nominal_period_are_the_plain_step(variant: str) -> None:
    a = nsb.Controller(variant=variant)
    b = nsb.Controller(variant=variant)
    c = nsb.Controller(variant=variant)
    rng = np.random.default_rng(2)
    row_a, row_b, row_c = (np.empty(len(nsb.Report.COLUMNS)) for _ in range(3))
    for k in range(300):
        q = Q0 + 0.05 * rng.uniform(-1, 1, 7)
        dq = rng.uniform(-0.5, 0.5, 7)
        w = None if k % 2 else rng.uniform(-10, 10, 6)
        ta = a.step(q, dq, w)
        tb = b.step(q, dq, w, dt=None)
        tc = c.step(q, dq, w, dt=a.dt)
        assert ta.tobytes() == tb.tobytes() == tc.tobytes(), f"step {k}"
        a.report_row(out=row_a)
        b.report_row(out=row_b)
        c.report_row(out=row_c)
        assert row_a.tobytes() == row_b.tobytes() == row_c.tobytes(), f"step {k}"


@pytest.mark.parametrize("dt", [0.0, -1e-3, 0.2, np.nan, np.inf])
def test_a_bad_dt_is_an_input_error_naming_dt(dt: float) -> None:
    c = nsb.Controller()
    c.step(Q0, np.zeros(7))
    c.step(Q0, np.full(7, 0.01))
    before = c.state()
    with pytest.raises(nsb.InputError, match="`dt`"):
        c.step(Q0, np.zeros(7), dt=dt)
    with pytest.raises(nsb.InputError, match="`dt`"):
        c.step(Q0, np.zeros(7), np.zeros(6), dt=dt)
    assert c.state() == before
    with pytest.raises(TypeError):
        c.step(Q0, np.zeros(7), dt="1 ms")  # type: ignore[arg-type]


def test_a_late_cycle_moves_the_report_time() -> None:
    c = nsb.Controller()
    c.step(Q0, np.zeros(7))
    c.step(Q0, np.zeros(7), dt=0.0025)
    c.step(Q0, np.zeros(7), dt=0.01)
    assert c.report.time == pytest.approx(0.0125, abs=1e-15)
