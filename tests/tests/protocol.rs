//! The protocol: target scenes hand agents no ground truth, and the experiment runner
//! resumes a half-finished run to the same table; the quick profile runs end to end.
use std::path::Path;

use std::sync::Arc;

use kisgmm_core::{
    CancelToken, Env, ExperimentConfig, Grounding, Policy, Protocol, ProtocolEvent, RefPointSource, ResetOptions,
    RunDir, SkillKind, SkillPolicy, TargetEnv, TrainConfig, TrainJob,
};
use kisgmm_sims::SimWorkbench;
use kisgmm_tests::{job_config_text, tiny_experiment};

fn scratch(name: &str) -> kisgmm_tests::Scratch {
    kisgmm_tests::Scratch::new("protocol", name)
}

#[test]
fn a_target_env_gives_agents_no_ground_truth() {
    let sim = || SimWorkbench::default().sim_env("B", SkillKind::Drawer).unwrap();
    let mut plain = sim();
    plain.reset(0, &ResetOptions::default()).unwrap();
    let truth = plain.ground_truth_ref_point();
    let (mut target, probe) = TargetEnv::new(sim());
    let first = target.reset(0, &ResetOptions::default()).unwrap();
    assert_eq!(first.ref_point_in_world, None);
    let step = target.step(&kisgmm_core::Action::velocity([0.0, 0.0, 0.0])).unwrap();
    assert_eq!(step.observation.ref_point_in_world, None);
    // Only the harness's probe has it, to measure the detector with.
    let p = probe.latest().unwrap();
    assert!((kisgmm_core::nalgebra::Vector3::from(p) - truth).norm() < 1e-9);
    // A skill that asks for the ground truth is refused.
    let skill = tiny_skill(&scratch("gt-skill"));
    let mut policy = SkillPolicy::new(skill.clone(), RefPointSource::GroundTruth, SkillKind::Button.gripper());
    let e = policy.reset(&first).unwrap_err().to_string();
    assert!(e.contains("no ground truth"), "{e}");
    // So is a trained job evaluated at the ground truth.
    let dir = scratch("gt-job");
    let mut job = TrainJob::new(
        TrainConfig {
            image_features: false,
            ..TrainConfig::default()
        },
        skill,
        SkillKind::Button.gripper(),
        &dir,
    )
    .unwrap();
    let e = job
        .evaluate(
            &mut target,
            1,
            0,
            &ResetOptions::default(),
            Grounding::GroundTruth,
            &CancelToken::new(),
            &mut |_| {},
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("no ground truth"), "{e}");
}

fn tiny_skill(dir: &Path) -> kisgmm_core::Skill {
    let job = toml_job();
    prepare(&job, dir)
}

/// The job's skill stage in `dir`.
fn prepare(job: &kisgmm_core::JobConfig, dir: &Path) -> kisgmm_core::Skill {
    kisgmm_core::prepare_skill(
        &SimWorkbench::default(),
        job,
        &RunDir::new(dir),
        &CancelToken::new(),
        &mut |_| {},
    )
    .unwrap()
}

fn toml_job() -> kisgmm_core::JobConfig {
    let dir = scratch("job-config");
    let p = dir.join("button.toml");
    std::fs::write(&p, job_config_text()).unwrap();
    kisgmm_core::JobConfig::load(&p).unwrap()
}

fn run(exp: &Path, out: &Path, quick: bool, max_stages: Option<usize>) -> (usize, usize) {
    run_with_workers(exp, out, quick, max_stages, 1)
}

fn run_with_workers(exp: &Path, out: &Path, quick: bool, max_stages: Option<usize>, workers: usize) -> (usize, usize) {
    let cfg = ExperimentConfig::load(exp).unwrap();
    let protocol = Protocol::new(cfg, quick, Arc::new(SimWorkbench::default()), out).with_workers(workers);
    let (mut ran, mut finished, mut skipped) = (0, 0, 0);
    protocol
        .run(max_stages, &CancelToken::new(), &mut |e| match e {
            ProtocolEvent::StageStarted { .. } => ran += 1,
            ProtocolEvent::StageFinished { .. } => finished += 1,
            ProtocolEvent::StageSkipped { .. } => skipped += 1,
            _ => {}
        })
        .unwrap();
    assert_eq!(ran, finished, "every stage started also finished");
    (ran, skipped)
}

