//! `kisgmm quickstart`: the main job. Generates (or reuses) a synthetic demo dataset, fits a
//! skill, checks that it converges, rolls it out and re-anchors it; then records scripted
//! drawer demos in simulated scene A, fits a skill and measures its success in scenes A-D.
//! The skills, plots and a run record go to the output folder.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use kisgmm_core::nalgebra::Vector3;
use kisgmm_core::{
    Chart, ChartKind, Components, ConvergenceConfig, Corner, DemoDataset, EmConfig, Line, LinearDemoConfig, PALETTE,
    RefPointSource, ResetOptions, Series, Skill, SkillFitConfig, SkillKind, font_available, line_chart,
};
use kisgmm_session::{DemoSource, EvaluateSpec, FitSpec, JobEvent, JobOutcome, JobSpec, PolicySpec, RecordSpec};
use serde::Serialize;

use crate::follow::follow;

#[derive(Parser, Serialize)]
pub struct Args {
    /// Output folder (demos/, skill.json, plots, run.json).
    #[arg(long, default_value = "runs/quickstart")]
    out: PathBuf,
    /// Components: a number, `auto` or `auto:MIN-MAX` (BIC).
    #[arg(long, default_value = "auto:1-6")]
    #[serde(serialize_with = "as_string")]
    components: Components,
    /// Seed of the synthetic demos, EM and the stochastic rollout.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// How many synthetic demos to generate when the folder has none.
    #[arg(long, default_value_t = 10)]
    count: usize,
}

fn as_string<S: serde::Serializer>(c: &Components, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.collect_str(c)
}

#[derive(Serialize)]
struct SimSummary {
    skill: &'static str,
    components: usize,
    trials: usize,
    /// Success rate per scene with the scene's ground-truth reference point.
    ground_truth: Vec<(String, f64)>,
    /// Success rate per scene with the reference point of the source demos (scene A).
    source_ref_point: Vec<(String, f64)>,
}

/// The simulation part: scripted drawer demos in scene A, a GMM skill, and its success in
/// A-D with each scene's reference point and with A's; each step a job of the session.
fn simulate(args: &Args) -> Result<SimSummary> {
    let skill_kind = SkillKind::Drawer;
    let (count, trials, components) = (10, 20, 6);
    let dir = args.out.join("sim-demos-A-drawer");
    if DemoDataset::summary(&dir)?.is_none() {
        let spec = JobSpec::Record(RecordSpec {
            source: DemoSource::Scripted {
                scene: "A".into(),
                skill: skill_kind,
                seed: args.seed,
                start_noise_m: ResetOptions::default().start_noise_m,
                images: false,
            },
            count,
            out: dir.clone(),
            rerun: None,
        });
        follow(spec, &mut |_, _| {})?;
    }
    let skill_file = args.out.join("sim-drawer-skill.json");
    let spec = JobSpec::Fit(FitSpec {
        demos: dir.clone(),
        components: Components::Fixed(components),
        restarts: EmConfig::default().restarts,
        seed: args.seed,
        out: skill_file.clone(),
    });
    follow(spec, &mut |_, _| {})?;
    println!(
        "7. simulation: {count} scripted drawer demos in scene A ({}), a {components}-component skill; success over {trials} trials:",
        dir.display()
    );
    let mut summary = SimSummary {
        skill: skill_kind.name(),
        components,
        trials,
        ground_truth: Vec::new(),
        source_ref_point: Vec::new(),
    };
    for scene in ["A", "B", "C", "D"] {
        let mut rates = [0.0; 2];
        for (i, ref_point) in [RefPointSource::GroundTruth, RefPointSource::Demo]
            .into_iter()
            .enumerate()
        {
            let spec = JobSpec::Evaluate(EvaluateSpec {
                scene: scene.into(),
                skill: Some(skill_kind),
                policy: PolicySpec::Gmm {
                    skill_file: skill_file.clone(),
                    ref_point,
                },
                anchoring: kisgmm_core::Anchoring::Point,
                trials,
                seed: args.seed,
                options: ResetOptions::default(),
                watch: None,
                rerun: None,
            });
            if let JobOutcome::Evaluated { report, .. } = follow(spec, &mut |_, _| {})? {
                rates[i] = report.success_rate;
            }
        }
        println!(
            "   scene {scene}: {:.0}% anchored at the scene's reference point, {:.0}% anchored at A's",
            rates[0] * 100.0,
            rates[1] * 100.0
        );
        summary.ground_truth.push((scene.into(), rates[0]));
        summary.source_ref_point.push((scene.into(), rates[1]));
    }
    Ok(summary)
}

