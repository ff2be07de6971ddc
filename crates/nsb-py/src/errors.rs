//! The binding's one error type and its mapping to Python exceptions (the only place that maps).
//!
//! Every `#[pymethods]` function returns [`NsbResult`]. `?` lifts both core errors
//! ([`nsb_core::Error`]) and Python errors ([`PyErr`], e.g. a `TypeError` from a converter) into
//! [`NsbPyError`]; pyo3 then turns it into an exception through `From<NsbPyError> for PyErr`:
//!
//! | core error | Python exception | bases |
//! |---|---|---|
//! | `Error::Urdf` | `nsb.UrdfError` | `NsbError` |
//! | `Error::Parameter` | `nsb.ParameterError` | `NsbError`, `ValueError` |
//! | `Error::Input` | `nsb.InputError` | `NsbError`, `ValueError` |
//! | `Error::Numerical` | `nsb.NumericalError` | `NsbError`, `ArithmeticError` |
//! | `Error::Log` | `nsb.LogError` | `NsbError`, `OSError` |
//! | [`NsbPyError::Shape`] (binding) | `nsb.InputError` | `NsbError`, `ValueError` |
//! | [`NsbPyError::OutShape`] (binding) | `nsb.InputError` | `NsbError`, `ValueError` |
//! | [`NsbPyError::OutDtype`] (binding) | `nsb.InputError` | `NsbError`, `ValueError` |
//! | [`NsbPyError::Member`] (a batch member's core error) | as its core error | |
//! | [`NsbPyError::Type`] (binding) | `TypeError` | |
//!
//! `NsbError` itself subclasses `Exception`. The classes are created once per process (Python
//! `type(name, bases, dict)`, since a PyO3 exception macro takes a single base) and added to the
//! module by [`register`].

use pyo3::exceptions::{PyArithmeticError, PyException, PyOSError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

/// Everything a binding function can fail with.
#[derive(Debug)]
pub enum NsbPyError {
    /// An error returned by nsb-core.
    Core(nsb_core::Error),
    /// An argument of the wrong type or dtype (`TypeError`).
    Type {
        /// The argument's name.
        argument: &'static str,
        /// The Python type it had.
        got: String,
    },
    /// An array argument of the wrong dimension (`InputError`).
    Shape {
        /// The argument's name.
        argument: &'static str,
        /// The length of the 1-D array expected.
        expected: usize,
        /// The shape it had.
        shape: Vec<usize>,
    },
    /// An `out=` array of the wrong shape (`InputError`).
    OutShape {
        /// The argument's name.
        argument: &'static str,
        /// The shape expected.
        expected: Vec<usize>,
        /// The shape it had.
        shape: Vec<usize>,
    },
    /// An `out=` NumPy array of another dtype than float64 (`InputError`).
    OutDtype {
        /// The argument's name.
        argument: &'static str,
        /// The shape expected.
        expected: Vec<usize>,
        /// The dtype it had.
        dtype: String,
    },
    /// An error of one member of a `ControllerBatch` (`None`: of the whole batch), raised as
    /// the member's core error would be, its message prefixed with `member i: `.
    Member(nsb_core::BatchError),
    /// An error already expressed as a Python exception.
    Py(PyErr),
}

/// The result type of every binding function.
pub type NsbResult<T> = Result<T, NsbPyError>;

impl From<nsb_core::Error> for NsbPyError {
    fn from(e: nsb_core::Error) -> Self {
        NsbPyError::Core(e)
    }
}

impl From<PyErr> for NsbPyError {
    fn from(e: PyErr) -> Self {
        NsbPyError::Py(e)
    }
}

impl From<NsbPyError> for PyErr {
    fn from(e: NsbPyError) -> PyErr {
        match e {
            NsbPyError::Py(e) => e,
            NsbPyError::Type { argument, got } => PyTypeError::new_err(format!(
                "argument `{argument}`: expected a 1-D sequence or array of real numbers, got {got}"
            )),
            NsbPyError::Shape { argument, expected, shape } => input_error_with(format!(
                "argument `{argument}` has shape {shape:?}, expected a 1-D array of length {expected}"
            )),
            NsbPyError::OutShape { argument, expected, shape } => {
                input_error_with(format!("argument `{argument}` has shape {shape:?}, expected {expected:?}"))
            }
            NsbPyError::OutDtype { argument, expected, dtype } => input_error_with(format!(
                "argument `{argument}` has dtype {dtype}, expected a float64 array of shape {expected:?}"
            )),
            NsbPyError::Core(e) => Python::attach(|py| core_to_pyerr(py, &e, e.to_string())),
            NsbPyError::Member(e) => Python::attach(|py| core_to_pyerr(py, &e.error, e.to_string())),
        }
    }
}

/// An `nsb.InputError` with `message` (raised by the binding itself, not the core).
pub fn input_error_with(message: String) -> PyErr {
    Python::attach(|py| match input_error(py) {
        Ok(class) => PyErr::from_type(class.clone(), message),
        Err(_) => PyValueError::new_err(message),
    })
}

fn core_to_pyerr(py: Python<'_>, e: &nsb_core::Error, message: String) -> PyErr {
    let class = match e {
        nsb_core::Error::Urdf { .. } => urdf_error(py),
        nsb_core::Error::Parameter { .. } => parameter_error(py),
        nsb_core::Error::Input { .. } => input_error(py),
        nsb_core::Error::Numerical { .. } => numerical_error(py),
        nsb_core::Error::Log { .. } => log_error(py),
        // Any other (newer) core error is still an NsbError; give it its own class here when
        // the bindings expose what returns it.
        #[allow(unreachable_patterns)]
        _ => nsb_error(py),
    };
    match class {
        Ok(class) => PyErr::from_type(class.clone(), message),
        // Only if the interpreter cannot create a class at all; keep the message.
        Err(_) => PyValueError::new_err(message),
    }
}

static NSB_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static URDF_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static PARAMETER_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static INPUT_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static NUMERICAL_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static LOG_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();

fn new_class<'py>(py: Python<'py>, name: &str, doc: &str, bases: Bound<'py, PyTuple>) -> PyResult<Py<PyType>> {
    let dict = PyDict::new(py);
    dict.set_item("__doc__", doc)?;
    dict.set_item("__module__", "nsb._nsb")?;
    let class = py.get_type::<PyType>().call1((name, bases, dict))?;
    Ok(class.cast_into::<PyType>()?.unbind())
}

