//! The neural networks, on tch: where they run, Adam with saveable state, Soft Actor-Critic
//! with its replay buffer, the image encoder, the KEY keypoint detector and the handle's yaw
//! read from the depth around KEY's point.
pub(crate) mod adam;
pub(crate) mod encoder;
pub(crate) mod keypoint;
pub(crate) mod sac;
pub(crate) mod torch;
pub(crate) mod yaw;

pub use adam::Adam;
pub use encoder::{EncoderConfig, ImageEncoder};
pub use keypoint::{
    Heatmap, KeypointAggregate, KeypointConfig, KeypointDetector, KeypointPrecision, KeypointPrediction,
    KeypointSample, PseudoLabels, back_project, depth_under, soft_argmax,
};
pub use sac::{AlphaConfig, Batch, ReplayBuffer, Sac, SacConfig, SacLosses};
pub use torch::{compute_device, torch_summary};
pub use yaw::{YawAverage, handle_yaw_rad};
