//! `nsb.Robot`: an [`nsb_core::Model`] with its [`nsb_core::Data`] workspace, and the dynamics
//! of [`nsb_core::dynamics`] as methods. No logic of its own: each method converts its
//! arguments ([`crate::convert`]), calls one core function and converts the result.

use std::collections::BTreeMap;
use std::path::PathBuf;

use nalgebra::SMatrix;
use numpy::PyArray1;
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

use nsb_core::dynamics;
use nsb_core::error::all_finite;
use nsb_core::model::VecN;
use nsb_core::urdf::ModelBuilder;
use nsb_core::{Data, Model, DOF};

use crate::convert::{matrix_result, out_array, out_tuple, real_number, to_array1, to_array2, type_name, vector, Real};
use crate::errors::{NsbPyError, NsbResult};

/// Path of the bundled Panda URDF inside the installed package, next to this extension module:
/// `<site-packages>/nsb/assets/panda/panda.urdf`.
pub fn panda_urdf_path(module_file: &str) -> PathBuf {
    let mut path = PathBuf::from(module_file);
    path.pop();
    path.push("assets");
    path.push("panda");
    path.push("panda.urdf");
    path
}

/// A 7-joint serial arm loaded from a URDF, with its rigid-body dynamics.
///
/// ``Robot()`` loads the Franka Panda bundled with the package (``nsb.PANDA_URDF``, TCP frame
/// ``panda_hand_tcp``); :meth:`from_urdf` and :meth:`from_urdf_string` load any other arm
/// whose chain (after locking) has 7 revolute or continuous joints. Every method takes joint
/// vectors as 1-D sequences or arrays of 7 real numbers and returns new float64 NumPy arrays.
/// Twists and Jacobian rows are ``[v; ω]`` (linear first) in world axes at the TCP point.
///
/// A Robot holds a preallocated workspace and is not meant to be shared between threads.
#[pyclass(module = "nsb._nsb", name = "Robot")]
pub struct Robot {
    pub(crate) model: Model,
    pub(crate) data: Data,
}

impl Robot {
    /// The bundled Panda's model, loaded from the URDF installed next to the extension module.
    pub fn bundled_model(py: Python<'_>) -> NsbResult<Model> {
        let module = py.import("nsb._nsb")?;
        let file: String = module.getattr("__file__")?.extract()?;
        Ok(nsb_core::urdf::model_from_urdf_file(panda_urdf_path(&file), nsb_core::urdf::PANDA_TCP)?)
    }

    /// Wraps a loaded model.
    pub fn from_model(model: Model) -> Self {
        let data = Data::new(&model);
        Robot { model, data }
    }
}

/// The core's model builder from the Python arguments of `from_urdf`.
fn builder(
    tcp: &str,
    base: Option<&str>,
    locked: Option<&Bound<'_, PyAny>>,
    gravity: Option<&Bound<'_, PyAny>>,
) -> NsbResult<ModelBuilder> {
    let mut builder = ModelBuilder::new(tcp);
    if let Some(base) = base {
        builder = builder.base(base);
    }
    for (name, value) in locked.map(locked_values).transpose()?.into_iter().flatten() {
        builder = builder.lock(&name, value);
    }
    if let Some(gravity) = gravity {
        builder = builder.gravity(vector::<3>(gravity, "gravity")?);
    }
    Ok(builder)
}

/// The `locked` argument, `{joint: value}`: a dict of str to real numbers (an int of any size;
/// not a bool), else a `TypeError` naming `locked` and the joint. An int beyond the float64
/// range is the `UrdfError` of a locked value out of bounds, naming the joint.
fn locked_values(obj: &Bound<'_, PyAny>) -> NsbResult<BTreeMap<String, f64>> {
    let type_error = |what: String| NsbPyError::Py(PyTypeError::new_err(format!("argument `locked`: {what}")));
    let dict = obj
        .cast::<PyDict>()
        .map_err(|_| type_error(format!("expected a dict {{joint name: value}}, got {}", type_name(obj))))?;
    let mut values = BTreeMap::new();
    for (key, value) in dict.iter() {
        let joint: String =
            key.extract().map_err(|_| type_error(format!("joint names are str, got {}", type_name(&key))))?;
        let value = match real_number(&value)? {
            Real::Value(v) => v,
            Real::Overflow(digits) => {
                let reason = format!("locked value {digits} is beyond the float64 range (overflow)");
                return Err(nsb_core::Error::urdf(format!("joint '{joint}'"), reason).into());
            }
            Real::Other => {
                return Err(type_error(format!("joint '{joint}': expected a real number, got {}", type_name(&value))))
            }
        };
        values.insert(joint, value);
    }
    Ok(values)
}

