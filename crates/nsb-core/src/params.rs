//! Controller parameters (spec §6, paper Table I) and their validation.
//!
//! [`Params`] is what a user writes (in Rust, from TOML with the `serde` feature, or as Python
//! keyword arguments); [`Params::resolve`] checks it once, at construction, and turns every
//! gain into a fixed-size matrix ([`Gains`]) so that the step never validates or allocates.

use nalgebra::{Cholesky, SMatrix, SVector};

use crate::books::{BookKeeping, TankShare};
use crate::envelope::Envelope;
use crate::error::Error;
use crate::model::{VecN, DOF};

/// A gain as the user gives it: a scalar (`k·I`), a diagonal, or a full symmetric
/// positive-definite matrix. In TOML: a number, an array, or an array of arrays.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(untagged))]
pub enum Gain {
    /// `k · I`, `k > 0`.
    Scalar(f64),
    /// `diag(d)`, every `d_i > 0`.
    Diagonal(Vec<f64>),
    /// A full matrix, row-major, symmetric positive definite.
    Full(Vec<Vec<f64>>),
}

impl From<f64> for Gain {
    fn from(value: f64) -> Self {
        Gain::Scalar(value)
    }
}

impl Gain {
    /// This gain as an `N×N` matrix, or an error naming `name` if it is not finite, not of
    /// size `N`, not symmetric, or not positive definite.
    pub fn to_matrix<const N: usize>(&self, name: &str) -> Result<SMatrix<f64, N, N>, Error> {
        let matrix = match self {
            Gain::Scalar(k) => SMatrix::<f64, N, N>::identity() * *k,
            Gain::Diagonal(d) => {
                if d.len() != N {
                    return Err(Error::parameter(name, format!("diagonal has {} entries, expected {N}", d.len())));
                }
                SMatrix::<f64, N, N>::from_diagonal(&SVector::<f64, N>::from_fn(|i, _| d[i]))
            }
            Gain::Full(rows) => {
                if rows.len() != N || rows.iter().any(|r| r.len() != N) {
                    return Err(Error::parameter(name, format!("matrix must be {N}×{N}")));
                }
                SMatrix::<f64, N, N>::from_fn(|i, j| rows[i][j])
            }
        };
        if matrix.iter().any(|v| !v.is_finite()) {
            return Err(Error::parameter(name, "has a non-finite entry"));
        }
        let asymmetry = (matrix - matrix.transpose()).abs().max();
        if asymmetry > 1e-12 * matrix.abs().max().max(1.0) {
            return Err(Error::parameter(name, "matrix is not symmetric"));
        }
        if Cholesky::new(matrix).is_none() {
            return Err(Error::parameter(name, "is not positive definite"));
        }
        let eigenvalues = symmetric_eigenvalues(&matrix);
        let (low, high) = (eigenvalues.min(), eigenvalues.max());
        if !(low >= PARAM_MIN && high <= PARAM_MAX) {
            return Err(Error::parameter(
                name,
                format!("eigenvalues must lie within [{PARAM_MIN:e}, {PARAM_MAX:e}], got {low:e} … {high:e}"),
            ));
        }
        Ok(matrix)
    }
}

/// The eigenvalues of a symmetric matrix, symmetrised first (the asymmetry `to_matrix` lets
/// through is rounding). Load time only: the dynamic matrix allocates.
fn symmetric_eigenvalues<const N: usize>(matrix: &SMatrix<f64, N, N>) -> nalgebra::DVector<f64> {
    let symmetric = (matrix + matrix.transpose()) * 0.5;
    nalgebra::DMatrix::from_iterator(N, N, symmetric.iter().copied()).symmetric_eigenvalues()
}

/// The largest eigenvalue of a symmetric matrix.
fn largest_eigenvalue<const N: usize>(matrix: &SMatrix<f64, N, N>) -> f64 {
    symmetric_eigenvalues(matrix).max()
}

