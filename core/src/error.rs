use std::path::{Path, PathBuf};

/// Everything that can go wrong in kisgmm-core.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file system refused an operation on `path`.
    #[error("cannot access {}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file's content is malformed: names the file and the field (array, key) at fault.
    #[error("{}: `{field}`: {problem}", path.display())]
    Invalid {
        path: PathBuf,
        field: String,
        problem: String,
    },
    /// A caller handed the engine an argument it cannot use.
    #[error("invalid {what}: {problem}")]
    InvalidArgument { what: &'static str, problem: String },
    /// A numerical procedure failed (a covariance that is not positive definite, say).
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// The work was cancelled (what it finished stays on disk).
    #[error("cancelled")]
    Cancelled,
    /// libtorch reported an error.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// An environment's own failure (the real robot's link, a refused command), kept as
    /// its crate's typed error.
    #[error(transparent)]
    Env(Box<dyn std::error::Error + Send + Sync + 'static>),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn invalid(path: &Path, field: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Invalid {
            path: path.to_path_buf(),
            field: field.into(),
            problem: problem.into(),
        }
    }

    pub(crate) fn arg(what: &'static str, problem: impl Into<String>) -> Self {
        Error::InvalidArgument {
            what,
            problem: problem.into(),
        }
    }

    /// The field a malformed-input error names, if it is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            Error::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}
