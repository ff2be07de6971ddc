"""The simulated robot: a MuJoCo model driven by joint torques.

:class:`Plant` wraps an ``MjModel``/``MjData`` pair with a site at the TCP. By default it is
compiled from the same URDF the controller loads (:data:`nsb.PANDA_URDF`), so plant and
controller share one set of kinematic and inertial parameters; any other MuJoCo model works too
(:meth:`Plant.from_model`), given the name of its TCP site.

Torques are applied through ``qfrc_applied`` (no actuators, no joint damping or friction unless
the model has them) and held constant over each :meth:`Plant.step` (zero-order hold), while
MuJoCo integrates the step with its own integrator (RK4 by default). With ``friction``
(``Plant(friction="gaz2019")``: the Panda's identified joint friction, :mod:`nsb.sim.friction`)
the friction torque at the step's start velocity is added to the same hold.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import numpy.typing as npt

import nsb
from nsb.sim.friction import JointFriction, friction_model

if TYPE_CHECKING:
    from nsb.sim.loop import Recording

Array = npt.NDArray[np.float64]

TCP_SITE = "nsb_tcp"
"""Name of the site :func:`compile_urdf` adds at the TCP frame."""


class DivergenceError(nsb.NsbError, ArithmeticError):
    """The co-simulation diverged: MuJoCo flagged a bad state (it then resets the plant
    silently, which would make the run's figures meaningless), or the plant's motion left what
    the controller accepts (its velocity policy). The message says when and why.

    Raised by :func:`nsb.sim.simulate`, it carries the run up to the divergence as
    ``recording`` (the steps that completed; ``q_end``/``dq_end`` the state the controller
    refused or, after a MuJoCo reset, the state the failed step started from), so the lead-up
    can be plotted and checked."""

    recording: Recording | None = None


_DIVERGENCE_WARNINGS = (
    ("BADQACC", "the acceleration became non-finite or huge; MuJoCo reset the plant"),
    ("BADQVEL", "the velocity became non-finite or huge"),
    ("BADQPOS", "the position became non-finite or huge"),
)


def compile_urdf(
    urdf: str | os.PathLike[str] | None = None,
    tcp: str | None = None,
    *,
    timestep: float = 0.001,
    integrator: str = "RK4",
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
    site: str = TCP_SITE,
    locked: Mapping[str, float] | None = None,
    base: str | None = None,
) -> mujoco.MjModel:
    """Compiles ``urdf`` (default: the bundled Panda) so that it matches nsb's rigid-body model.

    Every URDF link stays a body (``fusestatic`` off: MuJoCo's fusing drops the TCP frame and,
    in some versions, merges the rotated Panda hand's inertia wrongly; see
    ``assets/panda/README.md``), inertias come from the URDF only (none from geoms, no
    balancing or bounding), and a site named ``site`` is added at the TCP link's origin.
    ``integrator`` is a MuJoCo integrator name (``"RK4"``, ``"Euler"``, ``"implicit"``,
    ``"implicitfast"``).

    With ``locked`` (``{joint: value}``, e.g. :attr:`nsb.Robot.locked_joints`), each named
    joint is removed and its child body placed at the joint's value, as nsb's loader merges it
    (mimic equalities on removed joints go too). Geoms and mesh assets are dropped (published
    URDFs reference ``package://`` meshes; nsb's model has no contacts). With ``base``, the
    model is moved so that the base link's frame is the world frame (everything above it must
    be locked or fixed).
    """
    if urdf is None:
        urdf = nsb.PANDA_URDF
        tcp = nsb.PANDA_TCP if tcp is None else tcp
    if tcp is None:
        raise ValueError("tcp: name the TCP link of the URDF")
    spec = mujoco.MjSpec.from_file(str(urdf))
    if locked is not None or base is not None:
        _lock_joints(spec, locked or {})
    spec.compiler.fusestatic = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.balanceinertia = False
    spec.compiler.boundmass = 0.0
    spec.compiler.boundinertia = 0.0
    spec.option.gravity = list(gravity)
    spec.option.timestep = float(timestep)
    try:
        spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
    except AttributeError:
        raise ValueError(f"integrator: unknown MuJoCo integrator {integrator!r}") from None
    body = spec.body(tcp)
    if body is None:
        raise ValueError(f"tcp: the URDF has no link named {tcp!r}")
    body.add_site().name = site
    if base is not None:
        _move_base_to_world(spec, base)
    return spec.compile()


def _lock_joints(spec: mujoco.MjSpec, locked: Mapping[str, float]) -> None:
    """Removes the joints named in ``locked``, each child body placed at the joint's value; drops
    every geom and mesh (see :func:`compile_urdf`)."""
    for geom in list(spec.geoms):
        spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    names = set(locked)
    for eq in list(spec.equalities):
        if eq.type == mujoco.mjtEq.mjEQ_JOINT and {eq.name1, eq.name2} & names:
            spec.delete(eq)
    for joint in list(spec.joints):
        if joint.name not in names:
            continue
        value = float(locked[joint.name])
        body = joint.parent
        flat = np.zeros(9)
        mujoco.mju_quat2Mat(flat, np.asarray(body.quat, dtype=float))
        rotation = flat.reshape(3, 3)
        axis = np.asarray(joint.axis, dtype=float)
        axis = axis / np.linalg.norm(axis)
        pivot = np.asarray(joint.pos, dtype=float)
        if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
            turn = np.zeros(4)
            mujoco.mju_axisAngle2Quat(turn, axis, value)
            turn_matrix = np.zeros(9)
            mujoco.mju_quat2Mat(turn_matrix, turn)
            # The body turns about the joint's pivot: x ↦ p + R_turn (x − p) in the body frame.
            shift = pivot - turn_matrix.reshape(3, 3) @ pivot
            quat = np.zeros(4)
            mujoco.mju_mulQuat(quat, np.asarray(body.quat, dtype=float), turn)
            body.pos = np.asarray(body.pos, dtype=float) + rotation @ shift
            body.quat = quat
        elif joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
            body.pos = np.asarray(body.pos, dtype=float) + rotation @ (axis * value)
        else:
            raise ValueError(f"locked: joint {joint.name!r} is neither a hinge nor a slide")
        spec.delete(joint)
    # Bodies that no longer move (welded to the world) never enter the dynamics; MuJoCo still
    # checks their inertia, and published files carry impossible ones (the PR2's sensor mount,
    # TIAGo's antennas): they become massless, as nsb ignores them too.
    for body in spec.worldbody.find_all(mujoco.mjtObj.mjOBJ_BODY):
        ancestor, moves = body, False
        while ancestor is not None and ancestor.name != "world":
            if ancestor.joints:
                moves = True
                break
            ancestor = ancestor.parent
        if not moves:
            body.mass = 0.0
            body.inertia = np.zeros(3)
            body.fullinertia = np.full(6, np.nan)


def _move_base_to_world(spec: mujoco.MjSpec, base: str) -> None:
    """Places the top-level bodies so that the body ``base`` sits at the world origin, unrotated."""
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    b = model.body(base).id
    if model.body_weldid[b] != 0:
        raise ValueError(f"base: link {base!r} moves; lock the joints above it")
    inverse_pos, inverse_quat = np.zeros(3), np.zeros(4)
    mujoco.mju_negPose(inverse_pos, inverse_quat, data.xpos[b], data.xquat[b])
    for top in spec.worldbody.bodies:
        pos, quat = np.zeros(3), np.zeros(4)
        mujoco.mju_mulPose(
            pos, quat, inverse_pos, inverse_quat,
            np.asarray(top.pos, dtype=float), np.asarray(top.quat, dtype=float),
        )  # fmt: skip
        top.pos, top.quat = pos, quat


class Plant:
    """A torque-driven MuJoCo arm with a TCP site.

    ``Plant()`` is the bundled Panda (RK4, 1 ms). ``Plant(urdf, tcp, base=..., locked=...,
    gravity=...)`` takes the options of :meth:`nsb.Robot.from_urdf` and builds the same model:
    the joints nsb locks are locked in MuJoCo at the same values, the base link is the world.
    The joint state is exposed in the controller's joint order (``joint_names``): :attr:`q` and
    :attr:`dq` are copies into preallocated arrays, refreshed after every :meth:`reset` and :meth:`step`, as are the TCP
    pose (:attr:`tcp_position`, :attr:`tcp_rotation`) and Jacobian (:attr:`jacobian`, 6×n,
    rows ``[v; ω]`` in world axes at the site, from ``mj_jacSite``).

    ``friction`` (default None: none) is a joint friction model, a :class:`JointFriction` or a
    name (``"gaz2019"``, the Panda's, :mod:`nsb.sim.friction`). Each :meth:`step` applies
    ``−τ_f(q̇)`` at the step's start velocity on top of the commanded torque, held over the step
    like the controller's torque, and keeps it in :attr:`friction_torque` (``τ_f``, the torque the
    motors would supply). It goes through ``qfrc_applied`` rather than MuJoCo's passive-force
    callback because that callback is process-wide (it would act on every other model, e.g.
    frictionless plants of the same process) and a Python call in each RK4 stage; evaluating it
    once per 1 ms step is stable with a wide margin: dt × the steepest slope (φ1 φ2 / 4) over the
    joint's inertia is at most 0.22 on the bundled Panda (joint 7, the hand: 1.46 N·m·s/rad over
    0.0067 kg·m²), against the explicit limit 2.
    """

    def __init__(
        self,
        urdf: str | os.PathLike[str] | None = None,
        tcp: str | None = None,
        *,
        timestep: float = 0.001,
        integrator: str = "RK4",
        joint_names: Sequence[str] | None = None,
        base: str | None = None,
        locked: Mapping[str, float] | None = None,
        gravity: Sequence[float] | None = None,
        friction: JointFriction | str | None = None,
    ) -> None:
        if urdf is None and base is None and locked is None and gravity is None:
            model = compile_urdf(urdf, tcp, timestep=timestep, integrator=integrator)
        else:
            # One model for controller and plant: nsb's loader decides which joints are locked
            # (every movable joint off the chain, mimic joints at their leader's value) and the
            # base-frame gravity; MuJoCo gets the same.
            if urdf is None or tcp is None:
                raise ValueError("urdf, tcp: name the URDF and its TCP link to lock joints")
            robot = nsb.Robot.from_urdf(
                urdf, tcp, base=base, gravity=gravity,
                locked=None if locked is None else dict(locked),
            )  # fmt: skip
            spec_joints = mujoco.MjSpec.from_file(str(urdf)).joints
            chain = set(robot.joint_names)
            values = robot.locked_joints
            # Joints above the base (ignored by nsb) are locked at 0 too.
            everything = {j.name: values.get(j.name, 0.0) for j in spec_joints if j.name not in chain}
            model = compile_urdf(
                urdf, tcp, timestep=timestep, integrator=integrator,
                gravity=list(robot.gravity_vector), locked=everything, base=robot.base,
            )  # fmt: skip
            joint_names = robot.joint_names if joint_names is None else joint_names
        self._setup(model, TCP_SITE, joint_names, friction)

    @classmethod
    def from_model(
        cls,
        model: mujoco.MjModel,
        site: str,
        joint_names: Sequence[str] | None = None,
        friction: JointFriction | str | None = None,
    ) -> Plant:
        """A plant on a user's MuJoCo ``model`` whose TCP is the site named ``site``.

        ``joint_names`` orders the controlled joints (default: every hinge joint of the model,
        in model order). Other degrees of freedom, if any, stay uncontrolled and unforced.
        ``friction`` acts on the controlled joints, in that order.
        """
        plant = cls.__new__(cls)
        plant._setup(model, site, joint_names, friction)
        return plant

    def _setup(
        self, model: mujoco.MjModel, site: str, joint_names: Sequence[str] | None, friction: JointFriction | str | None
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = int(model.site(site).id)
        if joint_names is None:
            joint_names = [
                model.joint(j).name for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
            ]
        self.joint_names = list(joint_names)
        ids = [model.joint(n).id for n in self.joint_names]
        self.qadr = np.array([model.jnt_qposadr[j] for j in ids], dtype=np.intp)
        self.vadr = np.array([model.jnt_dofadr[j] for j in ids], dtype=np.intp)
        self.dof = len(ids)
        # Fast path (the Panda): the controlled joints are the whole state, in order.
        self._identity = (
            model.nq == model.nv == self.dof
            and np.array_equal(self.qadr, np.arange(self.dof))
            and np.array_equal(self.vadr, np.arange(self.dof))
        )
        self.dt = float(model.opt.timestep)
        self.q = np.zeros(self.dof)
        self.dq = np.zeros(self.dof)
        self.tcp_position = np.zeros(3)
        self.tcp_rotation = np.eye(3)
        self.jacobian = np.zeros((6, self.dof))
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._tau = np.zeros(model.nv)
        self.friction = friction_model(friction, self.dof)
        """The joint friction model, or None."""
        self.friction_torque = np.zeros(self.dof)
        """``τ_f`` of the last step (zero without friction), N·m: the arm felt its negative."""
        self.limit_steps = 0
        """Steps on which a joint-limit constraint was active (``nefc > 0``)."""
        # MuJoCo's counters of the divergence warnings (a view: read every step, cheaply).
        self._warning_ids = [int(getattr(mujoco.mjtWarning, f"mjWARN_{n}")) for n, _ in _DIVERGENCE_WARNINGS]
        low, high = min(self._warning_ids), max(self._warning_ids)
        self._warnings = self.data.warning.number[low : high + 1]

    @property
    def time(self) -> float:
        """Simulation time, s."""
        return float(self.data.time)

    def reset(self, q: npt.ArrayLike, dq: npt.ArrayLike | None = None) -> None:
        """Sets the state (time 0, no applied force) and refreshes the kinematics."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.qadr] = np.asarray(q, dtype=float)
        if dq is not None:
            self.data.qvel[self.vadr] = np.asarray(dq, dtype=float)
        self.limit_steps = 0
        mujoco.mj_forward(self.model, self.data)
        self._refresh()

    def brake(self, q: npt.ArrayLike | None = None, time: float | None = None) -> None:
        """Stops the arm where it is (or at ``q``, and at ``time``, to undo MuJoCo's reset of a
        diverged step): joint velocities zero, the applied forces and the limit counter kept, the
        divergence warnings cleared; as a real arm's reflex stops it after a fault."""
        d = self.data
        if q is not None:
            d.qpos[self.qadr] = np.asarray(q, dtype=float)
        if time is not None:
            d.time = float(time)
        d.qvel[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        self._warnings[:] = 0
        mujoco.mj_forward(self.model, d)
        self._refresh()

    def step(self, tau: Array) -> None:
        """Applies the joint torque ``tau`` (held over the step), advances one timestep and
        refreshes the state, pose and Jacobian."""
        d = self.data
        if self._identity:
            d.qfrc_applied[:] = tau
        else:
            self._tau[:] = 0.0
            self._tau[self.vadr] = tau
            d.qfrc_applied[:] = self._tau
        if self.friction is not None:
            self.friction.torque(self.dq, out=self.friction_torque)
            d.qfrc_applied[self.vadr] -= self.friction_torque
        mujoco.mj_step(self.model, d)
        if d.nefc:
            self.limit_steps += 1
        w = self._warnings
        if w[0] or w[1] or w[2]:  # cheaper than w.any() on 3 elements
            self._diverged()
        # mj_step leaves the derived quantities at the step's start; recompute what we need.
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)
        self._refresh()

    def _diverged(self) -> None:
        numbers = self.data.warning.number
        for (name, what), i in zip(_DIVERGENCE_WARNINGS, self._warning_ids):
            if numbers[i]:
                raise DivergenceError(
                    f"the simulation diverged at t = {self.data.time:.4f} s: {what} "
                    f"(MuJoCo warning {name}); the run's results would be meaningless"
                )

    def _refresh(self) -> None:
        d = self.data
        if self._identity:
            self.q[:] = d.qpos
            self.dq[:] = d.qvel
        else:
            self.q[:] = d.qpos[self.qadr]
            self.dq[:] = d.qvel[self.vadr]
        self.tcp_position[:] = d.site_xpos[self.site_id]
        self.tcp_rotation.flat[:] = d.site_xmat[self.site_id]
        mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, self.site_id)
        if self._identity:
            self.jacobian[:3] = self._jacp
            self.jacobian[3:] = self._jacr
        else:
            self.jacobian[:3] = self._jacp[:, self.vadr]
            self.jacobian[3:] = self._jacr[:, self.vadr]

    def mass_matrix(self) -> Array:
        """Joint-space inertia at the current state (``mj_fullM``), controlled joints only."""
        mujoco.mj_crb(self.model, self.data)
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, self.data, full)
        return full[np.ix_(self.vadr, self.vadr)]

    def kinetic_energy(self) -> float:
        """``½ dqᵀ M dq`` at the current state, J."""
        return 0.5 * float(self.dq @ self.mass_matrix() @ self.dq)