/// The controller parameters, with the paper's defaults (Table I) from [`Params::default`].
///
/// Every field is named after what it is; the paper's symbol is in its doc comment.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct Params {
    /// `Λ̄`, virtual mass of the admittance model (eq. 8), kg / kg·m². Default 1.
    pub virtual_mass: Gain,
    /// `μ̄`, virtual damping of the admittance model (eq. 8), N·s/m / N·m·s/rad. Default 10.
    pub virtual_damping: Gain,
    /// `K_O` (`k_MOB`), momentum-observer gain (eq. 25), 1/s. Default 10.
    pub observer_gain: Gain,
    /// `K_a,p`, velocity-PI proportional gain on the twist error (eq. 9). Default 10·I₆.
    pub task_velocity_gain: Gain,
    /// `K_a,i`, velocity-PI integral gain, i.e. stiffness on the pose error (eq. 9). Default 10·I₆.
    ///
    /// The energy books are exact for a rotational block that is a multiple of identity
    /// (then `d/dt ½ θᵀKθ = θᵀK(ω_d − ω)` holds exactly for `θ = Log(R_d Rᵀ)`); other shapes
    /// are accepted but leave a residual of second order in the orientation error.
    pub task_position_gain: Gain,
    /// `K_n,p`, null-space joint stiffness (eq. 10, 20a). Default 2·I₇.
    pub nullspace_stiffness: Gain,
    /// `K_n,d`, null-space joint damping (eq. 10). Default 2·I₇.
    pub nullspace_damping: Gain,
    /// `E_t,init`, initial tank energy, J. Default 10. Must satisfy `0 < E_t,init ≤ E_t,max`.
    pub tank_initial: f64,
    /// `E_t,max`, tank capacity, J (eq. 13). Default 20.
    pub tank_max: f64,
    /// `q_d`, the null-space rest posture, rad. Default `[0, 0, 0, −π/2, 0, 0.8π, 0]`.
    pub q_desired: [f64; DOF],
    /// `β_max`, the cap on the adaptive null-space gain β (eq. 19). Default 4.
    pub beta_max: f64,
    /// Control period `dt`, s. Default 0.001.
    pub dt: f64,
    /// Largest torque change per second, N·m/s (libfranka enforces 1000). Default 1000.
    pub torque_rate_max: f64,
    /// Below this manipulability `‖z‖ = √det(J Jᵀ)` the pose counts as singular (spec §7):
    /// `Z` is frozen, and `τ_μ` and the null-space torque are dropped. Default 1e-4.
    pub manipulability_min: f64,
    /// `k`: a step whose `|dq_i|` exceeds `k ×` the URDF velocity limit of joint `i` is refused
    /// as an input error, state untouched (one sample of 1000 rad/s, an encoder glitch or a
    /// dropped packet, would otherwise be taken for a motion and drain the tank by hundreds of
    /// joules). Default 10: the simulated arm, pulled hard with Table I's light admittance, reaches
    /// 6–7× the Panda's limits (`nsb guide`), which a real arm's own limits would stop but which
    /// is a motion, not a glitch; a glitch is orders of magnitude above. At least 1.
    pub velocity_limit_factor: f64,
    /// How the energy books are kept: `"sampled"` (the default: exact in discrete time, `H_c`
    /// changes by the energy the held torque delivered, spec §5b) or `"paper"` (eq. 11–24, the
    /// rectangle rule, the books the paper's results are stated in).
    pub books: BookKeeping,
    /// How the bypass controller's `α` (eq. 15), the tank's share of the dissipated power, is
    /// evaluated: `"paper"` (at this step's β; the default) or `"implicit"` (at the β of the
    /// budget the step leaves, which keeps a small budget from overshooting into a two-step
    /// cycle of β; spec §5c). Either way the books hold the same total.
    pub tank_share: TankShare,
    /// The safety envelope (spec §8): `"robot"` (the default: the URDF's joint velocity and
    /// position limits and the TCP speed limits below), `"reduced"` (the same, with the TCP at
    /// ISO 10218-1's reduced speed, 0.25 m/s) or `"off"` (the controller of spec §4 alone, bit for
    /// bit).
    pub envelope: Envelope,
    /// The TCP's linear speed limit, m/s (spec §8.2). Default 1.7, libfranka's Cartesian limit.
    /// `inf` for none.
    pub tcp_speed_limit: f64,
    /// The TCP's angular speed limit, rad/s (spec §8.2). Default 2.5, libfranka's. `inf` for none.
    pub tcp_angular_speed_limit: f64,
    /// `ρ`: the envelope's damping floors start at `ρ ×` each speed limit (joint and TCP) and
    /// rise to their maximum at the limit; the admittance model's speeds saturate at `ρ ×` the
    /// TCP limits (spec §8.1–8.2). Default 0.3, within [0.1, 0.95].
    pub envelope_onset: f64,
    /// `b`, the width of the band inside each URDF position limit where a spring pushes the joint
    /// back and its speed toward the limit is limited (spec §8.3), rad. Default 0.2 (at most a
    /// quarter of the joint's range); 0 for no band.
    pub position_band: f64,
    /// The joint damping kept while the tank is empty (`σ = 0`), as a fraction of each joint's
    /// damping floor maximum `effort / v̄` (spec §8.2). Default 0.1; 0 leaves the arm undamped then.
    pub tank_empty_damping: f64,
}

