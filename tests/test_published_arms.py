"""Published URDFs, loaded unedited from the installed ``example-robot-data`` package.

For each 7-joint arm, ``nsb.Robot.from_urdf`` with a choice of TCP and locked joints is compared
with Pinocchio's ``buildModelFromUrdf`` + ``buildReducedModel`` of the same file with the same
locked values: ``M``, ``C``, ``g``, ``J``, ``dJ`` and the TCP pose agree to 1e-9 (norm-relative)
on 100 random states per arm, continuous joints included (sampled over ``[-2π, 2π]``, beyond a
turn). Which joints form the chain and what the locked joints' values are (mimic joints from
their leaders) is worked out here from the URDF's XML, independently of nsb, and compared with
``Robot.joint_names`` and ``Robot.locked_joints``.
"""

from __future__ import annotations

import importlib.metadata
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin  # in the test extra: a missing install must fail, not skip
import pytest

import nsb

Array = npt.NDArray[np.float64]

N_STATES = 100
RTOL = 1e-9


def robots_dir() -> Path:
    """The ``robots`` folder of the installed example-robot-data (a cmeel wheel)."""
    dist = importlib.metadata.distribution("example-robot-data")
    path = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    assert path.is_dir(), path
    return path


@dataclass(frozen=True)
class Arm:
    """A published arm and the call that loads it."""

    file: str
    tcp: str
    locked: dict[str, float] = field(default_factory=dict)


ARMS: dict[str, Arm] = {
    # Fingers (finger_joint2 mimics finger_joint1) locked open; the TCP between the fingertips.
    "panda": Arm("panda_description/urdf/panda.urdf", "panda_hand_tcp", {"panda_finger_joint1": 0.04}),
    "xarm7": Arm("xarm_description/urdf/xarm7.urdf", "link_eef"),
    # Left arm; the right arm, head and (mimic) grippers are locked at 0.
    "baxter_left": Arm("baxter_description/urdf/baxter.urdf", "left_gripper"),
    # Right arm: the torso lift (prismatic, on the path) locked; forearm and wrist roll are
    # continuous; the other arm, head, casters and (mimic) gripper locked at 0.
    "pr2_right": Arm("pr2_description/urdf/pr2.urdf", "r_gripper_tool_frame", {"torso_lift_joint": 0.15}),
    # Torso lift locked; the hand's fingers (mimic joints) and the head at 0.
    "tiago": Arm("tiago_description/robots/tiago.urdf", "arm_tool_link", {"torso_lift_joint": 0.2}),
    # Left arm of the humanoid with its two torso joints locked (legs, right arm, head at 0).
    "talos_left": Arm(
        "talos_data/robots/talos_reduced.urdf",
        "gripper_left_base_link",
        {"torso_1_joint": 0.3, "torso_2_joint": -0.2},
    ),
}


# --- the oracle's reading of the URDF ----------------------------------------------------------


@dataclass
class UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    mimic: tuple[str, float, float] | None
    limits: tuple[float, float] | None


def read_joints(path: Path) -> dict[str, UrdfJoint]:
    joints = {}
    for j in ET.parse(path).getroot().findall("joint"):
        mimic = j.find("mimic")
        limit = j.find("limit")
        joints[j.attrib["name"]] = UrdfJoint(
            j.attrib["name"],
            j.attrib["type"],
            j.find("parent").attrib["link"],  # type: ignore[union-attr]
            j.find("child").attrib["link"],  # type: ignore[union-attr]
            None
            if mimic is None
            else (
                mimic.attrib["joint"],
                float(mimic.get("multiplier", 1.0)),
                float(mimic.get("offset", 0.0)),
            ),
            None
            if limit is None or j.attrib["type"] == "continuous"
            else (float(limit.get("lower", 0.0)), float(limit.get("upper", 0.0))),
        )
    return joints


