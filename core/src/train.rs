//! The training job in the source scene: SAC-GMM refinement of a fitted skill, with the image
//! encoder trained first on frames of the unrefined skill's rollouts and the KEY detector
//! trained alongside on the rollouts' frames against the scene's ground truth. Evaluates on
//! fixed seeds every `eval_every` episodes, checkpoints after every `checkpoint_every`
//! episodes (all state: weights, optimisers, replay, frames, generators, counters), keeps the
//! best checkpoint by evaluated success, and resumes exactly from the latest one.
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::camera::CameraIntrinsics;
use crate::checkpoint::{
    CheckpointPointer, RngState, read_checkpoint, read_pointer, tensor, write_checkpoint, write_pointer,
};
use crate::encoder::{EncoderConfig, ImageEncoder};
use crate::env::{CameraFrame, Env, GripperCommand, GroundTruthProbe, Observation, ResetOptions};
use crate::error::{Error, Result};
use crate::keypoint::{KeypointConfig, KeypointDetector, KeypointPrediction, KeypointSample, PseudoLabels};
use crate::policy::{RefPointSource, wilson_interval};
use crate::sacgmm::{Perception, SacGmmAgent, SacGmmConfig, SacGmmState};
use crate::skill::Skill;

/// Which model the job trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// SAC-GMM: the skill anchored at the scene's ground truth.
    SacGmm,
    /// KIS-GMM: SAC-GMM plus the KEY detector, whose estimate and presence SAC observes; at
    /// evaluation the skill is anchored at the detector's running average.
    KisGmm,
    /// KEY-GMM: the unrefined GMM with a KEY detector trained on its rollouts (no SAC: the
    /// mixture is never changed); at evaluation anchored at the detector's running average.
    KeyGmm,
}

impl Method {
    /// Where the skill is anchored when this method is evaluated as trained.
    pub fn grounding(self) -> Grounding {
        match self {
            Method::SacGmm => Grounding::GroundTruth,
            Method::KisGmm | Method::KeyGmm => Grounding::Key,
        }
    }
}

/// Where an evaluated skill takes its reference point from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Grounding {
    /// The scene's ground truth (only where the env gives it).
    GroundTruth,
    /// The reference point of the source demos.
    Demo,
    /// KEY's running average of confident predictions; until there is one, the pseudo-label
    /// (after target refinement) or else the demos' reference point. Never the ground truth.
    Key,
}

/// Settings of the KEY detector's training during refinement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeyTrainConfig {
    pub detector: KeypointConfig,
    /// Labelled frames kept (the oldest go first).
    pub frame_capacity: usize,
    pub batch_size: usize,
    /// Gradient steps after each training episode.
    pub steps_per_episode: usize,
    /// KEY also predicts (and keeps the frame) every this many control steps between the
    /// agent's decisions, so the running average that grounds the skill has more than one
    /// view per segment; 0: only at decisions.
    pub observe_every_steps: usize,
    /// KEY observes (predicts into the running average, keeps frames to learn from) only in
    /// the episode's first this many control steps, the approach; later the skill itself
    /// moves the object, whose reference point is where it was at the start, so the anchor
    /// is frozen. 0: the whole episode.
    pub observe_until_step: usize,
    /// A source-scene evaluation counts for the best checkpoint only if KEY's mean error
    /// on its frames is at most this (m) ...
    pub best_max_error_m: f64,
    /// ... and its presence accuracy at least this.
    pub best_min_presence_accuracy: f64,
}

impl Default for KeyTrainConfig {
    fn default() -> Self {
        KeyTrainConfig {
            detector: KeypointConfig::default(),
            frame_capacity: 2000,
            batch_size: 32,
            steps_per_episode: 2,
            observe_every_steps: 2,
            observe_until_step: 16,
            best_max_error_m: 0.02,
            best_min_presence_accuracy: 0.9,
        }
    }
}

/// Settings of a training job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub method: Method,
    /// Training episodes in all.
    pub episodes: usize,
    pub eval_every: usize,
    pub eval_trials: usize,
    /// Evaluation episodes use seeds eval_seed, eval_seed + 1, ...
    pub eval_seed: u64,
    /// Seeds the training episodes and every network.
    pub seed: u64,
    pub checkpoint_every: usize,
    /// Image features in SAC's observation.
    pub image_features: bool,
    pub encoder: EncoderConfig,
    /// Episodes of the unrefined skill whose frames train the encoder (and start KEY's set).
    pub encoder_episodes: usize,
    pub key: KeyTrainConfig,
    pub sacgmm: SacGmmConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            method: Method::SacGmm,
            episodes: 1000,
            eval_every: 50,
            eval_trials: 30,
            eval_seed: 1_000_000,
            seed: 0,
            checkpoint_every: 1,
            image_features: true,
            encoder: EncoderConfig::default(),
            encoder_episodes: 20,
            key: KeyTrainConfig::default(),
            sacgmm: SacGmmConfig::default(),
        }
    }
}

