//! The paper's evaluation protocol as a library job. An experiment file names skills, seeds,
//! scenes, desk-displacement levels and models; the runner prepares every skill, trains and
//! refines the jobs the models need, evaluates every cell, and writes `table.md`,
//! `table.csv`, the refine-vs-scratch curves and a manifest. Every product is kept on disk
//! (skills, checkpoints, one JSON file per cell), so a second run skips what is done and an
//! interrupted one resumes. A front end (the CLI now, the GUI and TUI next) drives it and
//! listens to its events; scenes come from a [`Workbench`].
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::dataset::DemoDataset;
use crate::env::{Displacement, Env, GripperCommand, ResetOptions, TargetEnv};
use crate::error::{Error, Result};
use crate::gmm::{Components, EmConfig};
use crate::plot::{Series, write_chart};
use crate::policy::{RefPointSource, SkillPolicy, evaluate};
use crate::skill::{Skill, SkillFitConfig};
use crate::train::{CurvePoint, Grounding, Method, TrainConfig, TrainEvent, TrainJob};

/// What the protocol needs from a world of scenes (the simulation, or a lab).
pub trait Workbench: Sync {
    /// A fresh env for `skill` in `scene` (a layout name).
    fn env(&self, scene: &str, skill: &str) -> Result<Box<dyn Env>>;
    /// Tops the demo dataset in `dir` up to `demos.count` scripted demos recorded in `scene`,
    /// episode seeds counting from `demos.seed`, each starting `demos.start_noise_m` (standard
    /// deviation per axis) around the skill's start.
    fn record_demos(&self, scene: &str, skill: &str, demos: &DemoConfig, dir: &Path) -> Result<()>;
    /// The gripper command the skill runs with.
    fn gripper(&self, skill: &str) -> Result<GripperCommand>;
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

fn default_demo_start_noise() -> f64 {
    ResetOptions::default().start_noise_m
}

fn one() -> usize {
    1
}

fn default_select_trials() -> usize {
    30
}

/// Seeds of the rollouts that choose among GMM fits (apart from every evaluation's).
pub const FIT_SELECTION_SEED: u64 = 3_000_000;

/// What [`prepare_skill`] spent in its scene, beside the skill in `skill-preparation.json`:
/// the demos recorded and the rollouts that chose among GMM fits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkillPreparation {
    pub episodes: usize,
    pub wall_secs: f64,
}

const SKILL_PREPARATION: &str = "skill-preparation.json";

impl SkillPreparation {
    /// The record in a job folder (None where the skill was prepared before such records).
    pub fn load(dir: &Path) -> Result<Option<SkillPreparation>> {
        let path = dir.join(SKILL_PREPARATION);
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| Error::invalid(&path, "skill preparation", e.to_string()))
    }
}

/// One GMM fit tried by [`prepare_skill`], and its success in the selection rollouts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitCandidate {
    pub fit_seed: u64,
    pub success_rate: f64,
    /// The fit's log-likelihood of the demos (nats, summed over samples); absent in
    /// selections written before it was recorded.
    #[serde(default)]
    pub log_likelihood: Option<f64>,
}

/// Fits whose log-likelihoods of the demos differ by less than this (nats, over the whole
/// dataset) count as the same fit: EM seeds that reach the same optimum differ by hundredths
/// of a nat (measured on table 1's drawer and door fits: 0.006-0.02).
pub const LOG_LIKELIHOOD_TIE_NATS: f64 = 1.0;

/// The fit [`prepare_skill`] keeps: the most successful in the selection rollouts; among
/// equally successful ones the one that explains the demos best, by more than
/// [`LOG_LIKELIHOOD_TIE_NATS`] (else the first). Undisplaced rollouts at the ground truth
/// cannot tell apart fits that all succeed, but their fields differ off the demonstrated
/// path. Measured on table 1's door, demo seed 1000: fits 7, 14, 16 and 18 all scored 100% in
/// the 30 selection rollouts; their log-likelihoods are 10811 / 10864 / 10671 / 10811 and at
/// the ground truth with the desk displaced hard they succeed 70 / 98 / 14 / 68% (50 trials);
/// the first of them, kept before, scored 41% in table 2's KIS-GMM cell.
pub fn select_fit(candidates: &[FitCandidate]) -> Option<usize> {
    let ll = |c: &FitCandidate| c.log_likelihood.unwrap_or(f64::NEG_INFINITY);
    let mut best: Option<usize> = None;
    for (i, c) in candidates.iter().enumerate() {
        let better = match best {
            None => true,
            Some(b) => {
                let b = &candidates[b];
                c.success_rate > b.success_rate
                    || (c.success_rate == b.success_rate && ll(c) > ll(b) + LOG_LIKELIHOOD_TIE_NATS)
            }
        };
        if better {
            best = Some(i);
        }
    }
    best
}

/// A training job's config file: the scene, the skill, its demos and the training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobConfig {
    /// The scene the job trains in (a layout name).
    pub scene: String,
    /// drawer, button or door.
    pub skill: String,
    pub demos: DemoConfig,
    pub train: TrainConfig,
}

impl JobConfig {
    /// Loads and validates a job config; errors name the file and the field.
    pub fn load(path: &Path) -> Result<JobConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let cfg: JobConfig = toml::from_str(&text).map_err(|e| Error::invalid(path, toml_field(&e), e.message()))?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    fn validate(&self, path: &Path) -> Result<()> {
        self.components()
            .map_err(|e| Error::invalid(path, "demos.components", e.to_string()))?;
        self.train
            .validate()
            .map_err(|e| Error::invalid(path, "train", e.to_string()))?;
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
        crate::fsio::write_bytes_atomic(path, text.as_bytes())
    }
}

/// The TOML key a parse error points at, where toml says.
fn toml_field(e: &toml::de::Error) -> String {
    e.span()
        .map_or_else(|| "(file)".into(), |s| format!("bytes {}..{}", s.start, s.end))
}

