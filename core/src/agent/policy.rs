//! The contract an agent offers an environment, and the GMM skill as a policy.
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::env::{Action, GripperCommand, Observation, hand_yaw_rad, hand_yaw_rate_toward};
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

/// What a skill is anchored at: its object's reference point alone (the paper: the motion
/// moves with x* but keeps the demos' directions), or the object's pose (the motion also
/// turns with the object about the vertical).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Anchoring {
    #[default]
    Point,
    Pose,
}

impl Anchoring {
    pub fn name(self) -> &'static str {
        match self {
            Anchoring::Point => "point",
            Anchoring::Pose => "pose",
        }
    }
}

impl std::fmt::Display for Anchoring {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Anchoring {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "point" => Ok(Anchoring::Point),
            "pose" => Ok(Anchoring::Pose),
            other => Err(Error::arg("anchoring", format!("`{other}`: expected point or pose"))),
        }
    }
}

/// A GMM skill driving the end effector with its GMR velocity field.
#[derive(Clone, Debug)]
pub struct SkillPolicy {
    source_skill: Skill,
    skill: Skill,
    pub ref_point: RefPointSource,
    /// Pose: at the ground truth the skill's frame also turns with the object's yaw, and the
    /// hand turns with the skill's frame.
    pub anchoring: Anchoring,
    /// The hand's yaw at the episode's start (read at each reset unless given): a
    /// pose-anchored skill turns the hand from it by the skill's frame's yaw (every episode
    /// starts with the hand as the demos held it).
    hand_home_yaw_rad: Option<f64>,
    hand_home_given: bool,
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
            anchoring: Anchoring::Point,
            hand_home_yaw_rad: None,
            hand_home_given: false,
            gripper,
            max_speed_m_s: 0.4,
        }
    }

    /// The same policy, taking `yaw_rad` as the hand's yaw the demos were recorded with (a
    /// policy made again mid-episode, whose first observation has the hand already turned).
    pub fn with_hand_home_yaw_rad(mut self, yaw_rad: f64) -> Self {
        self.hand_home_yaw_rad = Some(yaw_rad);
        self.hand_home_given = true;
        self
    }

    /// The same policy anchored as `anchoring` says.
    pub fn with_anchoring(mut self, anchoring: Anchoring) -> Self {
        self.anchoring = anchoring;
        self
    }

    /// The skill as anchored for the current episode.
    pub fn skill(&self) -> &Skill {
        &self.skill
    }
}

impl Policy for SkillPolicy {
    fn reset(&mut self, first: &Observation) -> Result<()> {
        self.skill = self.source_skill.clone();
        if !self.hand_home_given {
            self.hand_home_yaw_rad = Some(hand_yaw_rad(first.ee_quat_in_world));
        }
        if self.ref_point == RefPointSource::GroundTruth {
            let r = first.ref_point_in_world.ok_or_else(|| {
                Error::arg(
                    "reference point",
                    "the environment has no ground truth; use the demo reference point",
                )
            })?;
            self.skill.set_ref_point_in_world(Vector3::from(r));
            // An object without a heading (a round button) has no yaw: its pose is its point.
            if let (Anchoring::Pose, Some(yaw)) = (self.anchoring, first.ref_yaw_rad) {
                self.skill.set_ref_yaw_rad(yaw);
            }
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
        // Only a pose-anchored skill whose frame is turned turns the hand; unturned, it holds
        // the hand exactly as a point-anchored one does.
        let ee_yaw_rate_rad_s = match (self.anchoring, self.hand_home_yaw_rad) {
            (Anchoring::Pose, Some(home)) if self.skill.ref_yaw_rad() != 0.0 => {
                hand_yaw_rate_toward(home + self.skill.ref_yaw_rad(), hand_yaw_rad(obs.ee_quat_in_world))
            }
            _ => 0.0,
        };
        Ok(Action {
            ee_vel_in_world: [v.x, v.y, v.z],
            ee_yaw_rate_rad_s,
            gripper: self.gripper,
        })
    }
}
