//! `kisgmm render` and `kisgmm eval`: pictures of the simulated scenes, and success rates of
//! a skill or a trained run in them.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use kisgmm_core::{
    Anchoring, CheckpointRef, DisplacementLevel, Env, MAX_DESK_YAW_RAD, Method, RefPointSource, ResetOptions, SkillKind,
};
use kisgmm_session::{EvaluateSpec, JobEvent, JobOutcome, JobSpec, PolicySpec};
use kisgmm_sims::{CameraKind, SimWorkbench, depth_to_rgb, write_png};

use crate::follow::follow;

#[derive(Parser)]
pub struct RenderArgs {
    /// Scene name (A-D, from layouts/) or a layout file.
    #[arg(long, default_value = "A")]
    scene: String,
    /// wrist or static.
    #[arg(long, default_value = "static")]
    camera: CameraKind,
    /// none, easy, medium or hard.
    #[arg(long, default_value = "none")]
    displacement: DisplacementLevel,
    /// Which skill's start pose the arm takes.
    #[arg(long, default_value = "drawer")]
    skill: SkillKind,
    /// Turn the desk by this much about the vertical through its top's centre (degrees,
    /// counter-clockwise seen from above).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    desk_yaw_deg: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write the depth image here.
    #[arg(long)]
    depth_out: Option<PathBuf>,
    #[arg(long)]
    out: PathBuf,
}

pub fn render(a: RenderArgs) -> Result<()> {
    let mut env = SimWorkbench::default().sim_env(&a.scene, a.skill)?;
    let opts = ResetOptions {
        displacement: a.displacement.range(),
        desk_yaw_rad: (a.desk_yaw_deg != 0.0).then(|| a.desk_yaw_deg.to_radians()),
        ..ResetOptions::default()
    };
    env.reset(a.seed, &opts)?;
    let t = std::time::Instant::now();
    let frame = env.render_view(a.camera)?;
    let far_m = env.camera(a.camera)?.far_m;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    crate::ensure_parent(&a.out)?;
    let k = frame.intrinsics;
    write_png(&a.out, k.width, k.height, &frame.rgb).with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(p) = &a.depth_out {
        crate::ensure_parent(p)?;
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

/// What `kisgmm eval --policy` names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PolicyArg {
    Gmm,
    Trained(Method),
}

impl std::str::FromStr for PolicyArg {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "gmm" => Ok(PolicyArg::Gmm),
            other => other
                .parse::<Method>()
                .map(PolicyArg::Trained)
                .map_err(|_| format!("`{other}`: gmm, sac-gmm, kis-gmm or key-gmm")),
        }
    }
}

#[derive(Parser)]
pub struct EvalArgs {
    #[arg(long, default_value = "A")]
    scene: String,
    /// The skill (default: the skill file's or the run's; given, it must agree with them).
    #[arg(long)]
    skill: Option<SkillKind>,
    /// gmm (a skill file), or sac-gmm / kis-gmm / key-gmm (a trained run's checkpoint;
    /// KIS-GMM and KEY-GMM are grounded at KEY and never see the scene's ground truth).
    #[arg(long, default_value = "gmm")]
    policy: PolicyArg,
    #[arg(long)]
    skill_file: Option<PathBuf>,
    /// The run folder of `kisgmm train` (for sac-gmm, kis-gmm and key-gmm).
    #[arg(long)]
    run: Option<PathBuf>,
    /// Which of the run's checkpoints: best, latest, or a folder name under checkpoints/.
    #[arg(long, default_value = "best")]
    checkpoint: CheckpointRef,
    #[arg(long, default_value_t = 50)]
    trials: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// ground-truth or demo.
    #[arg(long, default_value = "ground-truth")]
    ref_point: RefPointSource,
    /// none, easy, medium or hard.
    #[arg(long, default_value = "none")]
    displacement: DisplacementLevel,
    /// Also turn the desk by a random angle in [-D, D] degrees about the vertical through its
    /// top's centre (up to 45; turns that would bring the desk within 15 cm of the robot's
    /// base are drawn again).
    #[arg(long, default_value_t = 0.0, value_name = "D")]
    yaw_max_deg: f64,
    /// Turn the desk by exactly this much instead (degrees, counter-clockwise seen from above).
    #[arg(long, value_name = "A", conflicts_with = "yaw_max_deg", allow_hyphen_values = true)]
    desk_yaw_deg: Option<f64>,
    /// point (the paper: the skill moves with its object's reference point) or pose (it also
    /// turns with the object: the ground truth's yaw, or for kis-gmm / key-gmm the handle's
    /// yaw read from the wrist depth around KEY's point).
    #[arg(long, default_value = "point")]
    anchoring: Anchoring,
    /// Standard deviation of the start position per axis (m).
    #[arg(long, default_value_t = ResetOptions::default().start_noise_m)]
    start_noise_m: f64,
    /// Half-width of the uniform noise on the object's place on the desk per axis (m).
    #[arg(long, default_value_t = ResetOptions::default().ref_point_noise_m)]
    ref_point_noise_m: f64,
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    rerun: crate::rerun_args::RerunArgs,
}

