//! `nsb.Controller`, `nsb.Report` and `nsb.ControllerState`: the core [`nsb_core::Controller`]
//! as Python classes. No control logic here: arguments are converted ([`crate::convert`]), one
//! core call is made, results are converted back.

use std::sync::{Mutex, MutexGuard};

use numpy::ndarray::Ix1;
use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use nsb_core::params::Params;
use nsb_core::{Variant, DOF};

use crate::convert::{borrowed_out, holds_bool, is_bool, optional_real, real_number, vector, Real};
use crate::errors::{NsbPyError, NsbResult};
use crate::robot::Robot;

/// Parses the `variant` argument: a name of [`Variant::ALL`] (the core's list).
pub(crate) fn parse_variant(variant: &str) -> NsbResult<Variant> {
    Variant::from_name(variant).ok_or_else(|| {
        let names: Vec<String> = Variant::ALL.iter().map(|v| format!("{:?}", v.name())).collect();
        nsb_core::Error::parameter("variant", format!("must be one of {}, got {variant:?}", names.join(", "))).into()
    })
}

/// The code path called `name` (`nsb_core::CodePath::from_name`); an unknown one is an
/// `InputError` naming `code_path`.
pub(crate) fn parse_code_path(name: &str) -> NsbResult<nsb_core::CodePath> {
    nsb_core::CodePath::from_name(name).ok_or_else(|| {
        nsb_core::Error::Input {
            argument: "code_path",
            index: None,
            kind: nsb_core::InputErrorKind::OutOfRange { bound: "must be one of nsb.CODE_PATHS" },
        }
        .into()
    })
}

/// Converts one keyword parameter to the value serde reads into [`Params`] (as from TOML): a
/// real number (an int of any size: beyond the float64 range it is a `ParameterError`), a 1-D
/// sequence (diagonal / vector) or a 2-D sequence (matrix) of them, or a name. Anything else,
/// a bool among them (also inside a sequence), is a `TypeError` naming the parameter.
pub(crate) fn param_value(name: &str, value: &Bound<'_, PyAny>) -> NsbResult<toml::Value> {
    let py = value.py();
    let type_error = || {
        NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
            "parameter `{name}`: expected a real number or a 1-D/2-D sequence of real numbers, got {}",
            crate::convert::type_name(value)
        )))
    };
    let real = |item: &Bound<'_, PyAny>| -> NsbResult<f64> {
        match real_number(item)? {
            Real::Value(v) => Ok(v),
            Real::Overflow(digits) => Err(nsb_core::Error::parameter(
                name,
                format!("is {digits}, an integer beyond the float64 range (overflow)"),
            )
            .into()),
            Real::Other => Err(type_error()),
        }
    };
    // An unknown name is reported as such by `Params::from_toml_table` (which checks the names
    // before any value), whatever its value: `varient="constant"` is not a bad number.
    if !Params::names().contains(&name) {
        return Ok(toml::Value::Boolean(false));
    }
    if let Ok(text) = value.cast::<pyo3::types::PyString>() {
        // A name, for a parameter whose value is one (its default is a string); for the others a
        // string is the wrong type.
        let named = Params::default().to_toml_table().get(name).is_some_and(toml::Value::is_str);
        return if named { Ok(toml::Value::String(text.to_str()?.to_owned())) } else { Err(type_error()) };
    }
    if is_bool(value)? || holds_bool(value, 1)? {
        return Err(type_error());
    }
    if !matches!(real_number(value)?, Real::Other) {
        return Ok(toml::Value::Float(real(value)?));
    }
    let numpy = py.import("numpy")?;
    let array = numpy.call_method1("asarray", (value,)).map_err(|_| type_error())?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    let shape: Vec<usize> = array.getattr("shape")?.extract()?;
    let flat = array.call_method0("ravel")?;
    // An object array holds Python ints beyond int64 (`[10**20] * 7`): each read as a number.
    let values: Vec<f64> = match kind.as_str() {
        "i" | "u" | "f" => numpy.call_method1("asarray", (flat, "float64"))?.call_method0("tolist")?.extract()?,
        "O" => flat.try_iter()?.map(|item| real(&item?)).collect::<NsbResult<_>>()?,
        _ => return Err(type_error()),
    };
    let floats = |row: &[f64]| toml::Value::Array(row.iter().copied().map(toml::Value::Float).collect());
    Ok(match shape.as_slice() {
        [] => toml::Value::Float(values.first().copied().ok_or_else(type_error)?),
        [_] => floats(&values),
        [_, columns] => toml::Value::Array(values.chunks((*columns).max(1)).map(floats).collect()),
        _ => return Err(type_error()),
    })
}

