//! The contract an agent offers an environment, and the GMM skill as a policy.
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::env::{Action, GripperCommand, Observation};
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