/// `kisgmm eval`: success rate of a policy over seeded trials.
pub fn eval(a: EvalArgs) -> Result<()> {
    let policy = match a.policy {
        PolicyArg::Gmm => PolicySpec::Gmm {
            skill_file: a.skill_file.clone().context("--policy gmm needs --skill-file")?,
            ref_point: a.ref_point,
        },
        PolicyArg::Trained(method) => PolicySpec::Run {
            run: a
                .run
                .clone()
                .with_context(|| format!("--policy {method} needs --run DIR (a `kisgmm train` folder)"))?,
            checkpoint: a.checkpoint.clone(),
            method,
            ref_point: a.ref_point,
        },
    };
    let policy_name = policy.name();
    if !(a.yaw_max_deg.is_finite() && (0.0..=MAX_DESK_YAW_RAD.to_degrees() + 1e-9).contains(&a.yaw_max_deg)) {
        anyhow::bail!(
            "--yaw-max-deg {}: must lie in [0, {:.0}] degrees",
            a.yaw_max_deg,
            MAX_DESK_YAW_RAD.to_degrees()
        );
    }
    // The minimum absorbs the rounding of 45 degrees into radians.
    let displacement = a
        .displacement
        .range_turned(a.yaw_max_deg.to_radians().min(MAX_DESK_YAW_RAD));
    let spec = JobSpec::Evaluate(EvaluateSpec {
        scene: a.scene.clone(),
        skill: a.skill,
        policy,
        anchoring: a.anchoring,
        trials: a.trials,
        seed: a.seed,
        options: ResetOptions {
            displacement,
            desk_yaw_rad: a.desk_yaw_deg.map(f64::to_radians),
            start_noise_m: a.start_noise_m,
            ref_point_noise_m: a.ref_point_noise_m,
            ..ResetOptions::default()
        },
        watch: None,
        rerun: a.rerun.spec(1)?,
    });
    let mut ok = 0;
    let JobOutcome::Evaluated {
        skill,
        grounding,
        report,
    } = follow(spec, &mut |e, bar| {
        if let JobEvent::Trial { result, .. } = e {
            ok += result.success as usize;
            bar.set_message(format!("{ok} successes"));
        }
    })?
    else {
        anyhow::bail!("the evaluation gave no report");
    };
    let grounding = serde_json::to_value(grounding)?;
    let grounding = grounding.as_str().unwrap_or("?");
    if let (Some(e), Some(p)) = (report.key.error_m, report.key.presence_accuracy) {
        eprintln!(
            "KEY on the evaluation frames: mean 3-D error {:.2} cm, presence accuracy {:.1}%, running-average (anchor) error {}",
            e * 100.0,
            p * 100.0,
            report
                .key
                .anchor_error_m
                .map_or("-".into(), |a| format!("{:.2} cm", a * 100.0))
        );
    }
    if let Some(y) = report.key.yaw_error_rad {
        eprintln!(
            "the handle's yaw read around KEY's point: mean error {:.1} degrees",
            y.to_degrees()
        );
    }
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "scene": a.scene, "skill": skill, "policy": policy_name, "ref_point": a.ref_point,
                "grounding": grounding, "displacement": a.displacement, "yaw_max_deg": a.yaw_max_deg,
                "desk_yaw_deg": a.desk_yaw_deg,
                "anchoring": a.anchoring, "seed": a.seed,
                "success_rate": report.success_rate, "ci95": report.ci95, "trials": report.trials,
                "key": report.key,
            })
        );
    } else {
        println!(
            "{policy_name} {skill} in scene {} (grounded at {grounding}, {}-anchored): {:.0}% of {} trials succeeded (95% CI {:.0}-{:.0}%)",
            a.scene,
            a.anchoring,
            report.success_rate * 100.0,
            a.trials,
            report.ci95[0] * 100.0,
            report.ci95[1] * 100.0
        );
    }
    Ok(())
}
