//! URDF loading and validation (feature `urdf`, spec §1 and §7).
//!
//! [`ModelBuilder`] parses a URDF with `urdf-rs`, picks the kinematic chain from a base link (the
//! URDF root by default) to a named TCP link, locks every other movable joint, and reduces the
//! tree to the [`Model`] of [`DOF`] revolute joints, as Pinocchio's `buildReducedModel` does with
//! the same locked values. [`model_from_urdf_str`] and [`model_from_urdf_file`] are the builder
//! with its defaults.
//!
//! - **The chain** is the movable joints on the path from the base to the TCP, less the joints
//!   named in [`ModelBuilder::lock`]; it must have exactly [`DOF`] joints, each `revolute` (with a
//!   `<limit lower upper>`) or `continuous` (position limits ±∞). A longer path (a torso lift, a
//!   second arm's shoulder) is an error listing the path's movable joints and saying how many to
//!   lock; a prismatic joint on the path must be locked.
//! - **Locked joints.** Every other movable (revolute, continuous or prismatic) joint below the
//!   base is locked, at the value given in `lock`, or at 0 if not named (fingers, a head, the
//!   other arm). Its links still count: their inertia is added to the body they hang from at the
//!   locked position. A locked joint with `<mimic joint multiplier offset>` takes
//!   `multiplier · leader + offset` from its locked leader (it may be named in `lock` only with
//!   that value). A mimic joint in the chain is refused by name (nsb's chain has independent
//!   joints), as is a locked joint whose leader is a chain joint. A named joint that does not
//!   exist, is fixed, lies outside the base's subtree, or is given a value outside its limits is
//!   an error. Planar and floating joints below the base cannot be locked to one value: errors.
//! - **The base.** Links above the base (and side branches off the path above it) are ignored.
//!   The base link and the links fixed to it, or hanging from it through locked joints, are the
//!   fixed base; their inertia is checked for finite, bounded numbers but otherwise unused.
//! - **Fixed joints are merged.** Placements of fixed (and locked) joints between two chain joints
//!   are folded into the next chain joint's [`Joint::placement`] (or into
//!   [`Model::tcp_placement`] after the last one). The inertia of every link rigidly attached to a
//!   moving link — anywhere in the tree: on the chain, on side branches such as fingers, or beyond
//!   the TCP — is added (parallel-axis theorem) to the body of its nearest chain joint.
//! - **Massless frames.** A link without an `<inertial>`, or with mass 0 and an all-zero inertia
//!   tensor (as published URDFs write frames), is a pure frame. Whether the result can move is
//!   judged on the model itself: the joint-space inertia `M(q)` must have a Cholesky factor (taken
//!   from the tip, pivots above `1e-12 ·` its largest diagonal entry) at [`SINGULARITY_POSES`]
//!   poses; otherwise the error names the link of the joint whose pivot vanished (a body with no
//!   inertia about its axis, and nothing beyond it).
//! - **Ignored**: `<visual>`, `<collision>` (and their `package://` meshes), `<transmission>`,
//!   `<gazebo>` and unknown tags.
//!
//! Validation (urdf-rs checks almost none of this): every number used is finite and inside the
//! bounds below; every `<inertial>` mass is ≥ 0; inertia tensors (symmetric by construction) of a
//! positive mass on a moving body are positive semi-definite (a zero tensor is a point mass) and
//! their principal moments satisfy the triangle inequality `λ1 + λ2 ≥ λ3`, both up to
//! `1e-9·trace` (inertias of the fixed base never enter the dynamics: only finiteness and bounds
//! are checked there, since published files carry impossible ones, e.g. the PR2's head sensor
//! mount); chain and locked joint axes are non-zero (they
//! are normalised); chain limits have `lower < upper` (revolute), `velocity > 0` and `effort > 0`;
//! names of links and joints are unique, every joint connects existing links, each link has at
//! most one parent joint, and all links form one tree with one root (several roots are an error
//! naming them); the base and TCP links exist and the base is an ancestor of the TCP.
//!
//! **Bounds on finite numbers** (issue 12, item 13: finite but absurd values such as an origin of
//! `1e300` m or a mass of `1e300` kg overflow the dynamics into NaN). Every URDF number nsb reads
//! must satisfy: lengths (joint origins, centres of mass, prismatic locked values) at most
//! [`MAX_LENGTH`] m per component; angles (`rpy`, revolute locked values) at most [`MAX_ANGLE`]
//! rad; masses at most [`MAX_MASS`] kg; inertia entries at most [`MAX_INERTIA`] kg·m²; gravity
//! components at most [`MAX_GRAVITY`] m/s². These are orders of magnitude beyond any real arm
//! and far below where `M`, `C` or `g` could overflow.
//!
//! **Bounds on the document** (issue 27, item 3: 30,000 nested elements overflowed urdf-rs's
//! recursion, SIGSEGV): at most [`MAX_URDF_BYTES`] bytes (a file is read no further) and
//! elements nested at most [`MAX_URDF_DEPTH`] deep, both checked before urdf-rs parses. A
//! DOCTYPE with an internal subset (`[ … ]`) is refused: no DTD or entity is read or expanded.
//!
//! Every failure is an [`Error::Urdf`] whose `element` is `link '<name>'` or `joint '<name>'`
//! (or `document` when the text is empty or not a parsable URDF, `gravity` for a bad gravity
//! vector). Loading never panics.
//!
//! Conventions: a URDF `origin` is the translation `xyz` and the rotation
//! `R = Rz(yaw)·Ry(pitch)·Rx(roll)` (fixed axes X, Y, Z); a joint's frame is its child link's
//! frame; an inertial's `rpy` rotates the tensor into the link frame, `I_link = R I Rᵀ`, with the
//! centre of mass at `xyz`. Gravity is `[0, 0, -STANDARD_GRAVITY]` in the base frame unless
//! [`ModelBuilder::gravity`] says otherwise.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::Read;
use std::path::Path;