/// Sanity bounds (spec §6): a parameter outside them is refused at construction, so that the
/// step's "overflowed from finite but extreme inputs" never blames the inputs for absurd
/// parameters. Every gain's eigenvalues, and every positive scalar, lie in
/// `[PARAM_MIN, PARAM_MAX]`.
pub const PARAM_MIN: f64 = 1e-9;
/// See [`PARAM_MIN`].
pub const PARAM_MAX: f64 = 1e9;
/// The control period must lie in `[DT_MIN, DT_MAX]`, s (10 µs … 100 ms).
pub const DT_MIN: f64 = 1e-5;
/// See [`DT_MIN`].
pub const DT_MAX: f64 = 0.1;
/// `|q_desired_i|` must not exceed this, rad.
pub const Q_DESIRED_MAX: f64 = 100.0;

impl Default for Params {
    fn default() -> Self {
        use std::f64::consts::PI;
        Params {
            virtual_mass: Gain::Scalar(1.0),
            virtual_damping: Gain::Scalar(10.0),
            observer_gain: Gain::Scalar(10.0),
            task_velocity_gain: Gain::Scalar(10.0),
            task_position_gain: Gain::Scalar(10.0),
            nullspace_stiffness: Gain::Scalar(2.0),
            nullspace_damping: Gain::Scalar(2.0),
            tank_initial: 10.0,
            tank_max: 20.0,
            q_desired: [0.0, 0.0, 0.0, -0.5 * PI, 0.0, 0.8 * PI, 0.0],
            beta_max: 4.0,
            dt: 0.001,
            torque_rate_max: 1000.0,
            manipulability_min: 1e-4,
            velocity_limit_factor: 10.0,
            books: BookKeeping::Sampled,
            tank_share: TankShare::Paper,
            envelope: Envelope::Robot,
            tcp_speed_limit: 1.7,
            tcp_angular_speed_limit: 2.5,
            envelope_onset: 0.3,
            position_band: 0.2,
            tank_empty_damping: 0.1,
        }
    }
}

/// A validated `N×N` gain, with whether it is diagonal noted once (by [`Params::resolve`]):
/// [`GainMatrix::times`] then multiplies by the diagonal only, skipping the zero terms of the
/// full product (the same values for a finite vector). The gains are scalars or diagonals by
/// default; the ten gain products of a step cost ~0.7k instructions fewer so.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainMatrix<const N: usize> {
    matrix: SMatrix<f64, N, N>,
    diagonal: bool,
}

impl<const N: usize> GainMatrix<N> {
    /// The gain `matrix`, its shape noted.
    pub fn new(matrix: SMatrix<f64, N, N>) -> Self {
        let diagonal = (0..N).all(|c| (0..N).all(|r| r == c || matrix[(r, c)] == 0.0));
        GainMatrix { matrix, diagonal }
    }

    /// The matrix.
    pub fn matrix(&self) -> &SMatrix<f64, N, N> {
        &self.matrix
    }

    /// `K x`.
    #[inline]
    pub fn times(&self, x: &SVector<f64, N>) -> SVector<f64, N> {
        if self.diagonal {
            SVector::<f64, N>::from_fn(|i, _| self.matrix[(i, i)] * x[i])
        } else {
            crate::model::product(&self.matrix, x)
        }
    }
}