/// Records the job's demos into `dir/demos` (topping up an interrupted recording) and fits
/// the skill into `dir/skill.json`, once. With `demos.fit_candidates` > 1 the fits are rolled
/// out in the job's scene and the best is kept; `dir/skill-selection.json` lists them.
pub fn prepare_skill(bench: &dyn Workbench, cfg: &JobConfig, dir: &Path) -> Result<Skill> {
    let skill_path = dir.join("skill.json");
    if skill_path.exists() {
        return Skill::load(&skill_path);
    }
    let started = std::time::Instant::now();
    let demos = dir.join("demos");
    bench.record_demos(&cfg.scene, &cfg.skill, &cfg.demos, &demos)?;
    let data = DemoDataset::load(&demos)?;
    let components = cfg.components()?;
    let fit = |i: u64| -> Result<Skill> {
        let fit = SkillFitConfig {
            components,
            em: EmConfig {
                seed: cfg.demos.fit_seed + i,
                ..EmConfig::default()
            },
        };
        Ok(Skill::fit(&data.info.skill, &data.demos, data.info.control_hz, &fit)?.0)
    };
    let n = cfg.demos.fit_candidates.max(1) as u64;
    let skill = if n == 1 {
        fit(0)?
    } else {
        let mut env = bench.env(&cfg.scene, &cfg.skill)?;
        let gripper = bench.gripper(&cfg.skill)?;
        let mut fits = Vec::new();
        let mut tried = Vec::new();
        for i in 0..n {
            let skill = fit(i)?;
            let mut policy = SkillPolicy::new(skill.clone(), RefPointSource::GroundTruth, gripper);
            let rate = evaluate(
                &mut env,
                &mut policy,
                cfg.demos.select_trials,
                FIT_SELECTION_SEED,
                &ResetOptions::default(),
                &mut |_| {},
            )?
            .success_rate;
            tried.push(FitCandidate {
                fit_seed: cfg.demos.fit_seed + i,
                success_rate: rate,
                log_likelihood: Some(skill.stats().log_likelihood),
            });
            fits.push(skill);
        }
        crate::fsio::write_json_atomic(&dir.join("skill-selection.json"), "fit selection", &tried)?;
        select_fit(&tried)
            .map(|i| fits.swap_remove(i))
            .ok_or_else(|| Error::arg("demos.fit_candidates", "no fit was made"))?
    };
    let selection_rollouts = if n > 1 { n as usize * cfg.demos.select_trials } else { 0 };
    let spent = SkillPreparation {
        episodes: data.demos.len() + selection_rollouts,
        wall_secs: started.elapsed().as_secs_f64(),
    };
    crate::fsio::write_json_atomic(&dir.join(SKILL_PREPARATION), "skill preparation", &spent)?;
    skill.save(&skill_path)?;
    Ok(skill)
}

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
    pub skills: Vec<String>,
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
    pub skills: Vec<String>,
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
    pub displacements: Vec<String>,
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

fn default_displacements() -> Vec<String> {
    vec!["none".into()]
}

fn default_source_configs() -> PathBuf {
    PathBuf::from("../configs")
}

impl ExperimentConfig {
    /// Loads and validates an experiment file; source configs resolve against its folder.
    pub fn load(path: &Path) -> Result<ExperimentConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut cfg: ExperimentConfig =
            toml::from_str(&text).map_err(|e| Error::invalid(path, toml_field(&e), e.message()))?;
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
        for d in &self.displacements {
            Displacement::from_level(d).map_err(|e| Error::invalid(path, "displacements", e.to_string()))?;
        }
        for skill in &self.skills {
            let p = self.source_config_path(skill);
            JobConfig::load(&p).map_err(|e| Error::invalid(path, "source_configs", e.to_string()))?;
        }
        if self.target.episodes == 0 || self.target.eval_every == 0 || self.target.eval_trials == 0 {
            return bad("target", "episodes, eval_every and eval_trials must be positive");
        }
        Ok(())
    }

    fn source_config_path(&self, skill: &str) -> PathBuf {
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

/// One evaluated cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    pub skill: String,
    pub seed: u64,
    pub model: Model,
    pub scene: String,
    pub displacement: String,
    pub trials: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
    /// KEY's mean 3-D error on the frames with the point in view (measured against the
    /// ground truth the target env withheld from the agent).
    pub key_error_m: Option<f64>,
    pub key_presence_accuracy: Option<f64>,
    /// The error of the running average that grounded the skill.
    #[serde(default)]
    pub key_anchor_error_m: Option<f64>,
    pub eval_secs: f64,
}

/// Progress of a protocol run.
#[derive(Clone, Debug, PartialEq)]
pub enum ProtocolEvent {
    /// Stage `index` of `total` starts (a skill fit, a training job, a cell).
    Stage {
        index: usize,
        total: usize,
        what: String,
    },
    /// Stage `index` finished after `secs` seconds.
    StageFinished {
        index: usize,
        total: usize,
        what: String,
        secs: f64,
    },
    /// The stage was already done on disk.
    Skipped {
        index: usize,
        total: usize,
        what: String,
    },
    /// Inside a training job.
    Train {
        what: String,
        event: TrainEvent,
    },
    Cell(CellResult),
    Finished {
        out: PathBuf,
        secs: f64,
    },
}

/// The jobs a protocol trains, per skill and seed.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum JobKind {
    /// Demos and the GMM fit in the source scene.
    Skill,
    /// A source-scene training job.
    Source(Method),
    /// KIS-GMM refinement in a target scene.
    Refine(String),
    /// The whole source procedure in this scene.
    Scratch(String),
}

/// One step of the plan.
#[derive(Clone, Debug, PartialEq)]
enum Stage {
    Job {
        skill: String,
        seed: u64,
        kind: JobKind,
    },
    Cell {
        skill: String,
        seed: u64,
        model: Model,
        scene: String,
        displacement: String,
    },
}

impl Stage {
    /// The skill and seed whose chain of stages this one belongs to.
    fn chain(&self) -> (&str, u64) {
        match self {
            Stage::Job { skill, seed, .. } | Stage::Cell { skill, seed, .. } => (skill, *seed),
        }
    }
}

/// Where a stage of a run stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum StageState {
    Waiting,
    Running,
    Done,
    Failed,
}

/// Claims the next stage whose prerequisites are done (the lowest `priority`, then plan
/// order), waiting while only running stages could unblock one. None once every stage is
/// claimed, or a stage failed (the others then stop at their next claim).
fn next_stage(
    board: &std::sync::Mutex<Vec<StageState>>,
    changed: &std::sync::Condvar,
    needs: &[Vec<usize>],
    priority: impl Fn(usize) -> u8,
) -> Option<usize> {
    let mut b = board.lock().unwrap_or_else(|e| e.into_inner());
    loop {
        if b.contains(&StageState::Failed) {
            return None;
        }
        let ready = (0..b.len())
            .filter(|&i| b[i] == StageState::Waiting && needs[i].iter().all(|&n| b[n] == StageState::Done))
            .min_by_key(|&i| (priority(i), i));
        if let Some(i) = ready {
            b[i] = StageState::Running;
            return Some(i);
        }
        if !b.contains(&StageState::Waiting) || !b.contains(&StageState::Running) {
            return None;
        }
        b = changed.wait(b).unwrap_or_else(|e| e.into_inner());
    }
}