def expected_reduction(path: Path, arm: Arm) -> tuple[list[str], dict[str, float]]:
    """The chain (movable joints from the root to the TCP, less the locked ones) and the value of
    every other movable joint (named, mimicking its leader, or 0)."""
    joints = read_joints(path)
    by_child = {j.child: j for j in joints.values()}
    path_joints = []
    link = arm.tcp
    while link in by_child:
        j = by_child[link]
        path_joints.append(j)
        link = j.parent
    chain = [j.name for j in reversed(path_joints) if j.type != "fixed" and j.name not in arm.locked]

    def value(name: str) -> float:
        j = joints[name]
        if j.mimic is not None:
            leader, multiplier, offset = j.mimic
            return multiplier * value(leader) + offset
        return arm.locked.get(name, 0.0)

    locked = {n: value(n) for n, j in joints.items() if j.type != "fixed" and n not in chain}
    return chain, locked


# --- Pinocchio -------------------------------------------------------------------------------


class Reduced:
    """Pinocchio's reduced model of ``path`` with ``locked`` joints at their values."""

    def __init__(self, path: Path, tcp: str, locked: dict[str, float]) -> None:
        full = pin.buildModelFromUrdf(str(path))
        q_ref = pin.neutral(full)
        ids = []
        for name, v in locked.items():
            jid = full.getJointId(name)
            assert jid < full.njoints, name
            jm = full.joints[jid]
            if jm.nq == 2:  # continuous joint: (cos, sin)
                q_ref[jm.idx_q : jm.idx_q + 2] = [math.cos(v), math.sin(v)]
            else:
                q_ref[jm.idx_q] = v
            ids.append(jid)
        self.model = pin.buildReducedModel(full, sorted(ids), q_ref)
        self.data = self.model.createData()
        assert self.model.nv == 7
        self.names = [self.model.names[i] for i in range(1, self.model.njoints)]
        self.fid = self.model.getFrameId(tcp, pin.BODY)
        assert self.fid < self.model.nframes, tcp

    def config(self, q: Array) -> Array:
        """Pinocchio's configuration vector of joint angles ``q`` (continuous: cos, sin)."""
        out = []
        for i, jm in enumerate(self.model.joints[1:]):
            out.extend([math.cos(q[i]), math.sin(q[i])] if jm.nq == 2 else [q[i]])
        return np.array(out)

    def terms(self, q: Array, dq: Array) -> tuple[Array, ...]:
        model, data, fid = self.model, self.data, self.fid
        qp = self.config(q)
        pin.computeAllTerms(model, data, qp, dq)
        C = pin.computeCoriolisMatrix(model, data, qp, dq).copy()
        pin.computeJointJacobiansTimeVariation(model, data, qp, dq)
        M = np.triu(data.M) + np.triu(data.M, 1).T
        g = data.g.copy()
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        dJ = pin.getFrameJacobianTimeVariation(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        oMf = pin.updateFramePlacement(model, data, fid)
        return M, C, g, J, dJ, oMf.translation.copy(), oMf.rotation.copy()

    def moving_mass(self) -> float:
        return float(sum(self.model.inertias[i].mass for i in range(1, self.model.njoints)))


def relative_error(a: Array, b: Array) -> float:
    scale = float(np.linalg.norm(b))
    return float(np.linalg.norm(a - b)) / max(scale, 1e-300)


@pytest.fixture(scope="module", params=sorted(ARMS))
def arm(request: pytest.FixtureRequest) -> tuple[str, Arm, Path]:
    arm = ARMS[request.param]
    return request.param, arm, robots_dir() / arm.file


def test_the_files_are_published_and_unedited(arm: tuple[str, Arm, Path]) -> None:
    """They come from the installed package, as its RECORD lists them (hash checked)."""
    _, _, path = arm
    dist = importlib.metadata.distribution("example-robot-data")
    files = {str(f): f for f in dist.files or []}
    rel = str(path.relative_to(Path(str(dist.locate_file(""))).resolve()))
    assert rel in files, rel
    entry = files[rel]
    assert entry.hash is not None
    import base64
    import hashlib

    digest = hashlib.new(entry.hash.mode, path.read_bytes()).digest()
    assert base64.urlsafe_b64encode(digest).rstrip(b"=").decode() == entry.hash.value


def test_chain_and_locks(arm: tuple[str, Arm, Path]) -> None:
    _, spec, path = arm
    robot = nsb.Robot.from_urdf(path, spec.tcp, locked=spec.locked)
    chain, locked = expected_reduction(path, spec)
    assert robot.joint_names == chain
    assert robot.locked_joints == pytest.approx(locked, rel=1e-15, abs=0.0)
    assert list(robot.locked_joints) == list(locked)  # URDF order
    root = ET.parse(path).getroot()
    children = {j.find("child").attrib["link"] for j in root.findall("joint")}  # type: ignore[union-attr]
    assert robot.base == next(lk.attrib["name"] for lk in root.findall("link") if lk.attrib["name"] not in children)
    assert robot.tcp == spec.tcp


def test_against_pinocchio_reduced_model(arm: tuple[str, Arm, Path]) -> None:
    name, spec, path = arm
    robot = nsb.Robot.from_urdf(path, spec.tcp, locked=spec.locked)
    chain, locked = expected_reduction(path, spec)
    ref = Reduced(path, spec.tcp, locked)
    assert ref.names == chain
    assert robot.total_mass == pytest.approx(ref.moving_mass(), rel=1e-12)
    rng = np.random.default_rng(sum(map(ord, name)))
    lo, hi = robot.lower_limits.copy(), robot.upper_limits.copy()
    continuous = ~np.isfinite(lo)
    assert np.array_equal(continuous, ~np.isfinite(hi))
    lo[continuous], hi[continuous] = -2 * np.pi, 2 * np.pi
    v = robot.velocity_limits
    worst: dict[str, float] = {}
    labels = ("M", "C", "g", "J", "dJ", "p", "R")
    for i in range(N_STATES):
        q, dq = rng.uniform(lo, hi), rng.uniform(-v, v)
        M, C, g, J, dJ = robot.all_terms(q, dq)
        p, R = robot.tcp_pose(q)
        for label, a, b in zip(labels, (M, C, g, J, dJ, p, R), ref.terms(q, dq)):
            err = relative_error(a, b)
            worst[label] = max(worst.get(label, 0.0), err)
            assert err <= RTOL, f"{name} state {i} {label}: relative error {err:.2e}"
    print(f"{name}: worst relative error " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))


