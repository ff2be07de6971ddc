//! `nsb.Controller`, `nsb.Report` and `nsb.ControllerState`: the core [`nsb_core::Controller`]
//! as Python classes. No control logic here: arguments are converted ([`crate::convert`]), one
//! core call is made, results are converted back.

use std::sync::{Mutex, MutexGuard};

use numpy::{PyArray1, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadwriteArray1, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use nsb_core::params::{Gain, ParamValue, Params};
use nsb_core::{Variant, DOF};

use crate::convert::vector;
use crate::errors::{NsbPyError, NsbResult};
use crate::robot::Robot;

/// Parses the `variant` argument.
fn parse_variant(variant: &str) -> NsbResult<Variant> {
    match variant {
        "bypass" => Ok(Variant::Bypass),
        "constant" | "constant_gain" => Ok(Variant::ConstantGain),
        other => {
            Err(nsb_core::Error::parameter("variant", format!("must be \"bypass\" or \"constant\", got {other:?}"))
                .into())
        }
    }
}

fn variant_name(variant: Variant) -> &'static str {
    match variant {
        Variant::Bypass => "bypass",
        Variant::ConstantGain => "constant",
    }
}

/// Converts one keyword parameter: a real number, a 1-D sequence (diagonal / vector) or a 2-D
/// sequence (matrix). Anything else is a `TypeError` naming the parameter.
fn param_value(name: &str, value: &Bound<'_, PyAny>) -> NsbResult<ParamValue> {
    let py = value.py();
    let type_error = || {
        NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
            "parameter `{name}`: expected a real number or a 1-D/2-D sequence of real numbers, got {}",
            value.get_type().name().map(|n| n.to_string()).unwrap_or_default()
        )))
    };
    if value.is_instance_of::<pyo3::types::PyBool>() {
        return Err(type_error());
    }
    let numpy = py.import("numpy")?;
    let array = numpy.call_method1("asarray", (value,)).map_err(|_| type_error())?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "i" | "u" | "f") {
        return Err(type_error());
    }
    let array = numpy.call_method1("asarray", (array, "float64"))?;
    let ndim: usize = array.getattr("ndim")?.extract()?;
    Ok(match ndim {
        0 => ParamValue::Scalar(array.call_method0("item")?.extract()?),
        1 => ParamValue::Vector(array.call_method0("tolist")?.extract()?),
        2 => ParamValue::Matrix(array.call_method0("tolist")?.extract()?),
        _ => return Err(type_error()),
    })
}

fn gain_to_py<'py>(py: Python<'py>, gain: &Gain) -> PyResult<Bound<'py, PyAny>> {
    Ok(match gain {
        Gain::Scalar(k) => k.into_pyobject(py)?.into_any(),
        Gain::Diagonal(d) => PyArray1::from_slice(py, d).into_any(),
        Gain::Full(rows) => PyArray2::from_vec2(py, rows)
            .map_err(|e| pyo3::exceptions::PyValueError::new_err(e.to_string()))?
            .into_any(),
    })
}

/// The bypass controller of Yun et al., or its constant-gain baseline, for one robot.
///
/// ``Controller(robot=None, variant="bypass", **params)``: ``robot`` defaults to the bundled
/// Panda; ``variant`` is ``"bypass"`` (adaptive β, the paper's controller) or ``"constant"``
/// (β = 1, the paper's baseline). Keyword parameters override the paper's defaults (Table I):
/// ``virtual_mass``, ``virtual_damping``, ``observer_gain``, ``task_velocity_gain``,
/// ``task_position_gain``, ``nullspace_stiffness``, ``nullspace_damping`` (each a scalar, a
/// diagonal, or a symmetric positive-definite matrix), ``tank_initial``, ``tank_max``,
/// ``q_desired`` (7 values), ``beta_max``, ``dt``, ``torque_rate_max``, ``manipulability_min``.
/// Invalid values raise :class:`ParameterError` naming the parameter.
///
/// Call :meth:`step` once per control period with the measured joint state; it returns the
/// joint torque (gravity compensation included) and keeps a :class:`Report` of every quantity.
///
/// :meth:`step` releases the GIL around the core step, so controllers on different threads run
/// in parallel. One controller may be used from several threads: each call is atomic (the core
/// controller sits behind a lock that is only taken after every argument has been converted).
#[pyclass(module = "nsb._nsb", name = "Controller", frozen)]
pub struct Controller {
    /// Locked without the GIL in `step` (held only inside `py.detach`, so a thread waiting for
    /// it with the GIL never blocks the holder) and briefly, GIL held, everywhere else.
    inner: Mutex<nsb_core::Controller>,
}

