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
    /// A setting's value is out of its range; `key` is its dotted name within the settings
    /// checked. Loading a file places it there with [`Error::in_file`].
    #[error("`{key}`: {problem}")]
    Setting { key: String, problem: String },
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

    pub(crate) fn setting(key: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Setting {
            key: key.into(),
            problem: problem.into(),
        }
    }

    /// The same error under `prefix.` (a nested settings struct's key within its parent).
    pub(crate) fn under(self, prefix: &str) -> Self {
        match self {
            Error::Setting { key, problem } => Error::Setting {
                key: format!("{prefix}.{key}"),
                problem,
            },
            other => other,
        }
    }

    /// A settings error placed in the file it was read from: `prefix` is the settings'
    /// table there (empty at the top). Other errors are named under `prefix` as they are.
    pub fn in_file(self, path: &Path, prefix: &str) -> Self {
        let join = |key: &str| match (prefix.is_empty(), key.is_empty()) {
            (true, _) => key.to_string(),
            (false, true) => prefix.to_string(),
            (false, false) => format!("{prefix}.{key}"),
        };
        match self {
            Error::Setting { key, problem } => Error::invalid(path, join(&key), problem),
            e @ (Error::Invalid { .. } | Error::Io { .. } | Error::Cancelled) => e,
            other => Error::invalid(path, join(""), other.to_string()),
        }
    }

    /// The field a malformed-input error names, if it is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            Error::Invalid { field, .. } => Some(field),
            Error::Setting { key, .. } => Some(key),
            _ => None,
        }
    }
}