#[derive(Serialize)]
struct Summary {
    components: usize,
    mean_log_likelihood: f64,
    bic: f64,
    convergence_reached: usize,
    convergence_starts: usize,
    convergence_median_m: f64,
    rollout_end_dist_m: Vec<f64>,
    moved_ref_end_dist_m: f64,
    moved_ref_shift_error_m: f64,
    stochastic_end_dist_m: f64,
}

/// A path seen from above: (x, y) in world.
fn top_view(path: &[Vector3<f64>]) -> Vec<(f64, f64)> {
    path.iter().map(|p| (p[0], p[1])).collect()
}

/// Writes `<stem>.png` and `<stem>.svg` in a TrueType font; where no font is installed, the
/// SVG alone with the older minimal charts.
fn write_lines_chart(chart: &Chart, dir: &std::path::Path, stem: &str) -> Result<()> {
    if font_available() {
        return Ok(chart.write(dir, stem)?);
    }
    let ChartKind::Lines { lines, .. } = &chart.kind else {
        anyhow::bail!("{stem}: not a line chart");
    };
    let series: Vec<Series> = lines
        .iter()
        .map(|l| Series {
            name: l.name.clone(),
            points: l.points.clone(),
        })
        .collect();
    let equal = stem == "rollouts";
    let svg = line_chart(&chart.title, &chart.x_label, &chart.y_label, &series, equal);
    kisgmm_core::write_bytes_atomic(&dir.join(format!("{stem}.svg")), svg.as_bytes())?;
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    let demo_dir = args.out.join("demos");
    let fresh = DemoDataset::summary(&demo_dir)?.is_none();
    if fresh {
        let n = crate::demos::synthesise(&demo_dir, args.count, LinearDemoConfig::default().steps, args.seed)?;
        println!(
            "1. demos: wrote {n} synthetic point-mass demos (noisy stable linear system) to {}",
            demo_dir.display()
        );
    }
    let data = DemoDataset::load(&demo_dir).with_context(|| format!("loading {}", demo_dir.display()))?;
    if !fresh {
        println!(
            "1. demos: loaded {} demos from {}",
            data.demos.len(),
            demo_dir.display()
        );
    }
    let cfg = SkillFitConfig {
        components: args.components,
        em: EmConfig {
            seed: args.seed,
            ..EmConfig::default()
        },
    };
    let skill_path = args.out.join("skill.json");
    let spec = JobSpec::Fit(FitSpec {
        demos: demo_dir.clone(),
        components: args.components,
        restarts: cfg.em.restarts,
        seed: args.seed,
        out: skill_path.clone(),
    });
    let JobOutcome::Fitted {
        em_iterations,
        em_converged,
        em_history,
        ..
    } = follow(spec, &mut |e, bar| {
        if let JobEvent::Fitted { components, bic } = e {
            bar.set_message(format!("K={components}: BIC {bic:.1}"));
        }
    })?
    else {
        anyhow::bail!("the fit gave no skill");
    };
    let skill = Skill::load(&skill_path)?;
    println!(
        "2. skill: {} components chosen by BIC over {} (EM: {} iterations, {}), saved to {}",
        skill.gmm().n_components(),
        args.components,
        em_iterations,
        if em_converged {
            "converged"
        } else {
            "hit the iteration cap"
        },
        skill_path.display()
    );
    let report = skill.check_convergence(&ConvergenceConfig {
        seed: args.seed,
        ..ConvergenceConfig::default()
    });
    crate::skill::print_skill(&skill, &report);

    // Rollouts from three new starts.
    let x_star = skill.ref_point_in_world();
    let start_mean = x_star + Vector3::from(skill.stats().start_offset_mean);
    let starts = [
        start_mean,
        start_mean + Vector3::new(0.04, -0.03, 0.02),
        start_mean + Vector3::new(-0.05, 0.02, -0.04),
    ];
    let steps = 2 * skill.stats().demo_steps;
    let mut end_dists = Vec::new();
    let mut lines = Vec::new();
    println!(
        "3. rollouts of {steps} steps ({:.2} s) from new starts:",
        steps as f64 * skill.dt_secs()
    );
    for (i, s) in starts.iter().enumerate() {
        let path = skill.rollout(*s, steps);
        let end = path[path.len() - 1];
        let d = (end - skill.target_in_world()).norm();
        end_dists.push(d);
        println!(
            "   start ({:+.3}, {:+.3}, {:+.3}) -> end ({:+.3}, {:+.3}, {:+.3}), {:.4} m from x*",
            s[0], s[1], s[2], end[0], end[1], end[2], d
        );
        lines.push(Line::new(format!("rollout {i}"), PALETTE[i % 5], 2, top_view(&path)));
    }

    // Re-anchor: the same skill at a displaced reference point.
    let shift = Vector3::new(0.25, -0.10, 0.05);
    let moved = skill.with_ref_point_in_world(x_star + shift);
    let a = skill.rollout(starts[0], steps);
    let b = moved.rollout(starts[0] + shift, steps);
    let shift_err = a
        .iter()
        .zip(&b)
        .map(|(p, q)| ((q - p) - shift).norm())
        .fold(0.0, f64::max);
    let moved_end = (b[b.len() - 1] - moved.target_in_world()).norm();
    println!(
        "4. moved x* by ({:+.2}, {:+.2}, {:+.2}) m: the rollout ends {moved_end:.4} m from the new x*, and follows the old one shifted to within {shift_err:.1e} m",
        shift[0], shift[1], shift[2]
    );
    lines.push(Line::new("x* moved", PALETTE[5], 2, top_view(&b)));
    let stoch = skill.rollout_stochastic(starts[0], steps, 0.7, args.seed);
    let stoch_end = (stoch[stoch.len() - 1] - skill.target_in_world()).norm();
    println!(
        "5. stochastic rollout (velocities sampled in the 70% confidence region, seed {}): ends {stoch_end:.4} m from x*",
        args.seed
    );
    lines.push(Line::new("stochastic", PALETTE[6], 2, top_view(&stoch)));
    for (k, d) in data.demos.iter().take(3).enumerate() {
        let mut demo = Line::new(
            "demos",
            PALETTE[7],
            1,
            d.ee_pos_in_world.iter().map(|p| (p[0], p[1])).collect(),
        );
        demo.in_legend = k == 0;
        lines.push(demo);
    }
    for (p, name, color) in [(x_star, "x*", [0, 0, 0]), (x_star + shift, "x* moved", PALETTE[5])] {
        lines.push(Line::new(name, color, 2, vec![(p[0], p[1])]));
    }
    let ll = Line::new(
        "penalised",
        PALETTE[0],
        2,
        em_history.iter().enumerate().map(|(i, v)| (i as f64, *v)).collect(),
    );
    let rollouts = Chart::lines(
        "Skill rollouts (top view)",
        "x in world (m)",
        "y in world (m)",
        lines,
        true,
    )
    .with_legend(Corner::UpperRight);
    let em = Chart::lines(
        "EM log-likelihood per sample",
        "iteration",
        "mean log-likelihood",
        vec![ll],
        false,
    );
    for (chart, stem) in [(rollouts, "rollouts"), (em, "em_loglik")] {
        write_lines_chart(&chart, &args.out, stem)?;
    }

    let summary = Summary {
        components: skill.gmm().n_components(),
        mean_log_likelihood: skill.stats().mean_log_likelihood,
        bic: skill.stats().bic,
        convergence_reached: report.reached,
        convergence_starts: report.starts(),
        convergence_median_m: report.median_final_dist_m(),
        rollout_end_dist_m: end_dists,
        moved_ref_end_dist_m: moved_end,
        moved_ref_shift_error_m: shift_err,
        stochastic_end_dist_m: stoch_end,
    };
    println!(
        "6. plots: {} and {}",
        args.out.join("rollouts.png").display(),
        args.out.join("em_loglik.png").display()
    );
    let sim = simulate(&args)?;
    kisgmm_session::write_run_record(&args.out, &(&args, &cfg), &(&summary, &sim))?;
    println!(
        "8. wrote {} (skill.json, rollouts.png/.svg, em_loglik.png/.svg, the simulation's demos and skill, run.json)",
        args.out.display()
    );
    if !report.all_reached() {
        println!(
            "   note: {} of {} convergence rollouts missed the target",
            report.starts() - report.reached,
            report.starts()
        );
    }
    Ok(())
}
