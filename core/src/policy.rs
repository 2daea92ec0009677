//! Policies and their evaluation: the contract an agent offers an environment, the GMM skill
//! as a policy, and the trial loop that measures success rates.
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::env::{Action, Env, GripperCommand, Observation, ResetOptions};
use crate::error::{Error, Result};
use crate::skill::Skill;

/// Something that acts in an environment.
pub trait Policy {
    /// Called after each reset with the first observation.
    fn reset(&mut self, first: &Observation) -> Result<()>;
    fn act(&mut self, obs: &Observation) -> Result<Action>;
}

/// Where a skill's reference point comes from at run time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RefPointSource {
    /// The scene's ground truth (a source scene, or a baseline that is given it).
    GroundTruth,
    /// The reference point stored with the skill (from the source demos).
    Demo,
}

impl std::str::FromStr for RefPointSource {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "ground-truth" => Ok(RefPointSource::GroundTruth),
            "demo" => Ok(RefPointSource::Demo),
            other => Err(Error::arg(
                "reference point",
                format!("`{other}`: expected ground-truth or demo"),
            )),
        }
    }
}

/// A GMM skill driving the end effector with its GMR velocity field.
#[derive(Clone, Debug)]
pub struct SkillPolicy {
    source_skill: Skill,
    skill: Skill,
    pub ref_point: RefPointSource,
    pub gripper: GripperCommand,
    /// Commands are capped at this speed.
    pub max_speed_m_s: f64,
}

impl SkillPolicy {
    pub fn new(skill: Skill, ref_point: RefPointSource, gripper: GripperCommand) -> Self {
        SkillPolicy {
            source_skill: skill.clone(),
            skill,
            ref_point,
            gripper,
            max_speed_m_s: 0.4,
        }
    }

    /// The skill as anchored for the current episode.
    pub fn skill(&self) -> &Skill {
        &self.skill
    }
}

impl Policy for SkillPolicy {
    fn reset(&mut self, first: &Observation) -> Result<()> {
        self.skill = self.source_skill.clone();
        if self.ref_point == RefPointSource::GroundTruth {
            let r = first.ref_point_in_world.ok_or_else(|| {
                Error::arg(
                    "reference point",
                    "the environment has no ground truth; use the demo reference point",
                )
            })?;
            self.skill.set_ref_point_in_world(Vector3::from(r));
        }
        Ok(())
    }

    fn act(&mut self, obs: &Observation) -> Result<Action> {
        let v = self.skill.velocity(&Vector3::from(obs.ee_pos_in_world));
        let n = v.norm();
        let v = if n > self.max_speed_m_s {
            v * (self.max_speed_m_s / n)
        } else {
            v
        };
        if !v.iter().all(|x| x.is_finite()) {
            return Err(Error::Numerical("the skill produced a non-finite velocity".into()));
        }
        Ok(Action {
            ee_vel_in_world: [v.x, v.y, v.z],
            gripper: self.gripper,
        })
    }
}

/// One trial's outcome.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialResult {
    pub seed: u64,
    pub success: bool,
    pub steps: usize,
}

/// Success over trials, with a 95% Wilson interval.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub success_rate: f64,
    pub ci95: [f64; 2],
    pub trials: Vec<TrialResult>,
}

/// The 95% Wilson score interval of `k` successes in `n` trials.
pub fn wilson_interval(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (n, p, z) = (n as f64, k as f64 / n as f64, 1.959_963_984_540_054);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

/// Runs `trials` episodes with seeds `seed, seed + 1, ...`, calling `progress` after each.
pub fn evaluate(
    env: &mut dyn Env,
    policy: &mut dyn Policy,
    trials: usize,
    seed: u64,
    options: &ResetOptions,
    progress: &mut dyn FnMut(&TrialResult),
) -> Result<EvalReport> {
    let mut results = Vec::with_capacity(trials);
    for t in 0..trials {
        let s = seed + t as u64;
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
        progress(&result);
        results.push(result);
    }
    let k = results.iter().filter(|r| r.success).count();
    Ok(EvalReport {
        success_rate: if trials == 0 { 0.0 } else { k as f64 / trials as f64 },
        ci95: wilson_interval(k, trials),
        trials: results,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_reference_values() {
        // 37 of 50: the Wilson interval is (0.6045, 0.8413).
        let [lo, hi] = wilson_interval(37, 50);
        assert!((lo - 0.6045).abs() < 1e-3 && (hi - 0.8413).abs() < 1e-3, "{lo} {hi}");
        assert_eq!(wilson_interval(0, 0), [0.0, 1.0]);
        let [lo, hi] = wilson_interval(10, 10);
        assert!(hi > 1.0 - 1e-12 && (lo - 0.7225).abs() < 1e-3, "{lo}");
    }
}
