//! What stands between a skill's 30 Hz commands and the robot's 1 kHz loop: the safety
//! check every command passes (refused, never clipped, when it is not finite, too fast or
//! leads out of the workspace) and the jerk-limited interpolation the loop follows.
use crate::error::{Error, Result};
use crate::franka::config::SafetyConfig;

/// The limits a command must meet.
#[derive(Clone, Debug, PartialEq)]
pub struct Safety {
    cfg: SafetyConfig,
}

/// The length of a 3-vector.
pub(crate) fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

impl Safety {
    pub fn new(cfg: SafetyConfig) -> Safety {
        Safety { cfg }
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.cfg
    }

    /// A velocity `v_m_s` commanded with the hand at `pos_m` for `dt_secs`: refused when not
    /// finite, faster than the limit, or when it would leave the workspace box.
    pub fn check(&self, v_m_s: [f64; 3], pos_m: [f64; 3], dt_secs: f64) -> Result<()> {
        if !v_m_s.iter().all(|x| x.is_finite()) {
            return Err(Error::Refused {
                what: "velocity",
                why: format!("{v_m_s:?} is not finite"),
            });
        }
        let speed = norm(v_m_s);
        if speed > self.cfg.max_speed_m_s {
            return Err(Error::Refused {
                what: "velocity",
                why: format!("{speed:.3} m/s is over the limit of {} m/s", self.cfg.max_speed_m_s),
            });
        }
        for i in 0..3 {
            // Where the hand would be after this command and a stop from its speed.
            let stop = self.stopping_distance_m(v_m_s[i].abs());
            let next = pos_m[i] + v_m_s[i] * dt_secs;
            let (lo, hi) = (self.cfg.workspace_min_m[i], self.cfg.workspace_max_m[i]);
            // Moving back into the box from outside is allowed; moving further out is not.
            let out_low = next - stop < lo && v_m_s[i] < 0.0;
            let out_high = next + stop > hi && v_m_s[i] > 0.0;
            if out_low || out_high {
                return Err(Error::Refused {
                    what: "velocity",
                    why: format!(
                        "it would take the hand to {:.3} m on axis {} counting its stop (the workspace is [{lo}, {hi}] m)",
                        if out_high { next + stop } else { next - stop },
                        ["x", "y", "z"][i]
                    ),
                });
            }
        }
        Ok(())
    }

    /// Why an external force of `ext_force_n` on the hand (the robot's estimate) stops the
    /// motion: over `safety.max_contact_force_n`, or not a number. None: it may go on.
    pub fn contact_force_problem(&self, ext_force_n: f64) -> Option<String> {
        let max = self.cfg.max_contact_force_n;
        if ext_force_n.is_nan() {
            Some("the robot's external force estimate is not a number: the hand was stopped".into())
        } else if ext_force_n > max {
            Some(format!(
                "an external force of {ext_force_n:.1} N on the hand, over the contact limit of {max} N (safety.max_contact_force_n): the hand brakes to rest and the loop stops; recover once the contact is cleared"
            ))
        } else {
            None
        }
    }

    /// How far the hand runs while braking from `speed_m_s` at the interpolation's limits: the
    /// v^2 / 2a of the braking plus the v a / j of ramping the deceleration up (an upper bound).
    pub fn stopping_distance_m(&self, speed_m_s: f64) -> f64 {
        let (a, j) = (self.cfg.max_accel_m_s2, self.cfg.max_jerk_m_s3);
        speed_m_s * speed_m_s / (2.0 * a) + speed_m_s * a / j
    }

    /// A teleop velocity made one the check passes on the box: each component that would
    /// take the hand (counting its stop) out of the workspace, by the same rule as
    /// [`Safety::check`], is zeroed, and the whole is scaled under the speed limit. A jog into
    /// a wall stops at the wall instead of ending the operator's session; a velocity that is
    /// not finite is left as it is, for the check to refuse.
    pub fn confine(&self, v_m_s: [f64; 3], pos_m: [f64; 3], dt_secs: f64) -> [f64; 3] {
        let mut v = v_m_s;
        let speed = norm(v);
        if speed > self.cfg.max_speed_m_s {
            v = v.map(|c| c * self.cfg.max_speed_m_s / speed);
        }
        for i in 0..3 {
            let stop = self.stopping_distance_m(v[i].abs());
            let next = pos_m[i] + v[i] * dt_secs;
            let (lo, hi) = (self.cfg.workspace_min_m[i], self.cfg.workspace_max_m[i]);
            if (next - stop < lo && v[i] < 0.0) || (next + stop > hi && v[i] > 0.0) {
                v[i] = 0.0;
            }
        }
        v
    }

