//! What the engine needs from a world of scenes (the simulation, or a lab): environments by
//! scene and skill, and recorded demonstrations.
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::env::SkillKind;
use crate::env::cancel::CancelToken;
use crate::env::contract::Env;
use crate::error::Result;

/// The demos to record: top a dataset up to `count`, episode seeds counting from `seed`.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoRequest {
    pub count: usize,
    pub seed: u64,
    /// Standard deviation (m, per axis) of the start positions around the skill's start.
    pub start_noise_m: f64,
    /// Record the wrist RGB-D frames too.
    pub images: bool,
}

/// What a recording did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordSummary {
    /// Demos appended to the dataset.
    pub recorded: usize,
    /// Episodes the demonstrator failed (not recorded).
    pub failures: usize,
    /// The episode seeds tried: `first_seed..next_seed`.
    pub first_seed: u64,
    pub next_seed: u64,
    /// Demos in the dataset now.
    pub in_dataset: usize,
}

/// A world of scenes the protocol, the training jobs and the front-ends work in.
pub trait Workbench: Send + Sync {
    /// A fresh env for `skill` in `scene` (a layout name or file).
    fn env(&self, scene: &str, skill: SkillKind) -> Result<Box<dyn Env>>;

    /// Whether `scene` names a scene this workbench can build (an error saying why not); a
    /// caller checks what a plan names before any of its work starts.
    fn check_scene(&self, scene: &str) -> Result<()>;

    /// Tops the dataset in `dir` up to `demos.count` demonstrations of `skill` in `scene`,
    /// calling `on_demo` after each one kept; stops at the next episode once `cancel` is
    /// raised, the demos kept so far staying in the dataset.
    fn record_demos(
        &self,
        scene: &str,
        skill: SkillKind,
        demos: &DemoRequest,
        dir: &Path,
        cancel: &CancelToken,
        on_demo: &mut dyn FnMut(&RecordSummary),
    ) -> Result<RecordSummary>;
}
