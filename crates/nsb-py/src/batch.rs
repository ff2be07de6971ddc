//! `nsb.ControllerBatch` and `nsb.PerMember`: the core [`nsb_core::ControllerBatch`] as a
//! Python class, and the marker of a per-member keyword parameter. Inputs are copied into preallocated buffers, the step runs
//! with the GIL released, the torques are copied out.

use std::sync::Arc;

use numpy::ndarray::Array2;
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

use nsb_core::params::Params;
use nsb_core::{BatchError, Error, DOF};

use crate::controller::{column_names, flatten, param_value, parse_variant, FLAG_NAMES, REPORT_WIDTH};
use crate::errors::{input_error, NsbPyError, NsbResult};
use crate::robot::Robot;

/// ``n`` controllers of one variant over one shared robot model, stepped together with the GIL
/// released, on ``threads`` threads (``None``: one per core; ``1``: in the calling thread).
///
/// ``ControllerBatch(robot=None, n=1, variant="bypass", threads=None, **params)``: each keyword
/// parameter is as for :class:`Controller` and shared by every member, or
/// ``nsb.PerMember(values)``, one value per member (a sequence of ``n`` values). Member ``i``
/// is bit for bit a :class:`Controller` with its parameters stepped with row ``i``. A bad
/// parameter raises :class:`ParameterError` naming it (and the member).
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

/// An `InputError` with `message`.
fn shape_error(py: Python<'_>, message: String) -> NsbPyError {
    match input_error(py) {
        Ok(class) => NsbPyError::Py(PyErr::from_type(class.clone(), message)),
        Err(e) => NsbPyError::Py(e),
    }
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
                    obj.get_type().name().map(|n| n.to_string()).unwrap_or_default()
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
                    return Err(shape_error(
                        py,
                        format!("argument `{argument}` has shape {shape:?}, expected ({rows}, {DOF})"),
                    ))
                }
            };
            &owned
        }
    };
    if array.shape() != [rows, DOF] {
        return Err(shape_error(
            py,
            format!("argument `{argument}` has shape {:?}, expected ({rows}, {DOF})", array.shape()),
        ));
    }
    let view =
        array.try_readonly().map_err(|e| NsbPyError::Py(pyo3::exceptions::PyValueError::new_err(e.to_string())))?;
    for (slot, value) in buffer.iter_mut().zip(view.as_array().iter()) {
        *slot = *value;
    }
    Ok(())
}

/// `out` for [`ControllerBatch::step`]: a writable, C-contiguous float64 array of shape `(n, 7)`.
fn out_matrix<'py>(obj: &Bound<'py, PyAny>, rows: usize) -> NsbResult<Bound<'py, PyArray2<f64>>> {
    let array = obj.cast::<PyArray2<f64>>().map_err(|_| {
        NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
            "argument `out`: expected a writable float64 numpy array of shape ({rows}, {DOF}), got {}",
            crate::controller::describe(obj)
        )))
    })?;
    if array.shape() != [rows, DOF] {
        return Err(shape_error(
            obj.py(),
            format!("argument `out` has shape {:?}, expected ({rows}, {DOF})", array.shape()),
        ));
    }
    if !array.is_c_contiguous() {
        return Err(Error::Input { argument: "out", index: None, kind: nsb_core::InputErrorKind::NotContiguous }.into());
    }
    Ok(array.clone())
}

#[pymethods]
impl ControllerBatch {
    #[new]
    #[pyo3(signature = (robot = None, n = 1, variant = "bypass", threads = None, **params))]
    fn new(
        py: Python<'_>,
        robot: Option<PyRef<'_, Robot>>,
        n: usize,
        variant: &str,
        threads: Option<usize>,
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
        // One keyword table per member, read into `Params` through serde as `Controller` does.
        let mut tables = vec![toml::Table::new(); n];
        for (key, value) in params.iter().flat_map(|p| p.iter()) {
            let name: String = key.extract()?;
            match value.cast::<PerMember>() {
                Ok(per_member) => {
                    let values = per_member.get().values.bind(py);
                    if values.len() != n {
                        let reason = format!("per_member has {} values, expected one per member ({n})", values.len());
                        return Err(Error::parameter(name, reason).into());
                    }
                    for (table, value) in tables.iter_mut().zip(values.iter()) {
                        table.insert(name.clone(), param_value(&name, &value)?);
                    }
                }
                Err(_) => {
                    let value = param_value(&name, &value)?;
                    for table in tables.iter_mut() {
                        table.insert(name.clone(), value.clone());
                    }
                }
            }
        }
        let mut members = Vec::with_capacity(n);
        for (i, table) in tables.into_iter().enumerate() {
            let member = Params::from_toml_table(table)
                .map_err(|error| NsbPyError::Member(BatchError { member: Some(i), error }))?;
            members.push(member);
        }
        let inner = nsb_core::ControllerBatch::new(Arc::new(model), members, variant, threads.unwrap_or(0))
            .map_err(NsbPyError::Member)?;
        Ok(ControllerBatch { inner, q: vec![0.0; n * DOF], dq: vec![0.0; n * DOF], torque: vec![0.0; n * DOF] })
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
        dt: Option<f64>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let n = self.inner.len();
        read_matrix(q, "q", n, &mut self.q)?;
        read_matrix(dq, "dq", n, &mut self.dq)?;
        let out = out.map(|o| out_matrix(o, n)).transpose()?;
        // Borrowed for writing before the step, as `Controller.step` does: a read-only (or
        // otherwise borrowed) `out` is refused with every member's state unchanged.
        let view = out
            .as_ref()
            .map(|array| {
                array.try_readwrite().map_err(|e| {
                    NsbPyError::Py(pyo3::exceptions::PyValueError::new_err(format!(
                        "argument `out` is not writable: {e}"
                    )))
                })
            })
            .transpose()?;
        let (inner, q, dq, torque) = (&mut self.inner, &self.q, &self.dq, &mut self.torque);
        py.detach(|| inner.step(q, dq, dt, torque)).map_err(batch_error)?;
        match (out, view) {
            (Some(array), Some(mut view)) => {
                view.as_slice_mut()
                    .map_err(|e| NsbPyError::Py(pyo3::exceptions::PyValueError::new_err(e.to_string())))?
                    .copy_from_slice(&self.torque);
                drop(view);
                Ok(array.into_any())
            }
            _ => Ok(Array2::from_shape_vec((n, DOF), self.torque.clone())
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
                let array = o.cast::<PyArray2<f64>>().map_err(|_| {
                    NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
                        "argument `out`: expected a float64 numpy array of shape ({n}, {REPORT_WIDTH})"
                    )))
                })?;
                if array.shape() != [n, REPORT_WIDTH] || !array.is_c_contiguous() {
                    return Err(shape_error(
                        py,
                        format!(
                            "argument `out` has shape {:?}, expected C-contiguous ({n}, {REPORT_WIDTH})",
                            array.shape()
                        ),
                    ));
                }
                let mut view = array.try_readwrite().map_err(|e| {
                    NsbPyError::Py(pyo3::exceptions::PyValueError::new_err(format!(
                        "argument `out` is not writable: {e}"
                    )))
                })?;
                write(
                    view.as_slice_mut()
                        .map_err(|e| NsbPyError::Py(pyo3::exceptions::PyValueError::new_err(e.to_string())))?,
                );
                drop(view);
                Ok(array.clone().into_any())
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

    /// The number of threads that step the members.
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