impl TrainConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |p: &str| Err(Error::arg("train config", p.to_string()));
        if self.eval_every == 0 || self.eval_trials == 0 || self.checkpoint_every == 0 {
            return bad("eval_every, eval_trials and checkpoint_every must be positive");
        }
        if self.key.frame_capacity == 0 || self.key.batch_size == 0 {
            return bad("key.frame_capacity and key.batch_size must be positive");
        }
        let d = &self.sacgmm.delta;
        let range = |r: f64| r.is_finite() && r >= 0.0;
        if !(range(d.mean_range) && d.velocity_range.is_none_or(range) && range(d.prior_range)) {
            return bad("sacgmm.delta: mean_range, velocity_range and prior_range must be finite and not negative");
        }
        let k = &self.key.detector;
        let unit = |p: f64| (0.0..=1.0).contains(&p);
        if !(unit(k.occlusion_prob) && unit(k.channel_shuffle_prob) && unit(k.color_jitter)) {
            return bad("key.detector: occlusion_prob, channel_shuffle_prob and color_jitter must lie in [0, 1]");
        }
        Ok(())
    }

    fn uses_key(&self) -> bool {
        matches!(self.method, Method::KisGmm | Method::KeyGmm)
    }

    /// Whether SAC learns (KEY-GMM keeps the unrefined mixture).
    fn learns_sac(&self) -> bool {
        self.method != Method::KeyGmm
    }

    fn needs_frames(&self) -> bool {
        self.image_features || self.uses_key()
    }

    /// Episodes a new job rolls out before its first training episode (the encoder's).
    pub fn episodes_before_training(&self) -> usize {
        if self.needs_frames() { self.encoder_episodes } else { 0 }
    }
}

/// One evaluation of the learning curve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub episode: usize,
    pub wall_secs: f64,
    pub success_rate: f64,
    pub ci95: [f64; 2],
    /// Success of the training episodes since the previous point (None at the start).
    pub train_success_rate: Option<f64>,
    pub critic_loss: Option<f64>,
    pub key_loss: Option<f64>,
    /// KEY's mean 3-D error (m) on the evaluation frames with the point in view.
    pub key_error_m: Option<f64>,
    /// KEY's presence accuracy on the evaluation frames.
    pub key_presence_accuracy: Option<f64>,
    /// Mean 3-D error (m) of the running average that grounds a KEY-grounded skill.
    #[serde(default)]
    pub key_anchor_error_m: Option<f64>,
    /// Whether the point could be the job's best: in a source scene a KEY-grounded skill
    /// counts only once its detector is accurate (before, it rides on the demos' reference
    /// point); always true in a target scene and without KEY.
    #[serde(default = "yes")]
    pub key_ready: bool,
}

fn yes() -> bool {
    true
}

/// Progress of a job.
#[derive(Clone, Debug, PartialEq)]
pub enum TrainEvent {
    EncoderTrained {
        frames: usize,
        loss_first: f64,
        loss_last: f64,
    },
    Episode {
        episode: usize,
        success: bool,
        critic_loss: Option<f64>,
        key_loss: Option<f64>,
    },
    Evaluated(CurvePoint),
}

/// Labelled wrist frames for KEY, a ring of fixed capacity.
struct FrameSet {
    capacity: usize,
    next: usize,
    frames: Vec<(CameraFrame, [f64; 3])>,
}

impl FrameSet {
    fn push(&mut self, f: CameraFrame, target: [f64; 3]) {
        if self.frames.len() < self.capacity {
            self.frames.push((f, target));
        } else {
            self.frames[self.next] = (f, target);
        }
        self.next = (self.next + 1) % self.capacity;
    }

    fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let n = self.frames.len() as i64;
        let rgb: Vec<u8> = self.frames.iter().flat_map(|(f, _)| f.rgb.iter().copied()).collect();
        let depth: Vec<f32> = self
            .frames
            .iter()
            .flat_map(|(f, _)| f.depth_m.iter().copied())
            .collect();
        let pose: Vec<f64> = self.frames.iter().flat_map(|(f, _)| f.world_from_camera).collect();
        let target: Vec<f64> = self.frames.iter().flat_map(|(_, t)| *t).collect();
        let intr: Vec<f64> = self
            .frames
            .iter()
            .flat_map(|(f, _)| {
                let k = f.intrinsics;
                [k.width as f64, k.height as f64, k.fx, k.fy, k.cx, k.cy]
            })
            .collect();
        vec![
            (format!("{prefix}.rgb"), Tensor::from_slice(&rgb).view([n, -1])),
            (format!("{prefix}.depth"), Tensor::from_slice(&depth).view([n, -1])),
            (format!("{prefix}.pose"), Tensor::from_slice(&pose).view([n, 16])),
            (format!("{prefix}.target"), Tensor::from_slice(&target).view([n, 3])),
            (format!("{prefix}.intrinsics"), Tensor::from_slice(&intr).view([n, 6])),
            (format!("{prefix}.next"), Tensor::from_slice(&[self.next as i64])),
        ]
    }

    fn load(&mut self, prefix: &str, t: &std::collections::BTreeMap<String, Tensor>) -> Result<()> {
        let get = |name: &str| tensor(t, &format!("{prefix}.{name}"));
        let n = get("target")?.size()[0] as usize;
        if n > self.capacity {
            return Err(Error::arg(
                "checkpoint",
                format!("{n} KEY frames exceed the capacity {}", self.capacity),
            ));
        }
        let rgb: Vec<u8> = Vec::try_from(get("rgb")?.flatten(0, -1))?;
        let depth: Vec<f32> = Vec::try_from(get("depth")?.flatten(0, -1))?;
        let pose: Vec<f64> = Vec::try_from(get("pose")?.flatten(0, -1))?;
        let target: Vec<f64> = Vec::try_from(get("target")?.flatten(0, -1))?;
        let intr: Vec<f64> = Vec::try_from(get("intrinsics")?.flatten(0, -1))?;
        let next = get("next")?.int64_value(&[0]) as usize;
        if n > 0 && (rgb.len() % n != 0 || depth.len() % n != 0 || pose.len() != 16 * n || intr.len() != 6 * n) {
            return Err(Error::arg(
                "checkpoint",
                format!("KEY frame tensors under {prefix} disagree in size"),
            ));
        }
        let (rw, dw) = if n > 0 {
            (rgb.len() / n, depth.len() / n)
        } else {
            (0, 0)
        };
        self.frames.clear();
        for i in 0..n {
            let k = &intr[6 * i..6 * i + 6];
            let mut m = [0.0; 16];
            m.copy_from_slice(&pose[16 * i..16 * i + 16]);
            let f = CameraFrame {
                intrinsics: CameraIntrinsics {
                    width: k[0] as u32,
                    height: k[1] as u32,
                    fx: k[2],
                    fy: k[3],
                    cx: k[4],
                    cy: k[5],
                },
                world_from_camera: m,
                rgb: rgb[i * rw..(i + 1) * rw].to_vec(),
                depth_m: depth[i * dw..(i + 1) * dw].to_vec(),
            };
            self.frames
                .push((f, [target[3 * i], target[3 * i + 1], target[3 * i + 2]]));
        }
        self.next = if n < self.capacity { n } else { next % self.capacity };
        Ok(())
    }
}

/// Running KEY accuracy over evaluation frames.
#[derive(Default)]
struct KeyMetrics {
    err_sum: f64,
    err_n: usize,
    /// The running average's error at each observation (the anchor a KEY-grounded skill uses).
    anchor_err_sum: f64,
    anchor_n: usize,
    presence_ok: usize,
    frames: usize,
}

/// The job's perception: the encoder's features, KEY's estimate, the frames it learns from.
struct JobPerception {
    encoder: Option<ImageEncoder>,
    key: Option<KeypointDetector>,
    frames: FrameSet,
    /// Store labelled frames (training episodes); else measure KEY (evaluation).
    learning: bool,
    /// Anchor the skill at KEY's running average.
    anchor_at_key: bool,
    /// KEY also predicts every this many control steps between decisions (0: only at them).
    observe_every_steps: usize,
    /// KEY observes only before this control step (0: always).
    observe_until_step: usize,
    metrics: KeyMetrics,
    /// In a target scene (no ground truth): the pseudo-labels, and this episode's frames
    /// waiting for the label its outcome decides.
    pseudo: Option<PseudoLabels>,
    pending: Vec<CameraFrame>,
    /// Ground truth for measuring KEY in a target scene (never for learning or acting).
    probe: Option<GroundTruthProbe>,
}

impl Perception for JobPerception {
    fn extra_dim(&self) -> usize {
        self.encoder.as_ref().map_or(0, |e| e.config().latent_dim) + if self.key.is_some() { 4 } else { 0 }
    }

    fn begin_episode(&mut self) {
        if let Some(k) = &mut self.key {
            k.reset_average();
        }
        self.pending.clear();
    }

    fn end_episode(&mut self, success: bool) -> Result<()> {
        let (true, Some(pseudo), Some(key)) = (self.learning, &mut self.pseudo, &self.key) else {
            return Ok(());
        };
        if let Some(label) = pseudo.end_episode(success, key.running_average()) {
            for f in self.pending.drain(..) {
                self.frames.push(f, [label.x, label.y, label.z]);
            }
        }
        self.pending.clear();
        Ok(())
    }

