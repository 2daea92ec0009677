//! `kisgmm skill fit|prepare|show`.
use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;
use kisgmm_core::{Components, ConvergenceConfig, ConvergenceReport, EmConfig, JobConfig, Skill};
use kisgmm_session::{FitSpec, JobEvent, JobOutcome, JobSpec, PrepareSpec};

use crate::follow::{follow, line};

#[derive(Subcommand)]
pub enum Command {
    /// Fit a skill (GMM over [x - x*, xdot]) to a demo dataset.
    Fit {
        /// The dataset folder.
        #[arg(long)]
        demos: PathBuf,
        /// Number of components, `auto` (BIC over 1-8) or `auto:MIN-MAX`.
        #[arg(long, default_value = "3")]
        components: Components,
        /// EM restarts per number of components.
        #[arg(long, default_value_t = EmConfig::default().restarts)]
        restarts: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The skill file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// The skill stage of a training job: record the config's demos into OUT/demos (topping
    /// up), fit (choosing among `demos.fit_candidates` fits by rollouts in the job's scene)
    /// and write OUT/skill.json; OUT/skill-selection.json lists the candidates.
    Prepare {
        /// A job config (configs/<skill>.toml).
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Show a skill: components, log-likelihood, BIC and a convergence check.
    Show {
        file: PathBuf,
        /// One JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Fit {
            demos,
            components,
            restarts,
            seed,
            out,
        } => {
            let spec = JobSpec::Fit(FitSpec {
                demos,
                components,
                restarts,
                seed,
                out: out.clone(),
            });
            follow(spec, &mut |e, bar| match e {
                JobEvent::Fitted { components, bic } => bar.set_message(format!("K={components}: BIC {bic:.1}")),
                JobEvent::Log(l) => bar.set_message(l.clone()),
                _ => {}
            })?;
            show_file(&out)?;
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::Prepare { config, out } => {
            let spec = JobSpec::Prepare(PrepareSpec {
                config: JobConfig::load(&config)?,
                out,
            });
            let JobOutcome::Prepared {
                skill_file,
                candidates,
                kept,
            } = follow(spec, &mut |e, bar| {
                if let JobEvent::Prepare(kisgmm_core::PrepareEvent::Fit { index, of, candidate }) = e {
                    line(
                        bar,
                        format!(
                            "fit {} of {of} (EM seed {}): {:.0}% of the selection rollouts",
                            index + 1,
                            candidate.fit_seed,
                            candidate.success_rate * 100.0
                        ),
                    );
                }
            })?
            else {
                anyhow::bail!("the skill stage gave no skill");
            };
            for (i, c) in candidates.iter().flatten().enumerate() {
                println!(
                    "fit seed {}: {:.0}% of the rollouts, log-likelihood {}{}",
                    c.fit_seed,
                    c.success_rate * 100.0,
                    c.log_likelihood.map_or("-".to_string(), |l| format!("{l:.1}")),
                    if kept == Some(i) { " (kept)" } else { "" }
                );
            }
            show_file(&skill_file)
        }
        Command::Show { file, json } => {
            let skill = Skill::load(&file)?;
            let report = skill.check_convergence(&ConvergenceConfig::default());
            if json {
                let v = serde_json::json!({
                    "name": skill.name(),
                    "components": skill.gmm().n_components(),
                    "weights": skill.gmm().weights(),
                    "ref_point_in_world": skill.ref_point_in_world().as_slice(),
                    "stats": skill.stats(),
                    "convergence": report,
                });
                println!("{v}");
            } else {
                print_skill(&skill, &report);
            }
            Ok(())
        }
    }
}

/// Prints the skill in `path` with its convergence check.
pub fn show_file(path: &std::path::Path) -> Result<()> {
    let skill = Skill::load(path)?;
    print_skill(&skill, &skill.check_convergence(&ConvergenceConfig::default()));
    Ok(())
}

pub fn print_skill(skill: &Skill, report: &ConvergenceReport) {
    let s = skill.stats();
    let g = skill.gmm();
    let r = skill.ref_point_in_world();
    println!(
        "skill `{}`: {} components over [x - x*, xdot]",
        skill.name(),
        g.n_components()
    );
    println!(
        "  reference point x* (world): ({:.4}, {:.4}, {:.4}) m",
        r[0], r[1], r[2]
    );
    println!(
        "  fitted on {} demos, {} samples at {:.1} Hz; EM {} iterations ({})",
        s.n_demos,
        s.n_samples,
        1.0 / skill.dt_secs(),
        s.em_iterations,
        if s.em_converged { "converged" } else { "iteration cap" }
    );
    println!(
        "  log-likelihood {:.2} (mean {:.4} per sample), BIC {:.2}",
        s.log_likelihood, s.mean_log_likelihood, s.bic
    );
    if s.bic_by_k.len() > 1 {
        let scores: Vec<String> = s.bic_by_k.iter().map(|(k, b)| format!("K={k}: {b:.1}")).collect();
        println!("  BIC by K: {}", scores.join(", "));
    }
    for k in 0..g.n_components() {
        let m = g.mean(k);
        println!(
            "  component {k}: weight {:.3}, mean x {:+.3} {:+.3} {:+.3} m, xdot {:+.3} {:+.3} {:+.3} m/s",
            g.weights()[k],
            m[0],
            m[1],
            m[2],
            m[3],
            m[4],
            m[5]
        );
    }
    println!(
        "  convergence: {}/{} rollouts ({} steps, starts perturbed by {} m) end within {:.3} m of the target; median {:.4} m, worst {:.4} m",
        report.reached,
        report.starts(),
        report.steps,
        ConvergenceConfig::default().start_noise_m,
        report.tolerance_m,
        report.median_final_dist_m(),
        report.max_final_dist_m()
    );
}
