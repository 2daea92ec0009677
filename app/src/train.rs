//! `kisgmm train` and `kisgmm refine`: a training job in its source scene from one TOML
//! config (scripted demos, the GMM fit, SAC-GMM (+ KEY) with evaluations, checkpoints and
//! the curve files), and refinement of a trained KIS-GMM run in a target scene.
use std::path::PathBuf;

use anyhow::Result;
use clap::Parser;
use indicatif::ProgressBar;
use kisgmm_core::{CheckpointRef, TargetRefineConfig, TrainEvent};
use kisgmm_session::{JobEvent, JobOutcome, JobSpec, RefineSpec, TrainSpec};

use crate::follow::{follow, line};

#[derive(Parser)]
pub struct TrainArgs {
    /// The job config (TOML); not needed with --resume.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The run folder.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this folder from its latest checkpoint.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Stop after this many more training episodes (the run stays resumable).
    #[arg(long)]
    stop_after: Option<usize>,
    #[command(flatten)]
    rerun: crate::rerun_args::RerunArgs,
}

/// Shows a training job's events: the bar's message, a line per evaluation.
fn show_training(e: &JobEvent, bar: &ProgressBar, last_eval: &mut Option<f64>) {
    match e {
        JobEvent::Prepare(kisgmm_core::PrepareEvent::Fit { index, of, candidate }) => bar.set_message(format!(
            "GMM fit {} of {of}: {:.0}%",
            index + 1,
            candidate.success_rate * 100.0
        )),
        JobEvent::Prepare(kisgmm_core::PrepareEvent::Demo(r)) => bar.set_message(format!("{} demos", r.in_dataset)),
        JobEvent::Train(TrainEvent::EncoderTrained {
            frames,
            loss_first,
            loss_last,
        }) => line(
            bar,
            format!("image encoder trained on {frames} frames: reconstruction loss {loss_first:.4} -> {loss_last:.4}"),
        ),
        JobEvent::Train(TrainEvent::Episode { sac, key_loss, .. }) => bar.set_message(format!(
            "eval {} | critic {} | key {}",
            last_eval.map_or("-".into(), |s| format!("{:.0}%", s * 100.0)),
            sac.map_or("-".into(), |l| format!("{:.4}", l.critic)),
            key_loss.map_or("-".into(), |l| format!("{l:.4}")),
        )),
        // A run on the robot: its connection and the operator's prompts.
        JobEvent::Robot(r) => line(bar, r.to_string()),
        JobEvent::Log(l) => line(bar, l),
        JobEvent::Train(TrainEvent::Trial { trial, trials, .. }) => {
            bar.set_message(format!("evaluating: trial {trial} of {trials}"))
        }
        JobEvent::Train(TrainEvent::Evaluated(p)) => {
            *last_eval = Some(p.success_rate);
            line(
                bar,
                format!(
                    "episode {}: success {:.0}% (95% CI {:.0}-{:.0}%){}{} [{:.0} s]",
                    p.episode,
                    p.success_rate * 100.0,
                    p.ci95[0] * 100.0,
                    p.ci95[1] * 100.0,
                    p.train_success_rate
                        .map_or(String::new(), |r| format!(", training episodes {:.0}%", r * 100.0)),
                    match (p.key_error_m, p.key_presence_accuracy) {
                        (Some(e), Some(a)) => format!(", KEY error {:.1} cm, presence {:.0}%", e * 100.0, a * 100.0),
                        _ => String::new(),
                    },
                    p.wall_secs
                ),
            )
        }
        _ => {}
    }
}

fn summarise(outcome: JobOutcome) -> Result<()> {
    let JobOutcome::Trained {
        run,
        episodes,
        wall_secs,
        best,
    } = outcome
    else {
        anyhow::bail!("the training gave no run");
    };
    match best {
        Some((ep, rate)) => println!(
            "{}: {episodes} episodes in {wall_secs:.0} s; best evaluated success {:.0}% at episode {ep} (checkpoints/best)",
            run.display(),
            rate * 100.0
        ),
        None => println!("{}: {episodes} episodes", run.display()),
    }
    Ok(())
}

