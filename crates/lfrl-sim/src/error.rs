//! The crate's one error type.

use std::path::PathBuf;

/// Everything that can go wrong when loading an arena or building an [`Env`](crate::Env).
///
/// Errors are reported where input enters (arena files, configs), so [`Env::step`](crate::Env::step)
/// has no error path. Every message is complete on its own: no variant has a `source`, so a
/// printer of error chains (anyhow's `{:#}`) shows each cause once.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The arena TOML is malformed: bad syntax, an unknown or missing field, a wrong type.
    #[error("arena file line {line}, column {column}: {message}")]
    Parse {
        /// 1-based line of the offending text.
        line: usize,
        /// 1-based column (in characters) of the offending text.
        column: usize,
        /// The TOML/serde message, naming the field.
        message: String,
    },
    /// The arena parsed but a value is out of range or geometrically impossible.
    #[error("invalid arena `{arena}`: field `{field}`: {reason}")]
    InvalidArena {
        /// Arena name.
        arena: String,
        /// Path of the field, e.g. `obstacles[2].circle.radius`.
        field: String,
        /// What is wrong, with the values involved.
        reason: String,
    },
    /// A [`SimConfig`](crate::SimConfig) value is out of range.
    #[error("invalid sim config: field `{field}`: {reason}")]
    InvalidConfig {
        /// Field name.
        field: &'static str,
        /// What is wrong, with the value.
        reason: String,
    },
    /// [`Env::set_state`](crate::Env::set_state) got a state that cannot come from its arena.
    #[error("cannot continue an episode in arena `{arena}`: {reason}")]
    InvalidState {
        /// Arena name.
        arena: String,
        /// What is wrong.
        reason: String,
    },
    /// An arena file could not be read.
    #[error("cannot read arena file {}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why: the OS error, or the file is not a small regular file (part of the message, not
        /// a separate `source`).
        error: crate::ReadError,
    },
    /// An arena file was read but its content is bad.
    #[error("{}", file_message(path, error))]
    File {
        /// The file.
        path: PathBuf,
        /// The parse or validation error (part of the message, not a separate `source`).
        error: Box<Error>,
    },
    /// [`ArenaSpec::load`](crate::ArenaSpec::load) got neither a builtin name nor a file path.
    #[error("unknown arena `{name}`: not a builtin arena ({builtins}) and no such file{suggestion}")]
    UnknownArena {
        /// What was asked for.
        name: String,
        /// Comma-separated builtin names.
        builtins: String,
        /// `; did you mean `env2`?` for the nearest builtin name, or empty.
        suggestion: String,
    },
}

/// `arena file x.toml, line 3, column 1: ...` or `arena file x.toml: invalid arena ...`.
fn file_message(path: &std::path::Path, error: &Error) -> String {
    match error {
        Error::Parse { line, column, message } => {
            format!("arena file {}, line {line}, column {column}: {message}", path.display())
        }
        other => format!("arena file {}: {other}", path.display()),
    }
}
