//! The paper's evaluation protocol: experiment files, the plan of stages (skills, training
//! jobs, cells) with stable ids, the scheduler that runs ready stages on several workers,
//! the runner, its events, and the tables and curves it writes.
pub(crate) mod config;
pub(crate) mod events;
pub(crate) mod plan;
pub(crate) mod report;
pub(crate) mod runner;
pub(crate) mod scheduler;

pub use config::{
    ExperimentConfig, MAX_RANDOM_LAYOUTS, Model, QuickProfile, RandomLayouts, TargetRefineConfig, random_layout_name,
};
pub use events::ProtocolEvent;
pub use plan::{Cell, JobKind, PlannedStage, Stage, StageId};
pub use report::{CellResult, Manifest};
pub use runner::{CellObserver, CellPolicy, Protocol};