# --- the MuJoCo plant of the same file -------------------------------------------------------

# The arms again with another base: Talos's left arm from its torso (the torso joints and the
# legs are above it, ignored), its torso tilted, so gravity in the base frame is given.
BASES: dict[str, tuple[Arm, str, list[float]]] = {
    "talos_from_torso": (
        Arm("talos_data/robots/talos_reduced.urdf", "gripper_left_base_link"),
        "torso_2_link",
        [0.0, -1.0, -9.76],
    ),
}


@pytest.mark.parametrize("name", sorted(ARMS) + sorted(BASES))
def test_plant_is_the_same_model(name: str) -> None:
    """``nsb.sim.Plant`` with the same options: MuJoCo's ``M``, ``qfrc_bias`` (``C dq + g``) and
    TCP site agree with nsb to 1e-9 on 20 random states (gravity included)."""
    from nsb.sim import Plant

    if name in ARMS:
        arm, base, gravity = ARMS[name], None, None
    else:
        arm, base, gravity = BASES[name]
    path = robots_dir() / arm.file
    robot = nsb.Robot.from_urdf(path, arm.tcp, base=base, locked=arm.locked, gravity=gravity)
    plant = Plant(path, arm.tcp, base=base, locked=arm.locked, gravity=gravity)
    assert plant.model.nq == plant.model.nv == 7
    assert plant.joint_names == robot.joint_names
    if base is not None:
        assert robot.base == base
        assert set(robot.locked_joints).isdisjoint({"torso_1_joint", "torso_2_joint"})
    rng = np.random.default_rng(3)
    lo, hi = robot.lower_limits.copy(), robot.upper_limits.copy()
    continuous = ~np.isfinite(lo)
    lo[continuous], hi[continuous] = -2 * np.pi, 2 * np.pi
    for i in range(20):
        q, dq = rng.uniform(lo, hi), rng.uniform(-1.0, 1.0, 7)
        plant.reset(q, dq)
        M = robot.mass_matrix(q)
        bias = robot.coriolis(q, dq) @ dq + robot.gravity(q)
        p, R = robot.tcp_pose(q)
        assert relative_error(plant.mass_matrix(), M) <= RTOL, f"{name} state {i} M"
        assert relative_error(plant.data.qfrc_bias[plant.vadr], bias) <= RTOL, f"{name} state {i} bias"
        assert relative_error(plant.tcp_position, p) <= RTOL, f"{name} state {i} p"
        assert relative_error(plant.tcp_rotation, R) <= RTOL, f"{name} state {i} R"
        assert relative_error(plant.jacobian, robot.jacobian(q)) <= RTOL, f"{name} state {i} J"


