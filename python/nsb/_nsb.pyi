"""Rust core of nsb (null-space bypass admittance control); import ``nsb`` instead."""

import os
import pathlib
from collections.abc import Mapping
from types import TracebackType
from typing import ClassVar, Final, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "Controller",
    "ControllerBatch",
    "ControllerState",
    "InputError",
    "LogError",
    "Logger",
    "NsbError",
    "NumericalError",
    "PANDA_TCP",
    "PANDA_URDF",
    "ParameterError",
    "PerMember",
    "Report",
    "Robot",
    "UrdfError",
    "VARIANTS",
    "VARIANT_LABELS",
    "BOOKS",
    "TANK_SHARES",
    "ENVELOPES",
    "CODE_PATHS",
    "__version__",
]

__version__: Final[str]
"""Version of the Rust core (and the package)."""

PANDA_TCP: Final[str]
"""TCP frame (link) name of the bundled Panda URDF: ``"panda_hand_tcp"``."""

PANDA_URDF: Final[pathlib.Path]
"""Path of the Panda URDF installed with the package (inside ``nsb/assets``)."""

VARIANTS: Final[tuple[str, ...]]
"""The controller variants' names, from the core (``nsb_core::Variant::ALL``, baseline first):
``("constant", "bypass")``; :class:`Controller`'s ``variant`` is one of them."""

CODE_PATHS: Final[tuple[str, ...]]
"""The compiled copies of the controller's step, from the core (``nsb_core::CodePath::ALL``):
``("portable", "x86-64-v3")``. Every copy computes bit-identical results; :class:`Controller`
runs the fastest one the CPU supports (``code_path``)."""

VARIANT_LABELS: Final[dict[str, str]]
"""A human-readable label for each of :data:`VARIANTS` (legends, tables), from the core."""

BOOKS: Final[tuple[str, ...]]
"""The book-keeping modes, the values of the parameter ``books``, from the core
(``nsb_core::books::BookKeeping::NAMES``, the default first): ``("sampled", "paper")``."""

TANK_SHARES: Final[tuple[str, ...]]
"""How the bypass controller's α (eq. 15) is evaluated, the values of the parameter
``tank_share``, from the core (``nsb_core::books::TankShare::NAMES``): ``("paper", "implicit")``."""

ENVELOPES: Final[tuple[str, ...]]
"""The safety envelopes, the values of the parameter ``envelope`` (``docs/spec/controller.md``
§8), from the core (``nsb_core::envelope::Envelope::NAMES``, the default first):
``("robot", "off", "reduced")``."""

_Vector = npt.ArrayLike
"""A 1-D sequence or array of 7 real numbers (a joint vector)."""

_F64Array = npt.NDArray[np.float64]

class NsbError(Exception):
    """Base class of every error raised by nsb."""

class UrdfError(NsbError):
    """The URDF could not be read or parsed, or describes a robot nsb cannot control.

    The message names the offending link or joint.
    """

class ParameterError(NsbError, ValueError):
    """A controller parameter is invalid; the message names the parameter."""

class InputError(NsbError, ValueError):
    """An input array has the wrong length or shape, or a non-finite element, or an ``out``
    array is of another dtype or shape, strided, read-only or shares memory with another output
    of the same call (every ``out=`` of every method; an ``out`` that is not an array at all is
    a ``TypeError``).

    The message names the argument (and the index of the first non-finite element).
    """

class NumericalError(NsbError, ArithmeticError):
    """A computation overflowed from finite but extreme inputs; no state was changed."""

class LogError(NsbError, OSError):
    """The MCAP logger could not create, write or finish its file (the message names the
    file), or was used after ``finish``/``abort``; also a malformed log in :func:`nsb.read_log`.
    """

