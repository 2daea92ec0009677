//! The plan of a protocol run: per skill and seed, the skill stage, the training jobs the
//! experiment's models need and one evaluation cell per model, scene and displacement level;
//! which stages each one needs, and which a free worker takes first. Every stage has a
//! [`StageId`], the path of its product, which stays the same from run to run.
use serde::{Deserialize, Serialize};

use crate::env::DisplacementLevel;
use crate::job::Method;
use crate::protocol::config::{ExperimentConfig, Model};
use crate::skill::SkillKind;

/// The jobs a protocol trains, per skill and seed.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum JobKind {
    /// Demos and the GMM fit in the source scene.
    Skill,
    /// A source-scene training job.
    Source(Method),
    /// KIS-GMM refinement in a target scene.
    Refine(String),
    /// The whole source procedure in this scene.
    Scratch(String),
}

impl JobKind {
    /// The job's folder under its skill and seed (`skill`, `kis-gmm`, `refine-B`).
    pub fn folder(&self) -> String {
        match self {
            JobKind::Skill => "skill".into(),
            JobKind::Source(m) => m.name().into(),
            JobKind::Refine(scene) => format!("refine-{scene}"),
            JobKind::Scratch(scene) => format!("scratch-{scene}"),
        }
    }

    fn label(&self) -> String {
        match self {
            JobKind::Skill => "skill".into(),
            JobKind::Source(m) => format!("train {m}"),
            JobKind::Refine(scene) => format!("refine in {scene}"),
            JobKind::Scratch(scene) => format!("scratch in {scene}"),
        }
    }
}

/// One cell of the tables: a model evaluated in a scene at a displacement level, for one
/// skill and seed.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Cell {
    pub skill: SkillKind,
    pub seed: u64,
    pub model: Model,
    pub scene: String,
    pub displacement: DisplacementLevel,
}

/// One step of the plan.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stage {
    Job { skill: SkillKind, seed: u64, kind: JobKind },
    Cell(Cell),
}

/// A stage's stable name: the path of its product, relative to the work folder for jobs
/// (`drawer/seed-0/kis-gmm`) and to the results folder for cells
/// (`cells/drawer/seed-0/kis-gmm-zero-shot/B-none`). The manifest keys its timings by it.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct StageId(String);

impl StageId {
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for StageId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl Stage {
    /// The skill and seed whose chain of stages this one belongs to.
    pub fn chain(&self) -> (SkillKind, u64) {
        match self {
            Stage::Job { skill, seed, .. } => (*skill, *seed),
            Stage::Cell(c) => (c.skill, c.seed),
        }
    }

    pub fn id(&self) -> StageId {
        StageId(match self {
            Stage::Job { skill, seed, kind } => format!("{skill}/seed-{seed}/{}", kind.folder()),
            Stage::Cell(c) => format!(
                "cells/{}/seed-{}/{}/{}-{}",
                c.skill,
                c.seed,
                c.model.name(),
                c.scene,
                c.displacement
            ),
        })
    }

    /// What a front-end shows: `drawer seed 0: train kis-gmm`, `door seed 1: eval gmm in B (hard)`.
    pub fn label(&self) -> String {
        match self {
            Stage::Job { skill, seed, kind } => format!("{skill} seed {seed}: {}", kind.label()),
            Stage::Cell(c) => format!(
                "{} seed {}: eval {} in {} ({})",
                c.skill,
                c.seed,
                c.model.name(),
                c.scene,
                c.displacement
            ),
        }
    }
}

/// A stage as the plan lists it before the run.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedStage {
    pub index: usize,
    pub id: StageId,
    pub stage: Stage,
    pub label: String,
    /// The indices of the stages it needs.
    pub needs: Vec<usize>,
    /// Its product is on disk already: the run will skip it.
    pub done: bool,
}

/// The source job of a model, if it has one: which method trains it.
pub(crate) fn source_method(model: Model) -> Option<Method> {
    match model {
        Model::SacGmm | Model::SacGmmGt => Some(Method::SacGmm),
        Model::KisGmmZeroShot | Model::KisGmmPose | Model::KisGmmRefined | Model::Scratch => Some(Method::KisGmm),
        Model::KeyGmm => Some(Method::KeyGmm),
        Model::Gmm => None,
    }
}

/// The job whose checkpoint a cell evaluates (None: the GMM alone).
pub(crate) fn cell_job(cfg: &ExperimentConfig, model: Model, scene: &str) -> Option<JobKind> {
    let source = scene == cfg.source_scene;
    match model {
        Model::Gmm => None,
        Model::KisGmmRefined if !source => Some(JobKind::Refine(scene.into())),
        Model::Scratch if !source => Some(JobKind::Scratch(scene.into())),
        m => source_method(m).map(JobKind::Source),
    }
}

/// Whether the experiment evaluates `model` in `scene` for `skill`: every model in every
/// scene, except the refined model in the target scenes its skill is not refined in
/// (`[target.scenes]`).
fn evaluated(cfg: &ExperimentConfig, skill: SkillKind, model: Model, scene: &str) -> bool {
    model != Model::KisGmmRefined || scene == cfg.source_scene || cfg.refines_in(skill, scene)
}

/// Every stage in order: per skill and seed, the skill, the jobs, then the cells.
pub(crate) fn plan(cfg: &ExperimentConfig) -> Vec<Stage> {
    let mut stages = Vec::new();
    for &skill in &cfg.skills {
        for &seed in &cfg.seeds {
            let mut jobs = vec![JobKind::Skill];
            let mut need = |k: JobKind| {
                if !jobs.contains(&k) {
                    jobs.push(k);
                }
            };
            for &m in &cfg.models {
                for scene in cfg.all_scenes().iter().filter(|s| evaluated(cfg, skill, m, s)) {
                    if let Some(k) = cell_job(cfg, m, scene) {
                        if let JobKind::Refine(_) = k {
                            need(JobKind::Source(Method::KisGmm));
                        }
                        need(k);
                    }
                }
            }
            for scene in &cfg.curves {
                if scene != &cfg.source_scene {
                    need(JobKind::Source(Method::KisGmm));
                    need(JobKind::Refine(scene.clone()));
                    need(JobKind::Scratch(scene.clone()));
                }
            }
            jobs.sort();
            stages.extend(jobs.into_iter().map(|kind| Stage::Job { skill, seed, kind }));
            for &model in &cfg.models {
                for scene in cfg.all_scenes().iter().filter(|s| evaluated(cfg, skill, model, s)) {
                    for &displacement in &cfg.displacements {
                        stages.push(Stage::Cell(Cell {
                            skill,
                            seed,
                            model,
                            scene: scene.clone(),
                            displacement,
                        }));
                    }
                }
            }
        }
    }
    stages
}

/// For each stage, the stages that must finish first: a skill's jobs need its GMM,
/// a refinement the source KIS-GMM job it starts from, a cell the job it evaluates.
pub(crate) fn prerequisites(cfg: &ExperimentConfig, stages: &[Stage]) -> Vec<Vec<usize>> {
    let find = |skill: SkillKind, seed: u64, kind: JobKind| {
        let job = Stage::Job { skill, seed, kind };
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
                Stage::Cell(c) => {
                    needs.extend(find(skill, seed, JobKind::Skill));
                    if let Some(k) = cell_job(cfg, c.model, &c.scene) {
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
pub(crate) fn priority(stage: &Stage) -> u8 {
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
        Stage::Cell(_) => 4,
    }
}