#[test]
fn two_workers_run_two_seeds_side_by_side_to_the_same_table_as_one() {
    let dir = scratch("workers");
    let configs = dir.join("configs");
    std::fs::create_dir_all(&configs).unwrap();
    std::fs::write(configs.join("button.toml"), job_config_text()).unwrap();
    let exp = dir.join("two-seeds.toml");
    std::fs::write(
        &exp,
        r#"
name = "two-seeds"
skills = ["button"]
seeds = [0, 1]
trials = 3
source_scene = "A"
scenes = ["A", "B"]
models = ["gmm", "sac-gmm-gt", "kis-gmm-zero-shot"]
source_configs = "configs"
"#,
    )
    .unwrap();
    let (one, two) = (dir.join("one"), dir.join("two"));
    let (ran_one, _) = run_with_workers(&exp, &one, false, None, 1);
    let (ran_two, _) = run_with_workers(&exp, &two, false, None, 2);
    assert_eq!(ran_one, ran_two);
    for f in ["table.md", "table.csv"] {
        assert_eq!(read(&one.join(f)), read(&two.join(f)), "{f}");
    }
    let manifest: kisgmm_core::Manifest = serde_json::from_str(&read(&two.join("manifest.json"))).unwrap();
    assert_eq!(manifest.stage_secs.len(), ran_two);
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn the_runner_resumes_a_half_finished_experiment_to_the_same_table() {
    let dir = scratch("resume");
    let exp = tiny_experiment(&dir);
    let (whole, half) = (dir.join("whole"), dir.join("half"));
    let (total, skipped) = run(&exp, &whole, false, None);
    assert_eq!(skipped, 0);
    // Interrupted after 5 stages (the skill and some training jobs), then finished.
    let (ran, _) = run(&exp, &half, false, Some(5));
    assert_eq!(ran, 5);
    assert!(!half.join("table.md").exists() || read(&half.join("table.md")) != read(&whole.join("table.md")));
    let (ran_rest, skipped_rest) = run(&exp, &half, false, None);
    assert_eq!((ran_rest, skipped_rest), (total - 5, 5));
    for f in ["table.md", "table.csv"] {
        assert_eq!(read(&half.join(f)), read(&whole.join(f)), "{f}");
    }
    // A finished run skips everything.
    assert_eq!(run(&exp, &whole, false, None), (0, total));
    let table = read(&whole.join("table.csv"));
    // 7 models x 2 scenes, every cell from one seed.
    assert_eq!(table.lines().count(), 1 + 7 * 2, "{table}");
    assert!(
        table.lines().skip(1).all(|l| l.split(',').nth(6) == Some("1")),
        "{table}"
    );
    for f in [
        "curves.csv",
        "curves.md",
        "curves-button-episodes.png",
        "curves-button-time.svg",
        "manifest.json",
        "experiment.toml",
    ] {
        assert!(whole.join(f).exists(), "{f}");
    }
    // The refinement ran in B without ground truth and kept its pseudo-labels.
    let latest = kisgmm_core::read_pointer(&whole.join("work/button/seed-0/refine-B/checkpoints"), "latest")
        .unwrap()
        .unwrap();
    let state: kisgmm_core::JobState = kisgmm_core::read_checkpoint_state(
        &whole
            .join("work/button/seed-0/refine-B/checkpoints")
            .join(latest.checkpoint),
    )
    .unwrap();
    assert_eq!(state.episode, 2);
    assert!(state.target.is_some());
    // Learning from scratch is evaluated on the target's cadence (every episode, not the
    // source's every 2), and its curve comes after the episodes it spent in B before
    // training: 3 demos (one fit, no selection rollouts) and 1 encoder rollout.
    let prep = kisgmm_core::SkillPreparation::load(&RunDir::new(whole.join("work/button/seed-0/scratch-B")))
        .unwrap()
        .expect("the scratch job records what preparing its skill cost");
    assert_eq!(prep.episodes, 3);
    let curves = read(&whole.join("curves.csv"));
    let scratch: Vec<(usize, usize)> = curves
        .lines()
        .filter(|l| l.contains(",scratch,"))
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[4].parse().unwrap(), f[5].parse().unwrap())
        })
        .collect();
    assert_eq!(scratch, vec![(0, 4), (1, 5), (2, 6), (3, 7), (4, 8)], "{curves}");
    the_tables_as_figures_show_every_cell(&exp, &whole);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Tables 1-2 as figures: one bar per model and scene at the cell's success, its whisker
