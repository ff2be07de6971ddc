//! URDF loading and validation (feature `urdf`, spec §1 and §7).
//!
//! [`model_from_urdf_str`] parses a URDF with `urdf-rs`, picks the kinematic chain from the root
//! link to a named TCP link, and reduces the tree to the [`Model`] of [`DOF`] revolute joints:
//!
//! - **Fixed joints are merged.** Placements of fixed joints between two movable joints are folded
//!   into the next movable joint's [`Joint::placement`] (or into [`Model::tcp_placement`] after
//!   the last one). The inertia of every link rigidly attached to a moving link — anywhere in the
//!   tree: on the chain, on side branches such as fixed fingers, or beyond the TCP — is added
//!   (parallel-axis theorem) to the body of its nearest movable ancestor joint. The root link and
//!   the links fixed to it are the fixed base; their inertia is validated but otherwise unused.
//! - **Massless frames.** A link without an `<inertial>` element is a pure frame with no mass. A
//!   link *with* an `<inertial>` must have mass > 0: write a frame as a bare `<link name="..."/>`,
//!   not as mass 0. (urdf-rs reports a missing `<inertial>` as an all-zero one, so presence is
//!   read from the document itself; an `<inertial>` whose every value is 0 but which the scan did
//!   not see is taken as absent.)
//! - **No locking.** Every movable joint must be one of the [`DOF`] chain joints: a movable joint
//!   off the root→TCP chain (e.g. a prismatic finger) is an error naming it; nsb does not freeze
//!   joints silently. Make such joints `fixed` in the URDF instead.
//! - **Revolute only.** Chain joints must be `revolute` with a `<limit>`. `continuous` joints are
//!   rejected (they have no position limits), as are prismatic, floating and planar ones.
//!
//! Validation (urdf-rs checks almost none of this): every number used is finite; every
//! `<inertial>` mass is positive; inertia tensors (symmetric by construction) are positive
//! definite and their principal moments satisfy the triangle inequality `λ1 + λ2 ≥ λ3` up to
//! `1e-9·trace`; chain joint axes are non-zero (they are normalised); limits are present with
//! `lower < upper`, `velocity > 0` and `effort > 0`; names of links and joints are unique, every
//! joint connects existing links, each link has at most one parent joint, and all links form one
//! tree; the TCP link exists; the chain has exactly [`DOF`] revolute joints; every moving body
//! ends up with mass > 0. Inertias of the fixed base are validated like the others.
//!
//! Every failure is an [`Error::Urdf`] whose `element` is `link '<name>'` or `joint '<name>'`
//! (or `document` when the text is empty or not a parsable URDF). Loading never panics.
//!
//! Conventions: a URDF `origin` is the translation `xyz` and the rotation
//! `R = Rz(yaw)·Ry(pitch)·Rx(roll)` (fixed axes X, Y, Z); a joint's frame is its child link's
//! frame; an inertial's `rpy` rotates the tensor into the link frame, `I_link = R I Rᵀ`, with the
//! centre of mass at `xyz`. Gravity is `[0, 0, -STANDARD_GRAVITY]`.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use nalgebra::{Isometry3, Matrix3, SymmetricEigen, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::Error;
use crate::model::{Inertia, Joint, Model, DOF, STANDARD_GRAVITY};

/// The TCP frame of the bundled Panda (`assets/panda/panda.urdf`): `panda_hand` + 0.1034 m
/// along its z axis, between the fingertips.
pub const PANDA_TCP: &str = "panda_hand_tcp";

/// Relative tolerance (times the trace) of the inertia triangle-inequality check.
const TRIANGLE_TOLERANCE: f64 = 1e-9;

/// A joint axis with a norm at or below this is rejected as zero.
const MIN_AXIS_NORM: f64 = 1e-12;