    fn decision(
        &mut self,
        env: &mut dyn Env,
        obs: &Observation,
        step: usize,
    ) -> Result<(Vec<f32>, Option<Vector3<f64>>)> {
        if self.encoder.is_none() && self.key.is_none() {
            return Ok((Vec::new(), None));
        }
        let frame = env
            .wrist_frame()?
            .ok_or_else(|| Error::arg("environment", "has no wrist camera, which image features and KEY need"))?;
        let mut extra = match &self.encoder {
            Some(e) => e.encode(&frame)?,
            None => Vec::new(),
        };
        let mut anchor = None;
        if let Some(pred) = self.observe_key(&frame, obs, approaching(self.observe_until_step, step))? {
            let est = self
                .key
                .as_ref()
                .and_then(|k| k.running_average())
                .unwrap_or_else(|| Vector3::from(obs.ee_pos_in_world));
            for i in 0..3 {
                extra.push((obs.ee_pos_in_world[i] - est[i]) as f32);
            }
            extra.push(pred.presence as f32);
            anchor = self.key_anchor();
        }
        Ok((extra, anchor))
    }

    fn between_decisions(&mut self, env: &mut dyn Env, obs: &Observation, step: usize) -> Result<Option<Vector3<f64>>> {
        if self.key.is_none()
            || self.observe_every_steps == 0
            || step % self.observe_every_steps != 0
            || !approaching(self.observe_until_step, step)
        {
            return Ok(None);
        }
        let Some(frame) = env.wrist_frame()? else {
            return Ok(None);
        };
        self.observe_key(&frame, obs, true)?;
        Ok(self.key_anchor())
    }
}

impl JobPerception {
    /// KEY's prediction in `frame`. While `approaching`, it is folded into the running
    /// average and the frame is kept for learning, or KEY is measured against the ground
    /// truth (evaluation).
    fn observe_key(
        &mut self,
        frame: &CameraFrame,
        obs: &Observation,
        approaching: bool,
    ) -> Result<Option<KeypointPrediction>> {
        let Some(key) = &mut self.key else {
            return Ok(None);
        };
        let pred = key.predict(&[frame])?[0];
        if !approaching {
            return Ok(Some(pred));
        }
        let avg = key.observe(&pred);
        if self.learning {
            // In a target scene frames wait for a pseudo-label, even where an env would
            // offer its ground truth.
            match (&self.pseudo, obs.ref_point_in_world) {
                (Some(_), _) => self.pending.push(frame.clone()),
                (None, Some(gt)) => self.frames.push(frame.clone(), gt),
                (None, None) => {}
            }
        } else if let Some(gt) = obs
            .ref_point_in_world
            .or_else(|| self.probe.as_ref().and_then(|p| p.latest()))
        {
            let (visible, _) = KeypointDetector::in_view(frame, &gt, 5.0);
            let m = &mut self.metrics;
            m.frames += 1;
            m.presence_ok += ((pred.presence >= key.config().presence_threshold) == visible) as usize;
            if visible {
                m.err_sum += (Vector3::from(pred.pos_in_world) - Vector3::from(gt)).norm();
                m.err_n += 1;
            }
            if let Some(a) = avg {
                m.anchor_err_sum += (a - Vector3::from(gt)).norm();
                m.anchor_n += 1;
            }
        }
        Ok(Some(pred))
    }

    /// Where a KEY-grounded skill is anchored now: KEY's running average, else the
    /// pseudo-label (in a target scene), else None (the demos' reference point stays).
    fn key_anchor(&self) -> Option<Vector3<f64>> {
        if !self.anchor_at_key {
            return None;
        }
        self.key
            .as_ref()
            .and_then(|k| k.running_average())
            .or_else(|| self.pseudo.as_ref().and_then(|p| p.label()))
    }
}

/// What a checkpoint's state.json holds besides the tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JobState {
    /// Training episodes finished.
    pub episode: usize,
    pub wall_secs: f64,
    pub encoder_trained: bool,
    pub agent: SacGmmState,
    pub key_rng: Option<RngState>,
    pub key_detector_rng: Option<RngState>,
    pub curve: Vec<CurvePoint>,
    pub best: Option<(usize, f64)>,
    pub recent_successes: Vec<bool>,
    pub last_critic_loss: Option<f64>,
    pub last_key_loss: Option<f64>,
    /// Set for refinement in a target scene.
    #[serde(default)]
    pub target: Option<TargetState>,
}

/// Refinement in a target scene, continuing a source job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetState {
    /// The source checkpoint it started from.
    pub source_checkpoint: PathBuf,
    pub pseudo: PseudoLabels,
}

/// Successful episodes whose KEY estimates make the pseudo-label (the paper's three).
pub const PSEUDO_LABEL_WINDOW: usize = 3;

