//! Bounded reading of input files: arena files here, model files in `lfrl-rl`, config files in
//! the CLI. A FIFO, a device or a folder is refused before it is opened, and never more than the
//! cap (plus one byte) is read, even from a file whose size lies (procfs).

use std::fs::File;
use std::io::Read;
use std::path::Path;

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
    match not_a_regular_file(&metadata.file_type()) {
        Some(kind) => Err(ReadError::NotARegularFile { kind }),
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

/// What a file type is if it is not a regular file: `a directory`, `a FIFO`, `a character
/// device`, ..; `None` for a regular file.
fn not_a_regular_file(file_type: &std::fs::FileType) -> Option<&'static str> {
    #[cfg(unix)]
    use std::os::unix::fs::FileTypeExt;
    if file_type.is_file() {
        return None;
    }
    if file_type.is_dir() {
        return Some("a directory");
    }
    #[cfg(unix)]
    {
        if file_type.is_fifo() {
            return Some("a FIFO");
        }
        if file_type.is_char_device() {
            return Some("a character device");
        }
        if file_type.is_block_device() {
            return Some("a block device");
        }
        if file_type.is_socket() {
            return Some("a socket");
        }
    }
    Some("not a regular file")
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
}