impl Controller {
    /// The core controller (a poisoned lock is taken over: the core never panics mid-update,
    /// and its state is only committed whole).
    pub(crate) fn core(&self) -> MutexGuard<'_, nsb_core::Controller> {
        self.inner.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

#[pymethods]
impl Controller {
    #[new]
    #[pyo3(signature = (robot = None, variant = "bypass", **params))]
    fn new(
        py: Python<'_>,
        robot: Option<PyRef<'_, Robot>>,
        variant: &str,
        params: Option<&Bound<'_, PyDict>>,
    ) -> NsbResult<Self> {
        let variant = parse_variant(variant)?;
        let model = match robot {
            Some(robot) => robot.model.clone(),
            None => Robot::bundled_model(py)?,
        };
        let mut core_params = Params::default();
        if let Some(params) = params {
            for (key, value) in params.iter() {
                let name: String = key.extract()?;
                // The name first: `varient="constant"` is an unknown parameter, not a bad number.
                Params::check_name(&name)?;
                core_params.set(&name, param_value(&name, &value)?)?;
            }
        }
        Ok(Controller { inner: Mutex::new(nsb_core::Controller::new(model, core_params, variant)?) })
    }

    /// One control step from the measured joint positions ``q`` and velocities ``dq`` (7 values
    /// each). With ``wrench`` (6 values, ``[f; m]`` at the TCP in world axes) the measured wrench
    /// replaces the momentum observer's estimate. Returns the joint torque, shape (7,); with
    /// ``out`` (a writable, C-contiguous float64 array of shape (7,), e.g. MuJoCo's
    /// ``data.qfrc_applied``) the torque is written into it and ``out`` is returned, without
    /// allocating a new array. Inputs may be any 1-D sequences or arrays, strided or not.
    ///
    /// Raises :class:`InputError` (wrong length, NaN/inf, a velocity above
    /// ``velocity_limit_factor`` × the URDF limit, a bad ``out``) or :class:`NumericalError`;
    /// then the controller state is unchanged.
    #[pyo3(signature = (q, dq, wrench = None, out = None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        wrench: Option<&Bound<'py, PyAny>>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        // Every argument is converted, and `out` checked and borrowed for writing, before the
        // step: a bad `out` (read-only, wrong dtype/shape, strided) leaves the state unchanged.
        let q = vector::<DOF>(q, "q")?;
        let dq = vector::<DOF>(dq, "dq")?;
        let wrench = wrench.map(|w| vector::<6>(w, "wrench")).transpose()?;
        let mut out = out.map(|o| writable_out(o, "out", DOF)).transpose()?;
        // The core step without the GIL, on the fixed-size copies above.
        let torque = py.detach(|| {
            let mut core = self.core();
            let report = match &wrench {
                Some(w) => core.step_with_wrench(q.as_slice(), dq.as_slice(), w.as_slice())?,
                None => core.step(q.as_slice(), dq.as_slice())?,
            };
            Ok::<_, nsb_core::Error>(report.torque)
        })?;
        match out.as_mut() {
            Some((array, view)) => {
                view.as_slice_mut().map_err(PyErr::from)?.copy_from_slice(torque.as_slice());
                Ok(array.clone().into_any())
            }
            None => Ok(PyArray1::from_slice(py, torque.as_slice()).into_any()),
        }
    }

    /// Starts a new run at the pose ``q``: desired pose = the TCP pose, ``E_t = E_t,init``,
    /// ``w2 = w1`` (β = 1), previous torque = ``g(q)``; the observer starts at the next step.
    fn reset(&self, q: &Bound<'_, PyAny>) -> NsbResult<()> {
        let q = vector::<DOF>(q, "q")?;
        Ok(self.core().reset(q.as_slice())?)
    }

    /// The :class:`Report` of the last successful step (a copy).
    #[getter]
    fn report(&self) -> Report {
        Report { inner: *self.core().report() }
    }

    /// The last report flattened in :attr:`Report.COLUMNS` order (booleans as 0/1) into a new
    /// float64 array, or into ``out`` (float64, shape ``(len(Report.COLUMNS),)``), returned.
    #[pyo3(signature = (out = None))]
    fn report_row<'py>(&self, py: Python<'py>, out: Option<&Bound<'py, PyAny>>) -> NsbResult<Bound<'py, PyAny>> {
        let mut out = out.map(|o| writable_out(o, "out", REPORT_WIDTH)).transpose()?;
        let mut row = [0.0; REPORT_WIDTH];
        flatten(self.core().report(), &mut row);
        match out.as_mut() {
            Some((array, view)) => {
                view.as_slice_mut().map_err(PyErr::from)?.copy_from_slice(&row);
                Ok(array.clone().into_any())
            }
            None => Ok(PyArray1::from_slice(py, &row).into_any()),
        }
    }

