//! `kisgmm train`: the source-scene training job from one TOML config: scripted demos, the
//! GMM fit, then SAC-GMM (+ KEY for KIS-GMM) refinement with evaluation, checkpoints,
//! resume and the learning curve (CSV, SVG, PNG).
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Parser;
use kisgmm_core::{Components, EmConfig, ResetOptions, Skill, SkillFitConfig, TrainConfig, TrainEvent, TrainJob};
use kisgmm_sims::{Layout, SimConfig, SimEnv, SkillKind, skill_gripper};
use serde::{Deserialize, Serialize};

use crate::plot::{Series, line_chart, line_chart_rgb};

/// A training job's config file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobConfig {
    /// The source scene (a layout name).
    pub scene: String,
    /// drawer, button or door.
    pub skill: String,
    pub demos: DemoConfig,
    pub train: TrainConfig,
}

/// Scripted demos recorded in the source scene into the run folder, and the GMM fit.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoConfig {
    pub count: usize,
    pub seed: u64,
    /// Number of GMM components, `auto` or `auto:MIN-MAX`.
    pub components: String,
    #[serde(default)]
    pub fit_seed: u64,
}

impl JobConfig {
    pub fn load(path: &Path) -> Result<JobConfig> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let cfg: JobConfig =
            toml::from_str(&text).with_context(|| format!("{}: invalid job config", path.display()))?;
        cfg.kind()
            .with_context(|| format!("{}: field `skill`", path.display()))?;
        cfg.components()
            .with_context(|| format!("{}: field `demos.components`", path.display()))?;
        cfg.train
            .validate()
            .with_context(|| format!("{}: section [train]", path.display()))?;
        if cfg.demos.count == 0 {
            bail!("{}: field `demos.count` must be positive", path.display());
        }
        Ok(cfg)
    }

    pub fn kind(&self) -> Result<SkillKind> {
        Ok(self.skill.parse()?)
    }

    fn components(&self) -> Result<Components> {
        self.demos.components.parse().map_err(|e| anyhow::anyhow!("{e}"))
    }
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

/// Records the demos (topping up an interrupted recording) and fits the skill, once.
fn prepare_skill(cfg: &JobConfig, dir: &Path) -> Result<Skill> {
    let skill_path = dir.join("skill.json");
    if skill_path.exists() {
        return Ok(Skill::load(&skill_path)?);
    }
    let kind = cfg.kind()?;
    let demos = dir.join("demos");
    let layout = Layout::load_scene(&cfg.scene)?;
    let mut env = SimEnv::new(SimConfig::new(layout, kind))?;
    let opts = ResetOptions::default();
    let mut writer = kisgmm_core::DatasetWriter::open_or_create(&demos, kisgmm_sims::dataset_info(&env, false))?;
    let (mut seed, mut failed) = (cfg.demos.seed + writer.len() as u64, 0);
    while writer.len() < cfg.demos.count {
        if failed > 10 * cfg.demos.count {
            bail!("the scripted expert failed {failed} times in scene {}", cfg.scene);
        }
        match kisgmm_sims::record_demo(&mut env, seed, &opts)? {
            Some(d) => {
                writer.append(&d)?;
            }
            None => failed += 1,
        }
        seed += 1;
    }
    let fit = SkillFitConfig {
        components: cfg.components()?,
        em: EmConfig {
            seed: cfg.demos.fit_seed,
            ..EmConfig::default()
        },
    };
    let skill = crate::skill::fit_from_dataset(&demos, &fit)?;
    skill.save(&skill_path)?;
    Ok(skill)
}

fn write_curve(dir: &Path, curve: &[kisgmm_core::CurvePoint]) -> Result<()> {
    let mut csv = String::from(
        "episode,wall_secs,success_rate,ci95_low,ci95_high,train_success_rate,critic_loss,key_loss,key_error_m,key_presence_accuracy\n",
    );
    let opt = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    for p in curve {
        csv.push_str(&format!(
            "{},{:.3},{},{},{},{},{},{},{},{}\n",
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
    let svg = line_chart("Learning curve", "training episodes", "success rate", &series, false);
    kisgmm_core::write_bytes_atomic(&dir.join("curve.svg"), svg.as_bytes())?;
    let (w, h) = (640, 400);
    kisgmm_sims::write_png(
        &dir.join("curve.png"),
        w as u32,
        h as u32,
        &line_chart_rgb(&series, w, h),
    )?;
    Ok(())
}

/// `kisgmm train`.
pub fn train(a: TrainArgs) -> Result<()> {
    let (dir, cfg, resume) = match (&a.resume, &a.out, &a.config) {
        (Some(dir), None, None) => {
            let cfg = JobConfig::load(&dir.join(CONFIG_FILE))?;
            (dir.clone(), cfg, true)
        }
        (None, Some(out), Some(config)) => {
            if out.join(CONFIG_FILE).exists() {
                bail!(
                    "{} already holds a run; continue it with --resume {0} or pick another --out",
                    out.display()
                );
            }
            let cfg = JobConfig::load(config)?;
            std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
            let text = toml::to_string_pretty(&cfg)?;
            kisgmm_core::write_bytes_atomic(&out.join(CONFIG_FILE), text.as_bytes())?;
            crate::run_info::write_run_record(out, &cfg, &serde_json::json!({ "seed": cfg.train.seed }))?;
            (out.clone(), cfg, false)
        }
        _ => bail!("give --config FILE --out DIR for a new run, or --resume DIR alone"),
    };
    let kind = cfg.kind()?;
    let skill = prepare_skill(&cfg, &dir)?;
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

/// Loads a trained run's best checkpoint (or its latest, if none was evaluated best) for
/// evaluation: the job, its config and the skill kind.
pub fn load_run(dir: &Path) -> Result<(TrainJob, JobConfig)> {
    let cfg = JobConfig::load(&dir.join(CONFIG_FILE))?;
    let kind = cfg.kind()?;
    let skill = Skill::load(&dir.join("skill.json"))?;
    let mut job = TrainJob::new(cfg.train.clone(), skill, skill_gripper(kind), dir)?;
    let root = dir.join("checkpoints");
    let pointer = match kisgmm_core::read_pointer(&root, "best")? {
        Some(p) => p,
        None => kisgmm_core::read_pointer(&root, "latest")?
            .with_context(|| format!("{} has no checkpoint yet", dir.display()))?,
    };
    job.load_checkpoint(&root.join(&pointer.checkpoint))?;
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
                let cfg = JobConfig::load(&p).unwrap();
                assert_eq!(cfg.kind().unwrap().name(), p.file_stem().unwrap().to_str().unwrap());
                n += 1;
            }
        }
        assert_eq!(n, 3);
        let bad = std::env::temp_dir().join(format!("kisgmm-bad-job-{}.toml", std::process::id()));
        let text = std::fs::read_to_string(dir.join("drawer.toml"))
            .unwrap()
            .replace("\"drawer\"", "\"drawr\"");
        std::fs::write(&bad, text).unwrap();
        let e = format!("{:#}", JobConfig::load(&bad).unwrap_err());
        assert!(
            e.contains("kisgmm-bad-job") && e.contains("skill") && e.contains("drawr"),
            "{e}"
        );
        let _ = std::fs::remove_file(&bad);
    }
}
