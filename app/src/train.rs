//! `kisgmm train`: the source-scene training job from one TOML config: scripted demos, the
//! GMM fit, then SAC-GMM (+ KEY for KIS-GMM) refinement with evaluation, checkpoints,
//! resume and the learning curve (CSV, SVG, PNG).
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Parser;
use kisgmm_core::{JobConfig, Skill, TrainEvent, TrainJob, prepare_skill};
use kisgmm_sims::{Layout, SimConfig, SimEnv, SimWorkbench, SkillKind, skill_gripper};

use kisgmm_core::Series;

/// Loads a job config and checks its skill name; errors name the file and the field.
pub fn load_job(path: &Path) -> Result<(JobConfig, SkillKind)> {
    let cfg = JobConfig::load(path)?;
    let kind = cfg
        .skill
        .parse::<SkillKind>()
        .with_context(|| format!("{}: field `skill`", path.display()))?;
    Ok((cfg, kind))
}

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
}

const CONFIG_FILE: &str = "config.toml";

fn write_curve(dir: &Path, curve: &[kisgmm_core::CurvePoint]) -> Result<()> {
    let mut csv = String::from(
        "episode,wall_secs,success_rate,ci95_low,ci95_high,train_success_rate,critic_loss,key_loss,key_error_m,key_presence_accuracy,key_anchor_error_m\n",
    );
    let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    for p in curve {
        csv.push_str(&format!(
            "{},{:.3},{},{},{},{},{},{},{},{},{}\n",
            p.episode,
            p.wall_secs,
            p.success_rate,
            p.ci95[0],
            p.ci95[1],
            opt(p.train_success_rate),
            opt(p.critic_loss),
            opt(p.key_loss),
            opt(p.key_error_m),
            opt(p.key_presence_accuracy),
            opt(p.key_anchor_error_m),
        ));
    }
    kisgmm_core::write_bytes_atomic(&dir.join("curve.csv"), csv.as_bytes())?;
    let series = vec![
        Series {
            name: "eval success".into(),
            points: curve.iter().map(|p| (p.episode as f64, p.success_rate)).collect(),
        },
        Series {
            name: "training success".into(),
            points: curve
                .iter()
                .filter_map(|p| p.train_success_rate.map(|r| (p.episode as f64, r)))
                .collect(),
        },
    ];
    kisgmm_core::write_chart(
        dir,
        "curve",
        "Learning curve",
        "training episodes",
        "success rate",
        &series,
    )?;
    Ok(())
}