    /// The loop's last guard, at every tick: no target pushing outward on an axis where the
    /// hand, moving at `v_now_m_s`, would need all the room left to stop.
    pub fn keep_inside(&self, target_m_s: [f64; 3], pos_m: [f64; 3], v_now_m_s: [f64; 3]) -> [f64; 3] {
        let mut v = target_m_s;
        for i in 0..3 {
            let stop = self.stopping_distance_m(v_now_m_s[i].abs());
            let (lo, hi) = (self.cfg.workspace_min_m[i], self.cfg.workspace_max_m[i]);
            if (pos_m[i] - stop <= lo && v[i] < 0.0) || (pos_m[i] + stop >= hi && v[i] > 0.0) {
                v[i] = 0.0;
            }
        }
        v
    }
}

/// A velocity that follows a target with bounded acceleration and jerk (each as a vector
/// norm), so that steps of the 30 Hz command become smooth 1 kHz profiles.
#[derive(Clone, Debug, PartialEq)]
pub struct Interpolator {
    max_accel: f64,
    max_jerk: f64,
    v: [f64; 3],
    a: [f64; 3],
}

impl Interpolator {
    pub fn new(max_accel_m_s2: f64, max_jerk_m_s3: f64) -> Interpolator {
        Interpolator {
            max_accel: max_accel_m_s2,
            max_jerk: max_jerk_m_s3,
            v: [0.0; 3],
            a: [0.0; 3],
        }
    }

    pub fn velocity(&self) -> [f64; 3] {
        self.v
    }

    pub fn acceleration(&self) -> [f64; 3] {
        self.a
    }

    /// Starts again from rest (a motion that ended or failed).
    pub fn reset(&mut self) {
        self.v = [0.0; 3];
        self.a = [0.0; 3];
    }

