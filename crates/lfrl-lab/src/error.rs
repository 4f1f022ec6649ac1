//! The one error type of `lfrl-lab`.

/// Everything that can stop an experiment. Messages are lowercase and one line; a store's or a
/// fusion's error is passed on as it is (its message names the store and the key).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An experiment that cannot go on, e.g. `training lfrl in env2 (seed 1, robot 0) failed: ..`
    /// or `a lifelong experiment needs at least one arena`.
    #[error("{0}")]
    Experiment(String),
    /// An evaluation that cannot run, e.g. `cannot evaluate: episodes must be at least 1`.
    #[error("cannot evaluate: {0}")]
    Evaluate(String),
    /// Seeds that cannot be counted out ([`seeds`](crate::seeds)).
    #[error("{0}")]
    Seeds(#[from] crate::seeds::SeedsError),
    /// The model store failed or refused a request.
    #[error(transparent)]
    Cloud(#[from] lfrl_cloud::Error),
    /// A `manifest.json` that is not one this crate wrote, e.g. `version 2 is not 1: ..`.
    #[error("{0}")]
    Manifest(String),
    /// A CSV row that cannot be written.
    #[error("cannot write a CSV row: {0}")]
    Csv(String),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
