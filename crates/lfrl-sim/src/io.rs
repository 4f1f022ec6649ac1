//! Input and output files, for every crate: bounded reading of input files (arena files here,
//! model files and training states in `lfrl-rl`, config files in the CLI) and atomic writing of
//! every file the tool writes (models, states, CSV, pictures).
//!
//! Reading: a FIFO, a device or a folder is refused before it is opened, and never more than the
//! cap (plus one byte) is read, even from a file whose size lies (procfs). Writing: a temporary
//! file in the same folder, synced, then renamed, so a path holds its old content or all of the
//! new; only a regular file (or nothing) is replaced, and a symlink is written through.
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Why a file could not be read by [`read_capped`] or [`regular_file_size`]. The messages name no
/// path: the caller's error does, e.g. `cannot read arena file a.toml: is a FIFO, not a regular file`.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The OS refused, e.g. `No such file or directory (os error 2)`.
    #[error("{0}")]
    Io(std::io::Error),
    /// The path names a folder, a FIFO, a device or a socket.
    #[error("is {kind}, not a regular file")]
    NotARegularFile {
        /// What it is instead: `a directory`, `a FIFO`, `a character device`, ..
        kind: &'static str,
    },
    /// The file is larger than the cap of its kind.
    #[error("the file has more than the {max_bytes} bytes {noun} may have")]
    TooLarge {
        /// The cap, bytes.
        max_bytes: u64,
        /// The kind of file with an article, e.g. `an arena file`.
        noun: String,
    },
    /// [`read_capped_to_string`] read bytes that are not UTF-8.
    #[error("stream did not contain valid UTF-8")]
    NotUtf8,
}

/// The size of the file at `path` as its metadata gives it, if it is a regular file; a folder,
/// FIFO, device or socket is refused without being opened.
pub fn regular_file_size(path: &Path) -> Result<u64, ReadError> {
    let metadata = std::fs::metadata(path).map_err(ReadError::Io)?;
    match FileKind::not_a_regular_file(&metadata.file_type()) {
        Some(kind) => Err(ReadError::NotARegularFile { kind: kind.read_noun() }),
        None => Ok(metadata.len()),
    }
}

/// The bytes of the file at `path`, if it is a regular file of at most `max_bytes`; `noun`, the
/// kind of file with its article (`an arena file`), goes into the [`ReadError::TooLarge`] message.
/// Never more than `max_bytes + 1` bytes are read.
pub fn read_capped(path: &Path, max_bytes: u64, noun: &str) -> Result<Vec<u8>, ReadError> {
    let too_large = || ReadError::TooLarge { max_bytes, noun: noun.to_string() };
    if regular_file_size(path)? > max_bytes {
        return Err(too_large());
    }
    let mut bytes = Vec::new();
    File::open(path).map_err(ReadError::Io)?.take(max_bytes + 1).read_to_end(&mut bytes).map_err(ReadError::Io)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_large());
    }
    Ok(bytes)
}

/// [`read_capped`] for a text file: its bytes must be UTF-8.
pub fn read_capped_to_string(path: &Path, max_bytes: u64, noun: &str) -> Result<String, ReadError> {
    String::from_utf8(read_capped(path, max_bytes, noun)?).map_err(|_| ReadError::NotUtf8)
}

/// What stands at a path that is not a regular file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileKind {
    /// A folder.
    Folder,
    /// A FIFO (named pipe).
    Fifo,
    /// A character device (`/dev/zero`).
    CharDevice,
    /// A block device.
    BlockDevice,
    /// A Unix socket.
    Socket,
    /// Anything else that is not a regular file.
    Other,
}

impl FileKind {
    /// What `file_type` is if it is not a regular file; `None` for a regular file. (A symlink
    /// is [`FileKind::Other`]: callers that follow links look at the metadata of the target.)
    pub fn not_a_regular_file(file_type: &std::fs::FileType) -> Option<FileKind> {
        #[cfg(unix)]
        use std::os::unix::fs::FileTypeExt;
        if file_type.is_file() {
            return None;
        }
        if file_type.is_dir() {
            return Some(FileKind::Folder);
        }
        #[cfg(unix)]
        {
            if file_type.is_fifo() {
                return Some(FileKind::Fifo);
            }
            if file_type.is_char_device() {
                return Some(FileKind::CharDevice);
            }
            if file_type.is_block_device() {
                return Some(FileKind::BlockDevice);
            }
            if file_type.is_socket() {
                return Some(FileKind::Socket);
            }
        }
        Some(FileKind::Other)
    }

    /// The kind as a file that is read names it: `a directory`, `a FIFO`, `a character
    /// device`, ..
    pub fn read_noun(self) -> &'static str {
        match self {
            FileKind::Folder => "a directory",
            FileKind::Fifo => "a FIFO",
            other => other.write_noun(),
        }
    }

    /// The kind as a file that would be replaced names it: `a folder`, `a FIFO (named pipe)`,
    /// `a character device`, ..
    pub fn write_noun(self) -> &'static str {
        match self {
            FileKind::Folder => "a folder",
            FileKind::Fifo => "a FIFO (named pipe)",
            FileKind::CharDevice => "a character device",
            FileKind::BlockDevice => "a block device",
            FileKind::Socket => "a socket",
            FileKind::Other => "not a regular file",
        }
    }
}

