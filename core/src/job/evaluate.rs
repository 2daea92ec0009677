//! Evaluating a skill or a trained job in a scene, grounded as asked. Whatever is not
//! grounded at the ground truth meets the scene as a target: wrapped in a [`TargetEnv`], its
//! ground truth kept aside only to measure KEY. The protocol's cells and the front-ends'
//! evaluations all go through [`evaluate_in_scene`].
use crate::agent::{Anchoring, EvalReport, RefPointSource, SkillPolicy, TrialResult, evaluate};
use crate::env::{CancelToken, Env, GripperCommand, GroundTruthProbe, ResetOptions, TargetEnv};
use crate::error::Result;
use crate::job::config::Grounding;
use crate::job::train::TrainJob;
use crate::skill::Skill;

/// What an evaluation rolls out.
pub enum Evaluee<'a> {
    /// A GMM skill alone, anchored at the scene's ground truth or its demos' reference point.
    Skill {
        skill: &'a Skill,
        ref_point: RefPointSource,
        anchoring: Anchoring,
        gripper: GripperCommand,
    },
    /// A trained job with its checkpoint loaded, grounded as asked.
    Job {
        job: &'a mut TrainJob,
        grounding: Grounding,
    },
}

impl Evaluee<'_> {
    /// Whether the evaluation hands the agent the scene's ground truth.
    pub fn uses_ground_truth(&self) -> bool {
        match self {
            Evaluee::Skill { ref_point, .. } => *ref_point == RefPointSource::GroundTruth,
            Evaluee::Job { grounding, .. } => *grounding == Grounding::GroundTruth,
        }
    }
}

/// The evaluation of `what` over `trials` seeded episodes in `env` (seeds `seed`, `seed + 1`,
/// ...), calling `on_trial` after each; stops with `Error::Cancelled` between trials once
/// `cancel` is raised.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_in_scene(
    env: Box<dyn Env>,
    what: Evaluee<'_>,
    trials: usize,
    seed: u64,
    options: &ResetOptions,
    cancel: &CancelToken,
    on_trial: &mut dyn FnMut(&TrialResult),
) -> Result<EvalReport> {
    let given_ground_truth = what.uses_ground_truth();
    let roll_out = |env: &mut dyn Env, probe: Option<GroundTruthProbe>| match what {
        Evaluee::Skill {
            skill,
            ref_point,
            anchoring,
            gripper,
        } => {
            let mut policy = SkillPolicy::new(skill.clone(), ref_point, gripper).with_anchoring(anchoring);
            evaluate(env, &mut policy, trials, seed, options, cancel, on_trial)
        }
        Evaluee::Job { job, grounding } => {
            job.set_ground_truth_probe(probe);
            let report = job.evaluate(env, trials, seed, options, grounding, cancel, on_trial);
            job.set_ground_truth_probe(None);
            report
        }
    };
    if given_ground_truth {
        let mut env = env;
        roll_out(&mut env, None)
    } else {
        let (mut target, probe) = TargetEnv::new(env);
        roll_out(&mut target, Some(probe))
    }
}