/// around it, the models' colours as in every figure, on the 0-100% axis; the heat map holds
/// the same values; `kisgmm report` rebuilds the same table from the cells with the figures.
fn the_tables_as_figures_show_every_cell(exp: &Path, whole: &Path) {
    use kisgmm_core::{ChartKind, DisplacementLevel, Model};
    let cfg = ExperimentConfig::load(exp).unwrap();
    let protocol = Protocol::new(cfg.clone(), false, Arc::new(SimWorkbench::default()), whole);
    let cells = protocol.cells().unwrap();
    let columns: Vec<(String, DisplacementLevel)> = cfg
        .scenes
        .iter()
        .map(|s| (s.clone(), DisplacementLevel::None))
        .collect();
    let charts = protocol.table_charts(&cells, &columns);
    assert_eq!(charts.len(), 1);
    let (skill, bars, heat) = &charts[0];
    assert_eq!(*skill, SkillKind::Button);
    assert_eq!(bars.y_range, (0.0, 100.0));
    let (ChartKind::Bars(b), ChartKind::Heat(h)) = (&bars.kind, &heat.kind) else {
        panic!("a bar chart and a heat map");
    };
    assert_eq!(b.groups, vec!["A".to_string(), "B".to_string()]);
    assert_eq!(b.series.len(), cfg.models.len());
    for (series, &model) in b.series.iter().zip(&cfg.models) {
        assert_eq!(series.name, model.label());
        assert_eq!(series.color, model.color());
        for (g, scene) in cfg.scenes.iter().enumerate() {
            let cell = cells.iter().find(|c| c.model == model && &c.scene == scene).unwrap();
            let (v, lo, hi) = series.values[g].unwrap();
            assert!((v - cell.success_rate * 100.0).abs() < 1e-9, "{model} in {scene}");
            assert!(
                lo <= v && v <= hi && (0.0..=100.0).contains(&lo) && hi <= 100.0,
                "{lo} {v} {hi}"
            );
        }
    }
    let heat_values: Vec<Vec<Option<f64>>> = b
        .series
        .iter()
        .map(|s| s.values.iter().map(|v| v.map(|v| v.0)).collect())
        .collect();
    assert_eq!(h.values, heat_values);
    // One colour per model, the same in every figure, no two alike.
    for (i, a) in Model::ALL.iter().enumerate() {
        for b in &Model::ALL[i + 1..] {
            assert_ne!(a.color(), b.color(), "{a} and {b}");
        }
    }
    let table = read(&whole.join("table.md"));
    let report = kisgmm_session::write_report(whole, None).unwrap();
    assert_eq!(
        read(&whole.join("table.md")),
        table,
        "the report rebuilds the same table"
    );
    // Regression: a report of a folder with curves (Figure 2) read the experiment's source
    // configs where they lay when it ran, so `kisgmm report` from another folder failed; it
    // reads the configs the jobs saved beside them.
    let configs = exp.parent().unwrap().join("configs");
    let moved = exp.parent().unwrap().join("configs-moved");
    let curves = read(&whole.join("curves.csv"));
    std::fs::rename(&configs, &moved).unwrap();
    let again = kisgmm_session::write_report(whole, None);
    std::fs::rename(&moved, &configs).unwrap();
    again.unwrap();
    assert_eq!(read(&whole.join("curves.csv")), curves);
    let md = read(&report);
    if kisgmm_core::font_available() {
        for f in [
            "table-button-bars.png",
            "table-button-heat.png",
            "curves-button-episodes.png",
        ] {
            assert!(whole.join(f).exists() && md.contains(f), "{f} in report.md");
        }
    }
}