use nalgebra::{Isometry3, Matrix3, SymmetricEigen, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::Error;
use crate::model::{Data, Inertia, Joint, MatN, Model, VecN, DOF, STANDARD_GRAVITY};

/// The TCP frame of the bundled Panda (`assets/panda/panda.urdf`): `panda_hand` + 0.1034 m
/// along its z axis, between the fingertips.
pub const PANDA_TCP: &str = "panda_hand_tcp";

/// Relative tolerance (times the trace) of the inertia triangle-inequality check.
const TRIANGLE_TOLERANCE: f64 = 1e-9;

/// A joint axis whose largest component is at or below this is rejected as zero.
const MIN_AXIS_NORM: f64 = 1e-12;

/// Largest accepted length, m: any component of an `origin` `xyz` (joint or inertial) and a
/// prismatic joint's locked value.
pub const MAX_LENGTH: f64 = 1e3;
/// Largest accepted angle, rad: any `rpy` component and a revolute joint's locked value.
pub const MAX_ANGLE: f64 = 1e3;
/// Largest accepted link mass, kg.
pub const MAX_MASS: f64 = 1e5;
/// Largest accepted inertia tensor entry, kg·m².
pub const MAX_INERTIA: f64 = 1e6;
/// Largest accepted gravity component, m/s².
pub const MAX_GRAVITY: f64 = 1e3;

/// Longest accepted URDF document, bytes (16 MiB): published arm URDFs are 5–500 kB. A file is
/// read no further than one byte past it.
pub const MAX_URDF_BYTES: usize = 16 << 20;
/// Deepest accepted element nesting (the `<robot>` element is at depth 1): published URDFs
/// nest 5–10 deep (`robot/link/visual/geometry/mesh`, Gazebo plugin blocks). Deeper documents
/// are refused before parsing, whose recursion would otherwise overflow the stack.
pub const MAX_URDF_DEPTH: usize = 100;

/// How many poses `M(q)`'s Cholesky factor is checked at when a model is built (`q = 0` and
/// pseudo-random poses inside the limits, `[-π, π]` for continuous joints).
pub const SINGULARITY_POSES: usize = 4;
/// A Cholesky pivot at or below this times `M`'s largest diagonal entry counts as zero.
const SINGULAR_PIVOT: f64 = 1e-12;

/// Builds a [`Model`] from a URDF: the chain from a base link to a TCP link, the other movable
/// joints locked (see the [module documentation](self)).
///
/// ```no_run
/// # fn main() -> Result<(), nsb_core::Error> {
/// use nsb_core::urdf::ModelBuilder;
/// let model = ModelBuilder::new("panda_hand")
///     .lock("panda_finger_joint1", 0.04) // panda_finger_joint2 mimics it
///     .build_file("panda_description/urdf/panda.urdf")?;
/// # Ok(()) }
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct ModelBuilder {
    tcp: String,
    base: Option<String>,
    locked: BTreeMap<String, f64>,
    gravity: Option<Vector3<f64>>,
}

impl ModelBuilder {
    /// A builder for the chain ending at the link `tcp` (the TCP frame is that link's frame).
    pub fn new(tcp: &str) -> Self {
        ModelBuilder { tcp: tcp.to_owned(), base: None, locked: BTreeMap::new(), gravity: None }
    }

    /// The link whose frame is the model's base (world) frame; default: the URDF root. Links
    /// above it are ignored.
    pub fn base(mut self, link: &str) -> Self {
        self.base = Some(link.to_owned());
        self
    }

    /// Locks the movable joint `joint` at `value` (rad, or m for a prismatic joint). Joints off
    /// the base→TCP path are locked at 0 unless named; joints on it must be named to be locked.
    /// A second call for the same joint replaces the value.
    pub fn lock(mut self, joint: &str, value: f64) -> Self {
        self.locked.insert(joint.to_owned(), value);
        self
    }

    /// Gravity acceleration in the base frame, m/s² (default `[0, 0, -9.81]`).
    pub fn gravity(mut self, gravity: Vector3<f64>) -> Self {
        self.gravity = Some(gravity);
        self
    }

    /// Builds the model from URDF text (at most [`MAX_URDF_BYTES`] long, elements nested at
    /// most [`MAX_URDF_DEPTH`] deep).
    pub fn build_str(&self, urdf: &str) -> Result<Model, Error> {
        if urdf.trim().is_empty() {
            return Err(Error::urdf("document", "is empty"));
        }
        if urdf.len() > MAX_URDF_BYTES {
            return Err(Error::urdf(
                "document",
                format!("is {} bytes long, more than the {MAX_URDF_BYTES} nsb reads (MAX_URDF_BYTES)", urdf.len()),
            ));
        }
        check_root_element(urdf)?;
        check_nesting(urdf)?;
        let robot = urdf_rs::read_from_string(urdf)
            .map_err(|e| Error::urdf("document", format!("is not a valid URDF: {e}")))?;
        let presence = scan_presence(urdf);
        build(&robot, self, &presence)
    }

    /// Builds the model from a URDF file. An unreadable file (or one that is not UTF-8, or
    /// longer than [`MAX_URDF_BYTES`]) is an `Error::Urdf` with element `document`.
    pub fn build_file(&self, path: impl AsRef<Path>) -> Result<Model, Error> {
        let path = path.as_ref();
        let cannot_read = |e: std::io::Error| Error::urdf("document", format!("cannot read {}: {e}", path.display()));
        // At most one byte more than the bound is read, so that a huge file (or /dev/zero) is
        // refused without being read whole.
        let mut text = String::new();
        std::fs::File::open(path)
            .and_then(|file| file.take(MAX_URDF_BYTES as u64 + 1).read_to_string(&mut text))
            .map_err(cannot_read)?;
        if text.len() > MAX_URDF_BYTES {
            return Err(Error::urdf(
                "document",
                format!("{} is longer than the {MAX_URDF_BYTES} bytes nsb reads (MAX_URDF_BYTES)", path.display()),
            ));
        }
        self.build_str(&text)
    }
}

/// Loads a model from URDF text, taking the chain from the root link to the link named `tcp`
/// (every movable joint off that chain locked at 0): `ModelBuilder::new(tcp).build_str(urdf)`.
///
/// See the [module documentation](self) for what is merged and validated. Errors name the
/// offending link or joint.
pub fn model_from_urdf_str(urdf: &str, tcp: &str) -> Result<Model, Error> {
    ModelBuilder::new(tcp).build_str(urdf)
}

/// Loads a model from a URDF file, taking the chain from the root link to the link named `tcp`:
/// `ModelBuilder::new(tcp).build_file(path)`.
///
/// An unreadable file (or one that is not UTF-8) is an `Error::Urdf` with element `document`.
pub fn model_from_urdf_file(path: impl AsRef<Path>, tcp: &str) -> Result<Model, Error> {
    ModelBuilder::new(tcp).build_file(path)
}

/// The document's root element must be `<robot>` (urdf-rs reads any root element, so that
/// `<notarobot/>` would otherwise be reported as a missing TCP link).
fn check_root_element(urdf: &str) -> Result<(), Error> {
    let mut rest = urdf.trim_start_matches('\u{feff}').trim_start();
    // Skip the XML declaration, comments, processing instructions and a DOCTYPE.
    loop {
        let skip = if rest.starts_with("<?") {
            rest.find("?>").map(|i| i + 2)
        } else if rest.starts_with("<!--") {
            rest.find("-->").map(|i| i + 3)
        } else if rest.starts_with("<!") {
            doctype_end(rest)?
        } else {
            break;
        };
        match skip {
            Some(i) => rest = rest[i..].trim_start(),
            None => {
                return Err(Error::urdf("document", "is not a valid URDF: unterminated XML declaration or comment"))
            }
        }
    }
    let Some(tag) = rest.strip_prefix('<') else {
        return Err(Error::urdf("document", "is not a valid URDF: no root element"));
    };
    let name: String = tag.chars().take_while(|c| !c.is_whitespace() && !matches!(c, '>' | '/')).collect();
    if name == "robot" {
        Ok(())
    } else {
        Err(Error::urdf("document", format!("is not a URDF: its root element is <{name}>, expected <robot>")))
    }
}

/// The length of the DOCTYPE (or other `<!…>` declaration) that `text` starts with, up to its
/// `>` outside quoted strings; `None` if it does not end. A DOCTYPE with an internal subset
/// (`<!DOCTYPE robot [ <!ENTITY …> ]>`) is refused: urdf-rs's parser ends a DOCTYPE at its first
/// `>` and expands no declared entity, so the subset could only be misread, never honoured.
fn doctype_end(text: &str) -> Result<Option<usize>, Error> {
    let mut quote: Option<char> = None;
    for (i, c) in text.char_indices() {
        match (quote, c) {
            (None, '>') => return Ok(Some(i + 1)),
            (None, '[') => {
                return Err(Error::urdf(
                    "document",
                    "has a DOCTYPE with an internal subset (`[ … ]`, element or entity declarations), \
                     which nsb does not support: remove the subset (a DOCTYPE without one is accepted; \
                     no DTD or entity is ever read or expanded)",
                ))
            }
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            _ => {}
        }
    }
    Ok(None)
}

/// Elements nested deeper than [`MAX_URDF_DEPTH`] are refused before urdf-rs reads the
/// document: it converts and drops the element tree recursively, so 30,000 nested unknown
/// elements (1 MB) overflowed the stack (SIGSEGV, issue 27 item 3). Counted by the parser
/// urdf-rs itself uses (RustyXML), so the two cannot disagree on the nesting; a syntax error
/// ends the count and is reported by urdf-rs's own parse.
fn check_nesting(urdf: &str) -> Result<(), Error> {
    let mut parser = rustyxml::Parser::new();
    parser.feed_str(urdf);
    let mut depth = 0usize;
    for event in parser {
        match event {
            Ok(rustyxml::Event::ElementStart(tag)) => {
                depth += 1;
                if depth > MAX_URDF_DEPTH {
                    return Err(Error::urdf(
                        "document",
                        format!(
                            "nests elements more than {MAX_URDF_DEPTH} deep (MAX_URDF_DEPTH; \
                             <{}> is at depth {depth}, <robot> at 1)",
                            tag.name
                        ),
                    ));
                }
            }
            Ok(rustyxml::Event::ElementEnd(_)) => depth = depth.saturating_sub(1),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(())
}

/// `x > 0`, false for NaN.
fn is_positive(x: f64) -> bool {
    x > 0.0
}

fn link_el(name: &str) -> String {
    format!("link '{name}'")
}

fn joint_el(name: &str) -> String {
    format!("joint '{name}'")
}

fn type_name(t: &urdf_rs::JointType) -> &'static str {
    match t {
        urdf_rs::JointType::Revolute => "revolute",
        urdf_rs::JointType::Continuous => "continuous",
        urdf_rs::JointType::Prismatic => "prismatic",
        urdf_rs::JointType::Fixed => "fixed",
        urdf_rs::JointType::Floating => "floating",
        urdf_rs::JointType::Planar => "planar",
        urdf_rs::JointType::Spherical => "spherical",
    }
}

fn is_fixed(j: &urdf_rs::Joint) -> bool {
    j.joint_type == urdf_rs::JointType::Fixed
}

/// Whether a joint has one degree of freedom that a single value can lock.
fn is_lockable(j: &urdf_rs::Joint) -> bool {
    matches!(
        j.joint_type,
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous | urdf_rs::JointType::Prismatic
    )
}

/// `R = Rz(yaw)·Ry(pitch)·Rx(roll)`.
fn rpy_rotation(rpy: &[f64; 3]) -> UnitQuaternion<f64> {
    let [roll, pitch, yaw] = *rpy;
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll)
}

/// The pose of a URDF `<origin>`, after checking it is finite and within [`MAX_LENGTH`] and
/// [`MAX_ANGLE`].
fn pose(origin: &urdf_rs::Pose, element: &str, what: &str) -> Result<Isometry3<f64>, Error> {
    let (xyz, rpy) = (&origin.xyz.0, &origin.rpy.0);
    if xyz.iter().chain(rpy.iter()).any(|v| !v.is_finite()) {
        return Err(Error::urdf(element, format!("{what} origin xyz {xyz:?} rpy {rpy:?} is not finite")));
    }
    if xyz.iter().any(|v| v.abs() > MAX_LENGTH) {
        return Err(Error::urdf(
            element,
            format!("{what} origin xyz {xyz:?} is beyond ±{MAX_LENGTH:e} m (not a robot's dimension)"),
        ));
    }
    if rpy.iter().any(|v| v.abs() > MAX_ANGLE) {
        return Err(Error::urdf(element, format!("{what} origin rpy {rpy:?} is beyond ±{MAX_ANGLE:e} rad")));
    }
    Ok(Isometry3::from_parts(Translation3::new(xyz[0], xyz[1], xyz[2]), rpy_rotation(rpy)))
}

/// The validated inertia of a link with an `<inertial>`, in the link frame; `None` for a
/// massless frame (mass 0 and an all-zero tensor).
///
/// With `physical`, the tensor of a positive mass must be one a rigid body can have (see
/// [`check_inertia_tensor`]); without (links of the fixed base, which never enter the
/// dynamics), only finiteness and the bounds are checked.
fn link_inertia(link: &urdf_rs::Link, physical: bool) -> Result<Option<Inertia>, Error> {
    let el = link_el(&link.name);
    let inertial = &link.inertial;
    let mass = inertial.mass.value;
    let i = &inertial.inertia;
    let values = [i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz];
    if values.iter().any(|v| !v.is_finite()) {
        return Err(Error::urdf(el, format!("inertia (ixx ixy ixz iyy iyz izz) = {values:?} is not finite")));
    }
    if !mass.is_finite() || mass < 0.0 {
        return Err(Error::urdf(el, format!("mass {mass} must be finite and ≥ 0")));
    }
    if mass > MAX_MASS {
        return Err(Error::urdf(el, format!("mass {mass:e} kg is beyond {MAX_MASS:e} kg (not a robot link)")));
    }
    if values.iter().any(|v| v.abs() > MAX_INERTIA) {
        return Err(Error::urdf(
            el,
            format!("inertia (ixx ixy ixz iyy iyz izz) = {values:?} has an entry beyond {MAX_INERTIA:e} kg·m²"),
        ));
    }
    if mass == 0.0 {
        if values.iter().all(|v| *v == 0.0) {
            return Ok(None);
        }
        return Err(Error::urdf(
            el,
            format!(
                "mass 0 with a non-zero inertia {values:?}: no rigid body has these (a massless frame \
                 has mass 0 and a zero inertia, or no <inertial>)"
            ),
        ));
    }
    let tensor = Matrix3::new(i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz);
    if physical {
        check_inertia_tensor(&tensor, &el)?;
    }
    let origin = pose(&inertial.origin, &el, "inertial")?;
    let r = origin.rotation.to_rotation_matrix();
    let r = r.matrix();
    Ok(Some(Inertia { mass, com: origin.translation.vector, rotational: r * tensor * r.transpose() }))
}

/// Positive semi-definiteness and the triangle inequality on the principal moments, both up to
/// `1e-9·trace`. A zero tensor (a point mass, common in published URDFs) passes.
fn check_inertia_tensor(tensor: &Matrix3<f64>, element: &str) -> Result<(), Error> {
    let Some(eigen) = SymmetricEigen::try_new(*tensor, f64::EPSILON, 10_000) else {
        return Err(Error::urdf(element, "inertia eigen-decomposition did not converge"));
    };
    let mut moments = [eigen.eigenvalues[0], eigen.eigenvalues[1], eigen.eigenvalues[2]];
    moments.sort_by(f64::total_cmp);
    let [l1, l2, l3] = moments;
    let trace = l1.abs() + l2.abs() + l3.abs();
    if l1 < -TRIANGLE_TOLERANCE * trace {
        return Err(Error::urdf(
            element,
            format!("inertia is not positive semi-definite (principal moments {l1:e}, {l2:e}, {l3:e})"),
        ));
    }
    if l1 + l2 < l3 - TRIANGLE_TOLERANCE * trace {
        return Err(Error::urdf(
            element,
            format!(
                "inertia violates the triangle inequality: principal moments {l1:e} + {l2:e} < \
                 {l3:e} (no rigid body has these)"
            ),
        ));
    }
    Ok(())
}

/// A joint's unit axis (finite, non-zero; normalised without overflow).
fn joint_axis(j: &urdf_rs::Joint) -> Result<Unit<Vector3<f64>>, Error> {
    let a = &j.axis.xyz.0;
    let axis = Vector3::new(a[0], a[1], a[2]);
    if axis.iter().any(|v| !v.is_finite()) {
        return Err(Error::urdf(joint_el(&j.name), format!("axis {a:?} is not finite")));
    }
    let largest = axis.amax();
    if largest <= MIN_AXIS_NORM {
        return Err(Error::urdf(joint_el(&j.name), format!("axis {a:?} is zero")));
    }
    Ok(Unit::new_normalize(axis / largest))
}

/// Checks a chain joint's type, axis and limits; returns its unit axis and position limits
/// (±∞ for a continuous joint).
fn check_chain_joint(j: &urdf_rs::Joint, has_limit: bool) -> Result<(Unit<Vector3<f64>>, f64, f64), Error> {
    let el = joint_el(&j.name);
    let continuous = match j.joint_type {
        urdf_rs::JointType::Revolute => false,
        urdf_rs::JointType::Continuous => true,
        urdf_rs::JointType::Prismatic => {
            return Err(Error::urdf(
                el,
                "is prismatic, on the path from the base to the TCP: nsb's chain is revolute; \
                 lock it (locked={name: value}) or choose another base",
            ))
        }
        ref t => {
            return Err(Error::urdf(
                el,
                format!(
                    "is {}: the joints between the base and the TCP must be revolute, continuous \
                     or fixed",
                    type_name(t)
                ),
            ))
        }
    };
    if let Some(m) = &j.mimic {
        return Err(Error::urdf(
            el,
            format!(
                "mimics joint '{}': a chain joint must move independently (nsb has no coupled \
                 joints); lock it, with its leader, or remove the <mimic>",
                m.joint
            ),
        ));
    }
    let axis = joint_axis(j)?;
    let l = &j.limit;
    if !has_limit {
        let what = if continuous { "continuous" } else { "revolute" };
        return Err(Error::urdf(
            el,
            format!("has no <limit> element ({what} chain joints need effort and velocity limits)"),
        ));
    }
    let mut numbers = vec![("velocity", l.velocity), ("effort", l.effort)];
    if !continuous {
        numbers.extend([("lower", l.lower), ("upper", l.upper)]);
    }
    for (what, v) in numbers {
        if !v.is_finite() {
            return Err(Error::urdf(el, format!("limit {what} = {v} is not finite (missing?)")));
        }
    }
    if !continuous && l.lower >= l.upper {
        return Err(Error::urdf(
            el,
            format!("limit lower = {} must be < upper = {} (are lower/upper missing?)", l.lower, l.upper),
        ));
    }
    if !is_positive(l.velocity) {
        return Err(Error::urdf(el, format!("limit velocity = {} must be > 0", l.velocity)));
    }
    if !is_positive(l.effort) {
        return Err(Error::urdf(el, format!("limit effort = {} must be > 0 (missing?)", l.effort)));
    }
    let (lower, upper) = if continuous { (f64::NEG_INFINITY, f64::INFINITY) } else { (l.lower, l.upper) };
    Ok((axis, lower, upper))
}

fn inertial_is_all_zero(i: &urdf_rs::Inertial) -> bool {
    let t = &i.inertia;
    i.mass.value == 0.0
        && [t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz].iter().all(|v| *v == 0.0)
        && i.origin.xyz.0.iter().chain(i.origin.rpy.0.iter()).all(|v| *v == 0.0)
}

fn limit_is_default(l: &urdf_rs::JointLimit) -> bool {
    *l == urdf_rs::JointLimit::default()
}

/// The motion of a locked joint at `value`: a rotation about its axis, or a translation along it.
fn locked_motion(j: &urdf_rs::Joint, value: f64) -> Result<Isometry3<f64>, Error> {
    let axis = joint_axis(j)?;
    Ok(match j.joint_type {
        urdf_rs::JointType::Prismatic => Isometry3::translation(axis.x * value, axis.y * value, axis.z * value),
        _ => Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&axis, value)),
    })
}

