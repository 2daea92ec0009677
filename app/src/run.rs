//! `kisgmm run experiments/NAME.toml`: drives the engine's protocol runner and shows its
//! progress; all protocol logic lives in `kisgmm_core::Protocol`.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use kisgmm_core::{ExperimentConfig, Protocol, ProtocolEvent, TrainEvent};
use kisgmm_sims::SimWorkbench;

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
}

/// A line about this machine for the manifest.
fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let mem = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("MemTotal"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|k| k.parse::<f64>().ok()))
        })
        .map_or(String::new(), |kb| format!(", {:.0} GiB", kb / 1024.0 / 1024.0));
    format!(
        "{} {}, {cores} cores{mem}; {}",
        std::env::consts::OS,
        std::env::consts::ARCH,
        kisgmm_core::torch_summary()
    )
}

pub fn run(a: RunArgs) -> Result<()> {
    let cfg = ExperimentConfig::load(&a.experiment)?;
    let name = if a.quick { cfg.quick().name } else { cfg.name.clone() };
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("results").join(&name));
    let bench = SimWorkbench;
    let mut protocol = Protocol::new(cfg, a.quick, &bench, &out);
    if let Some(w) = &a.work {
        protocol = protocol.with_work_dir(w);
    }
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    protocol = protocol.with_workers(jobs);
    if jobs > 1 {
        // One libtorch thread per worker: the workers fill the cores, not libtorch's pool.
        kisgmm_core::tch::set_num_threads(1);
    }
    protocol.git_commit = crate::run_info::git_commit();
    protocol.binary_commit = crate::run_info::BUILD_COMMIT.into();
    protocol.machine = machine();
    let bar = indicatif::ProgressBar::new(0).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} stages [{elapsed}] {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut skipped = 0;
    protocol
        .run(a.max_stages, &mut |e| match e {
            ProtocolEvent::Stage { total, what, .. } => {
                bar.set_length(*total as u64);
                bar.set_message(what.clone());
            }
            ProtocolEvent::StageFinished { total, .. } => {
                bar.set_length(*total as u64);
                bar.inc(1);
            }
            ProtocolEvent::Skipped { total, .. } => {
                bar.set_length(*total as u64);
                bar.inc(1);
                skipped += 1;
            }
            ProtocolEvent::Train { what, event } => match event {
                TrainEvent::Episode { episode, .. } => bar.set_message(format!("{what}: episode {episode}")),
                TrainEvent::Evaluated(p) => {
                    bar.suspend(|| println!("{what}: episode {} success {:.0}%", p.episode, p.success_rate * 100.0))
                }
                TrainEvent::EncoderTrained { .. } => {}
            },
            ProtocolEvent::Cell(c) => bar.suspend(|| {
                println!(
                    "{} seed {} {} in {} ({}): {:.0}% of {}{}",
                    c.skill,
                    c.seed,
                    c.model.name(),
                    c.scene,
                    c.displacement,
                    c.success_rate * 100.0,
                    c.trials,
                    c.key_error_m
                        .map_or(String::new(), |e| format!(", KEY error {:.1} cm", e * 100.0))
                )
            }),
            ProtocolEvent::Finished { out, secs } => bar.suspend(|| {
                println!(
                    "finished in {secs:.0} s ({skipped} stages already done): {}",
                    out.display()
                )
            }),
        })
        .with_context(|| format!("running {}", a.experiment.display()))?;
    bar.finish_and_clear();
    if let Ok(t) = std::fs::read_to_string(out.join("table.md")) {
        println!("{t}");
    }
    Ok(())
}
