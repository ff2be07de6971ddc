//! The crate's one error type.
//!
//! Load-time errors ([`Error::Urdf`], [`Error::Parameter`]) carry owned text naming the element or
//! parameter. Step-time errors ([`Error::Input`]) carry only `&'static str` and integers, so that
//! returning one from [`crate::Controller::step`] never allocates.

use std::fmt;

/// What is wrong with one step input. Only `Copy` data, so returning one never allocates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InputErrorKind {
    /// An element is NaN or ±inf.
    NonFinite,
    /// An output buffer is a strided view where a contiguous one is required.
    NotContiguous,
    /// An output buffer is read-only.
    ReadOnly,
    /// An output buffer is borrowed elsewhere (e.g. by another thread's call) for writing.
    Borrowed,
    /// An output buffer shares memory with another output of the same call (`other`), so one
    /// result would overwrite the other.
    Overlaps {
        /// The other output.
        other: &'static str,
    },
    /// A scalar argument lies outside its valid range; `bound` says which range (static text,
    /// so that the error never allocates), e.g. the control period of
    /// [`crate::Controller::step_with_period`].
    OutOfRange {
        /// The valid range, e.g. `"must be > 0 and at most 100 × params.dt"`.
        bound: &'static str,
    },
    /// The slice has the wrong number of elements.
    WrongLength {
        /// The length the argument must have.
        expected: usize,
        /// The length it had.
        got: usize,
    },
    /// An element's magnitude is above the bound the controller accepts for it (a joint
    /// velocity above `velocity_limit_factor` × the URDF limit: an encoder glitch or a dropped
    /// packet rather than a motion).
    AboveLimit {
        /// The element's value.
        value: f64,
        /// The bound on its magnitude.
        limit: f64,
        /// What the bound is.
        bound: &'static str,
    },
    /// A restored state does not fit this controller's parameters or model.
    InvalidState {
        /// The state's field.
        field: &'static str,
        /// Its value (the first offending element for a vector).
        value: f64,
        /// What it must satisfy.
        requirement: &'static str,
    },
    /// A restored state belongs to a controller of another configuration (variant, books, tank
    /// share, parameters or robot model), whose numbers mean something else to this one.
    OtherConfiguration {
        /// What differs, e.g. `"books"`.
        field: &'static str,
        /// The state's value (empty for the parameters and the robot model, which only a
        /// fingerprint of tells apart).
        state: &'static str,
        /// This controller's (empty likewise).
        controller: &'static str,
    },
}

impl fmt::Display for InputErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InputErrorKind::NonFinite => write!(f, "is not finite (NaN or inf)"),
            InputErrorKind::NotContiguous => write!(f, "must be C-contiguous (got a strided view)"),
            InputErrorKind::ReadOnly => write!(f, "is read-only (flags.writeable is False)"),
            InputErrorKind::Borrowed => write!(f, "is borrowed elsewhere and cannot be written now"),
            InputErrorKind::Overlaps { other } => write!(f, "shares memory with `{other}`"),
            InputErrorKind::OutOfRange { bound } => write!(f, "{bound}"),
            InputErrorKind::WrongLength { expected, got } => {
                write!(f, "has length {got}, expected {expected}")
            }
            InputErrorKind::AboveLimit { value, limit, bound } => {
                write!(f, "is {value}, beyond ±{limit} ({bound})")
            }
            InputErrorKind::InvalidState { field, value, requirement } => {
                write!(f, "has {field} = {value}: {requirement}")
            }
            InputErrorKind::OtherConfiguration { field, state, controller } => {
                write!(f, "is of another configuration: ")?;
                if state.is_empty() {
                    write!(f, "its {field} differ from this controller's")?;
                } else {
                    write!(f, "its {field} is {state:?}, this controller's {controller:?}")?;
                }
                write!(f, " (a state restores only into a controller of the same variant, books, tank_share, parameters and robot)")
            }
        }
    }
}

