//! Measuring success: seeded trials of a policy, their outcomes, and the report every
//! evaluation gives (a skill alone, a trained job, a protocol cell).
use serde::{Deserialize, Serialize};

use crate::agent::policy::Policy;
use crate::env::{CancelToken, Env, ResetOptions};
use crate::error::{Error, Result};
use crate::math::wilson_interval;

/// One trial's (or training episode's) outcome.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialResult {
    pub seed: u64,
    pub success: bool,
    pub steps: usize,
}

/// KEY's accuracy on an evaluation's frames, measured against the ground truth (which a
/// target env withholds from the agent and only the harness sees). All None without KEY.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyAccuracy {
    /// Mean 3-D error (m) on the frames with the point in view.
    pub error_m: Option<f64>,
    /// Share of frames where KEY's presence agrees with the point being in view.
    pub presence_accuracy: Option<f64>,
    /// Mean 3-D error (m) of the running average that grounds a KEY-grounded skill.
    pub anchor_error_m: Option<f64>,
    /// Mean error (rad) of the handle's yaw read around the running average, where a
    /// pose-anchored skill is grounded at KEY and the object has a heading.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_error_rad: Option<f64>,
}

/// Success over trials, with a 95% Wilson interval, and KEY's accuracy where it ran.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub success_rate: f64,
    pub ci95: [f64; 2],
    pub trials: Vec<TrialResult>,
    #[serde(default)]
    pub key: KeyAccuracy,
}

impl EvalReport {
    /// The report of `trials` (a success rate of 0 when there are none).
    pub fn new(trials: Vec<TrialResult>, key: KeyAccuracy) -> EvalReport {
        let n = trials.len();
        let k = trials.iter().filter(|r| r.success).count();
        EvalReport {
            success_rate: k as f64 / n.max(1) as f64,
            ci95: wilson_interval(k, n),
            trials,
            key,
        }
    }

    pub fn successes(&self) -> usize {
        self.trials.iter().filter(|r| r.success).count()
    }
}

/// The most trials one evaluation may ask for (a million 64-step episodes is days of
/// simulation; more is a typo).
pub const MAX_TRIALS: usize = 1_000_000;

/// Checks a number of trials asked for (an argument, a config's `eval_trials`).
pub fn check_trials(key: &str, trials: usize) -> Result<()> {
    if (1..=MAX_TRIALS).contains(&trials) {
        Ok(())
    } else {
        Err(Error::setting(key, format!("{trials}: must lie in 1..={MAX_TRIALS}")))
    }
}

/// Runs `trials` episodes with seeds `seed, seed + 1, ...`, calling `on_trial` after each;
/// stops with `Error::Cancelled` between trials once `cancel` is raised.
pub fn evaluate(
    env: &mut dyn Env,
    policy: &mut dyn Policy,
    trials: usize,
    seed: u64,
    options: &ResetOptions,
    cancel: &CancelToken,
    on_trial: &mut dyn FnMut(&TrialResult),
) -> Result<EvalReport> {
    check_trials("trials", trials)?;
    let mut results = Vec::with_capacity(trials);
    for t in 0..trials {
        cancel.check()?;
        let s = seed.wrapping_add(t as u64);
        let mut obs = env.reset(s, options)?;
        policy.reset(&obs)?;
        let mut result = TrialResult {
            seed: s,
            success: false,
            steps: 0,
        };
        for step in 0..env.max_steps() {
            let r = env.step(&policy.act(&obs)?)?;
            result.steps = step + 1;
            obs = r.observation;
            if r.success {
                result.success = true;
            }
            if r.done {
                break;
            }
        }
        on_trial(&result);
        results.push(result);
    }
    Ok(EvalReport::new(results, KeyAccuracy::default()))
}