/// Checks a locked value given for joint `j` (finite, bounded, inside the URDF limits if any).
fn check_locked_value(j: &urdf_rs::Joint, value: f64, has_limit: bool) -> Result<(), Error> {
    let el = joint_el(&j.name);
    let prismatic = j.joint_type == urdf_rs::JointType::Prismatic;
    let (bound, unit) = if prismatic { (MAX_LENGTH, "m") } else { (MAX_ANGLE, "rad") };
    if !value.is_finite() || value.abs() > bound {
        return Err(Error::urdf(el, format!("locked value {value} must be finite and within ±{bound:e} {unit}")));
    }
    let l = &j.limit;
    let limited = j.joint_type != urdf_rs::JointType::Continuous && has_limit && l.lower < l.upper;
    if limited && !(l.lower..=l.upper).contains(&value) {
        return Err(Error::urdf(
            el,
            format!("locked value {value} {unit} is outside its limits [{}, {}]", l.lower, l.upper),
        ));
    }
    Ok(())
}

/// The path's movable joints for an error message: `name (type), ...`.
fn describe(joints: &[&urdf_rs::Joint]) -> String {
    let names: Vec<String> = joints.iter().map(|j| format!("'{}' ({})", j.name, type_name(&j.joint_type))).collect();
    names.join(", ")
}