/// Loads a model from URDF text, taking the chain from the root link to the link named `tcp`.
///
/// See the [module documentation](self) for what is merged and validated. Errors name the
/// offending link or joint.
pub fn model_from_urdf_str(urdf: &str, tcp: &str) -> Result<Model, Error> {
    if urdf.trim().is_empty() {
        return Err(Error::urdf("document", "is empty"));
    }
    check_root_element(urdf)?;
    let robot =
        urdf_rs::read_from_string(urdf).map_err(|e| Error::urdf("document", format!("is not a valid URDF: {e}")))?;
    let presence = scan_presence(urdf);
    build(&robot, tcp, &presence)
}

/// Loads a model from a URDF file, taking the chain from the root link to the link named `tcp`.
///
/// An unreadable file (or one that is not UTF-8) is an `Error::Urdf` with element `document`.
pub fn model_from_urdf_file(path: impl AsRef<Path>, tcp: &str) -> Result<Model, Error> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::urdf("document", format!("cannot read {}: {e}", path.display())))?;
    model_from_urdf_str(&text, tcp)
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
            rest.find('>').map(|i| i + 1)
        } else {
            break;
        };
        match skip {
            Some(i) => rest = rest[i..].trim_start(),
            None => return Err(Error::urdf("document", "is not a valid URDF: unterminated XML declaration or comment")),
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

/// `R = Rz(yaw)·Ry(pitch)·Rx(roll)`.
fn rpy_rotation(rpy: &[f64; 3]) -> UnitQuaternion<f64> {
    let [roll, pitch, yaw] = *rpy;
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll)
}

/// The pose of a URDF `<origin>`, after checking it is finite.
fn pose(origin: &urdf_rs::Pose, element: &str, what: &str) -> Result<Isometry3<f64>, Error> {
    let (xyz, rpy) = (&origin.xyz.0, &origin.rpy.0);
    if xyz.iter().chain(rpy.iter()).any(|v| !v.is_finite()) {
        return Err(Error::urdf(element, format!("{what} origin xyz {xyz:?} rpy {rpy:?} is not finite")));
    }
    Ok(Isometry3::from_parts(Translation3::new(xyz[0], xyz[1], xyz[2]), rpy_rotation(rpy)))
}

/// The validated inertia of a link with an `<inertial>`, in the link frame.
fn link_inertia(link: &urdf_rs::Link) -> Result<Inertia, Error> {
    let el = link_el(&link.name);
    let inertial = &link.inertial;
    let mass = inertial.mass.value;
    if !mass.is_finite() || mass <= 0.0 {
        return Err(Error::urdf(
            el,
            format!(
                "mass {mass} must be finite and > 0 (write a massless frame as a link without \
                 <inertial>)"
            ),
        ));
    }
    let i = &inertial.inertia;
    let values = [i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz];
    if values.iter().any(|v| !v.is_finite()) {
        return Err(Error::urdf(el, format!("inertia (ixx ixy ixz iyy iyz izz) = {values:?} is not finite")));
    }
    let tensor = Matrix3::new(i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz);
    check_inertia_tensor(&tensor, &el)?;
    let origin = pose(&inertial.origin, &el, "inertial")?;
    let r = origin.rotation.to_rotation_matrix();
    let r = r.matrix();
    Ok(Inertia { mass, com: origin.translation.vector, rotational: r * tensor * r.transpose() })
}