    /// A copy of the controller's full state, for :meth:`restore`.
    fn state(&self) -> ControllerState {
        ControllerState { inner: self.core().state() }
    }

    /// Replaces the state with one from :meth:`state` (of this or another controller). The
    /// state is checked against this controller's parameters first (finite, tank at most
    /// ``tank_max``, ``w2 ≥ 0``, ``R_d`` a rotation); an invalid one raises :class:`InputError`
    /// naming the field and leaves the controller unchanged.
    fn restore(&self, state: PyRef<'_, ControllerState>) -> NsbResult<()> {
        Ok(self.core().restore(&state.inner)?)
    }

    /// The parameters in effect, as a dict (gains as float, 1-D diagonal or 2-D matrix).
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p = self.core().params().clone();
        let dict = PyDict::new(py);
        dict.set_item("virtual_mass", gain_to_py(py, &p.virtual_mass)?)?;
        dict.set_item("virtual_damping", gain_to_py(py, &p.virtual_damping)?)?;
        dict.set_item("observer_gain", gain_to_py(py, &p.observer_gain)?)?;
        dict.set_item("task_velocity_gain", gain_to_py(py, &p.task_velocity_gain)?)?;
        dict.set_item("task_position_gain", gain_to_py(py, &p.task_position_gain)?)?;
        dict.set_item("nullspace_stiffness", gain_to_py(py, &p.nullspace_stiffness)?)?;
        dict.set_item("nullspace_damping", gain_to_py(py, &p.nullspace_damping)?)?;
        dict.set_item("tank_initial", p.tank_initial)?;
        dict.set_item("tank_max", p.tank_max)?;
        dict.set_item("q_desired", PyArray1::from_slice(py, &p.q_desired))?;
        dict.set_item("beta_max", p.beta_max)?;
        dict.set_item("dt", p.dt)?;
        dict.set_item("torque_rate_max", p.torque_rate_max)?;
        dict.set_item("manipulability_min", p.manipulability_min)?;
        dict.set_item("velocity_limit_factor", p.velocity_limit_factor)?;
        Ok(dict)
    }

    /// ``"bypass"`` or ``"constant"``.
    #[getter]
    fn variant(&self) -> &'static str {
        variant_name(self.core().variant())
    }

    /// The control period, s.
    #[getter]
    fn dt(&self) -> f64 {
        self.core().params().dt
    }

    /// The robot this controller is for (a new :class:`Robot` with its own workspace).
    #[getter]
    fn robot(&self) -> Robot {
        Robot::from_model(self.core().model().clone())
    }

    /// Benchmark hook (not API): runs ``iterations`` core steps at ``(q, dq)`` inside Rust and
    /// returns the mean seconds per step, so bench/step_bench.py can compare a Python ``step``
    /// call with the Rust step alone in the same process. Advances the controller's state.
    fn _bench_rust_step(&self, q: &Bound<'_, PyAny>, dq: &Bound<'_, PyAny>, iterations: u32) -> NsbResult<f64> {
        let q = vector::<DOF>(q, "q")?;
        let dq = vector::<DOF>(dq, "dq")?;
        let mut core = self.core();
        let start = std::time::Instant::now();
        for _ in 0..iterations {
            std::hint::black_box(core.step(q.as_slice(), dq.as_slice())?.torque[0]);
        }
        Ok(start.elapsed().as_secs_f64() / f64::from(iterations.max(1)))
    }

    fn __repr__(&self) -> String {
        let name = self.core().model().name.clone();
        format!("Controller(robot={name:?}, variant={:?})", self.variant())
    }
}

