//! The training job in the source scene: SAC-GMM refinement of a fitted skill, with the image
//! encoder trained first on frames of the unrefined skill's rollouts and the KEY detector
//! trained alongside on the rollouts' frames against the scene's ground truth. Evaluates on
//! fixed seeds every `eval_every` episodes, checkpoints after every `checkpoint_every`
//! episodes (all state: weights, optimisers, replay, frames, generators, counters), keeps the
//! best checkpoint by evaluated success, and resumes exactly from the latest one.
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::agent::{EvalReport, Perception, RefPointSource, SacGmmAgent, SacGmmState, TrialResult};
use crate::data::{CheckpointPointer, CheckpointTensor, RngState, copy_checkpoint, read_checkpoint, write_checkpoint};
use crate::env::{CameraFrame, CancelToken, Env, GripperCommand, GroundTruthProbe, ResetOptions};
use crate::error::{Error, Result};
use crate::job::config::{Grounding, JobConfig, TrainConfig};
use crate::job::perception::{FrameCollector, FrameSet, JobPerception, KeyMetrics, KeyView};
use crate::job::run_dir::{CheckpointRef, RunDir};
use crate::nn::{
    EncoderConfig, ImageEncoder, KeypointConfig, KeypointDetector, KeypointSample, PseudoLabels, SacLosses,
};
use crate::skill::Skill;

/// One evaluation of the learning curve.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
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

impl CurvePoint {
    /// How far off KEY was at this evaluation: its anchor's error where measured, else its
    /// mean error on the frames.
    pub fn key_anchor_or_frame_error_m(&self) -> Option<f64> {
        self.key_anchor_error_m.or(self.key_error_m)
    }
}

