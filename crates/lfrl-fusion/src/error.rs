//! The one error type of `lfrl-fusion`.

/// Everything that can go wrong in a fusion. Messages are lowercase and carry the values and the
/// files involved; every message is complete on its own (no separate `source`), so a printer of
/// error chains shows each cause once.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// [`fuse`](crate::fuse) was called without private models.
    #[error("no private models to fuse: give at least one")]
    NoPrivates,
    /// A [`FusionConfig`](crate::FusionConfig) value outside its domain, e.g. `invalid fusion
    /// config: samples must be at least 10, got 5`. `field` names the field, so a caller can
    /// name its own source of the value instead (a command-line flag).
    #[error("invalid fusion config: {field} {reason}")]
    InvalidConfig {
        /// Field name as serde spells it (a path for nested ones), e.g. `samples`,
        /// `normalization.temperature`.
        field: &'static str,
        /// The rest of the sentence after the field name, with the value:
        /// `must be at least 10, got 5`.
        reason: String,
    },
    /// Two inputs that do not take the same observations or actions, e.g.
    /// `cannot fuse b.st with a.st: b.st has 26 inputs (..), a.st has 28 inputs (..)`.
    #[error("cannot fuse {file} with {reference}: {reason}")]
    Incompatible {
        /// The input that differs.
        file: String,
        /// The input it was compared with (the first private model).
        reference: String,
        /// Both specs, side by side.
        reason: String,
    },
    /// `Method::Fedavg` on inputs whose parameters cannot be averaged.
    #[error("fedavg averages parameters of identical networks only: {0}")]
    Fedavg(String),
    /// An input whose metadata or outputs cannot be used, e.g. a `generation` entry that is
    /// not a number, or Q-values that are not finite.
    #[error("{file}: {reason}")]
    Input {
        /// The input's name.
        file: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The observation spec names a layout the sample generator does not know.
    #[error("cannot generate samples: {0}")]
    Samples(String),
    /// Visited or mixed sampling without enough states among the inputs.
    #[error("cannot sample visited states: {0}")]
    States(String),
    /// The thread pool could not be built.
    #[error("cannot start {threads} fusion threads: {reason}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// The OS's reason.
        reason: String,
    },
    /// An error of `lfrl-rl` (model files).
    #[error(transparent)]
    Rl(#[from] lfrl_rl::Error),
    /// An error of the simulator (scene construction).
    #[error(transparent)]
    Sim(#[from] lfrl_sim::Error),
}

impl Error {
    /// An [`lfrl_rl::Error::InvalidConfig`] (the network size of `hidden`) as this crate's
    /// [`Error::InvalidConfig`]; other errors as [`Error::Rl`].
    pub(crate) fn config_of(error: lfrl_rl::Error) -> Error {
        match error {
            lfrl_rl::Error::InvalidConfig { field, reason } => Error::InvalidConfig { field, reason },
            other => Error::Rl(other),
        }
    }
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