/// A float64, 1-D, C-contiguous, writable array of length `len` named `argument`, borrowed for
/// writing (so that nothing else writes it until the result is in): `TypeError` for another type
/// or dtype, :class:`InputError` for another shape, a strided view or a read-only array. Called
/// before any state changes.
#[allow(clippy::type_complexity)]
fn writable_out<'py>(
    obj: &Bound<'py, PyAny>,
    argument: &'static str,
    len: usize,
) -> NsbResult<(Bound<'py, PyArray1<f64>>, PyReadwriteArray1<'py, f64>)> {
    let array = match obj.cast::<PyArray1<f64>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            if let Ok(untyped) = obj.cast::<numpy::PyUntypedArray>() {
                if untyped.ndim() != 1 && untyped.dtype().is_equiv_to(&numpy::dtype::<f64>(obj.py())) {
                    return Err(NsbPyError::Shape { argument, expected: len, shape: untyped.shape().to_vec() });
                }
            }
            return Err(NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
                "argument `{argument}`: expected a writable float64 numpy array of shape ({len},), got {}",
                describe(obj)
            ))));
        }
    };
    if array.len() != len {
        return Err(NsbPyError::Shape { argument, expected: len, shape: array.shape().to_vec() });
    }
    // `out` is for writing straight into a caller's buffer (e.g. MuJoCo's `qfrc_applied`); a
    // strided view is almost always a slicing mistake, so it is refused rather than filled.
    if !array.is_c_contiguous() {
        return Err(
            nsb_core::Error::Input { argument, index: None, kind: nsb_core::InputErrorKind::NotContiguous }.into()
        );
    }
    let view = array.try_readwrite().map_err(|e| {
        let kind = match e {
            numpy::BorrowError::NotWriteable => nsb_core::InputErrorKind::ReadOnly,
            _ => nsb_core::InputErrorKind::Borrowed,
        };
        NsbPyError::from(nsb_core::Error::Input { argument, index: None, kind })
    })?;
    Ok((array, view))
}

fn describe(obj: &Bound<'_, PyAny>) -> String {
    match obj.cast::<numpy::PyUntypedArray>() {
        Ok(a) => format!("an array of dtype {} and shape {:?}", a.dtype(), a.shape()),
        Err(_) => obj.get_type().name().map(|n| n.to_string()).unwrap_or_default(),
    }
}

/// A copy of the controller's full state (from :meth:`Controller.state`), to hand to
/// :meth:`Controller.restore` for replay. Opaque; compare with ``==``.
#[pyclass(module = "nsb._nsb", name = "ControllerState", frozen, eq)]
#[derive(PartialEq)]
pub struct ControllerState {
    inner: nsb_core::ControllerState,
}

#[pymethods]
impl ControllerState {
    /// Steps taken in the run this state belongs to.
    #[getter]
    fn step_index(&self) -> u64 {
        self.inner.step_index
    }

    /// ``E_t``, J.
    #[getter]
    fn tank_energy(&self) -> f64 {
        self.inner.books.tank_energy
    }

    /// ``w2``, J.
    #[getter]
    fn budget(&self) -> f64 {
        self.inner.books.budget
    }

    /// ``β``.
    #[getter]
    fn beta(&self) -> f64 {
        self.inner.beta
    }

    fn __repr__(&self) -> String {
        format!(
            "ControllerState(step_index={}, tank_energy={}, budget={}, beta={})",
            self.inner.step_index, self.inner.books.tank_energy, self.inner.books.budget, self.inner.beta
        )
    }
}

/// Every quantity of one controller step (a copy of the core report). Scalars are floats,
/// vectors float64 arrays, flags bools; :meth:`as_dict` gives them all by name and
/// :attr:`COLUMNS` / :meth:`Controller.report_row` a flat float row for recording.
#[pyclass(module = "nsb._nsb", name = "Report", frozen)]
pub struct Report {
    pub(crate) inner: nsb_core::Report,
}

