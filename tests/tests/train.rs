//! The training job: checkpoints restore identical actions, an interrupted-then-resumed run
//! ends where an uninterrupted one does, and damaged checkpoints give clear errors.
use std::path::PathBuf;

use kisgmm_core::{
    CancelToken, CheckpointRef, Components, DatasetWriter, DemoDataset, Grounding, Method, ResetOptions, RunDir, Skill,
    SkillFitConfig, SkillKind, TargetEnv, TrainConfig, TrainEvent, TrainJob,
};
use kisgmm_sims::{SimEnv, SimWorkbench, dataset_info, record_demo};

fn env() -> SimEnv {
    SimWorkbench::default().sim_env("A", SkillKind::Button).unwrap()
}

fn never() -> CancelToken {
    CancelToken::new()
}

fn skill(dir: &PathBuf) -> Skill {
    let mut e = env();
    let mut w = DatasetWriter::open_or_create(&dir.join("demos"), dataset_info(&e, false)).unwrap();
    let mut seed = 0;
    while w.len() < 3 {
        if let Some(d) = record_demo(&mut e, seed, &ResetOptions::default()).unwrap() {
            w.append(&d).unwrap();
        }
        seed += 1;
    }
    let data = DemoDataset::load(&dir.join("demos")).unwrap();
    let cfg = SkillFitConfig {
        components: Components::Fixed(2),
        ..SkillFitConfig::default()
    };
    Skill::fit(&data.info.skill, &data.demos, data.info.control_hz, &cfg)
        .unwrap()
        .0
}

/// A small but complete KIS-GMM job: image encoder, KEY, SAC updates, evaluations.
fn config() -> TrainConfig {
    let mut c = TrainConfig {
        method: Method::KisGmm,
        episodes: 6,
        eval_every: 3,
        eval_trials: 2,
        encoder_episodes: 1,
        ..TrainConfig::default()
    };
    c.encoder.train_steps = 3;
    c.encoder.batch_size = 4;
    c.key.batch_size = 4;
    c.key.frame_capacity = 10;
    c.key.steps_per_episode = 1;
    c.key.detector.channels = vec![8, 8];
    c.sacgmm.sac.hidden = vec![16];
    c.sacgmm.sac.batch_size = 4;
    c.sacgmm.warmup_decisions = 4;
    c
}

fn scratch(name: &str) -> kisgmm_tests::Scratch {
    kisgmm_tests::Scratch::new("train", name)
}

fn probe_actions(job: &TrainJob) -> Vec<f32> {
    let dim = job.agent().sac().config().obs_dim;
    let obs: Vec<f32> = (0..dim).map(|i| 0.01 * i as f32 - 0.02).collect();
    job.agent().sac().deterministic_action(&obs).unwrap()
}

#[test]
fn interrupted_then_resumed_run_matches_an_uninterrupted_one_and_checkpoints_restore_actions() {
    let root = scratch("resume");
    let s = skill(&root);
    let gripper = SkillKind::Button.gripper();

    let whole = root.join("whole");
    let mut a = TrainJob::new(config(), s.clone(), gripper, &whole).unwrap();
    a.run(&mut env(), None, &never(), &mut |_| {}).unwrap();

    let split = root.join("split");
    let mut b = TrainJob::new(config(), s.clone(), gripper, &split).unwrap();
    b.run(&mut env(), Some(4), &never(), &mut |_| {}).unwrap();
    assert_eq!(b.state().episode, 4);
    drop(b);
    // A fresh process would see only the folder: a new job, a new env.
    let mut c = TrainJob::resume(config(), s.clone(), gripper, &split).unwrap();
    assert_eq!(c.state().episode, 4);
    c.run(&mut env(), None, &never(), &mut |_| {}).unwrap();

    assert_eq!(c.state().episode, a.state().episode);
    let rates = |j: &TrainJob| {
        j.state()
            .curve
            .iter()
            .map(|p| (p.episode, p.success_rate))
            .collect::<Vec<_>>()
    };
    assert_eq!(rates(&c), rates(&a));
    assert_eq!(c.state().agent, a.state().agent);
    assert_eq!(probe_actions(&c), probe_actions(&a));

    // The latest checkpoint restores identical actions in a new job.
    let d = TrainJob::resume(config(), s, gripper, &whole).unwrap();
    assert_eq!(probe_actions(&d), probe_actions(&a));
    let _ = std::fs::remove_dir_all(&root);
}

