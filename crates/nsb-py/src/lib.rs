//! Python bindings of nsb-core: the extension module `nsb._nsb`.
//!
//! Thin by design: every class wraps a core type and every method converts its arguments
//! ([`convert`]), calls one core function, and converts the result. Errors are mapped to Python
//! exceptions in one place ([`errors`]). One module per exposed class: [`robot`] (and, next to
//! it, `controller`), registered in [`_nsb`] below.

// A cdylib with no public Rust API: its docs are for readers of the bindings and are built with
// `cargo doc -p nsb-py --document-private-items` (scripts/test.sh), where these links resolve.
#![allow(rustdoc::private_intra_doc_links)]

mod batch;
mod controller;
mod convert;
mod errors;
mod log;
mod robot;

use pyo3::prelude::*;

/// Rust core of nsb (null-space bypass admittance control); import `nsb` instead.
#[pymodule]
fn _nsb(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    errors::register(m)?;
    m.add_class::<robot::Robot>()?;
    m.add_class::<controller::Controller>()?;
    m.add_class::<controller::Report>()?;
    m.add_class::<controller::ControllerState>()?;
    m.add_class::<batch::ControllerBatch>()?;
    m.add_class::<batch::PerMember>()?;
    m.add_class::<log::Logger>()?;
    m.add("PANDA_TCP", nsb_core::urdf::PANDA_TCP)?;
    // The variants and their names come from the core (baseline first): the CLI, the plots and
    // the experiment read them from here.
    let variants = nsb_core::Variant::ALL;
    m.add("VARIANTS", pyo3::types::PyTuple::new(py, variants.iter().map(|v| v.name()))?)?;
    let labels = pyo3::types::PyDict::new(py);
    for v in variants {
        labels.set_item(v.name(), v.label())?;
    }
    m.add("VARIANT_LABELS", labels)?;
    // The compiled copies of the step (Controller.code_path), from the core, portable first.
    m.add("CODE_PATHS", pyo3::types::PyTuple::new(py, nsb_core::CodePath::ALL.iter().map(|p| p.name()))?)?;
    // The book-keeping modes (the parameter `books`), from the core.
    m.add("BOOKS", pyo3::types::PyTuple::new(py, nsb_core::books::BookKeeping::NAMES)?)?;
    // How α is evaluated (the parameter `tank_share`), from the core.
    m.add("TANK_SHARES", pyo3::types::PyTuple::new(py, nsb_core::books::TankShare::NAMES)?)?;
    m.add("ENVELOPES", pyo3::types::PyTuple::new(py, nsb_core::envelope::Envelope::NAMES)?)?;
    // Private: set as an attribute, so that it stays out of `__all__` (and the stubs).
    m.setattr("_bench_rust_step", wrap_pyfunction!(controller::_bench_rust_step, m)?)?;
    // The bundled URDF ships inside the package, next to this extension module.
    let file: String = match m.getattr("__file__") {
        Ok(f) => f.extract()?,
        Err(_) => {
            let spec = py.import("importlib.util")?.call_method1("find_spec", ("nsb._nsb",))?;
            spec.getattr("origin")?.extract()?
        }
    };
    let path = py.import("pathlib")?.getattr("Path")?.call1((robot::panda_urdf_path(&file),))?;
    m.add("PANDA_URDF", path)?;
    Ok(())
}
