//! The simulated scenes as the engine's workbench: envs by scene and skill, scripted demos.
use std::path::{Path, PathBuf};

use kisgmm_core::{CancelToken, DatasetWriter, DemoRequest, Env, RecordSummary, ResetOptions, SkillKind, Workbench};

use crate::env::{SimConfig, SimEnv};
use crate::layout::Layout;
use crate::record::{dataset_info, record_until};

/// Scenes from `layouts/` (or layout files), and from the folders it is given (an
/// experiment's random layouts) before those.
#[derive(Clone, Debug, Default)]
pub struct SimWorkbench {
    scene_dirs: Vec<PathBuf>,
}

impl SimWorkbench {
    /// Also finds scenes by name in `dir` (`<dir>/<name>.toml`), before `layouts/`.
    pub fn with_scene_dir(mut self, dir: &Path) -> Self {
        self.scene_dirs.push(dir.to_path_buf());
        self
    }

    /// The layout of `scene`: a name in the scene folders, else a name in `layouts/` or a file.
    pub fn layout(&self, scene: &str) -> crate::Result<Layout> {
        let by_name = !scene.ends_with(".toml") && Path::new(scene).components().count() == 1;
        if by_name {
            if let Some(p) = self
                .scene_dirs
                .iter()
                .map(|d| d.join(format!("{scene}.toml")))
                .find(|p| p.exists())
            {
                return Layout::load(&p);
            }
        }
        Layout::load_scene(scene)
    }

    /// The simulated env of `skill` in `scene` (a layout name or file): the one place a
    /// scene is built from its layout.
    pub fn sim_env(&self, scene: &str, skill: SkillKind) -> crate::Result<SimEnv> {
        SimEnv::new(SimConfig::new(self.layout(scene)?, skill))
    }

    /// The env for a person driving the arm live (teleop, a skill played in a window):
    /// episodes end at success or after `max_steps`.
    pub fn live_env(&self, scene: &str, skill: SkillKind, max_steps: usize) -> crate::Result<SimEnv> {
        let mut cfg = SimConfig::new(self.layout(scene)?, skill);
        cfg.max_steps = max_steps;
        SimEnv::new(cfg)
    }
}

impl Workbench for SimWorkbench {
    fn env(&self, scene: &str, skill: SkillKind) -> kisgmm_core::Result<Box<dyn Env>> {
        Ok(Box::new(self.sim_env(scene, skill)?))
    }

    fn check_scene(&self, scene: &str) -> kisgmm_core::Result<()> {
        self.layout(scene).map(drop).map_err(Into::into)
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