#[test]
fn the_quick_profile_of_table1_runs_end_to_end() {
    let dir = scratch("quick");
    let exp = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/table1.toml");
    let out = dir.join("table1-quick");
    run(&exp, &out, true, None);
    let table = read(&out.join("table.md"));
    for model in [
        "GMM",
        "SAC-GMM (ground truth)",
        "KEY-GMM",
        "KIS-GMM zero-shot",
        "KIS-GMM refined",
    ] {
        assert_eq!(table.matches(&format!("| {model} |")).count(), 3, "{model} in\n{table}");
    }
    assert!(!table.contains(" - |"), "an empty cell in\n{table}");
    let manifest: serde_json::Value = serde_json::from_str(&read(&out.join("manifest.json"))).unwrap();
    assert_eq!(manifest["quick"], true);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_skill_stage_keeps_the_fit_whose_rollouts_succeed_most() {
    let dir = scratch("fit-selection");
    let p = dir.join("button.toml");
    let text = job_config_text().replace("[demos]\n", "[demos]\nfit_candidates = 3\nselect_trials = 4\n");
    std::fs::write(&p, &text).unwrap();
    let job = kisgmm_core::JobConfig::load(&p).unwrap();
    let out = dir.join("skill");
    let skill = prepare(&job, &out);
    let tried: Vec<kisgmm_core::FitCandidate> = serde_json::from_str(&read(&out.join("skill-selection.json"))).unwrap();
    assert_eq!(tried.iter().map(|c| c.fit_seed).collect::<Vec<_>>(), vec![0, 1, 2]);
    assert!(tried.iter().all(|c| (0.0..=1.0).contains(&c.success_rate)), "{tried:?}");
    // Every candidate's likelihood of the demos is recorded, and the kept fit is the one
    // `select_fit` names: rolled out again on the selection seeds it scores the best rate.
    assert!(
        tried.iter().all(|c| c.log_likelihood.is_some_and(f64::is_finite)),
        "{tried:?}"
    );
    let kept = kisgmm_core::select_fit(&tried).unwrap();
    assert_eq!(skill.stats().log_likelihood, tried[kept].log_likelihood.unwrap());
    let best = tried.iter().map(|c| c.success_rate).fold(f64::NEG_INFINITY, f64::max);
    let mut env = SimWorkbench::default().sim_env("A", SkillKind::Button).unwrap();
    let mut policy = SkillPolicy::new(skill, RefPointSource::GroundTruth, SkillKind::Button.gripper());
    let again = kisgmm_core::evaluate(
        &mut env,
        &mut policy,
        4,
        kisgmm_core::FIT_SELECTION_SEED,
        &ResetOptions::default(),
        &CancelToken::new(),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(again.success_rate, best);
    // No fit at all is refused, naming the field.
    std::fs::write(&p, text.replace("fit_candidates = 3", "fit_candidates = 0")).unwrap();
    let e = kisgmm_core::JobConfig::load(&p).unwrap_err().to_string();
    assert!(e.contains("demos.fit_candidates"), "{e}");
}

#[test]
fn demos_start_as_far_around_the_skill_start_as_the_config_says() {
    use kisgmm_core::Workbench;
    let dir = scratch("demo-start-noise");
    let p = dir.join("button.toml");
    let spread_of_starts = |noise: &str| -> f64 {
        let text = job_config_text().replace("[demos]\n", &format!("[demos]\nstart_noise_m = {noise}\n"));
        std::fs::write(&p, &text).unwrap();
        let job = kisgmm_core::JobConfig::load(&p).unwrap();
        let out = dir.join(format!("demos-{noise}"));
        let _ = std::fs::remove_dir_all(&out);
        SimWorkbench::default()
            .record_demos(
                &job.scene,
                job.skill,
                &job.demos.request(),
                &out,
                &CancelToken::new(),
                &mut |_| {},
            )
            .unwrap();
        let data = kisgmm_core::DemoDataset::load(&out).unwrap();
        assert_eq!(data.demos.len(), 3);
        let starts: Vec<[f64; 3]> = data.demos.iter().map(|d| d.ee_pos_in_world[0]).collect();
        let mean: Vec<f64> = (0..3).map(|j| starts.iter().map(|s| s[j]).sum::<f64>() / 3.0).collect();
        starts
            .iter()
            .map(|s| (0..3).map(|j| (s[j] - mean[j]).powi(2)).sum::<f64>())
            .sum::<f64>()
            .sqrt()
    };
    // The same episode seeds: only the spread of the start noise differs.
    let (none, narrow, wide) = (
        spread_of_starts("0.0"),
        spread_of_starts("0.03"),
        spread_of_starts("0.07"),
    );
    assert!(none < 2e-3, "starts without noise differ by {none} m");
    assert!(
        (wide / narrow - 0.07 / 0.03).abs() < 0.1,
        "spread {narrow} m at 0.03, {wide} m at 0.07"
    );
    // A negative spread is refused, naming the field.
    std::fs::write(
        &p,
        job_config_text().replace("[demos]\n", "[demos]\nstart_noise_m = -0.01\n"),
    )
    .unwrap();
    let e = kisgmm_core::JobConfig::load(&p).unwrap_err().to_string();
    assert!(e.contains("demos.start_noise_m"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn augmentation_probabilities_and_delta_ranges_out_of_range_are_refused_naming_the_field() {
    let dir = scratch("config-ranges");
    let p = dir.join("button.toml");
    for (section, line, field) in [
        ("[train.key.detector]\n", "channel_shuffle_prob = 1.5\n", "key.detector"),
        ("[train.key.detector]\n", "color_jitter = -0.1\n", "key.detector"),
        ("[train.key.detector]\n", "occlusion_prob = nan\n", "key.detector"),
        ("[train.sacgmm.delta]\n", "mean_range = -0.003\n", "sacgmm.delta"),
        ("[train.sacgmm.delta]\n", "velocity_range = inf\n", "sacgmm.delta"),
    ] {
        let text = job_config_text();
        let text = if text.contains(section) {
            text.replace(section, &format!("{section}{line}"))
        } else {
            format!("{text}\n{section}{line}")
        };
        std::fs::write(&p, text).unwrap();
        let e = kisgmm_core::JobConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("button.toml") && e.contains(field), "{line}: {e}");
    }
    // The configs' own values load.
    std::fs::write(
        &p,
        job_config_text().replace(
            "[train.key.detector]\n",
            "[train.key.detector]\nchannel_shuffle_prob = 0.5\ncolor_jitter = 0.6\n",
        ),
    )
    .unwrap();
    kisgmm_core::JobConfig::load(&p).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