/// A cancel in the middle of an evaluation leaves a checkpoint of every finished episode,
/// and the resumed job makes that evaluation first: it ends as a run never cancelled, and
/// its run folder holds the curve files.
#[test]
fn a_run_cancelled_mid_evaluation_resumes_to_the_same_curve_as_an_uninterrupted_one() {
    let root = scratch("cancel");
    let s = skill(&root);
    let gripper = SkillKind::Button.gripper();
    let whole = root.join("whole");
    let mut a = TrainJob::new(config(), s.clone(), gripper, &whole).unwrap();
    a.run(&mut env(), None, &never(), &mut |_| {}).unwrap();

    let split = root.join("split");
    let cancel = CancelToken::new();
    let mut b = TrainJob::new(config(), s.clone(), gripper, &split).unwrap();
    let mut seen = Vec::new();
    let e = b
        .run(&mut env(), None, &cancel, &mut |e| {
            // The second trial of the evaluation after episode 3.
            if let TrainEvent::Trial { trial: 1, .. } = e {
                if seen.iter().any(|p: &usize| *p == 3) {
                    cancel.cancel();
                }
            }
            if let TrainEvent::Episode { episode, .. } = e {
                seen.push(*episode);
            }
        })
        .unwrap_err();
    assert!(matches!(e, kisgmm_core::Error::Cancelled), "{e}");
    assert_eq!(b.state().episode, 3);
    assert_eq!(b.state().curve.len(), 1, "only episode 0's point");
    drop(b);
    let latest = RunDir::new(&split).latest().unwrap().unwrap();
    assert_eq!(
        latest.episode, 3,
        "the cancelled job checkpointed its finished episodes"
    );
    let mut c = TrainJob::resume(config(), s, gripper, &split).unwrap();
    c.run(&mut env(), None, &never(), &mut |_| {}).unwrap();
    let rates = |j: &TrainJob| {
        j.state()
            .curve
            .iter()
            .map(|p| (p.episode, p.success_rate, p.train_success_rate))
            .collect::<Vec<_>>()
    };
    assert_eq!(rates(&c), rates(&a));
    assert_eq!(c.state().agent, a.state().agent);
    assert_eq!(probe_actions(&c), probe_actions(&a));
    let csv = std::fs::read_to_string(RunDir::new(&split).curve_csv_path()).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3, "{csv}");
    for f in ["curve.svg", "curve.png"] {
        assert!(split.join(f).exists(), "{f}");
    }
    let _ = std::fs::remove_dir_all(&root);
}