@final
class Robot:
    """A 7-joint serial arm loaded from a URDF, with its rigid-body dynamics.

    ``Robot()`` loads the bundled Franka Panda (:data:`PANDA_URDF`, TCP ``panda_hand_tcp``).
    Joint-vector arguments are 1-D sequences or arrays of 7 real numbers: a wrong type raises
    ``TypeError``, a wrong length or a NaN/inf raises :class:`InputError`, each naming the
    argument. Results are new C-contiguous float64 arrays. Jacobian rows are ``[v; ω]`` (linear
    first) in world axes at the TCP point.
    """

    def __new__(cls) -> Robot:
        """The Franka Emika Panda bundled with the package."""

    @staticmethod
    def from_urdf(
        path: str | os.PathLike[str],
        tcp: str,
        *,
        base: str | None = None,
        locked: dict[str, float] | None = None,
        gravity: _Vector | None = None,
    ) -> Robot:
        """Loads a robot from a URDF file; ``tcp`` names the TCP link, ``base`` the base link
        (default: the root), ``locked`` locks joints ``{name: value}`` (those off the chain at 0
        unless named), ``gravity`` is in the base frame. Raises :class:`UrdfError`, also for a
        document over 16 MiB (read no further), elements nested over 100 deep, or a DOCTYPE
        internal subset (no DTD or entity is ever read); a ``locked`` value that is not a real
        number (a bool, a str) is a ``TypeError`` naming ``locked`` and the joint."""

    @staticmethod
    def from_urdf_string(
        urdf: str,
        tcp: str,
        *,
        base: str | None = None,
        locked: dict[str, float] | None = None,
        gravity: _Vector | None = None,
    ) -> Robot:
        """Loads a robot from URDF text; the other arguments are those of :meth:`from_urdf`.
        Raises :class:`UrdfError`."""

    @property
    def name(self) -> str:
        """The URDF robot name."""

    @property
    def dof(self) -> int:
        """Number of joints (always 7)."""

    @property
    def joint_names(self) -> list[str]:
        """The URDF joint names, base to tip."""

    @property
    def tcp(self) -> str:
        """The TCP frame's (link's) name."""

    @property
    def base(self) -> str:
        """The link whose frame is the base (world) frame of the model."""

    @property
    def locked_joints(self) -> dict[str, float]:
        """The movable joints locked at load time, ``{name: value}`` (rad or m), in URDF order."""

    @property
    def lower_limits(self) -> _F64Array:
        """Lower joint position limits, rad, shape (7,)."""

    @property
    def upper_limits(self) -> _F64Array:
        """Upper joint position limits, rad, shape (7,)."""

    @property
    def effort_limits(self) -> _F64Array:
        """Joint effort (torque) limits, N·m, shape (7,)."""

    @property
    def velocity_limits(self) -> _F64Array:
        """Joint velocity limits, rad/s, shape (7,)."""

    @property
    def total_mass(self) -> float:
        """Total mass of the moving bodies, kg."""

    @property
    def gravity_vector(self) -> _F64Array:
        """Gravity acceleration in the world frame, m/s², shape (3,)."""

    def mass_matrix(self, q: _Vector, out: _F64Array | None = None) -> _F64Array:
        """Joint-space inertia ``M(q)``, shape (7, 7), symmetric positive definite; with ``out``
        (writable, C-contiguous float64 of that shape) written into it and ``out`` returned."""

    def coriolis(self, q: _Vector, dq: _Vector, out: _F64Array | None = None) -> _F64Array:
        """Coriolis/centrifugal matrix ``C(q, dq)`` (Christoffel): ``dM/dt = C + Cᵀ``; ``out`` as for mass_matrix."""

    def gravity(self, q: _Vector, out: _F64Array | None = None) -> _F64Array:
        """Gravity torque ``g(q)``, N·m, shape (7,); ``out`` as for mass_matrix."""

    def potential_energy(self, q: _Vector) -> float:
        """Gravitational potential energy ``U(q)``, J; ``∂U/∂q = g(q)``."""

    def jacobian(self, q: _Vector, out: _F64Array | None = None) -> _F64Array:
        """TCP Jacobian ``J(q)``, shape (6, 7): ``[v; ω] = J dq`` in world axes; ``out`` as for mass_matrix."""

    def jacobian_dot(self, q: _Vector, dq: _Vector, out: _F64Array | None = None) -> _F64Array:
        """Time derivative of the TCP Jacobian along ``dq``, shape (6, 7); ``out`` as for mass_matrix."""

    def tcp_pose(self, q: _Vector, out: tuple[_F64Array, _F64Array] | None = None) -> tuple[_F64Array, _F64Array]:
        """TCP ``(position, rotation)`` at ``q``, shapes (3,) and (3, 3), world frame; with
        ``out=(position, rotation)`` written into those arrays and ``out`` returned."""

    def rnea(self, q: _Vector, dq: _Vector, ddq: _Vector, out: _F64Array | None = None) -> _F64Array:
        """Inverse dynamics ``τ = M ddq + C dq + g`` (recursive Newton–Euler), shape (7,); ``out``
        as for mass_matrix."""

    def all_terms(
        self,
        q: _Vector,
        dq: _Vector,
        out: tuple[_F64Array, _F64Array, _F64Array, _F64Array, _F64Array] | None = None,
    ) -> tuple[_F64Array, _F64Array, _F64Array, _F64Array, _F64Array]:
        """``(M, C, g, J, dJ)`` at ``(q, dq)`` in one call (one kinematics pass); with ``out``, a
        tuple of five arrays of those shapes, written into them and ``out`` returned (no allocation)."""