/// Declares the report's fields once: the getters, `as_dict`, `COLUMNS` and the flattening
/// all come from this list (which mirrors `nsb_core::Report`).
macro_rules! report_fields {
    (
        scalars { $($s:ident : $sdoc:literal),* $(,)? }
        flags { $($f:ident : $fdoc:literal),* $(,)? }
        vectors { $($v:ident [$n:literal] : $vdoc:literal),* $(,)? }
    ) => {
        /// Number of columns of a flattened report.
        const REPORT_WIDTH: usize = 1 + $( { let _ = stringify!($s); 1 } + )* $( { let _ = stringify!($f); 1 } + )* $( $n + )* 0;

        fn flatten(report: &nsb_core::Report, row: &mut [f64; REPORT_WIDTH]) {
            let mut i = 0;
            row[i] = report.step_index as f64;
            i += 1;
            $( row[i] = report.$s; i += 1; )*
            $( row[i] = if report.$f { 1.0 } else { 0.0 }; i += 1; )*
            $( row[i..i + $n].copy_from_slice(report.$v.as_slice()); i += $n; )*
            debug_assert_eq!(i, REPORT_WIDTH);
        }

        fn column_names() -> Vec<String> {
            let mut names = vec!["step_index".to_string()];
            $( names.push(stringify!($s).to_string()); )*
            $( names.push(stringify!($f).to_string()); )*
            $( for k in 0..$n { names.push(format!("{}[{}]", stringify!($v), k)); } )*
            names
        }

        #[pymethods]
        impl Report {
            /// Names of the columns of :meth:`Controller.report_row`: scalars and flags by name,
            /// vector elements as ``name[i]``.
            #[classattr]
            #[allow(non_snake_case)]
            fn COLUMNS<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
                PyTuple::new(py, column_names())
            }

            /// Step number in the run, from 0.
            #[getter]
            fn step_index(&self) -> u64 {
                self.inner.step_index
            }

            $( #[doc = $sdoc] #[getter] fn $s(&self) -> f64 { self.inner.$s } )*
            $( #[doc = $fdoc] #[getter] fn $f(&self) -> bool { self.inner.$f } )*
            $( #[doc = $vdoc] #[getter] fn $v<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                PyArray1::from_slice(py, self.inner.$v.as_slice())
            } )*

            /// Every field by name: floats, bools and float64 arrays.
            fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                let dict = PyDict::new(py);
                dict.set_item("step_index", self.inner.step_index)?;
                $( dict.set_item(stringify!($s), self.inner.$s)?; )*
                $( dict.set_item(stringify!($f), self.inner.$f)?; )*
                $( dict.set_item(stringify!($v), PyArray1::from_slice(py, self.inner.$v.as_slice()))?; )*
                Ok(dict)
            }

            fn __repr__(&self) -> String {
                format!(
                    "Report(time={}, tank_energy={}, beta={}, torque={:?})",
                    self.inner.time, self.inner.tank_energy, self.inner.beta, self.inner.torque.as_slice()
                )
            }
        }
    };
}

report_fields! {
    scalars {
        time: "Control time of this step, s.",
        tank_energy: "``E_t`` after this step, J.",
        budget: "``w2`` after this step (eq. 20b), J.",
        error_energy: "``w1 = ½ q̄ᵀ K_np q̄`` (eq. 20a), J.",
        beta: "``β`` (eq. 19).",
        alpha: "``α`` (eq. 15); 1 for the constant-gain controller.",
        sigma: "``σ`` (eq. 16).",
        psi: "``ψ`` (eq. 21).",
        power_task: "``P_a = dxᵀσF_a``, W.",
        power_nullspace: "``P_n = (N dq)(Z σF_n)``, W.",
        power_external: "``P_e = v_dᵀσF_e``, W.",
        power_bypass: "``B = dx̃ᵀK_ai x̃ + D_pi``, W.",
        power_dissipation: "``D = D_adm + D_pi``, W.",
        power_clipping: "``dqᵀ(τ_clipped − τ)``, the power the limits added, W.",
        power_out: "``P_out = dqᵀ(τ − g)``, the power into the robot, W.",
        admittance_energy: "``T_adm = ½ v_dᵀΛ̄v_d``, J.",
        task_potential: "``V_pi = ½ x̃ᵀK_ai x̃``, J.",
        nullspace_potential: "``V_n`` (``w2`` for the bypass controller), J.",
        controller_energy: "``H_c = T_adm + V_pi + V_n + E_t``, J.",
        manipulability: "``‖z‖ = √det(J Jᵀ)``.",
    }
    flags {
        rate_limited: "The torque-rate limit changed the torque.",
        effort_limited: "The effort limits changed the torque.",
        tank_full: "A full tank refused (part of) a charge.",
        budget_empty: "``w2`` ran out; the deficit came from the tank.",
        beta_capped: "β was capped at ``beta_max``.",
        w1_zero: "``w1 = 0``; β kept its last value.",
        singular: "Singular pose: ``Z`` frozen, ``τ_μ`` and the null-space torque dropped.",
        tank_empty: "``σ = 0``: no admittance input and no task or null-space force.",
        wrench_measured: "The step used a measured wrench.",
        beyond_joint_limits: "A measured ``q`` was outside the URDF joint limits (accepted, flagged).",
    }
    vectors {
        torque[7]: "``τ``, the commanded joint torque, N·m, shape (7,).",
        external_wrench[6]: "``F_e``, the wrench the admittance model sees, shape (6,).",
        external_torque[7]: "``τ̂_h = r``, the observer's external joint torque, shape (7,).",
        pose_error[6]: "``x̃ = [p_d − p; Log(R_d Rᵀ)]``, shape (6,).",
        twist_error[6]: "``dx̃ = v_d − J dq``, shape (6,).",
        joint_error[7]: "``q̄ = q_d − q``, shape (7,).",
        desired_position[3]: "``p_d``, shape (3,).",
        desired_twist[6]: "``v_d``, shape (6,).",
        tcp_position[3]: "``p``, the TCP position, shape (3,).",
    }
}
