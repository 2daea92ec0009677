use std::path::PathBuf;

/// Everything that can go wrong in kisgmm-session.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Engine(#[from] kisgmm_core::Error),
    #[error(transparent)]
    Sim(#[from] kisgmm_sims::Error),
    #[error(transparent)]
    Robot(#[from] kisgmm_robots::Error),
    /// A file or folder cannot be read or written.
    #[error("cannot access {}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A job was asked for something it cannot do (names the setting at fault).
    #[error("{what}: {problem}")]
    Invalid { what: String, problem: String },
    /// A rerun recording could not be opened or written.
    #[error("rerun recording: {0}")]
    Recording(String),
    /// The job's thread stopped without a result (a panic inside the engine).
    #[error("the job stopped unexpectedly: {0}")]
    Crashed(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn invalid(what: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Invalid {
            what: what.into(),
            problem: problem.into(),
        }
    }

    /// Whether the job was cancelled (what it finished is on disk, and it can resume).
    pub fn is_cancelled(&self) -> bool {
        matches!(
            self,
            Error::Engine(kisgmm_core::Error::Cancelled)
                | Error::Sim(kisgmm_sims::Error::Core(kisgmm_core::Error::Cancelled))
        )
    }

    /// The message with every cause, as one line.
    pub fn chain(&self) -> String {
        let mut msg = self.to_string();
        let mut source = std::error::Error::source(self);
        while let Some(s) = source {
            let text = s.to_string();
            if !msg.contains(&text) {
                msg.push_str(": ");
                msg.push_str(&text);
            }
            source = s.source();
        }
        msg
    }
}
