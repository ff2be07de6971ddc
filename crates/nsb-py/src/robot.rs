//! `nsb.Robot`: an [`nsb_core::Model`] with its [`nsb_core::Data`] workspace, and the dynamics
//! of [`nsb_core::dynamics`] as methods. No logic of its own: each method converts its
//! arguments ([`crate::convert`]), calls one core function and converts the result.

use std::path::PathBuf;

use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::PyString;

use nsb_core::dynamics;
use nsb_core::model::VecN;
use nsb_core::{Data, Model, DOF};

use crate::convert::{to_array1, to_array2, vector};
use crate::errors::NsbResult;

/// The TCP frame of the bundled Panda URDF.
pub const PANDA_TCP: &str = "panda_hand_tcp";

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
/// ``panda_hand_tcp``); :meth:`from_urdf` and :meth:`from_urdf_string` load any other 7-DOF
/// revolute chain. Every method takes joint vectors as 1-D sequences or arrays of 7 real
/// numbers and returns new float64 NumPy arrays. Twists and Jacobian rows are ``[v; ω]``
/// (linear first) in world axes at the TCP point.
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
        Ok(nsb_core::urdf::model_from_urdf_file(panda_urdf_path(&file), PANDA_TCP)?)
    }

    /// Wraps a loaded model.
    pub fn from_model(model: Model) -> Self {
        let data = Data::new(&model);
        Robot { model, data }
    }
}

fn q_arg(obj: &Bound<'_, PyAny>, name: &'static str) -> NsbResult<VecN> {
    vector::<DOF>(obj, name)
}

/// `values` if every element is finite, else a :class:`NumericalError` naming `quantity`: no
/// dynamics call returns NaN or inf (finite but extreme inputs, e.g. `ddq = 1e308`, overflow).
fn finite<'a, T: ?Sized>(quantity: &'static str, values: &'a T) -> NsbResult<&'a T>
where
    &'a T: IntoIterator<Item = &'a f64>,
{
    if values.into_iter().all(|v| v.is_finite()) {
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
    /// frame (the chain is the path from the root link to it). Raises :class:`UrdfError`.
    #[staticmethod]
    fn from_urdf(path: PathBuf, tcp: &str) -> NsbResult<Self> {
        Ok(Robot::from_model(nsb_core::urdf::model_from_urdf_file(path, tcp)?))
    }

    /// Loads a robot from URDF text; ``tcp`` names the TCP link. Raises :class:`UrdfError`.
    #[staticmethod]
    fn from_urdf_string(urdf: &str, tcp: &str) -> NsbResult<Self> {
        Ok(Robot::from_model(nsb_core::urdf::model_from_urdf_str(urdf, tcp)?))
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

    /// Joint-space inertia ``M(q)``, shape (7, 7), symmetric positive definite.
    fn mass_matrix<'py>(&mut self, py: Python<'py>, q: &Bound<'py, PyAny>) -> NsbResult<Bound<'py, PyArray2<f64>>> {
        let q = q_arg(q, "q")?;
        Ok(to_array2(py, finite("mass_matrix", dynamics::crba(&self.model, &mut self.data, &q))?))
    }

    /// Coriolis/centrifugal matrix ``C(q, dq)`` (Christoffel), shape (7, 7):
    /// ``dM/dt = C + Cᵀ``.
    fn coriolis<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
    ) -> NsbResult<Bound<'py, PyArray2<f64>>> {
        let q = q_arg(q, "q")?;
        let dq = q_arg(dq, "dq")?;
        Ok(to_array2(py, finite("coriolis", dynamics::coriolis_matrix(&self.model, &mut self.data, &q, &dq))?))
    }

    /// Gravity torque ``g(q)``, N·m, shape (7,).
    fn gravity<'py>(&mut self, py: Python<'py>, q: &Bound<'py, PyAny>) -> NsbResult<Bound<'py, PyArray1<f64>>> {
        let q = q_arg(q, "q")?;
        Ok(to_array1(py, finite("gravity", dynamics::generalized_gravity(&self.model, &mut self.data, &q))?))
    }

    /// TCP Jacobian ``J(q)``, shape (6, 7): ``[v; ω] = J dq`` in world axes.
    fn jacobian<'py>(&mut self, py: Python<'py>, q: &Bound<'py, PyAny>) -> NsbResult<Bound<'py, PyArray2<f64>>> {
        let q = q_arg(q, "q")?;
        Ok(to_array2(py, finite("jacobian", dynamics::tcp_jacobian(&self.model, &mut self.data, &q))?))
    }

    /// Time derivative of the TCP Jacobian along ``dq``, ``dJ(q, dq)``, shape (6, 7).
    fn jacobian_dot<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
    ) -> NsbResult<Bound<'py, PyArray2<f64>>> {
        let q = q_arg(q, "q")?;
        let dq = q_arg(dq, "dq")?;
        Ok(to_array2(py, finite("jacobian_dot", dynamics::tcp_jacobian_dot(&self.model, &mut self.data, &q, &dq))?))
    }

    /// TCP pose at ``q``: ``(position, rotation)``, shapes (3,) and (3, 3), in the world frame.
    #[allow(clippy::type_complexity)]
    fn tcp_pose<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> NsbResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)> {
        let q = q_arg(q, "q")?;
        dynamics::forward_kinematics(&self.model, &mut self.data, &q);
        finite("tcp_position", &self.data.tcp_position)?;
        finite("tcp_rotation", &self.data.tcp_rotation)?;
        Ok((to_array1(py, &self.data.tcp_position), to_array2(py, &self.data.tcp_rotation)))
    }

    /// Inverse dynamics by recursive Newton–Euler: ``τ = M ddq + C dq + g``, shape (7,).
    fn rnea<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
        ddq: &Bound<'py, PyAny>,
    ) -> NsbResult<Bound<'py, PyArray1<f64>>> {
        let q = q_arg(q, "q")?;
        let dq = q_arg(dq, "dq")?;
        let ddq = q_arg(ddq, "ddq")?;
        Ok(to_array1(py, finite("rnea", dynamics::rnea(&self.model, &mut self.data, &q, &dq, &ddq))?))
    }

    /// ``(M, C, g, J, dJ)`` at ``(q, dq)`` in one call (one kinematics pass); shapes
    /// (7, 7), (7, 7), (7,), (6, 7), (6, 7).
    #[allow(clippy::type_complexity)]
    fn all_terms<'py>(
        &mut self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        dq: &Bound<'py, PyAny>,
    ) -> NsbResult<(
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray2<f64>>,
    )> {
        let q = q_arg(q, "q")?;
        let dq = q_arg(dq, "dq")?;
        dynamics::compute_all_terms(&self.model, &mut self.data, &q, &dq);
        let d = &self.data;
        finite("mass_matrix", &d.mass_matrix)?;
        finite("coriolis", &d.coriolis)?;
        finite("gravity", &d.gravity)?;
        finite("jacobian", &d.jacobian)?;
        finite("jacobian_dot", &d.jacobian_dot)?;
        Ok((
            to_array2(py, &d.mass_matrix),
            to_array2(py, &d.coriolis),
            to_array1(py, &d.gravity),
            to_array2(py, &d.jacobian),
            to_array2(py, &d.jacobian_dot),
        ))
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let name = PyString::new(py, &self.model.name).repr()?;
        let tcp = PyString::new(py, &self.model.tcp_name).repr()?;
        Ok(format!("Robot(name={name}, tcp={tcp}, dof={DOF})"))
    }
}
