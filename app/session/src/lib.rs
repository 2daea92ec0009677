//! The kisgmm session layer every front-end drives: a workspace of datasets, skills, runs and results, and background jobs (record, fit, train, refine, evaluate, experiment, in simulation and on the robot) with progress, typed events, a view built from them, and cancel.
//!
//! A front-end (the command line, the desktop app, the terminal UI) builds a [`JobSpec`],
//! starts it with [`Session::start`] (or [`JobHandle::start`]), and shows its
//! [`JobEvent`]s or its [`JobView`]; it calls nothing else of the engine to run work. A
//! cancelled job leaves its run resumable: the same spec started again continues it.
//! This crate owns no UI library.
mod error;
mod job;
mod jobs;
mod live;
mod overlay;
mod provenance;
mod recording;
mod session;
mod view;
mod watch;
mod workspace;

pub use error::{Error, Result};
pub use job::{JobEvent, JobHandle, JobId, JobKind, JobOutcome, JobSpec, Unit};
pub use jobs::{
    DemoInput, DemoSource, EvaluateSpec, ExperimentSpec, FitSpec, JOG_HOLD, Operator, OperatorKey, PolicySpec,
    PrepareSpec, RecordSpec, RefineSpec, RobotEvaluateSpec, RobotEvent, RobotRecordSpec, RobotSuccess, TrainSpec,
    check_robot, key_reading, recover_robot, write_report,
};
pub use live::{
    Anchor, LiveScene, LiveState, ObjectState, OrbitCamera, RenderedView, TeleopCommand, TeleopFrame, View,
};
pub use overlay::{SkillOverlay, skill_overlay};
pub use provenance::{BUILD_COMMIT, git_commit, machine, write_run_record};
pub use recording::{
    DEFAULT_VIEWER_ADDR, PendingViewer, RecordedEnv, Recording, RecordingKind, RefPointKind, RerunSink, RerunSpec,
    SceneView, ViewerLauncher, cell_sink, export_dataset, paths as rerun_paths, spawn_viewer,
};
pub use session::Session;
pub use view::{JobStatus, JobView, StageStatus, StageView, TrialTally};
pub use watch::{FrameRef, LiveFrame, Watch, WatchRequest};
pub use workspace::{
    ConfigFile, DatasetEntry, ResultsEntry, RunEntry, SkillEntry, Workspace, files_with_extension, load_dataset,
    load_demo, load_job_config, load_skill, preset_desk_offset, restore_demo, run_checkpoints, trash_demo,
    validate_job_config,
};

/// The engine's types a front-end shows and builds jobs from (it runs nothing of the engine
/// itself).
pub mod types {
    pub use kisgmm_core::{
        Anchoring, CellResult, CheckpointRef, Components, CurvePoint, DatasetSummary, Demo, DemoDataset, DemoOrigin,
        DisplacementLevel, EvalReport, GripperCommand, Grounding, Heatmap, JobConfig, KeyView, MAX_DESK_YAW_RAD,
        MarkedRefPoint, Method, Model, OperatorInput, PlannedStage, ProtocolEvent, RefPointSource, ResetOptions,
        RobotJobConfig, RunDir, SacLosses, Skill, SkillKind, StageId, TrainEvent, TrashedDemo, TrialResult,
        hand_yaw_rad, wilson_interval,
    };
    /// The robot's side: its config, state and episode logs.
    pub use kisgmm_robots::franka::{ArmState, EpisodeLog, EpisodeOutcome, RobotConfig, RobotReport};
}
