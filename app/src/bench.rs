//! `kisgmm bench ...`: speed figures as JSON lines. Medians over repeats, one thread.
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use kisgmm_core::{
    Components, EmConfig, Gmr, LinearDemoConfig, fit_gmm, linear_system_demos, median, read_npy_matrix_f64,
    skill_samples, write_npy_matrix_f64,
};

#[derive(Subcommand)]
pub enum Command {
    /// GMR query time, EM fit time and fit quality (K=3, 6-D [x, xdot] data).
    Gmr {
        /// An [n,6] float64 .npy array of [x, xdot] rows; without it, 10 demos x 64 steps of a
        /// noisy stable linear system.
        #[arg(long)]
        data: Option<PathBuf>,
        /// Also write the data used to this .npy file (to run other tools on the same data).
        #[arg(long)]
        save_data: Option<PathBuf>,
        /// EM fits to time.
        #[arg(long, default_value_t = 31)]
        fits: usize,
        /// Print one JSON line.
        #[arg(long)]
        json: bool,
    },
    /// KEY detector time in f32 and bf16: inference for one 84x84 RGB-D frame, and one
    /// training step on a batch of 32 (with and without the augmentation), on one CPU thread
    /// and on CUDA where there is a GPU.
    Key {
        #[arg(long, default_value_t = 200)]
        repeats: usize,
        #[arg(long)]
        json: bool,
    },
    /// SAC update time (critics, actor, temperature and target critics on a batch from the
    /// replay buffer) with the drawer's KIS-GMM settings (configs/drawer.toml: two 256-wide
    /// layers, batch 64; observation 15, action 36), on one CPU thread and on CUDA where there
    /// is a GPU.
    Sac {
        #[arg(long, default_value_t = 500)]
        updates: usize,
        #[arg(long)]
        json: bool,
    },
    /// The desktop workbench's scene view, headless: a frame's time (egui's whole frame with
    /// the orbit view ray-cast at up to 640x480 as the hand moves) on the main thread while a
    /// training job runs on another core.
    Gui {
        #[arg(long, default_value_t = 120)]
        frames: usize,
        /// Time the frames with no training job beside them.
        #[arg(long)]
        alone: bool,
        #[arg(long)]
        json: bool,
    },
    /// The terminal workbench's dashboard: bytes written per second to the terminal while a
    /// training job runs (what a slow SSH link carries).
    Tui {
        #[arg(long, default_value_t = 20.0)]
        secs: f64,
        #[arg(long)]
        json: bool,
    },
    /// Long runs: resident memory at the start, once the replay buffer is full and at the end
    /// of EPISODES training episodes of the drawer's SAC-GMM (its replay buffer sized to fill
    /// in the first fifth), then over EPISODES evaluation episodes of its skill.
    Soak {
        #[arg(long, default_value_t = 10_000)]
        episodes: usize,
        /// kis-gmm also trains KEY from wrist frames (about ten times slower per episode).
        #[arg(long, default_value = "sac-gmm")]
        method: kisgmm_core::Method,
        /// Where the soak's run goes (default: a temporary folder, removed after).
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Simulation speed on one thread: env steps per second with and without the 84x84 wrist
    /// RGB-D render, one physics substep, one wrist render (scripted drawer episodes in A).
    Sim {
        /// Env steps to time in each mode.
        #[arg(long, default_value_t = 3000)]
        steps: usize,
        #[arg(long, default_value = "A")]
        scene: String,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Gmr {
            data,
            save_data,
            fits,
            json,
        } => bench_gmr(data, save_data, fits.max(1), json),
        Command::Sim { steps, scene, json } => bench_sim(&scene, steps.max(64), json),
        Command::Key { repeats, json } => bench_key(repeats.max(1), json),
        Command::Sac { updates, json } => bench_sac(updates.max(10), json),
        Command::Gui { frames, alone, json } => bench_gui(frames.max(10), alone, json),
        Command::Tui { secs, json } => bench_tui(secs.max(1.0), json),
        Command::Soak {
            episodes,
            method,
            out,
            json,
        } => bench_soak(episodes, method, out, json),
    }
}

/// The process's resident memory now (MB), from /proc.
fn resident_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

/// Resident memory sampled through a job: at its first unit of work, at `mark`, at the end.
#[derive(Debug, Default)]
struct MemoryTrace {
    start_mb: Option<f64>,
    at_mark_mb: Option<f64>,
    end_mb: Option<f64>,
    peak_mb: f64,
}

impl MemoryTrace {
    fn sample(&mut self, done: usize, mark: usize) {
        let Some(mb) = resident_mb() else { return };
        self.peak_mb = self.peak_mb.max(mb);
        if self.start_mb.is_none() {
            self.start_mb = Some(mb);
        }
        if done >= mark && self.at_mark_mb.is_none() {
            self.at_mark_mb = Some(mb);
        }
        self.end_mb = Some(mb);
    }