/// A training job over one output folder.
pub struct TrainJob {
    cfg: TrainConfig,
    out: PathBuf,
    agent: SacGmmAgent,
    perception: JobPerception,
    key_rng: ChaCha8Rng,
    state: JobState,
}

pub(crate) const CHECKPOINTS: &str = "checkpoints";

impl TrainJob {
    /// A new job refining `skill` (its gripper command `gripper`), writing under `out`.
    pub fn new(cfg: TrainConfig, skill: Skill, gripper: GripperCommand, out: &Path) -> Result<TrainJob> {
        cfg.validate()?;
        let device = crate::torch::compute_device();
        let encoder = if cfg.image_features {
            Some(ImageEncoder::new(
                EncoderConfig {
                    seed: cfg.seed ^ cfg.encoder.seed,
                    ..cfg.encoder.clone()
                },
                device,
            )?)
        } else {
            None
        };
        let key = if cfg.uses_key() {
            Some(KeypointDetector::new(
                KeypointConfig {
                    seed: cfg.seed ^ cfg.key.detector.seed,
                    ..cfg.key.detector.clone()
                },
                device,
            )?)
        } else {
            None
        };
        let perception = JobPerception {
            encoder,
            key,
            frames: FrameSet {
                capacity: cfg.key.frame_capacity,
                next: 0,
                frames: Vec::new(),
            },
            learning: true,
            anchor_at_key: false,
            observe_every_steps: cfg.key.observe_every_steps,
            observe_until_step: cfg.key.observe_until_step,
            metrics: KeyMetrics::default(),
            pseudo: None,
            pending: Vec::new(),
            probe: None,
        };
        let mut sg = cfg.sacgmm.clone();
        sg.sac.seed ^= cfg.seed;
        if !cfg.learns_sac() {
            sg.delta.mean_range = 0.0;
            sg.delta.velocity_range = Some(0.0);
            sg.delta.prior_range = 0.0;
        }
        let agent = SacGmmAgent::new(skill, RefPointSource::GroundTruth, gripper, sg, perception.extra_dim())?;
        let state = JobState {
            episode: 0,
            wall_secs: 0.0,
            encoder_trained: false,
            agent: agent.state(),
            key_rng: None,
            key_detector_rng: perception.key.as_ref().map(|k| k.rng_state()),
            curve: Vec::new(),
            best: None,
            recent_successes: Vec::new(),
            last_critic_loss: None,
            last_key_loss: None,
            target: None,
        };
        Ok(TrainJob {
            key_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x6b65),
            cfg,
            out: out.to_path_buf(),
            agent,
            perception,
            state,
        })
    }

    /// The job in `out` continued from its latest checkpoint (built from the same config
    /// and skill it was started with).
    pub fn resume(cfg: TrainConfig, skill: Skill, gripper: GripperCommand, out: &Path) -> Result<TrainJob> {
        let mut job = TrainJob::new(cfg, skill, gripper, out)?;
        let root = out.join(CHECKPOINTS);
        if let Some(p) = read_pointer(&root, "latest")? {
            job.load_checkpoint(&root.join(&p.checkpoint))?;
        }
        Ok(job)
    }

    /// Refinement in a target scene (no ground truth) of the source job whose checkpoint is
    /// `source_checkpoint`, writing under `out`; continues from `out`'s latest checkpoint
    /// where there is one. SAC keeps learning from sparse success, KEY from pseudo-labels.
    pub fn target(
        cfg: TrainConfig,
        skill: Skill,
        gripper: GripperCommand,
        source_checkpoint: &Path,
        out: &Path,
    ) -> Result<TrainJob> {
        let mut job = TrainJob::new(cfg, skill, gripper, out)?;
        let root = out.join(CHECKPOINTS);
        if let Some(p) = read_pointer(&root, "latest")? {
            job.load_checkpoint(&root.join(&p.checkpoint))?;
            if job.state.target.is_none() {
                return Err(Error::arg(
                    "target job",
                    format!("{} holds a source-scene run, not a target refinement", out.display()),
                ));
            }
        } else {
            job.load_checkpoint(source_checkpoint)?;
            let s = &mut job.state;
            s.episode = 0;
            s.wall_secs = 0.0;
            s.curve.clear();
            s.best = None;
            s.recent_successes.clear();
            s.target = Some(TargetState {
                source_checkpoint: source_checkpoint.to_path_buf(),
                pseudo: PseudoLabels::new(PSEUDO_LABEL_WINDOW),
            });
            job.restore_pseudo_labels();
            job.sync_mode();
        }
        Ok(job)
    }

    /// Gives the job the ground truth a `TargetEnv` withholds, to measure KEY with in
    /// evaluations (it is never used to learn or to act).
    pub fn set_ground_truth_probe(&mut self, probe: Option<GroundTruthProbe>) {
        self.perception.probe = probe;
    }

    /// The live pseudo-labels from `state` (at a load, or when a refinement starts).
    fn restore_pseudo_labels(&mut self) {
        self.perception.pseudo = self.state.target.as_ref().map(|t| t.pseudo.clone());
    }

    /// The learning-time grounding of the mode the job is in: the ground truth in the source
    /// scene, KEY (with pseudo-labels) in a target. The live pseudo-labels are left alone:
    /// they move on every successful episode, `state` only catches up at a checkpoint.
    fn sync_mode(&mut self) {
        let target = self.state.target.is_some();
        self.perception.anchor_at_key = target;
        self.agent.set_ref_point_source(if target {
            RefPointSource::Demo
        } else {
            RefPointSource::GroundTruth
        });
    }

    /// Loads a checkpoint folder into this job.
    pub fn load_checkpoint(&mut self, dir: &Path) -> Result<()> {
        let ck = read_checkpoint::<JobState>(dir)?;
        let t = &ck.tensors;
        self.agent.load_state("agent", t, &ck.state.agent)?;
        if let Some(e) = &mut self.perception.encoder {
            e.load_state_tensors("encoder", t)?;
        }
        if let Some(k) = &mut self.perception.key {
            k.load_state_tensors("key", t)?;
            if let Some(r) = &ck.state.key_detector_rng {
                k.set_rng_state(r);
            }
            self.perception.frames.load("key_frames", t)?;
        }
        if let Some(r) = &ck.state.key_rng {
            self.key_rng = r.restore();
        }
        self.state = ck.state;
        self.restore_pseudo_labels();
        self.sync_mode();
        Ok(())
    }

    pub fn state(&self) -> &JobState {
        &self.state
    }

    pub fn agent(&self) -> &SacGmmAgent {
        &self.agent
    }

    fn save_checkpoint(&mut self) -> Result<()> {
        let root = self.out.join(CHECKPOINTS);
        self.state.agent = self.agent.state();
        self.state.key_rng = Some(RngState::of(&self.key_rng));
        self.state.key_detector_rng = self.perception.key.as_ref().map(|k| k.rng_state());
        if let (Some(t), Some(p)) = (&mut self.state.target, &self.perception.pseudo) {
            t.pseudo = p.clone();
        }
        let mut tensors = self.agent.state_tensors("agent");
        if let Some(e) = &self.perception.encoder {
            tensors.extend(e.state_tensors("encoder"));
        }
        if let Some(k) = &self.perception.key {
            tensors.extend(k.state_tensors("key"));
            tensors.extend(self.perception.frames.state_tensors("key_frames"));
        }
        let name = format!("ep-{:06}", self.state.episode);
        write_checkpoint(&root, &name, &tensors, &self.state)?;
        let pointer = CheckpointPointer {
            checkpoint: name.clone(),
            episode: self.state.episode,
            success_rate: None,
        };
        let previous = read_pointer(&root, "latest")?;
        write_pointer(&root, "latest", &pointer)?;
        // The best checkpoint: copy of the one evaluated best, kept under its own name.
        if let Some(last) = self.state.curve.last() {
            if last.episode == self.state.episode && self.state.best.is_some_and(|(e, _)| e == self.state.episode) {
                write_checkpoint(&root, "best", &tensors, &self.state)?;
                write_pointer(
                    &root,
                    "best",
                    &CheckpointPointer {
                        checkpoint: "best".into(),
                        episode: self.state.episode,
                        success_rate: Some(last.success_rate),
                    },
                )?;
            }
        }
        if let Some(prev) = previous {
            if prev.checkpoint != name && prev.checkpoint.starts_with("ep-") {
                let _ = std::fs::remove_dir_all(root.join(prev.checkpoint));
            }
        }
        Ok(())
    }

    fn train_encoder(&mut self, env: &mut dyn Env, on_event: &mut dyn FnMut(&TrainEvent)) -> Result<()> {
        if self.state.encoder_trained || !self.cfg.needs_frames() {
            self.state.encoder_trained = true;
            return Ok(());
        }
        // Frames of the unrefined skill: every decision point of a few episodes (zero action).
        let mut frames: Vec<CameraFrame> = Vec::new();
        let options = ResetOptions::default();
        let zero_perception_dim = self.perception.extra_dim();
        let mut collector = FrameCollector {
            dim: zero_perception_dim,
            frames: &mut frames,
            labelled: &mut self.perception.frames,
            store_labels: self.perception.key.is_some(),
            label_until_step: self.cfg.key.observe_until_step,
        };
        for e in 0..self.cfg.episodes_before_training() {
            let seed = train_seed(&self.cfg, usize::MAX - e);
            self.agent.run_episode(env, seed, &options, false, &mut collector)?;
        }
        if let Some(enc) = &mut self.perception.encoder {
            if !frames.is_empty() {
                let refs: Vec<&CameraFrame> = frames.iter().collect();
                let (first, last) = enc.fit(&refs)?;
                on_event(&TrainEvent::EncoderTrained {
                    frames: frames.len(),
                    loss_first: first,
                    loss_last: last,
                });
            }
        }
        self.state.encoder_trained = true;
        Ok(())
    }

    fn key_steps(&mut self) -> Result<Option<f64>> {
        let Some(key) = &mut self.perception.key else {
            return Ok(None);
        };
        let n = self.perception.frames.frames.len();
        if n < self.cfg.key.batch_size {
            return Ok(None);
        }
        let mut loss = None;
        for _ in 0..self.cfg.key.steps_per_episode {
            let samples: Vec<KeypointSample<'_>> = (0..self.cfg.key.batch_size)
                .map(|_| {
                    let (f, t) = &self.perception.frames.frames[self.key_rng.gen_range(0..n)];
                    KeypointSample {
                        frame: f,
                        target_in_world: *t,
                    }
                })
                .collect();
            loss = Some(key.train_step(&samples, true)?);
        }
        Ok(loss)
    }

    /// Evaluates the deterministic policy on the fixed seeds, grounded as the method is
    /// (SAC-GMM at the ground truth, KIS-GMM and KEY-GMM at KEY).
    pub fn evaluate(
        &mut self,
        env: &mut dyn Env,
        trials: usize,
        seed: u64,
        options: &ResetOptions,
    ) -> Result<EvalSummary> {
        self.evaluate_grounded(env, trials, seed, options, self.cfg.method.grounding())
    }

    /// Evaluates the deterministic policy on the fixed seeds with the skill grounded as asked.
    pub fn evaluate_grounded(
        &mut self,
        env: &mut dyn Env,
        trials: usize,
        seed: u64,
        options: &ResetOptions,
        grounding: Grounding,
    ) -> Result<EvalSummary> {
        if grounding == Grounding::Key && self.perception.key.is_none() {
            return Err(Error::arg(
                "evaluation",
                format!("{:?} has no KEY detector to ground at", self.cfg.method),
            ));
        }
        self.perception.learning = false;
        self.perception.anchor_at_key = grounding == Grounding::Key;
        self.agent.set_ref_point_source(match grounding {
            Grounding::GroundTruth => RefPointSource::GroundTruth,
            Grounding::Demo | Grounding::Key => RefPointSource::Demo,
        });
        self.perception.metrics = KeyMetrics::default();
        let mut results = Vec::with_capacity(trials);
        let r = (|| -> Result<()> {
            for t in 0..trials {
                results.push(
                    self.agent
                        .run_episode(env, seed + t as u64, options, false, &mut self.perception)?,
                );
            }
            Ok(())
        })();
        self.perception.learning = true;
        self.sync_mode();
        r?;
        let k = results.iter().filter(|r| r.success).count();
        let m = &self.perception.metrics;
        Ok(EvalSummary {
            success_rate: k as f64 / trials.max(1) as f64,
            ci95: wilson_interval(k, trials),
            results,
            key_error_m: (m.err_n > 0).then(|| m.err_sum / m.err_n as f64),
            key_presence_accuracy: (m.frames > 0).then(|| m.presence_ok as f64 / m.frames as f64),
            key_anchor_error_m: (m.anchor_n > 0).then(|| m.anchor_err_sum / m.anchor_n as f64),
        })
    }

    /// Runs the job to `cfg.episodes` (or until `stop_after` more episodes, for tests of
    /// interruption), evaluating, checkpointing and reporting events.
    pub fn run(
        &mut self,
        env: &mut dyn Env,
        stop_after: Option<usize>,
        on_event: &mut dyn FnMut(&TrainEvent),
    ) -> Result<()> {
        let started = std::time::Instant::now();
        let base_secs = self.state.wall_secs;
        let options = ResetOptions::default();
        if !self.state.encoder_trained {
            self.train_encoder(env, on_event)?;
        }
        if self.state.curve.is_empty() {
            self.evaluate_point(env, &options, base_secs, on_event)?;
            self.save_checkpoint()?;
        }
        let mut ran = 0;
        while self.state.episode < self.cfg.episodes && stop_after.is_none_or(|n| ran < n) {
            let seed = train_seed(&self.cfg, self.state.episode);
            let learn = self.cfg.learns_sac();
            let r = self
                .agent
                .run_episode(env, seed, &options, learn, &mut self.perception)?;
            let key_loss = self.key_steps()?;
            self.state.episode += 1;
            ran += 1;
            self.state.recent_successes.push(r.success);
            self.state.last_critic_loss = self.agent.last_losses.map(|l| l.critic);
            if key_loss.is_some() {
                self.state.last_key_loss = key_loss;
            }
            self.state.wall_secs = base_secs + started.elapsed().as_secs_f64();
            on_event(&TrainEvent::Episode {
                episode: self.state.episode,
                success: r.success,
                critic_loss: self.state.last_critic_loss,
                key_loss: self.state.last_key_loss,
            });
            let eval_now = self.state.episode % self.cfg.eval_every == 0 || self.state.episode == self.cfg.episodes;
            if eval_now {
                self.evaluate_point(env, &options, self.state.wall_secs, on_event)?;
            }
            if eval_now || self.state.episode % self.cfg.checkpoint_every == 0 {
                self.save_checkpoint()?;
            }
        }
        Ok(())
    }

    fn evaluate_point(
        &mut self,
        env: &mut dyn Env,
        options: &ResetOptions,
        wall_secs: f64,
        on_event: &mut dyn FnMut(&TrainEvent),
    ) -> Result<()> {
        let s = self.evaluate(env, self.cfg.eval_trials, self.cfg.eval_seed, options)?;
        // In the source scene a KEY-grounded skill is only kept as best once its detector
        // is accurate on the evaluation frames (else an untrained detector that never clears
        // the presence threshold rides on the demos' reference point). In a target scene the
        // choice rests on success alone: its ground truth is not the job's to use.
        let key_ready = !self.cfg.uses_key()
            || self.state.target.is_some()
            || (s.key_error_m.is_some_and(|e| e <= self.cfg.key.best_max_error_m)
                && s.key_presence_accuracy
                    .is_some_and(|a| a >= self.cfg.key.best_min_presence_accuracy));
        let recent = &self.state.recent_successes;
        let point = CurvePoint {
            episode: self.state.episode,
            wall_secs,
            success_rate: s.success_rate,
            ci95: s.ci95,
            train_success_rate: (!recent.is_empty())
                .then(|| recent.iter().filter(|x| **x).count() as f64 / recent.len() as f64),
            critic_loss: self.state.last_critic_loss,
            key_loss: self.state.last_key_loss,
            key_error_m: s.key_error_m,
            key_presence_accuracy: s.key_presence_accuracy,
            key_anchor_error_m: s.key_anchor_error_m,
            key_ready,
        };
        self.state.recent_successes.clear();
        // In a target scene a tie goes to the later checkpoint, which has refined for longer:
        // 30-50 evaluation trials at 90-97% rarely tell two checkpoints apart, and the earlier
        // rule (the first of equals) kept the unrefined episode-0 checkpoint in all three
        // drawer-D seeds of the session-10 Table 1.
        let later_wins_ties = self.state.target.is_some();
        let better = |b: f64| s.success_rate > b || (later_wins_ties && s.success_rate == b);
        if key_ready && self.state.best.is_none_or(|(_, b)| better(b)) {
            self.state.best = Some((self.state.episode, s.success_rate));
        }
        on_event(&TrainEvent::Evaluated(point.clone()));
        self.state.curve.push(point);
        Ok(())
    }
}

