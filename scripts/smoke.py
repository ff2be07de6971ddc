"""API smoke test of an installed nsb (with the ``sim`` extra), for scripts/matrix.sh.

Run with the interpreter of the environment to check, from any directory but the repository's
``python/`` (the installed package must be the one imported). Checks, against identities that do
not use the code under test where they can: the bundled URDF installed in the package and loaded;
``M`` symmetric positive definite and RNEA equal to ``M ddq + C dq + g``; ``J dq`` equal to the
finite difference of the TCP position; the controller step with numpy arrays of several dtypes
and layouts, ``out=`` written in place, a bad argument named in the error and the state left as
it was; an MCAP log read back. Prints one line with the versions; exits non-zero on a failure.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

import nsb


def main() -> None:
    package = Path(nsb.__file__).resolve().parent
    assert "site-packages" in package.parts, f"nsb imported from {package}, not an installed package"
    urdf = Path(nsb.PANDA_URDF)
    assert urdf.is_file() and urdf.is_relative_to(package), urdf

    robot = nsb.Robot()
    rng = np.random.default_rng(7)
    q = 0.5 * (robot.lower_limits + robot.upper_limits) + 0.1 * rng.standard_normal(7)
    dq, ddq = rng.standard_normal(7), rng.standard_normal(7)

    m = robot.mass_matrix(q)
    assert m.shape == (7, 7) and m.dtype == np.float64
    assert np.allclose(m, m.T, rtol=0, atol=1e-12) and np.linalg.eigvalsh(m).min() > 0
    tau = m @ ddq + robot.coriolis(q, dq) @ dq + robot.gravity(q)
    assert np.allclose(robot.rnea(q, dq, ddq), tau, rtol=0, atol=1e-9)
    h = 1e-6
    dp = (robot.tcp_pose(q + h * dq)[0] - robot.tcp_pose(q - h * dq)[0]) / (2 * h)
    assert np.allclose(robot.jacobian(q)[:3] @ dq, dp, rtol=0, atol=1e-6)

    controller = nsb.Controller(robot, variant="bypass")
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    controller.reset(q0)
    first = controller.step(q0, np.zeros(7))
    assert first.shape == (7,) and first.dtype == np.float64 and np.isfinite(first).all()
    out = np.zeros(7)
    strided = np.zeros(14)[::2]  # a non-contiguous input
    controller.step(q0.astype(np.float32), strided, out=out)
    assert np.isfinite(out).all() and np.any(out != 0), out
    assert controller.step(list(q0), [0] * 7).shape == (7,)
    state = controller.state()
    try:
        controller.step(q0, np.full(7, np.nan))
    except nsb.InputError as error:
        assert "dq" in str(error), error
    else:
        raise AssertionError("a NaN dq was accepted")
    assert controller.state() == state

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "smoke.mcap"
        with nsb.Logger(path, controller) as logger:
            for _ in range(50):
                controller.step(q0, np.zeros(7))
                assert logger.push(controller, q0, np.zeros(7), block=True)
        log = nsb.read_log(path)
        assert log.complete and len(log.t) == 50, (log.complete, len(log.t))
        assert np.allclose(log.q[-1], q0)

    import matplotlib
    import mcap
    import mujoco

    versions = {
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "mujoco": mujoco.__version__,
        "matplotlib": matplotlib.__version__,
        "mcap": getattr(mcap, "__version__", "?"),
    }
    print("smoke: ok " + " ".join(f"{k}={v}" for k, v in versions.items()))


if __name__ == "__main__":
    main()
