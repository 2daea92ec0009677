//! The simulated scenes as the engine's workbench: envs by scene and skill, scripted demos.
use std::path::Path;

use kisgmm_core::{CancelToken, DatasetWriter, DemoRequest, Env, RecordSummary, ResetOptions, SkillKind, Workbench};

use crate::env::{SimConfig, SimEnv};
use crate::layout::Layout;
use crate::record::{dataset_info, record_until};

/// Scenes from `layouts/` (or layout files).
#[derive(Clone, Copy, Debug, Default)]
pub struct SimWorkbench;

impl SimWorkbench {
    /// The simulated env of `skill` in `scene` (a layout name or file): the one place a
    /// scene is built from its layout.
    pub fn sim_env(&self, scene: &str, skill: SkillKind) -> crate::Result<SimEnv> {
        SimEnv::new(SimConfig::new(Layout::load_scene(scene)?, skill))
    }

    /// The env for a person driving the arm live (teleop, a skill played in a window):
    /// episodes end at success or after `max_steps`.
    pub fn live_env(&self, scene: &str, skill: SkillKind, max_steps: usize) -> crate::Result<SimEnv> {
        let mut cfg = SimConfig::new(Layout::load_scene(scene)?, skill);
        cfg.max_steps = max_steps;
        SimEnv::new(cfg)
    }
}

impl Workbench for SimWorkbench {
    fn env(&self, scene: &str, skill: SkillKind) -> kisgmm_core::Result<Box<dyn Env>> {
        Ok(Box::new(self.sim_env(scene, skill)?))
    }

    fn record_demos(
        &self,
        scene: &str,
        skill: SkillKind,
        demos: &DemoRequest,
        dir: &Path,
        cancel: &CancelToken,
        on_demo: &mut dyn FnMut(&RecordSummary),
    ) -> kisgmm_core::Result<RecordSummary> {
        let options = ResetOptions {
            start_noise_m: demos.start_noise_m,
            render: demos.images,
            ..ResetOptions::default()
        };
        let mut env = self.sim_env(scene, skill)?;
        let mut writer = DatasetWriter::open_or_create(dir, dataset_info(&env, demos.images))?;
        Ok(record_until(
            &mut env,
            &mut writer,
            demos.count,
            demos.seed,
            &options,
            cancel,
            on_demo,
        )?)
    }
}