/// Validated, fixed-size parameters: what the step uses.
#[derive(Debug, Clone, PartialEq)]
pub struct Gains {
    /// `Λ̄⁻¹`.
    pub virtual_mass_inverse: GainMatrix<6>,
    /// `Λ̄`.
    pub virtual_mass: GainMatrix<6>,
    /// `μ̄`.
    pub virtual_damping: GainMatrix<6>,
    /// `K_O`.
    pub observer_gain: GainMatrix<DOF>,
    /// `K_a,p`.
    pub task_velocity_gain: GainMatrix<6>,
    /// `K_a,i`.
    pub task_position_gain: GainMatrix<6>,
    /// `K_n,p`.
    pub nullspace_stiffness: GainMatrix<DOF>,
    /// `K_n,d`.
    pub nullspace_damping: GainMatrix<DOF>,
    /// `q_d`.
    pub q_desired: VecN,
    /// The longest substep of the admittance model's update, s: `max(dt, 1/λ)`, `λ` the largest
    /// eigenvalue of `Λ̄⁻¹μ̄` (its fastest decay rate). A measured period longer than this is
    /// integrated in equal substeps no longer than it (spec §5b), each without overshoot
    /// (`h λ ≤ 1`), or no longer than the nominal `dt` (stable: `dt λ < 2`, checked by `resolve`).
    pub admittance_substep_max: f64,
    /// The longest substep of the momentum observer's update, s: `max(dt, 1/λ)`, `λ` the largest
    /// eigenvalue of `K_O` (see `admittance_substep_max`).
    pub observer_substep_max: f64,
}

