//! The Panda built by hand from Franka's published kinematics and the franka_description
//! inertias, independent of the URDF loader: an oracle for the loader and a model for the
//! dynamics tests.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use nsb_core::model::{Inertia, Joint, Model};

pub fn rpy(r: f64, p: f64, y: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(r, p, y)
}

pub fn iso(xyz: [f64; 3], rot: UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(xyz[0], xyz[1], xyz[2]), rot)
}

pub fn inertia(mass: f64, com: [f64; 3], i: [f64; 6]) -> Inertia {
    let [ixx, ixy, ixz, iyy, iyz, izz] = i;
    Inertia { mass, com: Vector3::from(com), rotational: Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz) }
}

pub fn joint(name: &str, placement: Isometry3<f64>, lower: f64, upper: f64, vel: f64, eff: f64) -> Joint {
    Joint {
        name: name.into(),
        link: name.replace("joint", "link"),
        placement,
        axis: Vector3::z_axis(),
        lower,
        upper,
        velocity_limit: vel,
        effort_limit: eff,
    }
}

/// The Panda of `assets/panda/panda.urdf`, written out by hand: the hand and fingers (fixed) are
/// merged into link 7, and the TCP is `panda_hand_tcp`.
pub fn panda_by_hand() -> Model {
    use std::f64::consts::FRAC_PI_2 as H;
    let z = UnitQuaternion::identity();
    let joints = [
        joint("panda_joint1", iso([0.0, 0.0, 0.333], z), -2.8973, 2.8973, 2.175, 87.0),
        joint("panda_joint2", iso([0.0, 0.0, 0.0], rpy(-H, 0.0, 0.0)), -1.7628, 1.7628, 2.175, 87.0),
        joint("panda_joint3", iso([0.0, -0.316, 0.0], rpy(H, 0.0, 0.0)), -2.8973, 2.8973, 2.175, 87.0),
        joint("panda_joint4", iso([0.0825, 0.0, 0.0], rpy(H, 0.0, 0.0)), -3.0718, -0.0698, 2.175, 87.0),
        joint("panda_joint5", iso([-0.0825, 0.384, 0.0], rpy(-H, 0.0, 0.0)), -2.8973, 2.8973, 2.61, 12.0),
        joint("panda_joint6", iso([0.0, 0.0, 0.0], rpy(H, 0.0, 0.0)), -0.0175, 3.7525, 2.61, 12.0),
        joint("panda_joint7", iso([0.088, 0.0, 0.0], rpy(H, 0.0, 0.0)), -2.8973, 2.8973, 2.61, 12.0),
    ];
    let link7 = inertia(
        0.735522,
        [1.0517e-02, -4.252e-03, 6.1597e-02],
        [0.012516, -0.000428, -0.001196, 0.010027, -0.000741, 0.004815],
    );
    let hand_in_7 = iso([0.0, 0.0, 0.107], rpy(0.0, 0.0, -std::f64::consts::FRAC_PI_4));
    let hand = inertia(0.73, [-0.01, 0.0, 0.03], [0.001, 0.0, 0.0, 0.0025, 0.0, 0.0017]);
    let finger =
        inertia(0.015, [0.0, 0.0, 0.0], [2.3749999999999997e-06, 0.0, 0.0, 2.3749999999999997e-06, 0.0, 7.5e-07]);
    let finger_in_7 = hand_in_7 * iso([0.0, 0.0, 0.0584], z);
    let body7 = link7
        .combined(&hand.transformed(&hand_in_7))
        .combined(&finger.transformed(&finger_in_7))
        .combined(&finger.transformed(&finger_in_7));
    let bodies = [
        inertia(4.970684, [0.003875, 0.002081, -0.04762], [0.70337, -0.000139, 0.006772, 0.70661, 0.019169, 0.009117]),
        inertia(
            0.646926,
            [-0.003141, -0.02872, 0.003495],
            [0.007962, -0.003925, 0.010254, 0.02811, 0.000704, 0.025995],
        ),
        inertia(
            3.228604,
            [2.7518e-02, 3.9252e-02, -6.6502e-02],
            [0.037242, -0.004761, -0.011396, 0.036155, -0.012805, 0.01083],
        ),
        inertia(
            3.587895,
            [-5.317e-02, 1.04419e-01, 2.7454e-02],
            [0.025853, 0.007796, -0.001332, 0.019552, 0.008641, 0.028323],
        ),
        inertia(
            1.225946,
            [-1.1953e-02, 4.1065e-02, -3.8437e-02],
            [0.035549, -0.002117, -0.004037, 0.029474, 0.000229, 0.008627],
        ),
        inertia(
            1.666555,
            [6.0149e-02, -1.4117e-02, -1.0517e-02],
            [0.001964, 0.000109, -0.001158, 0.004354, 0.000341, 0.005433],
        ),
        body7,
    ];
    Model {
        name: "panda (by hand)".into(),
        joints,
        bodies,
        tcp_name: "panda_hand_tcp".into(),
        tcp_placement: hand_in_7 * iso([0.0, 0.0, 0.1034], z),
        gravity: Vector3::new(0.0, 0.0, -9.81),
        base: "panda_link0".into(),
        locked: Vec::new(),
    }
}
