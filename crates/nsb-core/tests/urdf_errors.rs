//! URDF loading: the bundled Panda and a second arm load; every validation rule rejects a
//! malformed file with an error naming the offending link or joint.
#![cfg(feature = "urdf")]

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use nsb_core::urdf::{
    model_from_urdf_file, model_from_urdf_str, ModelBuilder, MAX_ANGLE, MAX_INERTIA, MAX_LENGTH, MAX_MASS, PANDA_TCP,
};
use nsb_core::{Error, Model};

const PANDA: &str = include_str!("../../../assets/panda/panda.urdf");
const XARM7: &str = include_str!("data/xarm7.urdf");

fn panda() -> Model {
    model_from_urdf_str(PANDA, PANDA_TCP).expect("the bundled Panda loads")
}

/// Replaces the first `from` after the first `anchor` (which must exist) with `to`.
fn edit_after(text: &str, anchor: &str, from: &str, to: &str) -> String {
    let a = text.find(anchor).unwrap_or_else(|| panic!("anchor {anchor:?} not found"));
    let (head, tail) = text.split_at(a);
    assert!(tail.contains(from), "{from:?} not found after {anchor:?}");
    format!("{head}{}", tail.replacen(from, to, 1))
}

/// Replaces the unique occurrence of `from`.
fn edit(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "{from:?} is not unique");
    text.replacen(from, to, 1)
}

/// Asserts that loading fails with `Error::Urdf` naming `element`, and returns the reason.
fn expect_err(urdf: &str, tcp: &str, element: &str) -> String {
    match model_from_urdf_str(urdf, tcp) {
        Ok(_) => panic!("expected an error naming {element}, but the URDF loaded"),
        Err(err @ Error::Urdf { .. }) => {
            let text = err.to_string();
            let Error::Urdf { element: got, reason } = err else { unreachable!() };
            assert_eq!(got, element, "wrong element; reason: {reason}");
            assert!(text.contains(element), "message {text:?} does not name {element}");
            reason
        }
        Err(other) => panic!("expected Error::Urdf, got {other:?}"),
    }
}

/// Sum of `<mass value=...>` in a URDF text, except the links named in `skip`.
fn masses_in(text: &str, skip: &[&str]) -> f64 {
    let mut total = 0.0;
    for block in text.split("<link name=\"").skip(1) {
        let name = block.split('"').next().unwrap();
        let body = block.split("</link>").next().unwrap();
        if skip.contains(&name) || body.starts_with(&format!("{name}\"/>")) {
            continue;
        }
        if let Some(m) = body.split("<mass value=\"").nth(1) {
            total += m.split('"').next().unwrap().parse::<f64>().unwrap();
        }
    }
    total
}

fn origin(x: f64, y: f64, z: f64, roll: f64, pitch: f64, yaw: f64) -> Isometry3<f64> {
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll);
    Isometry3::from_parts(Translation3::new(x, y, z), r)
}

/// TCP placement in the world at q = 0, by composing placements.
fn tcp_at_zero(model: &Model) -> Isometry3<f64> {
    model.joints.iter().fold(Isometry3::identity(), |t, j| t * j.placement) * model.tcp_placement
}

// ---------------------------------------------------------------- models that load

#[test]
fn panda_loads() {
    let m = panda();
    let names: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, (1..=7).map(|i| format!("panda_joint{i}")).collect::<Vec<_>>());
    let links: Vec<&str> = m.joints.iter().map(|j| j.link.as_str()).collect();
    assert_eq!(links, (1..=7).map(|i| format!("panda_link{i}")).collect::<Vec<_>>());
    assert_eq!(m.name, "panda");
    assert_eq!(m.tcp_name, "panda_hand_tcp");
    assert_eq!(m.effort_limits().as_slice(), &[87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]);
    assert_eq!(m.velocity_limits().as_slice(), &[2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]);
    assert_eq!(m.lower_limits()[3], -3.0718);
    assert_eq!(m.upper_limits()[5], 3.7525);
    assert_eq!(m.gravity, Vector3::new(0.0, 0.0, -9.81));
    for j in &m.joints {
        assert_eq!(j.axis.into_inner(), Vector3::z());
    }

    let expected = masses_in(PANDA, &["panda_link0"]);
    assert!((expected - 16.822132).abs() < 1e-12, "{expected}");
    assert!((m.total_mass() - expected).abs() < 1e-12, "{} vs {expected}", m.total_mass());
    // Body 7 = link7 + hand + two fingers (fixed), as MuJoCo's fused body.
    assert!((m.bodies[6].mass - (0.735522 + 0.73 + 2.0 * 0.015)).abs() < 1e-12);
    for (i, b) in m.bodies.iter().enumerate() {
        let eig = b.rotational.symmetric_eigenvalues();
        assert!(eig.min() > 0.0, "body {i}");
        assert!((b.rotational - b.rotational.transpose()).norm() < 1e-15, "body {i}");
    }
}

