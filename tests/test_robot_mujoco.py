"""nsb.Robot's dynamics against MuJoCo on the same URDF, and their internal consistency.

For the bundled Panda and the xArm7 test model, at 200+ random states inside the joint limits:
``M`` vs ``mj_fullM``, ``C dq + g`` vs ``qfrc_bias``, ``J`` vs ``mj_jacSite`` at a site placed at
the TCP frame, and the TCP pose vs the site pose; all to 1e-9 norm-relative. Then ``dJ`` vs a
central difference of ``J``, ``dM/dt`` vs ``C + Cᵀ``, RNEA vs ``M ddq + C dq + g`` and
``all_terms`` vs the single-term methods.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt
import pytest
from conftest import XARM7_TCP, XARM7_URDF

import nsb
from nsb.sim.plant import compile_urdf

N_STATES = 200
RTOL = 1e-9

Array = npt.NDArray[np.float64]


def assert_close(actual: Array, expected: Array, rtol: float = RTOL, what: str = "") -> None:
    """``‖a − b‖ ≤ rtol · max(1, ‖b‖)`` (Frobenius/2-norm)."""
    err = float(np.linalg.norm(actual - expected))
    scale = max(1.0, float(np.linalg.norm(expected)))
    assert err <= rtol * scale, f"{what}: ‖a−b‖ = {err:.3e} > {rtol:.0e}·{scale:.3e}"


@dataclass
class Mj:
    """A MuJoCo model of a URDF with a site at the TCP frame."""

    model: mujoco.MjModel
    data: mujoco.MjData
    site: int
    qadr: npt.NDArray[np.int64]  # qpos address of each nsb joint, in nsb's joint order
    vadr: npt.NDArray[np.int64]  # dof address of each nsb joint

    def forward(self, q: Array, dq: Array) -> None:
        """Sets the state and runs MuJoCo's forward pass (kinematics, CRB, bias forces)."""
        self.data.qpos[:] = 0.0
        self.data.qvel[:] = 0.0
        self.data.qpos[self.qadr] = q
        self.data.qvel[self.vadr] = dq
        mujoco.mj_forward(self.model, self.data)

    def mass_matrix(self) -> Array:
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, self.data, full)
        return full[np.ix_(self.vadr, self.vadr)]

    def bias(self) -> Array:
        return np.array(self.data.qfrc_bias[self.vadr])

    def jacobian(self) -> Array:
        jacp = np.zeros((3, self.model.nv))
        jacr = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jacp, jacr, self.site)
        return np.vstack([jacp, jacr])[:, self.vadr]

    def tcp_pose(self) -> tuple[Array, Array]:
        return (
            np.array(self.data.site_xpos[self.site]),
            np.array(self.data.site_xmat[self.site]).reshape(3, 3),
        )


def mujoco_model(urdf: Path, tcp: str, joint_names: list[str]) -> Mj:
    """Compiles ``urdf`` with MuJoCo so that it matches nsb's rigid-body model exactly."""
    # The co-simulation's own compile settings (fusestatic off, URDF inertials only, TCP site):
    # this test is what shows they reproduce nsb's rigid-body model.
    model = compile_urdf(urdf, tcp, site="nsb_tcp")
    # Geoms, if any, are visual meshes only (the Panda's): no contacts, no inertia (the URDF
    # inertials only; the agreement below is what shows it).
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)
    assert model.nv == 7 and model.nq == 7
    assert np.all(model.dof_damping == 0.0)
    assert np.all(model.dof_armature == 0.0)
    assert np.all(model.dof_frictionloss == 0.0)
    qadr = np.array([model.jnt_qposadr[model.joint(n).id] for n in joint_names])
    vadr = np.array([model.jnt_dofadr[model.joint(n).id] for n in joint_names])
    return Mj(model, mujoco.MjData(model), model.site("nsb_tcp").id, qadr, vadr)


