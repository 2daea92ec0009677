//! The Panda's kinematic model, read from the project's URDF: forward kinematics of the
//! grasp point (TCP), its geometric Jacobian, and damped least-squares inverse kinematics.
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix6, SMatrix, SVector, Translation3, UnitQuaternion, Vector3, Vector6};

use rapier3d_urdf::urdf_rs;

use crate::error::{Error, Result};

/// Number of arm joints.
pub const ARM_DOF: usize = 7;
/// The grasp point (TCP) is this far along the hand's z axis from the flange.
pub const TCP_FROM_FLANGE_M: f64 = 0.105;
/// The URDF shipped with the project.
pub const PANDA_URDF: &str = include_str!("../urdf/panda.urdf");
/// The ready pose (0, -pi/4, 0, -3pi/4, 0, pi/2, pi/4).
pub const READY_POSE_RAD: [f64; ARM_DOF] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];
/// Cartesian limits of the Panda.
pub const MAX_LINEAR_SPEED_M_S: f64 = 1.7;
pub const MAX_ANGULAR_SPEED_RAD_S: f64 = 2.5;

pub type JointVector = SVector<f64, ARM_DOF>;
pub type Jacobian = SMatrix<f64, 6, ARM_DOF>;

/// Kinematics and limits of the arm.
#[derive(Clone, Debug, PartialEq)]
pub struct PandaModel {
    /// Origin of joint i in its parent link's frame.
    joint_origins: [Isometry3<f64>; ARM_DOF],
    /// Flange and hand frames after the last joint, then the TCP offset.
    link7_from_tcp: Isometry3<f64>,
    pub lower_rad: [f64; ARM_DOF],
    pub upper_rad: [f64; ARM_DOF],
    pub max_velocity_rad_s: [f64; ARM_DOF],
    pub max_torque_nm: [f64; ARM_DOF],
    /// Finger travel, each.
    pub finger_max_m: f64,
}

fn origin_of(j: &urdf_rs::Joint) -> Isometry3<f64> {
    let [x, y, z] = *j.origin.xyz;
    let [r, p, yaw] = *j.origin.rpy;
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, p, yaw))
}

impl PandaModel {
    /// The model of the URDF that ships with the project.
    pub fn new() -> Result<Self> {
        Self::from_urdf_str(PANDA_URDF, Path::new("robots/urdf/panda.urdf"))
    }

    /// Reads the model from URDF text; `path` names it in errors.
    pub fn from_urdf_str(text: &str, path: &Path) -> Result<Self> {
        let bad = |field: &str, problem: String| Error::Description {
            path: PathBuf::from(path),
            field: field.into(),
            problem,
        };
        let robot = urdf_rs::read_from_string(text).map_err(|e| bad("robot", e.to_string()))?;
        let joint = |name: &str| {
            robot
                .joints
                .iter()
                .find(|j| j.name == name)
                .ok_or_else(|| bad(name, "missing".into()))
        };
        let mut joint_origins = [Isometry3::identity(); ARM_DOF];
        let (mut lower_rad, mut upper_rad, mut max_velocity_rad_s, mut max_torque_nm) =
            ([0.0; ARM_DOF], [0.0; ARM_DOF], [0.0; ARM_DOF], [0.0; ARM_DOF]);
        for i in 0..ARM_DOF {
            let name = format!("panda_joint{}", i + 1);
            let j = joint(&name)?;
            if *j.axis.xyz != [0.0, 0.0, 1.0] {
                return Err(bad(&name, format!("axis {:?}, expected 0 0 1", *j.axis.xyz)));
            }
            joint_origins[i] = origin_of(j);
            lower_rad[i] = j.limit.lower;
            upper_rad[i] = j.limit.upper;
            max_velocity_rad_s[i] = j.limit.velocity;
            max_torque_nm[i] = j.limit.effort;
            if !(lower_rad[i] < upper_rad[i]) || !(max_velocity_rad_s[i] > 0.0) {
                return Err(bad(&name, "limits are empty".into()));
            }
        }
        let flange = origin_of(joint("panda_joint8")?);
        let hand = origin_of(joint("panda_hand_joint")?);
        let finger = joint("panda_finger_joint1")?;
        Ok(PandaModel {
            joint_origins,
            link7_from_tcp: flange * hand * Translation3::new(0.0, 0.0, TCP_FROM_FLANGE_M),
            lower_rad,
            upper_rad,
            max_velocity_rad_s,
            max_torque_nm,
            finger_max_m: finger.limit.upper,
        })
    }

