//! What a training job is told: the model it trains, where its skill is anchored, the
//! settings of SAC-GMM and KEY, and the job config file (scene, skill, demos, training).
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::agent::SacGmmConfig;
use crate::env::{DemoRequest, ResetOptions};
use crate::error::{Error, Result};
use crate::nn::{EncoderConfig, KeypointConfig};
use crate::skill::{Components, SkillKind};

/// Which model the job trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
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
    pub const ALL: [Method; 3] = [Method::SacGmm, Method::KisGmm, Method::KeyGmm];

    pub fn name(self) -> &'static str {
        match self {
            Method::SacGmm => "sac-gmm",
            Method::KisGmm => "kis-gmm",
            Method::KeyGmm => "key-gmm",
        }
    }

    /// Where the skill is anchored when this method is evaluated as trained.
    pub fn grounding(self) -> Grounding {
        match self {
            Method::SacGmm => Grounding::GroundTruth,
            Method::KisGmm | Method::KeyGmm => Grounding::Key,
        }
    }
}

impl std::str::FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| Error::arg("method", format!("`{s}`: expected sac-gmm, kis-gmm or key-gmm")))
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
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

/// The most training episodes one job may ask for (ten million is months on this machine).
pub const MAX_TRAIN_EPISODES: usize = 10_000_000;

impl TrainConfig {
    /// Checks every setting; an error names its key (`eval_trials`, `sacgmm.sac.actor_lr`).
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &str, p: String| Err(Error::setting(key, p));
        if !(1..=MAX_TRAIN_EPISODES).contains(&self.episodes) {
            return bad(
                "episodes",
                format!("{}: must lie in 1..={MAX_TRAIN_EPISODES}", self.episodes),
            );
        }
        for (key, v) in [
            ("eval_every", self.eval_every),
            ("checkpoint_every", self.checkpoint_every),
        ] {
            if v == 0 {
                return bad(key, "0: must be positive".into());
            }
        }
        crate::agent::check_trials("eval_trials", self.eval_trials)?;
        if self.encoder_episodes > 100_000 {
            return bad("encoder_episodes", format!("{}: at most 100000", self.encoder_episodes));
        }
        let k = &self.key;
        if k.frame_capacity == 0 || k.frame_capacity > 1_000_000 {
            return bad(
                "key.frame_capacity",
                format!("{}: must lie in 1..=1000000", k.frame_capacity),
            );
        }
        if k.batch_size == 0 || k.batch_size > 4096 {
            return bad("key.batch_size", format!("{}: must lie in 1..=4096", k.batch_size));
        }
        if k.steps_per_episode > 10_000 {
            return bad(
                "key.steps_per_episode",
                format!("{}: at most 10000", k.steps_per_episode),
            );
        }
        if !(k.best_max_error_m > 0.0 && k.best_max_error_m.is_finite()) {
            return bad(
                "key.best_max_error_m",
                format!("{}: must be a positive distance", k.best_max_error_m),
            );
        }
        if !(0.0..=1.0).contains(&k.best_min_presence_accuracy) {
            return bad(
                "key.best_min_presence_accuracy",
                format!("{}: must lie in [0, 1]", k.best_min_presence_accuracy),
            );
        }
        let det = &k.detector;
        for (key, p) in [
            ("occlusion_prob", det.occlusion_prob),
            ("channel_shuffle_prob", det.channel_shuffle_prob),
            ("color_jitter", det.color_jitter),
            ("color_mix_prob", det.color_mix_prob),
            ("rgb_dropout_prob", det.rgb_dropout_prob),
            ("background_mix_prob", det.background_mix_prob),
            ("presence_threshold", det.presence_threshold),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return bad(&format!("key.detector.{key}"), format!("{p}: must lie in [0, 1]"));
            }
        }
        for (key, v) in [
            ("object_radius_m", det.object_radius_m),
            ("object_below_m", det.object_below_m),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(&format!("key.detector.{key}"), format!("{v}: must lie in [0, 1] m"));
            }
        }
        for (key, v) in [("key.detector.lr", det.lr), ("encoder.lr", self.encoder.lr)] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(key, format!("{v}: a learning rate must be positive and finite"));
            }
        }
        for (key, side) in [
            ("key.detector.image_size", det.image_size),
            ("encoder.image_size", self.encoder.image_size),
        ] {
            if !(8..=1024).contains(&side) {
                return bad(key, format!("{side}: must lie in 8..=1024 pixels"));
            }
        }
        if self.encoder.batch_size == 0 || self.encoder.batch_size > 4096 {
            return bad(
                "encoder.batch_size",
                format!("{}: must lie in 1..=4096", self.encoder.batch_size),
            );
        }
        self.sacgmm.validate().map_err(|e| e.under("sacgmm"))
    }

    pub(crate) fn uses_key(&self) -> bool {
        matches!(self.method, Method::KisGmm | Method::KeyGmm)
    }

    /// Whether SAC learns (KEY-GMM keeps the unrefined mixture).
    pub(crate) fn learns_sac(&self) -> bool {
        self.method != Method::KeyGmm
    }

    pub(crate) fn needs_frames(&self) -> bool {
        self.image_features || self.uses_key()
    }

    /// Episodes a new job rolls out before its first training episode (the encoder's).
    pub fn episodes_before_training(&self) -> usize {
        if self.needs_frames() { self.encoder_episodes } else { 0 }
    }
}

