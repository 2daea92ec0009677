//! `kisgmm render`: pictures of the simulated scenes.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use kisgmm_core::{Displacement, Env, ResetOptions};
use kisgmm_sims::{Layout, SimConfig, SimEnv, SkillKind, depth_to_rgb, write_png};

#[derive(Parser)]
pub struct RenderArgs {
    /// Scene name (A-D, from layouts/) or a layout file.
    #[arg(long, default_value = "A")]
    scene: String,
    /// wrist or static.
    #[arg(long, default_value = "static")]
    camera: String,
    /// none, easy, medium or hard.
    #[arg(long, default_value = "none")]
    displacement: String,
    /// Which skill's start pose the arm takes.
    #[arg(long, default_value = "drawer")]
    skill: SkillKind,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write the depth image here.
    #[arg(long)]
    depth_out: Option<PathBuf>,
    #[arg(long)]
    out: PathBuf,
}

pub fn render(a: RenderArgs) -> Result<()> {
    let layout = Layout::load_scene(&a.scene)?;
    let mut env = SimEnv::new(SimConfig::new(layout, a.skill))?;
    let opts = ResetOptions {
        displacement: Displacement::from_level(&a.displacement)?,
        ..ResetOptions::default()
    };
    env.reset(a.seed, &opts)?;
    let t = std::time::Instant::now();
    let (frame, far_m) = match a.camera.as_str() {
        "wrist" => (env.render_wrist()?, env.wrist_camera()?.far_m),
        "static" => {
            let cam = env.static_camera();
            (env.render_camera(&cam)?, cam.far_m)
        }
        other => anyhow::bail!("--camera {other}: expected wrist or static"),
    };
    let ms = t.elapsed().as_secs_f64() * 1e3;
    crate::ensure_parent(&a.out)?;
    let k = frame.intrinsics;
    write_png(&a.out, k.width, k.height, &frame.rgb).with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(p) = &a.depth_out {
        write_png(p, k.width, k.height, &depth_to_rgb(&frame.depth_m, far_m as f32))?;
    }
    println!(
        "wrote {} ({}x{} {} camera of scene {}, rendered in {ms:.1} ms, the one-off texture bake included)",
        a.out.display(),
        k.width,
        k.height,
        a.camera,
        a.scene
    );
    Ok(())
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
}

/// `kisgmm demos record`: scripted expert demos, appended to a dataset.
pub fn record(a: RecordArgs) -> Result<()> {
    if !(a.start_noise_m.is_finite() && a.start_noise_m >= 0.0) {
        anyhow::bail!("--start-noise-m {}: must be a finite distance >= 0", a.start_noise_m);
    }
    let layout = Layout::load_scene(&a.scene)?;
    let mut env = SimEnv::new(SimConfig::new(layout, a.skill))?;
    let opts = ResetOptions {
        render: !a.no_images,
        start_noise_m: a.start_noise_m,
        ..ResetOptions::default()
    };
    let mut writer = kisgmm_core::DatasetWriter::open_or_create(&a.out, kisgmm_sims::dataset_info(&env, !a.no_images))?;
    let bar = indicatif::ProgressBar::new(a.count as u64);
    let target = writer.len() + a.count;
    let summary = kisgmm_sims::record_until(&mut env, &mut writer, target, a.seed, &opts, &mut || bar.inc(1))?;
    bar.finish_and_clear();
    println!(
        "{}: {} {} demos of scene {} from episode seeds {}..{} ({} expert failures skipped), {} in the dataset",
        a.out.display(),
        summary.recorded,
        a.skill,
        a.scene,
        summary.first_seed,
        summary.next_seed,
        summary.expert_failures,
        writer.len()
    );
    Ok(())
}

#[derive(Parser)]
pub struct EvalArgs {
    #[arg(long, default_value = "A")]
    scene: String,
    /// The skill (for sac-gmm and kis-gmm: the run's).
    #[arg(long)]
    skill: Option<SkillKind>,
    /// gmm (a skill file), or sac-gmm / kis-gmm / key-gmm (a trained run's checkpoint;
    /// KIS-GMM and KEY-GMM are grounded at KEY and never see the scene's ground truth).
    #[arg(long, default_value = "gmm")]
    policy: String,
    #[arg(long)]
    skill_file: Option<PathBuf>,
    /// The run folder of `kisgmm train` (for sac-gmm and kis-gmm).
    #[arg(long)]
    run: Option<PathBuf>,
    /// Which of the run's checkpoints: best, latest, or a folder name under checkpoints/.
    #[arg(long, default_value = "best")]
    checkpoint: String,
    #[arg(long, default_value_t = 50)]
    trials: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// ground-truth or demo.
    #[arg(long, default_value = "ground-truth")]
    ref_point: kisgmm_core::RefPointSource,
    /// none, easy, medium or hard.
    #[arg(long, default_value = "none")]
    displacement: String,
    /// Standard deviation of the start position per axis (m).
    #[arg(long, default_value_t = ResetOptions::default().start_noise_m)]
    start_noise_m: f64,
    /// Half-width of the uniform noise on the object's place on the desk per axis (m).
    #[arg(long, default_value_t = ResetOptions::default().ref_point_noise_m)]
    ref_point_noise_m: f64,
    #[arg(long)]
    json: bool,
}