/// Positive definiteness and the triangle inequality on the principal moments.
fn check_inertia_tensor(tensor: &Matrix3<f64>, element: &str) -> Result<(), Error> {
    let Some(eigen) = SymmetricEigen::try_new(*tensor, f64::EPSILON, 10_000) else {
        return Err(Error::urdf(element, "inertia eigen-decomposition did not converge"));
    };
    let mut moments = [eigen.eigenvalues[0], eigen.eigenvalues[1], eigen.eigenvalues[2]];
    moments.sort_by(f64::total_cmp);
    let [l1, l2, l3] = moments;
    if !is_positive(l1) {
        return Err(Error::urdf(
            element,
            format!("inertia is not positive definite (principal moments {l1:e}, {l2:e}, {l3:e})"),
        ));
    }
    let trace = l1 + l2 + l3;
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

/// Checks a chain joint's type, axis and limits; returns its unit axis.
fn check_chain_joint(j: &urdf_rs::Joint, has_limit: bool) -> Result<Unit<Vector3<f64>>, Error> {
    let el = joint_el(&j.name);
    match j.joint_type {
        urdf_rs::JointType::Revolute => {}
        urdf_rs::JointType::Continuous => {
            return Err(Error::urdf(
                el,
                "is continuous: continuous joints have no position limits; nsb needs revolute \
                 joints with <limit lower upper>",
            ))
        }
        ref t => {
            return Err(Error::urdf(
                el,
                format!("is {}: the joints between the root and the TCP must be revolute or fixed", type_name(t)),
            ))
        }
    }
    let a = &j.axis.xyz.0;
    let axis = Vector3::new(a[0], a[1], a[2]);
    if axis.iter().any(|v| !v.is_finite()) {
        return Err(Error::urdf(el, format!("axis {a:?} is not finite")));
    }
    let Some(axis) = Unit::try_new(axis, MIN_AXIS_NORM) else {
        return Err(Error::urdf(el, format!("axis {a:?} is zero")));
    };
    let l = &j.limit;
    if !has_limit {
        return Err(Error::urdf(el, "has no <limit> element (revolute joints need limits)"));
    }
    let numbers = [("lower", l.lower), ("upper", l.upper), ("velocity", l.velocity), ("effort", l.effort)];
    for (what, v) in numbers {
        if !v.is_finite() {
            return Err(Error::urdf(el, format!("limit {what} = {v} is not finite (missing?)")));
        }
    }
    if l.lower >= l.upper {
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
    Ok(axis)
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

fn build(robot: &urdf_rs::Robot, tcp: &str, presence: &Presence) -> Result<Model, Error> {
    // --- Names and tree structure.
    let mut links: HashMap<&str, &urdf_rs::Link> = HashMap::new();
    for link in &robot.links {
        if links.insert(link.name.as_str(), link).is_some() {
            return Err(Error::urdf(link_el(&link.name), "is defined more than once"));
        }
    }
    let mut joint_names: HashSet<&str> = HashSet::new();
    // child link -> its parent joint; parent link -> its child joints (document order).
    let mut parent_joint: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
    let mut child_joints: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
    for j in &robot.joints {
        let el = joint_el(&j.name);
        if !joint_names.insert(j.name.as_str()) {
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

    // --- The chain: walk from the TCP up to the root.
    if !links.contains_key(tcp) {
        return Err(Error::urdf(link_el(tcp), "TCP link not found in the URDF"));
    }
    let mut chain: Vec<&urdf_rs::Joint> = Vec::new(); // TCP to root for now
    let mut root = tcp;
    while let Some(j) = parent_joint.get(root) {
        if chain.len() > robot.joints.len() {
            return Err(Error::urdf(link_el(root), "is on a kinematic loop"));
        }
        chain.push(j);
        root = j.parent.link.as_str();
    }
    chain.reverse();

    // Every link must hang off that root (one tree, no loops elsewhere).
    let mut reached: HashSet<&str> = HashSet::new();
    let mut stack = vec![root];
    while let Some(l) = stack.pop() {
        if reached.insert(l) {
            for j in child_joints.get(l).into_iter().flatten() {
                stack.push(j.child.link.as_str());
            }
        }
    }
    for link in &robot.links {
        if !reached.contains(link.name.as_str()) {
            return Err(Error::urdf(
                link_el(&link.name),
                format!("is not connected to the root link '{root}' (a second tree or a kinematic loop)"),
            ));
        }
    }

    // --- Chain joints: types, count, axes and limits.
    let movable: Vec<&urdf_rs::Joint> = chain.iter().copied().filter(|j| !is_fixed(j)).collect();
    for j in &movable {
        if j.joint_type != urdf_rs::JointType::Revolute {
            check_chain_joint(j, true)?; // reports the type
        }
    }
    if movable.len() != DOF {
        return Err(Error::urdf(
            link_el(tcp),
            format!(
                "the chain from the root link '{root}' to this TCP has {} revolute joints; nsb \
                 needs exactly {DOF}",
                movable.len()
            ),
        ));
    }
    let mut axes: Vec<Unit<Vector3<f64>>> = Vec::with_capacity(DOF);
    for j in &movable {
        let has_limit = presence.limit.contains(j.name.as_str()) || !limit_is_default(&j.limit);
        axes.push(check_chain_joint(j, has_limit)?);
    }
    let chain_index: HashMap<&str, usize> = movable.iter().enumerate().map(|(k, j)| (j.name.as_str(), k)).collect();
    for j in &robot.joints {
        if !is_fixed(j) && !chain_index.contains_key(j.name.as_str()) {
            return Err(Error::urdf(
                joint_el(&j.name),
                format!(
                    "is a movable ({}) joint off the chain from '{root}' to the TCP '{tcp}'; nsb \
                     does not lock joints, make it fixed in the URDF",
                    type_name(&j.joint_type)
                ),
            ));
        }
    }

    // --- Walk the tree from the root, merging fixed links into bodies.
    let mut placements: [Isometry3<f64>; DOF] = [Isometry3::identity(); DOF];
    let mut bodies: [Inertia; DOF] = [Inertia::zero(); DOF];
    let mut tcp_placement: Option<Isometry3<f64>> = None;
    // (link, body it belongs to (None = base), its placement in that body's frame)
    let mut stack: Vec<(&str, Option<usize>, Isometry3<f64>)> = vec![(root, None, Isometry3::identity())];
    while let Some((name, body, in_body)) = stack.pop() {
        let Some(link) = links.get(name) else {
            return Err(Error::urdf(link_el(name), "does not exist"));
        };
        let has_inertial = presence.inertial.contains(name) || !inertial_is_all_zero(&link.inertial);
        if has_inertial {
            let inertia = link_inertia(link)?;
            if let Some(b) = body.and_then(|b| bodies.get_mut(b)) {
                *b = b.combined(&inertia.transformed(&in_body));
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
            } else {
                let Some(&k) = chain_index.get(j.name.as_str()) else {
                    return Err(Error::urdf(el, "is movable but not on the chain"));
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
        return Err(Error::urdf(link_el(tcp), "was not reached from the root link"));
    };

    // --- Assemble.
    let mut joints: Vec<Joint> = Vec::with_capacity(DOF);
    for (k, (j, axis)) in movable.iter().zip(axes).enumerate() {
        let (Some(body), Some(placement)) = (bodies.get(k), placements.get(k)) else {
            return Err(Error::urdf(joint_el(&j.name), "internal: chain index out of range"));
        };
        if !is_positive(body.mass) || !body.mass.is_finite() {
            return Err(Error::urdf(
                link_el(&j.child.link),
                format!(
                    "the body moved by joint '{}' (this link and the links fixed to it) has no \
                     mass: give it an <inertial>",
                    j.name
                ),
            ));
        }
        joints.push(Joint {
            name: j.name.clone(),
            link: j.child.link.clone(),
            placement: *placement,
            axis,
            lower: j.limit.lower,
            upper: j.limit.upper,
            velocity_limit: j.limit.velocity,
            effort_limit: j.limit.effort,
        });
    }
    let joints: [Joint; DOF] =
        joints.try_into().map_err(|_| Error::urdf(link_el(tcp), "internal: wrong number of chain joints"))?;
    Ok(Model {
        name: robot.name.clone(),
        joints,
        bodies,
        tcp_name: tcp.to_owned(),
        tcp_placement,
        gravity: Vector3::new(0.0, 0.0, -STANDARD_GRAVITY),
    })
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
