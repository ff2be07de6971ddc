//! Argument and result converters between Python objects and nalgebra types.
//!
//! Inputs: any 1-D sequence or array of real numbers with the right length is accepted (a
//! float64 NumPy array is read without copying through NumPy). Failures are returned as
//! [`NsbPyError`] and mapped to exceptions in [`crate::errors`]: a wrong type or dtype is a
//! `TypeError`, a wrong shape or length or a NaN/inf is an `nsb.InputError`, each naming the
//! argument (and the index of the first non-finite element).
//!
//! Outputs: new C-contiguous float64 NumPy arrays.

use nalgebra::{SMatrix, SVector};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::{NsbPyError, NsbResult};
use nsb_core::error::check_finite;
use nsb_core::{Error, InputErrorKind};

/// Reads a length-`N` vector argument named `argument`.
pub fn vector<const N: usize>(obj: &Bound<'_, PyAny>, argument: &'static str) -> NsbResult<SVector<f64, N>> {
    // Fast path: a float64 ndarray (any strides).
    if let Ok(array) = obj.cast::<PyArray1<f64>>() {
        if let Ok(readonly) = array.try_readonly() {
            return from_view::<N>(readonly.as_array().iter().copied(), readonly.len(), argument);
        }
    }
    let py = obj.py();
    let numpy = py.import("numpy")?;
    let array = numpy.call_method1("asarray", (obj,)).map_err(|_| type_error(obj, argument))?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    let ndim: usize = array.getattr("ndim")?.extract()?;
    if !matches!(kind.as_str(), "i" | "u" | "f") || ndim == 0 {
        return Err(type_error(obj, argument));
    }
    if ndim != 1 {
        let shape: Vec<usize> = array.getattr("shape")?.extract()?;
        return Err(NsbPyError::Shape { argument, expected: N, shape });
    }
    let array = numpy.call_method1("asarray", (array, "float64"))?;
    let array = array.cast::<PyArray1<f64>>().map_err(PyErr::from)?;
    let readonly = array.try_readonly().map_err(|_| type_error(obj, argument))?;
    from_view::<N>(readonly.as_array().iter().copied(), readonly.len(), argument)
}

fn from_view<const N: usize>(
    values: impl Iterator<Item = f64>,
    len: usize,
    argument: &'static str,
) -> NsbResult<SVector<f64, N>> {
    if len != N {
        return Err(Error::Input {
            argument,
            index: None,
            kind: InputErrorKind::WrongLength { expected: N, got: len },
        }
        .into());
    }
    let mut out = SVector::<f64, N>::zeros();
    for (slot, value) in out.iter_mut().zip(values) {
        *slot = value;
    }
    check_finite(argument, out.as_slice())?;
    Ok(out)
}

fn type_error(obj: &Bound<'_, PyAny>, argument: &'static str) -> NsbPyError {
    let got = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".to_owned());
    NsbPyError::Type { argument, got }
}

/// A new `(N,)` float64 array.
pub fn to_array1<'py, const N: usize>(py: Python<'py>, v: &SVector<f64, N>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v.as_slice())
}

/// A new C-contiguous `(R, C)` float64 array.
pub fn to_array2<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &SMatrix<f64, R, C>,
) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((R, C), |(i, j)| m[(i, j)]).into_pyarray(py)
}
