"""An independent numpy + Pinocchio implementation of the nsb controller (spec §2–§5).

Written from ``docs/spec/controller.md`` as a user without nsb would write it: the
robot terms come from Pinocchio (``pin``), everything else is plain numpy, following the
spec's formulas literally (explicit inverses where the formula has one). It serves two
purposes: an oracle for nsb's torques and reports (``tests/test_reference_controller.py``),
and the "Python + Pinocchio" baseline of ``bench/pinocchio_bench.py``.

Where the spec leaves a choice, this follows the choice that nsb's documentation states
(doc comments of ``crates/nsb-core/src/books.rs`` and ``nullspace.rs``, not their code):

* ``α`` counts a negative tank as empty: ``α = β / (β + max(E_t, 0)/E_t,max)``, ``½`` if both 0.
* A full tank refuses the part of a charge that would leave ``E_t`` above ``E_t,max`` at the
  end of the step, the budget deficit included; a draw is never refused.
* β capped: ``β = β_max``, ``w2 = β_max (β_max w1)``.
* ``tank_share="implicit"`` (§5c): ``α`` solves ``α = share(β(w2 + dt(−B + (1 − α)D)))``, here
  by bisection over ``[0, 1]`` (nsb solves a cubic for β by Newton's method); ``w1 = 0`` keeps
  eq. 15 at the kept β; an empty tank gives 1 while ``w2 + dt(D − B) > 0``, else ½.
* The sign of the cofactor vector ``z`` is kept continuous with the last good ``Z``.
* Singular pose (``‖z‖ < manipulability_min`` or ``J M⁻¹ Jᵀ`` not positive definite): ``Z`` is
  the last good one, ``dZ = dN = 0``, ``μ = 0`` (no ``τμ``), the null-space torque is dropped,
  and ``Λx = (J M⁻¹ Jᵀ + δ I)⁻¹`` with ``δ = 0.01 · max(1, tr J M⁻¹ Jᵀ)``, as nullspace.rs
  documents it (tr ≈ 176 1/kg at the Panda's stretched pose).

Usage::

    ctrl = ReferenceController(variant="bypass")      # or "constant"
    tau = ctrl.step(q, dq)                            # observer estimate
    tau = ctrl.step(q, dq, wrench)                    # measured wrench [f; m], world axes
    ctrl.report["tank_energy"], ctrl.report["beta"]   # same names as nsb.Report
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

Array = npt.NDArray[np.float64]

PANDA_TCP = "panda_hand_tcp"
SINGULAR_DAMPING = 0.01  # δ of Λx at a singular pose (nullspace.rs docs), 1/kg
MANIPULABILITY_FLOOR = 1e-150  # spec §7: ‖z‖ at or below is singular (‖z‖ is inexact there)


def gain(value: Any, n: int) -> Array:
    """A scalar (k·I), a diagonal (n values) or a full n×n matrix, as an n×n matrix."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return float(a) * np.eye(n)
    if a.ndim == 1:
        assert a.shape == (n,)
        return np.diag(a)
    assert a.shape == (n, n)
    return a.copy()


@dataclass
class Params:
    """The paper's defaults (spec §6, Table I)."""

    virtual_mass: Any = 1.0
    virtual_damping: Any = 10.0
    observer_gain: Any = 10.0
    task_velocity_gain: Any = 10.0  # K_ap
    task_position_gain: Any = 10.0  # K_ai
    nullspace_stiffness: Any = 2.0  # K_np
    nullspace_damping: Any = 2.0  # K_nd
    tank_initial: float = 10.0
    tank_max: float = 20.0
    q_desired: Any = (0.0, 0.0, 0.0, -0.5 * np.pi, 0.0, 0.8 * np.pi, 0.0)
    beta_max: float = 4.0
    dt: float = 0.001
    torque_rate_max: float = 1000.0
    manipulability_min: float = 1e-4
    tank_share: str = "paper"  # §5c: "paper" (α at this step's β) or "implicit"