fn build(robot: &urdf_rs::Robot, options: &ModelBuilder, presence: &Presence) -> Result<Model, Error> {
    let tcp = options.tcp.as_str();
    // --- Names and tree structure.
    let mut links: HashMap<&str, &urdf_rs::Link> = HashMap::new();
    for link in &robot.links {
        if links.insert(link.name.as_str(), link).is_some() {
            return Err(Error::urdf(link_el(&link.name), "is defined more than once"));
        }
    }
    let mut joints_by_name: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
    // child link -> its parent joint; parent link -> its child joints (document order).
    let mut parent_joint: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
    let mut child_joints: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
    for j in &robot.joints {
        let el = joint_el(&j.name);
        if joints_by_name.insert(j.name.as_str(), j).is_some() {
            return Err(Error::urdf(el, "is defined more than once"));
        }
        for (role, name) in [("parent", &j.parent.link), ("child", &j.child.link)] {
            if !links.contains_key(name.as_str()) {
                return Err(Error::urdf(el, format!("{role} link '{name}' does not exist")));
            }
        }
        if j.parent.link == j.child.link {
            return Err(Error::urdf(el, "connects a link to itself"));
        }
        if let Some(other) = parent_joint.insert(j.child.link.as_str(), j) {
            return Err(Error::urdf(
                link_el(&j.child.link),
                format!("has two parent joints, '{}' and '{}'", other.name, j.name),
            ));
        }
        child_joints.entry(j.parent.link.as_str()).or_default().push(j);
    }
    let roots: Vec<&str> =
        robot.links.iter().map(|l| l.name.as_str()).filter(|l| !parent_joint.contains_key(l)).collect();
    if let [_, second, ..] = roots.as_slice() {
        let names: Vec<String> = roots.iter().map(|r| format!("'{r}'")).collect();
        return Err(Error::urdf(
            link_el(second),
            format!(
                "is a second root: the URDF has {} links without a parent joint ({}); it must be \
                 one tree",
                roots.len(),
                names.join(", ")
            ),
        ));
    }

    // --- The path: walk from the TCP up to the base (or the root).
    if !links.contains_key(tcp) {
        return Err(Error::urdf(link_el(tcp), "TCP link not found in the URDF"));
    }
    if let Some(base) = options.base.as_deref() {
        if !links.contains_key(base) {
            return Err(Error::urdf(link_el(base), "base link not found in the URDF"));
        }
    }
    let mut path: Vec<&urdf_rs::Joint> = Vec::new(); // TCP to base for now
    let mut base = tcp;
    while options.base.as_deref() != Some(base) {
        let Some(j) = parent_joint.get(base) else { break };
        if path.len() > robot.joints.len() {
            return Err(Error::urdf(link_el(base), "is on a kinematic loop"));
        }
        path.push(j);
        base = j.parent.link.as_str();
    }
    if let Some(wanted) = options.base.as_deref() {
        if wanted != base {
            return Err(Error::urdf(
                link_el(wanted),
                format!("is not on the path from the root link '{base}' to the TCP '{tcp}', so it cannot be the base"),
            ));
        }
    }
    path.reverse();

    // Every link must hang off the root (one tree, no loops elsewhere); the base's subtree is
    // what the model is built from.
    if let Some(root) = roots.first() {
        let reached = subtree(&child_joints, root);
        for link in &robot.links {
            if !reached.contains(link.name.as_str()) {
                return Err(Error::urdf(
                    link_el(&link.name),
                    format!("is not connected to the root link '{root}' (a second tree or a kinematic loop)"),
                ));
            }
        }
    } else if let Some(link) = robot.links.first() {
        return Err(Error::urdf(link_el(&link.name), "is on a kinematic loop (the URDF has no root link)"));
    }
    let below_base = subtree(&child_joints, base);

    // --- Locked values given by name.
    let has_limit = |j: &urdf_rs::Joint| presence.limit.contains(j.name.as_str()) || !limit_is_default(&j.limit);
    for (name, value) in &options.locked {
        let Some(j) = joints_by_name.get(name.as_str()) else {
            return Err(Error::urdf(joint_el(name), "is named in locked but is not in the URDF"));
        };
        if is_fixed(j) {
            return Err(Error::urdf(joint_el(name), "is fixed; only movable joints can be locked"));
        }
        if !below_base.contains(j.parent.link.as_str()) {
            return Err(Error::urdf(
                joint_el(name),
                format!("is not below the base '{base}': links above the base are ignored, so it cannot be locked"),
            ));
        }
        if !is_lockable(j) {
            return Err(Error::urdf(
                joint_el(name),
                format!(
                    "is {}: only revolute, continuous and prismatic joints can be locked",
                    type_name(&j.joint_type)
                ),
            ));
        }
        check_locked_value(j, *value, has_limit(j))?;
    }

    // --- Chain joints: the path's movable joints that are not locked by name.
    let path_movable: Vec<&urdf_rs::Joint> = path.iter().copied().filter(|j| !is_fixed(j)).collect();
    let chain: Vec<&urdf_rs::Joint> =
        path_movable.iter().copied().filter(|j| !options.locked.contains_key(j.name.as_str())).collect();
    if chain.len() > DOF {
        let excess = chain.len() - DOF;
        let mut suggest: Vec<&&urdf_rs::Joint> =
            chain.iter().filter(|j| j.joint_type == urdf_rs::JointType::Prismatic).collect();
        suggest.extend(chain.iter().filter(|j| j.joint_type != urdf_rs::JointType::Prismatic));
        let names: Vec<String> = suggest.iter().take(excess).map(|j| format!("'{}'", j.name)).collect();
        return Err(Error::urdf(
            link_el(tcp),
            format!(
                "the path from the base '{base}' to this TCP has {} movable joints not locked: {}; \
                 nsb needs exactly {DOF}: lock {excess} of them with locked={{name: value}} \
                 (e.g. {})",
                chain.len(),
                describe(&chain),
                names.join(", ")
            ),
        ));
    }
    if chain.len() < DOF {
        let locked_on_path: Vec<&urdf_rs::Joint> =
            path_movable.iter().copied().filter(|j| options.locked.contains_key(j.name.as_str())).collect();
        let locked_note = if locked_on_path.is_empty() {
            String::new()
        } else {
            format!(" ({} locked: {})", locked_on_path.len(), describe(&locked_on_path))
        };
        return Err(Error::urdf(
            link_el(tcp),
            format!(
                "the chain from the base '{base}' to this TCP has {} movable joints{locked_note}; \
                 nsb needs exactly {DOF}",
                chain.len()
            ),
        ));
    }
    let mut chain_joints: Vec<(Unit<Vector3<f64>>, f64, f64)> = Vec::with_capacity(DOF);
    for j in &chain {
        chain_joints.push(check_chain_joint(j, has_limit(j))?);
    }
    let chain_index: HashMap<&str, usize> = chain.iter().enumerate().map(|(k, j)| (j.name.as_str(), k)).collect();

    // --- Values of the locked joints below the base: named, mimicking a leader, or 0.
    let mut locked_values: HashMap<&str, f64> = HashMap::new();
    let mut locked_order: Vec<&urdf_rs::Joint> = Vec::new();
    for j in &robot.joints {
        if is_fixed(j) || chain_index.contains_key(j.name.as_str()) || !below_base.contains(j.parent.link.as_str()) {
            continue;
        }
        if !is_lockable(j) {
            return Err(Error::urdf(
                joint_el(&j.name),
                format!(
                    "is a {} joint off the chain from '{base}' to the TCP '{tcp}': nsb can lock only \
                     revolute, continuous and prismatic joints; make it fixed in the URDF",
                    type_name(&j.joint_type)
                ),
            ));
        }
        locked_order.push(j);
    }
    for j in &locked_order {
        let value = mimic_value(j, &joints_by_name, &chain_index, options, 0)?;
        let motion_ok = value.is_finite() && value.abs() <= MAX_LENGTH.max(MAX_ANGLE);
        if !motion_ok {
            return Err(Error::urdf(
                joint_el(&j.name),
                format!("locked value {value} (from its <mimic>) is out of bounds"),
            ));
        }
        locked_values.insert(j.name.as_str(), value);
    }

    // --- Walk the tree from the base, merging fixed and locked links into bodies.
    let mut placements: [Isometry3<f64>; DOF] = [Isometry3::identity(); DOF];
    let mut bodies: [Inertia; DOF] = [Inertia::zero(); DOF];
    let mut tcp_placement: Option<Isometry3<f64>> = None;
    // (link, body it belongs to (None = base), its placement in that body's frame)
    let mut stack: Vec<(&str, Option<usize>, Isometry3<f64>)> = vec![(base, None, Isometry3::identity())];
    while let Some((name, body, in_body)) = stack.pop() {
        let Some(link) = links.get(name) else {
            return Err(Error::urdf(link_el(name), "does not exist"));
        };
        let has_inertial = presence.inertial.contains(name) || !inertial_is_all_zero(&link.inertial);
        if has_inertial {
            if let Some(inertia) = link_inertia(link, body.is_some())? {
                if let Some(b) = body.and_then(|b| bodies.get_mut(b)) {
                    *b = b.combined(&inertia.transformed(&in_body));
                }
            }
        }
        if name == tcp {
            if body != Some(DOF - 1) {
                return Err(Error::urdf(link_el(tcp), "is not moved by the last chain joint"));
            }
            tcp_placement = Some(in_body);
        }
        for j in child_joints.get(name).into_iter().flatten() {
            let el = joint_el(&j.name);
            let origin = pose(&j.origin, &el, "joint")?;
            let child = j.child.link.as_str();
            if is_fixed(j) {
                stack.push((child, body, in_body * origin));
            } else if let Some(&value) = locked_values.get(j.name.as_str()) {
                stack.push((child, body, in_body * origin * locked_motion(j, value)?));
            } else {
                let Some(&k) = chain_index.get(j.name.as_str()) else {
                    return Err(Error::urdf(el, "is movable but neither locked nor on the chain"));
                };
                let expected_parent = k.checked_sub(1);
                if body != expected_parent {
                    return Err(Error::urdf(el, "is not in chain order"));
                }
                if let Some(p) = placements.get_mut(k) {
                    *p = in_body * origin;
                }
                stack.push((child, Some(k), Isometry3::identity()));
            }
        }
    }
    let Some(tcp_placement) = tcp_placement else {
        return Err(Error::urdf(link_el(tcp), "was not reached from the base link"));
    };

    // --- Gravity.
    let gravity = options.gravity.unwrap_or_else(|| Vector3::new(0.0, 0.0, -STANDARD_GRAVITY));
    if gravity.iter().any(|g| !g.is_finite() || g.abs() > MAX_GRAVITY) {
        return Err(Error::urdf(
            "gravity",
            format!(
                "[{}, {}, {}] must be finite, each component within ±{MAX_GRAVITY:e} m/s²",
                gravity.x, gravity.y, gravity.z
            ),
        ));
    }

    // --- Assemble.
    let mut joints: Vec<Joint> = Vec::with_capacity(DOF);
    for (j, (axis, lower, upper)) in chain.iter().zip(chain_joints) {
        let k = joints.len();
        let Some(placement) = placements.get(k) else {
            return Err(Error::urdf(joint_el(&j.name), "internal: chain index out of range"));
        };
        joints.push(Joint {
            name: j.name.clone(),
            link: j.child.link.clone(),
            placement: *placement,
            axis,
            lower,
            upper,
            velocity_limit: j.limit.velocity,
            effort_limit: j.limit.effort,
        });
    }
    let joints: [Joint; DOF] =
        joints.try_into().map_err(|_| Error::urdf(link_el(tcp), "internal: wrong number of chain joints"))?;
    let locked = locked_order
        .iter()
        .map(|j| (j.name.clone(), locked_values.get(j.name.as_str()).copied().unwrap_or(0.0)))
        .collect();
    let model = Model {
        name: robot.name.clone(),
        joints,
        bodies,
        tcp_name: tcp.to_owned(),
        tcp_placement,
        gravity,
        base: base.to_owned(),
        locked,
    };
    check_mass_matrix(&model)?;
    Ok(model)
}

