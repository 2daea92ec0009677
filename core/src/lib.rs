//! The KIS-GMM learning engine: Gaussian-mixture skills with GMR, SAC refinement, the keypoint detector, the environment contract and the demo datasets, depending on no other kisgmm crate.
//!
//! The surface is curated: modules are private and what callers use is re-exported here.

mod adam;
mod camera;
mod checkpoint;
mod dataset;
mod encoder;
mod env;
mod error;
mod fsio;
mod gmm;
mod gmr;
mod keypoint;
mod linalg;
mod npy;
mod plot;
mod policy;
mod protocol;
mod refine;
mod sac;
mod sacgmm;
mod skill;
mod stats;
mod synth;
mod torch;
mod train;

pub use adam::Adam;
pub use camera::CameraIntrinsics;
pub use checkpoint::{
    Checkpoint, CheckpointPointer, RngState, read_checkpoint, read_checkpoint_state, read_pointer, write_checkpoint,
    write_pointer,
};
pub use dataset::{
    ARRAYS, ArraySpec, DATASET_FORMAT, DATASET_VERSION, DatasetInfo, DatasetWriter, Demo, DemoDataset, MANIFEST_FILE,
    MIN_DEMO_STEPS, WristFrames,
};
pub use encoder::{EncoderConfig, ImageEncoder};
pub use env::{
    Action, CameraFrame, Displacement, Env, GripperCommand, GroundTruthProbe, Observation, ResetOptions, StepResult,
    TargetEnv,
};
pub use error::{Error, Result};
pub use fsio::{write_atomic, write_bytes_atomic};
pub use gmm::{Components, EmConfig, Gmm, GmmFit, fit_gmm, fit_gmm_with_progress};
pub use gmr::{Conditional, Gmr};
pub use keypoint::{
    KeypointAggregate, KeypointConfig, KeypointDetector, KeypointPrecision, KeypointPrediction, KeypointSample,
    PseudoLabels, back_project, depth_under, soft_argmax,
};
pub use npy::{
    Dtype, NpyArray, NpyData, read_npy, read_npy_matrix_f64, read_npz_file, write_npy, write_npy_matrix_f64,
    write_npz_file,
};
pub use plot::{Series, line_chart, line_chart_rgb, write_chart, write_png};
pub use policy::{EvalReport, Policy, RefPointSource, SkillPolicy, TrialResult, evaluate, wilson_interval};
pub use protocol::{
    CellResult, DemoConfig, ExperimentConfig, FIT_SELECTION_SEED, FitCandidate, JobConfig, LOG_LIKELIHOOD_TIE_NATS,
    Manifest, Model, Protocol, ProtocolEvent, QuickProfile, SkillPreparation, TargetRefineConfig, Workbench,
    best_checkpoint, prepare_skill, select_fit,
};
pub use refine::GmmDeltaConfig;
pub use sac::{AlphaConfig, Batch, ReplayBuffer, Sac, SacConfig, SacLosses};
pub use sacgmm::{EpisodeResult, NoPerception, Perception, SacGmmAgent, SacGmmConfig, SacGmmState};
pub use skill::{
    ConvergenceConfig, ConvergenceReport, SKILL_FORMAT, SKILL_VERSION, Skill, SkillFitConfig, SkillStats, skill_samples,
};
pub use synth::{LinearDemoConfig, linear_system_demos};
pub use torch::{compute_device, torch_summary};
pub use train::{
    CurvePoint, EvalSummary, Grounding, JobState, KeyTrainConfig, Method, PSEUDO_LABEL_WINDOW, TargetState,
    TrainConfig, TrainEvent, TrainJob,
};

/// Re-exported so callers use the same tch and nalgebra as the engine.
pub use nalgebra;
pub use tch;
