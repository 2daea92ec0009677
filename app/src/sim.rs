//! `kisgmm render` and `kisgmm eval`: pictures of the simulated scenes, and success rates of
//! a skill or a trained run in them.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use kisgmm_core::{
    Anchoring, CameraFrame, CheckpointRef, DisplacementLevel, Env, KeyView, MAX_DESK_YAW_RAD, Method, RefPointSource,
    ResetOptions, SkillKind,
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
    /// Draw what the KEY of this trained run (a `kisgmm train` folder) reads in the wrist
    /// image: its heatmap in red, its estimate (magenta) and the ground truth (green), and
    /// print both and the error. Needs --camera wrist.
    #[arg(long)]
    key_run: Option<PathBuf>,
    /// With --key-run: which of its checkpoints (best, latest, or a folder under checkpoints/).
    #[arg(long, default_value = "best")]
    checkpoint: CheckpointRef,
    /// Write the pictures this many times the camera's size, each pixel a block (1-16): the
    /// 84 x 84 wrist image is hard to read as it is.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=16))]
    scale: u32,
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
    if a.key_run.is_some() && a.camera != CameraKind::Wrist {
        anyhow::bail!("--key-run reads KEY in the wrist image: add --camera wrist");
    }
    let obs = env.reset(a.seed, &opts)?;
    let t = std::time::Instant::now();
    let frame = env.render_view(a.camera)?;
    let far_m = env.camera(a.camera)?.far_m;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    crate::ensure_parent(&a.out)?;
    let k = frame.intrinsics;
    let mut rgb = frame.rgb.clone();
    if let Some(run) = &a.key_run {
        let view = kisgmm_session::key_reading(run, &a.checkpoint, a.skill, &frame)?
            .with_context(|| format!("{} trains no KEY (its method is not kis-gmm or key-gmm)", run.display()))?;
        draw_key_reading(&frame, &view, obs.ref_point_in_world, &mut rgb);
    }
    let (w, h) = (k.width * a.scale, k.height * a.scale);
    write_png(&a.out, w, h, &upscale(&rgb, k.width, a.scale))
        .with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(p) = &a.depth_out {
        crate::ensure_parent(p)?;
        let depth = upscale(&depth_to_rgb(&frame.depth_m, far_m as f32), k.width, a.scale);
        write_png(p, w, h, &depth).with_context(|| format!("writing {}", p.display()))?;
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

/// An RGB image `width` pixels wide, each pixel repeated `scale` times along both axes.
fn upscale(rgb: &[u8], width: u32, scale: u32) -> Vec<u8> {
    let (w, s) = (width as usize, scale as usize);
    if s == 1 || w == 0 {
        return rgb.to_vec();
    }
    let mut out = Vec::with_capacity(rgb.len() * s * s);
    for row in rgb.chunks_exact(3 * w) {
        let wide: Vec<u8> = row.chunks_exact(3).flat_map(|px| px.repeat(s)).collect();
        for _ in 0..s {
            out.extend_from_slice(&wide);
        }
    }
    out
}

/// Where a world point falls in `frame`'s image (pixels, u right and v down) and its depth
/// along the optical axis; None behind the camera.
fn project(frame: &CameraFrame, p_in_world: [f64; 3]) -> Option<([f64; 2], f64)> {
    let m = kisgmm_core::nalgebra::Matrix4::from_row_slice(&frame.world_from_camera);
    let c = m.try_inverse()? * kisgmm_core::nalgebra::Vector4::new(p_in_world[0], p_in_world[1], p_in_world[2], 1.0);
    frame.intrinsics.project([c.x, c.y, c.z])
}

/// KEY's reading drawn into `rgb` (the frame's image): the heatmap as a red tint scaled to
/// its peak, a magenta cross at KEY's estimate, a green one at the ground truth; printed
/// with the error.
fn draw_key_reading(frame: &CameraFrame, view: &KeyView, truth: Option<[f64; 3]>, rgb: &mut [u8]) {
    let (w, h) = (frame.intrinsics.width as usize, frame.intrinsics.height as usize);
    if let Some(hm) = &view.heatmap {
        for (px, p) in rgb.chunks_exact_mut(3).zip(hm.relative_per_pixel(w, h)) {
            let a = 0.7 * p.clamp(0.0, 1.0);
            px[0] = (px[0] as f32 * (1.0 - a) + 255.0 * a) as u8;
            px[1] = (px[1] as f32 * (1.0 - a)) as u8;
            px[2] = (px[2] as f32 * (1.0 - a)) as u8;
        }
    }
    let mut cross = |uv: [f64; 2], colour: [u8; 3]| {
        let (cu, cv) = (uv[0].round() as i64, uv[1].round() as i64);
        for d in -3i64..=3 {
            for (u, v) in [(cu + d, cv), (cu, cv + d)] {
                if (0..w as i64).contains(&u) && (0..h as i64).contains(&v) {
                    let i = 3 * (v as usize * w + u as usize);
                    rgb[i..i + 3].copy_from_slice(&colour);
                }
            }
        }
    };
    let truth_in_image = truth.and_then(|t| project(frame, t));
    if let Some((uv, _)) = truth_in_image {
        cross(uv, [0, 255, 0]);
    }
    let Some(pred) = view.prediction else {
        println!("KEY made no prediction");
        return;
    };
    cross(pred.uv_px, [255, 0, 255]);
    let [x, y, z] = pred.pos_in_world;
    println!(
        "KEY: ({x:.3}, {y:.3}, {z:.3}) m in the world, at pixel ({:.1}, {:.1}), depth {:.3} m, presence {:.2}",
        pred.uv_px[0], pred.uv_px[1], pred.pos_in_camera[2], pred.presence
    );
    if let (Some(t), Some((uv, depth_m))) = (truth, truth_in_image) {
        let err_m = ((x - t[0]).powi(2) + (y - t[1]).powi(2) + (z - t[2]).powi(2)).sqrt();
        println!(
            "ground truth: ({:.3}, {:.3}, {:.3}) m, at pixel ({:.1}, {:.1}), depth {depth_m:.3} m; KEY is {:.2} cm off ({:.1} px, {:+.2} cm in depth)",
            t[0],
            t[1],
            t[2],
            uv[0],
            uv[1],
            err_m * 100.0,
            ((pred.uv_px[0] - uv[0]).powi(2) + (pred.uv_px[1] - uv[1]).powi(2)).sqrt(),
            (pred.pos_in_camera[2] - depth_m) * 100.0
        );
    }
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

#[cfg(test)]
mod tests {
    use super::upscale;

    #[test]
    fn upscaling_repeats_each_pixel_in_a_block() {
        let rgb = [1, 2, 3, 4, 5, 6];
        let big = upscale(&rgb, 2, 2);
        let row = [1, 2, 3, 1, 2, 3, 4, 5, 6, 4, 5, 6];
        assert_eq!(big, [row, row].concat());
        assert_eq!(upscale(&rgb, 2, 1), rgb);
    }
}
