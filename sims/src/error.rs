use std::path::PathBuf;

/// Everything that can go wrong in kisgmm-sims.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("cannot read {}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A layout file is malformed: names the file and the key.
    #[error("{}: `{key}`: {problem}", path.display())]
    Layout {
        path: PathBuf,
        key: String,
        problem: String,
    },
    /// The scene cannot be built or run as asked.
    #[error("scene: {0}")]
    Scene(String),
    #[error(transparent)]
    Robot(#[from] kisgmm_robots::Error),
    #[error(transparent)]
    Core(#[from] kisgmm_core::Error),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl From<Error> for kisgmm_core::Error {
    fn from(e: Error) -> Self {
        match e {
            Error::Core(c) => c,
            other => kisgmm_core::Error::InvalidArgument {
                what: "simulation",
                problem: other.to_string(),
            },
        }
    }
}