/// The seed of training episode `episode` (the encoder's episodes count down from the top).
fn train_seed(cfg: &TrainConfig, episode: usize) -> u64 {
    cfg.seed.wrapping_mul(1_000_003).wrapping_add(episode as u64)
}

/// An evaluation's outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalSummary {
    pub success_rate: f64,
    pub ci95: [f64; 2],
    pub results: Vec<crate::sacgmm::EpisodeResult>,
    pub key_error_m: Option<f64>,
    pub key_presence_accuracy: Option<f64>,
    /// Mean 3-D error (m) of the running average the skill was grounded at.
    pub key_anchor_error_m: Option<f64>,
}

/// Whether KEY still observes at control step `step` (`until` 0: always).
fn approaching(until: usize, step: usize) -> bool {
    until == 0 || step < until
}

/// Collects the frames at decision points (and labels those of the approach for KEY) while
/// giving zeros as features: the unrefined skill's rollouts before the encoder exists.
struct FrameCollector<'a> {
    dim: usize,
    frames: &'a mut Vec<CameraFrame>,
    labelled: &'a mut FrameSet,
    store_labels: bool,
    label_until_step: usize,
}

impl Perception for FrameCollector<'_> {
    fn extra_dim(&self) -> usize {
        self.dim
    }

    fn decision(
        &mut self,
        env: &mut dyn Env,
        obs: &Observation,
        step: usize,
    ) -> Result<(Vec<f32>, Option<Vector3<f64>>)> {
        if let Some(f) = env.wrist_frame()? {
            let label = self.store_labels && approaching(self.label_until_step, step);
            if let (true, Some(gt)) = (label, obs.ref_point_in_world) {
                self.labelled.push(f.clone(), gt);
            }
            self.frames.push(f);
        }
        Ok((vec![0.0; self.dim], None))
    }
}
