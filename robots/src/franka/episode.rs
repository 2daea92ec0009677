//! An episode on the robot, kept whatever happens: every step's observation and command go
//! into a JSON file beside the run (through a temporary file and a rename), and an episode
//! cut short by a lost link, a reflex or a refused command is saved as aborted with the
//! reason.
use std::path::Path;

use kisgmm_core::{Env, Policy, ResetOptions};

use crate::franka::env::{FrankaEnv, Verdict};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// How an episode ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "reason")]
pub enum EpisodeOutcome {
    Success,
    Failure,
    /// The operator asked for the episode again: it does not count.
    Redo,
    /// Stopped by an error (the link, a reflex, a refusal): the steps up to it are kept.
    Aborted(String),
}

/// One step as logged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoggedStep {
    pub t_secs: f64,
    pub ee_pos_in_world: [f64; 3],
    pub joint_pos_rad: Vec<f64>,
    pub gripper_width_m: f64,
    /// The command given at this observation (none at the last).
    pub ee_vel_cmd: Option<[f64; 3]>,
}

/// A whole episode's log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLog {
    pub episode: usize,
    pub seed: u64,
    pub control_hz: f64,
    pub outcome: EpisodeOutcome,
    pub steps: Vec<LoggedStep>,
}

impl EpisodeLog {
    pub fn load(path: &Path) -> Result<EpisodeLog> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::Config {
            path: path.to_path_buf(),
            field: String::new(),
            problem: e.to_string(),
        })?;
        serde_json::from_str(&text).map_err(|e| Error::Config {
            path: path.to_path_buf(),
            field: format!("line {}", e.line()),
            problem: e.to_string(),
        })
    }
}

/// Runs episode `episode` of `policy` on the robot (reset with `seed`), writing its log to
/// `path` at the end however it ends. The log's own write failing is the error returned;
/// an aborted episode is an `Ok` whose outcome says why. `started` is called once the hand
/// is at the start and the episode runs (the moment an operator judges from). The env's
/// cancel ([`FrankaEnv::set_cancel`]) stops the hand and aborts the episode, in its reset
/// or at a step.
pub fn run_logged_episode(
    env: &mut FrankaEnv,
    policy: &mut dyn Policy,
    episode: usize,
    seed: u64,
    options: &ResetOptions,
    path: &Path,
    started: &dyn Fn(),
) -> kisgmm_core::Result<EpisodeLog> {
    let hz = env.control_hz();
    let mut log = EpisodeLog {
        episode,
        seed,
        control_hz: hz,
        outcome: EpisodeOutcome::Failure,
        steps: Vec::new(),
    };
    let mut run = |log: &mut EpisodeLog| -> kisgmm_core::Result<EpisodeOutcome> {
        let mut obs = env.reset(seed, options)?;
        policy.reset(&obs)?;
        started();
        for step in 0..env.max_steps() {
            let action = policy.act(&obs)?;
            log.steps.push(LoggedStep {
                t_secs: step as f64 / hz,
                ee_pos_in_world: obs.ee_pos_in_world,
                joint_pos_rad: obs.joint_pos_rad.clone(),
                gripper_width_m: obs.gripper_width_m,
                ee_vel_cmd: Some(action.ee_vel_in_world),
            });
            let r = env.step(&action)?;
            obs = r.observation;
            if r.done {
                log.steps.push(LoggedStep {
                    t_secs: (step + 1) as f64 / hz,
                    ee_pos_in_world: obs.ee_pos_in_world,
                    joint_pos_rad: obs.joint_pos_rad.clone(),
                    gripper_width_m: obs.gripper_width_m,
                    ee_vel_cmd: None,
                });
                return Ok(match env.verdict() {
                    Some(Verdict::Success) => EpisodeOutcome::Success,
                    Some(Verdict::Redo) => EpisodeOutcome::Redo,
                    Some(Verdict::Failure) | None => EpisodeOutcome::Failure,
                });
            }
        }
        Ok(EpisodeOutcome::Failure)
    };
    log.outcome = match run(&mut log) {
        Ok(o) => o,
        Err(kisgmm_core::Error::Cancelled) => EpisodeOutcome::Aborted("cancelled by the operator".into()),
        Err(e) => {
            // Whatever stopped it, the hand is told to stand (a dead link ignores it).
            env.hold();
            EpisodeOutcome::Aborted(e.to_string())
        }
    };
    let json = serde_json::to_vec_pretty(&log).map_err(|e| Error::Config {
        path: path.to_path_buf(),
        field: String::new(),
        problem: format!("cannot encode the episode log: {e}"),
    })?;
    kisgmm_core::write_bytes_atomic(path, &json)?;
    Ok(log)
}
