//! Fitting a GMM skill to a dataset, with the BIC of each component count tried and the
//! convergence check of the fitted field.
use std::path::PathBuf;

use kisgmm_core::{
    Components, ConvergenceConfig, DemoDataset, EmConfig, JobConfig, RunDir, Skill, SkillFitConfig, prepare_skill,
    read_fit_selection, select_fit,
};

use crate::error::{Error, Result};
use crate::job::{JobCtx, JobEvent, JobOutcome};

/// Fit a skill to the dataset in `demos` and write it to `out`.
#[derive(Clone, Debug, PartialEq)]
pub struct FitSpec {
    pub demos: PathBuf,
    pub components: Components,
    /// EM restarts per component count.
    pub restarts: usize,
    pub seed: u64,
    pub out: PathBuf,
}

impl FitSpec {
    /// Refuses a skill file that would land inside the dataset (over its manifest, say).
    pub fn validate(&self) -> Result<()> {
        crate::jobs::check_count("restarts", self.restarts, 1000)?;
        let dataset = std::fs::canonicalize(&self.demos).unwrap_or_else(|_| self.demos.clone());
        let parent = self.out.parent().filter(|p| !p.as_os_str().is_empty());
        let out_dir = parent.map_or_else(
            || std::env::current_dir().unwrap_or_default(),
            |p| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf()),
        );
        if out_dir.starts_with(&dataset) {
            return Err(Error::invalid(
                "out",
                format!(
                    "{} lies inside the dataset {}; write the skill elsewhere",
                    self.out.display(),
                    self.demos.display()
                ),
            ));
        }
        Ok(())
    }
}

/// A job config's skill stage in `out`: record its demos into `out/demos` (topping up), fit
/// `demos.fit_candidates` GMMs choosing by rollouts in the job's scene, write `out/skill.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct PrepareSpec {
    pub config: JobConfig,
    pub out: PathBuf,
}

pub(crate) fn prepare(spec: &PrepareSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    let run = RunDir::new(&spec.out);
    run.create()?;
    prepare_skill(&*ctx.bench, &spec.config, &run, &ctx.cancel, &mut |e| {
        ctx.emit(JobEvent::Prepare(e.clone()))
    })?;
    let candidates = read_fit_selection(&run)?;
    Ok(JobOutcome::Prepared {
        kept: candidates.as_deref().and_then(select_fit),
        candidates,
        skill_file: run.skill_path(),
    })
}

pub(crate) fn run(spec: &FitSpec, ctx: &JobCtx) -> Result<JobOutcome> {
    spec.validate()?;
    let data = DemoDataset::load(&spec.demos)?;
    ctx.emit(JobEvent::Log(format!(
        "fitting {} components to {} demos of `{}`",
        spec.components,
        data.demos.len(),
        data.info.skill
    )));
    let cfg = SkillFitConfig {
        components: spec.components,
        em: EmConfig {
            restarts: spec.restarts,
            seed: spec.seed,
            ..EmConfig::default()
        },
    };
    if let Some(m) = &data.marked_ref_point {
        ctx.emit(JobEvent::Log(format!(
            "anchored at the marked reference point ({:.3}, {:.3}, {:.3}) m",
            m.pos_in_world[0], m.pos_in_world[1], m.pos_in_world[2]
        )));
    }
    let demos = data.demos_for_fitting();
    ctx.cancel.check()?;
    let (skill, fit) =
        Skill::fit_with_progress(&data.info.skill, &demos, data.info.control_hz, &cfg, &mut |k, bic| {
            ctx.emit(JobEvent::Fitted { components: k, bic })
        })?;
    ctx.cancel.check()?;
    if let Some(p) = spec.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(p).map_err(|e| Error::io(p, e))?;
    }
    skill.save(&spec.out)?;
    let report = skill.check_convergence(&ConvergenceConfig {
        seed: spec.seed,
        ..ConvergenceConfig::default()
    });
    let s = skill.stats();
    Ok(JobOutcome::Fitted {
        skill_file: spec.out.clone(),
        components: skill.gmm().n_components(),
        bic: s.bic,
        log_likelihood: s.log_likelihood,
        em_iterations: fit.iterations,
        em_converged: fit.converged,
        em_history: fit.history,
        convergence: (report.reached, report.starts()),
    })
}