    /// Pose of every joint frame (after its rotation) in the base frame, and the TCP last.
    fn frames(&self, q: &JointVector) -> ([Isometry3<f64>; ARM_DOF], Isometry3<f64>) {
        let mut t = Isometry3::identity();
        let mut frames = [Isometry3::identity(); ARM_DOF];
        for i in 0..ARM_DOF {
            t = t * self.joint_origins[i] * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[i]);
            frames[i] = t;
        }
        (frames, t * self.link7_from_tcp)
    }

    /// The TCP pose in the robot base frame.
    pub fn base_from_tcp(&self, q: &JointVector) -> Isometry3<f64> {
        self.frames(q).1
    }

    /// The geometric Jacobian of the TCP in the base frame: rows 0-2 linear, 3-5 angular.
    pub fn jacobian(&self, q: &JointVector) -> (Isometry3<f64>, Jacobian) {
        let (frames, tcp) = self.frames(q);
        let p = tcp.translation.vector;
        let mut j = Jacobian::zeros();
        for (i, f) in frames.iter().enumerate() {
            let z = f.rotation * Vector3::z();
            let o = f.translation.vector;
            let v = z.cross(&(p - o));
            for r in 0..3 {
                j[(r, i)] = v[r];
                j[(r + 3, i)] = z[r];
            }
        }
        (tcp, j)
    }

    /// Joint positions clamped into the limits.
    pub fn clamp(&self, q: &JointVector) -> JointVector {
        JointVector::from_fn(|i, _| q[i].clamp(self.lower_rad[i], self.upper_rad[i]))
    }

    /// Joint positions that put the TCP at `target` (base frame), by damped least squares from
    /// `seed`, within `tolerance_m` in position and `tolerance_rad` in orientation.
    pub fn inverse_kinematics(
        &self,
        target: &Isometry3<f64>,
        seed: &JointVector,
        tolerance_m: f64,
        tolerance_rad: f64,
    ) -> Result<JointVector> {
        let mut q = self.clamp(seed);
        // Each iterate is a function of the last alone, so one that repeats an earlier one to
        // the bit has entered a cycle it never leaves, all of whose iterates were checked and
        // missed: the solve fails then, with the error the last iteration would have had.
        // Measured on the drawer's starts in scene C (100 resets, 12.6-13.1 ms each in a slow
        // spell of the VM, about 55 failed solves a reset from the seeds tried before one
        // reaches), half the failed solves repeated, first after 50-150 of the 500 iterations. Solves that converge mostly
        // do so in a few iterations, so iterates are only remembered from the 16th.
        const ITERATIONS: usize = 500;
        const REMEMBER_FROM: usize = 16;
        let mut seen: HashMap<[u64; ARM_DOF], usize, BuildHasherDefault<WordHasher>> = HashMap::default();
        let mut err_m = [f64::INFINITY; ITERATIONS];
        for i in 0..ITERATIONS {
            let (tcp, j) = self.jacobian(&q);
            let e = pose_error(&tcp, target);
            err_m[i] = e.fixed_rows::<3>(0).norm();
            if err_m[i] < tolerance_m && e.fixed_rows::<3>(3).norm() < tolerance_rad {
                return Ok(q);
            }
            let dq = dls_solve(&j, &e, 0.05);
            let step = dq.amax().max(1e-12);
            let scale = (0.2 / step).min(1.0);
            q = self.clamp(&(q + dq * scale));
            if i + 1 >= REMEMBER_FROM && i + 1 < ITERATIONS {
                let bits: [u64; ARM_DOF] = std::array::from_fn(|k| q[k].to_bits());
                if let Some(&first) = seen.get(&bits) {
                    // Iterate i + 1 is iterate `first` again: from `first` on they repeat
                    // with this period, and the last iteration's is one already checked.
                    let period = i + 1 - first;
                    let last = first + (ITERATIONS - 1 - first) % period;
                    return Err(Error::Unreachable {
                        tolerance_m,
                        error_m: err_m[last],
                    });
                }
                seen.insert(bits, i + 1);
            }
        }
        Err(Error::Unreachable {
            tolerance_m,
            error_m: err_m[ITERATIONS - 1],
        })
    }
}

