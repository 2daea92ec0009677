//! Training jobs: their configs, the skill stage (demos and the GMM fit), what a job
//! perceives, the SAC-GMM / KIS-GMM / KEY-GMM training loop with checkpoints and resume, the
//! run folder that holds it all, and evaluation of a skill or a job in a scene.
pub(crate) mod config;
pub(crate) mod evaluate;
pub(crate) mod perception;
pub(crate) mod prepare;
pub(crate) mod run_dir;
pub(crate) mod train;

pub use config::{
    DemoConfig, Grounding, JobConfig, KeyTrainConfig, MAX_KEY_STEPS_PER_EPISODE, MAX_TRAIN_EPISODES, Method,
    ROBOT_SCENE, RobotJobConfig, RobotSuccess, TrainConfig,
};
pub use evaluate::{Evaluee, evaluate_in_scene};
pub use perception::{KeyView, KeyWatch};
pub use prepare::{
    FIT_SELECTION_SEED, FitCandidate, LOG_LIKELIHOOD_TIE_NATS, PrepareEvent, SkillPreparation, prepare_skill,
    read_fit_selection, select_fit,
};
pub(crate) use run_dir::evaluated_line;
pub use run_dir::{CheckpointRef, RunDir, curve_chart};
pub use train::{CurvePoint, JobState, PSEUDO_LABEL_WINDOW, TargetState, TrainEvent, TrainJob};
