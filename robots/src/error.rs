use std::path::PathBuf;

/// Everything that can go wrong in kisgmm-robots.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The robot description could not be read or is not the robot we expect.
    #[error("{}: `{field}`: {problem}", path.display())]
    Description {
        path: PathBuf,
        field: String,
        problem: String,
    },
    /// Inverse kinematics found no joint positions for the pose.
    #[error("no joint solution within {tolerance_m} m of the target (best {error_m:.4} m)")]
    Unreachable { tolerance_m: f64, error_m: f64 },
    /// A command that is not finite.
    #[error("invalid command `{field}`: {problem}")]
    Command { field: &'static str, problem: String },
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
