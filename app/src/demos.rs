//! `kisgmm demos synth|record|show`.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use kisgmm_core::{DemoDataset, LinearDemoConfig, ResetOptions, SkillKind};
use kisgmm_session::{DemoSource, JobOutcome, JobSpec, RecordSpec, RerunSink, export_dataset};

use crate::follow::follow;

#[derive(Subcommand)]
pub enum Command {
    /// Write synthetic point-mass demos (a noisy stable linear system) as a dataset.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 10)]
        count: usize,
        #[arg(long, default_value_t = 64)]
        steps: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Record scripted-expert demos in a simulated scene (wrist RGB-D included).
    Record(RecordArgs),
    /// Validate a dataset and summarise it.
    Show { dir: PathBuf },
    /// Open a dataset in the rerun viewer, or save it as one recording: every demo as its
    /// own episode with its hand path, joints and wrist frames.
    View {
        dir: PathBuf,
        #[command(flatten)]
        rerun: crate::rerun_args::RerunSinkArg,
    },
}

#[derive(Parser)]
pub struct RecordArgs {
    #[arg(long, default_value = "A")]
    scene: String,
    #[arg(long)]
    skill: SkillKind,
    #[arg(long, default_value_t = 10)]
    count: usize,
    /// The first episode seed of a new dataset; appending goes on after the dataset's last
    /// recorded episode (or from this seed if higher), so no episode is recorded twice.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Leave out the wrist RGB-D frames.
    #[arg(long)]
    no_images: bool,
    /// Standard deviation (m, per axis) of the start positions around the skill's start;
    /// evaluations use 0.03 (a job config's `demos.start_noise_m`).
    #[arg(long, default_value_t = ResetOptions::default().start_noise_m)]
    start_noise_m: f64,
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    rerun: crate::rerun_args::RerunSinkArg,
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Synth {
            out,
            count,
            steps,
            seed,
        } => {
            let n = synthesise(&out, count, steps, seed)?;
            println!("{} now holds {n} demos", out.display());
            Ok(())
        }
        Command::Record(a) => record(a),
        Command::View { dir, rerun } => {
            let sink = rerun.sink()?.unwrap_or(RerunSink::Spawn);
            let n = export_dataset(&dir, &sink)?;
            println!("{}: {n} demos to {sink}", dir.display());
            Ok(())
        }
        Command::Show { dir } => {
            let d = DemoDataset::load(&dir).with_context(|| format!("loading {}", dir.display()))?;
            let steps: Vec<usize> = d.demos.iter().map(|x| x.len()).collect();
            println!(
                "{}: skill `{}`, scene `{}`, robot `{}`, {} Hz, {} demos, steps {}..{}, images: {}",
                dir.display(),
                d.info.skill,
                d.info.scene,
                d.info.robot,
                d.info.control_hz,
                d.demos.len(),
                steps.iter().min().unwrap_or(&0),
                steps.iter().max().unwrap_or(&0),
                d.info.camera.map_or("none".to_string(), |c| format!(
                    "{}x{} (fx {:.1})",
                    c.width, c.height, c.fx
                ))
            );
            Ok(())
        }
    }
}

/// Appends `count` synthetic demos of `steps` steps to the dataset in `dir`; returns how many
/// it now holds.
pub fn synthesise(dir: &std::path::Path, count: usize, steps: usize, seed: u64) -> Result<usize> {
    let spec = JobSpec::Record(RecordSpec {
        source: DemoSource::Synthetic(LinearDemoConfig {
            steps,
            seed,
            ..LinearDemoConfig::default()
        }),
        count,
        out: dir.to_path_buf(),
        rerun: None,
    });
    match follow(spec, &mut |_, _| {})? {
        JobOutcome::Recorded { summary, .. } => Ok(summary.in_dataset),
        other => anyhow::bail!("unexpected outcome {other:?}"),
    }
}

/// `kisgmm demos record`: scripted expert demos, appended to a dataset.
fn record(a: RecordArgs) -> Result<()> {
    // The whole dataset goes to the viewer (or the file) once recorded: the job does it.
    let sink = a.rerun.sink()?;
    let spec = JobSpec::Record(RecordSpec {
        source: DemoSource::Scripted {
            scene: a.scene.clone(),
            skill: a.skill,
            seed: a.seed,
            start_noise_m: a.start_noise_m,
            images: !a.no_images,
        },
        count: a.count,
        out: a.out.clone(),
        rerun: sink.clone(),
    });
    let JobOutcome::Recorded { summary, .. } = follow(spec, &mut |_, _| {})? else {
        anyhow::bail!("recording gave no dataset");
    };
    println!(
        "{}: {} {} demos of scene {} from episode seeds {}..{} ({} expert failures skipped), {} in the dataset",
        a.out.display(),
        summary.recorded,
        a.skill,
        a.scene,
        summary.first_seed,
        summary.next_seed,
        summary.failures,
        summary.in_dataset
    );
    if let Some(sink) = sink {
        println!("{}: {} demos to {sink}", a.out.display(), summary.in_dataset);
    }
    Ok(())
}
