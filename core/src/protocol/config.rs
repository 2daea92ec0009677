//! Experiment files (`experiments/*.toml`): the skills, seeds, scenes, displacement levels
//! and models of a protocol run, the target refinement's schedule and the `--quick` profile.
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::env::DisplacementLevel;
use crate::error::{Error, Result};
use crate::job::JobConfig;
use crate::skill::SkillKind;

/// The models an experiment compares (the paper's baselines and ours).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Model {
    /// The GMM at the source demos' reference point, no adaptation.
    Gmm,
    /// SAC-GMM trained in the source, given each scene's ground truth.
    SacGmmGt,
    /// SAC-GMM trained in the source, at the source demos' reference point.
    SacGmm,
    /// The GMM with a KEY detector trained in the source on its rollouts, no SAC.
    KeyGmm,
    /// KIS-GMM trained in the source, grounded at KEY in each scene.
    KisGmmZeroShot,
    /// KIS-GMM refined in each target scene from sparse success with KEY pseudo-labels.
    KisGmmRefined,
    /// The whole source procedure run in the scene itself, with its ground truth.
    Scratch,
}

impl std::fmt::Display for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Model {
    pub const ALL: [Model; 7] = [
        Model::Gmm,
        Model::SacGmmGt,
        Model::SacGmm,
        Model::KeyGmm,
        Model::KisGmmZeroShot,
        Model::KisGmmRefined,
        Model::Scratch,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Model::Gmm => "gmm",
            Model::SacGmmGt => "sac-gmm-gt",
            Model::SacGmm => "sac-gmm",
            Model::KeyGmm => "key-gmm",
            Model::KisGmmZeroShot => "kis-gmm-zero-shot",
            Model::KisGmmRefined => "kis-gmm-refined",
            Model::Scratch => "scratch",
        }
    }

    /// The model of this name (`kis-gmm-zero-shot`).
    pub fn from_name(name: &str) -> Option<Model> {
        Model::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The row label in tables.
    pub fn label(self) -> &'static str {
        match self {
            Model::Gmm => "GMM",
            Model::SacGmmGt => "SAC-GMM (ground truth)",
            Model::SacGmm => "SAC-GMM (source reference point)",
            Model::KeyGmm => "KEY-GMM",
            Model::KisGmmZeroShot => "KIS-GMM zero-shot",
            Model::KisGmmRefined => "KIS-GMM refined",
            Model::Scratch => "From scratch",
        }
    }
}

/// Refinement in each target scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TargetRefineConfig {
    pub episodes: usize,
    pub eval_every: usize,
    pub eval_trials: usize,
    pub checkpoint_every: usize,
}

impl Default for TargetRefineConfig {
    fn default() -> Self {
        TargetRefineConfig {
            episodes: 200,
            eval_every: 50,
            eval_trials: 50,
            checkpoint_every: 50,
        }
    }
}

/// What `--quick` changes: a smoke run of the same protocol.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QuickProfile {
    pub seeds: Vec<u64>,
    /// Skills kept (all if empty).
    pub skills: Vec<SkillKind>,
    pub trials: usize,
    pub demos: usize,
    pub source_episodes: usize,
    pub encoder_episodes: usize,
    pub encoder_train_steps: usize,
    pub eval_every: usize,
    pub eval_trials: usize,
    pub target_episodes: usize,
}

impl Default for QuickProfile {
    fn default() -> Self {
        QuickProfile {
            seeds: vec![0],
            skills: Vec::new(),
            trials: 10,
            demos: 10,
            source_episodes: 12,
            encoder_episodes: 3,
            encoder_train_steps: 40,
            eval_every: 6,
            eval_trials: 5,
            target_episodes: 6,
        }
    }
}

/// An experiment file (`experiments/*.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub skills: Vec<SkillKind>,
    pub seeds: Vec<u64>,
    /// Evaluation trials per cell.
    pub trials: usize,
    /// Cells evaluate on seeds eval_seed, eval_seed + 1, ... (the same for every model).
    #[serde(default = "default_eval_seed")]
    pub eval_seed: u64,
    pub source_scene: String,
    /// The scenes evaluated (table columns).
    pub scenes: Vec<String>,
    /// Desk displacement levels evaluated in every scene: none, easy, medium, hard.
    #[serde(default = "default_displacements")]
    pub displacements: Vec<DisplacementLevel>,
    pub models: Vec<Model>,
    /// The source job config of each skill: `<source_configs>/<skill>.toml`, relative to
    /// the experiment file.
    #[serde(default = "default_source_configs")]
    pub source_configs: PathBuf,
    #[serde(default)]
    pub target: TargetRefineConfig,
    /// Also draw the refine-vs-scratch curves (Figure 2) for these scenes.
    #[serde(default)]
    pub curves: Vec<String>,
    #[serde(default)]
    pub quick: QuickProfile,
}

fn default_eval_seed() -> u64 {
    2_000_000
}

fn default_displacements() -> Vec<DisplacementLevel> {
    vec![DisplacementLevel::None]
}

fn default_source_configs() -> PathBuf {
    PathBuf::from("../configs")
}

impl ExperimentConfig {
    /// Loads and validates an experiment file; source configs resolve against its folder.
    pub fn load(path: &Path) -> Result<ExperimentConfig> {
        let mut cfg: ExperimentConfig = crate::data::load_toml(path)?;
        if cfg.source_configs.is_relative() {
            cfg.source_configs = path.parent().unwrap_or(Path::new(".")).join(&cfg.source_configs);
        }
        cfg.validate(path)?;
        Ok(cfg)
    }

    fn validate(&self, path: &Path) -> Result<()> {
        let bad = |field: &str, problem: &str| Err(Error::invalid(path, field, problem));
        if self.skills.is_empty() {
            return bad("skills", "names no skill");
        }
        if self.seeds.is_empty() {
            return bad("seeds", "names no seed");
        }
        if self.trials == 0 {
            return bad("trials", "must be positive");
        }
        if self.scenes.is_empty() {
            return bad("scenes", "names no scene");
        }
        if self.models.is_empty() {
            return bad("models", "names no model");
        }
        for &skill in &self.skills {
            let p = self.source_config_path(skill);
            JobConfig::load(&p).map_err(|e| Error::invalid(path, "source_configs", e.to_string()))?;
        }
        if self.target.episodes == 0 || self.target.eval_every == 0 || self.target.eval_trials == 0 {
            return bad("target", "episodes, eval_every and eval_trials must be positive");
        }
        Ok(())
    }

    /// The source job config of `skill`: `<source_configs>/<skill>.toml`.
    pub fn source_config_path(&self, skill: SkillKind) -> PathBuf {
        self.source_configs.join(format!("{skill}.toml"))
    }

    /// The experiment as `--quick` runs it.
    pub fn quick(&self) -> ExperimentConfig {
        let q = &self.quick;
        let mut c = self.clone();
        c.name = format!("{}-quick", self.name);
        c.seeds = q.seeds.clone();
        if !q.skills.is_empty() {
            c.skills.retain(|s| q.skills.contains(s));
        }
        c.trials = q.trials;
        c.target.episodes = q.target_episodes;
        c.target.eval_every = q.eval_every;
        c.target.eval_trials = q.eval_trials;
        c
    }
}