fn q_arg(obj: &Bound<'_, PyAny>, name: &'static str) -> NsbResult<VecN> {
    vector::<DOF>(obj, name)
}

/// `values` if every element is finite, else a :class:`NumericalError` naming `quantity`: no
/// dynamics call returns NaN or inf (finite but extreme inputs, e.g. `ddq = 1e308`, overflow).
/// Over the contiguous slice: nalgebra's element iterator cost ~15 instructions a value.
#[inline(always)]
fn finite<'a, const R: usize, const C: usize>(
    quantity: &'static str,
    values: &'a SMatrix<f64, R, C>,
) -> NsbResult<&'a SMatrix<f64, R, C>> {
    if all_finite(values.as_slice()) {
        Ok(values)
    } else {
        Err(nsb_core::Error::Numerical { quantity }.into())
    }
}

#[pymethods]
impl Robot {
    /// The Franka Emika Panda bundled with the package.
    #[new]
    fn new(py: Python<'_>) -> NsbResult<Self> {
        Ok(Robot::from_model(Robot::bundled_model(py)?))
    }

    /// Loads a robot from the URDF file at ``path``; ``tcp`` names the link used as the TCP
    /// frame. The chain is the path from ``base`` (default: the URDF root) to it; ``locked``
    /// (``{joint: value}``) locks movable joints, those off the chain at 0 unless named;
    /// ``gravity`` is the gravity vector in the base frame (default ``[0, 0, -9.81]``).
    /// Raises :class:`UrdfError`; also for a document longer than 16 MiB (the file is read no
    /// further), with elements nested more than 100 deep, or with a DOCTYPE internal subset
    /// (``<!DOCTYPE robot [ … ]>``: no DTD or entity is ever read or expanded). A ``locked``
    /// value that is not a real number (a bool, a str) is a ``TypeError`` naming ``locked``
    /// and the joint.
    #[staticmethod]
    #[pyo3(signature = (path, tcp, *, base=None, locked=None, gravity=None))]
    fn from_urdf(
        path: PathBuf,
        tcp: &str,
        base: Option<&str>,
        locked: Option<&Bound<'_, PyAny>>,
        gravity: Option<&Bound<'_, PyAny>>,
    ) -> NsbResult<Self> {
        Ok(Robot::from_model(builder(tcp, base, locked, gravity)?.build_file(path)?))
    }

    /// Loads a robot from URDF text; the other arguments are those of :meth:`from_urdf`.
    /// Raises :class:`UrdfError`.
    #[staticmethod]
    #[pyo3(signature = (urdf, tcp, *, base=None, locked=None, gravity=None))]
    fn from_urdf_string(
        urdf: &str,
        tcp: &str,
        base: Option<&str>,
        locked: Option<&Bound<'_, PyAny>>,
        gravity: Option<&Bound<'_, PyAny>>,
    ) -> NsbResult<Self> {
        Ok(Robot::from_model(builder(tcp, base, locked, gravity)?.build_str(urdf)?))
    }

    /// The link whose frame is the base (world) frame of the model.
    #[getter]
    fn base(&self) -> &str {
        &self.model.base
    }