/// Timings and facts of a run, beside its results.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Manifest {
    pub experiment: String,
    pub quick: bool,
    /// The checkout's commit when the run started (`-dirty` with changes), and the commit the
    /// binary was built from: where they differ, the binary ran older or newer code.
    pub git_commit: String,
    #[serde(default)]
    pub binary_commit: String,
    pub machine: String,
    pub seeds: Vec<u64>,
    pub eval_seed: u64,
    /// Wall seconds of every stage run (not of skipped ones), by stage name.
    pub stage_secs: BTreeMap<String, f64>,
    /// Wall seconds of the last run, and summed over runs.
    pub last_run_secs: f64,
    pub total_secs: f64,
    pub runs: usize,
}

/// The protocol runner over one results folder.
pub struct Protocol<'a> {
    cfg: ExperimentConfig,
    quick: bool,
    bench: &'a dyn Workbench,
    out: PathBuf,
    /// Where skills and training jobs live (default `<out>/work`); experiments that need the
    /// same jobs (table 1 and table 2) can share one.
    work: PathBuf,
    /// Chains of stages (one per skill and seed) run at once.
    workers: usize,
    /// The caller's description of the machine and the code, for the manifest.
    pub git_commit: String,
    pub binary_commit: String,
    pub machine: String,
}

