//! Argument and result converters between Python objects and nalgebra types.
//!
//! Inputs: any 1-D sequence or array of real numbers with the right length is accepted (a
//! float64 NumPy array is read without copying through NumPy). Failures are returned as
//! [`NsbPyError`] and mapped to exceptions in [`crate::errors`]: a wrong type or dtype is a
//! `TypeError`, a wrong shape or length or a NaN/inf is an `nsb.InputError`, each naming the
//! argument (and the index of the first non-finite element).
//!
//! Outputs: new C-contiguous float64 NumPy arrays, or the caller's own arrays (`out=`, as
//! MuJoCo's `mj_jacSite` fills `jacp`): [`out_array`] checks one before anything is computed
//! and [`OutArray::write`] fills it, without allocating.

use nalgebra::{SMatrix, SVector};
use std::os::raw::c_int;

use numpy::npyffi::{
    get_type_object, npy_intp, NpyTypes, PyArrayObject, PyArrayObject_fields, NPY_ARRAY_ALIGNED,
    NPY_ARRAY_C_CONTIGUOUS, NPY_ARRAY_WRITEABLE,
};
use numpy::{
    PyArray1, PyArray2, PyArrayDescr, PyArrayDescrMethods, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::ffi;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyTuple;

use crate::errors::{NsbPyError, NsbResult};
use nsb_core::error::check_finite;
use nsb_core::{Error, InputErrorKind};

/// Reads a length-`N` vector argument named `argument`.
pub fn vector<const N: usize>(obj: &Bound<'_, PyAny>, argument: &'static str) -> NsbResult<SVector<f64, N>> {
    if let Some(fields) = plain_f64_array(obj) {
        // SAFETY: `fields` is the live array `obj`; `nd == 1`, so `dimensions` holds one length,
        // and a C-contiguous, aligned array of that length holds that many float64 values.
        // Copied out at once, with the GIL held (as below).
        unsafe {
            const CONTIGUOUS: c_int = NPY_ARRAY_C_CONTIGUOUS | NPY_ARRAY_ALIGNED;
            if fields.nd == 1 && *fields.dimensions == N as npy_intp && fields.flags & CONTIGUOUS == CONTIGUOUS {
                let slice = std::slice::from_raw_parts(fields.data.cast::<f64>(), N);
                return from_view::<N>(slice.iter().copied(), N, argument);
            }
        }
    }
    // Next: any aligned float64 ndarray (strided views, subclasses), read without numpy's dynamic borrow
    // tracking (which costs more than the read): the GIL is held and the values are copied out
    // here, before any other code runs, so nothing can write to the array or hold a Rust
    // reference to it meanwhile.
    if let Ok(array) = obj.cast::<PyArray1<f64>>() {
        // SAFETY: see above (`as_slice` checks alignment and contiguity).
        if let Ok(slice) = unsafe { array.as_slice() } {
            return from_view::<N>(slice.iter().copied(), slice.len(), argument);
        }
        if array.is_aligned() {
            // SAFETY: see above; `as_array` handles any strides of an aligned array.
            let view = unsafe { array.as_array() };
            return from_view::<N>(view.iter().copied(), view.len(), argument);
        }
    }
    let py = obj.py();
    let numpy = py.import("numpy")?;
    let array = numpy.call_method1("asarray", (obj,)).map_err(|_| type_error(obj, argument))?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    let ndim: usize = array.getattr("ndim")?.extract()?;
    // A list such as `[True, 0.0, …]` converts to a float array: refused like `[True] * 7`.
    if !matches!(kind.as_str(), "i" | "u" | "f") || ndim == 0 || holds_bool(obj, 0)? {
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
    NsbPyError::Type { argument, got: type_name(obj) }
}

/// The fields of `obj` if it is exactly a `numpy.ndarray` (not a subclass) whose dtype is
/// numpy's own float64 descriptor, as nearly every argument is: the converters' fast path, two
/// pointer comparisons instead of rust-numpy's type, dimension and dtype checks. Anything else
/// (`None`) takes the checked path, which accepts or refuses it as before and names the error.
pub(crate) fn plain_f64_array<'a>(obj: &'a Bound<'_, PyAny>) -> Option<&'a PyArrayObject_fields> {
    static FLOAT64: PyOnceLock<Py<PyArrayDescr>> = PyOnceLock::new();
    let py = obj.py();
    let float64 = FLOAT64.get_or_init(py, || numpy::dtype::<f64>(py).unbind()).as_ptr();
    // SAFETY: `obj` is a live object; its fields are read only once its type is numpy's array
    // type, whose instances are `PyArrayObject`s.
    unsafe {
        if ffi::Py_TYPE(obj.as_ptr()) != get_type_object(py, NpyTypes::PyArray_Type) {
            return None;
        }
        let fields = &(*obj.as_ptr().cast::<PyArrayObject>()).fields;
        (fields.descr.cast::<ffi::PyObject>() == float64).then_some(fields)
    }
}

/// A new `(N,)` float64 array.
pub fn to_array1<'py, const N: usize>(py: Python<'py>, v: &SVector<f64, N>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v.as_slice())
}