/// `kisgmm eval`: success rate of a policy over seeded trials.
pub fn eval(a: EvalArgs) -> Result<()> {
    let opts = ResetOptions {
        displacement: Displacement::from_level(&a.displacement)?,
        start_noise_m: a.start_noise_m,
        ref_point_noise_m: a.ref_point_noise_m,
        ..ResetOptions::default()
    };
    let (kind, report, grounded_at) = match a.policy.as_str() {
        "gmm" => {
            let (Some(kind), Some(file)) = (a.skill, &a.skill_file) else {
                anyhow::bail!("--policy gmm needs --skill and --skill-file");
            };
            let skill = kisgmm_core::Skill::load(file)?;
            let layout = Layout::load_scene(&a.scene)?;
            let mut env = SimEnv::new(SimConfig::new(layout, kind))?;
            let mut policy = kisgmm_core::SkillPolicy::new(skill, a.ref_point, kisgmm_sims::skill_gripper(kind));
            let bar = indicatif::ProgressBar::new(a.trials as u64);
            let mut ok = 0;
            let report = kisgmm_core::evaluate(&mut env, &mut policy, a.trials, a.seed, &opts, &mut |r| {
                ok += r.success as usize;
                bar.inc(1);
                bar.set_message(format!("{ok} successes"));
            })?;
            bar.finish_and_clear();
            (kind, report, format!("{:?} reference point", a.ref_point))
        }
        "sac-gmm" | "kis-gmm" | "key-gmm" => {
            let Some(run) = &a.run else {
                anyhow::bail!("--policy {} needs --run DIR (a `kisgmm train` folder)", a.policy);
            };
            let (mut job, cfg) = crate::train::load_run(run, &a.checkpoint)?;
            let kind: SkillKind = cfg.skill.parse()?;
            let want = match a.policy.as_str() {
                "kis-gmm" => kisgmm_core::Method::KisGmm,
                "key-gmm" => kisgmm_core::Method::KeyGmm,
                _ => kisgmm_core::Method::SacGmm,
            };
            if cfg.train.method != want {
                anyhow::bail!("{} trained {:?}, not {}", run.display(), cfg.train.method, a.policy);
            }
            if a.skill.is_some_and(|k| k != kind) {
                anyhow::bail!("{} trained the {} skill", run.display(), kind);
            }
            let layout = Layout::load_scene(&a.scene)?;
            let env = SimEnv::new(SimConfig::new(layout, kind))?;
            // KEY-grounded policies, and SAC-GMM at the demo reference point, meet the scene
            // as a target: without its ground truth (kept aside only to measure KEY).
            let grounding = match (want, a.ref_point) {
                (kisgmm_core::Method::SacGmm, kisgmm_core::RefPointSource::GroundTruth) => {
                    kisgmm_core::Grounding::GroundTruth
                }
                (kisgmm_core::Method::SacGmm, kisgmm_core::RefPointSource::Demo) => kisgmm_core::Grounding::Demo,
                _ => kisgmm_core::Grounding::Key,
            };
            let s = if grounding == kisgmm_core::Grounding::GroundTruth {
                let mut env = env;
                job.evaluate_grounded(&mut env, a.trials, a.seed, &opts, grounding)?
            } else {
                let (mut target, probe) = kisgmm_core::TargetEnv::new(env);
                job.set_ground_truth_probe(Some(probe));
                job.evaluate_grounded(&mut target, a.trials, a.seed, &opts, grounding)?
            };
            if let (Some(e), Some(p)) = (s.key_error_m, s.key_presence_accuracy) {
                eprintln!(
                    "KEY on the evaluation frames: mean 3-D error {:.2} cm, presence accuracy {:.1}%, running-average (anchor) error {}",
                    e * 100.0,
                    p * 100.0,
                    s.key_anchor_error_m
                        .map_or("-".into(), |a| format!("{:.2} cm", a * 100.0))
                );
            }
            let results = s
                .results
                .iter()
                .map(|r| kisgmm_core::TrialResult {
                    seed: r.seed,
                    success: r.success,
                    steps: r.steps,
                })
                .collect();
            (
                kind,
                kisgmm_core::EvalReport {
                    success_rate: s.success_rate,
                    ci95: s.ci95,
                    trials: results,
                },
                format!("grounded at {grounding:?}"),
            )
        }
        other => anyhow::bail!("--policy {other}: gmm, sac-gmm, kis-gmm or key-gmm"),
    };
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "scene": a.scene, "skill": kind.name(), "policy": a.policy, "ref_point": a.ref_point, "grounding": grounded_at,
                "displacement": a.displacement, "seed": a.seed,
                "success_rate": report.success_rate, "ci95": report.ci95, "trials": report.trials,
            })
        );
    } else {
        println!(
            "{} {} in scene {} ({grounded_at}): {:.0}% of {} trials succeeded (95% CI {:.0}-{:.0}%)",
            a.policy,
            kind,
            a.scene,
            report.success_rate * 100.0,
            a.trials,
            report.ci95[0] * 100.0,
            report.ci95[1] * 100.0
        );
    }
    Ok(())
}