/// A parameter's value as Python sees it: a float, a float64 array (1-D or 2-D), or a name.
fn param_to_py<'py>(py: Python<'py>, value: &toml::Value) -> PyResult<Bound<'py, PyAny>> {
    let float = |v: &toml::Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)).unwrap_or(f64::NAN);
    Ok(match value {
        toml::Value::Array(items) if items.iter().all(|v| v.is_array()) && !items.is_empty() => {
            let rows: Vec<Vec<f64>> = items
                .iter()
                .map(|row| row.as_array().map(|r| r.iter().map(float).collect()).unwrap_or_default())
                .collect();
            PyArray2::from_vec2(py, &rows)
                .map_err(|e| pyo3::exceptions::PyValueError::new_err(e.to_string()))?
                .into_any()
        }
        toml::Value::Array(items) => PyArray1::from_vec(py, items.iter().map(float).collect()).into_any(),
        toml::Value::String(text) => text.into_pyobject(py)?.into_any(),
        other => float(other).into_pyobject(py)?.into_any(),
    })
}

/// The bypass controller of Yun et al., or its constant-gain baseline, for one robot.
///
/// ``Controller(robot=None, variant="bypass", **params)``: ``robot`` defaults to the bundled
/// Panda; ``variant`` is one of :data:`VARIANTS`: ``"bypass"`` (adaptive β, the paper's
/// controller) or ``"constant"`` (β = 1, the paper's baseline). Keyword parameters override
/// the paper's defaults (Table I); they are the fields of the core's ``Params`` (every name and
/// default: :attr:`params`), each a number, a 1-D or a 2-D sequence (a gain: a scalar, a
/// diagonal, or a symmetric positive-definite matrix) or a name (``books``: ``"sampled"``, the
/// default, exact discrete-time energy books, or ``"paper"``; ``envelope``: ``"robot"``, the
/// default safety envelope, ``"reduced"`` or ``"off"``, spec §8; ``tank_share``: ``"paper"``, the
/// default, or ``"implicit"``, eq. 15's α at the next budget's β, spec §5c), read by serde as
/// from TOML.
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
        let mut table = toml::Table::new();
        for (key, value) in params.iter().flat_map(|p| p.iter()) {
            let name: String = key.extract()?;
            let value = param_value(&name, &value)?;
            table.insert(name, value);
        }
        let core_params = Params::from_toml_table(table)?;
        Ok(Controller { inner: Mutex::new(nsb_core::Controller::new(model, core_params, variant)?) })
    }

    /// One control step from the measured joint positions ``q`` and velocities ``dq`` (7 values
    /// each). With ``wrench`` (6 values, ``[f; m]`` at the TCP in world axes) the measured wrench
    /// replaces the momentum observer's estimate. Returns the joint torque, shape (7,); with
    /// ``out`` (a writable, C-contiguous float64 array of shape (7,), e.g. MuJoCo's
    /// ``data.qfrc_applied``) the torque is written into it and ``out`` is returned, without
    /// allocating a new array. Inputs may be any 1-D sequences or arrays, strided or not.
    /// ``dt`` is the measured time since the previous step, s (``None``: the parameter ``dt``);
    /// the observer, the admittance model and the energy books integrate over it (the first two
    /// in substeps where it is longer than their stable step, spec §5b).
    ///
    /// Raises :class:`InputError` (wrong length, NaN/inf, a velocity above
    /// ``velocity_limit_factor`` × the URDF limit, a bad ``out``; ``dt`` not finite, ≤ 0 or above
    /// 100 × the parameter ``dt``) or :class:`NumericalError`; then the controller state is
    /// unchanged.
    #[pyo3(signature = (q, dq, wrench = None, out = None, dt = None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        wrench: Option<&Bound<'py, PyAny>>,
        out: Option<&Bound<'py, PyAny>>,
        dt: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        // Every argument is converted, and `out` checked and borrowed for writing, before the
        // step: a bad `out` (read-only, wrong dtype/shape, strided) leaves the state unchanged.
        let q = vector::<DOF>(q, "q")?;
        let dq = vector::<DOF>(dq, "dq")?;
        let wrench = wrench.map(|w| vector::<6>(w, "wrench")).transpose()?;
        let dt = optional_real(dt, "dt")?;
        let mut out = out.map(|o| borrowed_out::<Ix1>(o, "out", &[DOF])).transpose()?;
        // The core step without the GIL, on the fixed-size copies above.
        let torque = py.detach(|| {
            let mut core = self.core();
            let (q, dq) = (q.as_slice(), dq.as_slice());
            let stepped = match (&wrench, dt) {
                (Some(w), Some(period)) => core.step_with_wrench_and_period(q, dq, w.as_slice(), period),
                (Some(w), None) => core.step_with_wrench(q, dq, w.as_slice()),
                (None, Some(period)) => core.step_with_period(q, dq, period),
                (None, None) => core.step(q, dq),
            };
            // The core names the measured period `period`; in Python it is the argument `dt`.
            let report = stepped.map_err(|e| match e {
                nsb_core::Error::Input { argument: "period", index, kind } => {
                    nsb_core::Error::Input { argument: "dt", index, kind }
                }
                e => e,
            })?;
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
        let mut out = out.map(|o| borrowed_out::<Ix1>(o, "out", &[REPORT_WIDTH])).transpose()?;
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
    /// ``tank_max``, ``w2 ≥ 0``, ``R_d`` a rotation), then it must be of this controller's
    /// configuration (the same variant, ``books``, ``tank_share``, every parameter and the
    /// robot); otherwise :class:`InputError` naming ``state`` and what differs, and the
    /// controller is unchanged.
    fn restore(&self, state: PyRef<'_, ControllerState>) -> NsbResult<()> {
        Ok(self.core().restore(&state.inner)?)
    }

    /// The parameters in effect, as a dict (gains as float, 1-D diagonal or 2-D matrix), in the
    /// order of :class:`nsb_core::Params`'s fields.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let table = self.core().params().to_toml_table();
        let dict = PyDict::new(py);
        for name in Params::names() {
            if let Some(value) = table.get(*name) {
                dict.set_item(*name, param_to_py(py, value)?)?;
            }
        }
        Ok(dict)
    }

    /// The variant's name, one of :data:`nsb.VARIANTS`.
    #[getter]
    fn variant(&self) -> &'static str {
        self.core().variant().name()
    }

    /// The compiled copy of the step that runs, one of ``CODE_PATHS`` (nsb_core::cpu).
    #[getter]
    fn code_path(&self) -> &'static str {
        self.core().code_path().name()
    }

    /// Runs the steps on another compiled copy (bit-identical results): an ``InputError``
    /// naming ``code_path`` for an unknown name or one this CPU cannot run.
    #[setter]
    fn set_code_path(&self, code_path: &str) -> NsbResult<()> {
        Ok(self.core().set_code_path(parse_code_path(code_path)?)?)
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

    fn __repr__(&self) -> String {
        let name = self.core().model().name.clone();
        format!("Controller(robot={name:?}, variant={:?})", self.variant())
    }
}

