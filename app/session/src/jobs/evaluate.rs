//! Evaluating a skill file or a trained run's checkpoint in a scene over seeded trials.
//! Whatever is not given the ground truth meets the scene as a target (the engine's
//! `evaluate_in_scene`), its ground truth kept aside only to measure KEY.
use std::path::PathBuf;

use kisgmm_core::{
    Anchoring, CheckpointRef, DecisionWatch, Env, Evaluee, Grounding, KeyWatch, Method, RefPointSource, ResetOptions,
    RunDir, Skill, SkillKind, TrainJob, evaluate_in_scene,
};

use crate::error::{Error, Result};
use crate::job::{JobCtx, JobEvent, JobOutcome, Unit};
use crate::jobs::{check_count, check_distance};
use crate::recording::{Driver, Episodes, RecordedEnv, Recording, RecordingKind, RerunSpec};
use crate::watch::{Watch, WatchedEnv};

/// What is evaluated.
#[derive(Clone, Debug, PartialEq)]
pub enum PolicySpec {
    /// A GMM skill file, anchored at the scene's ground truth or its demos' reference point.
    Gmm {
        skill_file: PathBuf,
        ref_point: RefPointSource,
    },
    /// A trained run's checkpoint. `method` must be the run's. SAC-GMM is anchored at the
    /// ground truth or the demos' reference point (`ref_point`); KIS-GMM and KEY-GMM at KEY.
    Run {
        run: PathBuf,
        checkpoint: CheckpointRef,
        method: Method,
        ref_point: RefPointSource,
    },
}

impl PolicySpec {
    /// Where the evaluated skill is anchored.
    pub fn grounding(&self) -> Grounding {
        let at = |r: &RefPointSource| match r {
            RefPointSource::GroundTruth => Grounding::GroundTruth,
            RefPointSource::Demo => Grounding::Demo,
        };
        match self {
            PolicySpec::Gmm { ref_point, .. } => at(ref_point),
            PolicySpec::Run {
                method: Method::SacGmm,
                ref_point,
                ..
            } => at(ref_point),
            PolicySpec::Run { .. } => Grounding::Key,
        }
    }

    /// `gmm`, or the run's method.
    pub fn name(&self) -> &'static str {
        match self {
            PolicySpec::Gmm { .. } => "gmm",
            PolicySpec::Run { method, .. } => method.name(),
        }
    }
}

/// Evaluate `policy` for `skill` in `scene` over `trials` trials from episode seed `seed`.
#[derive(Clone, Debug, PartialEq)]
pub struct EvaluateSpec {
    pub scene: String,
    /// The skill; None: the skill file's or the run's. Given, it must agree with them.
    pub skill: Option<SkillKind>,
    pub policy: PolicySpec,
    /// At the object's point (the paper's skills) or its pose (the skill's frame turned with
    /// the object's yaw: the ground truth's, or read around KEY's point).
    pub anchoring: Anchoring,
    pub trials: usize,
    pub seed: u64,
    pub options: ResetOptions,
    /// Send each step rendered, at the control rate, to a watching front-end (simulated
    /// scenes only).
    pub watch: Option<Watch>,
    /// Record the trials for the rerun viewer (simulated scenes only).
    pub rerun: Option<RerunSpec>,
}

impl EvaluateSpec {
    pub(crate) fn title(&self) -> String {
        format!(
            "evaluate {} in {} over {} trials",
            self.policy.name(),
            self.scene,
            self.trials
        )
    }

    pub fn validate(&self) -> Result<()> {
        check_count("trials", self.trials, kisgmm_core::MAX_TRIALS)?;
        if self.anchoring == Anchoring::Pose && self.policy.grounding() == Grounding::Demo {
            return Err(Error::invalid(
                "anchoring",
                "pose needs the object's yaw, which the demos' reference point does not give: ground the skill at the ground truth or at KEY (kis-gmm, key-gmm)",
            ));
        }
        if let Some(r) = &self.rerun {
            r.validate()?;
        }
        check_distance("start_noise_m", self.options.start_noise_m)?;
        check_distance("ref_point_noise_m", self.options.ref_point_noise_m)
    }

    /// The skill the policy is for, checked against the one asked for.
    fn skill_of(&self, found: SkillKind, source: &std::path::Path) -> Result<SkillKind> {
        match self.skill {
            Some(asked) if asked != found => Err(Error::invalid(
                "skill",
                format!("{} is a {found} skill, not a {asked} one", source.display()),
            )),
            _ => Ok(found),
        }
    }
}

pub(crate) fn run(spec: &EvaluateSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    spec.validate()?;
    let mut rec = None;
    let outcome = evaluate(spec, &mut rec, ctx);
    // What was recorded is kept whether or not the evaluation finished.
    let finished = rec.as_ref().map_or(Ok(()), Recording::finish);
    let outcome = outcome?;
    finished?;
    Ok(outcome)
}

/// Opens the recording once the policy has loaded (a skill file or run that does not load
/// leaves no recording behind).
fn open_recording<'a>(spec: &EvaluateSpec, slot: &'a mut Option<Recording>) -> Result<Option<&'a Recording>> {
    if let Some(r) = &spec.rerun {
        *slot = Some(Recording::open(&r.sink, &spec.title(), RecordingKind::Episodes)?);
    }
    Ok(slot.as_ref())
}