ROBOTS: dict[str, Callable[[], tuple[nsb.Robot, Path, str]]] = {
    "panda": lambda: (nsb.Robot(), Path(nsb.PANDA_URDF), nsb.PANDA_TCP),
    "xarm7": lambda: (nsb.Robot.from_urdf(XARM7_URDF, XARM7_TCP), XARM7_URDF, XARM7_TCP),
}


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def pair(request: pytest.FixtureRequest) -> tuple[nsb.Robot, Mj]:
    robot, urdf, tcp = ROBOTS[request.param]()
    return robot, mujoco_model(urdf, tcp, robot.joint_names)


def random_states(robot: nsb.Robot, n: int, seed: int) -> list[tuple[Array, Array, Array]]:
    """``n`` states ``(q, dq, ddq)``: ``q`` uniform inside the limits, ``dq`` within the
    velocity limits, ``ddq`` of a few rad/s²."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.lower_limits, robot.upper_limits
    v = robot.velocity_limits
    return [(rng.uniform(lo, hi), rng.uniform(-v, v), rng.uniform(-5.0, 5.0, 7)) for _ in range(n)]


def test_panda_model_is_the_visual_one() -> None:
    # The agreement tests run on the plant's model with the Panda's meshes (assets/panda/meshes,
    # found next to the installed URDF): 18 meshes on 20 visual geoms, none colliding.
    model = compile_urdf()
    assert model.nmesh == 18 and model.ngeom == 20
    assert np.all(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)
    meshes = Path(nsb.PANDA_URDF).parent / "meshes"
    assert len(list(meshes.glob("*.stl"))) == 18


def test_robot_matches_urdf(pair: tuple[nsb.Robot, Mj]) -> None:
    robot, mj = pair
    assert robot.dof == 7
    assert len(robot.joint_names) == 7
    assert np.all(robot.lower_limits < robot.upper_limits)
    assert_close(
        np.array(mj.model.jnt_range[[mj.model.joint(n).id for n in robot.joint_names]]),
        np.column_stack([robot.lower_limits, robot.upper_limits]),
        what="joint ranges",
    )
    # Bodies welded to the world (weldid 0) do not move; the rest is the moving mass.
    moving = mj.model.body_weldid != 0
    assert robot.total_mass == pytest.approx(float(np.sum(mj.model.body_mass[moving])), rel=1e-12)


def test_against_mujoco(pair: tuple[nsb.Robot, Mj]) -> None:
    robot, mj = pair
    for i, (q, dq, _) in enumerate(random_states(robot, N_STATES, seed=1)):
        mj.forward(q, dq)
        tag = f"state {i}"
        M, C, g, J, _dJ = robot.all_terms(q, dq)
        assert_close(M, mj.mass_matrix(), what=f"{tag} M")
        assert_close(C @ dq + g, mj.bias(), what=f"{tag} C dq + g")
        assert_close(J, mj.jacobian(), what=f"{tag} J")
        p, R = robot.tcp_pose(q)
        p_mj, R_mj = mj.tcp_pose()
        assert_close(p, p_mj, what=f"{tag} p")
        assert_close(R, R_mj, what=f"{tag} R")
        # The single-term methods agree with MuJoCo as well.
        assert_close(robot.mass_matrix(q), mj.mass_matrix(), what=f"{tag} mass_matrix")
        assert_close(robot.coriolis(q, dq) @ dq + robot.gravity(q), mj.bias(), what=f"{tag} coriolis")
        assert_close(robot.jacobian(q), mj.jacobian(), what=f"{tag} jacobian")
        # Gravity alone: MuJoCo's bias at zero velocity.
        if i % 10 == 0:
            mj.forward(q, np.zeros(7))
            assert_close(robot.gravity(q), mj.bias(), what=f"{tag} g")


def test_jacobian_dot_is_derivative_of_jacobian(pair: tuple[nsb.Robot, Mj]) -> None:
    robot, _ = pair
    h = 1e-6
    for q, dq, _ in random_states(robot, 50, seed=2):
        fd = (robot.jacobian(q + h * dq) - robot.jacobian(q - h * dq)) / (2 * h)
        assert_close(robot.jacobian_dot(q, dq), fd, rtol=1e-6, what="dJ")


def test_mass_matrix_derivative_is_c_plus_ct(pair: tuple[nsb.Robot, Mj]) -> None:
    robot, _ = pair
    h = 1e-6
    for q, dq, _ in random_states(robot, 50, seed=3):
        fd = (robot.mass_matrix(q + h * dq) - robot.mass_matrix(q - h * dq)) / (2 * h)
        C = robot.coriolis(q, dq)
        assert_close(C + C.T, fd, rtol=1e-6, what="dM/dt")


def test_rnea_and_all_terms_are_consistent(pair: tuple[nsb.Robot, Mj]) -> None:
    robot, _ = pair
    for q, dq, ddq in random_states(robot, 50, seed=4):
        M, C, g, J, dJ = robot.all_terms(q, dq)
        assert_close(robot.rnea(q, dq, ddq), M @ ddq + C @ dq + g, rtol=1e-12, what="rnea")
        assert_close(M, M.T, rtol=1e-14, what="M symmetric")
        assert np.all(np.linalg.eigvalsh(M) > 0.0)
        assert_close(M, robot.mass_matrix(q), rtol=1e-13, what="all_terms M")
        assert_close(C, robot.coriolis(q, dq), rtol=1e-13, what="all_terms C")
        assert_close(g, robot.gravity(q), rtol=1e-13, what="all_terms g")
        assert_close(J, robot.jacobian(q), rtol=1e-13, what="all_terms J")
        assert_close(dJ, robot.jacobian_dot(q, dq), rtol=1e-13, what="all_terms dJ")


def test_outputs_are_c_contiguous_float64(panda: nsb.Robot) -> None:
    q = 0.5 * (panda.lower_limits + panda.upper_limits)
    dq = np.full(7, 0.1)
    outputs = [
        *panda.all_terms(q, dq),
        *panda.tcp_pose(q),
        panda.mass_matrix(q),
        panda.coriolis(q, dq),
        panda.gravity(q),
        panda.jacobian(q),
        panda.jacobian_dot(q, dq),
        panda.rnea(q, dq, dq),
        panda.lower_limits,
        panda.upper_limits,
        panda.effort_limits,
        panda.velocity_limits,
    ]
    for a in outputs:
        assert isinstance(a, np.ndarray)
        assert a.dtype == np.float64
        assert a.flags.c_contiguous
    shapes = [a.shape for a in panda.all_terms(q, dq)]
    assert shapes == [(7, 7), (7, 7), (7,), (6, 7), (6, 7)]


def test_inputs_of_any_real_sequence_type(panda: nsb.Robot) -> None:
    q = 0.5 * (panda.lower_limits + panda.upper_limits)
    expected = panda.gravity(q)
    for variant in (
        list(q),
        tuple(q),
        np.ascontiguousarray(np.repeat(q, 2)[::2]),
        np.repeat(q, 2)[::2],  # strided view
    ):
        assert_close(panda.gravity(variant), expected, rtol=1e-15, what=type(variant).__name__)
    assert_close(panda.gravity(np.zeros(7, dtype=np.int64)), panda.gravity([0.0] * 7), rtol=0.0)
    q32 = q.astype(np.float32)
    assert_close(panda.gravity(q32), panda.gravity(q32.astype(np.float64)), rtol=0.0)


def test_panda_summary(panda: nsb.Robot) -> None:
    assert panda.name == "panda"
    assert panda.tcp == nsb.PANDA_TCP == "panda_hand_tcp"
    assert panda.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    assert Path(nsb.PANDA_URDF).is_file()
    assert "site-packages" in str(nsb.PANDA_URDF)
    # The TCP at q = 0 (assets/panda/README.md).
    p, R = panda.tcp_pose(np.zeros(7))
    assert_close(p, np.array([0.088, 0.0, 0.8226]), rtol=1e-12, what="p at q=0")
    assert_close(R @ np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]), rtol=1e-12)