# --- options and errors of the loader, from Python --------------------------------------------


def test_loader_options_errors() -> None:
    panda = robots_dir() / ARMS["panda"].file
    tcp = ARMS["panda"].tcp
    with pytest.raises(nsb.UrdfError, match="joint 'no_such_joint'.*not in the URDF"):
        nsb.Robot.from_urdf(panda, tcp, locked={"no_such_joint": 0.0})
    with pytest.raises(nsb.UrdfError, match="joint 'panda_finger_joint1'.*outside its limits"):
        nsb.Robot.from_urdf(panda, tcp, locked={"panda_finger_joint1": 0.5})
    with pytest.raises(nsb.UrdfError, match="joint 'panda_finger_joint2'.*mimics"):
        nsb.Robot.from_urdf(panda, tcp, locked={"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.0})
    with pytest.raises(nsb.UrdfError, match="link 'panda_leftfinger'.*8 movable joints.*lock 1"):
        nsb.Robot.from_urdf(panda, "panda_leftfinger")
    with pytest.raises(nsb.UrdfError, match="link 'nowhere'"):
        nsb.Robot.from_urdf(panda, tcp, base="nowhere")
    with pytest.raises(nsb.InputError, match="`gravity`"):
        nsb.Robot.from_urdf(panda, tcp, gravity=[0.0, float("nan"), -9.81])
    with pytest.raises(nsb.InputError, match="`gravity`"):
        nsb.Robot.from_urdf(panda, tcp, gravity=[0.0, -9.81])
    with pytest.raises(nsb.UrdfError, match="gravity"):
        nsb.Robot.from_urdf(panda, tcp, gravity=[0.0, 0.0, -1e300])
    with pytest.raises(TypeError, match="locked"):
        nsb.Robot.from_urdf(panda, tcp, locked={"panda_finger_joint1": "open"})  # type: ignore[dict-item]
    # The PR2's torso lift is on the path: without locking it, the error says what to lock.
    pr2 = robots_dir() / ARMS["pr2_right"].file
    with pytest.raises(nsb.UrdfError, match="8 movable joints.*'torso_lift_joint' \\(prismatic\\)"):
        nsb.Robot.from_urdf(pr2, "r_gripper_tool_frame")
    # Options work from text as well, and the gravity vector is the model's.
    robot = nsb.Robot.from_urdf_string(
        panda.read_text(), tcp, locked={"panda_finger_joint1": 0.04}, gravity=[0.0, -9.81, 0.0]
    )
    assert list(robot.gravity_vector) == [0.0, -9.81, 0.0]
    assert robot.locked_joints == {"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04}


def test_absurd_numbers_and_chain_mimic_are_refused(panda_urdf_text: str) -> None:
    """Issue 12 items 13 and 14, through the binding (both loaded on main)."""
    far = panda_urdf_text.replace('xyz="0 -0.316 0"', 'xyz="0 -1e300 0"', 1)
    with pytest.raises(nsb.UrdfError, match="joint 'panda_joint3'"):
        nsb.Robot.from_urdf_string(far, nsb.PANDA_TCP)
    heavy = panda_urdf_text.replace('<mass value="3.228604"/>', '<mass value="1e300"/>', 1)
    with pytest.raises(nsb.UrdfError, match="link 'panda_link3'"):
        nsb.Robot.from_urdf_string(heavy, nsb.PANDA_TCP)
    start = panda_urdf_text.index('<joint name="panda_joint2"')
    end = panda_urdf_text.index("</joint>", start)
    mimic = panda_urdf_text[:end] + '<mimic joint="panda_joint1"/>' + panda_urdf_text[end:]
    with pytest.raises(nsb.UrdfError, match="joint 'panda_joint2'.*mimics joint 'panda_joint1'"):
        nsb.Robot.from_urdf_string(mimic, nsb.PANDA_TCP)


def test_continuous_joints_in_the_controller() -> None:
    """The PR2's continuous forearm and wrist rolls (limits ±inf): the controller steps with
    finite torque from a pose more than a turn away, and nsb info prints finite numbers."""
    arm = ARMS["pr2_right"]
    path = robots_dir() / arm.file
    robot = nsb.Robot.from_urdf(path, arm.tcp, locked=arm.locked)
    assert list(np.isinf(robot.lower_limits)) == [False] * 4 + [True, False, True]
    q = np.array([-0.5, 0.3, -1.0, -1.2, 7.5, -1.0, -8.0])
    controller = nsb.Controller(robot, variant="bypass", q_desired=[-0.5, 0.3, -1.0, -1.2, 0, -1, 0])
    controller.reset(q)
    for _ in range(200):
        tau = controller.step(q, np.zeros(7))
        assert np.all(np.isfinite(tau))
    assert np.all(np.abs(tau) <= robot.effort_limits)
    import contextlib
    import io

    from nsb.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(["info", "--urdf", str(path), "--tcp", arm.tcp, "--lock", "torso_lift_joint=0.15"])
    assert status == 0
    text = out.getvalue()
    assert "nan" not in text.lower() and "torso_lift_joint=0.15" in text, text


def test_experiment_on_the_published_panda(tmp_path: Path) -> None:
    """``nsb experiment --urdf`` on example-robot-data's Panda, fingers locked at 0.04 m: the
    paper's conclusion holds. Shortened to 12 s (the first six sides of the hexagon; the largest
    tank drawdown of the full 30 s run happens within them): drawdown cut ≥ 10×, human work
    within 5 %. The README has the full run's numbers."""
    import json

    from nsb.cli import main

    arm = ARMS["panda"]
    status = main(
        [
            "experiment", "--urdf", str(robots_dir() / arm.file), "--tcp", arm.tcp,
            "--lock", "panda_finger_joint1=0.04", "--q0", "0,-0.3,0,-2.2,0,2.0,0.785",
            "--duration", "12", "--out", str(tmp_path), "--no-plots", "--quiet",
        ]
    )  # fmt: skip
    assert status == 0
    runs = json.loads((tmp_path / "summary.json").read_text())["runs"]
    const, bypass = runs["constant"], runs["bypass"]
    assert const["non_passive_energy"] >= 10 * bypass["non_passive_energy"]
    assert const["non_passive_energy"] > 0.5  # the constant-gain run does draw the tank down
    work_c, work_b = const["human_work_end"], bypass["human_work_end"]
    assert work_c > 0.1 and abs(work_c - work_b) <= 0.05 * work_c
    for run in (const, bypass):
        assert run["tank_empty_steps"] == 0 and run["singular_steps"] == 0
        assert run["joint_limit_steps"] == 0