    /// One tick of `dt_secs` toward `target`: the velocity after it.
    pub fn step(&mut self, target: [f64; 3], dt_secs: f64) -> [f64; 3] {
        let dt = dt_secs.clamp(1e-4, 0.01);
        // The acceleration that would close the gap while still able to brake to it: with
        // jerk j, braking from acceleration a takes a/j and covers a^2/(2j) of velocity, so
        // the wanted acceleration is sqrt(2 j |dv|) along dv, capped at the limit.
        let dv = [target[0] - self.v[0], target[1] - self.v[1], target[2] - self.v[2]];
        let gap = norm(dv);
        let want = if gap < 1e-12 {
            [0.0; 3]
        } else {
            let mag = (2.0 * self.max_jerk * gap).sqrt().min(self.max_accel).min(gap / dt);
            [dv[0] / gap * mag, dv[1] / gap * mag, dv[2] / gap * mag]
        };
        let da = [want[0] - self.a[0], want[1] - self.a[1], want[2] - self.a[2]];
        let da_norm = norm(da);
        let max_da = self.max_jerk * dt;
        let s = if da_norm > max_da { max_da / da_norm } else { 1.0 };
        for i in 0..3 {
            self.a[i] += da[i] * s;
        }
        let a_norm = norm(self.a);
        if a_norm > self.max_accel {
            for i in 0..3 {
                self.a[i] *= self.max_accel / a_norm;
            }
        }
        for i in 0..3 {
            self.v[i] += self.a[i] * dt;
        }
        self.v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::franka::config::ReflexConfig;

    fn safety() -> Safety {
        Safety::new(SafetyConfig {
            workspace_min_m: [0.2, -0.4, 0.1],
            workspace_max_m: [0.7, 0.4, 0.7],
            max_speed_m_s: 0.25,
            max_accel_m_s2: 1.0,
            max_jerk_m_s3: 20.0,
            stale_command_ms: 100,
            lost_link_ms: 100,
            max_contact_force_n: 25.0,
            reflex: ReflexConfig {
                lower_torque_nm: [20.0; 7],
                upper_torque_nm: [20.0; 7],
                lower_force_n: [20.0; 6],
                upper_force_n: [20.0; 6],
            },
        })
    }

    #[test]
    fn non_finite_fast_and_outbound_commands_are_refused() {
        let s = safety();
        let inside = [0.4, 0.0, 0.4];
        assert!(s.check([0.1, 0.0, -0.05], inside, 1.0 / 30.0).is_ok());
        assert!(s.check([f64::NAN, 0.0, 0.0], inside, 1.0 / 30.0).is_err());
        assert!(s.check([0.0, f64::INFINITY, 0.0], inside, 1.0 / 30.0).is_err());
        assert!(s.check([0.2, 0.2, 0.0], inside, 1.0 / 30.0).is_err(), "0.28 m/s");
        // At the floor of the box: down is refused, up is allowed.
        let low = [0.4, 0.0, 0.105];
        assert!(s.check([0.0, 0.0, -0.1], low, 1.0 / 30.0).is_err());
        assert!(s.check([0.0, 0.0, 0.1], low, 1.0 / 30.0).is_ok());
        // Outside already: back in is allowed.
        assert!(s.check([0.1, 0.0, 0.0], [0.15, 0.0, 0.4], 1.0 / 30.0).is_ok());
        assert_eq!(
            s.keep_inside([-0.1, 0.1, 0.0], [0.2, 0.0, 0.4], [0.0; 3]),
            [0.0, 0.1, 0.0]
        );
        // Braking counts: at 0.2 m/s a stop takes 0.02 + 0.01 m, so 2 cm from the top an
        // upward command is refused and the loop brakes.
        let near_top = [0.4, 0.0, 0.68];
        assert!(s.check([0.0, 0.0, 0.2], near_top, 1.0 / 30.0).is_err());
        assert!(s.check([0.0, 0.0, 0.05], near_top, 1.0 / 30.0).is_ok());
        assert_eq!(s.keep_inside([0.0, 0.0, 0.2], near_top, [0.0, 0.0, 0.2])[2], 0.0);
        assert!((s.stopping_distance_m(0.2) - 0.03).abs() < 1e-12);
    }

    #[test]
    fn a_contact_force_over_the_limit_or_not_a_number_stops_the_motion() {
        let s = safety();
        assert_eq!(s.contact_force_problem(0.0), None);
        assert_eq!(s.contact_force_problem(25.0), None, "at the limit it goes on");
        let e = s.contact_force_problem(25.5).unwrap();
        assert!(e.contains("25.5 N") && e.contains("safety.max_contact_force_n"), "{e}");
        assert!(s.contact_force_problem(f64::NAN).is_some());
        assert!(s.contact_force_problem(f64::INFINITY).is_some());
    }

    #[test]
    fn a_teleop_jog_is_confined_to_what_the_check_passes() {
        let s = safety();
        let dt = 1.0 / 30.0;
        // Inside and slow: unchanged.
        assert_eq!(s.confine([0.1, 0.0, -0.05], [0.4, 0.0, 0.4], dt), [0.1, 0.0, -0.05]);
        // Too fast: scaled to the limit, direction kept.
        let v = s.confine([0.3, 0.4, 0.0], [0.4, 0.0, 0.4], dt);
        assert!(
            (norm(v) - 0.25).abs() < 1e-12 && (v[1] / v[0] - 4.0 / 3.0).abs() < 1e-12,
            "{v:?}"
        );
        // Into the top 2 cm away at 0.2 m/s: that axis stops, the others go on, and the
        // check passes what is left.
        let near_top = [0.4, 0.0, 0.68];
        let v = s.confine([0.1, 0.0, 0.2], near_top, dt);
        assert_eq!(v, [0.1, 0.0, 0.0]);
        assert!(s.check(v, near_top, dt).is_ok());
        // Away from the wall is kept; outside, back in is kept.
        assert_eq!(s.confine([0.0, 0.0, -0.2], near_top, dt), [0.0, 0.0, -0.2]);
        assert_eq!(s.confine([0.1, 0.0, 0.0], [0.15, 0.0, 0.4], dt), [0.1, 0.0, 0.0]);
        // Not finite stays not finite, and the check refuses it.
        let v = s.confine([f64::NAN, 0.0, 0.0], [0.4, 0.0, 0.4], dt);
        assert!(s.check(v, [0.4, 0.0, 0.4], dt).is_err());
    }

    #[test]
    fn the_interpolated_velocity_reaches_its_target_within_the_acceleration_and_jerk_limits() {
        let (a_max, j_max, dt) = (1.0, 20.0, 0.001);
        let mut it = Interpolator::new(a_max, j_max);
        let mut prev_a = [0.0; 3];
        let mut reached = None;
        for k in 0..2000 {
            // A step to 0.2 m/s, then a step back to rest at 1 s.
            let target = if k < 1000 { [0.2, -0.1, 0.05] } else { [0.0; 3] };
            it.step(target, dt);
            let a = it.acceleration();
            assert!(norm(a) <= a_max + 1e-9, "tick {k}: |a| {}", norm(a));
            let jerk = norm([
                (a[0] - prev_a[0]) / dt,
                (a[1] - prev_a[1]) / dt,
                (a[2] - prev_a[2]) / dt,
            ]);
            assert!(jerk <= j_max * 1.0001, "tick {k}: jerk {jerk}");
            prev_a = a;
            let v = it.velocity();
            if k < 1000 && reached.is_none() && norm([v[0] - 0.2, v[1] + 0.1, v[2] - 0.05]) < 1e-3 {
                reached = Some(k);
            }
        }
        // 0.23 m/s at 1 m/s^2 with a 20 m/s^3 ramp: about 0.28 s.
        let k = reached.expect("the target speed was reached");
        assert!(k < 400, "reached after {k} ms");
        assert!(norm(it.velocity()) < 1e-3, "back at rest: {:?}", it.velocity());
    }
}
