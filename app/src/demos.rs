//! `kisgmm demos synth|show`.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use indicatif::ProgressBar;
use kisgmm_core::{DatasetWriter, DemoDataset, LinearDemoConfig, linear_system_demos};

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
    Record(crate::sim::RecordArgs),
    /// Validate a dataset and summarise it.
    Show { dir: PathBuf },
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Synth {
            out,
            count,
            steps,
            seed,
        } => {
            let cfg = LinearDemoConfig {
                count,
                steps,
                seed,
                ..LinearDemoConfig::default()
            };
            let n = write_synthetic(&out, &cfg)?;
            println!("{} now holds {n} demos", out.display());
            Ok(())
        }
        Command::Record(a) => crate::sim::record(a),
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

/// Appends synthetic demos to the dataset in `dir`; returns how many it now holds.
pub fn write_synthetic(dir: &std::path::Path, cfg: &LinearDemoConfig) -> Result<usize> {
    let mut writer = DatasetWriter::open_or_create(dir, cfg.dataset_info())?;
    let demos = linear_system_demos(cfg);
    let bar = ProgressBar::new(demos.len() as u64);
    for d in &demos {
        writer.append(d)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(writer.len())
}
