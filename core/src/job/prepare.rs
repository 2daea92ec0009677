//! A job's skill stage: record its demos and fit the GMM, choosing among several EM fits by
//! rolling each out in the job's scene.
use serde::{Deserialize, Serialize};

use crate::agent::{RefPointSource, SkillPolicy, evaluate};
use crate::data::DemoDataset;
use crate::env::{CancelToken, RecordSummary, ResetOptions, Workbench};
use crate::error::{Error, Result};
use crate::job::config::JobConfig;
use crate::job::run_dir::RunDir;
use crate::skill::{EmConfig, Skill, SkillFitConfig};

/// Seeds of the rollouts that choose among GMM fits (apart from every evaluation's).
pub const FIT_SELECTION_SEED: u64 = 3_000_000;

/// What [`prepare_skill`] spent in its scene, beside the skill in `skill-preparation.json`:
/// the demos recorded and the rollouts that chose among GMM fits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkillPreparation {
    pub episodes: usize,
    pub wall_secs: f64,
}

impl SkillPreparation {
    /// The record in a run folder (None where the skill was prepared before such records).
    pub fn load(run: &RunDir) -> Result<Option<SkillPreparation>> {
        crate::data::fsio::read_json_if_exists(&run.skill_preparation_path())
    }
}

/// One GMM fit tried by [`prepare_skill`], and its success in the selection rollouts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitCandidate {
    pub fit_seed: u64,
    pub success_rate: f64,
    /// The fit's log-likelihood of the demos (nats, summed over samples); absent in
    /// selections written before it was recorded.
    #[serde(default)]
    pub log_likelihood: Option<f64>,
}

/// Fits whose log-likelihoods of the demos differ by less than this (nats, over the whole
/// dataset) count as the same fit: EM seeds that reach the same optimum differ by hundredths
/// of a nat (measured on table 1's drawer and door fits: 0.006-0.02).
pub const LOG_LIKELIHOOD_TIE_NATS: f64 = 1.0;

/// The fit [`prepare_skill`] keeps: the most successful in the selection rollouts; among
/// equally successful ones the one that explains the demos best, by more than
/// [`LOG_LIKELIHOOD_TIE_NATS`] (else the first). Undisplaced rollouts at the ground truth
/// cannot tell apart fits that all succeed, but their fields differ off the demonstrated
/// path. Measured on table 1's door, demo seed 1000: fits 7, 14, 16 and 18 all scored 100% in
/// the 30 selection rollouts; their log-likelihoods are 10811 / 10864 / 10671 / 10811 and at
/// the ground truth with the desk displaced hard they succeed 70 / 98 / 14 / 68% (50 trials);
/// the first of them (which keeping the first of equals would choose) scored 41% in table 2's KIS-GMM cell.
pub fn select_fit(candidates: &[FitCandidate]) -> Option<usize> {
    let ll = |c: &FitCandidate| c.log_likelihood.unwrap_or(f64::NEG_INFINITY);
    let mut best: Option<usize> = None;
    for (i, c) in candidates.iter().enumerate() {
        let better = match best {
            None => true,
            Some(b) => {
                let b = &candidates[b];
                c.success_rate > b.success_rate
                    || (c.success_rate == b.success_rate && ll(c) > ll(b) + LOG_LIKELIHOOD_TIE_NATS)
            }
        };
        if better {
            best = Some(i);
        }
    }
    best
}

/// Progress of a skill stage.
#[derive(Clone, Debug, PartialEq)]
pub enum PrepareEvent {
    /// A demo was recorded (the recording so far).
    Demo(RecordSummary),
    /// GMM fit `index` of `of` was rolled out.
    Fit {
        index: usize,
        of: usize,
        candidate: FitCandidate,
    },
}

