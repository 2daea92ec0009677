//! Refinement in a target scene: a trained KIS-GMM run continued where the scene gives no
//! ground truth, SAC learning from sparse success and KEY from its own pseudo-labels.
use std::path::PathBuf;

use kisgmm_core::{CheckpointRef, JobConfig, Method, RunDir, Skill};

use crate::error::{Error, Result};
use crate::job::{JobCtx, JobOutcome};
use crate::jobs::check_count;
use crate::recording::RerunSpec;

/// Refine the KIS-GMM run `source` (its checkpoint `checkpoint`) in `scene`, writing the
/// refinement run to `out` (continued where `out` holds one).
#[derive(Clone, Debug, PartialEq)]
pub struct RefineSpec {
    pub source: PathBuf,
    pub checkpoint: CheckpointRef,
    pub scene: String,
    pub episodes: usize,
    pub eval_every: usize,
    pub eval_trials: usize,
    pub checkpoint_every: usize,
    pub out: PathBuf,
    /// Stop after this many more episodes (the run stays resumable).
    pub stop_after: Option<usize>,
    /// Record the refinement for the rerun viewer (as a training run's).
    pub rerun: Option<RerunSpec>,
}

impl RefineSpec {
    pub fn validate(&self) -> Result<()> {
        check_count("episodes", self.episodes, kisgmm_core::MAX_TRAIN_EPISODES)?;
        check_count("eval_every", self.eval_every, kisgmm_core::MAX_TRAIN_EPISODES)?;
        check_count("eval_trials", self.eval_trials, kisgmm_core::MAX_TRIALS)?;
        check_count(
            "checkpoint_every",
            self.checkpoint_every,
            kisgmm_core::MAX_TRAIN_EPISODES,
        )
    }
}

pub(crate) fn run(spec: &RefineSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    spec.validate()?;
    let source = RunDir::new(&spec.source);
    let run = RunDir::new(&spec.out);
    let cfg = if run.holds_run() {
        JobConfig::load(&run.config_path())?
    } else {
        let mut cfg = JobConfig::load(&source.config_path())?;
        if cfg.train.method != Method::KisGmm {
            return Err(Error::invalid(
                "source",
                format!(
                    "{} trained {}; refinement in a target scene needs a kis-gmm run (KEY gives its pseudo-labels)",
                    spec.source.display(),
                    cfg.train.method
                ),
            ));
        }
        cfg.scene = spec.scene.clone();
        cfg.train.episodes = spec.episodes;
        cfg.train.eval_every = spec.eval_every;
        cfg.train.eval_trials = spec.eval_trials;
        cfg.train.checkpoint_every = spec.checkpoint_every.min(spec.eval_every);
        run.create()?;
        cfg.save(&run.config_path())?;
        crate::provenance::write_run_record(
            run.path(),
            &cfg,
            &serde_json::json!({ "source": spec.source, "checkpoint": spec.checkpoint.to_string() }),
        )?;
        cfg
    };
    let skill = Skill::load(&source.skill_path())?;
    if !run.skill_path().exists() {
        skill.save(&run.skill_path())?;
    }
    let from = source.checkpoint(&spec.checkpoint)?;
    let title = format!(
        "refine {} in {} -> {}",
        spec.source.display(),
        spec.scene,
        spec.out.display()
    );
    crate::jobs::train::train_run(
        &cfg,
        &run,
        spec.stop_after,
        Some((&skill, &from)),
        spec.rerun.as_ref(),
        &title,
        ctx,
    )
}
