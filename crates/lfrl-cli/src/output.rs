//! What may stand where the tool writes a file (a leaf module: commands and the episode log both
//! check their outputs with it).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

/// The file that writing `path` replaces ([`lfrl_rl::write_target`]): refuses a folder, FIFO,
/// device or socket there, saying which, e.g. `--out /dev/null is a character device, not a
/// regular file; ..`. A symlink is written through: its target must be a regular file or absent.
/// Other errors (a parent that is a file, say) are left to the caller's checks and the write.
pub fn check_target(what: &str, path: &Path) -> Result<PathBuf> {
    match lfrl_rl::write_target(path) {
        Ok(target) => Ok(target),
        Err(error) if error.kind() == std::io::ErrorKind::InvalidInput => bail!("{what} {} {error}", path.display()),
        Err(_) => Ok(path.to_path_buf()),
    }
}
