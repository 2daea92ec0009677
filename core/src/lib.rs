//! The KIS-GMM learning engine: Gaussian-mixture skills with GMR, SAC refinement, the keypoint detector, the environment contract and the demo datasets, depending on no other kisgmm crate.
//!
//! The folders are layers, each using only those above it in this list:
//!
//! - `math`: linear algebra and statistics;
//! - `env`: the environment contract, the target-scene wrapper, cameras, the workbench of
//!   scenes, cancellation;
//! - `data`: NumPy files, demo datasets, checkpoints, crash-safe writes, TOML configs;
//! - `skill`: GMMs, GMR, the skill model, skill kinds, synthetic demos;
//! - `nn`: the networks on tch (Adam, SAC, the image encoder, KEY);
//! - `agent`: policies, evaluation trials, SAC-GMM;
//! - `report`: charts;
//! - `job`: training jobs, their configs and run folders, the skill stage, evaluation in a
//!   scene;
//! - `protocol`: experiments, their plan, scheduler, runner, events and tables.
//!
//! Modules are private; what callers use is re-exported here.

mod agent;
mod data;
mod env;
mod error;
mod job;
mod math;
mod nn;
mod protocol;
mod report;
mod skill;

pub use agent::{
    Anchoring, Decision, DecisionWatch, EvalReport, GmmDeltaConfig, KeyAccuracy, MAX_TRIALS, NoPerception, Perception,
    Policy, RefPointSource, SacGmmAgent, SacGmmConfig, SacGmmState, SkillPolicy, TrialResult, check_trials, evaluate,
};
pub use data::{
    ARRAYS, ArraySpec, Checkpoint, CheckpointPointer, CheckpointTensor, DATASET_FORMAT, DATASET_VERSION, DatasetInfo,
    DatasetSummary, DatasetWriter, Demo, DemoDataset, DemoOrigin, Dtype, MANIFEST_FILE, MIN_DEMO_STEPS, MarkedRefPoint,
    NpyArray, NpyData, OperatorInput, RngState, TrashedDemo, WristFrames, load_toml, read_checkpoint,
    read_checkpoint_state, read_npy, read_npy_matrix_f64, read_npz_file, read_pointer, toml_error_key, write_atomic,
    write_bytes_atomic, write_checkpoint, write_npy, write_npy_matrix_f64, write_npz_file, write_pointer,
};
pub use env::{
    Action, CameraFrame, CameraIntrinsics, CancelToken, DemoRequest, Displacement, DisplacementLevel, Env,
    GripperCommand, GroundTruthProbe, MAX_DESK_YAW_RAD, MAX_RESET_NOISE_M, MAX_YAW_RATE_RAD_S, Observation,
    RecordSummary, ResetOptions, StepResult, TargetEnv, Workbench, hand_yaw_rad, hand_yaw_rate_toward,
    rotation_from_xyzw,
};
pub use error::{Error, Result};
pub use job::{
    CheckpointRef, CurvePoint, DemoConfig, Evaluee, FIT_SELECTION_SEED, FitCandidate, Grounding, JobConfig, JobState,
    KeyTrainConfig, KeyView, KeyWatch, LOG_LIKELIHOOD_TIE_NATS, MAX_TRAIN_EPISODES, Method, PSEUDO_LABEL_WINDOW,
    PrepareEvent, ROBOT_SCENE, RobotJobConfig, RobotSuccess, RunDir, SkillPreparation, TargetState, TrainConfig,
    TrainEvent, TrainJob, curve_chart, evaluate_in_scene, prepare_skill, read_fit_selection, select_fit,
};
pub use math::{mean_std, median, turn_about_vertical, wilson_interval, wrap_angle_rad};
pub use nn::{
    Adam, AlphaConfig, Batch, EncoderConfig, Heatmap, ImageEncoder, KeypointAggregate, KeypointConfig,
    KeypointDetector, KeypointPrecision, KeypointPrediction, KeypointSample, PseudoLabels, ReplayBuffer, Sac,
    SacConfig, SacLosses, YawAverage, back_project, compute_device, depth_under, handle_yaw_rad, soft_argmax,
    torch_summary,
};
pub use protocol::{
    Cell, CellObserver, CellPolicy, CellResult, ExperimentConfig, JobKind, MAX_RANDOM_LAYOUTS, Manifest, Model,
    PlannedStage, Protocol, ProtocolEvent, QuickProfile, RandomLayouts, Stage, StageId, TargetRefineConfig,
    random_layout_name,
};
pub use report::{
    BarSeries, Bars, Chart, ChartKind, Corner, Guide, HeatMap, Line, PALETTE, Rgb, SUCCESS_RANGE, Series,
    font_available, line_chart, line_chart_rgb, mean_over_seeds, write_chart, write_png,
};
pub use skill::{
    Components, Conditional, ConvergenceConfig, ConvergenceReport, EmConfig, Gmm, GmmFit, Gmr, LinearDemoConfig,
    SKILL_FORMAT, SKILL_VERSION, Skill, SkillFitConfig, SkillKind, SkillStats, fit_gmm, fit_gmm_with_progress,
    linear_system_demos, skill_samples,
};

/// Re-exported so callers use the same tch and nalgebra as the engine.
pub use nalgebra;
pub use tch;