    /// The movable joints locked at load time, ``{name: value}`` (rad or m), in URDF order.
    #[getter]
    fn locked_joints<'py>(&self, py: Python<'py>) -> NsbResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        for (name, value) in &self.model.locked {
            dict.set_item(name, value)?;
        }
        Ok(dict)
    }

    /// The URDF robot name.
    #[getter]
    fn name(&self) -> &str {
        &self.model.name
    }

    /// Number of joints (always 7).
    #[getter]
    fn dof(&self) -> usize {
        DOF
    }

    /// The URDF joint names, base to tip.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.model.joints.iter().map(|j| j.name.clone()).collect()
    }

    /// The TCP frame's (link's) name.
    #[getter]
    fn tcp(&self) -> &str {
        &self.model.tcp_name
    }

    /// Lower joint position limits, rad, shape (7,).
    #[getter]
    fn lower_limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_array1(py, &self.model.lower_limits())
    }

    /// Upper joint position limits, rad, shape (7,).
    #[getter]
    fn upper_limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_array1(py, &self.model.upper_limits())
    }

    /// Joint effort (torque) limits, N·m, shape (7,).
    #[getter]
    fn effort_limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_array1(py, &self.model.effort_limits())
    }

    /// Joint velocity limits, rad/s, shape (7,).
    #[getter]
    fn velocity_limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_array1(py, &self.model.velocity_limits())
    }

    /// Total mass of the moving bodies, kg.
    #[getter]
    fn total_mass(&self) -> f64 {
        self.model.total_mass()
    }

    /// Gravity acceleration in the world frame, m/s², shape (3,).
    #[getter]
    fn gravity_vector<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_array1(py, &self.model.gravity)
    }

    /// Joint-space inertia ``M(q)``, shape (7, 7), symmetric positive definite. With ``out``
    /// (a writable, C-contiguous float64 array of that shape) the result is written into it and
    /// ``out`` is returned, without allocating; the same holds for every method below.
    #[pyo3(signature = (q, out = None))]
    fn mass_matrix<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let q = q_arg(q, "q")?;
        let out = out.map(|o| out_array(o.as_borrowed(), "out", &[DOF, DOF])).transpose()?;
        Ok(matrix_result(py, finite("mass_matrix", dynamics::crba(&self.model, &mut self.data, &q))?, out))
    }

    /// Coriolis/centrifugal matrix ``C(q, dq)`` (Christoffel), shape (7, 7):
    /// ``dM/dt = C + Cᵀ``.
    #[pyo3(signature = (q, dq, out = None))]
    fn coriolis<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let q = q_arg(q, "q")?;
        let dq = q_arg(dq, "dq")?;
        let out = out.map(|o| out_array(o.as_borrowed(), "out", &[DOF, DOF])).transpose()?;
        Ok(matrix_result(py, finite("coriolis", dynamics::coriolis_matrix(&self.model, &mut self.data, &q, &dq))?, out))
    }

    /// Gravity torque ``g(q)``, N·m, shape (7,).
    #[pyo3(signature = (q, out = None))]
    fn gravity<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let q = q_arg(q, "q")?;
        let out = out.map(|o| out_array(o.as_borrowed(), "out", &[DOF])).transpose()?;
        Ok(matrix_result(py, finite("gravity", dynamics::generalized_gravity(&self.model, &mut self.data, &q))?, out))
    }

    /// Gravitational potential energy ``U(q) = −Σ m_b gᵀ c_b(q)``, J (zero with every centre of
    /// mass at the world origin's height; ``∂U/∂q`` is :meth:`gravity`). The same constant as
    /// Pinocchio's ``computePotentialEnergy`` and MuJoCo's ``data.energy[0]``.
    fn potential_energy(&mut self, q: &Bound<'_, PyAny>) -> NsbResult<f64> {
        let q = q_arg(q, "q")?;
        Ok(dynamics::potential_energy(&self.model, &mut self.data, &q))
    }

    /// TCP Jacobian ``J(q)``, shape (6, 7): ``[v; ω] = J dq`` in world axes.
    #[pyo3(signature = (q, out = None))]
    fn jacobian<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let q = q_arg(q, "q")?;
        let out = out.map(|o| out_array(o.as_borrowed(), "out", &[6, DOF])).transpose()?;
        Ok(matrix_result(py, finite("jacobian", dynamics::tcp_jacobian(&self.model, &mut self.data, &q))?, out))
    }

    /// Time derivative of the TCP Jacobian along ``dq``, ``dJ(q, dq)``, shape (6, 7).
    #[pyo3(signature = (q, dq, out = None))]
    fn jacobian_dot<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let q = q_arg(q, "q")?;
        let dq = q_arg(dq, "dq")?;
        let out = out.map(|o| out_array(o.as_borrowed(), "out", &[6, DOF])).transpose()?;
        Ok(matrix_result(
            py,
            finite("jacobian_dot", dynamics::tcp_jacobian_dot(&self.model, &mut self.data, &q, &dq))?,
            out,
        ))
    }

    /// TCP pose at ``q``: ``(position, rotation)``, shapes (3,) and (3, 3), in the world frame;
    /// with ``out=(position, rotation)`` written into those two arrays, and ``out`` returned.
    #[pyo3(signature = (q, out = None))]
    fn tcp_pose<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let q = q_arg(q, "q")?;
        let outs = out.map(|o| out_tuple::<2>(o, &["out[0]", "out[1]"], &[&[3], &[3, 3]])).transpose()?;
        dynamics::forward_kinematics(&self.model, &mut self.data, &q);
        let d = &self.data;
        finite("tcp_position", &d.tcp_position)?;
        finite("tcp_rotation", &d.tcp_rotation)?;
        Ok(match (out, outs) {
            (Some(out), Some([position, rotation])) => {
                position.write(&d.tcp_position);
                rotation.write(&d.tcp_rotation);
                out.clone()
            }
            _ => (to_array1(py, &d.tcp_position), to_array2(py, &d.tcp_rotation)).into_pyobject(py)?.into_any(),
        })
    }

    /// Inverse dynamics by recursive Newton–Euler: ``τ = M ddq + C dq + g``, shape (7,).
    #[pyo3(signature = (q, dq, ddq, out = None))]
    fn rnea<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        ddq: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let q = q_arg(q, "q")?;
        let dq = q_arg(dq, "dq")?;
        let ddq = q_arg(ddq, "ddq")?;
        let out = out.map(|o| out_array(o.as_borrowed(), "out", &[DOF])).transpose()?;
        Ok(matrix_result(py, finite("rnea", dynamics::rnea(&self.model, &mut self.data, &q, &dq, &ddq))?, out))
    }

    /// ``(M, C, g, J, dJ)`` at ``(q, dq)`` in one call (one kinematics pass); shapes
    /// (7, 7), (7, 7), (7,), (6, 7), (6, 7). With ``out``, a tuple of five such arrays (as a
    /// NumPy ufunc's ``out``), the terms are written into them and ``out`` is returned: the
    /// fast path for a simulation loop, which allocates nothing.
    #[pyo3(signature = (q, dq, out = None))]
    fn all_terms<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> NsbResult<Bound<'py, PyAny>> {
        let q = q_arg(q, "q")?;
        let dq = q_arg(dq, "dq")?;
        let outs = out
            .map(|o| {
                out_tuple::<5>(
                    o,
                    &["out[0]", "out[1]", "out[2]", "out[3]", "out[4]"],
                    &[&[DOF, DOF], &[DOF, DOF], &[DOF], &[6, DOF], &[6, DOF]],
                )
            })
            .transpose()?;
        dynamics::compute_all_terms(&self.model, &mut self.data, &q, &dq);
        let d = &self.data;
        finite("mass_matrix", &d.mass_matrix)?;
        finite("coriolis", &d.coriolis)?;
        finite("gravity", &d.gravity_torque)?;
        finite("jacobian", &d.jacobian)?;
        finite("jacobian_dot", &d.jacobian_dot)?;
        Ok(match (out, outs) {
            (Some(out), Some([mass, coriolis, gravity, jacobian, jacobian_dot])) => {
                mass.write(&d.mass_matrix);
                coriolis.write(&d.coriolis);
                gravity.write(&d.gravity_torque);
                jacobian.write(&d.jacobian);
                jacobian_dot.write(&d.jacobian_dot);
                out.clone()
            }
            _ => (
                to_array2(py, &d.mass_matrix),
                to_array2(py, &d.coriolis),
                to_array1(py, &d.gravity_torque),
                to_array2(py, &d.jacobian),
                to_array2(py, &d.jacobian_dot),
            )
                .into_pyobject(py)?
                .into_any(),
        })
    }

    /// Benchmark hook (not API): runs ``iterations`` core ``compute_all_terms`` calls at
    /// ``(q, dq)`` inside Rust and returns the mean seconds per call, so bench/pinocchio_bench.py
    /// can set the Rust computation beside the Python call in the same process and load.
    fn _bench_rust_all_terms(
        &mut self,
        q: &Bound<'_, PyAny>,
        dq: &Bound<'_, PyAny>,
        iterations: u32,
    ) -> NsbResult<f64> {
        let q = q_arg(q, "q")?;
        let dq = q_arg(dq, "dq")?;
        let start = std::time::Instant::now();
        for _ in 0..iterations {
            dynamics::compute_all_terms(
                &self.model,
                &mut self.data,
                std::hint::black_box(&q),
                std::hint::black_box(&dq),
            );
            std::hint::black_box(&self.data.coriolis);
        }
        Ok(start.elapsed().as_secs_f64() / f64::from(iterations.max(1)))
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let name = PyString::new(py, &self.model.name).repr()?;
        let tcp = PyString::new(py, &self.model.tcp_name).repr()?;
        Ok(format!("Robot(name={name}, tcp={tcp}, dof={DOF})"))
    }
}