_ParamValue = float | npt.ArrayLike
"""A parameter value: a real number, or a 1-D/2-D sequence (diagonal, vector, matrix)."""

@final
class ControllerState:
    """A copy of the controller's full state (from :meth:`Controller.state`), to hand to
    :meth:`Controller.restore` for replay. Opaque; compare with ``==``."""

    @property
    def step_index(self) -> int:
        """Steps taken in the run this state belongs to."""
    @property
    def tank_energy(self) -> float:
        """``E_t``, J."""
    @property
    def budget(self) -> float:
        """``w2``, J."""
    @property
    def beta(self) -> float:
        """``β``."""
    def __eq__(self, value: object, /) -> bool: ...
    def __ne__(self, value: object, /) -> bool: ...

@final
class Report:
    """Every quantity of one controller step (a copy of the core report).

    Scalars are floats, vectors float64 arrays, flags bools; :meth:`as_dict` gives them all by
    name and :attr:`COLUMNS` / :meth:`Controller.report_row` a flat float row for recording.
    """

    COLUMNS: ClassVar[tuple[str, ...]]
    """Names of the columns of :meth:`Controller.report_row`: scalars and flags by name, vector
    elements as ``name[i]``."""

    @property
    def step_index(self) -> int:
        """Step number in the run, from 0."""
    @property
    def time(self) -> float:
        """Control time of this step, s."""
    @property
    def tank_energy(self) -> float:
        """``E_t`` after this step, J."""
    @property
    def budget(self) -> float:
        """``w2`` after this step (eq. 20b), J."""
    @property
    def error_energy(self) -> float:
        """``w1 = ½ q̄ᵀ K_np q̄`` (eq. 20a), J."""
    @property
    def beta(self) -> float:
        """``β`` (eq. 19)."""
    @property
    def alpha(self) -> float:
        """``α`` (eq. 15); 1 for the constant-gain controller."""
    @property
    def sigma(self) -> float:
        """``σ`` (eq. 16)."""
    @property
    def psi(self) -> float:
        """``ψ`` (eq. 21)."""
    @property
    def power_task(self) -> float:
        """``P_a = dxᵀσF_a``, W."""
    @property
    def power_nullspace(self) -> float:
        """``P_n = (N dq)(Z σF_n)``, W."""
    @property
    def power_external(self) -> float:
        """``P_e = v_dᵀσF_e``, W."""
    @property
    def power_bypass(self) -> float:
        """``B = dx̃ᵀK_ai x̃ + D_pi``, W."""
    @property
    def power_dissipation(self) -> float:
        """``D = D_adm + D_pi``, W."""
    @property
    def power_clipping(self) -> float:
        """``dqᵀ(τ_clipped − τ)``, the power the limits added, W."""
    @property
    def power_out(self) -> float:
        """``P_out = dqᵀ(τ − g)``, the power into the robot, W."""
    @property
    def admittance_energy(self) -> float:
        """``T_adm = ½ v_dᵀΛ̄v_d``, J."""
    @property
    def task_potential(self) -> float:
        """``V_pi = ½ x̃ᵀK_ai x̃``, J."""
    @property
    def nullspace_potential(self) -> float:
        """``V_n`` (``w2`` for the bypass controller), J."""
    @property
    def controller_energy(self) -> float:
        """``H_c = T_adm + V_pi + V_n + V_band + E_t``, J."""
    @property
    def manipulability(self) -> float:
        """``‖z‖ = √det(J Jᵀ)``."""
    @property
    def power_envelope(self) -> float:
        """``dqᵀτ_env``, the safety envelope's torque's power into the robot (≤ 0 from its
        dampers), W."""
    @property
    def envelope_dissipation(self) -> float:
        """``−dqᵀτ_d + D_sat``, the power the envelope's damping floor and speed saturation take
        out, W."""
    @property
    def band_potential(self) -> float:
        """``V_band``, the energy stored in the envelope's position bands (part of ``H_c``), J."""
    @property
    def rate_limited(self) -> bool:
        """The torque-rate limit changed the torque."""
    @property
    def effort_limited(self) -> bool:
        """The effort limits changed the torque."""
    @property
    def tank_full(self) -> bool:
        """A full tank refused (part of) a charge."""
    @property
    def budget_empty(self) -> bool:
        """``w2`` ran out; the deficit came from the tank."""
    @property
    def beta_capped(self) -> bool:
        """β was capped at ``beta_max``."""
    @property
    def w1_zero(self) -> bool:
        """``w1 = 0``; β kept its last value."""
    @property
    def singular(self) -> bool:
        """Singular pose: ``Z`` frozen, ``τ_μ`` and the null-space torque dropped."""
    @property
    def tank_empty(self) -> bool:
        """``σ = 0``: no admittance input and no task or null-space force."""
    @property
    def wrench_measured(self) -> bool:
        """The step used a measured wrench."""
    @property
    def admittance_saturated(self) -> bool:
        """The envelope saturated the admittance model's speed (spec §8.1)."""
    @property
    def joint_velocity_damped(self) -> bool:
        """A joint's speed was above ``ρ ×`` its allowed speed: the damping floor acted (§8.2)."""
    @property
    def tcp_speed_damped(self) -> bool:
        """The TCP's speed was above ``ρ ×`` its limit: the TCP barrier acted (§8.2)."""
    @property
    def in_position_band(self) -> bool:
        """A joint was inside a position band near a URDF limit (§8.3)."""
    @property
    def empty_tank_damped(self) -> bool:
        """``σ = 0`` and the envelope damped the joints (§8.2)."""
    @property
    def beyond_joint_limits(self) -> bool:
        """A measured ``q`` was outside the URDF joint limits (accepted, flagged)."""
    @property
    def torque(self) -> _F64Array:
        """``τ``, the commanded joint torque, N·m, shape (7,)."""
    @property
    def external_wrench(self) -> _F64Array:
        """``F_e``, the wrench the admittance model sees, shape (6,)."""
    @property
    def external_torque(self) -> _F64Array:
        """``τ̂_h = r``, the observer's external joint torque, shape (7,)."""
    @property
    def pose_error(self) -> _F64Array:
        """``x̃ = [p_d − p; Log(R_d Rᵀ)]``, shape (6,)."""
    @property
    def twist_error(self) -> _F64Array:
        """``dx̃ = v_d − J dq``, shape (6,)."""
    @property
    def joint_error(self) -> _F64Array:
        """``q̄ = q_d − q``, shape (7,)."""
    @property
    def desired_position(self) -> _F64Array:
        """``p_d``, shape (3,)."""
    @property
    def desired_twist(self) -> _F64Array:
        """``v_d``, shape (6,)."""
    @property
    def tcp_position(self) -> _F64Array:
        """``p``, the TCP position, shape (3,)."""
    @property
    def envelope_torque(self) -> _F64Array:
        """``τ_env``, the safety envelope's part of ``τ`` before the limits, N·m, shape (7,)."""
    def as_dict(self) -> dict[str, float | bool | int | _F64Array]:
        """Every field by name: floats, bools and float64 arrays."""