impl<'a> Protocol<'a> {
    /// A run of `cfg` (as `--quick` changes it, with `quick`) writing under `out`.
    pub fn new(cfg: ExperimentConfig, quick: bool, bench: &'a dyn Workbench, out: &Path) -> Protocol<'a> {
        let cfg = if quick { cfg.quick() } else { cfg };
        Protocol {
            cfg,
            quick,
            bench,
            out: out.to_path_buf(),
            work: out.join("work"),
            workers: 1,
            git_commit: String::new(),
            binary_commit: String::new(),
            machine: String::new(),
        }
    }

    pub fn config(&self) -> &ExperimentConfig {
        &self.cfg
    }

    /// Keeps skills and training jobs under `work` instead of `<out>/work`.
    pub fn with_work_dir(mut self, work: &Path) -> Self {
        self.work = work.to_path_buf();
        self
    }

    /// Runs up to `workers` stages at once, each as soon as the stages it needs are done (the
    /// source jobs of one skill side by side, say). Callers running more than one may want libtorch held
    /// to one thread per operation (`tch::set_num_threads(1)`) so that the workers do not
    /// oversubscribe the cores.
    pub fn with_workers(mut self, workers: usize) -> Self {
        self.workers = workers.max(1);
        self
    }

    fn work_dir(&self, skill: &str, seed: u64) -> PathBuf {
        self.work.join(skill).join(format!("seed-{seed}"))
    }

    fn job_dir(&self, skill: &str, seed: u64, kind: &JobKind) -> PathBuf {
        let w = self.work_dir(skill, seed);
        match kind {
            JobKind::Skill => w.join("skill"),
            JobKind::Source(m) => w.join(match m {
                Method::SacGmm => "sac-gmm",
                Method::KisGmm => "kis-gmm",
                Method::KeyGmm => "key-gmm",
            }),
            JobKind::Refine(scene) => w.join(format!("refine-{scene}")),
            JobKind::Scratch(scene) => w.join(format!("scratch-{scene}")),
        }
    }

    fn cell_path(&self, skill: &str, seed: u64, model: Model, scene: &str, displacement: &str) -> PathBuf {
        self.out
            .join("cells")
            .join(skill)
            .join(format!("seed-{seed}"))
            .join(model.name())
            .join(format!("{scene}-{displacement}.json"))
    }

    /// The source job of a model, if it has one: which method trains it.
    fn source_method(model: Model) -> Option<Method> {
        match model {
            Model::SacGmm | Model::SacGmmGt => Some(Method::SacGmm),
            Model::KisGmmZeroShot | Model::KisGmmRefined | Model::Scratch => Some(Method::KisGmm),
            Model::KeyGmm => Some(Method::KeyGmm),
            Model::Gmm => None,
        }
    }

    /// The job whose checkpoint a cell evaluates (None: the GMM alone).
    fn cell_job(&self, model: Model, scene: &str) -> Option<JobKind> {
        let source = scene == self.cfg.source_scene;
        match model {
            Model::Gmm => None,
            Model::KisGmmRefined if !source => Some(JobKind::Refine(scene.into())),
            Model::Scratch if !source => Some(JobKind::Scratch(scene.into())),
            m => Self::source_method(m).map(JobKind::Source),
        }
    }

    /// Every stage in order: per skill and seed, the skill, the jobs, then the cells.
    fn plan(&self) -> Vec<Stage> {
        let mut stages = Vec::new();
        for skill in &self.cfg.skills {
            for &seed in &self.cfg.seeds {
                let mut jobs = vec![JobKind::Skill];
                let mut need = |k: JobKind| {
                    if !jobs.contains(&k) {
                        jobs.push(k);
                    }
                };
                for &m in &self.cfg.models {
                    for scene in &self.cfg.scenes {
                        if let Some(k) = self.cell_job(m, scene) {
                            if let JobKind::Refine(_) = k {
                                need(JobKind::Source(Method::KisGmm));
                            }
                            need(k);
                        }
                    }
                }
                for scene in &self.cfg.curves {
                    if scene != &self.cfg.source_scene {
                        need(JobKind::Source(Method::KisGmm));
                        need(JobKind::Refine(scene.clone()));
                        need(JobKind::Scratch(scene.clone()));
                    }
                }
                jobs.sort();
                stages.extend(jobs.into_iter().map(|kind| Stage::Job {
                    skill: skill.clone(),
                    seed,
                    kind,
                }));
                for &model in &self.cfg.models {
                    for scene in &self.cfg.scenes {
                        for d in &self.cfg.displacements {
                            stages.push(Stage::Cell {
                                skill: skill.clone(),
                                seed,
                                model,
                                scene: scene.clone(),
                                displacement: d.clone(),
                            });
                        }
                    }
                }
            }
        }
        stages
    }

    /// For each stage, the stages that must finish first: a skill's jobs need its GMM,
    /// a refinement the source KIS-GMM job it starts from, a cell the job it evaluates.
    fn prerequisites(&self, stages: &[Stage]) -> Vec<Vec<usize>> {
        let find = |skill: &str, seed: u64, kind: JobKind| {
            let job = Stage::Job {
                skill: skill.into(),
                seed,
                kind,
            };
            stages.iter().position(|s| *s == job)
        };
        stages
            .iter()
            .map(|stage| {
                let (skill, seed) = stage.chain();
                let mut needs = Vec::new();
                match stage {
                    Stage::Job {
                        kind: JobKind::Skill, ..
                    } => {}
                    Stage::Job { kind, .. } => {
                        needs.extend(find(skill, seed, JobKind::Skill));
                        if let JobKind::Refine(_) = kind {
                            needs.extend(find(skill, seed, JobKind::Source(Method::KisGmm)));
                        }
                    }
                    Stage::Cell { model, scene, .. } => {
                        needs.extend(find(skill, seed, JobKind::Skill));
                        if let Some(k) = self.cell_job(*model, scene) {
                            needs.extend(find(skill, seed, k));
                        }
                    }
                }
                needs
            })
            .collect()
    }

    /// Which ready stage a free worker takes first: the GMMs, then the source KIS-GMM jobs
    /// (each unblocks its refinements), the target jobs, the other source jobs, the cells.
    /// The long jobs start early, so the run does not end on one of them running alone.
    fn priority(stage: &Stage) -> u8 {
        match stage {
            Stage::Job {
                kind: JobKind::Skill, ..
            } => 0,
            Stage::Job {
                kind: JobKind::Source(Method::KisGmm),
                ..
            } => 1,
            Stage::Job {
                kind: JobKind::Refine(_) | JobKind::Scratch(_),
                ..
            } => 2,
            Stage::Job { .. } => 3,
            Stage::Cell { .. } => 4,
        }
    }

    fn stage_name(s: &Stage) -> String {
        match s {
            Stage::Job { skill, seed, kind } => {
                let k = match kind {
                    JobKind::Skill => "skill".to_string(),
                    JobKind::Source(m) => format!("train {}", method_name(*m)),
                    JobKind::Refine(scene) => format!("refine in {scene}"),
                    JobKind::Scratch(scene) => format!("scratch in {scene}"),
                };
                format!("{skill} seed {seed}: {k}")
            }
            Stage::Cell {
                skill,
                seed,
                model,
                scene,
                displacement,
            } => format!("{skill} seed {seed}: eval {} in {scene} ({displacement})", model.name()),
        }
    }

    /// The source job config of a skill for one seed (as `--quick` shortens it).
    fn source_job_config(&self, skill: &str, seed: u64, method: Method, scene: &str) -> Result<JobConfig> {
        let mut cfg = JobConfig::load(&self.cfg.source_config_path(skill))?;
        cfg.scene = scene.to_string();
        cfg.demos.seed += 1000 * seed;
        cfg.train.seed = seed;
        cfg.train.method = method;
        if method == Method::KeyGmm {
            // Nothing to refine: image features would only cost time.
            cfg.train.image_features = false;
        }
        if self.quick {
            let q = &self.cfg.quick;
            cfg.demos.count = cfg.demos.count.min(q.demos);
            cfg.train.episodes = q.source_episodes;
            cfg.train.eval_every = q.eval_every;
            cfg.train.eval_trials = q.eval_trials;
            cfg.train.encoder_episodes = q.encoder_episodes;
            cfg.train.encoder.train_steps = q.encoder_train_steps;
            cfg.train.checkpoint_every = q.eval_every;
        }
        Ok(cfg)
    }

    fn skill(&self, skill: &str, seed: u64) -> Result<Skill> {
        let cfg = self.source_job_config(skill, seed, Method::KisGmm, &self.cfg.source_scene)?;
        let dir = self.job_dir(skill, seed, &JobKind::Skill);
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        cfg.save(&dir.join("config.toml"))?;
        prepare_skill(self.bench, &cfg, &dir)
    }

    /// Whether a job's folder says it finished.
    fn job_done(dir: &Path, episodes: usize) -> Result<bool> {
        let root = dir.join(crate::train::CHECKPOINTS);
        Ok(crate::checkpoint::read_pointer(&root, "latest")?.is_some_and(|p| p.episode >= episodes))
    }

    /// Builds (resuming) the job of `kind`, ready to run or evaluate.
    /// The config of a training job (None for the skill stage): the source config, in the
    /// job's scene, with the target's schedule for a refinement.
    fn job_config(&self, skill: &str, seed: u64, kind: &JobKind) -> Result<Option<JobConfig>> {
        Ok(Some(match kind {
            JobKind::Skill => return Ok(None),
            JobKind::Source(m) => self.source_job_config(skill, seed, *m, &self.cfg.source_scene)?,
            // Learning from scratch keeps the source's schedule but is evaluated like a
            // refinement, so the two curves share their points.
            JobKind::Scratch(scene) => {
                let mut cfg = self.source_job_config(skill, seed, Method::KisGmm, scene)?;
                self.target_cadence(&mut cfg);
                cfg
            }
            JobKind::Refine(scene) => {
                let mut cfg = self.source_job_config(skill, seed, Method::KisGmm, scene)?;
                cfg.train.episodes = self.cfg.target.episodes;
                self.target_cadence(&mut cfg);
                cfg
            }
        }))
    }

    /// The target scene's evaluations and checkpoints (`[target]`, as `--quick` shortens it).
    fn target_cadence(&self, cfg: &mut JobConfig) {
        let t = &self.cfg.target;
        cfg.train.eval_every = t.eval_every;
        cfg.train.eval_trials = t.eval_trials;
        cfg.train.checkpoint_every = t.checkpoint_every.min(t.eval_every).max(1);
    }

    /// Builds (resuming) the job of `kind`, ready to run or evaluate.
    fn open_job(&self, skill: &str, seed: u64, kind: &JobKind) -> Result<(TrainJob, JobConfig)> {
        let cfg = self
            .job_config(skill, seed, kind)?
            .ok_or_else(|| Error::arg("protocol", "the skill stage has no training job"))?;
        let dir = self.job_dir(skill, seed, kind);
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        cfg.save(&dir.join("config.toml"))?;
        let gripper = self.bench.gripper(skill)?;
        let job = match kind {
            JobKind::Refine(_) => {
                let source_budget = self
                    .source_job_config(skill, seed, Method::KisGmm, &self.cfg.source_scene)?
                    .train
                    .episodes;
                let source_dir = self.job_dir(skill, seed, &JobKind::Source(Method::KisGmm));
                let source = best_checkpoint_within(&source_dir, source_budget)?;
                TrainJob::target(cfg.train.clone(), self.skill(skill, seed)?, gripper, &source, &dir)?
            }
            // Learning from scratch records and fits its own demos in its scene.
            JobKind::Scratch(_) => {
                TrainJob::resume(cfg.train.clone(), prepare_skill(self.bench, &cfg, &dir)?, gripper, &dir)?
            }
            _ => TrainJob::resume(cfg.train.clone(), self.skill(skill, seed)?, gripper, &dir)?,
        };
        Ok((job, cfg))
    }

    fn run_job(&self, skill: &str, seed: u64, kind: &JobKind, on_event: &mut dyn FnMut(&ProtocolEvent)) -> Result<()> {
        if *kind == JobKind::Skill {
            self.skill(skill, seed)?;
            return Ok(());
        }
        let (mut job, cfg) = self.open_job(skill, seed, kind)?;
        let mut env = self.bench.env(&cfg.scene, skill)?;
        let what = Self::stage_name(&Stage::Job {
            skill: skill.into(),
            seed,
            kind: kind.clone(),
        });
        let mut forward = |e: &TrainEvent| {
            on_event(&ProtocolEvent::Train {
                what: what.clone(),
                event: e.clone(),
            })
        };
        if let JobKind::Refine(_) = kind {
            // The target scene: no ground truth reaches the job; the probe only measures KEY.
            let (mut target, probe) = TargetEnv::new(env);
            job.set_ground_truth_probe(Some(probe));
            job.run(&mut target, None, &mut forward)?;
        } else {
            job.run(&mut env, None, &mut forward)?;
        }
        keep_best_within(&self.job_dir(skill, seed, kind), cfg.train.episodes)
    }

    fn eval_cell(&self, skill: &str, seed: u64, model: Model, scene: &str, displacement: &str) -> Result<CellResult> {
        let started = std::time::Instant::now();
        let options = ResetOptions {
            displacement: Displacement::from_level(displacement)?,
            ..ResetOptions::default()
        };
        let trials = self.cfg.trials;
        let env = self.bench.env(scene, skill)?;
        let (mut target, probe) = TargetEnv::new(env);
        let (rate, ci, key_error_m, key_presence_accuracy, key_anchor_error_m) = match self.cell_job(model, scene) {
            None => {
                let s = self.skill(skill, seed)?;
                let mut policy = SkillPolicy::new(s, RefPointSource::Demo, self.bench.gripper(skill)?);
                let r = evaluate(
                    &mut target,
                    &mut policy,
                    trials,
                    self.cfg.eval_seed,
                    &options,
                    &mut |_| {},
                )?;
                (r.success_rate, r.ci95, None, None, None)
            }
            Some(kind) => {
                let (mut job, cfg) = self.open_job(skill, seed, &kind)?;
                let dir = self.job_dir(skill, seed, &kind);
                job.load_checkpoint(&best_checkpoint_within(&dir, cfg.train.episodes)?)?;
                let s = if model == Model::SacGmmGt {
                    // The baseline that is given the ground truth: the plain env.
                    let mut env = self.bench.env(scene, skill)?;
                    job.evaluate_grounded(&mut env, trials, self.cfg.eval_seed, &options, Grounding::GroundTruth)?
                } else {
                    let grounding = if model == Model::SacGmm {
                        Grounding::Demo
                    } else {
                        Grounding::Key
                    };
                    job.set_ground_truth_probe(Some(probe));
                    job.evaluate_grounded(&mut target, trials, self.cfg.eval_seed, &options, grounding)?
                };
                (
                    s.success_rate,
                    s.ci95,
                    s.key_error_m,
                    s.key_presence_accuracy,
                    s.key_anchor_error_m,
                )
            }
        };
        Ok(CellResult {
            skill: skill.into(),
            seed,
            model,
            scene: scene.into(),
            displacement: displacement.into(),
            trials,
            success_rate: rate,
            ci95: ci,
            key_error_m,
            key_presence_accuracy,
            key_anchor_error_m,
            eval_secs: started.elapsed().as_secs_f64(),
        })
    }

    /// Runs the protocol: every stage not yet done, then the tables, curves and manifest.
    /// `max_stages` stops after that many stages were run (the run stays resumable).
    pub fn run(&self, max_stages: Option<usize>, on_event: &mut dyn FnMut(&ProtocolEvent)) -> Result<()> {
        let started = std::time::Instant::now();
        std::fs::create_dir_all(&self.out).map_err(|e| Error::io(&self.out, e))?;
        let text = toml::to_string_pretty(&self.cfg).map_err(|e| Error::arg("experiment", e.to_string()))?;
        crate::fsio::write_bytes_atomic(&self.out.join("experiment.toml"), text.as_bytes())?;
        let manifest_path = self.out.join("manifest.json");
        let mut manifest: Manifest = match std::fs::read_to_string(&manifest_path) {
            Ok(t) => serde_json::from_str(&t).map_err(|e| Error::invalid(&manifest_path, "(file)", e.to_string()))?,
            Err(_) => Manifest::default(),
        };
        let stages = self.plan();
        let total = stages.len();
        let needs = self.prerequisites(&stages);
        let workers = self.workers.min(total).max(1);
        let board = std::sync::Mutex::new(vec![StageState::Waiting; total]);
        let changed = std::sync::Condvar::new();
        let started_stages = std::sync::atomic::AtomicUsize::new(0);
        let (tx, rx) = std::sync::mpsc::channel::<Result<ProtocolEvent>>();
        let mut result = Ok(());
        std::thread::scope(|scope| {
            for _ in 0..workers {
                let tx = tx.clone();
                let (board, changed, started_stages, needs, stages) =
                    (&board, &changed, &started_stages, &needs, &stages);
                scope.spawn(move || {
                    let send = |e: Result<ProtocolEvent>| {
                        let _ = tx.send(e);
                    };
                    while let Some(index) = next_stage(board, changed, needs, |i| Self::priority(&stages[i])) {
                        let outcome = self.run_stage(index, total, &stages[index], max_stages, started_stages, &send);
                        let mut b = board.lock().unwrap_or_else(|e| e.into_inner());
                        b[index] = if outcome.is_ok() {
                            StageState::Done
                        } else {
                            StageState::Failed
                        };
                        drop(b);
                        changed.notify_all();
                        if let Err(e) = outcome {
                            send(Err(e));
                        }
                    }
                });
            }
            drop(tx);
            for msg in rx {
                match msg {
                    Ok(e) => {
                        if let ProtocolEvent::StageFinished { what, secs, .. } = &e {
                            manifest.stage_secs.insert(what.clone(), *secs);
                        }
                        on_event(&e);
                    }
                    Err(e) => {
                        if result.is_ok() {
                            result = Err(e);
                        }
                    }
                }
            }
        });
        let secs = started.elapsed().as_secs_f64();
        manifest.experiment = self.cfg.name.clone();
        manifest.quick = self.quick;
        manifest.git_commit = self.git_commit.clone();
        manifest.binary_commit = self.binary_commit.clone();
        manifest.machine = self.machine.clone();
        manifest.seeds = self.cfg.seeds.clone();
        manifest.eval_seed = self.cfg.eval_seed;
        manifest.last_run_secs = secs;
        manifest.total_secs += secs;
        manifest.runs += 1;
        crate::fsio::write_json_atomic(&manifest_path, "manifest", &manifest)?;
        result?;
        self.write_tables()?;
        self.write_curves()?;
        on_event(&ProtocolEvent::Finished {
            out: self.out.clone(),
            secs,
        });
        Ok(())
    }

    /// Runs one stage unless it is done on disk or `max_stages` stages were already started,
    /// sending its events.
    fn run_stage(
        &self,
        index: usize,
        total: usize,
        stage: &Stage,
        max_stages: Option<usize>,
        started_stages: &std::sync::atomic::AtomicUsize,
        send: &dyn Fn(Result<ProtocolEvent>),
    ) -> Result<()> {
        let what = Self::stage_name(stage);
        let done = match stage {
            Stage::Job { skill, seed, kind } => match self.job_config(skill, *seed, kind)? {
                None => self.job_dir(skill, *seed, kind).join("skill.json").exists(),
                Some(cfg) => Self::job_done(&self.job_dir(skill, *seed, kind), cfg.train.episodes)?,
            },
            Stage::Cell {
                skill,
                seed,
                model,
                scene,
                displacement,
            } => self.cell_path(skill, *seed, *model, scene, displacement).exists(),
        };
        if done {
            send(Ok(ProtocolEvent::Skipped { index, total, what }));
            return Ok(());
        }
        let n = started_stages.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        if max_stages.is_some_and(|m| n >= m) {
            return Ok(());
        }
        send(Ok(ProtocolEvent::Stage {
            index,
            total,
            what: what.clone(),
        }));
        let t = std::time::Instant::now();
        match stage {
            Stage::Job { skill, seed, kind } => {
                self.run_job(skill, *seed, kind, &mut |e| send(Ok(e.clone())))?;
            }
            Stage::Cell {
                skill,
                seed,
                model,
                scene,
                displacement,
            } => {
                let c = self.eval_cell(skill, *seed, *model, scene, displacement)?;
                let path = self.cell_path(skill, *seed, *model, scene, displacement);
                if let Some(parent) = path.parent() {
                    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
                }
                crate::fsio::write_json_atomic(&path, "cell", &c)?;
                send(Ok(ProtocolEvent::Cell(c)));
            }
        }
        send(Ok(ProtocolEvent::StageFinished {
            index,
            total,
            what,
            secs: t.elapsed().as_secs_f64(),
        }));
        Ok(())
    }

    /// The finished cells on disk.
    pub fn cells(&self) -> Result<Vec<CellResult>> {
        let mut out = Vec::new();
        for stage in self.plan() {
            if let Stage::Cell {
                skill,
                seed,
                model,
                scene,
                displacement,
            } = stage
            {
                let p = self.cell_path(&skill, seed, model, &scene, &displacement);
                if let Ok(text) = std::fs::read_to_string(&p) {
                    out.push(serde_json::from_str(&text).map_err(|e| Error::invalid(&p, "(file)", e.to_string()))?);
                }
            }
        }
        Ok(out)
    }

    /// `table.md` and `table.csv`: per skill, models by rows, scene (and displacement) by
    /// columns, the mean success over seeds with its standard deviation.
    pub fn write_tables(&self) -> Result<()> {
        let cells = self.cells()?;
        let columns: Vec<(String, String)> = self
            .cfg
            .scenes
            .iter()
            .flat_map(|s| self.cfg.displacements.iter().map(move |d| (s.clone(), d.clone())))
            .collect();
        let column_label = |(s, d): &(String, String)| {
            if d == "none" { s.clone() } else { format!("{s} {d}") }
        };
        let mut md = format!("# {}\n\n{}\n\n", self.cfg.name, self.cfg.description.trim());
        md.push_str(&format!(
            "Success rate in % (mean ± standard deviation over seeds {:?}; {} trials per cell).\n",
            self.cfg.seeds, self.cfg.trials
        ));
        let mut csv = String::from("skill,model,scene,displacement,mean,std,seeds,values\n");
        for skill in &self.cfg.skills {
            md.push_str(&format!("\n## {skill}\n\n| model |"));
            for c in &columns {
                md.push_str(&format!(" {} |", column_label(c)));
            }
            md.push_str("\n|---|");
            md.push_str(&"---|".repeat(columns.len()));
            md.push('\n');
            for &model in &self.cfg.models {
                md.push_str(&format!("| {} |", model.label()));
                for (scene, d) in &columns {
                    let values: Vec<f64> = cells
                        .iter()
                        .filter(|c| &c.skill == skill && c.model == model && &c.scene == scene && &c.displacement == d)
                        .map(|c| c.success_rate)
                        .collect();
                    let (mean, std) = mean_std(&values);
                    if values.is_empty() {
                        md.push_str(" - |");
                    } else {
                        md.push_str(&format!(" {:.0} ± {:.0} |", mean * 100.0, std * 100.0));
                    }
                    csv.push_str(&format!(
                        "{skill},{},{scene},{d},{mean:.4},{std:.4},{},{}\n",
                        model.name(),
                        values.len(),
                        values.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>().join(";")
                    ));
                }
                md.push('\n');
            }
        }
        crate::fsio::write_bytes_atomic(&self.out.join("table.md"), md.as_bytes())?;
        crate::fsio::write_bytes_atomic(&self.out.join("table.csv"), csv.as_bytes())
    }

    /// The learning curves of target refinement and of learning from scratch (Figure 2):
    /// success against episodes and against wall time, per skill, as PNG, SVG and CSV, plus
    /// the episodes each needed to first reach 90%.
    ///
    /// Learning from scratch spends episodes in the scene before it trains (its demos, the
    /// rollouts that choose its GMM, its encoder's rollouts); the curves put its points after
    /// them, and the table gives both counts. Its points from before its KEY detector is
    /// accurate (the source's rule for a best checkpoint) are left out: there the skill
    /// rides on its demos' reference point, which in its own scene is the ground truth.
    pub fn write_curves(&self) -> Result<()> {
        if self.cfg.curves.is_empty() {
            return Ok(());
        }
        let mut csv = String::from("skill,seed,scene,run,episode,episodes_in_scene,wall_secs,success_rate,key_ready\n");
        let mut md = String::from(
            "# Refinement vs learning from scratch\n\n\
             First evaluated episode at >= 90% success (none: never). Learning from scratch \
             counts its training episodes, then every episode it spent in the scene: its \
             demos, the rollouts choosing its GMM and its encoder's rollouts come first. \
             Its points before its KEY detector is accurate do not count (the skill is then \
             grounded at its demos' reference point, its own scene's ground truth).\n\n\
             | skill | seed | scene | refine | scratch | scratch, all episodes in the scene |\n|---|---|---|---|---|---|\n",
        );
        for skill in &self.cfg.skills {
            let (mut by_episode, mut by_time) = (Vec::new(), Vec::new());
            for &seed in &self.cfg.seeds {
                for scene in &self.cfg.curves {
                    let mut reached = Vec::new();
                    for (run, kind) in [
                        ("refine", JobKind::Refine(scene.clone())),
                        ("scratch", JobKind::Scratch(scene.clone())),
                    ] {
                        let dir = self.job_dir(skill, seed, &kind);
                        let scratch = matches!(kind, JobKind::Scratch(_));
                        let prep = if scratch { SkillPreparation::load(&dir)? } else { None };
                        let (lead_episodes, lead_secs) = if scratch {
                            let encoder = self
                                .job_config(skill, seed, &kind)?
                                .map_or(0, |c| c.train.episodes_before_training());
                            (
                                prep.map_or(0, |p| p.episodes) + encoder,
                                prep.map_or(0.0, |p| p.wall_secs),
                            )
                        } else {
                            (0, 0.0)
                        };
                        let curve = read_curve(&dir)?;
                        for p in &curve {
                            csv.push_str(&format!(
                                "{skill},{seed},{scene},{run},{},{},{:.2},{:.4},{}\n",
                                p.episode,
                                p.episode + lead_episodes,
                                p.wall_secs + lead_secs,
                                p.success_rate,
                                p.key_ready
                            ));
                        }
                        let counted: Vec<&CurvePoint> = curve.iter().filter(|p| p.key_ready).collect();
                        let first = counted.iter().find(|p| p.success_rate >= 0.9);
                        reached.push(first.map_or("none".to_string(), |p| p.episode.to_string()));
                        if scratch {
                            let all = first.map_or("none".to_string(), |p| (p.episode + lead_episodes).to_string());
                            reached.push(if prep.is_none() {
                                format!("{all} (demos and fit selection not recorded)")
                            } else {
                                all
                            });
                        }
                        let name = format!("{run} in {scene}, seed {seed}");
                        by_episode.push(Series {
                            name: name.clone(),
                            points: counted
                                .iter()
                                .map(|p| ((p.episode + lead_episodes) as f64, p.success_rate))
                                .collect(),
                        });
                        by_time.push(Series {
                            name,
                            points: counted
                                .iter()
                                .map(|p| (p.wall_secs + lead_secs, p.success_rate))
                                .collect(),
                        });
                    }
                    md.push_str(&format!(
                        "| {skill} | {seed} | {scene} | {} | {} | {} |\n",
                        reached[0], reached[1], reached[2]
                    ));
                }
            }
            let title = format!("{skill}: target refinement vs learning from scratch");
            write_chart(
                &self.out,
                &format!("curves-{skill}-episodes"),
                &title,
                "episodes in the scene",
                "success rate",
                &by_episode,
            )?;
            write_chart(
                &self.out,
                &format!("curves-{skill}-time"),
                &title,
                "wall time in the scene (s)",
                "success rate",
                &by_time,
            )?;
        }
        crate::fsio::write_bytes_atomic(&self.out.join("curves.csv"), csv.as_bytes())?;
        crate::fsio::write_bytes_atomic(&self.out.join("curves.md"), md.as_bytes())
    }
}

fn method_name(m: Method) -> &'static str {
    match m {
        Method::SacGmm => "sac-gmm",
        Method::KisGmm => "kis-gmm",
        Method::KeyGmm => "key-gmm",
    }
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// A job folder's best checkpoint (its latest where none was evaluated best).
pub fn best_checkpoint(dir: &Path) -> Result<PathBuf> {
    let root = dir.join(crate::train::CHECKPOINTS);
    let p = match crate::checkpoint::read_pointer(&root, "best")? {
        Some(p) => p,
        None => crate::checkpoint::read_pointer(&root, "latest")?
            .ok_or_else(|| Error::invalid(&root, "latest.json", "the job has no checkpoint yet"))?,
    };
    Ok(root.join(p.checkpoint))
}

/// The pointer (and folder) name of a job's best checkpoint within its first `episodes`.
fn best_within_name(episodes: usize) -> String {
    format!("best-within-{episodes:06}")
}

/// Keeps a copy of a job's best checkpoint as its best within `episodes`, the budget it just
/// finished, once. An experiment that runs the job further (figure 2 runs table 1's
/// refinements on from 400 to 600 episodes) moves `best` past the first one's budget:
/// measured, table 1 evaluated again afterwards scored drawer seed 1's refinement in B at
/// episode 500's 97% instead of its own best's (episode 350) 95%.
fn keep_best_within(dir: &Path, episodes: usize) -> Result<()> {
    use crate::checkpoint::{read_pointer, write_pointer};
    let root = dir.join(crate::train::CHECKPOINTS);
    let name = best_within_name(episodes);
    if read_pointer(&root, &name)?.is_some() {
        return Ok(());
    }
    let Some(best) = read_pointer(&root, "best")? else {
        return Ok(());
    };
    if best.episode > episodes {
        // Run further before this was kept (folders of earlier versions): nothing to keep.
        return Ok(());
    }
    let tmp = root.join(format!(".{name}.tmp-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    // Hard links where the file system has them: a checkpoint's files are never rewritten in
    // place (a new `best` is renamed over the old folder), so the kept copy stays as it was.
    let from = root.join(&best.checkpoint);
    for entry in std::fs::read_dir(&from).map_err(|e| Error::io(&from, e))? {
        let entry = entry.map_err(|e| Error::io(&from, e))?;
        let to = tmp.join(entry.file_name());
        if std::fs::hard_link(entry.path(), &to).is_err() {
            std::fs::copy(entry.path(), &to).map_err(|e| Error::io(&to, e))?;
        }
    }
    let dst = root.join(&name);
    if dst.exists() {
        std::fs::remove_dir_all(&dst).map_err(|e| Error::io(&dst, e))?;
    }
    std::fs::rename(&tmp, &dst).map_err(|e| Error::io(&dst, e))?;
    write_pointer(
        &root,
        &name,
        &crate::checkpoint::CheckpointPointer {
            checkpoint: name.clone(),
            ..best
        },
    )
}

/// A job folder's best checkpoint within its first `episodes` (an experiment's budget for
/// it), where [`Protocol`] kept one; else its best ([`best_checkpoint`]).
pub fn best_checkpoint_within(dir: &Path, episodes: usize) -> Result<PathBuf> {
    let root = dir.join(crate::train::CHECKPOINTS);
    match crate::checkpoint::read_pointer(&root, &best_within_name(episodes))? {
        Some(p) => Ok(root.join(p.checkpoint)),
        None => best_checkpoint(dir),
    }
}

/// The learning curve in a job folder's latest checkpoint.
fn read_curve(dir: &Path) -> Result<Vec<CurvePoint>> {
    let root = dir.join(crate::train::CHECKPOINTS);
    let Some(p) = crate::checkpoint::read_pointer(&root, "latest")? else {
        return Ok(Vec::new());
    };
    let state: crate::train::JobState = crate::checkpoint::read_checkpoint_state(&root.join(&p.checkpoint))?;
    Ok(state.curve)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_job_run_past_an_experiments_budget_keeps_that_experiments_best() {
        use crate::checkpoint::{CheckpointPointer, read_pointer, write_pointer};
        let dir = std::env::temp_dir().join(format!("kisgmm-best-within-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let root = dir.join(crate::train::CHECKPOINTS);
        // A new best replaces the folder, as `write_checkpoint` does (a new folder renamed
        // over the old), never its files in place.
        let best_at = |episode: usize, rate: f64| {
            let tmp = root.join(".best.tmp");
            std::fs::create_dir_all(&tmp).unwrap();
            std::fs::write(tmp.join("state.json"), format!("{episode}")).unwrap();
            let _ = std::fs::remove_dir_all(root.join("best"));
            std::fs::rename(&tmp, root.join("best")).unwrap();
            let p = CheckpointPointer {
                checkpoint: "best".into(),
                episode,
                success_rate: Some(rate),
            };
            write_pointer(&root, "best", &p).unwrap();
        };
        // Nothing kept yet: the best itself.
        best_at(350, 0.96);
        assert_eq!(best_checkpoint_within(&dir, 400).unwrap(), root.join("best"));
        // The job finishes its 400 episodes; another experiment runs it on to 600, where a
        // later evaluation is best.
        keep_best_within(&dir, 400).unwrap();
        best_at(500, 0.98);
        keep_best_within(&dir, 600).unwrap();
        let within_400 = best_checkpoint_within(&dir, 400).unwrap();
        assert_eq!(std::fs::read_to_string(within_400.join("state.json")).unwrap(), "350");
        assert_eq!(
            read_pointer(&root, &best_within_name(400)).unwrap().unwrap().episode,
            350
        );
        let within_600 = best_checkpoint_within(&dir, 600).unwrap();
        assert_eq!(std::fs::read_to_string(within_600.join("state.json")).unwrap(), "500");
        // Kept once: finishing 400 again (a resumed run) does not replace it with a later best.
        keep_best_within(&dir, 400).unwrap();
        assert_eq!(
            read_pointer(&root, &best_within_name(400)).unwrap().unwrap().episode,
            350
        );
        // A best already past the budget (a folder run further before this was kept) is not
        // passed off as the best within it.
        keep_best_within(&dir, 450).unwrap();
        assert!(read_pointer(&root, &best_within_name(450)).unwrap().is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_fit_kept_is_the_most_successful_and_among_ties_the_likeliest() {
        let c = |fit_seed, success_rate, ll: Option<f64>| FitCandidate {
            fit_seed,
            success_rate,
            log_likelihood: ll,
        };
        assert_eq!(select_fit(&[]), None);
        // Success first, whatever the likelihood.
        assert_eq!(select_fit(&[c(0, 0.9, Some(200.0)), c(1, 1.0, Some(100.0))]), Some(1));
        // Equal success: the likelier fit (door seed 1000's fits 7 and 14).
        let door = [
            c(7, 1.0, Some(10811.18)),
            c(8, 0.0, Some(10900.0)),
            c(14, 1.0, Some(10864.13)),
            c(16, 1.0, Some(10670.80)),
            c(18, 1.0, Some(10811.19)),
        ];
        assert_eq!(select_fit(&door), Some(2));
        // Within the tolerance the fits are the same optimum: the first stays (drawer 3, 6, 12).
        let same = [
            c(3, 1.0, Some(14963.089)),
            c(6, 1.0, Some(14963.092)),
            c(12, 1.0, Some(14963.095)),
        ];
        assert_eq!(select_fit(&same), Some(0));
        // Selections recorded without likelihoods keep the first of the most successful.
        assert_eq!(
            select_fit(&[c(0, 0.5, None), c(1, 0.8, None), c(2, 0.8, None)]),
            Some(1)
        );
    }

    #[test]
    fn a_stage_is_claimed_only_once_its_prerequisites_are_done_and_by_priority() {
        // 0 <- {1, 2} <- 3; stage 2 goes before 1.
        let needs = vec![vec![], vec![0], vec![0], vec![1, 2]];
        let priority = |i: usize| if i == 2 { 0 } else { 1 };
        let board = std::sync::Mutex::new(vec![StageState::Waiting; 4]);
        let changed = std::sync::Condvar::new();
        let claim = || next_stage(&board, &changed, &needs, priority);
        let finish = |i: usize| board.lock().unwrap()[i] = StageState::Done;
        assert_eq!(claim(), Some(0));
        finish(0);
        assert_eq!(claim(), Some(2));
        assert_eq!(claim(), Some(1));
        finish(2);
        // Stage 3 still waits for 1: a second worker would block, so finish 1 from a thread.
        std::thread::scope(|s| {
            s.spawn(|| {
                std::thread::sleep(std::time::Duration::from_millis(50));
                finish(1);
                changed.notify_all();
            });
            assert_eq!(claim(), Some(3));
        });
        assert_eq!(claim(), None, "nothing left to claim");
    }

    #[test]
    fn a_failed_stage_stops_every_worker_at_its_next_claim() {
        let needs = vec![vec![], vec![]];
        let board = std::sync::Mutex::new(vec![StageState::Failed, StageState::Waiting]);
        let changed = std::sync::Condvar::new();
        assert_eq!(next_stage(&board, &changed, &needs, |_| 0), None);
    }
}