/// Benchmark hook, not API (a private module function, not a method of the public class): runs
/// ``iterations`` core steps of ``controller`` at ``(q, dq)`` inside Rust and returns the mean
/// seconds per step, so bench/step_bench.py can compare a Python ``step`` call with the Rust
/// step alone in the same process. Advances the controller's state.
#[pyfunction]
pub fn _bench_rust_step(
    controller: PyRef<'_, Controller>,
    q: &Bound<'_, PyAny>,
    dq: &Bound<'_, PyAny>,
    iterations: u32,
) -> NsbResult<f64> {
    let q = vector::<DOF>(q, "q")?;
    let dq = vector::<DOF>(dq, "dq")?;
    let mut core = controller.core();
    let start = std::time::Instant::now();
    for _ in 0..iterations {
        std::hint::black_box(core.step(q.as_slice(), dq.as_slice())?.torque[0]);
    }
    Ok(start.elapsed().as_secs_f64() / f64::from(iterations.max(1)))
}

/// A copy of the controller's full state (from :meth:`Controller.state`), to hand to
/// :meth:`Controller.restore` for replay. Opaque; compare with ``==``.
#[pyclass(module = "nsb._nsb", name = "ControllerState", frozen, eq)]
#[derive(PartialEq)]
pub struct ControllerState {
    pub(crate) inner: nsb_core::ControllerState,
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

/// The getters, `as_dict`, `COLUMNS` and the flattening, from the core's one list of the
/// report's fields ([`nsb_core::report_fields!`]).
macro_rules! py_report {
    (
        scalars { $($s:ident : $sdoc:literal),* $(,)? }
        flags { $($f:ident : $fdoc:literal),* $(,)? }
        vectors { $($v:ident : $vty:ty [$n:literal] : $vdoc:literal),* $(,)? }
    ) => {
        /// Number of columns of a flattened report.
        pub(crate) const REPORT_WIDTH: usize = 1 + $( { let _ = stringify!($s); 1 } + )* $( { let _ = stringify!($f); 1 } + )* $( $n + )* 0;

        /// Names of the flag columns (booleans, flattened as 0/1).
        pub(crate) const FLAG_NAMES: &[&str] = &[$(stringify!($f)),*];

        pub(crate) fn flatten(report: &nsb_core::Report, row: &mut [f64; REPORT_WIDTH]) {
            let mut i = 0;
            row[i] = report.step_index as f64;
            i += 1;
            $( row[i] = report.$s; i += 1; )*
            $( row[i] = if report.$f { 1.0 } else { 0.0 }; i += 1; )*
            $( row[i..i + $n].copy_from_slice(report.$v.as_slice()); i += $n; )*
            debug_assert_eq!(i, REPORT_WIDTH);
        }

        pub(crate) fn column_names() -> Vec<String> {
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
            $( #[doc = concat!($vdoc, " Shape (", stringify!($n), ",).")] #[getter] fn $v<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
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

nsb_core::report_fields!(py_report);