/// The demos a job records and the GMM fitted to them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoConfig {
    pub count: usize,
    pub seed: u64,
    /// Number of GMM components, `auto` or `auto:MIN-MAX`.
    pub components: String,
    #[serde(default)]
    pub fit_seed: u64,
    /// GMM fits tried, with EM seeds fit_seed, fit_seed + 1, ... With more than one, each is
    /// rolled out `select_trials` times in the job's scene, grounded at its ground truth (a
    /// source scene's, which the procedure may use), and the most successful is kept (ties:
    /// the one that explains the demos best, see [`select_fit`]). Measured: the fit from 10
    /// scripted drawer demos succeeds 27-57% of the time over EM seeds and component counts
    /// for one demo seed, 95% for another.
    #[serde(default = "one")]
    pub fit_candidates: usize,
    #[serde(default = "default_select_trials")]
    pub select_trials: usize,
    /// Standard deviation (per axis) of the demos' start positions around the skill's start.
    /// Evaluations start 0.03 m around it; demos spread wider teach the GMM to converge from
    /// a wider region than the one it is tested in.
    #[serde(default = "default_demo_start_noise")]
    pub start_noise_m: f64,
}

impl DemoConfig {
    /// The recording this config asks for (no camera frames: jobs record positions only).
    pub fn request(&self) -> DemoRequest {
        DemoRequest {
            count: self.count,
            seed: self.seed,
            start_noise_m: self.start_noise_m,
            images: false,
        }
    }
}

fn default_demo_start_noise() -> f64 {
    ResetOptions::default().start_noise_m
}

fn one() -> usize {
    1
}

fn default_select_trials() -> usize {
    30
}

/// A training job's config file: the scene, the skill, its demos and the training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobConfig {
    /// The scene the job trains in (a layout name).
    pub scene: String,
    pub skill: SkillKind,
    pub demos: DemoConfig,
    pub train: TrainConfig,
}

impl JobConfig {
    /// Loads and validates a job config; errors name the file and the field.
    pub fn load(path: &Path) -> Result<JobConfig> {
        let cfg: JobConfig = crate::data::load_toml(path)?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Checks the config as loading does; `path` names it in the errors.
    pub fn validate(&self, path: &Path) -> Result<()> {
        self.components()
            .map_err(|e| Error::invalid(path, "demos.components", e.to_string()))?;
        self.train.validate().map_err(|e| e.in_file(path, "train"))?;
        if self.demos.count == 0 {
            return Err(Error::invalid(path, "demos.count", "must be positive"));
        }
        if !(self.demos.start_noise_m.is_finite() && self.demos.start_noise_m >= 0.0) {
            return Err(Error::invalid(
                path,
                "demos.start_noise_m",
                format!("{}: must be a finite distance >= 0", self.demos.start_noise_m),
            ));
        }
        if self.demos.fit_candidates == 0 || (self.demos.fit_candidates > 1 && self.demos.select_trials == 0) {
            return Err(Error::invalid(
                path,
                "demos.fit_candidates",
                "must be positive, and select_trials too when more than one",
            ));
        }
        Ok(())
    }

    pub fn components(&self) -> Result<Components> {
        self.demos.components.parse()
    }

    /// Writes the config as TOML, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = toml::to_string_pretty(self).map_err(|e| Error::arg("job config", e.to_string()))?;
        crate::data::write_bytes_atomic(path, text.as_bytes())
    }
}