/// The links of the subtree whose top link is `top` (`top` included).
fn subtree<'a>(child_joints: &HashMap<&'a str, Vec<&'a urdf_rs::Joint>>, top: &'a str) -> HashSet<&'a str> {
    let mut reached: HashSet<&str> = HashSet::new();
    let mut stack = vec![top];
    while let Some(l) = stack.pop() {
        if reached.insert(l) {
            for j in child_joints.get(l).into_iter().flatten() {
                stack.push(j.child.link.as_str());
            }
        }
    }
    reached
}

/// The locked value of joint `j`: `multiplier · leader + offset` for a mimic joint (its leader
/// must be locked too), else the value named in `lock`, else 0.
fn mimic_value(
    j: &urdf_rs::Joint,
    joints: &HashMap<&str, &urdf_rs::Joint>,
    chain_index: &HashMap<&str, usize>,
    options: &ModelBuilder,
    depth: usize,
) -> Result<f64, Error> {
    let el = joint_el(&j.name);
    let named = options.locked.get(j.name.as_str()).copied();
    let Some(m) = &j.mimic else { return Ok(named.unwrap_or(0.0)) };
    if depth > joints.len() {
        return Err(Error::urdf(el, "is on a loop of <mimic> joints"));
    }
    let Some(leader) = joints.get(m.joint.as_str()) else {
        return Err(Error::urdf(el, format!("mimics joint '{}', which is not in the URDF", m.joint)));
    };
    if chain_index.contains_key(leader.name.as_str()) {
        return Err(Error::urdf(
            el,
            format!(
                "mimics the chain joint '{}': it would move with the arm, so it cannot be locked; \
                 lock the leader too, or remove the <mimic>",
                leader.name
            ),
        ));
    }
    if is_fixed(leader) {
        return Err(Error::urdf(el, format!("mimics joint '{}', which is fixed", leader.name)));
    }
    let leader_value = mimic_value(leader, joints, chain_index, options, depth + 1)?;
    let value = m.multiplier.unwrap_or(1.0) * leader_value + m.offset.unwrap_or(0.0);
    if let Some(given) = named {
        if (given - value).abs() > 1e-12 * value.abs().max(1.0) {
            return Err(Error::urdf(
                el,
                format!(
                    "is locked at {given}, but it mimics '{}' (locked at {leader_value}), which puts \
                     it at {value}; leave it out of locked or give it that value",
                    leader.name
                ),
            ));
        }
    }
    Ok(value)
}