impl Params {
    /// The parameter names: the fields of [`Params`] in declaration order, as serde reads them
    /// (the one list; the binding, the error messages and the docs' checks take it from here).
    #[cfg(feature = "serde")]
    pub fn names() -> &'static [&'static str] {
        struct_fields::<Params>()
    }

    /// Parameters from a table of `name → value` (numbers, arrays, arrays of arrays), e.g. a
    /// binding's keyword arguments; absent names keep the paper's defaults. Deserialised by
    /// serde as from TOML; an unknown name or a value of the wrong shape is an error naming the
    /// parameter. Values are range-checked by [`Params::resolve`].
    #[cfg(feature = "serde")]
    pub fn from_toml_table(table: toml::Table) -> Result<Params, Error> {
        let names = Params::names();
        if let Some(name) = table.keys().find(|k| !names.contains(&k.as_str())) {
            return Err(Error::parameter(
                name.clone(),
                format!("unknown parameter `{name}`; known: {}", names.join(", ")),
            ));
        }
        toml::Value::Table(table.clone()).try_into::<Params>().map_err(|error| {
            // Name the parameter: the first one that does not deserialise on its own.
            let name = table
                .iter()
                .find(|(name, value)| {
                    let one = toml::Table::from_iter([((*name).clone(), (*value).clone())]);
                    toml::Value::Table(one).try_into::<Params>().is_err()
                })
                .map_or("params", |(name, _)| name.as_str());
            Error::parameter(name, error.message().trim())
        })
    }

    /// These parameters as a table of `name → value` (the inverse of [`Params::from_toml_table`]).
    #[cfg(feature = "serde")]
    pub fn to_toml_table(&self) -> toml::Table {
        match toml::Value::try_from(self) {
            Ok(toml::Value::Table(table)) => table,
            // Every field is a number or an array of them, which TOML always represents.
            _ => toml::Table::new(),
        }
    }

    /// Parses parameters from TOML (every key optional; unknown keys are errors). The keys are
    /// read by [`Params::from_toml_table`], so that a value of the wrong type (`dt = true`) is
    /// reported under its key; only a TOML syntax error is reported as `toml` (with its line
    /// and column).
    #[cfg(feature = "serde")]
    pub fn from_toml_str(text: &str) -> Result<Params, Error> {
        let table: toml::Table = toml::from_str(text).map_err(|e| Error::parameter("toml", e.to_string()))?;
        let params = Params::from_toml_table(table)?;
        params.resolve()?;
        Ok(params)
    }

    /// Reads parameters from a TOML file.
    #[cfg(feature = "serde")]
    pub fn from_toml_file(path: impl AsRef<std::path::Path>) -> Result<Params, Error> {
        let text = std::fs::read_to_string(path.as_ref())
            .map_err(|e| Error::parameter("toml", format!("cannot read {}: {e}", path.as_ref().display())))?;
        Params::from_toml_str(&text)
    }

    /// Checks every parameter and returns the fixed-size [`Gains`]; the error names the first
    /// invalid parameter.
    pub fn resolve(&self) -> Result<Gains, Error> {
        let bounded = |name: &str, value: f64, min: f64, max: f64| {
            if value.is_finite() && value >= min && value <= max {
                Ok(value)
            } else {
                Err(Error::parameter(name, format!("must be finite and within [{min:e}, {max:e}], got {value}")))
            }
        };
        bounded("tank_max", self.tank_max, PARAM_MIN, PARAM_MAX)?;
        bounded("tank_initial", self.tank_initial, PARAM_MIN, PARAM_MAX)?;
        if self.tank_initial > self.tank_max {
            return Err(Error::parameter("tank_initial", "must not exceed tank_max"));
        }
        bounded("beta_max", self.beta_max, PARAM_MIN, PARAM_MAX)?;
        bounded("dt", self.dt, DT_MIN, DT_MAX)?;
        bounded("torque_rate_max", self.torque_rate_max, PARAM_MIN, PARAM_MAX)?;
        bounded("velocity_limit_factor", self.velocity_limit_factor, 1.0, PARAM_MAX)?;
        for (name, value) in [("tcp_speed_limit", self.tcp_speed_limit), ("tcp_angular_speed_limit", self.tcp_angular_speed_limit)] {
            // ∞ is no limit; 0 would be no motion at all.
            if !(value > 0.0 && (value <= PARAM_MAX || value == f64::INFINITY)) {
                return Err(Error::parameter(name, format!("must be > 0 and at most {PARAM_MAX:e}, or inf, got {value}")));
            }
        }
        bounded("envelope_onset", self.envelope_onset, 0.1, 0.95)?;
        bounded("position_band", self.position_band, 0.0, 1.0)?;
        bounded("tank_empty_damping", self.tank_empty_damping, 0.0, 1.0)?;
        if !(self.manipulability_min.is_finite() && self.manipulability_min >= 0.0 && self.manipulability_min <= 1.0) {
            return Err(Error::parameter("manipulability_min", "must be finite and within [0, 1]"));
        }
        if let Some(i) = self.q_desired.iter().position(|v| !v.is_finite()) {
            return Err(Error::parameter("q_desired", format!("entry {i} is not finite")));
        }
        if let Some(i) = self.q_desired.iter().position(|v| v.abs() > Q_DESIRED_MAX) {
            return Err(Error::parameter("q_desired", format!("entry {i} is beyond ±{Q_DESIRED_MAX} rad")));
        }
        let virtual_mass = self.virtual_mass.to_matrix::<6>("virtual_mass")?;
        let virtual_mass_inverse = virtual_mass
            .try_inverse()
            .filter(|m| m.iter().all(|v| v.is_finite()))
            .ok_or_else(|| Error::parameter("virtual_mass", "cannot be inverted"))?;
        let virtual_damping = self.virtual_damping.to_matrix::<6>("virtual_damping")?;
        let observer_gain = self.observer_gain.to_matrix::<DOF>("observer_gain")?;
        // The discrete updates must be stable at this dt: the admittance model's explicit
        // damping step `v ← v − dt Λ̄⁻¹μ̄ v` (eq. 8) and the observer's `r ← (I − dt K_O) r + …`
        // (eq. 25) diverge when an eigenvalue of `dt Λ̄⁻¹μ̄` or `dt K_O` reaches 2.
        let mass_factor_inverse = virtual_mass
            .cholesky()
            .and_then(|c| c.l().try_inverse())
            .ok_or_else(|| Error::parameter("virtual_mass", "cannot be inverted"))?;
        // Λ̄⁻¹μ̄ is similar to L⁻¹μ̄L⁻ᵀ (Λ̄ = LLᵀ), which is symmetric.
        let damping_rate =
            largest_eigenvalue(&(mass_factor_inverse * virtual_damping * mass_factor_inverse.transpose()));
        if !matches!((damping_rate * self.dt).partial_cmp(&2.0), Some(std::cmp::Ordering::Less)) {
            return Err(Error::parameter(
                "virtual_damping",
                format!(
                    "dt·Λ̄⁻¹μ̄ (dt, virtual_mass Λ̄ and virtual_damping μ̄ together) has an eigenvalue {:.3e} ≥ 2: \
                     the admittance model's update diverges at dt = {} s",
                    damping_rate * self.dt,
                    self.dt
                ),
            ));
        }
        let observer_rate = largest_eigenvalue(&observer_gain);
        if !matches!((observer_rate * self.dt).partial_cmp(&2.0), Some(std::cmp::Ordering::Less)) {
            return Err(Error::parameter(
                "observer_gain",
                format!(
                    "dt·K_O (dt and observer_gain K_O together) has an eigenvalue {:.3e} ≥ 2: the momentum \
                     observer diverges at dt = {} s",
                    observer_rate * self.dt,
                    self.dt
                ),
            ));
        }
        Ok(Gains {
            virtual_mass_inverse: GainMatrix::new(virtual_mass_inverse),
            virtual_mass: GainMatrix::new(virtual_mass),
            virtual_damping: GainMatrix::new(virtual_damping),
            observer_gain: GainMatrix::new(observer_gain),
            task_velocity_gain: GainMatrix::new(self.task_velocity_gain.to_matrix::<6>("task_velocity_gain")?),
            task_position_gain: GainMatrix::new(self.task_position_gain.to_matrix::<6>("task_position_gain")?),
            nullspace_stiffness: GainMatrix::new(self.nullspace_stiffness.to_matrix::<DOF>("nullspace_stiffness")?),
            nullspace_damping: GainMatrix::new(self.nullspace_damping.to_matrix::<DOF>("nullspace_damping")?),
            q_desired: VecN::from_column_slice(&self.q_desired),
            admittance_substep_max: self.dt.max(1.0 / damping_rate),
            observer_substep_max: self.dt.max(1.0 / observer_rate),
        })
    }
}

