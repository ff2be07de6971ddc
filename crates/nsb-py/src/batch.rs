//! `nsb.ControllerBatch` and `nsb.PerMember`: the core [`nsb_core::ControllerBatch`] as a
//! Python class, and the marker of a per-member keyword parameter. Inputs are copied into preallocated buffers, the step runs
//! with the GIL released, the torques are copied out.

use std::sync::Arc;

use numpy::ndarray::{Array2, Ix2};
use numpy::{IntoPyArray, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

/// One value per member of a :class:`ControllerBatch` for one keyword parameter:
/// ``ControllerBatch(robot, 3, nullspace_stiffness=PerMember([5, 10, 20]))``.
#[pyclass(module = "nsb._nsb", name = "PerMember", frozen)]
pub struct PerMember {
    values: Py<PyList>,
}

#[pymethods]
impl PerMember {
    #[new]
    fn new(values: &Bound<'_, PyAny>) -> PyResult<Self> {
        let list = PyList::empty(values.py());
        for value in values.try_iter()? {
            list.append(value?)?;
        }
        Ok(PerMember { values: list.unbind() })
    }

    /// The values, member by member.
    #[getter]
    fn values<'py>(&self, py: Python<'py>) -> Bound<'py, PyList> {
        self.values.bind(py).clone()
    }

    fn __len__(&self, py: Python<'_>) -> usize {
        self.values.bind(py).len()
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        format!("PerMember({})", self.values.bind(py).repr().map(|r| r.to_string()).unwrap_or_default())
    }
}

use nsb_core::batch::{member_buffer, MAX_MEMBERS, MAX_THREADS};
use nsb_core::params::Params;
use nsb_core::{BatchError, Error, DOF};

use crate::controller::{column_names, flatten, param_value, parse_variant, FLAG_NAMES, REPORT_WIDTH};
use crate::convert::{borrowed_out, count, optional_real};
use crate::errors::{input_error_with, NsbPyError, NsbResult};
use crate::robot::Robot;

/// ``n`` controllers of one variant over one shared robot model, stepped together with the GIL
/// released, on ``threads`` threads (``None``: one per core; ``1``: in the calling thread).
///
/// ``n`` is at most 2**20 (1,048,576) and ``threads`` at most 256: beyond, or negative, a
/// :class:`ParameterError` naming it; a bool or a float is a ``TypeError``. A batch runs no
/// more threads than it has members (:attr:`threads` says how many run). A batch too large for
/// the memory left raises :class:`ParameterError` naming ``n`` (nothing is left allocated).
///
/// ``ControllerBatch(robot=None, n=1, variant="bypass", threads=None, **params)``: each keyword
/// parameter is as for :class:`Controller` and shared by every member, or
/// ``nsb.PerMember(values)``, one value per member (a sequence of ``n`` values). Member ``i``
/// is bit for bit a :class:`Controller` with its parameters stepped with row ``i``. A bad
/// parameter raises :class:`ParameterError` (or, for a value of the wrong type, ``TypeError``)
/// naming it, and the member for a ``PerMember`` value.
#[pyclass(module = "nsb._nsb", name = "ControllerBatch")]
pub struct ControllerBatch {
    inner: nsb_core::ControllerBatch,
    q: Vec<f64>,
    dq: Vec<f64>,
    torque: Vec<f64>,
}

/// A batch error as the binding raises it: the core argument `period` is `dt` in Python and the
/// core's `torque` is the caller's `out`.
fn batch_error(e: BatchError) -> NsbPyError {
    let error = match e.error {
        Error::Input { argument: "period", index, kind } => Error::Input { argument: "dt", index, kind },
        Error::Input { argument: "torque", index, kind } => Error::Input { argument: "out", index, kind },
        other => other,
    };
    NsbPyError::Member(BatchError { member: e.member, error })
}