/// A new C-contiguous `(R, C)` float64 array (one NumPy allocation, filled in place).
pub fn to_array2<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &SMatrix<f64, R, C>,
) -> Bound<'py, PyArray2<f64>> {
    // SAFETY: a new, C-contiguous (not Fortran) array that nothing else references yet; every
    // element is written before it is returned.
    unsafe {
        let array = PyArray2::<f64>::new(py, [R, C], false);
        let data = std::slice::from_raw_parts_mut(array.data(), R * C);
        for i in 0..R {
            for j in 0..C {
                data[i * C + j] = m[(i, j)];
            }
        }
        array
    }
}

/// A caller's float64 array that a result is written into (an `out=` argument), checked by
/// [`out_array`]. Borrowed from the argument (no reference count taken; the caller's arguments
/// outlive the call).
#[derive(Clone, Copy)]
pub struct OutArray<'a, 'py> {
    array: Borrowed<'a, 'py, PyAny>,
    data: *mut f64,
    len: usize,
}

/// Checks that `obj` (the argument `argument`) is a writable, aligned, C-contiguous float64
/// NumPy array of exactly `shape`: the one check of every `out=` of the bindings. An
/// :class:`InputError` naming the argument for an array of another dtype or shape, a strided
/// view or a read-only array; a `TypeError` for an object that is not a NumPy array. Checks
/// only flags and shape: no allocation, no borrow bookkeeping.
pub fn out_array<'a, 'py>(
    obj: Borrowed<'a, 'py, PyAny>,
    argument: &'static str,
    shape: &[usize],
) -> NsbResult<OutArray<'a, 'py>> {
    let type_error = |got: String| {
        let dims = shape.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(", ");
        let comma = if shape.len() == 1 { "," } else { "" };
        NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
            "argument `{argument}`: expected a writable float64 numpy array of shape ({dims}{comma}), got {got}"
        )))
    };
    if let Some(fields) = plain_f64_array(&obj) {
        const WRITABLE: c_int = NPY_ARRAY_C_CONTIGUOUS | NPY_ARRAY_ALIGNED | NPY_ARRAY_WRITEABLE;
        // SAFETY: `fields` is the live array `obj`, whose `dimensions` holds `nd` lengths.
        let matches = fields.flags & WRITABLE == WRITABLE
            && fields.nd as usize == shape.len()
            && unsafe { std::slice::from_raw_parts(fields.dimensions, shape.len()) }
                .iter()
                .zip(shape)
                .all(|(&n, &expected)| n as usize == expected);
        if matches {
            return Ok(OutArray { array: obj, data: fields.data.cast::<f64>(), len: shape.iter().product() });
        }
    }
    let array = match obj.cast::<PyUntypedArray>() {
        Ok(array) if array.dtype().is_equiv_to(&numpy::dtype::<f64>(obj.py())) => array,
        Ok(array) => {
            return Err(NsbPyError::OutDtype { argument, expected: shape.to_vec(), dtype: array.dtype().to_string() })
        }
        Err(_) => return Err(type_error(type_name(&obj))),
    };
    if array.shape() != shape {
        return Err(NsbPyError::OutShape { argument, expected: shape.to_vec(), shape: array.shape().to_vec() });
    }
    // `out` is for writing straight into a caller's buffer; a strided view is almost always a
    // slicing mistake, so it is refused rather than filled.
    if !array.is_c_contiguous() || !array.is_aligned() {
        return Err(Error::Input { argument, index: None, kind: InputErrorKind::NotContiguous }.into());
    }
    // SAFETY: `as_array_ptr` is the live array object `array` holds a reference to.
    let flags = unsafe { (*array.as_array_ptr()).fields.flags };
    if flags & NPY_ARRAY_WRITEABLE == 0 {
        return Err(Error::Input { argument, index: None, kind: InputErrorKind::ReadOnly }.into());
    }
    // SAFETY: as above; `data` points at `len` aligned, contiguous float64 values.
    let data = unsafe { (*array.as_array_ptr()).fields.data.cast::<f64>() };
    let len = shape.iter().product();
    Ok(OutArray { array: obj, data, len })
}