/// The field names of a struct, in declaration order, as its `Deserialize` derive declares them:
/// read by a deserialiser that only records what `deserialize_struct` is asked for.
#[cfg(feature = "serde")]
fn struct_fields<T: serde::de::DeserializeOwned>() -> &'static [&'static str] {
    use serde::de::{Error as _, Visitor};

    struct Fields<'a>(&'a mut &'static [&'static str]);

    impl<'de> serde::Deserializer<'de> for Fields<'_> {
        type Error = serde::de::value::Error;

        fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Self::Error> {
            Err(Self::Error::custom("not a struct"))
        }

        fn deserialize_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            fields: &'static [&'static str],
            _: V,
        ) -> Result<V::Value, Self::Error> {
            *self.0 = fields;
            Err(Self::Error::custom("fields recorded"))
        }

        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
            option unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier
            ignored_any
        }
    }

    let mut fields: &'static [&'static str] = &[];
    let _ = T::deserialize(Fields(&mut fields));
    fields
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `GainMatrix::times` against the plain matrix product: bit-identical for a diagonal gain
    /// (the dropped terms are zeros), the product itself for a full one.
    #[test]
    fn gain_times_is_the_matrix_product() {
        let x = SVector::<f64, 6>::from_fn(|i, _| (1.3 * i as f64 + 0.2).sin() * 10f64.powi(i as i32 - 3));
        let diagonal = SMatrix::<f64, 6, 6>::from_diagonal(&SVector::<f64, 6>::from_fn(|i, _| 0.5 + i as f64));
        let gain = GainMatrix::new(diagonal);
        assert!(gain.diagonal);
        assert_eq!(gain.times(&x), diagonal * x);
        let mut full = diagonal;
        full[(1, 4)] = 0.25;
        full[(4, 1)] = 0.25;
        let gain = GainMatrix::new(full);
        assert!(!gain.diagonal);
        assert_eq!(gain.times(&x), full * x);
        assert_eq!(gain.matrix(), &full);
    }
}