@final
class Controller:
    """The bypass controller of Yun et al., or its constant-gain baseline, for one robot.

    ``Controller(robot=None, variant="bypass", **params)``: ``robot`` defaults to the bundled
    Panda; ``variant`` is one of :data:`VARIANTS`: ``"bypass"`` (adaptive β, the paper's
    controller) or ``"constant"`` (β = 1, the paper's baseline). Keyword parameters override
    the paper's defaults (Table I); they are the fields of the core's ``Params`` (every name and
    default: :attr:`params`), each a number, a 1-D or a 2-D sequence (a gain: a scalar, a
    diagonal, or a symmetric positive-definite matrix), or a name (``books``: ``"sampled"``, the
    default, exact discrete-time energy books, or ``"paper"``, the paper's; ``envelope``:
    ``"robot"``, the default safety envelope that keeps the arm within its URDF joint velocity and
    position limits and the TCP within ``tcp_speed_limit`` and ``tcp_angular_speed_limit``,
    ``"reduced"`` (the TCP at ISO 10218-1's 0.25 m/s) or ``"off"``, ``docs/spec/controller.md``
    §8, :data:`ENVELOPES`; ``tank_share``: ``"paper"``, the
    default, or ``"implicit"``, eq. 15's α evaluated at the β of the budget the step leaves, which
    keeps a small budget from cycling, ``docs/spec/controller.md`` §5c; :data:`TANK_SHARES`).
    ``velocity_limit_factor``
    (default 10): a step with ``|dq_i|`` above this × the URDF velocity limit is an
    :class:`InputError`. Invalid or absurd values (outside the sanity bounds of
    ``docs/spec/controller.md`` §6) raise :class:`ParameterError` naming the parameter.

    :meth:`step` releases the GIL around the core step; each call is atomic, so one controller
    may be shared between threads.
    """

    def __new__(cls, robot: Robot | None = None, variant: str = "bypass", **params: _ParamValue) -> Controller: ...
    def step(
        self,
        q: _Vector,
        dq: _Vector,
        wrench: _Vector | None = None,
        out: _F64Array | None = None,
        dt: float | None = None,
    ) -> _F64Array:
        """One control step; returns the joint torque, shape (7,), or writes it into ``out``.
        ``dt`` is the measured period since the previous step (``None``: the parameter ``dt``);
        one longer than the observer's or the admittance model's stable step is integrated in
        substeps (spec §5b).

        ``wrench`` (6 values, ``[f; m]`` at the TCP, world axes) replaces the momentum
        observer's estimate. Raises :class:`InputError` or :class:`NumericalError`; then the
        controller state is unchanged.
        """
    def reset(self, q: _Vector) -> None:
        """Starts a new run at the pose ``q``."""
    @property
    def report(self) -> Report:
        """The :class:`Report` of the last successful step (a copy)."""
    def report_row(self, out: _F64Array | None = None) -> _F64Array:
        """The last report flattened in :attr:`Report.COLUMNS` order into a float64 array."""
    def state(self) -> ControllerState:
        """A copy of the controller's full state, for :meth:`restore`."""
    def restore(self, state: ControllerState) -> None:
        """Replaces the state with one from :meth:`state` of a controller of this one's
        configuration (variant, ``books``, ``tank_share``, every parameter, the robot); another
        raises :class:`InputError` naming ``state`` and what differs, state unchanged."""
    @property
    def params(self) -> dict[str, float | _F64Array]:
        """The parameters in effect (gains as float, 1-D diagonal or 2-D matrix)."""
    @property
    def variant(self) -> str:
        """The variant's name, one of :data:`VARIANTS`."""
    @property
    def code_path(self) -> str:
        """The compiled copy of the step that runs, one of :data:`CODE_PATHS`: the fastest
        this CPU supports unless set. Setting an unknown name, or one this CPU cannot run, is an
        :class:`InputError` naming ``code_path``; results are bit-identical on every path."""
    @code_path.setter
    def code_path(self, code_path: str) -> None:
        """Runs the steps on the copy named ``code_path`` from now on."""
    @property
    def dt(self) -> float:
        """The control period, s."""
    @property
    def robot(self) -> Robot:
        """The robot this controller is for (a new :class:`Robot` with its own workspace)."""

