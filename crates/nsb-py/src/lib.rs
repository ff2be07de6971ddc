//! placeholder
use pyo3::prelude::*;

#[pymodule]
fn _nsb(_m: &Bound<'_, PyModule>) -> PyResult<()> {
    Ok(())
}
