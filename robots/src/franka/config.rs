//! A robot's TOML file: where it is, how it is driven, and the limits no command passes.
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// One Franka robot (a Panda or an FR3) and its safety limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub robot: Connection,
    pub safety: SafetyConfig,
    pub start: StartConfig,
}

/// How the robot is reached and driven.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Connection {
    /// The FCI's address: `HOST` or `HOST:PORT` (1337 when left out).
    pub address: String,
    /// Whether the 1 kHz loop insists on a real-time kernel (the FCI wants one on a real
    /// robot; a simulated one on loopback does not).
    #[serde(default)]
    pub realtime: Realtime,
    /// The skill's control rate (the 1 kHz loop interpolates between its commands).
    #[serde(default = "default_control_hz")]
    pub control_hz: f64,
    /// Control steps after which an episode ends.
    #[serde(default = "default_max_steps")]
    pub max_steps: usize,
    /// A Franka Hand on the same host (its port, 1338); none: the gripper command is
    /// ignored and the width reads 0.
    #[serde(default)]
    pub gripper: bool,
}

fn default_control_hz() -> f64 {
    30.0
}

fn default_max_steps() -> usize {
    300
}

/// The FCI's real-time check.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Realtime {
    #[default]
    Enforce,
    Ignore,
}

/// The limits every command meets before it reaches the link, and the 1 kHz loop's own.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// The box the hand (the FCI's end-effector frame, in the robot's base frame) stays in.
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    /// A commanded hand speed above this is refused.
    pub max_speed_m_s: f64,
    /// The 1 kHz interpolation's limits (Franka's own are far higher: 1.7 m/s, 13 m/s^2,
    /// 6500 m/s^3 for a Panda).
    pub max_accel_m_s2: f64,
    pub max_jerk_m_s3: f64,
    /// No command for this long: the hand comes to a smooth stop.
    #[serde(default = "default_stale_ms")]
    pub stale_command_ms: u64,
    /// No state from the robot for this long: the link is lost and the episode stops.
    #[serde(default = "default_lost_link_ms")]
    pub lost_link_ms: u64,
    /// The software contact limit under the robot's reflex: an external force on the hand
    /// (the robot's estimate) above this brakes the hand to rest and stops the episode, the
    /// loop waiting for the operator's recovery.
    #[serde(default = "default_max_contact_force_n")]
    pub max_contact_force_n: f64,
    /// The reflexes the robot itself applies (its collision behaviour).
    pub reflex: ReflexConfig,
}

impl SafetyConfig {
    /// How far `pos_m` is outside the workspace box (m; 0 inside or on its walls).
    pub fn outside_m(&self, pos_m: [f64; 3]) -> f64 {
        (0..3)
            .map(|i| {
                (self.workspace_min_m[i] - pos_m[i])
                    .max(pos_m[i] - self.workspace_max_m[i])
                    .max(0.0)
            })
            .fold(0.0, f64::max)
    }
}

fn default_stale_ms() -> u64 {
    100
}

fn default_lost_link_ms() -> u64 {
    100
}

fn default_max_contact_force_n() -> f64 {
    25.0
}

/// Contact thresholds passed to the robot: above the upper ones it stops in a reflex.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReflexConfig {
    pub lower_torque_nm: [f64; 7],
    pub upper_torque_nm: [f64; 7],
    pub lower_force_n: [f64; 6],
    pub upper_force_n: [f64; 6],
}

/// Where episodes start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartConfig {
    /// The hand's start position in the base frame (a reset moves it there, plus the
    /// episode's start noise).
    pub pos_in_world_m: [f64; 3],
    /// A reset is done when the hand is this close.
    #[serde(default = "default_tolerance")]
    pub tolerance_m: f64,
    /// The speed of the move to the start.
    #[serde(default = "default_approach")]
    pub approach_speed_m_s: f64,
}

fn default_tolerance() -> f64 {
    0.003
}

fn default_approach() -> f64 {
    0.1
}

impl RobotConfig {
    /// Reads and validates `path`; a bad value names the file and the field.
    pub fn load(path: &Path) -> Result<RobotConfig> {
        // The engine's reader names the file and the dotted key of a bad value.
        let cfg: RobotConfig = kisgmm_core::load_toml(path).map_err(Error::Engine)?;
        cfg.validate().map_err(|(field, problem)| Error::Config {
            path: path.to_path_buf(),
            field,
            problem,
        })?;
        Ok(cfg)
    }