    /// Growth from the mark to the end, in % of the mark.
    fn growth_pct(&self) -> Option<f64> {
        Some((self.end_mb? - self.at_mark_mb?) / self.at_mark_mb? * 100.0)
    }

    fn json(&self, mark: &str) -> serde_json::Value {
        serde_json::json!({
            "rss_start_mb": self.start_mb, format!("rss_{mark}_mb"): self.at_mark_mb,
            "rss_end_mb": self.end_mb, "rss_peak_mb": self.peak_mb,
            format!("growth_after_{mark}_pct"): self.growth_pct(),
        })
    }
}

fn bench_soak(episodes: usize, method: kisgmm_core::Method, out: Option<PathBuf>, json: bool) -> Result<()> {
    use kisgmm_core::{Method, RefPointSource, ResetOptions, RunDir};
    use kisgmm_session::{EvaluateSpec, JobEvent, JobSpec, PolicySpec, TrainSpec};
    anyhow::ensure!(
        (100..=kisgmm_core::MAX_TRIALS).contains(&episodes),
        "--episodes {episodes} must lie in 100..={}",
        kisgmm_core::MAX_TRIALS
    );
    kisgmm_core::tch::set_num_threads(1);
    let tmp = out.is_none();
    let dir = out.unwrap_or_else(|| std::env::temp_dir().join(format!("kisgmm-soak-{}", std::process::id())));
    let run = dir.join("run");
    let project = crate::gui::project_dir();
    let mut spec = TrainSpec::new_run(&project.join("configs/drawer.toml"), run.clone())?;
    let cfg = spec.config.as_mut().context("a new run has a config")?;
    cfg.demos.fit_candidates = 1;
    cfg.train.method = method;
    cfg.train.image_features = method != Method::SacGmm;
    cfg.train.episodes = episodes;
    // One evaluation at the end and a checkpoint every tenth of the run: the soak measures
    // the training loop, not evaluations or checkpoint writes.
    cfg.train.eval_every = episodes;
    cfg.train.eval_trials = 10;
    cfg.train.checkpoint_every = (episodes / 10).max(1);
    let decisions = cfg.train.sacgmm.decisions;
    let capacity = (episodes * decisions / 5).max(1);
    cfg.train.sacgmm.sac.replay_capacity = capacity.min(cfg.train.sacgmm.sac.replay_capacity);
    let full_at = cfg.train.sacgmm.sac.replay_capacity.div_ceil(decisions);
    let mut train = MemoryTrace::default();
    let t = Instant::now();
    let mut first_episode_secs = None;
    crate::follow::follow(JobSpec::Train(spec), &mut |e, _| {
        if let JobEvent::Train(kisgmm_core::TrainEvent::Episode { episode, .. }) = e {
            if first_episode_secs.is_none() {
                first_episode_secs = Some(t.elapsed().as_secs_f64());
            }
            train.sample(episode + 1, full_at);
        }
    })?;
    let train_secs = t.elapsed().as_secs_f64() - first_episode_secs.unwrap_or(0.0);
    // Evaluation: the fitted skill at the ground truth, as many episodes.
    let mut eval = MemoryTrace::default();
    let warm = 100.min(episodes);
    let t = Instant::now();
    crate::follow::follow(
        JobSpec::Evaluate(EvaluateSpec {
            scene: "A".into(),
            skill: None,
            policy: PolicySpec::Gmm {
                skill_file: RunDir::new(&run).skill_path(),
                ref_point: RefPointSource::GroundTruth,
            },
            anchoring: kisgmm_core::Anchoring::Point,
            trials: episodes,
            seed: 0,
            options: ResetOptions::default(),
            watch: None,
            rerun: None,
        }),
        &mut |e, _| {
            if let JobEvent::Trial { trial, .. } = e {
                eval.sample(trial + 1, warm);
            }
        },
    )?;
    let eval_secs = t.elapsed().as_secs_f64();
    if tmp && let Err(e) = std::fs::remove_dir_all(&dir) {
        eprintln!("warning: could not remove the soak's folder {}: {e}", dir.display());
    }
    let train_growth = train.growth_pct().unwrap_or(f64::NAN);
    let eval_growth = eval.growth_pct().unwrap_or(f64::NAN);
    if json {
        let mut v = serde_json::json!({
            "bench": "soak", "method": method, "episodes": episodes,
            "replay_capacity": capacity, "replay_full_at_episode": full_at,
            "train_episodes_per_s": episodes as f64 / train_secs,
            "eval_episodes_per_s": episodes as f64 / eval_secs,
        });
        v["train"] = train.json("replay_full");
        v["eval"] = eval.json("warm");
        v["eval"]["warm_episodes"] = warm.into();
        println!("{v}");
    } else {
        let mb = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.0} MB"));
        println!(
            "training, {episodes} {method} episodes ({:.1}/s): resident {} at the start, {} with the replay buffer full (episode {full_at}), {} at the end: {train_growth:+.1}% after full",
            episodes as f64 / train_secs,
            mb(train.start_mb),
            mb(train.at_mark_mb),
            mb(train.end_mb)
        );
        println!(
            "evaluation, {episodes} episodes ({:.1}/s): resident {} at the start, {} after {warm}, {} at the end: {eval_growth:+.1}% after {warm}",
            episodes as f64 / eval_secs,
            mb(eval.start_mb),
            mb(eval.at_mark_mb),
            mb(eval.end_mb)
        );
    }
    Ok(())
}

