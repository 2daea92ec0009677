//! `kisgmm run experiments/NAME.toml`: runs an experiment through the session and shows its
//! progress; all protocol logic lives in the engine's `Protocol`.
use std::path::PathBuf;

use anyhow::Result;
use clap::Parser;
use kisgmm_core::{ProtocolEvent, TrainEvent};
use kisgmm_session::{ExperimentSpec, JobEvent, JobOutcome, JobSpec};

use crate::follow::{follow, line};

#[derive(Parser)]
pub struct RunArgs {
    /// The experiment file (experiments/table1.toml, table2.toml, figure2.toml).
    experiment: PathBuf,
    /// The results folder (default results/<name>, or results/<name>-quick).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The smoke profile: fewer seeds, trials and episodes (the experiment's [quick]).
    #[arg(long)]
    quick: bool,
    /// Where skills and training jobs live (default <out>/work): give table1 and table2 the
    /// same folder and table2 reuses table1's trained jobs.
    #[arg(long)]
    work: Option<PathBuf>,
    /// Stop after this many stages (the run stays resumable).
    #[arg(long)]
    max_stages: Option<usize>,
    /// Stages run at once (default: one per core), each once the stages it needs are done.
    /// Results do not depend on it beyond floating-point rounding in libtorch, which runs
    /// one thread per worker then.
    #[arg(long)]
    jobs: Option<usize>,
    #[command(flatten)]
    rerun: crate::rerun_args::RerunSinkArg,
    /// With --rerun: also record the first N trials of every cell the run evaluates in 3-D,
    /// each cell its own recording (FILE-cells/<cell>.rrd beside FILE.rrd; about 9 kB a step
    /// with the wrist camera).
    #[arg(long, value_name = "N", default_value_t = 0)]
    rerun_trials: usize,
}

pub fn run(a: RunArgs) -> Result<()> {
    let spec = JobSpec::Experiment(ExperimentSpec {
        file: a.experiment,
        quick: a.quick,
        out: a.out,
        work: a.work,
        workers: a
            .jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .max(1),
        max_stages: a.max_stages,
        rerun: a.rerun.sink()?,
        rerun_trials: a.rerun_trials,
    });
    let mut labels: Vec<String> = Vec::new();
    let outcome = follow(spec, &mut |e, bar| {
        if let JobEvent::Log(l) = e {
            // Drawing the random layouts, before the plan.
            return line(bar, l);
        }
        let JobEvent::Protocol(p) = e else { return };
        let label = |i: &usize| labels.get(*i).cloned().unwrap_or_default();
        match p {
            ProtocolEvent::Planned(stages) => labels = stages.iter().map(|s| s.label.clone()).collect(),
            ProtocolEvent::StageStarted { index, .. } => bar.set_message(label(index)),
            ProtocolEvent::Train { index, event, .. } => match event {
                TrainEvent::Episode { episode, .. } => bar.set_message(format!("{}: episode {episode}", label(index))),
                TrainEvent::Evaluated(p) => line(
                    bar,
                    format!(
                        "{}: episode {} success {:.0}%",
                        label(index),
                        p.episode,
                        p.success_rate * 100.0
                    ),
                ),
                _ => {}
            },
            ProtocolEvent::Cell { cell: c, .. } => line(
                bar,
                format!(
                    "{} seed {} {} in {} ({}): {:.0}% of {}{}",
                    c.skill,
                    c.seed,
                    c.model,
                    c.scene,
                    c.displacement,
                    c.success_rate * 100.0,
                    c.trials,
                    c.key_error_m
                        .map_or(String::new(), |e| format!(", KEY error {:.1} cm", e * 100.0))
                ),
            ),
            _ => {}
        }
    })?;
    let JobOutcome::Experiment {
        out,
        secs,
        stages_skipped,
        table,
        ..
    } = outcome
    else {
        anyhow::bail!("the experiment gave no results");
    };
    println!(
        "finished in {secs:.0} s ({stages_skipped} stages already done): {}",
        out.display()
    );
    println!("{table}");
    Ok(())
}

#[derive(Parser)]
pub struct ReportArgs {
    /// A results folder of `kisgmm run` (results/table1, results/figure2-quick).
    results: PathBuf,
    /// Where its skills and training jobs live (default: where the run recorded them).
    #[arg(long)]
    work: Option<PathBuf>,
}

/// `kisgmm report RESULTS_DIR`: every table and figure rebuilt from the folder's cells.
pub fn report(a: ReportArgs) -> Result<()> {
    let path = kisgmm_session::write_report(&a.results, a.work.as_deref())?;
    let mut figures: Vec<String> = std::fs::read_dir(&a.results)?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".png"))
        .collect();
    figures.sort();
    println!(
        "wrote {} with {} figures: {}",
        path.display(),
        figures.len(),
        figures.join(", ")
    );
    Ok(())
}