/// Every error nsb-core returns. New kinds may be added in a minor release (`#[non_exhaustive]`):
/// a `match` needs a `_` arm.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The URDF could not be parsed, or describes a robot nsb cannot control. `element` names the
    /// link or joint (e.g. `joint 'panda_joint4'`), or `document` for parse errors.
    #[error("URDF {element}: {reason}")]
    Urdf {
        /// The offending link or joint.
        element: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A controller parameter is invalid; `name` is the parameter's name as in [`crate::Params`].
    #[error("parameter `{name}`: {reason}")]
    Parameter {
        /// The parameter's field name.
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A step input is invalid. The controller state is left exactly as before the call.
    #[error("argument `{argument}`{} {kind}", index.map(|i| format!("[{i}]")).unwrap_or_default())]
    Input {
        /// The argument's name (`q`, `dq`, `wrench`, ...).
        argument: &'static str,
        /// The first offending element, where there is one.
        index: Option<usize>,
        /// What is wrong.
        kind: InputErrorKind,
    },
    /// The inputs were finite but so large that the step's arithmetic overflowed; `quantity`
    /// names what became non-finite. The controller state is left exactly as before the call and
    /// no torque is returned (a caller should hold or brake).
    #[error("the step overflowed computing `{quantity}` from finite but extreme inputs; state unchanged")]
    Numerical {
        /// The quantity that became non-finite.
        quantity: &'static str,
    },
    /// The MCAP logger ([`crate::log`]) could not create, write or finish its file (an I/O or
    /// MCAP error, or its writer thread panicked). Never returned by the control-thread side
    /// ([`crate::log::LogProducer::push`] only counts drops).
    #[error("log: {reason}")]
    Log {
        /// What went wrong, with the file's path where known (and the source's message, so that
        /// the text alone, e.g. a Python `LogError`'s, says everything).
        reason: String,
        /// The I/O or MCAP error underneath, where there is one ([`std::error::Error::source`]).
        #[source]
        source: Option<Source>,
    },
}

/// The error underneath an [`Error::Log`] (an I/O or MCAP error), shared so that [`Error`] stays
/// `Clone`. Two sources are equal when they are the same error.
#[derive(Debug, Clone)]
pub struct Source(pub std::sync::Arc<dyn std::error::Error + Send + Sync + 'static>);

impl Source {
    /// The source as an I/O error, if it is one (directly, or an MCAP error's I/O cause).
    pub fn io_error(&self) -> Option<&std::io::Error> {
        let mut error: Option<&(dyn std::error::Error + 'static)> = Some(&*self.0);
        while let Some(e) = error {
            if let Some(io) = e.downcast_ref::<std::io::Error>() {
                return Some(io);
            }
            error = e.source();
        }
        None
    }
}

impl PartialEq for Source {
    fn eq(&self, other: &Self) -> bool {
        std::sync::Arc::ptr_eq(&self.0, &other.0)
    }
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

impl std::error::Error for Source {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.0.source()
    }
}

impl Error {
    /// A URDF error naming `element`.
    pub fn urdf(element: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Urdf { element: element.into(), reason: reason.into() }
    }

    /// A parameter error naming `name`.
    pub fn parameter(name: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Parameter { name: name.into(), reason: reason.into() }
    }

    /// A log error without an underlying error.
    pub fn log(reason: impl Into<String>) -> Self {
        Error::Log { reason: reason.into(), source: None }
    }

    /// A log error caused by `source` (an I/O or MCAP error): `"<context>: <source>"`.
    pub fn log_from(context: impl fmt::Display, source: impl std::error::Error + Send + Sync + 'static) -> Self {
        Error::Log { reason: format!("{context}: {source}"), source: Some(Source(std::sync::Arc::new(source))) }
    }
}

/// Checks that `values` are all finite; the error names `argument` and the first bad index.
/// Allocation-free, so step paths may call it.
pub fn check_finite(argument: &'static str, values: &[f64]) -> Result<(), Error> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::Input { argument, index: Some(i), kind: InputErrorKind::NonFinite }),
    }
}

/// Whether every element of `values` is finite, without a branch per element (for long
/// outputs, e.g. the 189 values of `M, C, g, J, dJ`; [`check_finite`] finds the index).
/// `v - v` is exactly `+0.0` (all bits zero) for every finite `v` and NaN for NaN and ±inf, so
/// the bitwise OR of all of them is zero exactly when every element is finite. An integer OR
/// is associative, so LLVM vectorises the fold (it may not reorder a float sum).
#[inline]
#[allow(clippy::eq_op)] // `v - v` is the test (NaN for NaN and ±inf), not a zero
pub fn all_finite(values: &[f64]) -> bool {
    values.iter().fold(0u64, |bits, v| bits | (v - v).to_bits()) == 0
}

/// Checks that `values` has `expected` elements, all finite.
pub fn check_input(argument: &'static str, values: &[f64], expected: usize) -> Result<(), Error> {
    if values.len() != expected {
        return Err(Error::Input {
            argument,
            index: None,
            kind: InputErrorKind::WrongLength { expected, got: values.len() },
        });
    }
    check_finite(argument, values)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `all_finite` against the element-wise `f64::is_finite`, for every length up to 200 (every
    /// remainder of a vectorised loop) and one bad value at every index, among extreme finite
    /// ones (±MAX, subnormals, −0).
    #[test]
    fn all_finite_agrees_with_is_finite() {
        let finite = [f64::MAX, -f64::MAX, f64::MIN_POSITIVE, 5e-324, -0.0, 0.0, 1.5, -2.0e300];
        for len in 0..=200 {
            let values: Vec<f64> = (0..len).map(|i| finite[i % finite.len()]).collect();
            assert!(all_finite(&values), "len {len}");
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -f64::NAN] {
                for index in 0..len {
                    let mut with_bad = values.clone();
                    with_bad[index] = bad;
                    assert_eq!(all_finite(&with_bad), with_bad.iter().all(|v| v.is_finite()));
                    assert!(!all_finite(&with_bad), "len {len}, {bad} at {index}");
                }
            }
        }
    }
}
