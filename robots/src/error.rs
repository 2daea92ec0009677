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
    /// A robot's configuration file is malformed (names the file and the field).
    #[error("{}: `{field}`: {problem}", path.display())]
    Config {
        path: PathBuf,
        field: String,
        problem: String,
    },
    /// The safety layer refused a command before it reached the robot.
    #[error("refused {what}: {why}")]
    Refused { what: &'static str, why: String },
    /// The link to the robot failed (lost, a reflex, a refused motion); the episode stops and
    /// recovery waits for the operator.
    #[error("robot link: {0}")]
    Link(String),
    /// The engine refused (a file it could not read, say).
    #[error(transparent)]
    Engine(kisgmm_core::Error),
    /// The robot cannot do what was asked of it (a desk to displace, a camera it lacks).
    #[error("the robot cannot {0}")]
    Unsupported(String),
}

impl From<Error> for kisgmm_core::Error {
    fn from(e: Error) -> kisgmm_core::Error {
        match e {
            // The engine's own error (a cancel, say) goes back as it was.
            Error::Engine(e) => e,
            e => kisgmm_core::Error::Env(Box::new(e)),
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