/// Progress of a job.
#[derive(Clone, Debug, PartialEq)]
pub enum TrainEvent {
    EncoderTrained {
        frames: usize,
        loss_first: f64,
        loss_last: f64,
    },
    /// Training episode `episode` (from 0: the episodes finished before it) starts.
    EpisodeStarted { episode: usize },
    /// The evaluation after `episode` training episodes starts, over `trials` trials.
    EvaluationStarted { episode: usize, trials: usize },
    /// A training episode finished: its outcome, SAC's last update (None before SAC learns)
    /// and KEY's last training loss.
    Episode {
        episode: usize,
        success: bool,
        sac: Option<SacLosses>,
        key_loss: Option<f64>,
    },
    /// An evaluation trial finished (of `trials` at this point of the curve).
    Trial { trial: usize, trials: usize, success: bool },
    /// The learning curve gained a point (`curve.csv`, `.svg` and `.png` are rewritten).
    Evaluated(CurvePoint),
    /// A checkpoint was written after `episode` training episodes.
    Checkpoint { episode: usize },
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

/// A training job over one run folder.
pub struct TrainJob {
    cfg: TrainConfig,
    run: RunDir,
    agent: SacGmmAgent,
    perception: JobPerception,
    key_rng: ChaCha8Rng,
    state: JobState,
}

impl TrainJob {
    /// A new job refining `skill` (its gripper command `gripper`), writing under `out`.
    pub fn new(cfg: TrainConfig, skill: Skill, gripper: GripperCommand, out: &Path) -> Result<TrainJob> {
        cfg.validate()?;
        let device = crate::nn::torch::compute_device();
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
            anchor_pose: false,
            yaw: Default::default(),
            observe_every_steps: cfg.key.observe_every_steps,
            observe_until_step: cfg.key.observe_until_step,
            metrics: KeyMetrics::default(),
            pseudo: None,
            pending: Vec::new(),
            probe: None,
            watch: None,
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
            run: RunDir::new(out),
            agent,
            perception,
            state,
        })
    }

    /// The job in `out` continued from its latest checkpoint (built from the same config
    /// and skill it was started with).
    pub fn resume(cfg: TrainConfig, skill: Skill, gripper: GripperCommand, out: &Path) -> Result<TrainJob> {
        let mut job = TrainJob::new(cfg, skill, gripper, out)?;
        if job.run.latest()?.is_some() {
            let latest = job.run.checkpoint(&CheckpointRef::Latest)?;
            job.load_checkpoint(&latest)?;
        }
        Ok(job)
    }

    /// The run in `run` with its checkpoint `which` loaded (to evaluate it), and its config.
    pub fn open(run: &RunDir, which: &CheckpointRef) -> Result<(TrainJob, JobConfig)> {
        let cfg = JobConfig::load(&run.config_path())?;
        let skill = Skill::load(&run.skill_path())?;
        let mut job = TrainJob::new(cfg.train.clone(), skill, cfg.skill.gripper(), run.path())?;
        job.load_checkpoint(&run.checkpoint(which)?)?;
        Ok((job, cfg))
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
        if job.run.latest()?.is_some() {
            let latest = job.run.checkpoint(&CheckpointRef::Latest)?;
            job.load_checkpoint(&latest)?;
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

    /// Lets a front-end watch KEY's predictions (a live view); None stops it.
    /// Queue the agent's decisions to `watch` (a recording's view of SAC-GMM).
    pub fn set_decision_watch(&mut self, watch: Option<crate::agent::DecisionWatch>) {
        self.agent.set_decision_watch(watch);
    }

    pub fn set_key_watch(&mut self, watch: Option<crate::job::perception::KeyWatch>) {
        self.perception.watch = watch;
    }

    /// Anchors the skill at the object's point (as trained) or at its pose: the skill's frame
    /// turned with the ground truth's yaw, or where grounded at KEY with the handle's yaw read
    /// from the depth around KEY's point. Every episode after this call uses it, evaluations
    /// and training alike (the protocol and the front-ends set it on evaluations only). KEY
    /// reads no yaw for an `object` without a heading (the button), as the ground truth gives
    /// none: the depth around a point near its round top can still look like a bar's.
    pub fn set_anchoring(&mut self, anchoring: crate::agent::Anchoring, object: crate::skill::SkillKind) {
        self.agent.set_anchoring(anchoring);
        self.perception.anchor_pose = anchoring == crate::agent::Anchoring::Pose && object.has_heading();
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

    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// KEY's reading of one wrist frame, its prediction and heatmap, outside any episode (the
    /// running average is left alone); None where the job trains no KEY.
    pub fn key_view(&self, frame: &CameraFrame) -> Result<Option<KeyView>> {
        let Some(key) = &self.perception.key else {
            return Ok(None);
        };
        Ok(Some(KeyView {
            prediction: key.predict(&[frame])?.first().copied(),
            running_average: None,
            heatmap: Some(key.heatmap(frame)?),
            observing: false,
        }))
    }

    /// The run folder the job writes.
    pub fn run_dir(&self) -> &RunDir {
        &self.run
    }

    /// KEY's running average of confident predictions in the episode so far, where the job
    /// has KEY and it has seen the point.
    pub fn key_estimate(&self) -> Option<[f64; 3]> {
        self.perception
            .key
            .as_ref()
            .and_then(|k| k.running_average())
            .map(|v| [v.x, v.y, v.z])
    }

    fn save_checkpoint(&mut self, on_event: &mut dyn FnMut(&TrainEvent)) -> Result<()> {
        let root = self.run.checkpoints_dir();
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
        let frames = match &self.perception.key {
            Some(k) => {
                tensors.extend(k.state_tensors("key"));
                self.perception.frames.checkpoint_tensors("key_frames")?
            }
            None => Vec::new(),
        };
        let name = format!("ep-{:06}", self.state.episode);
        let all = tensors
            .into_iter()
            .map(|(k, t)| (k, CheckpointTensor::from(t)))
            .chain(frames);
        write_checkpoint(&root, &name, all, &self.state)?;
        let pointer = CheckpointPointer {
            checkpoint: name.clone(),
            episode: self.state.episode,
            success_rate: None,
        };
        let previous = self.run.latest()?;
        self.run.write_pointer(RunDir::LATEST, &pointer)?;
        // The best checkpoint: copy of the one evaluated best, kept under its own name.
        if let Some(last) = self.state.curve.last() {
            if last.episode == self.state.episode && self.state.best.is_some_and(|(e, _)| e == self.state.episode) {
                copy_checkpoint(&root, &name, RunDir::BEST)?;
                self.run.write_pointer(
                    RunDir::BEST,
                    &CheckpointPointer {
                        checkpoint: RunDir::BEST.into(),
                        episode: self.state.episode,
                        success_rate: Some(last.success_rate),
                    },
                )?;
            }
        }
        if let Some(prev) = previous {
            if prev.checkpoint != name && prev.checkpoint.starts_with("ep-") {
                let old = root.join(prev.checkpoint);
                std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
            }
        }
        on_event(&TrainEvent::Checkpoint {
            episode: self.state.episode,
        });
        Ok(())
    }

    fn train_encoder(
        &mut self,
        env: &mut dyn Env,
        cancel: &CancelToken,
        on_event: &mut dyn FnMut(&TrainEvent),
    ) -> Result<()> {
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
            cancel.check()?;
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

    /// Evaluates the deterministic policy on `trials` fixed seeds from `seed` with the skill
    /// grounded as asked (as trained: [`Method::grounding`](crate::Method::grounding)),
    /// calling `on_trial` after each trial; stops with `Error::Cancelled` between trials once
    /// `cancel` is raised. KEY's accuracy is measured against the env's ground truth, or in a
    /// target scene against the probe the harness gave ([`TrainJob::set_ground_truth_probe`]).
    #[allow(clippy::too_many_arguments)]
    pub fn evaluate(
        &mut self,
        env: &mut dyn Env,
        trials: usize,
        seed: u64,
        options: &ResetOptions,
        grounding: Grounding,
        cancel: &CancelToken,
        on_trial: &mut dyn FnMut(&TrialResult),
    ) -> Result<EvalReport> {
        if grounding == Grounding::Key && self.perception.key.is_none() {
            return Err(Error::arg(
                "evaluation",
                format!("{} has no KEY detector to ground at", self.cfg.method),
            ));
        }
        self.perception.learning = false;
        self.perception.anchor_at_key = grounding == Grounding::Key;
        self.agent.set_ref_point_source(match grounding {
            Grounding::GroundTruth => RefPointSource::GroundTruth,
            Grounding::Demo | Grounding::Key => RefPointSource::Demo,
        });
        self.perception.metrics = KeyMetrics::default();
        // Acting draws from SAC's generator even when deterministic; an evaluation cut short
        // (cancelled) puts it back, so a checkpoint written then is the state before the
        // evaluation, which the resumed job makes whole.
        let rng_before = self.agent.sac().rng_state();
        let mut results = Vec::with_capacity(trials);
        let r = (|| -> Result<()> {
            for t in 0..trials {
                cancel.check()?;
                let r = self
                    .agent
                    .run_episode(env, seed + t as u64, options, false, &mut self.perception)?;
                on_trial(&r);
                results.push(r);
            }
            Ok(())
        })();
        self.perception.learning = true;
        self.sync_mode();
        if r.is_err() {
            self.agent.set_rng_state(&rng_before);
        }
        r?;
        Ok(EvalReport::new(results, self.perception.metrics.accuracy()))
    }

    /// Runs the job to `cfg.episodes`, evaluating, checkpointing and reporting events. It
    /// stops early after `stop_after` more episodes (tests of interruption), or with
    /// `Error::Cancelled` at the next episode or evaluation trial once `cancel` is raised;
    /// either way the state it reached is checkpointed, so [`TrainJob::resume`] continues it
    /// to the same result as a run never stopped.
    pub fn run(
        &mut self,
        env: &mut dyn Env,
        stop_after: Option<usize>,
        cancel: &CancelToken,
        on_event: &mut dyn FnMut(&TrainEvent),
    ) -> Result<()> {
        let outcome = self.run_episodes(env, stop_after, cancel, on_event);
        // Keep what a stop interrupted: the encoder and every finished episode. Before the
        // encoder is trained there is nothing to keep (its frame collection starts over).
        let checkpointed = self.run.latest()?.is_some_and(|p| p.episode == self.state.episode);
        let stopped = outcome.is_ok() || matches!(outcome, Err(Error::Cancelled));
        if stopped && self.state.encoder_trained && !checkpointed {
            self.save_checkpoint(on_event)?;
        }
        outcome
    }

    fn run_episodes(
        &mut self,
        env: &mut dyn Env,
        stop_after: Option<usize>,
        cancel: &CancelToken,
        on_event: &mut dyn FnMut(&TrainEvent),
    ) -> Result<()> {
        // The run's wall time leaves out the time it waited paused.
        let (started, waited_before) = (std::time::Instant::now(), cancel.waited());
        let base_secs = self.state.wall_secs;
        let options = ResetOptions::default();
        if !self.state.encoder_trained {
            self.train_encoder(env, cancel, on_event)?;
        }
        // The evaluation due at this episode, where a stop came before it (at episode 0: the
        // unrefined skill's point).
        if self.is_eval_point(self.state.episode)
            && self.state.curve.last().is_none_or(|p| p.episode < self.state.episode)
        {
            self.evaluate_point(env, &options, self.state.wall_secs, cancel, on_event)?;
            self.save_checkpoint(on_event)?;
        }
        let mut ran = 0;
        while self.state.episode < self.cfg.episodes && stop_after.is_none_or(|n| ran < n) {
            cancel.check()?;
            let seed = train_seed(&self.cfg, self.state.episode);
            let learn = self.cfg.learns_sac();
            on_event(&TrainEvent::EpisodeStarted {
                episode: self.state.episode,
            });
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
            let paused = cancel.waited().saturating_sub(waited_before);
            self.state.wall_secs = base_secs + started.elapsed().saturating_sub(paused).as_secs_f64();
            on_event(&TrainEvent::Episode {
                episode: self.state.episode,
                success: r.success,
                sac: self.agent.last_losses,
                key_loss: self.state.last_key_loss,
            });
            let eval_now = self.is_eval_point(self.state.episode);
            if eval_now {
                self.evaluate_point(env, &options, self.state.wall_secs, cancel, on_event)?;
            }
            if eval_now || self.state.episode % self.cfg.checkpoint_every == 0 {
                self.save_checkpoint(on_event)?;
            }
        }
        Ok(())
    }

    /// Whether the curve gets a point after `episode` training episodes.
    fn is_eval_point(&self, episode: usize) -> bool {
        episode % self.cfg.eval_every == 0 || episode == self.cfg.episodes
    }

    fn evaluate_point(
        &mut self,
        env: &mut dyn Env,
        options: &ResetOptions,
        wall_secs: f64,
        cancel: &CancelToken,
        on_event: &mut dyn FnMut(&TrainEvent),
    ) -> Result<()> {
        let trials = self.cfg.eval_trials;
        on_event(&TrainEvent::EvaluationStarted {
            episode: self.state.episode,
            trials,
        });
        let mut trial = 0;
        let s = self.evaluate(
            env,
            trials,
            self.cfg.eval_seed,
            options,
            self.cfg.method.grounding(),
            cancel,
            &mut |r| {
                trial += 1;
                on_event(&TrainEvent::Trial {
                    trial,
                    trials,
                    success: r.success,
                })
            },
        )?;
        // In the source scene a KEY-grounded skill is only kept as best once its detector
        // is accurate on the evaluation frames (else an untrained detector that never clears
        // the presence threshold rides on the demos' reference point). In a target scene the
        // choice rests on success alone: its ground truth is not the job's to use.
        let key_ready = !self.cfg.uses_key()
            || self.state.target.is_some()
            || (s.key.error_m.is_some_and(|e| e <= self.cfg.key.best_max_error_m)
                && s.key
                    .presence_accuracy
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
            key_error_m: s.key.error_m,
            key_presence_accuracy: s.key.presence_accuracy,
            key_anchor_error_m: s.key.anchor_error_m,
            key_ready,
        };
        self.state.recent_successes.clear();
        let best = self.state.best.map(|(e, b)| {
            let at = self.state.curve.iter().find(|p| p.episode == e);
            (b, at.and_then(CurvePoint::key_anchor_or_frame_error_m))
        });
        if key_ready && replaces_best(&point, best, self.state.target.is_some()) {
            self.state.best = Some((self.state.episode, s.success_rate));
        }
        self.state.curve.push(point.clone());
        self.run.write_curve(&self.state.curve)?;
        on_event(&TrainEvent::Evaluated(point));
        Ok(())
    }
}

/// Whether the evaluation `now` takes the best checkpoint's place from `best` (its success
/// rate and KEY's error then, where measured). A higher success rate wins.
///
/// In a target scene a tie goes to the later checkpoint, which has refined for longer: 30-50
/// evaluation trials at 90-97% rarely tell two checkpoints apart, and the first of equals
/// kept the unrefined episode-0 checkpoint in all three drawer-D seeds of a Table 1 run.
///
/// In the source scene, where the ground truth measures KEY, a tie goes to the checkpoint
/// whose KEY anchors the skill more accurately: the transfer rests on it. Before, the first
/// of equals won, and a door job's 100% at episode 100 (KEY 1.3 cm off in A) stood for the
/// run although episode 600 scored 100% with KEY 0.36 cm off; zero-shot in 10 random layouts
/// (layout seed 500, 30 trials each) the two read 88.0% (KEY 1.6 cm off) and 95.3% (0.8 cm).
/// Ties are exact: counting one trial fewer in 50 as a tie as well moved the best of a drawer
/// job (Table 1's seed 1) from episode 500 (100%, KEY 1.288 cm off) to 600 (98%, 1.274 cm),
/// and its zero-shot success in C from 87 to 76% (100 trials). Without KEY the first of equals
/// stays.
fn replaces_best(now: &CurvePoint, best: Option<(f64, Option<f64>)>, in_target: bool) -> bool {
    let Some((best_rate, best_key_err)) = best else {
        return true;
    };
    let more_accurate = matches!(
        (now.key_anchor_or_frame_error_m(), best_key_err),
        (Some(now_err), Some(best_err)) if now_err < best_err
    );
    now.success_rate > best_rate || (now.success_rate == best_rate && (in_target || more_accurate))
}

/// The seed of training episode `episode` (the encoder's episodes count down from the top).
fn train_seed(cfg: &TrainConfig, episode: usize) -> u64 {
    cfg.seed.wrapping_mul(1_000_003).wrapping_add(episode as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(success_rate: f64, key_anchor_error_m: Option<f64>) -> CurvePoint {
        CurvePoint {
            success_rate,
            key_error_m: key_anchor_error_m,
            key_anchor_error_m,
            key_ready: true,
            ..CurvePoint::default()
        }
    }

    /// The door job whose best checkpoint was its first 100% (episode 100, KEY 1.3 cm off in
    /// A) although episode 600 also scored 100% with KEY 0.36 cm off.
    #[test]
    fn a_source_tie_goes_to_the_checkpoint_whose_key_is_more_accurate() {
        let best = Some((1.0, Some(0.013)));
        assert!(replaces_best(&point(1.0, Some(0.0036)), best, false));
        let less_accurate = replaces_best(&point(1.0, Some(0.02)), best, false);
        assert!(!less_accurate, "a less accurate KEY won the tie");
        let fewer = replaces_best(&point(0.98, Some(0.001)), best, false);
        assert!(!fewer, "KEY's accuracy outweighed success");
        assert!(replaces_best(&point(1.0, Some(0.02)), Some((0.98, Some(0.001))), false));
        // Without KEY the first of equals stays.
        assert!(!replaces_best(&point(1.0, None), Some((1.0, None)), false));
        assert!(replaces_best(&point(0.5, None), None, false));
    }

    #[test]
    fn a_target_tie_goes_to_the_later_checkpoint_whatever_key_measured() {
        assert!(replaces_best(&point(0.96, Some(0.05)), Some((0.96, Some(0.001))), true));
        assert!(!replaces_best(
            &point(0.94, Some(0.001)),
            Some((0.96, Some(0.05))),
            true
        ));
    }
}
