// The crate README (its example is compiled and run as a doctest), then the crate's structure.
#![doc = include_str!("../README.md")]
//!
//! ## Structure
//!
//! The algorithm is defined precisely in `docs/spec/controller.md` of the repository; each module below is named
//! after the part of that page it implements, so a reader finds each equation in one file.
//!
//! The crate follows Pinocchio's split: an immutable [`Model`] built once (from a URDF, with the
//! `urdf` feature), a preallocated [`Data`] workspace, and hot functions that take
//! `(&Model, &mut Data, ...)`. Loading may allocate; nothing after it does: no heap use, no panic
//! and no lock in any dynamics function or in [`Controller::step`].
//!
//! | module | spec |
//! |---|---|
//! | [`model`], [`urdf`] | §1 robot model, loading and validation |
//! | [`dynamics`] | §1 `M`, `C`, `g`, `J`, `dJ`, RNEA |
//! | [`nullspace`] | §2 null-space coordinates (eq. 3–6) |
//! | [`observer`] | §4.2 momentum observer (eq. 25) |
//! | [`admittance`] | §4.4–4.5 admittance model and task errors (eq. 8) |
//! | [`books`] | §5 energy tank, null-space budget, β, α, σ, ψ (eq. 11–24) |
//! | [`torque`] | §4.8 the torque (eq. 7) |
//! | [`envelope`] | §8 the safety envelope: speed, joint velocity and position limits |
//! | [`limits`] | §4.9 torque rate and effort limits |
//! | [`params`] | §6 parameters (Table I) |
//! | [`report`] | §4–§5 the step's report: its one field list |
//! | [`controller`] | §3–§4 state and one step, which only calls the others |
//! | [`variant`] | the variants (bypass, constant gain): their list and names |
//! | [`cpu`] | the compiled copies of the step (portable, x86-64-v3), chosen at run time |
//! | [`batch`] | many controllers over one shared model, stepped in parallel |
//! | [`log`] | MCAP logging (feature `mcap`) |

#![deny(unsafe_op_in_unsafe_fn)]
#![warn(missing_docs)]

pub mod admittance;
pub mod batch;
pub mod books;
pub mod controller;
pub mod cpu;
pub mod dynamics;
pub mod envelope;
pub mod error;
pub mod limits;
#[cfg(feature = "mcap")]
pub mod log;
pub mod model;
pub mod nullspace;
pub mod observer;
pub mod params;
pub mod report;
pub mod so3;
pub mod torque;
#[cfg(feature = "urdf")]
pub mod urdf;
pub mod variant;

pub use batch::{BatchError, ControllerBatch};
pub use controller::{Configuration, Controller, ControllerState, Report, Variant, MAX_PERIOD_RATIO};
pub use cpu::CodePath;
pub use error::{Error, InputErrorKind};
pub use model::{Data, Model, DOF};
pub use params::{Gain, Params};