    /// Writes the config to `path` (through a temporary file and a rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = toml::to_string_pretty(self).map_err(|e| Error::Config {
            path: path.to_path_buf(),
            field: String::new(),
            problem: format!("cannot encode: {e}"),
        })?;
        kisgmm_core::write_bytes_atomic(path, text.as_bytes()).map_err(Error::Engine)
    }

    /// The first problem: the field and what is wrong with it.
    pub fn validate(&self) -> std::result::Result<(), (String, String)> {
        let bad = |f: &str, p: String| Err((f.to_string(), p));
        let s = &self.safety;
        if self.robot.address.trim().is_empty() {
            return bad("robot.address", "is empty".into());
        }
        if !(self.robot.control_hz.is_finite() && self.robot.control_hz > 0.0 && self.robot.control_hz <= 1000.0) {
            return bad(
                "robot.control_hz",
                format!("{} is not in (0, 1000]", self.robot.control_hz),
            );
        }
        if self.robot.max_steps == 0 {
            return bad("robot.max_steps", "must be at least 1".into());
        }
        for i in 0..3 {
            let (lo, hi) = (s.workspace_min_m[i], s.workspace_max_m[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return bad("safety.workspace_min_m", format!("axis {i}: [{lo}, {hi}] is not a box"));
            }
        }
        // Franka's Cartesian limits (a Panda's, the lower of the two robots').
        for (f, v, max) in [
            (
                "safety.max_speed_m_s",
                s.max_speed_m_s,
                ::franka::rate_limiting::fer::MAX_TRANSLATIONAL_VELOCITY,
            ),
            (
                "safety.max_accel_m_s2",
                s.max_accel_m_s2,
                ::franka::rate_limiting::fer::MAX_TRANSLATIONAL_ACCELERATION,
            ),
            (
                "safety.max_jerk_m_s3",
                s.max_jerk_m_s3,
                ::franka::rate_limiting::fer::MAX_TRANSLATIONAL_JERK,
            ),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= max) {
                return bad(f, format!("{v} is not in (0, {max:.1}] (the robot's own limit)"));
            }
        }
        if !(s.max_contact_force_n.is_finite() && s.max_contact_force_n > 0.0) {
            return bad(
                "safety.max_contact_force_n",
                format!("{} is not a positive force", s.max_contact_force_n),
            );
        }
        if s.stale_command_ms == 0 || s.lost_link_ms == 0 {
            return bad("safety.stale_command_ms", "the timeouts must be positive".into());
        }
        let r = &s.reflex;
        for (f, lo, hi) in [
            (
                "safety.reflex.lower_torque_nm",
                &r.lower_torque_nm[..],
                &r.upper_torque_nm[..],
            ),
            (
                "safety.reflex.lower_force_n",
                &r.lower_force_n[..],
                &r.upper_force_n[..],
            ),
        ] {
            if lo
                .iter()
                .zip(hi)
                .any(|(l, h)| !(l.is_finite() && h.is_finite() && *l > 0.0 && l <= h))
            {
                return bad(
                    f,
                    "each lower threshold must be positive and at most its upper one".into(),
                );
            }
        }
        let p = self.start.pos_in_world_m;
        if (0..3).any(|i| !(p[i] > s.workspace_min_m[i] && p[i] < s.workspace_max_m[i])) {
            return bad("start.pos_in_world_m", format!("{p:?} is outside the workspace box"));
        }
        if !(self.start.tolerance_m > 0.0 && self.start.tolerance_m < 0.05) {
            return bad(
                "start.tolerance_m",
                format!("{} is not in (0, 0.05) m", self.start.tolerance_m),
            );
        }
        if !(self.start.approach_speed_m_s > 0.0 && self.start.approach_speed_m_s <= s.max_speed_m_s) {
            return bad(
                "start.approach_speed_m_s",
                format!("{} is not in (0, safety.max_speed_m_s]", self.start.approach_speed_m_s),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/panda.toml")
    }

    #[test]
    fn the_example_config_loads_and_a_bad_value_names_the_file_and_field() {
        let cfg = RobotConfig::load(&example()).unwrap();
        assert_eq!(cfg.robot.realtime, Realtime::Enforce);
        assert_eq!(cfg.safety.stale_command_ms, 100);
        let dir = std::env::temp_dir().join(format!("kisgmm-robot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = std::fs::read_to_string(example()).unwrap();
        for (from, to, field) in [
            ("max_speed_m_s = 0.25", "max_speed_m_s = 2.5", "safety.max_speed_m_s"),
            (
                "pos_in_world_m = [0.45, 0.0, 0.45]",
                "pos_in_world_m = [0.9, 0.0, 0.45]",
                "start.pos_in_world_m",
            ),
            ("realtime = \"enforce\"", "realtime = \"sometimes\"", "realtime"),
            (
                "max_contact_force_n = 25.0",
                "max_contact_force_n = -1.0",
                "safety.max_contact_force_n",
            ),
        ] {
            let bad = dir.join("bad.toml");
            std::fs::write(&bad, text.replace(from, to)).unwrap();
            let e = RobotConfig::load(&bad).unwrap_err().to_string();
            assert!(e.contains("bad.toml") && e.contains(field), "{from}: {e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