#[test]
fn panda_forward_kinematics_at_zero() {
    let m = panda();
    let tcp = tcp_at_zero(&m);
    let p = tcp.translation.vector;
    let z = 0.333 + 0.316 + 0.384 - 0.107 - 0.1034;
    assert!((p - Vector3::new(0.088, 0.0, z)).norm() < 1e-12, "{p}");
    assert!((z - 0.8226).abs() < 1e-12);
    // The TCP points down; its x axis is (1, 1, 0)/√2 (as MuJoCo 3.3.7 puts it at q = 0).
    let r = tcp.rotation.to_rotation_matrix();
    assert!((r * Vector3::z() + Vector3::z()).norm() < 1e-12);
    let s = std::f64::consts::FRAC_1_SQRT_2;
    assert!((r * Vector3::x() - Vector3::new(s, s, 0.0)).norm() < 1e-12, "{}", r * Vector3::x());
    // The TCP in link 7's frame: 0.107 + 0.1034 along z, rotated -45° about z.
    let t = m.tcp_placement;
    assert!((t.translation.vector - Vector3::new(0.0, 0.0, 0.2104)).norm() < 1e-15);
    assert!((t.rotation.angle() - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
}

#[test]
fn panda_from_file() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
    assert_eq!(model_from_urdf_file(path, PANDA_TCP).unwrap(), panda());
}

#[test]
fn xarm7_loads() {
    let m = model_from_urdf_str(XARM7, "link_tcp").expect("xArm7 loads");
    let names: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, (1..=7).map(|i| format!("joint{i}")).collect::<Vec<_>>());
    assert_eq!(m.tcp_name, "link_tcp");
    assert_eq!(m.effort_limits().as_slice(), &[50.0, 50.0, 30.0, 30.0, 30.0, 20.0, 20.0]);
    let expected = masses_in(XARM7, &["link_base"]);
    assert!((expected - 10.4315).abs() < 1e-12, "{expected}");
    assert!((m.total_mass() - expected).abs() < 1e-12);
    assert!((m.tcp_placement.translation.vector - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-15);
    // The flange frame loads too, 0.1 m short of the TCP.
    let eef = model_from_urdf_str(XARM7, "link_eef").unwrap();
    assert_eq!(eef.tcp_placement, Isometry3::identity());
}

#[test]
fn fixed_links_beyond_the_tcp_are_merged() {
    // Choosing panda_link8 (the flange) as TCP keeps the hand and fingers in body 7.
    let m = model_from_urdf_str(PANDA, "panda_link8").unwrap();
    assert_eq!(m.bodies, panda().bodies);
    assert!((m.tcp_placement.translation.vector - Vector3::new(0.0, 0.0, 0.107)).norm() < 1e-15);
}

#[test]
fn inertial_rpy_rotates_the_tensor() {
    // The hand's diag(0.001, 0.0025, 0.0017) equals diag(0.0025, 0.001, 0.0017) turned 90° about z,
    // and diag(0.0017, 0.0025, 0.001) turned 90° about y.
    let hand = r#"<origin rpy="0 0 0" xyz="-0.01 0 0.03"/>
      <mass value="0.73"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0025" iyz="0" izz="0.0017"/>"#;
    let yawed = r#"<origin rpy="0 0 1.5707963267948966" xyz="-0.01 0 0.03"/>
      <mass value="0.73"/>
      <inertia ixx="0.0025" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.0017"/>"#;
    let pitched = r#"<origin rpy="0 1.5707963267948966 0" xyz="-0.01 0 0.03"/>
      <mass value="0.73"/>
      <inertia ixx="0.0017" ixy="0" ixz="0" iyy="0.0025" iyz="0" izz="0.001"/>"#;
    let reference = panda().bodies[6];
    for variant in [yawed, pitched] {
        let m = model_from_urdf_str(&edit(PANDA, hand, variant), PANDA_TCP).unwrap();
        let b = m.bodies[6];
        assert!((b.mass - reference.mass).abs() < 1e-15);
        assert!((b.com - reference.com).norm() < 1e-15);
        assert!((b.rotational - reference.rotational).norm() < 1e-15, "{}", b.rotational);
    }
}

#[test]
fn merged_body_matches_hand_computation() {
    // Body 7 by hand: link7 + hand (at 0.107 along z, yaw -45°) + fingers (0.0584 further).
    let m = panda();
    let diag = |a: f64, b: f64, c: f64| Matrix3::from_diagonal(&Vector3::new(a, b, c));
    let link7 = nsb_core::model::Inertia {
        mass: 0.735522,
        com: Vector3::new(1.0517e-02, -4.252e-03, 6.1597e-02),
        rotational: Matrix3::new(
            0.012516, -0.000428, -0.001196, -0.000428, 0.010027, -0.000741, -0.001196, -0.000741, 0.004815,
        ),
    };
    let hand_frame = origin(0.0, 0.0, 0.107, 0.0, 0.0, -std::f64::consts::FRAC_PI_4);
    let hand = nsb_core::model::Inertia {
        mass: 0.73,
        com: Vector3::new(-0.01, 0.0, 0.03),
        rotational: diag(0.001, 0.0025, 0.0017),
    };
    let finger =
        nsb_core::model::Inertia { mass: 0.015, com: Vector3::zeros(), rotational: diag(2.375e-6, 2.375e-6, 7.5e-7) };
    let finger_frame = hand_frame * origin(0.0, 0.0, 0.0584, 0.0, 0.0, 0.0);
    let expected = link7
        .combined(&hand.transformed(&hand_frame))
        .combined(&finger.transformed(&finger_frame))
        .combined(&finger.transformed(&finger_frame));
    let b = m.bodies[6];
    assert!((b.mass - expected.mass).abs() < 1e-12);
    assert!((b.com - expected.com).norm() < 1e-12);
    assert!((b.rotational - expected.rotational).norm() < 1e-12);
}

#[test]
fn merged_body_matches_mujoco() {
    // Reference: MuJoCo 3.3.7 with fusestatic="false" (link7, hand and fingers as separate
    // bodies), combined by hand in link 7's frame. (MuJoCo 3.3.7's default fusestatic merges the
    // rotated hand wrongly, google-deepmind/mujoco#2982, so it is not the reference.)
    let b = panda().bodies[6];
    let com = Vector3::new(0.00172087, 0.00136035, 0.10048528);
    let rotational = Matrix3::new(
        0.01652985,
        0.00039489,
        -0.0007067,
        0.00039489,
        0.01410725,
        -0.00105111,
        -0.0007067,
        -0.00105111,
        0.00667696,
    );
    assert!((b.com - com).norm() < 1e-8, "{}", b.com);
    assert!((b.rotational - rotational).amax() < 1e-8, "{}", b.rotational);
}

// ---------------------------------------------------------------- one test per rule

#[test]
fn negative_mass() {
    let bad = edit(PANDA, r#"<mass value="3.228604"/>"#, r#"<mass value="-1"/>"#);
    let reason = expect_err(&bad, PANDA_TCP, "link 'panda_link3'");
    assert!(reason.contains("mass"), "{reason}");
}

#[test]
fn zero_mass_inertial_is_a_frame() {
    // As published URDFs write frames (example-robot-data's Panda has this panda_link8).
    let frame = edit(
        PANDA,
        r#"<link name="panda_link8"/>"#,
        r#"<link name="panda_link8"><inertial><mass value="0"/><origin rpy="0 0 0" xyz="0 0 0"/>
           <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>"#,
    );
    assert_eq!(model_from_urdf_str(&frame, PANDA_TCP).unwrap(), panda());
    // Mass 0 with an inertia is no rigid body.
    let bad = edit(
        PANDA,
        r#"<link name="panda_link8"/>"#,
        r#"<link name="panda_link8"><inertial><mass value="0"/><origin rpy="0 0 0" xyz="0 0 0"/>
           <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>"#,
    );
    let reason = expect_err(&bad, PANDA_TCP, "link 'panda_link8'");
    assert!(reason.contains("mass 0"), "{reason}");
}

#[test]
fn non_positive_definite_inertia() {
    let bad = edit(
        PANDA,
        r#"ixx="0.025853" ixy="0.007796" ixz="-0.001332" iyy="0.019552" iyz="0.008641" izz="0.028323""#,
        r#"ixx="0.01" ixy="0.02" ixz="0" iyy="0.01" iyz="0" izz="0.01""#,
    );
    let reason = expect_err(&bad, PANDA_TCP, "link 'panda_link4'");
    assert!(reason.contains("positive semi-definite"), "{reason}");
}

#[test]
fn zero_inertia_with_mass_is_a_point_mass() {
    // Published URDFs (Baxter, TIAGo, Talos) carry point masses; the chain stays regular.
    let point = edit(
        PANDA,
        r#"ixx="0.001964" ixy="0.000109" ixz="-0.001158" iyy="0.004354" iyz="0.000341" izz="0.005433""#,
        r#"ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0""#,
    );
    let m = model_from_urdf_str(&point, PANDA_TCP).unwrap();
    assert_eq!(m.bodies[5].mass, 1.666555);
    assert!(m.bodies[5].rotational.norm() < 1e-30, "{}", m.bodies[5].rotational);
}

#[test]
fn triangle_inequality_violated_but_positive_definite() {
    let bad = edit(
        PANDA,
        r#"ixx="0.035549" ixy="-0.002117" ixz="-0.004037" iyy="0.029474" iyz="0.000229" izz="0.008627""#,
        r#"ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.03""#,
    );
    let reason = expect_err(&bad, PANDA_TCP, "link 'panda_link5'");
    assert!(reason.contains("triangle"), "{reason}");
}

#[test]
fn nan_in_inertial_origin() {
    let bad = edit(PANDA, r#"xyz="-0.003141 -0.02872 0.003495""#, r#"xyz="-0.003141 NaN 0.003495""#);
    expect_err(&bad, PANDA_TCP, "link 'panda_link2'");
}

#[test]
fn nan_in_mass_and_inertia() {
    let bad = edit(PANDA, r#"<mass value="1.225946"/>"#, r#"<mass value="NaN"/>"#);
    expect_err(&bad, PANDA_TCP, "link 'panda_link5'");
    let bad = edit(PANDA, r#"izz="0.004815""#, r#"izz="inf""#);
    expect_err(&bad, PANDA_TCP, "link 'panda_link7'");
}

#[test]
fn nan_in_joint_origin() {
    let bad = edit(PANDA, r#"xyz="0 -0.316 0""#, r#"xyz="0 nan 0""#);
    expect_err(&bad, PANDA_TCP, "joint 'panda_joint3'");
    // Fixed joints' origins are checked too.
    let bad = edit(PANDA, r#"xyz="0 0 0.1034""#, r#"xyz="0 0 inf""#);
    expect_err(&bad, PANDA_TCP, "joint 'panda_hand_tcp_joint'");
}

#[test]
fn zero_axis() {
    let bad = edit_after(PANDA, r#"name="panda_joint5""#, r#"<axis xyz="0 0 1"/>"#, r#"<axis xyz="0 0 0"/>"#);
    let reason = expect_err(&bad, PANDA_TCP, "joint 'panda_joint5'");
    assert!(reason.contains("axis"), "{reason}");
}

#[test]
fn axis_is_normalised() {
    let scaled = edit_after(PANDA, r#"name="panda_joint5""#, r#"<axis xyz="0 0 1"/>"#, r#"<axis xyz="0 0 2"/>"#);
    let m = model_from_urdf_str(&scaled, PANDA_TCP).unwrap();
    assert_eq!(m.joints[4].axis.into_inner(), Vector3::z());
}

#[test]
fn missing_limit() {
    let bad = edit(PANDA, r#"<limit effort="87.0" lower="-1.7628" upper="1.7628" velocity="2.175"/>"#, "");
    let reason = expect_err(&bad, PANDA_TCP, "joint 'panda_joint2'");
    assert!(reason.contains("<limit>"), "{reason}");
}

#[test]
fn missing_lower_and_upper() {
    let bad = edit(
        PANDA,
        r#"<limit effort="87.0" lower="-1.7628" upper="1.7628" velocity="2.175"/>"#,
        r#"<limit effort="87.0" velocity="2.175"/>"#,
    );
    expect_err(&bad, PANDA_TCP, "joint 'panda_joint2'");
}

#[test]
fn lower_above_upper() {
    let bad = edit(PANDA, r#"lower="-3.0718" upper="-0.0698""#, r#"lower="-0.0698" upper="-3.0718""#);
    let reason = expect_err(&bad, PANDA_TCP, "joint 'panda_joint4'");
    assert!(reason.contains("lower"), "{reason}");
}

#[test]
fn non_positive_velocity_and_effort() {
    let bad = edit(
        PANDA,
        r#"<limit effort="12.0" lower="-0.0175" upper="3.7525" velocity="2.61"/>"#,
        r#"<limit effort="12.0" lower="-0.0175" upper="3.7525" velocity="0"/>"#,
    );
    expect_err(&bad, PANDA_TCP, "joint 'panda_joint6'");
    let bad = edit(
        PANDA,
        r#"<limit effort="12.0" lower="-0.0175" upper="3.7525" velocity="2.61"/>"#,
        r#"<limit effort="0" lower="-0.0175" upper="3.7525" velocity="2.61"/>"#,
    );
    expect_err(&bad, PANDA_TCP, "joint 'panda_joint6'");
}

#[test]
fn missing_tcp() {
    let reason = expect_err(PANDA, "panda_tool", "link 'panda_tool'");
    assert!(reason.contains("TCP"), "{reason}");
}

#[test]
fn chain_of_six_joints() {
    let reason = expect_err(PANDA, "panda_link6", "link 'panda_link6'");
    assert!(reason.contains("6 movable joints"), "{reason}");
    // The base is not a TCP either.
    expect_err(PANDA, "panda_link0", "link 'panda_link0'");
}

#[test]
fn prismatic_joint_in_chain() {
    let bad = edit(
        PANDA,
        r#"<joint name="panda_joint3" type="revolute">"#,
        r#"<joint name="panda_joint3" type="prismatic">"#,
    );
    let reason = expect_err(&bad, PANDA_TCP, "joint 'panda_joint3'");
    assert!(reason.contains("prismatic"), "{reason}");
}

#[test]
fn continuous_joint_in_chain() {
    // No position limits (±∞, whatever <limit lower upper> says); the same dynamics.
    let continuous = edit(
        PANDA,
        r#"<joint name="panda_joint1" type="revolute">"#,
        r#"<joint name="panda_joint1" type="continuous">"#,
    );
    let m = model_from_urdf_str(&continuous, PANDA_TCP).unwrap();
    assert_eq!((m.joints[0].lower, m.joints[0].upper), (f64::NEG_INFINITY, f64::INFINITY));
    assert_eq!((m.joints[0].effort_limit, m.joints[0].velocity_limit), (87.0, 2.175));
    assert_eq!(m.bodies, panda().bodies);
    assert_eq!(m.joints[1..], panda().joints[1..]);
    // A continuous chain joint still needs its effort and velocity limits.
    let bare = edit(
        &continuous,
        r#"<limit effort="87.0" lower="-2.8973" upper="2.8973" velocity="2.175"/>
  </joint>
  <link name="panda_link1">"#,
        r#"</joint>
  <link name="panda_link1">"#,
    );
    let reason = expect_err(&bare, PANDA_TCP, "joint 'panda_joint1'");
    assert!(reason.contains("continuous"), "{reason}");
}

/// The bundled Panda with the upstream prismatic fingers (finger 2 mimics finger 1).
fn panda_with_fingers() -> String {
    let one = edit(
        PANDA,
        r#"<joint name="panda_finger_joint1" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 0.0584"/>"#,
        r#"<joint name="panda_finger_joint1" type="prismatic">
    <origin rpy="0 0 0" xyz="0 0 0.0584"/>
    <axis xyz="0 1 0"/>
    <limit effort="100" lower="0.0" upper="0.04" velocity="0.2"/>"#,
    );
    edit(
        &one,
        r#"<joint name="panda_finger_joint2" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 0.0584"/>"#,
        r#"<joint name="panda_finger_joint2" type="prismatic">
    <origin rpy="0 0 0" xyz="0 0 0.0584"/>
    <axis xyz="0 -1 0"/>
    <limit effort="100" lower="0.0" upper="0.04" velocity="0.2"/>
    <mimic joint="panda_finger_joint1"/>"#,
    )
}

#[test]
fn movable_joints_off_the_chain_are_locked() {
    let fingers = panda_with_fingers();
    // Not named: locked at 0, where they are the bundled file's fixed fingers.
    let m = model_from_urdf_str(&fingers, PANDA_TCP).unwrap();
    assert_eq!(m.bodies, panda().bodies);
    assert_eq!(m.joints, panda().joints);
    assert_eq!(m.locked, vec![("panda_finger_joint1".to_owned(), 0.0), ("panda_finger_joint2".to_owned(), 0.0)]);
    // Named at 0.04 m: finger 2 follows through its <mimic>; the masses sit where fixed joints
    // 0.04 m out along ±y would put them.
    let open = ModelBuilder::new(PANDA_TCP).lock("panda_finger_joint1", 0.04).build_str(&fingers).unwrap();
    assert_eq!(open.locked[1], ("panda_finger_joint2".to_owned(), 0.04));
    let fixed_open = edit(
        &edit_after(PANDA, r#"name="panda_finger_joint1""#, r#"xyz="0 0 0.0584""#, r#"xyz="0 0.04 0.0584""#),
        r#"<joint name="panda_finger_joint2" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 0.0584"/>"#,
        r#"<joint name="panda_finger_joint2" type="fixed">
    <origin rpy="0 0 0" xyz="0 -0.04 0.0584"/>"#,
    );
    let reference = model_from_urdf_str(&fixed_open, PANDA_TCP).unwrap();
    let (a, b) = (open.bodies[6], reference.bodies[6]);
    assert!((a.com - b.com).norm() < 1e-15 && (a.rotational - b.rotational).norm() < 1e-15);
    assert_ne!(a.rotational, panda().bodies[6].rotational);
    // Naming the mimic joint too is fine with the value its leader gives it, not with another.
    ModelBuilder::new(PANDA_TCP)
        .lock("panda_finger_joint1", 0.04)
        .lock("panda_finger_joint2", 0.04)
        .build_str(&fingers)
        .unwrap();
    let err = ModelBuilder::new(PANDA_TCP)
        .lock("panda_finger_joint1", 0.04)
        .lock("panda_finger_joint2", 0.01)
        .build_str(&fingers)
        .unwrap_err();
    assert!(err.to_string().contains("joint 'panda_finger_joint2'") && err.to_string().contains("mimics"), "{err}");
}

#[test]
fn bad_locked_values_and_names() {
    let fingers = panda_with_fingers();
    let cases: [(&str, f64, &str); 5] = [
        ("no_such_joint", 0.0, "not in the URDF"),
        ("panda_hand_joint", 0.0, "fixed"),
        ("panda_finger_joint1", 0.05, "outside its limits"),
        ("panda_finger_joint1", f64::NAN, "finite"),
        ("panda_finger_joint1", 1e300, "finite"),
    ];
    for (name, value, expected) in cases {
        let err = ModelBuilder::new(PANDA_TCP).lock(name, value).build_str(&fingers).unwrap_err();
        let text = err.to_string();
        assert!(text.contains(&format!("joint '{name}'")) && text.contains(expected), "{name} {value}: {text}");
    }
}

#[test]
fn a_path_longer_than_seven_says_what_to_lock() {
    // The TCP on a finger: eight movable joints on the path.
    let fingers = panda_with_fingers();
    let reason = expect_err(&fingers, "panda_leftfinger", "link 'panda_leftfinger'");
    assert!(reason.contains("8 movable joints"), "{reason}");
    assert!(reason.contains("lock 1 of them"), "{reason}");
    assert!(reason.contains("'panda_finger_joint1' (prismatic)"), "{reason}");
    assert!(reason.contains("e.g. 'panda_finger_joint1'"), "{reason}");
    // Locking it leaves seven; a prismatic joint in the chain itself is refused by name.
    let m = ModelBuilder::new("panda_leftfinger").lock("panda_finger_joint1", 0.02).build_str(&fingers).unwrap();
    assert_eq!(m.joints[6].name, "panda_joint7");
    let err = ModelBuilder::new("panda_leftfinger").lock("panda_joint7", 0.0).build_str(&fingers).unwrap_err();
    assert!(err.to_string().contains("joint 'panda_finger_joint1'") && err.to_string().contains("prismatic"), "{err}");
}

#[test]
fn mimic_on_a_chain_joint_is_refused() {
    // Issue 12 item 14: main dropped the <mimic> and loaded 7 independent joints.
    let bad = edit_after(
        PANDA,
        r#"<joint name="panda_joint2" type="revolute">"#,
        r#"<axis xyz="0 0 1"/>"#,
        r#"<axis xyz="0 0 1"/><mimic joint="panda_joint1" multiplier="0.5"/>"#,
    );
    let reason = expect_err(&bad, PANDA_TCP, "joint 'panda_joint2'");
    assert!(reason.contains("mimics joint 'panda_joint1'"), "{reason}");
    // A locked joint that mimics a chain joint would move with the arm: refused too.
    let follower =
        edit(&panda_with_fingers(), r#"<mimic joint="panda_finger_joint1"/>"#, r#"<mimic joint="panda_joint7"/>"#);
    let reason = expect_err(&follower, PANDA_TCP, "joint 'panda_finger_joint2'");
    assert!(reason.contains("chain joint 'panda_joint7'"), "{reason}");
    let dangling = edit(&panda_with_fingers(), r#"<mimic joint="panda_finger_joint1"/>"#, r#"<mimic joint="nope"/>"#);
    expect_err(&dangling, PANDA_TCP, "joint 'panda_finger_joint2'");
}

#[test]
fn absurd_finite_numbers_are_refused() {
    // Issue 12 item 13: these loaded on main and gave an all-NaN mass matrix.
    let far = edit(PANDA, r#"xyz="0 -0.316 0""#, r#"xyz="0 -1e300 0""#);
    let reason = expect_err(&far, PANDA_TCP, "joint 'panda_joint3'");
    assert!(reason.contains("beyond"), "{reason}");
    let heavy = edit(PANDA, r#"<mass value="3.228604"/>"#, r#"<mass value="1e300"/>"#);
    let reason = expect_err(&heavy, PANDA_TCP, "link 'panda_link3'");
    assert!(reason.contains("beyond"), "{reason}");
    let big_inertia = edit(PANDA, r#"izz="0.004815""#, r#"izz="1e300""#);
    expect_err(&big_inertia, PANDA_TCP, "link 'panda_link7'");
    let far_com = edit(PANDA, r#"xyz="-0.003141 -0.02872 0.003495""#, r#"xyz="-0.003141 -1e300 0.003495""#);
    expect_err(&far_com, PANDA_TCP, "link 'panda_link2'");
    let bad_rpy = edit_after(PANDA, r#"name="panda_joint3""#, r#"rpy="1.5707963267948966 0 0""#, r#"rpy="1e300 0 0""#);
    expect_err(&bad_rpy, PANDA_TCP, "joint 'panda_joint3'");
    // Up to the bounds, the model loads and its mass matrix is finite.
    let at_bound = edit(PANDA, r#"<mass value="3.228604"/>"#, &format!(r#"<mass value="{}"/>"#, MAX_MASS));
    let m = model_from_urdf_str(&at_bound, PANDA_TCP).unwrap();
    let mut data = nsb_core::Data::new(&m);
    let mm = nsb_core::dynamics::crba(&m, &mut data, &nsb_core::model::VecN::zeros());
    assert!(mm.iter().all(|v| v.is_finite()));
    let _ = (MAX_LENGTH, MAX_ANGLE, MAX_INERTIA);
}

/// `text` with the `<inertial>` of link `link` removed.
fn without_inertial(text: &str, link: &str) -> String {
    let start = text.find(&format!(r#"<link name="{link}">"#)).unwrap();
    let a = start + text[start..].find("<inertial>").unwrap();
    let b = a + text[a..].find("</inertial>").unwrap() + "</inertial>".len();
    format!("{}{}", &text[..a], &text[b..])
}

#[test]
fn massless_moving_body() {
    // A massless link6 is fine: link 7 and the hand beyond it keep M regular.
    let m = model_from_urdf_str(&without_inertial(PANDA, "panda_link6"), PANDA_TCP).unwrap();
    assert_eq!(m.bodies[5].mass, 0.0);
    // Nothing with mass beyond joint 7: M is singular, and the error names link 7.
    let mut bare = PANDA.to_owned();
    for link in ["panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger"] {
        bare = without_inertial(&bare, link);
    }
    let reason = expect_err(&bare, PANDA_TCP, "link 'panda_link7'");
    assert!(reason.contains("singular") && reason.contains("panda_joint7"), "{reason}");
    // A point mass on joint 7's axis has no inertia about it either.
    let on_axis = edit(
        &without_inertial(
            &without_inertial(&without_inertial(PANDA, "panda_hand"), "panda_leftfinger"),
            "panda_rightfinger",
        ),
        r#"<origin rpy="0 0 0" xyz="1.0517e-02 -4.252e-03 6.1597e-02"/>
      <mass value="0.735522"/>
      <inertia ixx="0.012516" ixy="-0.000428" ixz="-0.001196" iyy="0.010027" iyz="-0.000741" izz="0.004815"/>"#,
        r#"<origin rpy="0 0 0" xyz="0 0 0.06"/>
      <mass value="0.735522"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>"#,
    );
    expect_err(&on_axis, PANDA_TCP, "link 'panda_link7'");
}

#[test]
fn base_link_and_gravity() {
    // A lift under the Panda: the path has eight movable joints unless the lift is locked or
    // the base is chosen above the arm.
    let lifted = edit(
        PANDA,
        r#"<link name="panda_link0">"#,
        r#"<link name="floor"/>
  <joint name="lift" type="prismatic">
    <parent link="floor"/><child link="panda_link0"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit effort="1000" lower="0" upper="0.4" velocity="0.1"/>
  </joint>
  <link name="panda_link0">"#,
    );
    let reason = expect_err(&lifted, PANDA_TCP, &format!("link '{PANDA_TCP}'"));
    assert!(reason.contains("from the base 'floor'") && reason.contains("'lift' (prismatic)"), "{reason}");
    let above = ModelBuilder::new(PANDA_TCP).base("panda_link0").build_str(&lifted).unwrap();
    assert_eq!(above.base, "panda_link0");
    assert_eq!((above.joints.clone(), above.bodies), (panda().joints, panda().bodies));
    assert!(above.locked.is_empty());
    let locked = ModelBuilder::new(PANDA_TCP).lock("lift", 0.25).build_str(&lifted).unwrap();
    assert_eq!(locked.base, "floor");
    assert_eq!(locked.locked, vec![("lift".to_owned(), 0.25)]);
    let p = locked.joints[0].placement.translation.vector;
    assert!((p - Vector3::new(0.0, 0.0, 0.5 + 0.25 + 0.333)).norm() < 1e-15, "{p}");
    // Above the base, joints cannot be locked; a base off the path is refused.
    let err = ModelBuilder::new(PANDA_TCP).base("panda_link0").lock("lift", 0.1).build_str(&lifted).unwrap_err();
    assert!(err.to_string().contains("joint 'lift'") && err.to_string().contains("not below the base"), "{err}");
    expect_builder_err(ModelBuilder::new(PANDA_TCP).base("panda_leftfinger"), PANDA, "link 'panda_leftfinger'");
    expect_builder_err(ModelBuilder::new(PANDA_TCP).base("nowhere"), PANDA, "link 'nowhere'");
    // Gravity in the base frame.
    let g = Vector3::new(0.0, -9.81, 0.0);
    assert_eq!(ModelBuilder::new(PANDA_TCP).gravity(g).build_str(PANDA).unwrap().gravity, g);
    for bad in [Vector3::new(f64::NAN, 0.0, 0.0), Vector3::new(0.0, 0.0, -1e300)] {
        expect_builder_err(ModelBuilder::new(PANDA_TCP).gravity(bad), PANDA, "gravity");
    }
}

fn expect_builder_err(builder: ModelBuilder, urdf: &str, element: &str) {
    match builder.build_str(urdf) {
        Err(Error::Urdf { element: got, reason }) => assert_eq!(got, element, "{reason}"),
        other => panic!("expected an error naming {element}, got {other:?}"),
    }
}

#[test]
fn several_roots_are_named() {
    let two = edit(PANDA, "</robot>", r#"<link name="stray"/></robot>"#);
    let reason = expect_err(&two, PANDA_TCP, "link 'stray'");
    assert!(reason.contains("'panda_link0', 'stray'"), "{reason}");
}

#[test]
fn unknown_link_in_joint() {
    let bad = edit(PANDA, r#"<parent link="panda_link4"/>"#, r#"<parent link="panda_link44"/>"#);
    expect_err(&bad, PANDA_TCP, "joint 'panda_joint5'");
}

#[test]
fn duplicate_names() {
    let bad = edit(PANDA, r#"<link name="panda_link8"/>"#, r#"<link name="panda_link8"/><link name="panda_link8"/>"#);
    expect_err(&bad, PANDA_TCP, "link 'panda_link8'");
}

#[test]
fn kinematic_loop_and_second_tree() {
    // link0 gets a parent: the walk up from the TCP never reaches a root.
    let looped = edit(
        PANDA,
        "</robot>",
        r#"<joint name="loop" type="fixed"><parent link="panda_link7"/><child link="panda_link0"/></joint></robot>"#,
    );
    assert!(matches!(model_from_urdf_str(&looped, PANDA_TCP), Err(Error::Urdf { .. })));
    let second = edit(PANDA, "</robot>", r#"<link name="stray"/></robot>"#);
    expect_err(&second, PANDA_TCP, "link 'stray'");
}

#[test]
fn commented_out_inertial_does_not_count() {
    // `<inertial>` inside a comment is not an inertial: panda_link8 stays a massless frame.
    let ok = edit(
        PANDA,
        r#"<link name="panda_link8"/>"#,
        r#"<link name="panda_link8"><!-- <inertial> <mass value="0"/> </inertial> --></link>"#,
    );
    assert_eq!(model_from_urdf_str(&ok, PANDA_TCP).unwrap(), panda());
}

#[test]
fn not_xml() {
    for text in ["this is not XML", "<robot name=\"x\"><link name=\"a\">", "\u{0}\u{1}\u{2}garbage", "{\"robot\": 1}"] {
        expect_err(text, PANDA_TCP, "document");
    }
}

#[test]
fn empty_document() {
    expect_err("", PANDA_TCP, "document");
    expect_err("  \n\t ", PANDA_TCP, "document");
}

#[test]
fn unreadable_or_non_utf8_file() {
    let path = std::env::temp_dir().join(format!("nsb_urdf_errors_{}.urdf", std::process::id()));
    std::fs::write(&path, [0xff, 0xfe, 0x00, 0x80, b'<']).unwrap();
    let result = model_from_urdf_file(&path, PANDA_TCP);
    let _ = std::fs::remove_file(&path);
    assert!(matches!(result, Err(Error::Urdf { ref element, .. }) if element == "document"), "{result:?}");
    let missing = model_from_urdf_file("/nonexistent/panda.urdf", PANDA_TCP);
    assert!(matches!(missing, Err(Error::Urdf { ref element, .. }) if element == "document"));
}

#[test]
fn truncated_or_corrupted_documents_never_panic() {
    // Every prefix (sampled) and every single-byte corruption (sampled) returns, Ok or Err.
    let bytes = PANDA.as_bytes();
    for cut in (0..bytes.len()).step_by(13) {
        if let Ok(prefix) = std::str::from_utf8(&bytes[..cut]) {
            let _ = model_from_urdf_str(prefix, PANDA_TCP);
        }
    }
    for (i, c) in PANDA.char_indices().step_by(29) {
        for replacement in ["<", ">", "\"", "/", "-", "0"] {
            let mut text = String::with_capacity(PANDA.len());
            text.push_str(&PANDA[..i]);
            text.push_str(replacement);
            text.push_str(&PANDA[i + c.len_utf8()..]);
            let _ = model_from_urdf_str(&text, PANDA_TCP);
        }
    }
}
