//! The Cartesian velocity controller the simulation and the real robot share: damped least
//! squares from a TCP twist to joint velocities, a null-space pull toward a rest posture,
//! joint position and velocity limits, and the Cartesian speed limits.
use nalgebra::{Isometry3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::panda::{
    ARM_DOF, JointVector, MAX_ANGULAR_SPEED_RAD_S, MAX_LINEAR_SPEED_M_S, PandaModel, READY_POSE_RAD, dls_solve,
    pose_error,
};

/// Gains and limits of [`CartesianVelocityController`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Damping of the least-squares inverse (metres / radians).
    pub damping: f64,
    /// Feedback on the integrated position target, 1/s.
    pub position_gain_per_s: f64,
    /// Feedback holding the target orientation, 1/s.
    pub orientation_gain_per_s: f64,
    /// Null-space pull toward the rest posture, 1/s.
    pub nullspace_gain_per_s: f64,
    pub rest_posture_rad: [f64; ARM_DOF],
    /// Joints stop this far inside their position limits.
    pub limit_margin_rad: f64,
    /// The position target never runs further than this ahead of the TCP (so a blocked arm
    /// does not wind up).
    pub max_tracking_error_m: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            damping: 0.02,
            position_gain_per_s: 20.0,
            orientation_gain_per_s: 10.0,
            nullspace_gain_per_s: 1.0,
            rest_posture_rad: READY_POSE_RAD,
            limit_margin_rad: 0.05,
            max_tracking_error_m: 0.03,
        }
    }
}

/// How far a commanded turn may take the orientation target ahead of the hand (rad): twice
/// the lag of a hand following the fastest commanded turn (1.5 rad/s over the 10/s
/// orientation gain: 0.15 rad).
const MAX_TURN_LAG_RAD: f64 = 0.3;

/// Turns commanded TCP velocities into joint velocities. It integrates the command into a
/// position target and holds the orientation it was reset with.
#[derive(Clone, Debug)]
pub struct CartesianVelocityController {
    model: PandaModel,
    cfg: ControllerConfig,
    target_pos_in_base: Vector3<f64>,
    target_rot_in_base: UnitQuaternion<f64>,
}

impl CartesianVelocityController {
    pub fn new(model: PandaModel, cfg: ControllerConfig) -> Self {
        CartesianVelocityController {
            model,
            cfg,
            target_pos_in_base: Vector3::zeros(),
            target_rot_in_base: UnitQuaternion::identity(),
        }
    }

    pub fn model(&self) -> &PandaModel {
        &self.model
    }

    /// Takes the current TCP pose as the target.
    pub fn reset(&mut self, q: &JointVector) {
        let tcp = self.model.base_from_tcp(q);
        self.target_pos_in_base = tcp.translation.vector;
        self.target_rot_in_base = tcp.rotation;
    }

    /// Takes the current TCP position as the target and holds `rot_in_base` from now on.
    pub fn reset_with_orientation(&mut self, q: &JointVector, rot_in_base: UnitQuaternion<f64>) {
        self.reset(q);
        self.target_rot_in_base = rot_in_base;
    }

    pub fn target_pos_in_base(&self) -> Vector3<f64> {
        self.target_pos_in_base
    }

    /// Turns the orientation target by `yaw_rad` about the base's vertical (a commanded turn
    /// of the hand, integrated step by step like the position target). Like the position
    /// target it does not wind up: a turn that would take it farther than
    /// [`MAX_TURN_LAG_RAD`] from the hand at joint positions `q` (a wrist at its limit) is not
    /// taken.
    pub fn turn_target(&mut self, q: &JointVector, yaw_rad: f64) {
        let turned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad) * self.target_rot_in_base;
        let hand = self.model.base_from_tcp(q).rotation;
        let lag = turned.angle_to(&hand);
        if lag <= MAX_TURN_LAG_RAD || lag < self.target_rot_in_base.angle_to(&hand) {
            self.target_rot_in_base = turned;
        }
    }

    /// Joint velocities that move the TCP at `v_in_base` (m/s) for `dt_secs`.
    pub fn command(&mut self, q: &JointVector, v_in_base: &Vector3<f64>, dt_secs: f64) -> Result<JointVector> {
        if !v_in_base.iter().all(|v| v.is_finite()) {
            return Err(Error::Command {
                field: "ee_vel",
                problem: format!("{v_in_base:?} is not finite"),
            });
        }
        let speed = v_in_base.norm();
        let v = if speed > MAX_LINEAR_SPEED_M_S {
            v_in_base * (MAX_LINEAR_SPEED_M_S / speed)
        } else {
            *v_in_base
        };
        let (tcp, j) = self.model.jacobian(q);
        let p = tcp.translation.vector;
        let advance = v * dt_secs;
        self.target_pos_in_base += advance;
        let lag = self.target_pos_in_base - p;
        if lag.norm() > self.cfg.max_tracking_error_m {
            self.target_pos_in_base = p + lag * (self.cfg.max_tracking_error_m / lag.norm());
        }
        let target = Isometry3::from_parts(self.target_pos_in_base.into(), self.target_rot_in_base);
        let err = pose_error(&tcp, &target);
        let mut twist = Vector6::zeros();
        let lin = v + err.fixed_rows::<3>(0) * self.cfg.position_gain_per_s;
        let ang: Vector3<f64> = err.fixed_rows::<3>(3) * self.cfg.orientation_gain_per_s;
        let lin = clip_norm(lin, MAX_LINEAR_SPEED_M_S);
        let ang = clip_norm(ang, MAX_ANGULAR_SPEED_RAD_S);
        twist.fixed_rows_mut::<3>(0).copy_from(&lin);
        twist.fixed_rows_mut::<3>(3).copy_from(&ang);
        let mut qd = dls_solve(&j, &twist, self.cfg.damping);
        // Null space: (I - J+ J) k (q_rest - q), with the damped inverse as J+.
        let rest = JointVector::from(self.cfg.rest_posture_rad);
        let pull = (rest - q) * self.cfg.nullspace_gain_per_s;
        let jp = j.transpose()
            * (j * j.transpose() + nalgebra::Matrix6::identity() * self.cfg.damping.powi(2))
                .try_inverse()
                .unwrap_or_else(nalgebra::Matrix6::zeros);
        qd += pull - jp * (j * pull);
        // Position limits: never step past a limit (minus the margin).
        for i in 0..ARM_DOF {
            let hi = (self.model.upper_rad[i] - self.cfg.limit_margin_rad - q[i]) / dt_secs;
            let lo = (self.model.lower_rad[i] + self.cfg.limit_margin_rad - q[i]) / dt_secs;
            qd[i] = qd[i].min(hi.max(0.0)).max(lo.min(0.0));
        }
        // Velocity limits: scale the whole vector, keeping its direction.
        let ratio = (0..ARM_DOF)
            .map(|i| qd[i].abs() / self.model.max_velocity_rad_s[i])
            .fold(0.0, f64::max);
        if ratio > 1.0 {
            qd /= ratio;
        }
        // The target advances only as fast as these joint velocities move the TCP. Where the
        // damped inverse, a position limit or the velocity scaling above cut the motion (near
        // the shoulder singularity with the object close in front of the robot), a target
        // advancing at the commanded speed ran up to `max_tracking_error_m` (3 cm) ahead, and
        // when the skill slowed at the drawer handle the hand caught up at full gain, overshot
        // and jammed. An arm blocked by contact (pulling a stiff door) still delivers its
        // kinematic motion, so its target runs ahead as before and the lag is its force.
        let delivered = (j * qd).fixed_rows::<3>(0).into_owned();
        let asked = lin.norm_squared();
        if asked > 1e-12 {
            let fraction = (delivered.dot(&lin) / asked).clamp(0.0, 1.0);
            self.target_pos_in_base -= advance * (1.0 - fraction);
        }
        Ok(qd)
    }
}

