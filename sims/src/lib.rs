//! Rapier3d simulations of CALVIN-like scenes A-D that implement the kisgmm environment contract.
mod convert;
mod env;
mod error;
mod expert;
mod geometry;
mod layout;
mod random_layout;
mod record;
mod render;
mod scene;
mod workbench;

pub use env::{DOOR_SUCCESS_RAD, DRAWER_SUCCESS_M, EPISODE_STEPS, SimConfig, SimEnv, StepTiming};
pub use error::{Error, Result};
pub use expert::ScriptedExpert;
pub use geometry::{PartShape, ScenePart};
pub use kisgmm_core::write_png;
pub use layout::{Layout, TEXTURES, layouts_dir};
pub use random_layout::{EXPERT_CHECK_EPISODES, Rejections, expert_check, random_layouts, write_layouts};
pub use record::{dataset_info, demo_from_observations, first_episode_seed, record_demo, record_until};
pub use render::{CameraKind, CameraModel, depth_to_rgb};
pub use workbench::SimWorkbench;
