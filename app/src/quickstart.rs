//! `kisgmm quickstart`: the main job. Generates (or reuses) a synthetic demo dataset, fits a
//! skill, checks that it converges, rolls it out and re-anchors it; then records scripted
//! drawer demos in simulated scene A, fits a skill and measures its success in scenes A-D.
//! The skills, plots and a run record go to the output folder.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use kisgmm_core::nalgebra::Vector3;
use kisgmm_core::{
    Components, ConvergenceConfig, DemoDataset, EmConfig, LinearDemoConfig, MANIFEST_FILE, Skill, SkillFitConfig,
};
use serde::Serialize;

use kisgmm_core::{Series, line_chart};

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
/// A-D with each scene's reference point and with A's.
fn simulate(args: &Args) -> Result<SimSummary> {
    use kisgmm_core::{DatasetWriter, RefPointSource, ResetOptions, SkillPolicy, evaluate};
    use kisgmm_sims::{Layout, SimConfig, SimEnv, SkillKind, dataset_info, record_demo, skill_gripper};
    let skill_kind = SkillKind::Drawer;
    let (count, trials, components) = (10, 20, 6);
    let dir = args.out.join("sim-demos-A-drawer");
    let mut env = SimEnv::new(SimConfig::new(Layout::load_scene("A")?, skill_kind))?;
    if !dir.join(MANIFEST_FILE).exists() {
        let mut w = DatasetWriter::open_or_create(&dir, dataset_info(&env, false))?;
        let mut seed = args.seed;
        let bar = ProgressBar::new(count as u64);
        while w.len() < count && seed < args.seed + 10 * count as u64 {
            if let Some(d) = record_demo(&mut env, seed, &ResetOptions::default())? {
                w.append(&d)?;
                bar.inc(1);
            }
            seed += 1;
        }
        bar.finish_and_clear();
    }
    let data = DemoDataset::load(&dir)?;
    let fit_cfg = SkillFitConfig {
        components: Components::Fixed(components),
        em: EmConfig {
            seed: args.seed,
            ..EmConfig::default()
        },
    };
    let (skill, _) = Skill::fit(skill_kind.name(), &data.demos, data.info.control_hz, &fit_cfg)?;
    skill.save(&args.out.join("sim-drawer-skill.json"))?;
    println!(
        "7. simulation: {} scripted drawer demos in scene A ({}), a {components}-component skill; success over {trials} trials:",
        data.demos.len(),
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
        let mut env = SimEnv::new(SimConfig::new(Layout::load_scene(scene)?, skill_kind))?;
        let mut rates = [0.0; 2];
        for (i, source) in [RefPointSource::GroundTruth, RefPointSource::Demo]
            .into_iter()
            .enumerate()
        {
            let mut policy = SkillPolicy::new(skill.clone(), source, skill_gripper(skill_kind));
            rates[i] = evaluate(
                &mut env,
                &mut policy,
                trials,
                args.seed,
                &ResetOptions::default(),
                &mut |_| {},
            )?
            .success_rate;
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

pub fn run(args: Args) -> Result<()> {
    let demo_dir = args.out.join("demos");
    let fresh = !demo_dir.join(MANIFEST_FILE).exists();
    if fresh {
        let cfg = LinearDemoConfig {
            count: args.count,
            seed: args.seed,
            ..LinearDemoConfig::default()
        };
        let n = crate::demos::write_synthetic(&demo_dir, &cfg)?;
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
    let bar = ProgressBar::new_spinner().with_style(
        ProgressStyle::with_template("{spinner} {msg}").unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    bar.set_message(format!("fitting {} components", args.components));
    let (skill, fit) = Skill::fit_with_progress(
        &data.info.skill,
        &data.demos,
        data.info.control_hz,
        &cfg,
        &mut |k, b| {
            bar.set_message(format!("K={k}: BIC {b:.1}"));
        },
    )?;
    bar.finish_and_clear();
    let skill_path = args.out.join("skill.json");
    skill.save(&skill_path)?;
    println!(
        "2. skill: {} components chosen by BIC over {} (EM: {} iterations, {}), saved to {}",
        skill.gmm().n_components(),
        args.components,
        fit.iterations,
        if fit.converged {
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
    let mut series = Vec::new();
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
        series.push(Series {
            name: format!("rollout {i}"),
            points: path.iter().map(|p| (p[0], p[1])).collect(),
        });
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
    series.push(Series {
        name: "moved x*".into(),
        points: b.iter().map(|p| (p[0], p[1])).collect(),
    });
    let stoch = skill.rollout_stochastic(starts[0], steps, 0.7, args.seed);
    let stoch_end = (stoch[stoch.len() - 1] - skill.target_in_world()).norm();
    println!(
        "5. stochastic rollout (velocities sampled in the 70% confidence region, seed {}): ends {stoch_end:.4} m from x*",
        args.seed
    );
    series.push(Series {
        name: "stochastic".into(),
        points: stoch.iter().map(|p| (p[0], p[1])).collect(),
    });
    for d in data.demos.iter().take(3) {
        series.push(Series {
            name: "demo".into(),
            points: d.ee_pos_in_world.iter().map(|p| (p[0], p[1])).collect(),
        });
    }
    for (p, name) in [(x_star, "x*"), (x_star + shift, "moved x*")] {
        series.push(Series {
            name: name.into(),
            points: vec![(p[0], p[1])],
        });
    }
    let svg = line_chart(
        "Skill rollouts (top view)",
        "x in world (m)",
        "y in world (m)",
        &series,
        true,
    );
    kisgmm_core::write_bytes_atomic(&args.out.join("rollouts.svg"), svg.as_bytes())?;
    let ll = Series {
        name: "penalised".into(),
        points: fit.history.iter().enumerate().map(|(i, v)| (i as f64, *v)).collect(),
    };
    let svg = line_chart(
        "EM log-likelihood per sample",
        "iteration",
        "mean log-likelihood",
        &[ll],
        false,
    );
    kisgmm_core::write_bytes_atomic(&args.out.join("em_loglik.svg"), svg.as_bytes())?;

    let summary = Summary {
        components: skill.gmm().n_components(),
        mean_log_likelihood: fit.mean_log_likelihood,
        bic: fit.bic,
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
        args.out.join("rollouts.svg").display(),
        args.out.join("em_loglik.svg").display()
    );
    let sim = simulate(&args)?;
    crate::run_info::write_run_record(&args.out, &(&args, &cfg), &(&summary, &sim))?;
    println!(
        "8. wrote {} (skill.json, rollouts.svg, em_loglik.svg, the simulation's demos and skill, run.json)",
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
