"""nsb.Controller from Python: equal to the Rust core's step, every bad input rejected by name,
``out=`` in place, state/restore, reports.

The Rust oracle is the core's own ``replay`` example (crates/nsb-core/examples/replay.rs), fed
the same inputs on stdin; its torques are printed in Rust's shortest round-trip format, so the
comparison is exact.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import nsb

REPO = Path(__file__).resolve().parents[1]
Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])


def _replay_binary() -> Path:
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    binary = target / "release" / "examples" / "replay"
    if not binary.exists():
        subprocess.run(
            ["cargo", "build", "--release", "-p", "nullspace-bypass", "--example", "replay"],
            cwd=REPO,
            check=True,
            capture_output=True,
        )
    return binary


def _inputs(steps: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    rows = []
    q = Q0.copy()
    for k in range(steps):
        dq = 0.3 * np.sin(0.01 * k + np.arange(7))
        q = q + 1e-3 * dq
        row = np.concatenate([q, dq])
        if k % 3 == 1:
            row = np.concatenate([row, rng.normal(scale=5.0, size=6)])
        rows.append(row)
    return rows


@pytest.mark.parametrize("variant", nsb.VARIANTS)
def test_python_step_equals_the_rust_step(variant: str) -> None:
    rows = _inputs(400, seed=1 if variant == "bypass" else 2)
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in rows) + "\n"
    result = subprocess.run(
        [str(_replay_binary()), "--variant", variant],
        input=text,
        capture_output=True,
        text=True,
        check=True,
    )
    rust = [np.array([float(v) for v in line.split()]) for line in result.stdout.splitlines()]
    assert len(rust) == len(rows)
    controller = nsb.Controller(variant=variant)
    for k, row in enumerate(rows):
        wrench = row[14:] if len(row) == 20 else None
        torque = controller.step(row[:7], row[7:14], wrench=wrench)
        np.testing.assert_array_equal(torque, rust[k], err_msg=f"step {k}")


def test_defaults_are_the_papers() -> None:
    params = nsb.Controller().params
    assert params["tank_initial"] == 10.0 and params["tank_max"] == 20.0
    assert params["virtual_mass"] == 1.0 and params["virtual_damping"] == 10.0
    assert params["observer_gain"] == 10.0 and params["beta_max"] == 4.0 and params["dt"] == 1e-3
    assert params["task_velocity_gain"] == 10.0 and params["task_position_gain"] == 10.0
    assert params["nullspace_stiffness"] == 2.0 and params["nullspace_damping"] == 2.0
    np.testing.assert_allclose(params["q_desired"], [0, 0, 0, -0.5 * np.pi, 0, 0.8 * np.pi, 0])


def test_params_accept_floats_sequences_and_arrays() -> None:
    c = nsb.Controller(
        virtual_mass=2,
        virtual_damping=[10, 10, 10, 1, 1, 1],
        nullspace_stiffness=np.diag(np.arange(1.0, 8.0)),
        q_desired=tuple(Q0),
        tank_max=np.float64(30.0),
    )
    p = c.params
    assert p["virtual_mass"] == 2.0
    np.testing.assert_array_equal(p["virtual_damping"], [10, 10, 10, 1, 1, 1])
    np.testing.assert_array_equal(p["nullspace_stiffness"], np.diag(np.arange(1.0, 8.0)))
    np.testing.assert_array_equal(p["q_desired"], Q0)
    assert p["tank_max"] == 30.0


@pytest.mark.parametrize(
    ("params", "name"),
    [
        ({"virtual_mass": -1.0}, "virtual_mass"),
        ({"virtual_damping": [1.0] * 5}, "virtual_damping"),
        ({"nullspace_stiffness": np.array([[1.0, 2.0], [2.0, 1.0]])}, "nullspace_stiffness"),
        ({"nullspace_stiffness": np.eye(7) - 2 * np.eye(7)[0:1].T @ np.eye(7)[0:1]}, "nullspace_stiffness"),
        ({"task_velocity_gain": np.triu(np.ones((6, 6)))}, "task_velocity_gain"),
        ({"observer_gain": float("nan")}, "observer_gain"),
        ({"tank_initial": 50.0}, "tank_initial"),
        ({"dt": 0.0}, "dt"),
        ({"q_desired": [0.0] * 6}, "q_desired"),
        ({"no_such_parameter": 1.0}, "no_such_parameter"),
        ({"books": "exact"}, "books"),
        ({"tank_share": "explicit"}, "tank_share"),
    ],
)
def test_bad_parameters_raise_parameter_error_naming_it(params: dict, name: str) -> None:
    with pytest.raises(nsb.ParameterError, match=f"`{name}`"):
        nsb.Controller(**params)


@pytest.mark.parametrize("value", ["ten", None, True, [["a"]], np.zeros((2, 2, 2))])
def test_parameters_of_the_wrong_type_raise_type_error(value: object) -> None:
    with pytest.raises(TypeError, match="`beta_max`"):
        nsb.Controller(beta_max=value)


def test_tank_share_values_come_from_the_core() -> None:
    """``nsb.TANK_SHARES`` lists what ``tank_share=`` accepts, the default first, and
    ``params`` reports the one in use."""
    assert nsb.TANK_SHARES == ("paper", "implicit")
    assert nsb.Controller().params["tank_share"] == "paper"
    for name in nsb.TANK_SHARES:
        assert nsb.Controller(tank_share=name).params["tank_share"] == name


def test_bad_variant_is_named() -> None:
    with pytest.raises(nsb.ParameterError, match="`variant`"):
        nsb.Controller(variant="adaptive")


@pytest.fixture
def controller() -> nsb.Controller:
    c = nsb.Controller()
    c.step(Q0, np.zeros(7))
    return c


@pytest.mark.parametrize(
    ("kwargs", "exception", "name"),
    [
        ({"q": Q0[:6]}, nsb.InputError, "q"),
        ({"dq": np.zeros(8)}, nsb.InputError, "dq"),
        ({"q": np.array([np.nan] * 7)}, nsb.InputError, "q"),
        ({"dq": np.array([0, 0, np.inf, 0, 0, 0, 0])}, nsb.InputError, "dq"),
        ({"wrench": np.zeros(5)}, nsb.InputError, "wrench"),
        ({"wrench": np.array([0, 0, 0, np.nan, 0, 0])}, nsb.InputError, "wrench"),
        ({"q": "seven"}, TypeError, "q"),
        ({"dq": np.zeros(7, dtype=complex)}, TypeError, "dq"),
        ({"q": np.zeros((7, 1))}, nsb.InputError, "q"),
        # Beyond the velocity policy (issue 12 item 18): velocity_limit_factor × the URDF limit.
        ({"dq": [1e200] * 7}, nsb.InputError, "dq"),
        ({"dq": [0, 0, 0, 1000.0, 0, 0, 0]}, nsb.InputError, "dq"),
    ],
)
def test_bad_step_input_raises_and_leaves_the_state(
    controller: nsb.Controller, kwargs: dict, exception: type, name: str
) -> None:
    before = controller.state()
    report_before = controller.report.as_dict()
    args = {"q": Q0, "dq": np.zeros(7), **kwargs}
    with pytest.raises(exception, match=f"`({name})`"):
        controller.step(args.pop("q"), args.pop("dq"), **args)
    assert controller.state() == before
    after = controller.report.as_dict()
    for key, value in report_before.items():
        np.testing.assert_array_equal(after[key], value)


def test_an_absurd_wrench_overflows_without_the_envelope_only() -> None:
    """1e200 N: the plain controller's admittance model overflows (NumericalError, state kept);
    the safety envelope saturates ``v_d`` (spec §8.1), so the step is finite and accepted."""
    plain = nsb.Controller(envelope="off")
    plain.step(Q0, np.zeros(7))
    before = plain.state()
    with pytest.raises(nsb.NumericalError, match="`(controller state|torque|mass_matrix)`"):
        plain.step(Q0, np.zeros(7), wrench=[1e200] * 6)
    assert plain.state() == before
    enveloped = nsb.Controller()
    enveloped.step(Q0, np.zeros(7))
    torque = enveloped.step(Q0, np.zeros(7), wrench=[1e200] * 6)
    assert np.all(np.isfinite(torque)) and enveloped.report.admittance_saturated
    assert np.linalg.norm(enveloped.report.desired_twist[:3]) <= 0.3 * 1.7 * (1 + 1e-12)


def test_strided_inputs_are_read_correctly(controller: nsb.Controller) -> None:
    twin = nsb.Controller()
    twin.restore(controller.state())
    wide = np.zeros((7, 2))
    wide[:, 0] = Q0
    dq = np.linspace(-0.1, 0.1, 7)
    a = controller.step(wide[:, 0], dq[::-1].copy()[::-1])
    b = twin.step(Q0.copy(), dq)
    np.testing.assert_array_equal(a, b)


def test_out_is_written_in_place(controller: nsb.Controller) -> None:
    twin = nsb.Controller()
    twin.restore(controller.state())
    out = np.full(7, np.nan)
    result = controller.step(Q0, np.zeros(7), out=out)
    assert result is out
    np.testing.assert_array_equal(out, twin.step(Q0, np.zeros(7)))


@pytest.mark.parametrize(
    ("out", "exception"),
    [
        (np.zeros(6), nsb.InputError),
        (np.zeros((7, 1)), nsb.InputError),
        (np.zeros(14)[::2], nsb.InputError),
        (np.zeros(7, dtype=np.float32), nsb.InputError),
        ([0.0] * 7, TypeError),
    ],
)
def test_bad_out_is_rejected_before_stepping(controller: nsb.Controller, out: object, exception: type) -> None:
    before = controller.state()
    with pytest.raises(exception, match="`out`"):
        controller.step(Q0, np.zeros(7), out=out)
    assert controller.state() == before


def test_read_only_out_is_rejected(controller: nsb.Controller) -> None:
    out = np.zeros(7)
    out.flags.writeable = False
    with pytest.raises(ValueError, match="`out`"):
        controller.step(Q0, np.zeros(7), out=out)


def test_state_restore_replays_exactly() -> None:
    a = nsb.Controller()
    rng = np.random.default_rng(3)
    for _ in range(50):
        a.step(Q0 + rng.normal(scale=0.01, size=7), rng.normal(scale=0.1, size=7))
    saved = a.state()
    inputs = [(Q0 + rng.normal(scale=0.01, size=7), rng.normal(scale=0.1, size=7)) for _ in range(50)]
    first = [a.step(q, dq).copy() for q, dq in inputs]
    b = nsb.Controller()
    b.restore(saved)
    second = [b.step(q, dq).copy() for q, dq in inputs]
    for x, y in zip(first, second):
        np.testing.assert_array_equal(x, y)
    assert a.state() == b.state()


def test_reset_starts_a_new_run() -> None:
    c = nsb.Controller()
    for _ in range(20):
        c.step(Q0, np.full(7, 0.05))
    c.reset(Q0)
    fresh = nsb.Controller()
    fresh.reset(Q0)
    np.testing.assert_array_equal(c.step(Q0, np.zeros(7)), fresh.step(Q0, np.zeros(7)))
    assert c.report.step_index == 0
    with pytest.raises(nsb.InputError, match="`q`"):
        c.reset(np.zeros(3))


def test_report_fields_rows_and_dict_agree(controller: nsb.Controller) -> None:
    controller.step(Q0, np.full(7, 0.02), wrench=[1, 2, 3, 0.1, 0.2, 0.3])
    report = controller.report
    d = report.as_dict()
    row = controller.report_row()
    columns = nsb.Report.COLUMNS
    assert len(row) == len(columns) == len(set(columns))
    for i, column in enumerate(columns):
        name, _, index = column.partition("[")
        value = d[name][int(index[:-1])] if index else d[name]
        assert row[i] == float(value), column
        attribute = getattr(report, name)
        assert (attribute[int(index[:-1])] if index else attribute) == value
    # The identities the report's storages obey (spec §5).
    assert d["controller_energy"] == pytest.approx(
        d["admittance_energy"] + d["task_potential"] + d["nullspace_potential"] + d["tank_energy"], rel=1e-12
    )
    np.testing.assert_array_equal(report.external_wrench, [1, 2, 3, 0.1, 0.2, 0.3])
    assert report.wrench_measured
    buffer = np.zeros(len(columns))
    assert controller.report_row(out=buffer) is buffer
    np.testing.assert_array_equal(buffer, row)


def test_controller_on_another_robot(panda: nsb.Robot) -> None:
    from conftest import XARM7_TCP, XARM7_URDF

    xarm = nsb.Robot.from_urdf(XARM7_URDF, tcp=XARM7_TCP)
    c = nsb.Controller(xarm, variant="constant", q_desired=np.full(7, 0.2))
    torque = c.step(np.full(7, 0.2), np.zeros(7))
    np.testing.assert_allclose(torque, xarm.gravity(np.full(7, 0.2)), atol=1e-9)
    assert c.robot.name == xarm.name
    assert c.variant == "constant"
