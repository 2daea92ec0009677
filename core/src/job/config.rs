//! What a training job is told: the model it trains, where its skill is anchored, the
//! settings of SAC-GMM and KEY, and the job config file (scene, skill, demos, training).
use std::path::{Path, PathBuf};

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

/// The most KEY training steps per episode a config may ask for.
pub const MAX_KEY_STEPS_PER_EPISODE: usize = 10_000;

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
        if k.steps_per_episode > MAX_KEY_STEPS_PER_EPISODE {
            return bad(
                "key.steps_per_episode",
                format!("{}: at most {MAX_KEY_STEPS_PER_EPISODE}", k.steps_per_episode),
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
    /// The robot the job runs on instead of a simulated scene (with `scene = "robot"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<RobotJobConfig>,
}

/// The scene name of a job on the robot.
pub const ROBOT_SCENE: &str = "robot";

/// How success is told on the robot, where no scene knows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RobotSuccess {
    /// The operator's key (success, failure; in an evaluation also redo) ends each episode;
    /// none by its last step is a failure.
    Operator,
    /// The hand within `tolerance_m` of the reference point (a reach).
    Reach { tolerance_m: f64 },
}

/// A job on the robot: its connection and limits, the demos recorded on it, the reference
/// point its skill is grounded at, and how success is told. No camera is configured on the
/// robot yet, so the job trains SAC-GMM at the marked point (KEY needs the wrist RGB-D).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotJobConfig {
    /// The robot's TOML file (connection, safety limits, start); relative paths from the job
    /// config's folder.
    pub config: PathBuf,
    /// The dataset recorded on the robot (`kisgmm robot record`); its first `demos.count`
    /// demos are fitted.
    pub demos: PathBuf,
    /// The reference point in the robot's base frame (m); none: the point the dataset marks
    /// (touched while recording).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ref_point_in_world: Option<[f64; 3]>,
    pub success: RobotSuccess,
}

impl RobotJobConfig {
    /// The paths made absolute against `base` (the job config's folder), so that the copy
    /// saved in a run folder names the same files.
    fn resolved(mut self, base: &Path) -> RobotJobConfig {
        self.config = base.join(&self.config);
        self.demos = base.join(&self.demos);
        self
    }
}

impl RobotSuccess {
    /// Checks a reach's tolerance: a positive distance up to [`MAX_RESET_NOISE_M`].
    pub fn validate(&self) -> std::result::Result<(), String> {
        match *self {
            RobotSuccess::Operator => Ok(()),
            RobotSuccess::Reach { tolerance_m } => {
                if tolerance_m > 0.0 && tolerance_m <= crate::env::MAX_RESET_NOISE_M {
                    Ok(())
                } else {
                    Err(format!(
                        "{tolerance_m}: a reach tolerance must lie in (0, {}] m",
                        crate::env::MAX_RESET_NOISE_M
                    ))
                }
            }
        }
    }
}