/// Regression: every evaluation put the pseudo-labels back to the last
/// checkpoint's, so with checkpoints only at evaluations a target job saved none. Its
/// checkpoints then evaluated 20-25 points below the live job in drawer C (the first segment,
/// before KEY is confident, fell back to the source's reference point, not the label).
#[test]
fn a_target_checkpoint_keeps_the_pseudo_labels_an_evaluation_saw() {
    let root = scratch("pseudo");
    let s = skill(&root);
    let gripper = SkillKind::Button.gripper();
    // A source run long enough for KEY to find the button, so target episodes grounded at
    // it succeed.
    let mut cfg = config();
    cfg.episodes = 12;
    cfg.key.steps_per_episode = 25;
    cfg.key.detector.presence_threshold = 0.0;
    let source = root.join("source");
    TrainJob::new(cfg.clone(), s.clone(), gripper, &source)
        .unwrap()
        .run(&mut env(), None, &never(), &mut |_| {})
        .unwrap();
    // Every prediction counts (threshold 0), so each successful episode adds a label.
    cfg.episodes = 4;
    cfg.eval_every = 2;
    cfg.checkpoint_every = 2;
    cfg.key.detector.presence_threshold = 0.0;
    let target = root.join("target");
    let ck = RunDir::new(&source).checkpoint(&CheckpointRef::Best).unwrap();
    let mut job = TrainJob::target(cfg.clone(), s.clone(), gripper, &ck, &target).unwrap();
    let (mut env_b, _) = TargetEnv::new(env());
    let mut successes = 0;
    job.run(&mut env_b, None, &never(), &mut |e| {
        if let TrainEvent::Episode { success: true, .. } = e {
            successes += 1;
        }
    })
    .unwrap();
    assert!(
        successes > 0,
        "the button skill succeeded in none of the target episodes"
    );
    let saved = job.state().target.as_ref().unwrap().pseudo.clone();
    assert!(
        saved.label().is_some(),
        "{successes} successful episodes, yet the checkpoint has no pseudo-label"
    );

    // A new job from the folder holds the same labels and evaluates as the live job did.
    let mut again = TrainJob::target(cfg.clone(), s, gripper, &ck, &target).unwrap();
    assert_eq!(again.state().target.as_ref().unwrap().pseudo, saved);
    let live = job.state().curve.last().unwrap().success_rate;
    let (mut env_c, _) = TargetEnv::new(env());
    let reloaded = again
        .evaluate(
            &mut env_c,
            cfg.eval_trials,
            cfg.eval_seed,
            &ResetOptions::default(),
            cfg.method.grounding(),
            &never(),
            &mut |_| {},
        )
        .unwrap();
    assert_eq!(reloaded.success_rate, live);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn damaged_checkpoints_give_errors_that_name_the_file() {
    let root = scratch("damage");
    let s = skill(&root);
    let gripper = SkillKind::Button.gripper();
    let out = root.join("run");
    let mut job = TrainJob::new(config(), s.clone(), gripper, &out).unwrap();
    job.run(&mut env(), Some(1), &never(), &mut |_| {}).unwrap();
    let ckpt = out.join("checkpoints").join("ep-000001");
    let tensors = ckpt.join("tensors.safetensors");
    let bytes = std::fs::read(&tensors).unwrap();

    std::fs::write(&tensors, &bytes[..bytes.len() - 100]).unwrap();
    let e = TrainJob::resume(config(), s.clone(), gripper, &out)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("tensors.safetensors") && e.contains("truncated"), "{e}");

    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x01;
    std::fs::write(&tensors, &flipped).unwrap();
    let e = TrainJob::resume(config(), s.clone(), gripper, &out)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("corrupted"), "{e}");

    std::fs::write(&tensors, &bytes).unwrap();
    std::fs::write(ckpt.join("state.json"), b"{ not json").unwrap();
    let e = TrainJob::resume(config(), s.clone(), gripper, &out)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("state.json"), "{e}");

    std::fs::write(out.join("checkpoints").join("latest.json"), b"garbage").unwrap();
    let e = TrainJob::resume(config(), s, gripper, &out).err().unwrap().to_string();
    assert!(e.contains("latest.json"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

/// Counts the control steps at which the wrist camera was asked for a frame.
struct CountingEnv {
    inner: SimEnv,
    step: usize,
    frames_at: Vec<usize>,
}

impl kisgmm_core::Env for CountingEnv {
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> kisgmm_core::Result<kisgmm_core::Observation> {
        self.step = 0;
        self.frames_at.clear();
        self.inner.reset(seed, options)
    }

    fn step(&mut self, action: &kisgmm_core::Action) -> kisgmm_core::Result<kisgmm_core::StepResult> {
        self.step += 1;
        self.inner.step(action)
    }

    fn control_hz(&self) -> f64 {
        self.inner.control_hz()
    }

    fn max_steps(&self) -> usize {
        self.inner.max_steps()
    }

    fn wrist_frame(&mut self) -> kisgmm_core::Result<Option<kisgmm_core::CameraFrame>> {
        self.frames_at.push(self.step);
        self.inner.wrist_frame()
    }
}

#[test]
fn key_observes_every_other_step_of_the_approach_and_then_only_at_decisions() {
    let dir = scratch("approach");
    let mut cfg = config();
    cfg.image_features = false;
    cfg.key.observe_every_steps = 2;
    cfg.key.observe_until_step = 16;
    let mut job = TrainJob::new(cfg, skill(&dir), SkillKind::Button.gripper(), &dir).unwrap();
    let mut env = CountingEnv {
        inner: env(),
        step: 0,
        frames_at: Vec::new(),
    };
    let s = job
        .evaluate(
            &mut env,
            1,
            7,
            &ResetOptions::default(),
            Grounding::Key,
            &never(),
            &mut |_| {},
        )
        .unwrap();
    let steps = s.trials[0].steps;
    // Frames at steps 0, 2, ..., 14 (the approach), then only at the decisions (16, 32, 48)
    // for SAC's features, all while the episode lasts.
    let mut want: Vec<usize> = (0..16).step_by(2).filter(|&t| t < steps.max(1)).collect();
    want.extend([16, 32, 48].into_iter().filter(|&d| d < steps));
    assert_eq!(env.frames_at, want, "episode of {steps} steps");
}

/// The sim with its wrist depth replaced by a slope (the camera's view falling away to the
/// right), so that around any point KEY names the highest surface is a long thin band, which
/// reads as a bar's top face; records the hand's yaw rate of every action.
struct SlopeEnv {
    inner: SimEnv,
    yaw_rates: Vec<f64>,
}

impl kisgmm_core::Env for SlopeEnv {
    fn reset(&mut self, seed: u64, options: &ResetOptions) -> kisgmm_core::Result<kisgmm_core::Observation> {
        self.inner.reset(seed, options)
    }

    fn step(&mut self, action: &kisgmm_core::Action) -> kisgmm_core::Result<kisgmm_core::StepResult> {
        self.yaw_rates.push(action.ee_yaw_rate_rad_s);
        self.inner.step(action)
    }

    fn control_hz(&self) -> f64 {
        self.inner.control_hz()
    }

    fn max_steps(&self) -> usize {
        self.inner.max_steps()
    }

    fn wrist_frame(&mut self) -> kisgmm_core::Result<Option<kisgmm_core::CameraFrame>> {
        Ok(self.inner.wrist_frame()?.map(|mut f| {
            let w = f.intrinsics.width as usize;
            for (i, d) in f.depth_m.iter_mut().enumerate() {
                *d = 0.25 + 0.3 * (i % w) as f32 / w as f32;
            }
            f
        }))
    }
}

/// The round button has no heading, so a pose-anchored button skill is the point-anchored one:
/// grounded at KEY the two evaluate to the same trials and KEY figures and never turn the hand,
/// even where the depth around KEY's point looks like a bar (as the drawer's control shows).
/// Before the fix the KEY path read a "handle's yaw" for the button too and turned the skill's
/// frame and the hand by it: seed 0's Table 1 button job in D, desk turned up to 30 degrees,
/// 100 trials, scored 93% point-anchored and 89% pose-anchored.
#[test]
fn a_pose_anchored_button_reads_no_yaw() {
    use kisgmm_core::Anchoring;
    let dir = scratch("button-pose");
    let mut cfg = config();
    // Every prediction of the untrained detector counts, so KEY grounds the skill at once.
    cfg.key.detector.presence_threshold = 0.0;
    let mut job = TrainJob::new(cfg, skill(&dir), SkillKind::Button.gripper(), &dir).unwrap();
    let mut e = SlopeEnv {
        inner: env(),
        yaw_rates: Vec::new(),
    };
    let mut run = |anchoring: Anchoring, object: SkillKind| {
        job.set_anchoring(anchoring, object);
        e.yaw_rates.clear();
        let r = job
            .evaluate(
                &mut e,
                2,
                11,
                &ResetOptions::default(),
                Grounding::Key,
                &never(),
                &mut |_| {},
            )
            .unwrap();
        (r, e.yaw_rates.iter().any(|&y| y != 0.0))
    };
    let (point, point_turned) = run(Anchoring::Point, SkillKind::Button);
    let (pose, pose_turned) = run(Anchoring::Pose, SkillKind::Button);
    let (_, bar_turned) = run(Anchoring::Pose, SkillKind::Drawer);
    assert!(point.key.anchor_error_m.is_some(), "KEY grounded nothing");
    assert!(bar_turned, "the slope read as no bar: the test does not reach the yaw");
    assert!(!point_turned && !pose_turned, "the button's hand turned");
    assert_eq!(point, pose);
}

/// `TrainJob::key_view` (what `kisgmm render --key-run` draws): the heatmap is a
/// distribution over the image whose expected pixel is the prediction's; a job without KEY
/// reads nothing.
#[test]
fn key_view_gives_the_heatmap_under_the_prediction() {
    use kisgmm_core::Env;
    let dir = scratch("key-view");
    let job = TrainJob::new(config(), skill(&dir), SkillKind::Button.gripper(), &dir).unwrap();
    let mut e = env();
    e.reset(3, &ResetOptions::default()).unwrap();
    let frame = e.wrist_frame().unwrap().unwrap();
    let view = job.key_view(&frame).unwrap().expect("a KIS-GMM job has a KEY");
    let (hm, pred) = (view.heatmap.unwrap(), view.prediction.unwrap());
    assert_eq!(hm.probs.len(), hm.rows * hm.cols);
    assert_eq!(hm.cols * hm.stride_px, frame.intrinsics.width as usize);
    let total: f64 = hm.probs.iter().map(|&p| p as f64).sum();
    assert!((total - 1.0).abs() < 1e-4, "the heatmap sums to {total}");
    let centre = |i: usize| (i * hm.stride_px) as f64 + (hm.stride_px as f64 - 1.0) / 2.0;
    let (mut u, mut v) = (0.0, 0.0);
    for r in 0..hm.rows {
        for c in 0..hm.cols {
            let p = hm.probs[r * hm.cols + c] as f64;
            u += p * centre(c);
            v += p * centre(r);
        }
    }
    assert!(
        (u - pred.uv_px[0]).abs() < 0.05 && (v - pred.uv_px[1]).abs() < 0.05,
        "the heatmap's expected pixel ({u:.2}, {v:.2}) is not the prediction's {:?}",
        pred.uv_px
    );
    let mut no_key = config();
    no_key.method = Method::SacGmm;
    let sac = TrainJob::new(no_key, skill(&dir), SkillKind::Button.gripper(), &dir.join("sac")).unwrap();
    assert_eq!(sac.key_view(&frame).unwrap(), None);
}
