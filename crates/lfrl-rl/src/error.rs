//! The one error type of `lfrl-rl`.

use std::path::PathBuf;

/// Everything that can go wrong in `lfrl-rl`. Messages are lowercase and carry the values involved.
///
/// Every message is complete on its own: no variant has a separate `source`, so a printer of
/// error chains (anyhow's `{:#}`) shows each cause once.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An evaluation its observer stopped ([`EvalObserver::stop_requested`](crate::EvalObserver::stop_requested)).
    #[error("the evaluation was stopped after {episodes} episodes")]
    EvaluationStopped {
        /// Episodes finished before the stop.
        episodes: usize,
    },
    /// An I/O error on a named file, e.g. `cannot read model file m.st: No such file or directory`.
    #[error("cannot {action} {}: {error}", path.display())]
    Io {
        /// What was being done, e.g. `read model file`.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
    /// A model file that cannot be used; the message says why.
    #[error("model file {path}: {reason}")]
    Model {
        /// The model file (as given).
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A training state file (a checkpoint) is malformed, of another version, or cannot be
    /// written.
    #[error("training state {path}: {reason}")]
    State {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A model that does not fit the environment or another model.
    #[error("incompatible model: {0}")]
    Incompatible(String),
    /// A configuration value outside its domain, e.g. `invalid config: start_e must be in
    /// [0, 1], got 2`. `field` names the [`DqnConfig`](crate::DqnConfig) field (or
    /// [`EvalConfig`](crate::EvalConfig) field), so a caller can name its own source of the
    /// value instead (a command-line flag).
    #[error("invalid config: {field} {reason}")]
    InvalidConfig {
        /// Field name as serde spells it, e.g. `start_e`, `hidden`.
        field: &'static str,
        /// The rest of the sentence after the field name, with the value:
        /// `must be in [0, 1], got 2`.
        reason: String,
    },
    /// A large buffer the system would not allocate, e.g. `cannot allocate a replay buffer of
    /// 50000000 transitions of 28 inputs: 11800000000 bytes (11.8 GB): memory allocation failed`.
    #[error("cannot allocate {what}: {bytes} bytes ({}): {reason}", human_bytes(*bytes))]
    Allocation {
        /// What was being allocated.
        what: String,
        /// Bytes asked for.
        bytes: u64,
        /// The allocator's reason.
        reason: String,
    },
    /// The thread pool of [`train_parallel`](crate::train_parallel) could not be built.
    #[error("cannot build a thread pool of {threads} threads: {reason}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// The OS's reason.
        reason: String,
    },
    /// Network parameters whose vectors do not fit their layer sizes.
    #[error("invalid network parameters: {0}")]
    Params(String),
    /// An error from the simulator (arena construction).
    #[error(transparent)]
    Sim(#[from] lfrl_sim::Error),
    /// An error from candle (reference backend only).
    #[cfg(feature = "candle")]
    #[error("candle: {0}")]
    Candle(candle_core::Error),
}

#[cfg(feature = "candle")]
impl From<candle_core::Error> for Error {
    fn from(error: candle_core::Error) -> Error {
        Error::Candle(error)
    }
}

/// `1.2 GB`: `bytes` in decimal units, for messages.
pub fn human_bytes(bytes: u64) -> String {
    match bytes {
        b if b >= 1_000_000_000_000 => format!("{:.1} TB", b as f64 / 1e12),
        b if b >= 1_000_000_000 => format!("{:.1} GB", b as f64 / 1e9),
        b if b >= 1_000_000 => format!("{:.1} MB", b as f64 / 1e6),
        b => format!("{b} bytes"),
    }
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