@final
class PerMember:
    """One value per member of a :class:`ControllerBatch` for one keyword parameter:
    ``ControllerBatch(robot, 3, nullspace_stiffness=PerMember([5, 10, 20]))``."""

    def __new__(cls, values: npt.ArrayLike) -> PerMember: ...
    @property
    def values(self) -> list[_ParamValue]:
        """The values, member by member."""
    def __len__(self) -> int: ...

@final
class ControllerBatch:
    """``n`` controllers of one variant over one shared robot model, stepped together with the
    GIL released, on ``threads`` threads (``None``: one per core; ``1``: the calling thread).

    ``n`` is at most 2**20 and ``threads`` at most 256 (beyond, or negative: a
    :class:`ParameterError` naming it; a bool or float: ``TypeError``); no more threads run than
    members (:attr:`threads`). A batch too large for the memory left raises
    :class:`ParameterError` naming ``n``.

    Each keyword parameter is as for :class:`Controller` and shared by every member, or a
    :class:`PerMember` of ``n`` values. Member ``i`` is bit for bit a :class:`Controller` with
    its parameters stepped with row ``i``. A bad parameter raises :class:`ParameterError`.
    """

    def __new__(
        cls,
        robot: Robot | None = None,
        n: int = 1,
        variant: str = "bypass",
        threads: int | None = None,
        **params: _ParamValue | PerMember,
    ) -> ControllerBatch: ...
    def step(
        self,
        q: npt.ArrayLike,
        dq: npt.ArrayLike,
        dt: float | None = None,
        out: _F64Array | None = None,
    ) -> _F64Array:
        """One step of every member (row ``i`` of ``q``, ``dq``, shape ``(n, 7)``, is member
        ``i``'s), GIL released; returns the torques ``(n, 7)`` or writes them into ``out``.

        Every input is checked first: a bad one raises :class:`InputError` naming the member;
        a failed member step (:class:`NumericalError`) puts every member back. Either way no
        member's state changes and ``out`` is untouched.
        """
    def reset(self, q: npt.ArrayLike) -> None:
        """Starts a new run of every member, member ``i`` at ``q[i]``; all or nothing."""
    def report_rows(self, out: _F64Array | None = None) -> _F64Array:
        """Every member's last report in :attr:`Report.COLUMNS` order, shape ``(n, columns)``."""
    @property
    def report(self) -> dict[str, npt.NDArray[np.float64 | np.bool_ | np.int64]]:
        """Every member's last report as arrays, one row per member, by field name (``(n,)``
        for scalars and flags, ``(n, k)`` for vectors); a new dict."""
    def state(self, i: int) -> ControllerState:
        """A copy of member ``i``'s full state."""
    def restore(self, i: int, state: ControllerState) -> None:
        """Replaces member ``i``'s state with one from :meth:`state` or :meth:`Controller.state`
        of this member's configuration (see :meth:`Controller.restore`)."""
    def __len__(self) -> int: ...
    @property
    def threads(self) -> int:
        """The number of threads that step the members."""
    @property
    def variant(self) -> str:
        """``"bypass"`` or ``"constant"``."""

