//! The one error type of `lfrl-cloud`.

/// Everything that can go wrong with a model store. Messages are lowercase, one line, and carry
/// the store's address and the object's key; they never hold credentials (the address is shown
/// without a user or password, and secrets are masked in the backend's messages).
///
/// Every message is complete on its own: no variant has a separate `source`, so a printer of
/// error chains (anyhow's `{:#}`) shows each cause once.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An address that is no store this crate can open, e.g. `unsupported store address
    /// "gs://b": use a folder, file://, s3:// or memory://`.
    #[error("unsupported store address {url:?}: {reason}")]
    Address {
        /// The address (credentials removed).
        url: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading a local store that does not exist: `no store at runs/store`.
    #[error("no store at {path}")]
    NoStore {
        /// The folder, as given.
        path: String,
    },
    /// A location that holds something else than a model store, e.g. `runs/x is not an lfrl
    /// store: it holds other files and no store.json`.
    #[error("{url} is not an lfrl store: {reason}")]
    NotAStore {
        /// The store's address.
        url: String,
        /// Why not.
        reason: String,
    },
    /// The S3 settings are incomplete, e.g. no credentials.
    #[error("cannot open {url}: {reason}")]
    Settings {
        /// The store's address.
        url: String,
        /// What is missing.
        reason: String,
    },
    /// A key or a hash that this crate would not build a key from, e.g. `invalid sha256
    /// "abc": expected 64 lowercase hex digits`.
    #[error("{0}")]
    InvalidKey(String),
    /// The store failed or refused a request (unreachable, missing bucket, wrong credentials,
    /// I/O error).
    #[error("store {url}: cannot {action} {key}: {reason}")]
    Backend {
        /// The store's address.
        url: String,
        /// What was being done, e.g. `read`, `write`, `list`.
        action: &'static str,
        /// The object's key, or the listed prefix.
        key: String,
        /// The backend's reason (secrets masked), made one line.
        reason: String,
    },
    /// An operation that did not finish within [`OPERATION_TIMEOUT`](crate::OPERATION_TIMEOUT).
    #[error("store {url}: cannot {action} {key}: no answer within {seconds} s")]
    Timeout {
        /// The store's address.
        url: String,
        /// What was being done.
        action: &'static str,
        /// The object's key, or the listed prefix.
        key: String,
        /// The time limit, in seconds.
        seconds: u64,
    },
    /// An object that is not there.
    #[error("store {url}: {key} not found")]
    NotFound {
        /// The store's address.
        url: String,
        /// The object's key.
        key: String,
    },
    /// An object larger than the reader accepts; nothing of it was read.
    #[error("store {url}: {key} has {size} bytes, more than the {max} allowed")]
    TooLarge {
        /// The store's address.
        url: String,
        /// The object's key.
        key: String,
        /// Its size.
        size: u64,
        /// The cap.
        max: u64,
    },
    /// Something that is not an object where an object should be, in a folder store: a folder,
    /// a FIFO, a device. It is never opened (a FIFO would block), and never removed.
    #[error("store {url}: {key} is not an object but {kind}: remove it by hand")]
    NotAnObject {
        /// The store's address.
        url: String,
        /// The key.
        key: String,
        /// What stands there, e.g. `a FIFO (named pipe)`.
        kind: &'static str,
    },
    /// An object in the store that is not what its key says: a truncated or foreign file, a
    /// non-finite value, a tensor hash other than its name. An evolver skips it and records
    /// why ([`Store::put_refused`](crate::Store::put_refused)).
    #[error("store {url}: {key} is corrupt: {reason}")]
    Corrupt {
        /// The store's address.
        url: String,
        /// The object's key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A model refused before anything was written, e.g. `model refused: a shared model
    /// (upload is for private models)`.
    #[error("model refused: {0}")]
    Refused(String),
    /// A robot's key file that cannot be used, e.g. `key file tb3-a.pub: a public key (-----BEGIN
    /// PUBLIC KEY-----), where the robot's secret key is expected`. The message never holds
    /// the key itself.
    #[error("key file {file}: {reason}")]
    KeyFile {
        /// The file, as given.
        file: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An enrollment refused, e.g. `cannot enroll: robot tb3-a is enrolled with another key`.
    #[error("cannot enroll: {0}")]
    Enroll(String),
    /// A readmission refused before any refusal was lifted, e.g. `cannot readmit: private
    /// 1fd0.. is not refused` ([`Store::readmit`](crate::Store::readmit)).
    #[error("cannot readmit: {0}")]
    Readmit(String),
    /// An evolution that cannot go on, e.g. `cannot evolve: min_privates must be at least 1`.
    #[error("cannot evolve: {0}")]
    Evolve(String),
    /// An evaluation that cannot run, e.g. `cannot evaluate: generation 2 in env1: model expects
    /// a laser range of 3.5 m, environment has 2 m`.
    #[error("cannot evaluate: {0}")]
    Evaluate(String),
    /// The fusion failed (an invalid fusion config, or an input that cannot be fused).
    #[error(transparent)]
    Fusion(#[from] lfrl_fusion::Error),
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