/// Copies an `(n, 7)` array of real numbers named `argument` into `buffer` (row-major); any
/// strides, any real dtype. A wrong shape is an `InputError`, a wrong type a `TypeError`.
fn read_matrix(obj: &Bound<'_, PyAny>, argument: &'static str, rows: usize, buffer: &mut [f64]) -> NsbResult<()> {
    let py = obj.py();
    let owned;
    let array = match obj.cast::<PyArray2<f64>>() {
        Ok(a) => a,
        Err(_) => {
            let numpy = py.import("numpy")?;
            let type_error = || {
                NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
                    "argument `{argument}`: expected an array of real numbers of shape ({rows}, {DOF}), got {}",
                    crate::convert::type_name(obj)
                )))
            };
            let any = numpy.call_method1("asarray", (obj,)).map_err(|_| type_error())?;
            let kind: String = any.getattr("dtype")?.getattr("kind")?.extract()?;
            if !matches!(kind.as_str(), "i" | "u" | "f") {
                return Err(type_error());
            }
            let any = numpy.call_method1("asarray", (any, "float64"))?;
            let shape: Vec<usize> = any.getattr("shape")?.extract()?;
            owned = match any.cast_into::<PyArray2<f64>>() {
                Ok(a) => a,
                Err(_) => {
                    return Err(input_error_with(format!(
                        "argument `{argument}` has shape {shape:?}, expected ({rows}, {DOF})"
                    ))
                    .into())
                }
            };
            &owned
        }
    };
    if array.shape() != [rows, DOF] {
        return Err(input_error_with(format!(
            "argument `{argument}` has shape {:?}, expected ({rows}, {DOF})",
            array.shape()
        ))
        .into());
    }
    let view =
        array.try_readonly().map_err(|e| NsbPyError::Py(pyo3::exceptions::PyValueError::new_err(e.to_string())))?;
    for (slot, value) in buffer.iter_mut().zip(view.as_array().iter()) {
        *slot = *value;
    }
    Ok(())
}

/// The argument `n`: an integer from 0 to `MAX_MEMBERS` (see [`count`]).
fn member_count(obj: &Bound<'_, PyAny>) -> PyResult<usize> {
    Ok(count(obj, "n", MAX_MEMBERS)?)
}

/// The argument `threads`: `None`, or an integer from 0 to `MAX_THREADS` (see [`count`]).
fn thread_count(obj: &Bound<'_, PyAny>) -> PyResult<Option<usize>> {
    if obj.is_none() {
        return Ok(None);
    }
    Ok(Some(count(obj, "threads", MAX_THREADS)?))
}

/// Each member's parameters from the keyword arguments (each shared, or a `PerMember` of `n`
/// values), read through serde as `Controller` reads its own; an error of one member's value
/// names the member. The parameters' vector is reserved fallibly (`n` may be near the bound).
fn member_params(py: Python<'_>, n: usize, params: Option<&Bound<'_, PyDict>>) -> NsbResult<Vec<Params>> {
    let mut shared = toml::Table::new();
    let mut per_member: Vec<(String, Vec<toml::Value>)> = Vec::new();
    for (key, value) in params.iter().flat_map(|p| p.iter()) {
        let name: String = key.extract()?;
        let Ok(values) = value.cast::<PerMember>() else {
            shared.insert(name.clone(), param_value(&name, &value)?);
            continue;
        };
        let values = values.get().values.bind(py);
        if values.len() != n {
            let reason = format!("per_member has {} values, expected one per member ({n})", values.len());
            return Err(Error::parameter(name, reason).into());
        }
        let converted = values
            .iter()
            .enumerate()
            .map(|(i, value)| param_value(&name, &value).map_err(|e| in_member(py, i, e)))
            .collect::<NsbResult<Vec<_>>>()?;
        per_member.push((name, converted));
    }
    let mut members = member_buffer::<Params>(n, 1).map_err(NsbPyError::Member)?;
    if per_member.is_empty() {
        // Every member alike: read once (a batch of 10⁶ members would otherwise read the same
        // table 10⁶ times).
        let params = Params::from_toml_table(shared)?;
        members.resize(n, params);
        return Ok(members);
    }
    for i in 0..n {
        let mut table = shared.clone();
        for (name, values) in &per_member {
            table.insert(name.clone(), values[i].clone());
        }
        let member = Params::from_toml_table(table)
            .map_err(|error| NsbPyError::Member(BatchError { member: Some(i), error }))?;
        members.push(member);
    }
    Ok(members)
}

/// `error`, of member `i`'s value of a keyword parameter, as it names the member: a core error
/// as a member's error, a Python one (a `TypeError`) of the same class with `member i: ` first.
fn in_member(py: Python<'_>, i: usize, error: NsbPyError) -> NsbPyError {
    match error {
        NsbPyError::Core(error) => NsbPyError::Member(BatchError { member: Some(i), error }),
        NsbPyError::Py(e) => {
            let message = format!("member {i}: {}", e.value(py));
            NsbPyError::Py(PyErr::from_type(e.get_type(py), message))
        }
        other => other,
    }
}

