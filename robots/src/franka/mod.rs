//! The real Franka robot (a Panda or an FR3) over the FCI with franka-rs: a 1 kHz Cartesian
//! velocity loop on a thread of its own that follows the skill's 30 Hz commands with
//! jerk-limited interpolation, a safety layer every command passes, and the env contract on
//! top (`FrankaEnv`).
mod config;
mod env;
mod episode;
mod link;
mod motion;

pub use config::{Connection, Realtime, ReflexConfig, RobotConfig, SafetyConfig, StartConfig};
pub use env::{DemoRecorder, FrankaEnv, OperatorVerdict, ReachDetector, RobotReport, SuccessDetector, Verdict};
pub use episode::{EpisodeLog, EpisodeOutcome, LoggedStep, run_logged_episode};
pub use link::{ArmState, Peaks, Recovery, recover};
pub use motion::{Interpolator, Safety};