fn clip_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max { v * (max / n) } else { v }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracks_a_commanded_velocity_kinematically() {
        let model = PandaModel::new().unwrap();
        let mut c = CartesianVelocityController::new(model.clone(), ControllerConfig::default());
        let mut q = JointVector::from(READY_POSE_RAD);
        c.reset(&q);
        let start = model.base_from_tcp(&q);
        let v = Vector3::new(0.1, -0.05, -0.08);
        let dt = 1.0 / 240.0;
        for _ in 0..240 {
            let qd = c.command(&q, &v, dt).unwrap();
            q += qd * dt;
        }
        let end = model.base_from_tcp(&q);
        let moved = end.translation.vector - start.translation.vector;
        assert!((moved - v).norm() < 2e-3, "moved {moved} for {v}");
        let tilt = (end.rotation * start.rotation.inverse()).angle();
        assert!(tilt < 1e-2, "orientation held: {tilt}");
    }

    /// Regression: with the drawer close in front of the robot the arm could not follow the
    /// commanded speed, the position target ran 3 cm ahead and the hand overshot the handle.
    #[test]
    fn target_does_not_run_ahead_of_an_arm_that_cannot_follow() {
        let model = PandaModel::new().unwrap();
        let mut c = CartesianVelocityController::new(model.clone(), ControllerConfig::default());
        let mut q = JointVector::from(READY_POSE_RAD);
        c.reset(&q);
        let dt = 1.0 / 240.0;
        // Straight out and up until the arm is stretched and cannot go further.
        let out = Vector3::new(0.5, 0.0, 0.3);
        let mut worst_lag = 0.0f64;
        for _ in 0..(4 * 240) {
            let qd = c.command(&q, &out, dt).unwrap();
            q += qd * dt;
            let tcp = model.base_from_tcp(&q).translation.vector;
            worst_lag = worst_lag.max((c.target_pos_in_base() - tcp).norm());
        }
        let stretched = model.base_from_tcp(&q).translation.vector;
        assert!(stretched.norm() > 0.8, "the arm reached its boundary: {stretched}");
        assert!(worst_lag < 0.01, "the target stayed with the hand: {worst_lag} m ahead");
        // Reversed, the hand comes back at once instead of first unwinding a lead.
        let back = -out.normalize() * 0.1;
        for _ in 0..24 {
            let qd = c.command(&q, &back, dt).unwrap();
            q += qd * dt;
        }
        let moved = model.base_from_tcp(&q).translation.vector - stretched;
        assert!(moved.dot(&back.normalize()) > 0.005, "moved back {moved}");
    }

    #[test]
    fn respects_joint_velocity_limits_and_rejects_nan() {
        let model = PandaModel::new().unwrap();
        let mut c = CartesianVelocityController::new(model.clone(), ControllerConfig::default());
        let q = JointVector::from(READY_POSE_RAD);
        c.reset(&q);
        let qd = c.command(&q, &Vector3::new(5.0, 0.0, 0.0), 1.0 / 240.0).unwrap();
        for i in 0..ARM_DOF {
            assert!(qd[i].abs() <= model.max_velocity_rad_s[i] + 1e-9);
        }
        assert!(c.command(&q, &Vector3::new(f64::NAN, 0.0, 0.0), 0.01).is_err());
    }
}