class PinocchioRobot:
    """``M, C, g, J, dJ`` and the TCP pose from Pinocchio, in the spec's conventions."""

    def __init__(self, urdf: str | Path, tcp: str = PANDA_TCP) -> None:
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        assert self.model.nv == 7 and self.model.nq == 7
        self.fid = self.model.getFrameId(tcp)
        assert self.fid < self.model.nframes, f"no frame {tcp!r}"
        self.effort = np.array(self.model.effortLimit)

    def terms(self, q: Array, dq: Array) -> tuple[Array, Array, Array, Array, Array]:
        """``(M, C, g, J, dJ)``; ``J`` is ``[v; ω]`` of the TCP point in world axes."""
        model, data, fid = self.model, self.data, self.fid
        pin.computeAllTerms(model, data, q, dq)
        C = pin.computeCoriolisMatrix(model, data, q, dq).copy()
        pin.computeJointJacobiansTimeVariation(model, data, q, dq)
        M = np.triu(data.M) + np.triu(data.M, 1).T  # Pinocchio may fill only the upper part
        g = data.g.copy()
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        dJ = pin.getFrameJacobianTimeVariation(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        return M, C, g, J, dJ

    def tcp_pose(self) -> tuple[Array, Array]:
        """TCP ``(p, R)`` at the ``q`` of the last :meth:`terms` call."""
        oMf = pin.updateFramePlacement(self.model, self.data, self.fid)
        return oMf.translation.copy(), oMf.rotation.copy()


def implicit_share(
    share: Callable[[float], float], w1: float, w2: float, B: float, D: float, dt: float, beta_max: float
) -> float:
    """§5c: the α ∈ [0, 1] with α = share(β(w2 + dt(−B + (1 − α)D))), β(w) = min(√(max(w, 0)/w1),
    β_max), by bisection (α − share(β(w2'(α))) rises with α; its one sign change)."""

    def h(a: float) -> float:
        w = w2 + dt * (-B + (1.0 - a) * D)
        return a - share(min(np.sqrt(max(w, 0.0) / w1), beta_max))

    if h(0.0) >= 0.0:
        return 0.0
    low, high = 0.0, 1.0
    while True:
        middle = 0.5 * (low + high)
        if middle <= low or middle >= high:
            return middle
        if h(middle) < 0.0:
            low = middle
        else:
            high = middle


def cofactor_z(J: Array, dJ: Array) -> tuple[Array, Array]:
    """``z_i = (−1)^i det(J without column i)`` and its time derivative along ``dJ``.

    ``d det(A) = Σ_k det(A with column k replaced by dA's column k)`` (the sum over columns,
    which stays exact where ``A`` itself is singular).
    """
    n = J.shape[1]
    signs = np.array([(-1.0) ** i for i in range(n)])
    minors = np.stack([np.delete(J, i, axis=1) for i in range(n)])  # (7, 6, 6)
    dminors = np.stack([np.delete(dJ, i, axis=1) for i in range(n)])
    z = signs * np.linalg.det(minors)
    m = minors.shape[2]
    replaced = np.repeat(minors[:, None, :, :], m, axis=1)  # (7, 6, 6, 6)
    for k in range(m):
        replaced[:, k, :, k] = dminors[:, :, k]
    dz = signs * np.linalg.det(replaced).sum(axis=1)
    return z, dz


def so3_exp(w: Array) -> Array:
    return np.array(pin.exp3(w))


def so3_log(R: Array) -> Array:
    return np.array(pin.log3(R))


class ReferenceController:
    """The bypass controller (``variant="bypass"``) or its constant-gain baseline."""

    def __init__(
        self,
        urdf: str | Path | None = None,
        tcp: str = PANDA_TCP,
        variant: str = "bypass",
        **params: Any,
    ) -> None:
        if urdf is None:
            import nsb  # only for the path of the bundled URDF

            urdf = nsb.PANDA_URDF
        assert variant in ("bypass", "constant")
        self.variant = variant
        self.robot = PinocchioRobot(urdf, tcp)
        p = Params(**params)
        self.p = p
        self.dt = float(p.dt)
        self.Lam_bar = gain(p.virtual_mass, 6)
        self.Lam_bar_inv = np.linalg.inv(self.Lam_bar)
        self.mu_bar = gain(p.virtual_damping, 6)
        self.K_O = gain(p.observer_gain, 7)
        self.K_ap = gain(p.task_velocity_gain, 6)
        self.K_ai = gain(p.task_position_gain, 6)
        self.K_np = gain(p.nullspace_stiffness, 7)
        self.K_nd = gain(p.nullspace_damping, 7)
        self.q_d = np.asarray(p.q_desired, dtype=float)
        self.first = True
        self.report: dict[str, Any] = {}

    # -- §2 ---------------------------------------------------------------------------------
    def nullspace(self, M: Array, C: Array, J: Array, dJ: Array, dq: Array) -> dict[str, Any]:
        """Null-space coordinates and the decoupling torque (spec §2, §7)."""
        Minv = np.linalg.inv(M)
        z, dz = cofactor_z(J, dJ)
        if self.Z_prev is not None and float(z @ self.Z_prev) < 0.0:
            z, dz = -z, -dz  # keep the sign of the cofactor vector continuous
        norm_z = float(np.linalg.norm(z))
        A = J @ Minv @ J.T
        try:
            np.linalg.cholesky(A)
            pd = True
        except np.linalg.LinAlgError:
            pd = False
        # Spec §7: ‖z‖ below MANIPULABILITY_FLOOR is singular whatever manipulability_min.
        singular = not (norm_z >= max(self.p.manipulability_min, MANIPULABILITY_FLOOR)) or not pd
        if singular:
            if self.Z_prev is not None:
                Z = self.Z_prev
            else:  # a run started singular: z/‖z‖ where ‖z‖ is exact, else Z = 0 (spec §7)
                Z = z / norm_z if norm_z > MANIPULABILITY_FLOOR else np.zeros(7)
            delta = SINGULAR_DAMPING * max(abs(float(np.trace(A))), 1.0)
            Lam_x = np.linalg.inv(A + delta * np.eye(6))
            Lam_n = float(Z @ M @ Z)
            N = (Z @ M) / Lam_n if Lam_n > 0.0 else np.zeros(7)  # Z = 0: no null-space direction
            return dict(Z=Z, N=N, Lam_x=Lam_x, Minv=Minv, tau_mu=np.zeros(7), singular=True, manipulability=norm_z)
        Z = z / norm_z
        dZ = (dz - Z * float(Z @ dz)) / norm_z
        dM = C + C.T
        Lam_n = float(Z @ M @ Z)
        dLam_n = float(dZ @ M @ Z + Z @ dM @ Z + Z @ M @ dZ)
        N = (Z @ M) / Lam_n
        dN = (dZ @ M + Z @ dM) / Lam_n - (Z @ M) * dLam_n / Lam_n**2
        Je = np.vstack([J, N])
        dJe = np.vstack([dJ, dN])
        Je_inv = np.linalg.inv(Je)
        Lam_e = Je_inv.T @ M @ Je_inv
        mu_e = Lam_e @ (Je @ Minv @ C - dJe) @ Je_inv
        mu_xn = mu_e[:6, 6]
        mu_nx = mu_e[6, :6]
        coupling = np.zeros((7, 7))
        coupling[:6, 6] = mu_xn
        coupling[6, :6] = mu_nx
        tau_mu = Je.T @ coupling @ Je @ dq
        Lam_x = np.linalg.inv(A)
        return dict(
            Z=Z,
            N=N,
            Lam_x=Lam_x,
            Minv=Minv,
            tau_mu=tau_mu,
            singular=False,
            manipulability=norm_z,
            mu_e=mu_e,
            Lam_e=Lam_e,
        )

    # -- §3, §4 -----------------------------------------------------------------------------
    def step(self, q: Any, dq: Any, wrench: Any = None) -> Array:
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        p, dt = self.p, self.dt
        # 1. Model terms.
        M, C, g, J, dJ = self.robot.terms(q, dq)
        pos, R = self.robot.tcp_pose()
        if self.first:  # §3 initial state
            self.p_d, self.R_d, self.v_d = pos.copy(), R.copy(), np.zeros(6)
            self.E_t = float(p.tank_initial)
            self.I = M @ dq
            self.r = np.zeros(7)
            self.tau_prev = g.copy()
            self.beta = 1.0
            self.Z_prev: Array | None = None
        ns = self.nullspace(M, C, J, dJ, dq)
        Z, N, Lam_x, Minv = ns["Z"], ns["N"], ns["Lam_x"], ns["Minv"]
        # 2. Momentum observer.
        if not self.first:
            self.I = self.I + dt * (self.tau_prev + C.T @ dq - g + self.r)
        self.r = self.K_O @ (M @ dq - self.I)
        tau_h = self.r
        if wrench is None:
            F_e = Lam_x @ J @ Minv @ tau_h
        else:
            F_e = np.asarray(wrench, dtype=float).copy()
        # 3. Tank valve.
        sigma = 1.0 if self.E_t > 0.0 else 0.0
        # 4. Admittance model, semi-implicit Euler.
        self.v_d = self.v_d + dt * self.Lam_bar_inv @ (sigma * F_e - self.mu_bar @ self.v_d)
        self.p_d = self.p_d + dt * self.v_d[:3]
        self.R_d = so3_exp(dt * self.v_d[3:]) @ self.R_d
        v_d = self.v_d
        # 5. Task errors.
        x_t = np.concatenate([self.p_d - pos, so3_log(self.R_d @ R.T)])
        dx = J @ dq
        dx_t = v_d - dx
        # 6. Null-space gain.
        q_bar = self.q_d - q
        w1 = 0.5 * float(q_bar @ self.K_np @ q_bar)
        beta_capped = False
        w1_zero = w1 == 0.0
        if self.first:
            self.w2 = w1  # §3; the constant-gain controller keeps it but never uses it
        if self.variant == "bypass":
            if w1 > 0.0:
                beta = np.sqrt(self.w2 / w1)
                if beta > p.beta_max:
                    beta = p.beta_max
                    self.w2 = p.beta_max * (p.beta_max * w1)
                    beta_capped = True
                self.beta = float(beta)
        else:
            self.beta = 1.0
        beta = self.beta
        psi = 1.0 if beta > 0.0 else 0.0
        q_t = beta * q_bar
        dq_t = -beta * dq
        # 7. Forces.
        F_a = self.K_ai @ x_t + psi * self.K_ap @ dx_t
        F_n = self.K_np @ q_t + psi * self.K_nd @ dq_t
        if ns["singular"]:
            ns_force = 0.0  # null-space torque dropped (spec §7)
        else:
            ns_force = float(Z @ (sigma * F_n))
        # 8. Torque.
        tau = g + J.T @ (sigma * F_a) + N * ns_force + ns["tau_mu"]
        # 9. Limits: rate around τ_prev, then effort.
        step_max = p.torque_rate_max * dt
        tau_c = np.clip(tau, self.tau_prev - step_max, self.tau_prev + step_max)
        rate_limited = bool(np.any(tau_c != tau))
        tau_e: Array = np.clip(tau_c, -self.robot.effort, self.robot.effort)
        effort_limited = bool(np.any(tau_e != tau_c))
        P_clip = float(dq @ (tau_e - tau))
        # 10. Books (§5).
        P_a = float(dx @ (sigma * F_a))
        P_n = float(N @ dq) * ns_force
        P_e = float(v_d @ (sigma * F_e))
        D_adm = float(v_d @ self.mu_bar @ v_d)
        D_pi = psi * float(dx_t @ self.K_ap @ dx_t)
        B_flow = float(dx_t @ self.K_ai @ x_t)
        B = B_flow + D_pi
        D = D_adm + D_pi
        E_t, E_max = self.E_t, float(p.tank_max)
        if self.variant == "bypass":
            e = max(E_t, 0.0) / E_max

            def share(b: float) -> float:
                return 0.5 if b == 0.0 and e == 0.0 else b / (b + e)

            if p.tank_share == "implicit" and w1 > 0.0 and e == 0.0:
                alpha = 1.0 if self.w2 + dt * (D - B) > 0.0 else 0.5  # §5c, an empty tank
            elif p.tank_share == "implicit" and w1 > 0.0:
                alpha = implicit_share(share, w1, self.w2, B, D, dt, p.beta_max)
            else:
                alpha = share(beta)
            dE = dt * (-(P_a + P_n + P_e) + alpha * D)
            dw2 = dt * (-B + (1.0 - alpha) * D)
        else:
            alpha = 1.0
            dE = dt * (-(P_a + P_n + P_e) + D_adm - B_flow + beta * float(dq @ self.K_np @ q_t))
            dw2 = 0.0
        dE -= dt * P_clip
        deficit = 0.0
        budget_empty = False
        if self.variant == "bypass":
            if self.w2 + dw2 < 0.0:
                deficit = self.w2 + dw2
                self.w2 = 0.0
                budget_empty = True
            else:
                self.w2 = self.w2 + dw2
        tank_full = False
        room = E_max - (E_t + deficit)
        if dE > 0.0 and dE > room:
            dE = max(room, 0.0)
            tank_full = True
        E_new = E_t + dE + deficit
        if tank_full:
            E_new = min(E_new, E_max)
        self.E_t = E_new
        # Storages and report.
        T_adm = 0.5 * float(v_d @ self.Lam_bar @ v_d)
        V_pi = 0.5 * float(x_t @ self.K_ai @ x_t)
        V_n = self.w2 if self.variant == "bypass" else 0.5 * float(q_t @ self.K_np @ q_t)
        self.report = dict(
            tank_energy=self.E_t,
            budget=self.w2,
            error_energy=w1,
            beta=beta,
            alpha=alpha,
            sigma=sigma,
            psi=psi,
            power_task=P_a,
            power_nullspace=P_n,
            power_external=P_e,
            power_bypass=B,
            power_dissipation=D,
            power_clipping=P_clip,
            power_out=float(dq @ (tau_e - g)),
            admittance_energy=T_adm,
            task_potential=V_pi,
            nullspace_potential=V_n,
            controller_energy=T_adm + V_pi + V_n + self.E_t,
            manipulability=ns["manipulability"],
            rate_limited=rate_limited,
            effort_limited=effort_limited,
            tank_full=tank_full,
            budget_empty=budget_empty,
            beta_capped=beta_capped,
            w1_zero=w1_zero and self.variant == "bypass",
            singular=ns["singular"],
            torque=tau_e.copy(),
            external_wrench=F_e.copy(),
            external_torque=tau_h.copy(),
            pose_error=x_t,
            twist_error=dx_t,
            joint_error=q_bar,
            desired_position=self.p_d.copy(),
            desired_twist=v_d.copy(),
            tcp_position=pos,
        )
        self.tau_prev = tau_e.copy()
        self.Z_prev = Z.copy()
        self.first = False
        return tau_e