#[pymethods]
impl ControllerBatch {
    #[new]
    #[pyo3(signature = (robot = None, n = 1, variant = "bypass", threads = None, **params))]
    fn new(
        py: Python<'_>,
        robot: Option<PyRef<'_, Robot>>,
        #[pyo3(from_py_with = member_count)] n: usize,
        variant: &str,
        #[pyo3(from_py_with = thread_count)] threads: Option<usize>,
        params: Option<&Bound<'_, PyDict>>,
    ) -> NsbResult<Self> {
        let variant = parse_variant(variant)?;
        if n == 0 {
            return Err(Error::parameter("n", "a batch needs at least one member").into());
        }
        if threads == Some(0) {
            return Err(Error::parameter("threads", "must be at least 1 (None: one per core)").into());
        }
        let model = match robot {
            Some(robot) => robot.model.clone(),
            None => Robot::bundled_model(py)?,
        };
        let members = member_params(py, n, params)?;
        let inner = nsb_core::ControllerBatch::new(Arc::new(model), members, variant, threads.unwrap_or(0))
            .map_err(NsbPyError::Member)?;
        let buffer = || -> NsbResult<Vec<f64>> {
            let mut buffer = member_buffer::<f64>(n, DOF).map_err(NsbPyError::Member)?;
            buffer.resize(n * DOF, 0.0);
            Ok(buffer)
        };
        Ok(ControllerBatch { inner, q: buffer()?, dq: buffer()?, torque: buffer()? })
    }