/// Checks that `M(q)` of a freshly built model has a Cholesky factor at [`SINGULARITY_POSES`]
/// poses; the error names the link of the joint whose pivot vanished.
///
/// The factorisation runs from the tip (`M = Lᵀ D L`, Featherstone's LTDL order), so the first
/// vanishing pivot belongs to the last joint whose subtree has no inertia about its axis.
fn check_mass_matrix(model: &Model) -> Result<(), Error> {
    let mut data = Data::new(model);
    let mut seed: u64 = 0x9E37_79B9_7F4A_7C15;
    for pose_index in 0..SINGULARITY_POSES {
        let q = VecN::from_fn(|i, _| {
            if pose_index == 0 {
                return 0.0;
            }
            // A fixed xorshift sequence: the check is deterministic.
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
            let j = &model.joints[i];
            let (lo, hi) = if j.lower.is_finite() && j.upper.is_finite() {
                (j.lower, j.upper)
            } else {
                (-std::f64::consts::PI, std::f64::consts::PI)
            };
            lo + u * (hi - lo)
        });
        let m = *crate::dynamics::crba(model, &mut data, &q);
        if let Some(k) = vanishing_pivot(&m) {
            let joint = &model.joints[k];
            return Err(Error::urdf(
                link_el(&joint.link),
                format!(
                    "the joint-space inertia is singular at q = {:?}: the body moved by joint '{}' \
                     (this link, the links fixed to it and everything beyond) has no inertia about \
                     its axis; give it an <inertial>",
                    q.as_slice(),
                    joint.name
                ),
            ));
        }
    }
    Ok(())
}