/// `kisgmm train`.
pub fn train(a: TrainArgs) -> Result<()> {
    let mut spec = match (&a.resume, &a.out, &a.config) {
        (Some(dir), None, None) => TrainSpec::resume(dir.clone())?,
        (None, Some(out), Some(config)) => TrainSpec::new_run(config, out.clone())?,
        _ => anyhow::bail!("give --config FILE --out DIR for a new run, or --resume DIR alone"),
    };
    spec.stop_after = a.stop_after;
    spec.rerun = a.rerun.spec(10)?;
    let cfg = match &spec.config {
        Some(c) => Some(c.clone()),
        // A resumed run's own config (the job reports a broken one).
        None => kisgmm_session::load_job_config(&kisgmm_session::types::RunDir::new(&spec.out).config_path()).ok(),
    };
    if let Some(robot) = cfg.and_then(|c| c.robot) {
        if robot.success == kisgmm_session::RobotSuccess::Operator {
            let operator = kisgmm_session::Operator::default();
            crate::robot::keys_from_stdin(operator.clone());
            println!("a run on the robot: type s (success) or f (failure) and Enter while an episode runs");
            spec.operator = Some(operator);
        }
    }
    let mut last_eval = None;
    summarise(follow(JobSpec::Train(spec), &mut |e, bar| {
        show_training(e, bar, &mut last_eval)
    })?)
}

#[derive(Parser)]
pub struct RefineArgs {
    /// The source run (a `kisgmm train` folder of a kis-gmm config).
    #[arg(long)]
    run: PathBuf,
    /// The source run's checkpoint to start from: best, latest or a folder name.
    #[arg(long, default_value = "best")]
    checkpoint: CheckpointRef,
    /// The target scene (a layout name or file); its ground truth never reaches the agent.
    #[arg(long)]
    scene: String,
    /// The refinement's run folder (continued where it holds one).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = TargetRefineConfig::default().episodes)]
    episodes: usize,
    #[arg(long, default_value_t = TargetRefineConfig::default().eval_every)]
    eval_every: usize,
    #[arg(long, default_value_t = TargetRefineConfig::default().eval_trials)]
    eval_trials: usize,
    #[arg(long, default_value_t = TargetRefineConfig::default().checkpoint_every)]
    checkpoint_every: usize,
    /// Stop after this many more episodes (the run stays resumable).
    #[arg(long)]
    stop_after: Option<usize>,
    #[command(flatten)]
    rerun: crate::rerun_args::RerunArgs,
}

/// `kisgmm refine`: target refinement with KEY pseudo-labels, as the protocol's.
pub fn refine(a: RefineArgs) -> Result<()> {
    let spec = JobSpec::Refine(RefineSpec {
        source: a.run,
        checkpoint: a.checkpoint,
        scene: a.scene,
        episodes: a.episodes,
        eval_every: a.eval_every,
        eval_trials: a.eval_trials,
        checkpoint_every: a.checkpoint_every,
        out: a.out,
        stop_after: a.stop_after,
        rerun: a.rerun.spec(10)?,
    });
    let mut last_eval = None;
    summarise(follow(spec, &mut |e, bar| show_training(e, bar, &mut last_eval))?)
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use kisgmm_core::JobConfig;

    #[test]
    fn every_example_config_loads_and_a_bad_one_names_its_file_and_field() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().is_some_and(|e| e == "toml") {
                let cfg = JobConfig::load(&p).unwrap();
                // A scene's config is named after its skill, a robot's `robot-<skill>`.
                let name = match cfg.robot {
                    Some(_) => format!("robot-{}", cfg.skill.name()),
                    None => cfg.skill.name().to_string(),
                };
                assert_eq!(name, p.file_stem().unwrap().to_str().unwrap());
                n += 1;
            }
        }
        assert_eq!(n, 4);
        let bad = tempfile_path("kisgmm-bad-job.toml");
        let text = std::fs::read_to_string(dir.join("drawer.toml"))
            .unwrap()
            .replace("\"drawer\"", "\"drawr\"");
        std::fs::write(&bad, text).unwrap();
        let e = format!("{:#}", JobConfig::load(&bad).unwrap_err());
        assert!(
            e.contains("kisgmm-bad-job") && e.contains("`skill`") && e.contains("drawr"),
            "{e}"
        );
        let _ = std::fs::remove_file(&bad);
    }

    fn tempfile_path(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("{}-{name}", std::process::id()))
    }
}
