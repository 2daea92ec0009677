//! Robot models for kisgmm: the URDF Panda, its kinematics and Cartesian controller, and the real robot behind the same contract.
//!
//! The Panda model lands with the simulation issue; this crate exists now so the dependency
//! rule (robots depends on core only) holds from the start.