impl<'py> OutArray<'_, 'py> {
    /// Writes `m` in row-major (C) order; `m` has the shape the array was checked for.
    pub fn write<const R: usize, const C: usize>(&self, m: &SMatrix<f64, R, C>) {
        debug_assert_eq!(R * C, self.len);
        if R * C != self.len {
            return; // unreachable: every caller passes the shape it checked with out_array
        }
        // SAFETY: `out_array` checked that `data` holds `len` = R·C aligned, contiguous, writable
        // float64 values; the GIL is held, so no Python code runs while they are written, and no
        // Rust reference to them exists (the binding takes none).
        let out = unsafe { std::slice::from_raw_parts_mut(self.data, self.len) };
        for i in 0..R {
            for j in 0..C {
                out[i * C + j] = m[(i, j)];
            }
        }
    }

    /// Whether this array's memory and `other`'s share an element (both are contiguous).
    fn overlaps(&self, other: &OutArray<'_, '_>) -> bool {
        let (start, end) = (self.data as usize, self.data as usize + self.len * size_of::<f64>());
        let (other_start, other_end) = (other.data as usize, other.data as usize + other.len * size_of::<f64>());
        start < other_end && other_start < end
    }

    /// The array, to return to the caller.
    pub fn into_any(self) -> Bound<'py, PyAny> {
        self.array.to_owned()
    }
}

/// The result `m`: written into `out` (checked by [`out_array`]) and `out` returned, or as a new
/// `(R, C)` array (`(R,)` when `C` is 1).
pub fn matrix_result<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &SMatrix<f64, R, C>,
    out: Option<OutArray<'_, 'py>>,
) -> Bound<'py, PyAny> {
    match out {
        Some(out) => {
            out.write(m);
            out.into_any()
        }
        None if C == 1 => PyArray1::from_slice(py, m.as_slice()).into_any(),
        None => to_array2(py, m).into_any(),
    }
}

/// An `out=` tuple of `K` arrays (as a NumPy ufunc's `out`), each checked by [`out_array`] with
/// its name and shape; a `TypeError` naming `out` if it is not a tuple of `K`.
pub fn out_tuple<'a, 'py, const K: usize>(
    obj: &'a Bound<'py, PyAny>,
    names: &[&'static str; K],
    shapes: &[&[usize]; K],
) -> NsbResult<[OutArray<'a, 'py>; K]> {
    let tuple = match obj.cast::<PyTuple>() {
        Ok(tuple) if tuple.len() == K => tuple,
        _ => {
            return Err(NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
                "argument `out`: expected a tuple of {K} float64 numpy arrays, got {}",
                type_name(obj)
            ))))
        }
    };
    let first = out_array(tuple.get_borrowed_item(0)?, names[0], shapes[0])?;
    let mut arrays = [first; K];
    for (k, slot) in arrays.iter_mut().enumerate().skip(1) {
        *slot = out_array(tuple.get_borrowed_item(k)?, names[k], shapes[k])?;
    }
    // Each is contiguous, so its memory is `[data, data + len)`; two that overlap would have one
    // result overwrite the other (the same array twice, or overlapping views of one buffer).
    for later in 1..K {
        for earlier in 0..later {
            if arrays[later].overlaps(&arrays[earlier]) {
                let kind = InputErrorKind::Overlaps { other: names[earlier] };
                return Err(Error::Input { argument: names[later], index: None, kind }.into());
            }
        }
    }
    Ok(arrays)
}