/// `kisgmm train`.
pub fn train(a: TrainArgs) -> Result<()> {
    let (dir, cfg, resume) = match (&a.resume, &a.out, &a.config) {
        (Some(dir), None, None) => {
            let (cfg, _) = load_job(&dir.join(CONFIG_FILE))?;
            (dir.clone(), cfg, true)
        }
        (None, Some(out), Some(config)) => {
            if out.join(CONFIG_FILE).exists() {
                bail!(
                    "{} already holds a run; continue it with --resume {0} or pick another --out",
                    out.display()
                );
            }
            let (cfg, _) = load_job(config)?;
            std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
            cfg.save(&out.join(CONFIG_FILE))?;
            crate::run_info::write_run_record(out, &cfg, &serde_json::json!({ "seed": cfg.train.seed }))?;
            (out.clone(), cfg, false)
        }
        _ => bail!("give --config FILE --out DIR for a new run, or --resume DIR alone"),
    };
    let kind: SkillKind = cfg.skill.parse()?;
    let skill = prepare_skill(&SimWorkbench, &cfg, &dir)?;
    let layout = Layout::load_scene(&cfg.scene)?;
    let mut env = SimEnv::new(SimConfig::new(layout, kind))?;
    let mut job = if resume {
        TrainJob::resume(cfg.train.clone(), skill, skill_gripper(kind), &dir)?
    } else {
        TrainJob::new(cfg.train.clone(), skill, skill_gripper(kind), &dir)?
    };
    let total = cfg.train.episodes as u64;
    let bar = indicatif::ProgressBar::new(total).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes [{elapsed}<{eta}] {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(job.state().episode as u64);
    let mut last_eval = job.state().curve.last().map(|p| p.success_rate);
    let mut curve = job.state().curve.clone();
    let mut failed_write: Option<anyhow::Error> = None;
    job.run(&mut env, a.stop_after, &mut |e| match e {
        TrainEvent::EncoderTrained {
            frames,
            loss_first,
            loss_last,
        } => bar.suspend(|| {
            println!("image encoder trained on {frames} frames: reconstruction loss {loss_first:.4} -> {loss_last:.4}")
        }),
        TrainEvent::Episode {
            episode,
            critic_loss,
            key_loss,
            ..
        } => {
            bar.set_position(*episode as u64);
            bar.set_message(format!(
                "eval {} | critic {} | key {}",
                last_eval.map_or("-".into(), |s| format!("{:.0}%", s * 100.0)),
                critic_loss.map_or("-".into(), |l| format!("{l:.4}")),
                key_loss.map_or("-".into(), |l| format!("{l:.4}")),
            ));
        }
        TrainEvent::Evaluated(p) => {
            last_eval = Some(p.success_rate);
            curve.push(p.clone());
            if let Err(e) = write_curve(&dir, &curve) {
                failed_write.get_or_insert(e);
            }
            bar.suspend(|| {
                println!(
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
                )
            });
        }
    })?;
    bar.finish_and_clear();
    if let Some(e) = failed_write {
        return Err(e);
    }
    let s = job.state();
    match s.best {
        Some((ep, rate)) => println!(
            "{}: {} episodes in {:.0} s; best evaluated success {:.0}% at episode {ep} (checkpoints/best)",
            dir.display(),
            s.episode,
            s.wall_secs,
            rate * 100.0
        ),
        None => println!("{}: {} episodes", dir.display(), s.episode),
    }
    Ok(())
}

/// Loads a trained run's checkpoint for evaluation: `best` (or the latest, if none was
/// evaluated best), `latest`, or a checkpoint folder's name; the job and its config.
pub fn load_run(dir: &Path, checkpoint: &str) -> Result<(TrainJob, JobConfig)> {
    let (cfg, kind) = load_job(&dir.join(CONFIG_FILE))?;
    let skill = Skill::load(&dir.join("skill.json"))?;
    let mut job = TrainJob::new(cfg.train.clone(), skill, skill_gripper(kind), dir)?;
    let root = dir.join("checkpoints");
    let name = match checkpoint {
        "best" | "latest" => {
            let best = if checkpoint == "best" {
                kisgmm_core::read_pointer(&root, "best")?
            } else {
                None
            };
            match best {
                Some(p) => p.checkpoint,
                None => {
                    kisgmm_core::read_pointer(&root, "latest")?
                        .with_context(|| format!("{} has no checkpoint yet", dir.display()))?
                        .checkpoint
                }
            }
        }
        other => other.to_string(),
    };
    job.load_checkpoint(&root.join(&name))?;
    Ok((job, cfg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_example_config_loads_and_a_bad_one_names_its_file_and_field() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().is_some_and(|e| e == "toml") {
                let (_, kind) = load_job(&p).unwrap();
                assert_eq!(kind.name(), p.file_stem().unwrap().to_str().unwrap());
                n += 1;
            }
        }
        assert_eq!(n, 3);
        let bad = std::env::temp_dir().join(format!("kisgmm-bad-job-{}.toml", std::process::id()));
        let text = std::fs::read_to_string(dir.join("drawer.toml"))
            .unwrap()
            .replace("\"drawer\"", "\"drawr\"");
        std::fs::write(&bad, text).unwrap();
        let e = format!("{:#}", load_job(&bad).unwrap_err());
        assert!(
            e.contains("kisgmm-bad-job") && e.contains("skill") && e.contains("drawr"),
            "{e}"
        );
        let _ = std::fs::remove_file(&bad);
    }
}