_LogStats = dict[str, int]
"""Logger counters: ``pushed``, ``dropped``, ``written``, ``flushed``, ``chunks``, ``refused``."""

@final
class Logger:
    """Writes one controller's steps to an MCAP file, off the calling thread.

    ``Logger(path, controller, extra=None, *, queue_capacity=4096, chunk_size=65536,
    flush_interval=0.25, compression="zstd", start_time_ns=0)`` creates ``path`` and writes the
    header, the metadata record ``nsb`` (robot, TCP, variant, parameters as JSON, nsb version,
    plus the ``extra`` str → str entries) and three JSON channels with JSON-Schema schemas:
    ``/nsb/state`` ``{q, dq}``, ``/nsb/command`` ``{tau}`` and ``/nsb/controller`` (every field of
    the :class:`Report`). Log time is the report's ``time`` in ns (plus ``start_time_ns``).

    Call :meth:`push` after each :meth:`Controller.step`; call :meth:`finish` at the end (or use
    ``with Logger(...) as log:``): without it the file is left as after a crash (completed chunks
    only, no footer; :func:`nsb.read_log` still reads it). Errors raise :class:`LogError`.
    """

    def __new__(
        cls,
        path: str | os.PathLike[str],
        controller: Controller,
        extra: Mapping[str, str] | None = None,
        *,
        queue_capacity: int | None = None,
        chunk_size: int | None = None,
        flush_interval: float | None = None,
        compression: str = "zstd",
        start_time_ns: int | None = None,
    ) -> Logger: ...
    def push(self, source: Controller | Report, q: _Vector, dq: _Vector, *, block: bool = False) -> bool:
        """Queues one step: ``source``'s last report (a :class:`Controller`'s, copied without
        creating a :class:`Report`, or a :class:`Report`) with the measured ``q`` and ``dq``.

        Never waits for the disk: returns ``False`` (a drop, counted) if the queue was full. With
        ``block=True`` it waits for room instead (GIL released). Raises :class:`LogError` after
        :meth:`finish` or :meth:`abort`, and for a report that is not a new step (no step since
        the controller was created, reset or restored; the same report again after a failed
        step; a new run after a reset), which a log cannot hold in order.
        """
    def finish(self, *, status: str | None = None) -> _LogStats:
        """Drains the queue, writes the last chunk, summary and footer, syncs the file, stops the
        writer; returns the counters (again on a second call). ``status`` (default
        ``"complete"``) is recorded as how the run ended (metadata ``nsb_end``)."""
    def abort(self) -> _LogStats:
        """Stops the writer as a crash would (no footer; the open chunk and the queue are
        discarded); returns the counters, ``flushed`` = the steps the file holds."""
    @property
    def stats(self) -> _LogStats:
        """The counters now."""
    @property
    def path(self) -> pathlib.Path:
        """The file being written."""
    @property
    def closed(self) -> bool:
        """``True`` once :meth:`finish` or :meth:`abort` has been called."""
    def __enter__(self) -> Logger: ...
    def __exit__(
        self,
        exc_type: type[BaseException] | None = None,
        _exc_value: BaseException | None = None,
        _traceback: TracebackType | None = None,
    ) -> bool:
        """Finishes the log (also when the block raised: the end status is then
        ``interrupted: <exception type>``); never suppresses the exception."""