/// An `out=` array and its borrow for writing ([`borrowed_out`]).
pub type BorrowedOut<'py, D> = (Bound<'py, numpy::PyArray<f64, D>>, numpy::PyReadwriteArray<'py, f64, D>);

/// `out` checked by [`out_array`] and borrowed for writing (so that no other binding call
/// writes it until the result is in, e.g. while the GIL is released around a step): the
/// `out=` of the controllers' methods. A borrow held elsewhere is an :class:`InputError`.
pub fn borrowed_out<'py, D: numpy::ndarray::Dimension>(
    obj: &Bound<'py, PyAny>,
    argument: &'static str,
    shape: &[usize],
) -> NsbResult<BorrowedOut<'py, D>> {
    out_array(obj.as_borrowed(), argument, shape)?;
    let array = obj.cast::<numpy::PyArray<f64, D>>().map_err(PyErr::from)?.clone();
    let view = array.try_readwrite().map_err(|e| {
        let kind = match e {
            numpy::BorrowError::NotWriteable => InputErrorKind::ReadOnly,
            _ => InputErrorKind::Borrowed,
        };
        NsbPyError::from(Error::Input { argument, index: None, kind })
    })?;
    Ok((array, view))
}

/// Whether `obj` is a `bool` or a NumPy `bool_`, which nsb never reads as a number (`True`
/// is an int to Python, so `n=True` or `tank_max=True` would otherwise pass as 1).
pub fn is_bool(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    if obj.is_instance_of::<pyo3::types::PyBool>() {
        return Ok(true);
    }
    obj.is_instance(numpy_type(obj.py(), "bool_")?)
}

/// The NumPy scalar type `numpy.<name>` (`bool_`, `number`, `integer`, `complexfloating`),
/// looked up once per process.
fn numpy_type<'py>(py: Python<'py>, name: &'static str) -> PyResult<&'py Bound<'py, PyAny>> {
    static TYPES: PyOnceLock<[Py<PyAny>; 4]> = PyOnceLock::new();
    const NAMES: [&str; 4] = ["bool_", "number", "integer", "complexfloating"];
    let types = TYPES.get_or_try_init(py, || {
        let numpy = py.import("numpy")?;
        let get = |n: &str| numpy.getattr(n).map(Bound::unbind);
        Ok::<_, PyErr>([get(NAMES[0])?, get(NAMES[1])?, get(NAMES[2])?, get(NAMES[3])?])
    })?;
    let index = NAMES.iter().position(|n| *n == name).unwrap_or(0);
    Ok(types[index].bind(py))
}

/// Whether the list or tuple `obj` holds a bool, or a list or tuple in it does (down to
/// `levels` levels of nesting).
pub fn holds_bool(obj: &Bound<'_, PyAny>, levels: u32) -> PyResult<bool> {
    let items = match (obj.cast::<pyo3::types::PyList>(), obj.cast::<PyTuple>()) {
        (Ok(list), _) => list.iter().collect::<Vec<_>>(),
        (_, Ok(tuple)) => tuple.iter().collect(),
        _ => return Ok(false),
    };
    for item in &items {
        if is_bool(item)? || (levels > 0 && holds_bool(item, levels - 1)?) {
            return Ok(true);
        }
    }
    Ok(false)
}