/// Records the job's demos into the run's `demos/` (topping up an interrupted recording) and
/// fits the skill into its `skill.json`, once. With `demos.fit_candidates` > 1 the fits are
/// rolled out in the job's scene and the best is kept; `skill-selection.json` lists them.
/// Stops with `Error::Cancelled` between demos and fits once `cancel` is raised (the demos
/// recorded stay; the fits are made again).
pub fn prepare_skill(
    bench: &dyn Workbench,
    cfg: &JobConfig,
    run: &RunDir,
    cancel: &CancelToken,
    on_event: &mut dyn FnMut(&PrepareEvent),
) -> Result<Skill> {
    let skill_path = run.skill_path();
    if skill_path.exists() {
        return Skill::load(&skill_path);
    }
    // Its wall time leaves out the time it waited paused.
    let (started, waited_before) = (std::time::Instant::now(), cancel.waited());
    let demos = run.demos_dir();
    bench.record_demos(&cfg.scene, cfg.skill, &cfg.demos.request(), &demos, cancel, &mut |r| {
        on_event(&PrepareEvent::Demo(*r))
    })?;
    let data = DemoDataset::load(&demos)?;
    let components = cfg.components()?;
    let fit = |i: u64| -> Result<Skill> {
        let fit = SkillFitConfig {
            components,
            em: EmConfig {
                seed: cfg.demos.fit_seed + i,
                ..EmConfig::default()
            },
        };
        Ok(Skill::fit(&data.info.skill, &data.demos, data.info.control_hz, &fit)?.0)
    };
    let n = cfg.demos.fit_candidates.max(1);
    let skill = if n == 1 {
        fit(0)?
    } else {
        let mut env = bench.env(&cfg.scene, cfg.skill)?;
        let mut fits = Vec::new();
        let mut tried = Vec::new();
        for i in 0..n {
            cancel.check()?;
            let skill = fit(i as u64)?;
            let mut policy = SkillPolicy::new(skill.clone(), RefPointSource::GroundTruth, cfg.skill.gripper());
            let rate = evaluate(
                &mut env,
                &mut policy,
                cfg.demos.select_trials,
                FIT_SELECTION_SEED,
                &ResetOptions::default(),
                cancel,
                &mut |_| {},
            )?
            .success_rate;
            let candidate = FitCandidate {
                fit_seed: cfg.demos.fit_seed + i as u64,
                success_rate: rate,
                log_likelihood: Some(skill.stats().log_likelihood),
            };
            on_event(&PrepareEvent::Fit {
                index: i,
                of: n,
                candidate: candidate.clone(),
            });
            tried.push(candidate);
            fits.push(skill);
        }
        crate::data::fsio::write_json_atomic(&run.skill_selection_path(), "fit selection", &tried)?;
        select_fit(&tried)
            .map(|i| fits.swap_remove(i))
            .ok_or_else(|| Error::arg("demos.fit_candidates", "no fit was made"))?
    };
    let selection_rollouts = if n > 1 { n * cfg.demos.select_trials } else { 0 };
    let spent = SkillPreparation {
        episodes: data.demos.len() + selection_rollouts,
        wall_secs: started
            .elapsed()
            .saturating_sub(cancel.waited().saturating_sub(waited_before))
            .as_secs_f64(),
    };
    crate::data::fsio::write_json_atomic(&run.skill_preparation_path(), "skill preparation", &spent)?;
    skill.save(&skill_path)?;
    Ok(skill)
}

/// The fits a skill stage tried (None where it fitted once).
pub fn read_fit_selection(run: &RunDir) -> Result<Option<Vec<FitCandidate>>> {
    crate::data::fsio::read_json_if_exists(&run.skill_selection_path())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_kept_is_the_most_successful_and_among_ties_the_likeliest() {
        let c = |fit_seed, success_rate, ll: Option<f64>| FitCandidate {
            fit_seed,
            success_rate,
            log_likelihood: ll,
        };
        assert_eq!(select_fit(&[]), None);
        // Success first, whatever the likelihood.
        assert_eq!(select_fit(&[c(0, 0.9, Some(200.0)), c(1, 1.0, Some(100.0))]), Some(1));
        // Equal success: the likelier fit (door seed 1000's fits 7 and 14).
        let door = [
            c(7, 1.0, Some(10811.18)),
            c(8, 0.0, Some(10900.0)),
            c(14, 1.0, Some(10864.13)),
            c(16, 1.0, Some(10670.80)),
            c(18, 1.0, Some(10811.19)),
        ];
        assert_eq!(select_fit(&door), Some(2));
        // Within the tolerance the fits are the same optimum: the first stays (drawer 3, 6, 12).
        let same = [
            c(3, 1.0, Some(14963.089)),
            c(6, 1.0, Some(14963.092)),
            c(12, 1.0, Some(14963.095)),
        ];
        assert_eq!(select_fit(&same), Some(0));
        // Selections recorded without likelihoods keep the first of the most successful.
        assert_eq!(
            select_fit(&[c(0, 0.5, None), c(1, 0.8, None), c(2, 0.8, None)]),
            Some(1)
        );
    }
}