/// The index of the first pivot (from the tip) that vanishes in the `Lᵀ D L` factorisation of
/// `m`, or `None` if `m` is positive definite. A non-finite `m` counts as singular at the tip.
fn vanishing_pivot(m: &MatN) -> Option<usize> {
    if m.iter().any(|v| !v.is_finite()) {
        return Some(DOF - 1);
    }
    let scale = (0..DOF).map(|i| m[(i, i)]).fold(0.0_f64, f64::max);
    let tolerance = SINGULAR_PIVOT * scale;
    let mut a = *m;
    for k in (0..DOF).rev() {
        let pivot = a[(k, k)];
        if pivot.is_nan() || pivot <= tolerance {
            return Some(k);
        }
        for i in 0..k {
            let lik = a[(i, k)] / pivot;
            for j in 0..=i {
                a[(i, j)] -= lik * a[(j, k)];
                a[(j, i)] = a[(i, j)];
            }
        }
    }
    None
}

/// Which top-level `<link>`s have an `<inertial>` child and which top-level `<joint>`s have a
/// `<limit>` child. urdf-rs fills a missing `<inertial>` or `<limit>` with zeros, which would
/// make "no inertial" (a massless frame) indistinguishable from "mass 0" (an error).
#[derive(Debug, Default)]
struct Presence {
    inertial: HashSet<String>,
    limit: HashSet<String>,
}