/// The folder a file goes into (`.` for a bare file name).
pub fn folder_of(path: &Path) -> &Path {
    path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// Write `bytes` to `path` atomically: to a temporary file `.<name>.<pid>-<n>.tmp` in the same
/// folder (which must exist), synced, then renamed over `path`. So `path` holds either its old
/// content or all of `bytes`, and on failure the temporary file is removed. The name is unique
/// per process and call, so concurrent writes never share a temporary file.
///
/// `path` must be a regular file or absent ([`write_target`]): a folder, FIFO, device or socket
/// there is refused, never replaced. A symlink is written through, as `cp` and `>` do: its target
/// gets the new content and the link stays. Temporary files of the target left by killed
/// processes are removed first ([`remove_stale_temporaries`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    write_atomic_with(path, |tmp| File::create(tmp).and_then(|mut file| file.write_all(bytes)))
}

/// [`write_atomic`] for content that `write` puts into the temporary file it is given (a
/// serializer that writes to a path): the file is then synced and renamed over `path`, or
/// removed when anything failed.
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&Path) -> std::io::Result<()>) -> std::io::Result<()> {
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let target = write_target(path)?;
    let path = target.as_path();
    let dir = folder_of(path);
    let name = path.file_name().unwrap_or("out".as_ref());
    remove_stale_temporaries(dir, name);
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    tmp_name.push(format!(".{}-{n}.tmp", std::process::id()));
    let tmp = dir.join(tmp_name);
    let written = write(&tmp)
        .and_then(|()| File::open(&tmp).and_then(|file| file.sync_all()))
        .and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// The most symlinks [`write_target`] follows (Linux's own limit is 40).
const MAX_SYMLINKS: usize = 40;

/// The file a write to `path` replaces: `path` itself when it is a regular file or absent; for a
/// symlink, the file it points to (followed to the end, which may be absent). Refused, with an
/// [`InvalidInput`](std::io::ErrorKind::InvalidInput) error saying what is there: a folder, a
/// FIFO, a device, a socket, or a symlink loop.
pub fn write_target(path: &Path) -> std::io::Result<PathBuf> {
    let mut target = path.to_path_buf();
    for _ in 0..=MAX_SYMLINKS {
        let file_type = match std::fs::symlink_metadata(&target) {
            Ok(metadata) => metadata.file_type(),
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(target),
            Err(error) => return Err(error),
        };
        if file_type.is_symlink() {
            let link = std::fs::read_link(&target)?;
            target = folder_of(&target).join(link);
            continue;
        }
        let Some(kind) = FileKind::not_a_regular_file(&file_type) else { return Ok(target) };
        let what = kind.write_noun();
        let reason = if target == path {
            format!("is {what}, not a regular file; lfrl only replaces regular files")
        } else {
            format!("is a symlink to {}, which is {what}, not a regular file", target.display())
        };
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, reason));
    }
    let reason = format!("is a symlink that leads through more than {MAX_SYMLINKS} links");
    Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, reason))
}

/// Remove the temporary files of [`write_atomic`] for `name` in `dir` that processes no longer
/// running left behind (killed mid-write): exactly the regular files `.<name>.<pid>-<n>.tmp`
/// whose `<pid>` is no live process on this machine. Temporaries of live processes (this one
/// included) are kept; on platforms without a liveness check (not Unix) none are removed.
/// Failures are ignored: the cleanup is a courtesy, the write does not depend on it.
pub fn remove_stale_temporaries(dir: &Path, name: &std::ffi::OsStr) {
    let Some(name) = name.to_str() else { return };
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(pid) = file_name.to_str().and_then(|file| temporary_pid(file, name)) else { continue };
        if process_is_gone(pid) && entry.file_type().is_ok_and(|t| t.is_file()) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// The `<pid>` of `.<name>.<pid>-<n>.tmp`, or `None` for any other file name.
fn temporary_pid(file: &str, name: &str) -> Option<i32> {
    let rest = file.strip_prefix('.')?.strip_prefix(name)?.strip_prefix('.')?.strip_suffix(".tmp")?;
    let (pid, n) = rest.split_once('-')?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if !digits(pid) || !digits(n) {
        return None;
    }
    pid.parse().ok().filter(|&pid: &i32| pid > 0)
}

/// Whether no process `pid` runs on this machine (`kill(pid, 0)` fails with `ESRCH`).
#[cfg(unix)]
fn process_is_gone(pid: i32) -> bool {
    // SAFETY: signal 0 sends nothing; it only asks whether `pid` (> 0: one process) exists.
    let result = unsafe { libc::kill(pid, 0) };
    result != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH)
}