    /// One step of every member, with the GIL released: row ``i`` of ``q`` and ``dq`` (shape
    /// ``(n, 7)``) is member ``i``'s measured joint state. Returns the torques, shape ``(n, 7)``,
    /// or writes them into ``out`` (C-contiguous float64, ``(n, 7)``) and returns it. ``dt`` is
    /// the measured period since the previous step, for every member (``None``: each member's
    /// parameter ``dt``).
    ///
    /// Every member's input is checked before any member steps: a bad one raises
    /// :class:`InputError` naming the member (``member 3: argument `dq`[2] is not finite``), and
    /// if a member's step fails (:class:`NumericalError`) every member is put back; either way
    /// no member's state changes and ``out`` is untouched.
    #[pyo3(signature = (q, dq, dt = None, out = None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        dt: Option<&Bound<'py, PyAny>>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let n = self.inner.len();
        let dt = optional_real(dt, "dt")?;
        read_matrix(q, "q", n, &mut self.q)?;
        read_matrix(dq, "dq", n, &mut self.dq)?;
        // Checked and borrowed for writing before the step, as `Controller.step` does: a bad
        // `out` is refused with every member's state unchanged.
        let out = out.map(|o| borrowed_out::<Ix2>(o, "out", &[n, DOF])).transpose()?;
        let (inner, q, dq, torque) = (&mut self.inner, &self.q, &self.dq, &mut self.torque);
        py.detach(|| inner.step(q, dq, dt, torque)).map_err(batch_error)?;
        match out {
            Some((array, mut view)) => {
                view.as_slice_mut().map_err(PyErr::from)?.copy_from_slice(&self.torque);
                drop(view);
                Ok(array.into_any())
            }
            None => Ok(Array2::from_shape_vec((n, DOF), self.torque.clone())
                .map_err(|e| NsbPyError::Py(pyo3::exceptions::PyValueError::new_err(e.to_string())))?
                .into_pyarray(py)
                .into_any()),
        }
    }

    /// Starts a new run of every member, member ``i`` at ``q[i]`` (shape ``(n, 7)``); all or
    /// nothing.
    fn reset(&mut self, q: &Bound<'_, PyAny>) -> NsbResult<()> {
        let n = self.inner.len();
        read_matrix(q, "q", n, &mut self.q)?;
        self.inner.reset(&self.q).map_err(batch_error)
    }

    /// Every member's last report flattened in :attr:`Report.COLUMNS` order, shape
    /// ``(n, len(Report.COLUMNS))``, into a new array or into ``out`` (C-contiguous float64).
    #[pyo3(signature = (out = None))]
    fn report_rows<'py>(&self, py: Python<'py>, out: Option<&Bound<'py, PyAny>>) -> NsbResult<Bound<'py, PyAny>> {
        let n = self.inner.len();
        let write = |slice: &mut [f64]| {
            for (member, row) in self.inner.members().iter().zip(slice.chunks_exact_mut(REPORT_WIDTH)) {
                let mut flat = [0.0; REPORT_WIDTH];
                flatten(member.report(), &mut flat);
                row.copy_from_slice(&flat);
            }
        };
        match out {
            Some(o) => {
                let (array, mut view) = borrowed_out::<Ix2>(o, "out", &[n, REPORT_WIDTH])?;
                write(view.as_slice_mut().map_err(PyErr::from)?);
                drop(view);
                Ok(array.into_any())
            }
            None => {
                let mut rows = vec![0.0; n * REPORT_WIDTH];
                write(&mut rows);
                Ok(Array2::from_shape_vec((n, REPORT_WIDTH), rows)
                    .map_err(|e| NsbPyError::Py(pyo3::exceptions::PyValueError::new_err(e.to_string())))?
                    .into_pyarray(py)
                    .into_any())
            }
        }
    }

    /// Every member's last report as arrays, one row per member, by field name (the fields of
    /// :class:`Report`): ``report["tank_energy"]`` shape ``(n,)``, ``report["torque"]`` shape
    /// ``(n, 7)``; flags are bool, ``step_index`` int64, the rest float64. A new dict.
    #[getter]
    fn report<'py>(&self, py: Python<'py>) -> NsbResult<Bound<'py, PyDict>> {
        let rows = self.report_rows(py, None)?;
        let rows = rows.cast::<PyArray2<f64>>().map_err(PyErr::from)?;
        let numpy = py.import("numpy")?;
        let fields = PyDict::new(py);
        let names = column_names();
        let mut start = 0;
        while start < names.len() {
            // A vector field spans the columns `name[0]`, `name[1]`, …
            let (base, is_vector) = match names[start].split_once('[') {
                Some((base, _)) => (base.to_string(), true),
                None => (names[start].clone(), false),
            };
            let mut end = start + 1;
            while is_vector && end < names.len() && names[end].split_once('[').is_some_and(|(b, _)| b == base) {
                end += 1;
            }
            let slice = pyo3::types::PySlice::new(py, start as isize, end as isize, 1);
            let index = if is_vector {
                (pyo3::types::PySlice::full(py), slice).into_pyobject(py)?.into_any()
            } else {
                (pyo3::types::PySlice::full(py), start).into_pyobject(py)?.into_any()
            };
            let column = rows.get_item(index)?;
            let dtype = if FLAG_NAMES.contains(&base.as_str()) {
                "bool"
            } else if base == "step_index" {
                "int64"
            } else {
                "float64"
            };
            fields.set_item(&base, numpy.call_method1("ascontiguousarray", (column, dtype))?)?;
            start = end;
        }
        Ok(fields)
    }

    /// A copy of member ``i``'s full state (:meth:`Controller.restore` takes it).
    fn state(&self, i: usize) -> NsbResult<crate::controller::ControllerState> {
        let member = self.inner.members().get(i).ok_or_else(|| self.index_error(i))?;
        Ok(crate::controller::ControllerState { inner: member.state() })
    }

    /// Replaces member ``i``'s state with one from :meth:`state` or :meth:`Controller.state`
    /// of this member's configuration (see :meth:`Controller.restore`).
    fn restore(&mut self, i: usize, state: PyRef<'_, crate::controller::ControllerState>) -> NsbResult<()> {
        let error = self.index_error(i);
        let member = self.inner.member_mut(i).ok_or(error)?;
        member.restore(&state.inner).map_err(|error| NsbPyError::Member(BatchError { member: Some(i), error }))
    }

    /// The number of members.
    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// The number of threads that step the members: ``threads`` (or the cores), at most ``n``.
    #[getter]
    fn threads(&self) -> usize {
        self.inner.threads()
    }

    /// ``"bypass"`` or ``"constant"``.
    #[getter]
    fn variant(&self) -> &'static str {
        self.inner.members().first().map_or("bypass", |m| m.variant().name())
    }

    fn __repr__(&self) -> String {
        format!(
            "ControllerBatch(n={}, variant={:?}, threads={})",
            self.inner.len(),
            self.variant(),
            self.inner.threads()
        )
    }
}

impl ControllerBatch {
    fn index_error(&self, i: usize) -> NsbPyError {
        NsbPyError::Py(pyo3::exceptions::PyIndexError::new_err(format!(
            "member {i} out of range for a batch of {}",
            self.inner.len()
        )))
    }
}
