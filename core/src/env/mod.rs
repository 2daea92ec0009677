//! The environment contract a simulated scene and the real robot both offer a skill, the
//! tasks they run (drawer, button, door), the target-scene wrapper that withholds the ground
//! truth, the pinhole camera model, the workbench of scenes, and cancellation of long work.
pub(crate) mod camera;
pub(crate) mod cancel;
pub(crate) mod contract;
pub(crate) mod skill_kind;
pub(crate) mod target;
pub(crate) mod workbench;

pub use camera::CameraIntrinsics;
pub use cancel::CancelToken;
pub use contract::{
    Action, CameraFrame, Displacement, DisplacementLevel, Env, GripperCommand, MAX_DESK_YAW_RAD, MAX_RESET_NOISE_M,
    MAX_YAW_RATE_RAD_S, Observation, ResetOptions, StepResult, hand_yaw_rad, hand_yaw_rate_toward, rotation_from_xyzw,
};
pub use skill_kind::SkillKind;
pub use target::{GroundTruthProbe, TargetEnv};
pub use workbench::{DemoRequest, RecordSummary, Workbench};
