//! Loading arenas: the builtin arena files embedded from `arenas/`, parsing TOML text and files,
//! and validating what was parsed before it is handed out.

use std::path::Path;

use crate::arena::ArenaSpec;
use crate::error::Error;
use crate::io::read_capped_to_string;
use crate::toml_error::describe_toml_error;

/// Names of the builtin arenas, in the order of [`BUILTIN_TOML`].
const BUILTIN_NAMES: [&str; 8] = ["env1", "env2", "env3", "env4", "test1", "test2", "test3", "office"];

/// The arenas of the paper: the four ROBOTIS stages and its three test arenas.
const PAPER_NAMES: [&str; 7] = ["env1", "env2", "env3", "env4", "test1", "test2", "test3"];

/// The builtin arena files, embedded at compile time.
const BUILTIN_TOML: [&str; 8] = [
    include_str!("../../../arenas/env1.toml"),
    include_str!("../../../arenas/env2.toml"),
    include_str!("../../../arenas/env3.toml"),
    include_str!("../../../arenas/env4.toml"),
    include_str!("../../../arenas/test1.toml"),
    include_str!("../../../arenas/test2.toml"),
    include_str!("../../../arenas/test3.toml"),
    include_str!("../../../arenas/office.toml"),
];

/// Largest arena file [`ArenaSpec::from_path`] reads: 1 MiB (the builtin ones have about 2 KB).
pub const MAX_ARENA_FILE_BYTES: u64 = 1 << 20;

impl ArenaSpec {
    /// Names accepted by [`ArenaSpec::builtin`]: the four ROBOTIS stages, the paper's three
    /// test arenas and the office floor.
    pub fn builtin_names() -> &'static [&'static str] {
        &BUILTIN_NAMES
    }

    /// The builtin arenas of the paper's experiments: the four ROBOTIS stages and the three test
    /// arenas (every builtin but `office`).
    pub fn paper_names() -> &'static [&'static str] {
        &PAPER_NAMES
    }

    /// A builtin arena, parsed from the TOML embedded from `arenas/`; `None` for other names.
    pub fn builtin(name: &str) -> Option<ArenaSpec> {
        let spec = ArenaSpec::from_toml_str(ArenaSpec::builtin_source(name)?)
            .unwrap_or_else(|error| panic!("builtin arena `{name}` is invalid: {error}"));
        Some(spec)
    }

    /// The TOML file a builtin arena is parsed from, comments included; `None` for other names.
    pub fn builtin_source(name: &str) -> Option<&'static str> {
        BUILTIN_NAMES.iter().position(|builtin| *builtin == name).map(|index| BUILTIN_TOML[index])
    }

    /// Parses and validates an arena file's text.
    ///
    /// Malformed input (syntax, unknown or missing field, wrong type) gives [`Error::Parse`]
    /// with the line and the field; out-of-range values give [`Error::InvalidArena`].
    pub fn from_toml_str(text: &str) -> Result<ArenaSpec, Error> {
        let spec: ArenaSpec = toml::from_str(text).map_err(|error| {
            let (line, column, message) = describe_toml_error(text, &error);
            Error::Parse { line, column, message }
        })?;
        spec.validate()?;
        Ok(spec)
    }

    /// Reads, parses and validates an arena file; errors name the path.
    pub fn from_path(path: &Path) -> Result<ArenaSpec, Error> {
        let text = read_capped_to_string(path, MAX_ARENA_FILE_BYTES, "an arena file")
            .map_err(|error| Error::Io { path: path.to_path_buf(), error })?;
        ArenaSpec::from_toml_str(&text)
            .map_err(|error| Error::File { path: path.to_path_buf(), error: Box::new(error) })
    }

    /// A builtin name (see [`ArenaSpec::builtin_names`]) or a path to a `.toml` arena file.
    ///
    /// Anything that exists, ends in `.toml` or contains a `/` is read as a file, so a missing
    /// `some.toml` or a folder gives [`Error::Io`] naming the file; other names give
    /// [`Error::UnknownArena`] listing the builtins.
    pub fn load(name_or_path: &str) -> Result<ArenaSpec, Error> {
        if let Some(spec) = ArenaSpec::builtin(name_or_path) {
            return Ok(spec);
        }
        let path = Path::new(name_or_path);
        let looks_like_path = path.extension().is_some_and(|extension| extension == "toml")
            || name_or_path.contains('/')
            || name_or_path.contains(std::path::MAIN_SEPARATOR);
        if looks_like_path || path.exists() {
            return ArenaSpec::from_path(path);
        }
        // The nearest builtin name within two edits (`evn2` -> `env2`), as clap suggests flags.
        let nearest = BUILTIN_NAMES
            .iter()
            .map(|builtin| (strsim::damerau_levenshtein(name_or_path, builtin), builtin))
            .filter(|(distance, _)| *distance <= 2)
            .min();
        let suggestion = nearest.map_or_else(String::new, |(_, name)| format!("; did you mean `{name}`?"));
        Err(Error::UnknownArena { name: name_or_path.to_string(), builtins: BUILTIN_NAMES.join(", "), suggestion })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression: arena files were read whole whatever they were (`/dev/zero` grew without end,
    /// a FIFO blocked).
    #[test]
    fn arena_files_that_are_not_small_regular_files_are_refused() {
        let err = ArenaSpec::from_path(Path::new("/dev/zero")).unwrap_err().to_string();
        assert_eq!(err, "cannot read arena file /dev/zero: is a character device, not a regular file");
        let dir = std::env::temp_dir().join(format!("lfrl-sim-load-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("fifo.toml");
        let _ = std::fs::remove_file(&fifo);
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        let err = ArenaSpec::from_path(&fifo).unwrap_err().to_string();
        assert!(err.ends_with(": is a FIFO, not a regular file"), "{err}");
        let err = ArenaSpec::from_path(&dir).unwrap_err().to_string();
        assert!(err.ends_with(": is a directory, not a regular file"), "{err}");
        let big = dir.join("big.toml");
        std::fs::File::create(&big).unwrap().set_len(MAX_ARENA_FILE_BYTES + 1).unwrap();
        let err = ArenaSpec::from_path(&big).unwrap_err().to_string();
        assert!(err.ends_with(": the file has more than the 1048576 bytes an arena file may have"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
