//! The simulated scenes as the protocol's workbench: envs by scene and skill name, scripted
//! demos, the skills' gripper commands.
use std::path::Path;

use kisgmm_core::{DatasetWriter, DemoConfig, Env, GripperCommand, ResetOptions, Workbench};

use crate::env::{SimConfig, SimEnv, skill_gripper};
use crate::layout::{Layout, SkillKind};
use crate::record::{dataset_info, record_until};

/// Scenes from `layouts/` (or layout files), skills by name.
#[derive(Clone, Copy, Debug, Default)]
pub struct SimWorkbench;

fn kind(skill: &str) -> crate::Result<SkillKind> {
    skill.parse::<SkillKind>().map_err(Into::into)
}

fn sim(scene: &str, skill: &str) -> crate::Result<SimEnv> {
    SimEnv::new(SimConfig::new(Layout::load_scene(scene)?, kind(skill)?))
}

impl Workbench for SimWorkbench {
    fn env(&self, scene: &str, skill: &str) -> kisgmm_core::Result<Box<dyn Env>> {
        Ok(Box::new(sim(scene, skill)?))
    }

    fn record_demos(&self, scene: &str, skill: &str, demos: &DemoConfig, dir: &Path) -> kisgmm_core::Result<()> {
        let count = demos.count;
        let options = ResetOptions {
            start_noise_m: demos.start_noise_m,
            ..ResetOptions::default()
        };
        let mut env = sim(scene, skill)?;
        let mut writer = DatasetWriter::open_or_create(dir, dataset_info(&env, false))?;
        record_until(&mut env, &mut writer, count, demos.seed, &options, &mut || {})?;
        Ok(())
    }

    fn gripper(&self, skill: &str) -> kisgmm_core::Result<GripperCommand> {
        Ok(skill_gripper(kind(skill)?))
    }
}
