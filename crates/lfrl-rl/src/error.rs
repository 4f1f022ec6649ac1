//! The one error type of `lfrl-rl`.

use std::path::PathBuf;

/// Everything that can go wrong in `lfrl-rl`. Messages are lowercase and carry the values involved.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An I/O error on a named file.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A model file that cannot be used; the message says why.
    #[error("model file {path}: {reason}")]
    Model { path: String, reason: String },
    /// A model that does not fit the environment or another model.
    #[error("incompatible model: {0}")]
    Incompatible(String),
    /// A configuration value outside its domain.
    #[error("invalid config: {0}")]
    Config(String),
    /// An error from the simulator (arena construction).
    #[error(transparent)]
    Sim(#[from] lfrl_sim::Error),
    /// An error from candle (reference backend only).
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