impl JobConfig {
    /// Loads and validates a job config; errors name the file and the field. A robot's
    /// paths are taken from the config file's folder.
    pub fn load(path: &Path) -> Result<JobConfig> {
        let mut cfg: JobConfig = crate::data::load_toml(path)?;
        let base = path.parent().unwrap_or(Path::new(""));
        cfg.robot = cfg.robot.map(|r| r.resolved(base));
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Checks the config as loading does; `path` names it in the errors.
    pub fn validate(&self, path: &Path) -> Result<()> {
        self.validate_robot(path)?;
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

    /// A robot job's own rules: the scene says so, the method needs no camera, one GMM fit.
    fn validate_robot(&self, path: &Path) -> Result<()> {
        let Some(robot) = &self.robot else {
            if self.scene == ROBOT_SCENE {
                return Err(Error::invalid(
                    path,
                    "robot",
                    "scene robot needs a [robot] section: the robot's config, the demos recorded on it, how success is told",
                ));
            }
            return Ok(());
        };
        if self.scene != ROBOT_SCENE {
            return Err(Error::invalid(
                path,
                "scene",
                format!(
                    "`{}`: a job with a [robot] section runs on the robot; set scene = \"robot\"",
                    self.scene
                ),
            ));
        }
        if self.train.uses_key() {
            return Err(Error::invalid(
                path,
                "train.method",
                format!(
                    "{}: KEY needs the wrist RGB-D camera, and no camera is configured on the robot yet; train sac-gmm, grounded at the marked reference point",
                    self.train.method
                ),
            ));
        }
        if self.train.image_features {
            return Err(Error::invalid(
                path,
                "train.image_features",
                "image features need the wrist camera, and no camera is configured on the robot yet",
            ));
        }
        if self.demos.fit_candidates > 1 {
            return Err(Error::invalid(
                path,
                "demos.fit_candidates",
                "choosing among GMM fits rolls each out in a simulated scene; on the robot fit one (1)",
            ));
        }
        if let Some(p) = robot.ref_point_in_world {
            if !p.iter().all(|x| x.is_finite()) {
                return Err(Error::invalid(
                    path,
                    "robot.ref_point_in_world",
                    format!("{p:?} is not a point"),
                ));
            }
        }
        robot
            .success
            .validate()
            .map_err(|e| Error::invalid(path, "robot.success.tolerance_m", e))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn robot_config_text() -> String {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/robot-drawer.toml");
        std::fs::read_to_string(path).unwrap()
    }

    /// The error of loading `text` written as `configs/x.toml` in a temporary folder.
    fn load_text(text: &str) -> (tempfile::TempDir, Result<JobConfig>) {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("configs")).unwrap();
        let p = dir.path().join("configs/x.toml");
        std::fs::write(&p, text).unwrap();
        let r = JobConfig::load(&p);
        (dir, r)
    }

    #[test]
    fn a_robot_job_config_loads_with_its_paths_from_the_config_folder_and_its_saved_copy_names_the_same_files() {
        let (dir, cfg) = load_text(&robot_config_text());
        let cfg = cfg.unwrap();
        let robot = cfg.robot.clone().unwrap();
        assert_eq!(cfg.scene, ROBOT_SCENE);
        assert_eq!(robot.config, dir.path().join("configs/../robots/configs/panda.toml"));
        assert_eq!(robot.demos, dir.path().join("configs/../datasets/robot-drawer"));
        assert_eq!(robot.success, RobotSuccess::Operator);
        // The copy a run keeps, loaded from another folder, still names those files.
        let elsewhere = dir.path().join("runs/r");
        std::fs::create_dir_all(&elsewhere).unwrap();
        cfg.save(&elsewhere.join("config.toml")).unwrap();
        assert_eq!(JobConfig::load(&elsewhere.join("config.toml")).unwrap(), cfg);
    }

    #[test]
    fn a_robot_job_refuses_what_needs_a_camera_or_a_simulated_scene_naming_the_field() {
        let text = robot_config_text();
        let reach = text.replace(
            "success = { kind = \"operator\" }",
            "success = { kind = \"reach\", tolerance_m = 0.02 }",
        );
        let (_d, ok) = load_text(&reach);
        assert_eq!(
            ok.unwrap().robot.unwrap().success,
            RobotSuccess::Reach { tolerance_m: 0.02 }
        );
        let cases = [
            (
                text.replace("method = \"sac-gmm\"", "method = \"kis-gmm\""),
                "train.method",
                "camera",
            ),
            (
                text.replace("method = \"sac-gmm\"", "method = \"key-gmm\""),
                "train.method",
                "camera",
            ),
            (
                text.replace("image_features = false", "image_features = true"),
                "train.image_features",
                "camera",
            ),
            (
                text.replace("scene = \"robot\"", "scene = \"A\""),
                "scene",
                "runs on the robot",
            ),
            (
                text.replace("count = 10\n", "count = 10\nfit_candidates = 3\n"),
                "demos.fit_candidates",
                "fit one",
            ),
            (
                reach.replace("tolerance_m = 0.02", "tolerance_m = -1.0"),
                "robot.success.tolerance_m",
                "-1",
            ),
            (
                text.replace("success = { kind = \"operator\" }", "success = { kind = \"guess\" }"),
                "robot.success",
                "guess",
            ),
            (
                text.replace(
                    "# ref_point_in_world = [0.52, -0.08, 0.21]",
                    "ref_point_in_world = [0.5, nan, 0.2]",
                ),
                "robot.ref_point_in_world",
                "not a point",
            ),
            (
                text.split("[robot]").next().unwrap().to_string(),
                "robot",
                "needs a [robot] section",
            ),
        ];
        for (bad, key, says) in cases {
            let (_d, r) = load_text(&bad);
            let msg = r.expect_err(key).to_string();
            assert!(msg.contains(key) && msg.contains(says), "{key}: {msg}");
        }
    }
}