/// A Python number as nsb reads a real-valued argument.
pub enum Real {
    /// A float, or an int (any size that fits) or NumPy number, as an `f64`.
    Value(f64),
    /// An int too large for an `f64` (beyond ±1.8e308), shown shortened.
    Overflow(String),
    /// Not a real number (a bool among others).
    Other,
}

/// `obj` as a real number: a float, an int of any size or a NumPy integer or floating scalar;
/// never a bool. An int beyond the float64 range is [`Real::Overflow`] (Python's `float(10**400)`
/// raises), so that the caller names the argument instead of a bare `OverflowError`.
pub fn real_number(obj: &Bound<'_, PyAny>) -> PyResult<Real> {
    let py = obj.py();
    if is_bool(obj)? {
        return Ok(Real::Other);
    }
    let number = obj.is_instance_of::<pyo3::types::PyFloat>()
        || obj.is_instance_of::<pyo3::types::PyInt>()
        || obj.is_instance(numpy_type(py, "number")?)?;
    if !number || obj.is_instance(numpy_type(py, "complexfloating")?)? {
        return Ok(Real::Other);
    }
    match obj.extract::<f64>() {
        Ok(value) => Ok(Real::Value(value)),
        Err(e) if e.is_instance_of::<pyo3::exceptions::PyOverflowError>(py) => Ok(Real::Overflow(shortened(obj)?)),
        Err(_) => Ok(Real::Other),
    }
}

/// `obj` as text for a message, a long one (an int of 400 digits) cut to its first digits
/// and its length.
fn shortened(obj: &Bound<'_, PyAny>) -> PyResult<String> {
    let text = obj.str()?.to_string();
    Ok(match text.get(..12) {
        Some(head) if text.len() > 24 => format!("{head}…({} digits)", text.trim_start_matches('-').len()),
        _ => text,
    })
}

/// The name of `obj`'s type, for a message.
pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type().name().map(|n| n.to_string()).unwrap_or_default()
}

/// An optional real-number argument of a step (`dt`): `None`, a float (the fast path: one type
/// check), an int or a NumPy number; a bool or anything else is a `TypeError` naming it. An int
/// beyond the float64 range is ±inf, which the core refuses by name as any non-finite period.
pub fn optional_real(obj: Option<&Bound<'_, PyAny>>, argument: &'static str) -> NsbResult<Option<f64>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else { return Ok(None) };
    if let Ok(float) = obj.cast_exact::<pyo3::types::PyFloat>() {
        return Ok(Some(float.value()));
    }
    match real_number(obj)? {
        Real::Value(value) => Ok(Some(value)),
        Real::Overflow(digits) => Ok(Some(if digits.starts_with('-') { f64::NEG_INFINITY } else { f64::INFINITY })),
        Real::Other => Err(NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
            "argument `{argument}`: expected a real number or None, got {}",
            type_name(obj)
        )))),
    }
}

/// A count argument (`n`, `threads`): a Python int or NumPy integer, at most `max`. A bool, a
/// float or anything else is a `TypeError` naming it; a negative or larger value a
/// :class:`ParameterError` naming it.
pub fn count(obj: &Bound<'_, PyAny>, argument: &'static str, max: usize) -> NsbResult<usize> {
    let integer = !is_bool(obj)?
        && (obj.is_instance_of::<pyo3::types::PyInt>() || obj.is_instance(numpy_type(obj.py(), "integer")?)?);
    if !integer {
        return Err(NsbPyError::Py(pyo3::exceptions::PyTypeError::new_err(format!(
            "`{argument}` must be an integer, got {}",
            type_name(obj)
        ))));
    }
    let value = obj.extract::<usize>().ok();
    if let Some(value) = value.filter(|v| *v <= max) {
        return Ok(value);
    }
    let shown = shortened(obj)?;
    let reason = if value.is_none() && obj.lt(0)? {
        format!("is {shown}, a count cannot be negative")
    } else {
        format!("is {shown}, more than the bound {max}")
    };
    Err(Error::parameter(argument, reason).into())
}