fn bench_gmr(data: Option<PathBuf>, save: Option<PathBuf>, fits: usize, json: bool) -> Result<()> {
    let (rows, n) = match &data {
        Some(p) => {
            let (v, r, c) = read_npy_matrix_f64(p)?;
            if c != 6 {
                bail!("{}: expected [n, 6] rows of [x, xdot], got {c} columns", p.display());
            }
            (v, r)
        }
        None => {
            let cfg = LinearDemoConfig::default();
            let demos = linear_system_demos(&cfg);
            let rows = skill_samples(&demos, 1.0 / cfg.control_hz);
            let n = rows.len() / 6;
            (rows, n)
        }
    };
    if let Some(p) = &save {
        crate::ensure_parent(p)?;
        write_npy_matrix_f64(p, &rows, n, 6)?;
    }
    let cfg = EmConfig::default();
    let k = Components::Fixed(3);
    let mut fit = fit_gmm(&rows, 6, k, &cfg)?;
    let mut times_ms = Vec::with_capacity(fits);
    for _ in 0..fits {
        let t = Instant::now();
        fit = fit_gmm(&rows, 6, k, &cfg)?;
        times_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let gmr = Gmr::new(&fit.gmm, 3)?;
    // Queries at the data's positions; each batch of 1000 is timed, the median batch reported.
    let queries: Vec<[f64; 3]> = rows.chunks_exact(6).map(|r| [r[0], r[1], r[2]]).collect();
    let mut out = [0.0; 3];
    let mut sink = 0.0;
    let mut per_query_ns = Vec::new();
    for batch in 0..300 {
        let t = Instant::now();
        for i in 0..1000 {
            let q = &queries[(batch * 1000 + i) % queries.len()];
            gmr.mean_into(std::hint::black_box(q), &mut out);
            sink += out[0];
        }
        per_query_ns.push(t.elapsed().as_secs_f64() * 1e9 / 1000.0);
    }
    std::hint::black_box(sink);
    let (gmr_ns, em_ms) = (median(per_query_ns), median(times_ms));
    if json {
        println!(
            "{}",
            serde_json::json!({
                "bench": "gmr",
                "gmr_query_ns": gmr_ns,
                "em_fit_ms": em_ms,
                "em_mean_loglik": fit.mean_log_likelihood,
                "n": n,
                "dim": 6,
                "k": 3,
                "restarts": cfg.restarts,
                "em_iterations": fit.iterations,
                "fits_timed": fits,
                "data": data.as_ref().map(|p| p.display().to_string()),
            })
        );
    } else {
        println!("GMR single query (K=3, 3-D position): median {gmr_ns:.1} ns");
        println!(
            "EM fit of {n} x 6 points, K=3, {} restarts: median {em_ms:.3} ms over {fits} fits ({} iterations)",
            cfg.restarts, fit.iterations
        );
        println!("mean log-likelihood per sample: {:.5}", fit.mean_log_likelihood);
    }
    Ok(())
}

/// Runs scripted drawer episodes until `steps` env steps are done; returns steps per second
/// and the env's timing counters. With `rerun`, every step is recorded there.
fn run_steps(
    scene: &str,
    steps: usize,
    render: bool,
    rerun: Option<&kisgmm_session::Recording>,
) -> Result<(f64, kisgmm_sims::StepTiming)> {
    let skill = kisgmm_core::SkillKind::Drawer;
    let env = kisgmm_sims::SimWorkbench::default().sim_env(scene, skill)?;
    match rerun {
        None => drive(env, steps, render),
        Some(rec) => drive(kisgmm_session::RecordedEnv::new(env, rec.clone(), 1), steps, render),
    }
}

/// A simulated scene, bare or recorded.
trait BenchEnv: kisgmm_core::Env {
    fn sim(&self) -> &kisgmm_sims::SimEnv;
}

impl BenchEnv for kisgmm_sims::SimEnv {
    fn sim(&self) -> &kisgmm_sims::SimEnv {
        self
    }
}

impl BenchEnv for kisgmm_session::RecordedEnv<kisgmm_sims::SimEnv> {
    fn sim(&self) -> &kisgmm_sims::SimEnv {
        self.inner()
    }
}

fn drive(mut env: impl BenchEnv, steps: usize, render: bool) -> Result<(f64, kisgmm_sims::StepTiming)> {
    use kisgmm_core::ResetOptions;
    use kisgmm_core::nalgebra::Vector3;
    let skill = kisgmm_core::SkillKind::Drawer;
    let opts = ResetOptions {
        render,
        ..ResetOptions::default()
    };
    let (mut done, mut seed, mut busy) = (0, 0, std::time::Duration::ZERO);
    while done < steps {
        let obs = env.reset(seed, &opts)?;
        seed += 1;
        let sim = env.sim();
        let mut expert = kisgmm_sims::ScriptedExpert::new(skill, &sim.config().layout, sim.ground_truth_ref_point());
        let mut p = Vector3::from(obs.ee_pos_in_world);
        let t = Instant::now();
        for _ in 0..env.max_steps() {
            let r = env.step(&expert.act(&p))?;
            done += 1;
            p = Vector3::from(r.observation.ee_pos_in_world);
            if r.done || done >= steps {
                break;
            }
        }
        busy += t.elapsed();
    }
    Ok((done as f64 / busy.as_secs_f64(), env.sim().timing()))
}

/// One wrist frame rendered over and over at a fixed moment of a scripted drawer episode (the
/// hand 20 steps in, over the desk with the drawer in view): the median and the least time of a
/// render, free of the physics' share of the machine's noise, and a hash of the frame's bytes so
/// that two builds can be checked to draw the same picture.
fn render_fixed_frame(scene: &str, repeats: usize) -> Result<(f64, f64, u64, f64)> {
    use kisgmm_core::nalgebra::Vector3;
    use kisgmm_core::{Env, ResetOptions};
    use std::hash::{Hash, Hasher};
    let skill = kisgmm_core::SkillKind::Drawer;
    let mut env = kisgmm_sims::SimWorkbench::default().sim_env(scene, skill)?;
    // An episode's reset (the world built anew, the start pose solved, one settling step).
    let resets = reset_times_ms(&mut env, 1..=30)?;
    let obs = env.reset(0, &ResetOptions::default())?;
    let mut expert = kisgmm_sims::ScriptedExpert::new(skill, &env.config().layout, env.ground_truth_ref_point());
    let mut p = Vector3::from(obs.ee_pos_in_world);
    for _ in 0..20 {
        p = Vector3::from(env.step(&expert.act(&p))?.observation.ee_pos_in_world);
    }
    let frame = env.render_wrist()?;
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    frame.rgb.hash(&mut hasher);
    frame.depth_m.iter().for_each(|d| d.to_bits().hash(&mut hasher));
    let mut times = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t = Instant::now();
        std::hint::black_box(env.render_wrist()?);
        times.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let least = times.iter().copied().fold(f64::INFINITY, f64::min);
    Ok((
        kisgmm_core::median(times),
        least,
        hasher.finish(),
        kisgmm_core::median(resets),
    ))
}

/// Resets where the start pose is hard to solve (the drawer in scene C: most starts fail
/// from several IK seeds, 500 iterations each, before one reaches, and some from none): the
/// mean of 30 starts solved, and of the same 30 again, remembered as an evaluation's repeated
/// starts are (ms). A mean, not a median: about half the starts solve from the first seed.
fn hard_resets() -> Result<(f64, f64)> {
    let mut env = kisgmm_sims::SimWorkbench::default().sim_env("C", kisgmm_core::SkillKind::Drawer)?;
    // Seeds no other part of the bench resets to, so the first pass solves every start.
    let seeds = 7_000_000..7_000_030;
    let solved = reset_times_ms(&mut env, seeds.clone())?;
    let remembered = reset_times_ms(&mut env, seeds)?;
    Ok((kisgmm_core::mean_std(&solved).0, kisgmm_core::mean_std(&remembered).0))
}

/// The time of a reset to each of `seeds` with the default options, in ms.
fn reset_times_ms(env: &mut kisgmm_sims::SimEnv, seeds: impl Iterator<Item = u64>) -> Result<Vec<f64>> {
    use kisgmm_core::{Env, ResetOptions};
    let mut times = Vec::new();
    for seed in seeds {
        let t = Instant::now();
        env.reset(seed, &ResetOptions::default())?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(times)
}

fn bench_sim(scene: &str, steps: usize, json: bool) -> Result<()> {
    let (fixed_median_us, fixed_min_us, frame_hash, reset_ms) = render_fixed_frame(scene, 500)?;
    let (hard_reset_ms, remembered_reset_ms) = hard_resets()?;
    let (without, t_plain) = run_steps(scene, steps, false, None)?;
    // With the render, bare and recorded to an .rrd file (its writer threads included: they
    // share the cores with the simulation), in alternating rounds of the same episodes so that
    // the machine's load moves both alike: the medians over the rounds, and the median of the
    // rounds' ratios.
    const ROUNDS: usize = 7;
    let per_round = (steps / ROUNDS).max(64);
    let rrd = std::env::temp_dir().join(format!("kisgmm-bench-sim-{}.rrd", std::process::id()));
    let rec = kisgmm_session::Recording::open(
        &kisgmm_session::RerunSink::Save(rrd.clone()),
        "bench sim",
        kisgmm_session::RecordingKind::Episodes,
    )?;
    let (mut bare, mut recorded, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    let mut t_render = None;
    let mut recorded_secs = 0.0;
    for round in 0..ROUNDS {
        let mut one = |with: Option<&kisgmm_session::Recording>| -> Result<f64> {
            let t = Instant::now();
            let (rate, timing) = run_steps(scene, per_round, true, with)?;
            if with.is_some() {
                recorded_secs += t.elapsed().as_secs_f64();
            } else {
                t_render = Some(timing);
            }
            Ok(rate)
        };
        let (b, r) = if round % 2 == 0 {
            let b = one(None)?;
            (b, one(Some(&rec))?)
        } else {
            let r = one(Some(&rec))?;
            (one(None)?, r)
        };
        bare.push(b);
        recorded.push(r);
        ratios.push(r / b);
    }
    let started = Instant::now();
    rec.finish()?;
    let flushed_secs = recorded_secs + started.elapsed().as_secs_f64();
    let rrd_bytes = std::fs::metadata(&rrd).map(|m| m.len()).unwrap_or(0);
    std::fs::remove_file(&rrd).with_context(|| format!("removing {}", rrd.display()))?;
    let recorded_steps = (ROUNDS * per_round) as f64;
    let (with_render, recorded, ratio) = (median(bare), median(recorded), median(ratios));
    let t_render = t_render.unwrap_or_default();
    let substep_us = t_plain.physics_secs / t_plain.physics_substeps.max(1) as f64 * 1e6;
    let render_us = t_render.render_secs / t_render.renders.max(1) as f64 * 1e6;
    if json {
        println!(
            "{}",
            serde_json::json!({
                "bench": "sim", "scene": scene, "steps": steps, "threads": 1,
                "env_steps_per_s_render": with_render,
                "env_steps_per_s_norender": without,
                "env_steps_per_s_render_rerun": recorded,
                "rerun_slowdown": 1.0 - ratio,
                "rerun_rounds": ROUNDS,
                "rerun_steps_per_s_flushed": recorded_steps / flushed_secs,
                "rrd_bytes_per_step": rrd_bytes as f64 / recorded_steps,
                "physics_substep_us": substep_us,
                "render_wrist_us": render_us,
                "render_fixed_frame_us_median": fixed_median_us,
                "render_fixed_frame_us_min": fixed_min_us,
                "render_fixed_frame_hash": format!("{frame_hash:016x}"),
                "reset_ms_median": reset_ms,
                "reset_hard_start_ms_mean": hard_reset_ms,
                "reset_hard_start_remembered_ms_mean": remembered_reset_ms,
            })
        );
    } else {
        println!("env steps/s with the 84x84 wrist RGB-D render: {with_render:.0}");
        println!("env steps/s without rendering: {without:.0}");
        println!(
            "env steps/s with the render, recorded to rerun: {recorded:.0} ({:.0}% slower, median of {ROUNDS} rounds; {:.0} steps/s until the file is written, {:.1} kB per step)",
            (1.0 - ratio) * 100.0,
            recorded_steps / flushed_secs,
            rrd_bytes as f64 / recorded_steps / 1e3
        );
        println!("one physics substep (240 Hz): {substep_us:.1} us; one wrist render: {render_us:.0} us");
        println!(
            "one wrist frame rendered 500 times: median {fixed_median_us:.0} us, least {fixed_min_us:.0} us (frame hash {frame_hash:016x})"
        );
        println!("one episode reset: median {reset_ms:.2} ms of 30");
        println!(
            "one reset to a hard start (the drawer in C, 30 starts): mean {hard_reset_ms:.2} ms solved, {remembered_reset_ms:.2} ms remembered"
        );
    }
    Ok(())
}

/// Where the benches time networks: one CPU thread, and the GPU the jobs would use where
/// there is one (`compute_device`, so `KISGMM_DEVICE=cpu` leaves it out).
fn bench_devices() -> Vec<kisgmm_core::tch::Device> {
    use kisgmm_core::tch::{self, Device};
    tch::set_num_threads(1);
    let mut devices = vec![Device::Cpu];
    let gpu = kisgmm_core::compute_device();
    if gpu != Device::Cpu {
        devices.push(gpu);
    }
    devices
}

/// A device's name in the benches' output: `cpu`, `cuda(0)`.
fn device_name(device: kisgmm_core::tch::Device) -> String {
    match device {
        kisgmm_core::tch::Device::Cpu => "cpu".to_string(),
        d => format!("{d:?}").to_lowercase(),
    }
}

fn bench_key(repeats: usize, json: bool) -> Result<()> {
    use kisgmm_core::KeypointPrecision;
    for device in bench_devices() {
        for precision in [KeypointPrecision::F32, KeypointPrecision::Bf16] {
            bench_key_precision(device, precision, repeats, json)?;
        }
    }
    Ok(())
}

fn bench_key_precision(
    device: kisgmm_core::tch::Device,
    precision: kisgmm_core::KeypointPrecision,
    repeats: usize,
    json: bool,
) -> Result<()> {
    use kisgmm_core::{
        CameraFrame, CameraIntrinsics, KeypointConfig, KeypointDetector, KeypointPrecision, KeypointSample,
    };
    // The drawer's augmentation (configs/drawer.toml), so the training step costs what it does
    // in the jobs.
    let cfg = KeypointConfig {
        color_jitter: 0.6,
        channel_shuffle_prob: 0.5,
        color_mix_prob: 0.5,
        rgb_dropout_prob: 0.2,
        precision,
        ..KeypointConfig::default()
    };
    let mut key = KeypointDetector::new(cfg, device)?;
    let k = CameraIntrinsics::from_fov(84, 84, 75.0);
    let frame = CameraFrame {
        intrinsics: k,
        world_from_camera: [
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ],
        rgb: (0..84 * 84 * 3).map(|i| (i % 251) as u8).collect(),
        depth_m: (0..84 * 84).map(|i| 0.3 + (i % 97) as f32 * 0.005).collect(),
    };
    for _ in 0..10 {
        key.predict(&[&frame])?;
    }
    let mut ms = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t = Instant::now();
        std::hint::black_box(key.predict(&[&frame])?);
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let infer = median(ms);
    // Training steps on a batch of 32 (the jobs' batch size), the point 30 cm ahead in view.
    const BATCH: usize = 32;
    let samples: Vec<KeypointSample<'_>> = (0..BATCH)
        .map(|i| KeypointSample {
            frame: &frame,
            target_in_world: [0.002 * i as f64, -0.001 * i as f64, 0.3],
        })
        .collect();
    let train_repeats = (repeats / 4).max(5);
    let mut step_ms = |augment: bool| -> Result<f64> {
        key.train_step(&samples, augment)?;
        let mut ms = Vec::with_capacity(train_repeats);
        for _ in 0..train_repeats {
            let t = Instant::now();
            std::hint::black_box(key.train_step(&samples, augment)?);
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        Ok(median(ms))
    };
    let train_aug = step_ms(true)?;
    let train_plain = step_ms(false)?;
    let name = serde_json::to_value(precision)?;
    let name_text = name.as_str().unwrap_or("?");
    let where_ = device_name(device);
    if json {
        println!(
            "{}",
            serde_json::json!({
                "bench": "key",
                "device": where_,
                "precision": name,
                // What `auto` (the configs' choice) computes in on this device.
                "auto_resolves_to": serde_json::to_value(KeypointPrecision::Auto.resolve(device))?,
                "key_infer_ms": infer,
                "key_train_step_ms": train_aug,
                "key_train_step_no_augment_ms": train_plain,
                "train_batch": BATCH,
                // libtorch's CPU threads (a GPU's timings include its launches and copies).
                "threads": 1,
                "channels": key.config().channels,
                "repeats": repeats,
                "train_repeats": train_repeats,
            })
        );
    } else {
        println!("KEY ({name_text}, {where_}) inference, one 84x84 RGB-D frame: median {infer:.3} ms");
        println!(
            "KEY ({name_text}, {where_}) training step, {BATCH} frames: median {train_aug:.2} ms augmented, {train_plain:.2} ms without augmentation"
        );
    }
    Ok(())
}

/// The observation and action of the drawer's KIS-GMM agent, as its checkpoints hold them
/// (the actor's first layer takes 15 inputs, its output is 2 x 36).
const SAC_BENCH_OBS_DIM: usize = 15;
const SAC_BENCH_ACTION_DIM: usize = 36;

fn bench_sac(updates: usize, json: bool) -> Result<()> {
    use kisgmm_core::{JobConfig, ReplayBuffer, Sac};
    let config = crate::gui::project_dir().join("configs/drawer.toml");
    let job = JobConfig::load(&config)?;
    let mut cfg = job.train.sacgmm.sac.clone();
    cfg.obs_dim = SAC_BENCH_OBS_DIM;
    cfg.action_dim = SAC_BENCH_ACTION_DIM;
    // Transitions of the shape the agent stores, sparse rewards as its episodes give.
    let (o, a) = (cfg.obs_dim, cfg.action_dim);
    let mut buffer = ReplayBuffer::new(o, a, 4096);
    for i in 0..4096usize {
        let obs: Vec<f32> = (0..o).map(|j| ((i * 7 + j * 3) % 17) as f32 / 17.0 - 0.5).collect();
        let action: Vec<f32> = (0..a).map(|j| ((i * 5 + j) % 13) as f32 / 13.0 - 0.5).collect();
        let next: Vec<f32> = obs.iter().map(|x| x * 0.9).collect();
        buffer.push(&obs, &action, (i % 9 == 0) as u8 as f32, &next, i % 4 == 3)?;
    }
    for device in bench_devices() {
        let mut sac = Sac::new(cfg.clone(), device)?;
        for _ in 0..20 {
            sac.update(&buffer)?;
        }
        // Medians of five rounds (each a mean over its updates): single updates of a few
        // milliseconds are timed too coarsely on a shared machine.
        let per_round = updates.div_ceil(5);
        let mut ms = Vec::with_capacity(5);
        for _ in 0..5 {
            let t = Instant::now();
            for _ in 0..per_round {
                // The losses are read back to the host, as the agent does, so a GPU's
                // queue is drained inside the timing.
                std::hint::black_box(sac.update(&buffer)?);
            }
            ms.push(t.elapsed().as_secs_f64() * 1e3 / per_round as f64);
        }
        let update_ms = median(ms.clone());
        let where_ = device_name(device);
        if json {
            println!(
                "{}",
                serde_json::json!({
                    "bench": "sac",
                    "device": where_,
                    "update_ms": update_ms,
                    "rounds_ms": ms,
                    "updates_per_round": per_round,
                    "threads": 1,
                    "hidden": cfg.hidden,
                    "batch_size": cfg.batch_size,
                    "obs_dim": o,
                    "action_dim": a,
                })
            );
        } else {
            println!(
                "SAC update ({where_}), batch {}, hidden {:?}, observation {o}, action {a}: median {update_ms:.3} ms of 5 rounds of {per_round}",
                cfg.batch_size, cfg.hidden
            );
        }
    }
    Ok(())
}

fn percentile(v: &[f64], p: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn bench_gui(frames: usize, alone: bool, json: bool) -> Result<()> {
    use kisgmm_session::{JobSpec, Session, TrainSpec};
    let tmp = std::env::temp_dir().join(format!("kisgmm-bench-gui-{}", std::process::id()));
    let project = crate::gui::project_dir();
    // The job beside the window: a KIS-GMM drawer training on one libtorch thread.
    kisgmm_core::tch::set_num_threads(1);
    let mut session = Session::simulated();
    let mut job = if alone {
        None
    } else {
        let mut spec = TrainSpec::new_run(&project.join("configs/drawer.toml"), tmp.join("run"))?;
        if let Some(c) = &mut spec.config {
            c.demos.fit_candidates = 1;
            c.train.episodes = 100_000;
        }
        let mut j = session.start_detached(JobSpec::Train(spec))?;
        // Past its demos and skill, into training episodes, before timing.
        let t = std::time::Instant::now();
        while !j.is_over() && t.elapsed().as_secs() < 300 {
            if let Some(kisgmm_session::JobEvent::Train(kisgmm_core::TrainEvent::Episode { .. })) =
                j.next_event(std::time::Duration::from_millis(200))
            {
                break;
            }
        }
        Some(j)
    };
    let times = kisgmm_gui::bench::scene_view(&tmp.join("ws"), &project, frames)?;
    let episodes_during = job.as_mut().and_then(|j| {
        j.poll();
        j.view().progress.map(|p| p.0)
    });
    if let Some(j) = &job {
        j.cancel();
    }
    drop(job);
    let _ = std::fs::remove_dir_all(&tmp);
    let (med, p95) = (median(times.frame_ms.clone()), percentile(&times.frame_ms, 0.95));
    let render = median(times.render_ms.clone());
    if json {
        println!(
            "{}",
            serde_json::json!({
                "bench": "gui", "frames": frames, "view_px": times.view_size,
                "scene_view_ms": med, "scene_view_p95_ms": p95, "orbit_render_ms": render,
                "fps_median": 1000.0 / med, "training_beside": !alone,
                "training_episodes_reached": episodes_during,
            })
        );
    } else {
        println!(
            "scene view {}x{}: median {med:.1} ms ({:.0} fps), p95 {p95:.1} ms; orbit render median {render:.1} ms{}",
            times.view_size[0],
            times.view_size[1],
            1000.0 / med,
            if alone {
                ""
            } else {
                ", a training job on the other core"
            }
        );
    }
    Ok(())
}

fn bench_tui(secs: f64, json: bool) -> Result<()> {
    use kisgmm_session::{JobSpec, TrainSpec};
    let tmp = std::env::temp_dir().join(format!("kisgmm-bench-tui-{}", std::process::id()));
    let project = crate::gui::project_dir();
    kisgmm_core::tch::set_num_threads(1);
    let mut app = kisgmm_tui::App::new(&tmp.join("ws"), &project)?;
    let mut spec = TrainSpec::new_run(&project.join("configs/drawer.toml"), tmp.join("run"))?;
    if let Some(c) = &mut spec.config {
        c.demos.fit_candidates = 1;
    }
    app.session.start(JobSpec::Train(spec))?;
    let (bps, draws) = kisgmm_tui::dashboard_bytes_per_sec(&mut app, 80, 24, secs)?;
    for j in app.session.jobs() {
        j.cancel();
    }
    drop(app);
    let _ = std::fs::remove_dir_all(&tmp);
    if json {
        println!(
            "{}",
            serde_json::json!({
                "bench": "tui", "screen": "dashboard", "size": [80, 24], "secs": secs,
                "bytes_per_s": bps, "redraws": draws, "redraws_per_s": draws as f64 / secs,
            })
        );
    } else {
        println!("dashboard at 80x24 with a training job: {bps:.0} bytes/s over {secs:.0} s ({draws} redraws)");
    }
    Ok(())
}