/// Without a liveness check, every process counts as running: nothing is removed.
#[cfg(not(unix))]
fn process_is_gone(_pid: i32) -> bool {
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_over_the_cap_are_refused_naming_the_noun() {
        let dir = std::env::temp_dir().join(format!("lfrl-sim-read-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("five.txt");
        std::fs::write(&path, "12345").unwrap();
        assert_eq!(read_capped(&path, 5, "a test file").unwrap(), b"12345");
        let err = read_capped(&path, 4, "a test file").unwrap_err().to_string();
        assert_eq!(err, "the file has more than the 4 bytes a test file may have");
        std::fs::write(&path, [0xff, 0xfe]).unwrap();
        let err = read_capped_to_string(&path, 4, "a test file").unwrap_err().to_string();
        assert_eq!(err, "stream did not contain valid UTF-8");
        let err = read_capped(&dir, 4, "a test file").unwrap_err().to_string();
        assert_eq!(err, "is a directory, not a regular file");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// `/dev/zero` says it has 0 bytes and never ends: it is refused without being opened.
    #[cfg(unix)]
    #[test]
    fn devices_are_refused_before_they_are_read() {
        let err = read_capped(Path::new("/dev/zero"), 4, "a test file").unwrap_err().to_string();
        assert_eq!(err, "is a character device, not a regular file");
    }

    /// A FIFO made in `dir` (never a system file).
    #[cfg(unix)]
    fn fifo_in(dir: &Path) -> PathBuf {
        let fifo = dir.join("pipe.st");
        let status = std::process::Command::new("mkfifo").arg(&fifo).status().expect("run mkfifo");
        assert!(status.success());
        fifo
    }

    #[test]
    fn a_folder_is_not_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let err = write_atomic(dir.path(), b"x").unwrap_err().to_string();
        assert!(err.starts_with("is a folder, not a regular file"), "{err}");
        assert_eq!(folder_of(Path::new("m.st")), Path::new("."));
        assert_eq!(folder_of(Path::new("a/m.st")), Path::new("a"));
    }

    /// Regression: a symlink at `--out` was replaced by a regular file; it is written through.
    #[cfg(unix)]
    #[test]
    fn out_replaces_whatever_is_at_the_path_a_symlink_is_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let (target, link) = (dir.path().join("target.st"), dir.path().join("link.st"));
        std::fs::write(&target, b"old").unwrap();
        std::os::unix::fs::symlink("target.st", &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link stays");
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        // A dangling link: its target is created.
        std::fs::remove_file(&target).unwrap();
        write_atomic(&link, b"again").unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"again");
        // A link to a FIFO is refused, naming the FIFO.
        let fifo = fifo_in(dir.path());
        let to_fifo = dir.path().join("to-fifo.st");
        std::os::unix::fs::symlink(&fifo, &to_fifo).unwrap();
        let err = write_atomic(&to_fifo, b"x").unwrap_err().to_string();
        assert_eq!(
            err,
            format!("is a symlink to {}, which is a FIFO (named pipe), not a regular file", fifo.display())
        );
        // A loop is refused.
        std::os::unix::fs::symlink("loop-b", dir.path().join("loop-a")).unwrap();
        std::os::unix::fs::symlink("loop-a", dir.path().join("loop-b")).unwrap();
        let err = write_atomic(&dir.path().join("loop-a"), b"x").unwrap_err().to_string();
        assert!(err.contains("more than 40 links"), "{err}");
    }

    /// A PID no process has: above the kernel's largest.
    fn dead_pid() -> u64 {
        let max = std::fs::read_to_string("/proc/sys/kernel/pid_max").ok().and_then(|s| s.trim().parse().ok());
        max.unwrap_or(4_194_304) + 1
    }

    /// Regression: temporary files of a killed write were never cleaned.
    #[cfg(unix)]
    #[test]
    fn temporary_files_left_by_a_kill_are_removed_when_the_target_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let stale = dir.path().join(format!(".m.st.{}-0.tmp", dead_pid()));
        let live = dir.path().join(format!(".m.st.{}-7.tmp", std::process::id()));
        let other = [format!(".m.st.{}-0.tmp.keep", dead_pid()), format!(".n.st.{}-0.tmp", dead_pid())];
        for path in [&stale, &live].into_iter().cloned().chain(other.iter().map(|o| dir.path().join(o))) {
            std::fs::write(path, b"half a model").unwrap();
        }
        write_atomic(&dir.path().join("m.st"), b"model").unwrap();
        assert!(!stale.exists(), "the dead process's temporary file is removed");
        assert!(live.exists(), "a live process's temporary file is kept");
        assert!(other.iter().all(|o| dir.path().join(o).exists()), "other names are kept");
        assert_eq!(temporary_pid(".m.st.12-3.tmp", "m.st"), Some(12));
        for name in [
            ".m.st.-3.tmp",
            ".m.st.12-.tmp",
            ".m.st.0-1.tmp",
            ".m.st.1x-1.tmp",
            "m.st.12-3.tmp",
            ".m.st.99999999999-1.tmp",
        ] {
            assert_eq!(temporary_pid(name, "m.st"), None, "{name}");
        }
    }
}