fn evaluate(spec: &EvaluateSpec, slot: &mut Option<Recording>, ctx: &JobCtx) -> Result<JobOutcome> {
    let grounding = spec.policy.grounding();
    let trials = spec.trials;
    ctx.progress(0, trials, Unit::Trials);
    let mut trial = 0;
    let mut on_trial = |r: &kisgmm_core::TrialResult| {
        trial += 1;
        ctx.emit(JobEvent::Trial {
            trial,
            trials,
            result: r.clone(),
        });
        ctx.progress(trial, trials, Unit::Trials);
    };
    let (skill, report) = match &spec.policy {
        PolicySpec::Gmm { skill_file, ref_point } => {
            let s = Skill::load(skill_file)?;
            let kind: SkillKind = s
                .name()
                .parse()
                .map_err(|e: kisgmm_core::Error| Error::invalid(format!("{}", skill_file.display()), e.to_string()))?;
            let kind = spec.skill_of(kind, skill_file)?;
            let rec = open_recording(spec, slot)?;
            let driver = Driver::Skill(s.clone(), *ref_point);
            let env = scene_env(spec, kind, &KeyWatch::default(), rec.map(|r| (r, driver)), ctx)?;
            let what = Evaluee::Skill {
                skill: &s,
                ref_point: *ref_point,
                anchoring: spec.anchoring,
                gripper: kind.gripper(),
            };
            (
                kind,
                evaluate_in_scene(env, what, trials, spec.seed, &spec.options, &ctx.cancel, &mut on_trial)?,
            )
        }
        PolicySpec::Run {
            run,
            checkpoint,
            method,
            ..
        } => {
            let (mut job, cfg) = TrainJob::open(&RunDir::new(run), checkpoint)?;
            job.set_anchoring(spec.anchoring, cfg.skill);
            if cfg.train.method != *method {
                return Err(Error::invalid(
                    "policy",
                    format!("{} trained {}, not {method}", run.display(), cfg.train.method),
                ));
            }
            let kind = spec.skill_of(cfg.skill, run)?;
            let rec = open_recording(spec, slot)?;
            let key = KeyWatch::default();
            if spec.watch.is_some() || rec.is_some() {
                job.set_key_watch(Some(key.clone()));
            }
            let decisions = DecisionWatch::default();
            if rec.is_some() {
                job.set_decision_watch(Some(decisions.clone()));
            }
            let driver = Driver::Agent {
                decisions,
                key: key.clone(),
            };
            let env = scene_env(spec, kind, &key, rec.map(|r| (r, driver)), ctx)?;
            let what = Evaluee::Job {
                job: &mut job,
                grounding,
            };
            (
                kind,
                evaluate_in_scene(env, what, trials, spec.seed, &spec.options, &ctx.cancel, &mut on_trial)?,
            )
        }
    };
    Ok(JobOutcome::Evaluated {
        skill,
        grounding,
        report,
    })
}

/// The evaluation's scene: the workbench's, or a simulated one sending its frames to a
/// watching front-end, recording its trials, or both.
fn scene_env(
    spec: &EvaluateSpec,
    kind: SkillKind,
    key: &KeyWatch,
    recording: Option<(&Recording, Driver)>,
    ctx: &JobCtx,
) -> Result<Box<dyn Env>> {
    let sim = || kisgmm_sims::SimWorkbench::default().sim_env(&spec.scene, kind);
    let watched =
        |w: &Watch| -> Result<WatchedEnv> { Ok(WatchedEnv::new(sim()?, w.clone(), key.clone(), ctx.emitter())) };
    let every = spec.rerun.as_ref().map_or(1, |r| r.every);
    let trials = || Episodes::Trials { every, next: 0 };
    Ok(match (&spec.watch, recording) {
        (None, None) => ctx.bench.env(&spec.scene, kind)?,
        (Some(w), None) => Box::new(watched(w)?),
        (None, Some((rec, driver))) => Box::new(RecordedEnv::with(sim()?, rec.clone(), trials(), Some(driver))),
        (Some(w), Some((rec, driver))) => Box::new(RecordedEnv::with(watched(w)?, rec.clone(), trials(), Some(driver))),
    })
}

/// What the KEY of the run in `run` (its checkpoint `which`) reads in one wrist frame of its
/// `skill`'s scene: its prediction and heatmap, for a front-end or `kisgmm render` to draw
/// over the image (a quick look, not a job: nothing is rolled out). None where the run trains
/// no KEY; an error where it trained another skill (its KEY looks for another object).
pub fn key_reading(
    run: &std::path::Path,
    which: &CheckpointRef,
    skill: SkillKind,
    frame: &kisgmm_core::CameraFrame,
) -> Result<Option<kisgmm_core::KeyView>> {
    let (job, cfg) = TrainJob::open(&RunDir::new(run), which)?;
    if cfg.skill != skill {
        return Err(Error::invalid(
            "skill",
            format!("{} trained the {} skill, not the {skill}", run.display(), cfg.skill),
        ));
    }
    Ok(job.key_view(frame)?)
}