#[derive(Parser)]
pub struct RefineArgs {
    #[arg(long, default_value = "A")]
    scene: String,
    #[arg(long)]
    skill: SkillKind,
    #[arg(long)]
    skill_file: PathBuf,
    #[arg(long, default_value_t = 200)]
    episodes: usize,
    #[arg(long, default_value_t = 50)]
    eval_every: usize,
    #[arg(long, default_value_t = 30)]
    eval_trials: usize,
    /// Largest change of each mean coordinate.
    #[arg(long, default_value_t = 0.03)]
    mean_range: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// SAC-GMM settings (TOML); --mean-range and --seed override its values.
    #[arg(long)]
    config: Option<PathBuf>,
}

/// `kisgmm refine`: SAC-GMM refinement of a skill in a scene (ground-truth reference point),
/// with the learning curve on fixed evaluation seeds: a quick loop for trying SAC-GMM
/// settings. The full training job (configs, checkpoints, resume, KEY) is `kisgmm train`.
pub fn refine(a: RefineArgs) -> Result<()> {
    let skill = kisgmm_core::Skill::load(&a.skill_file)?;
    let layout = Layout::load_scene(&a.scene)?;
    let mut env = SimEnv::new(SimConfig::new(layout, a.skill))?;
    let mut cfg: kisgmm_core::SacGmmConfig = match &a.config {
        Some(p) => toml::from_str(&std::fs::read_to_string(p)?)?,
        None => kisgmm_core::SacGmmConfig::default(),
    };
    cfg.delta.mean_range = a.mean_range;
    cfg.sac.seed = a.seed;
    let mut agent = kisgmm_core::SacGmmAgent::new(
        skill,
        kisgmm_core::RefPointSource::GroundTruth,
        kisgmm_sims::skill_gripper(a.skill),
        cfg,
        0,
    )?;
    let opts = ResetOptions::default();
    let eval_seed = 1_000_000;
    let (rate, ci) = agent.evaluate(
        &mut env,
        a.eval_trials,
        eval_seed,
        &opts,
        &mut kisgmm_core::NoPerception,
    )?;
    println!(
        "episode 0: success {:.0}% (95% CI {:.0}-{:.0}%)",
        rate * 100.0,
        ci[0] * 100.0,
        ci[1] * 100.0
    );
    let bar = indicatif::ProgressBar::new(a.episodes as u64);
    let t = std::time::Instant::now();
    let mut recent = Vec::new();
    for ep in 1..=a.episodes {
        let r = agent.run_episode(
            &mut env,
            a.seed * 1_000_003 + ep as u64,
            &opts,
            true,
            &mut kisgmm_core::NoPerception,
        )?;
        recent.push(r.success);
        bar.inc(1);
        if ep % a.eval_every == 0 {
            let (rate, ci) = agent.evaluate(
                &mut env,
                a.eval_trials,
                eval_seed,
                &opts,
                &mut kisgmm_core::NoPerception,
            )?;
            let train_rate = recent.iter().filter(|s| **s).count() as f64 / recent.len() as f64;
            recent.clear();
            bar.suspend(|| println!(
                "episode {ep}: success {:.0}% (95% CI {:.0}-{:.0}%), training episodes {:.0}%, alpha {:.4}, critic loss {}, {:.0} s",
                rate * 100.0,
                ci[0] * 100.0,
                ci[1] * 100.0,
                train_rate * 100.0,
                agent.sac().alpha(),
                agent.last_losses.map_or("-".into(), |l| format!("{:.4}", l.critic)),
                t.elapsed().as_secs_f64(),
            ));
        }
    }
    bar.finish_and_clear();
    Ok(())
}