/// A minimal scan of an XML document (already accepted by urdf-rs) for [`Presence`]. It skips
/// comments, CDATA, processing instructions and declarations, and honours quoted attribute values.
fn scan_presence(text: &str) -> Presence {
    let mut out = Presence::default();
    // Open elements: (element name, its `name` attribute).
    let mut open: Vec<(&str, Option<String>)> = Vec::new();
    let mut rest = text;
    while let Some(start) = rest.find('<') {
        let Some(from) = rest.get(start..) else { break };
        rest = from;
        let skips = [("<!--", "-->"), ("<![CDATA[", "]]>"), ("<?", "?>"), ("<!", ">")];
        if let Some(after) = skips.iter().find_map(|(open_s, close_s)| {
            rest.strip_prefix(open_s).map(|r| r.find(close_s).and_then(|e| r.get(e + close_s.len()..)))
        }) {
            match after {
                Some(r) => {
                    rest = r;
                    continue;
                }
                None => break,
            }
        }
        let Some(inner) = rest.get(1..) else { break };
        let Some(end) = tag_end(inner) else { break };
        let (Some(tag), Some(after)) = (inner.get(..end), inner.get(end + 1..)) else { break };
        rest = after;
        if tag.starts_with('/') {
            open.pop();
            continue;
        }
        let self_closing = tag.ends_with('/');
        let tag = tag.strip_suffix('/').unwrap_or(tag);
        let split = tag.find(char::is_whitespace).unwrap_or(tag.len());
        let (element, attrs) = (tag.get(..split).unwrap_or(""), tag.get(split..).unwrap_or(""));
        if let [_, (parent, Some(parent_name))] = open.as_slice() {
            match (*parent, element) {
                ("link", "inertial") => {
                    out.inertial.insert(parent_name.clone());
                }
                ("joint", "limit") => {
                    out.limit.insert(parent_name.clone());
                }
                _ => {}
            }
        }
        if !self_closing {
            open.push((element, attribute(attrs, "name")));
        }
    }
    out
}

/// Index of the `>` closing a tag, outside quoted attribute values.
fn tag_end(s: &str) -> Option<usize> {
    let mut quote: Option<char> = None;
    for (i, c) in s.char_indices() {
        match (quote, c) {
            (None, '>') => return Some(i),
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            _ => {}
        }
    }
    None
}

/// The value of attribute `key` in the attribute text of a tag, with the five predefined
/// entities decoded.
fn attribute(mut s: &str, key: &str) -> Option<String> {
    loop {
        let eq = s.find('=')?;
        let name = s.get(..eq)?.trim();
        let after = s.get(eq + 1..)?.trim_start();
        let quote = after.chars().next().filter(|c| *c == '"' || *c == '\'')?;
        let value_and_rest = after.get(1..)?;
        let close = value_and_rest.find(quote)?;
        let value = value_and_rest.get(..close)?;
        if name == key {
            return Some(
                value
                    .replace("&lt;", "<")
                    .replace("&gt;", ">")
                    .replace("&quot;", "\"")
                    .replace("&apos;", "'")
                    .replace("&amp;", "&"),
            );
        }
        s = value_and_rest.get(close + 1..)?;
    }
}