/// `nsb.NsbError(Exception)`: base of every error nsb raises.
pub fn nsb_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    NSB_ERROR
        .get_or_try_init(py, || {
            let bases = PyTuple::new(py, [py.get_type::<PyException>()])?;
            new_class(py, "NsbError", "Base class of every error raised by nsb.", bases)
        })
        .map(|c| c.bind(py))
}

/// `nsb.UrdfError(NsbError)`.
pub fn urdf_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    URDF_ERROR
        .get_or_try_init(py, || {
            let bases = PyTuple::new(py, [nsb_error(py)?.clone()])?;
            new_class(
                py,
                "UrdfError",
                "The URDF could not be read or parsed, or describes a robot nsb cannot control \
                 (not a 7-joint revolute chain to the TCP, invalid inertia, missing limits, ...). \
                 The message names the offending link or joint.",
                bases,
            )
        })
        .map(|c| c.bind(py))
}

/// `nsb.ParameterError(NsbError, ValueError)`.
pub fn parameter_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    PARAMETER_ERROR
        .get_or_try_init(py, || {
            let bases = PyTuple::new(py, [nsb_error(py)?.clone(), py.get_type::<PyValueError>()])?;
            new_class(
                py,
                "ParameterError",
                "A controller parameter is invalid; the message names the parameter. \
                 Also a ValueError.",
                bases,
            )
        })
        .map(|c| c.bind(py))
}

/// `nsb.InputError(NsbError, ValueError)`.
pub fn input_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    INPUT_ERROR
        .get_or_try_init(py, || {
            let bases = PyTuple::new(py, [nsb_error(py)?.clone(), py.get_type::<PyValueError>()])?;
            new_class(
                py,
                "InputError",
                "An input array has the wrong length or shape, or a non-finite element, or an `out` \
                 array is of another dtype or shape, strided, read-only or shares memory with \
                 another output; the message names the argument (and the index). Also a ValueError.",
                bases,
            )
        })
        .map(|c| c.bind(py))
}

/// `nsb.NumericalError(NsbError, ArithmeticError)`.
pub fn numerical_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    NUMERICAL_ERROR
        .get_or_try_init(py, || {
            let bases = PyTuple::new(py, [nsb_error(py)?.clone(), py.get_type::<PyArithmeticError>()])?;
            new_class(
                py,
                "NumericalError",
                "A computation overflowed to a non-finite value from finite but extreme inputs; \
                 the message names the quantity. No state was changed. Also an ArithmeticError.",
                bases,
            )
        })
        .map(|c| c.bind(py))
}

/// `nsb.LogError(NsbError, OSError)`.
pub fn log_error(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    LOG_ERROR
        .get_or_try_init(py, || {
            let bases = PyTuple::new(py, [nsb_error(py)?.clone(), py.get_type::<PyOSError>()])?;
            new_class(
                py,
                "LogError",
                "The MCAP logger could not create, write or finish its file (the message names \
                 the file), or was used after finish/abort. Also an OSError.",
                bases,
            )
        })
        .map(|c| c.bind(py))
}

/// Adds the exception classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("NsbError", nsb_error(py)?)?;
    m.add("UrdfError", urdf_error(py)?)?;
    m.add("ParameterError", parameter_error(py)?)?;
    m.add("InputError", input_error(py)?)?;
    m.add("NumericalError", numerical_error(py)?)?;
    m.add("LogError", log_error(py)?)?;
    Ok(())
}
