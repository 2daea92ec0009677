//! Robot models for kisgmm: the URDF Panda, its kinematics and Cartesian controller, and the real robot behind the same contract.
//!
//! The simulation drives its Panda through this model and controller; the real robot is
//! behind the same env contract in [`franka`] (the FCI over franka-rs, with its safety
//! layer).
mod controller;
mod error;
pub mod franka;
mod panda;

pub use controller::{CartesianVelocityController, ControllerConfig};
pub use error::{Error, Result};
pub use panda::{
    ARM_DOF, Jacobian, JointVector, MAX_ANGULAR_SPEED_RAD_S, MAX_LINEAR_SPEED_M_S, PANDA_URDF, PandaModel,
    READY_POSE_RAD, TCP_FROM_FLANGE_M, dls_solve, pose_error,
};
/// The URDF parser the model and the simulation use.
pub use rapier3d_urdf::urdf_rs;