/// The twist (linear; angular as axis * angle) that takes `from` to `to`, both in one frame.
pub fn pose_error(from: &Isometry3<f64>, to: &Isometry3<f64>) -> Vector6<f64> {
    let dp = to.translation.vector - from.translation.vector;
    let dr = (to.rotation * from.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// A hasher for keys of whole machine words (the bits of joint positions): each word mixed
/// in by a multiply and a rotation, a few cycles where SipHash takes tens of nanoseconds a key.
#[derive(Default)]
struct WordHasher(u64);

impl Hasher for WordHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        // An array of words comes as its bytes at once.
        let mut words = bytes.chunks_exact(8);
        for w in &mut words {
            let mut word = [0u8; 8];
            word.copy_from_slice(w);
            self.write_u64(u64::from_le_bytes(word));
        }
        for b in words.remainder() {
            self.write_u64(u64::from(*b));
        }
    }

    fn write_u64(&mut self, word: u64) {
        self.0 = (self.0.rotate_left(5) ^ word).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
}

/// Damped least squares: J^T (J J^T + lambda^2 I)^-1 e.
pub fn dls_solve(j: &Jacobian, e: &Vector6<f64>, lambda: f64) -> JointVector {
    let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * (lambda * lambda);
    match jjt.cholesky() {
        Some(c) => j.transpose() * c.solve(e),
        None => JointVector::zeros(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forward_kinematics_matches_published_poses() {
        let m = PandaModel::new().unwrap();
        // All joints at zero: the flange sits at (0.088, 0, 0.926) pointing down.
        let tcp = m.base_from_tcp(&JointVector::zeros());
        let p = tcp.translation.vector;
        assert!(
            (p - Vector3::new(0.088, 0.0, 0.926 - TCP_FROM_FLANGE_M)).norm() < 1e-9,
            "{p}"
        );
        let z = tcp.rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9, "tool axis {z}");
        // The ready pose puts the flange at about (0.307, 0, 0.590).
        let tcp = m.base_from_tcp(&JointVector::from(READY_POSE_RAD));
        let p = tcp.translation.vector + tcp.rotation * Vector3::new(0.0, 0.0, -TCP_FROM_FLANGE_M);
        assert!((p - Vector3::new(0.3069, 0.0, 0.5903)).norm() < 2e-3, "{p}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = PandaModel::new().unwrap();
        let q = JointVector::from([0.3, -0.5, 0.2, -2.0, 0.1, 1.6, 0.7]);
        let (tcp, j) = m.jacobian(&q);
        let h = 1e-6;
        for i in 0..ARM_DOF {
            let mut qh = q;
            qh[i] += h;
            let e = pose_error(&tcp, &m.base_from_tcp(&qh)) / h;
            for r in 0..6 {
                assert!(
                    (e[r] - j[(r, i)]).abs() < 1e-5,
                    "joint {i} row {r}: {} vs {}",
                    e[r],
                    j[(r, i)]
                );
            }
        }
    }

    #[test]
    fn inverse_kinematics_reaches_a_pose() {
        let m = PandaModel::new().unwrap();
        let seed = JointVector::from(READY_POSE_RAD);
        let mut target = m.base_from_tcp(&seed);
        target.translation.vector += Vector3::new(0.1, -0.15, -0.1);
        let q = m.inverse_kinematics(&target, &seed, 1e-5, 1e-4).unwrap();
        let got = m.base_from_tcp(&q);
        assert!((got.translation.vector - target.translation.vector).norm() < 1e-5);
        for i in 0..ARM_DOF {
            assert!(q[i] >= m.lower_rad[i] && q[i] <= m.upper_rad[i]);
        }
        let far = Isometry3::translation(2.0, 0.0, 0.5);
        assert!(matches!(
            m.inverse_kinematics(&far, &seed, 1e-4, 1e-3),
            Err(Error::Unreachable { .. })
        ));
    }

    /// The damped least-squares solve as it was before failed solves stopped at a repeated
    /// iterate: all 500 iterations, and whether an iterate from the 16th on repeated one.
    fn full_solve(
        m: &PandaModel,
        target: &Isometry3<f64>,
        seed: &JointVector,
        tolerance_m: f64,
        tolerance_rad: f64,
    ) -> (std::result::Result<JointVector, f64>, bool) {
        let mut q = m.clamp(seed);
        let mut err_m = f64::INFINITY;
        let mut seen = std::collections::HashSet::new();
        let mut repeated = false;
        for i in 0..500 {
            let (tcp, j) = m.jacobian(&q);
            let e = pose_error(&tcp, target);
            err_m = e.fixed_rows::<3>(0).norm();
            if err_m < tolerance_m && e.fixed_rows::<3>(3).norm() < tolerance_rad {
                return (Ok(q), repeated);
            }
            let dq = dls_solve(&j, &e, 0.05);
            let scale = (0.2 / dq.amax().max(1e-12)).min(1.0);
            q = m.clamp(&(q + dq * scale));
            if i + 1 >= 16 {
                repeated |= !seen.insert(q.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
            }
        }
        (Err(err_m), repeated)
    }

    #[test]
    fn a_failed_solve_stopped_at_a_repeated_iterate_gives_the_full_solves_result_to_the_bit() {
        use rand::{Rng, SeedableRng};
        let m = PandaModel::new().unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let ready = JointVector::from(READY_POSE_RAD);
        let down = m.base_from_tcp(&ready).rotation;
        let (mut solved, mut failed, mut cycled) = (0, 0, 0);
        for _ in 0..400 {
            // Targets over and past the arm's reach, the hand pointing down or turned about
            // its axis, solved from seeds across the joint ranges: starts like the scenes'
            // (some reached, many not from every seed).
            let p = Vector3::new(
                rng.gen_range(-0.2..1.0),
                rng.gen_range(-0.8..0.8),
                rng.gen_range(-0.1..1.1),
            );
            let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.gen_range(-3.2..3.2));
            let target = Isometry3::from_parts(Translation3::from(p), turn * down);
            let seed = JointVector::from_fn(|i, _| rng.gen_range(m.lower_rad[i]..m.upper_rad[i]));
            let (want, repeated) = full_solve(&m, &target, &seed, 1e-3, 0.01);
            let got = m.inverse_kinematics(&target, &seed, 1e-3, 0.01);
            match (want, got) {
                (Ok(w), Ok(g)) => {
                    assert_eq!(w.map(f64::to_bits), g.map(f64::to_bits));
                    solved += 1;
                }
                (Err(w), Err(Error::Unreachable { error_m, .. })) => {
                    assert_eq!(w.to_bits(), error_m.to_bits(), "error {w} against {error_m}");
                    failed += 1;
                    cycled += usize::from(repeated);
                }
                (w, g) => panic!("the full solve gave {w:?}, the one that stops early {g:?}"),
            }
        }
        // The cases cover all three outcomes (seed 7: 71 solved; 285 failed without a repeat,
        // 44 with one).
        assert!(
            solved >= 20 && failed - cycled >= 20 && cycled >= 20,
            "{solved} solved, {failed} failed, {cycled} of them repeating"
        );
    }

    #[test]
    fn limits_come_from_the_urdf() {
        let m = PandaModel::new().unwrap();
        assert_eq!(m.lower_rad[3], -3.0718);
        assert_eq!(m.upper_rad[5], 3.7525);
        assert_eq!(m.max_velocity_rad_s[6], 2.61);
        assert_eq!(m.max_torque_nm[0], 87.0);
        assert_eq!(m.finger_max_m, 0.04);
        let broken = PANDA_URDF.replace("panda_joint4", "elbow");
        assert!(matches!(
            PandaModel::from_urdf_str(&broken, Path::new("x.urdf")),
            Err(Error::Description { field, .. }) if field == "panda_joint4"
        ));
    }
}
