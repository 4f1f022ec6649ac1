//! What may stand where the tool writes a file, and writing it (a leaf module: commands, the
//! episode log and the MCAP files check and write their outputs with it): the anyhow face of
//! `lfrl_sim`'s I/O module (`write_target`, `write_atomic`, `folder_of`), with the flag named.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use lfrl_sim::folder_of;

/// The file that writing `path` replaces ([`lfrl_sim::write_target`]): refuses a folder, FIFO,
/// device or socket there, saying which, e.g. `--out /dev/null is a character device, not a
/// regular file; ..`. A symlink is written through: its target must be a regular file or absent.
/// Other errors (a parent that is a file, say) are left to the caller's checks and the write.
pub fn check_target(what: &str, path: &Path) -> Result<PathBuf> {
    match lfrl_sim::write_target(path) {
        Ok(target) => Ok(target),
        Err(error) if error.kind() == std::io::ErrorKind::InvalidInput => bail!("{what} {} {error}", path.display()),
        Err(_) => Ok(path.to_path_buf()),
    }
}

/// Create `path`'s folder and write `bytes` to it atomically ([`lfrl_sim::write_atomic`]: a
/// temporary file in the same folder, then a rename; never a half-written `path`). A folder, FIFO,
/// device or socket at `path` is refused; a symlink is written through to its target.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = folder_of(path);
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create folder {}", dir.display()))?;
    lfrl_sim::write_atomic(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

/// Make sure a file can be created at `path` before hours of work go into it: what is there must
/// be a regular file or nothing (a symlink counts as its target, [`check_target`]); create its
/// folder and a (removed) probe file there. `what` names the flag, e.g. `--out`.
pub fn check_writable(what: &str, path: &Path) -> Result<()> {
    if path.file_name().is_none() {
        bail!("{what} {:?} is not a file name", path.display().to_string());
    }
    if path.is_dir() {
        bail!("{what} {} is a folder; give a file name", path.display());
    }
    let target = check_target(what, path)?;
    let dir = folder_of(&target);
    // The folders of `path` are made; those of a symlink's target are the link's business.
    if target != path && !dir.is_dir() {
        bail!("{what} {} is a symlink to {}, whose folder does not exist", path.display(), target.display());
    }
    if let Some(file) = dir.ancestors().find(|a| a.exists()).filter(|a| !a.is_dir()) {
        bail!("{what} {}: {} is a file, not a folder", path.display(), file.display());
    }
    if let Err(error) = std::fs::create_dir_all(dir) {
        bail!("{what} {}: cannot create folder {}: {error}", path.display(), dir.display());
    }
    let probe = dir.join(format!(".lfrl-probe-{}", std::process::id()));
    match std::fs::OpenOptions::new().write(true).create_new(true).open(&probe) {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(error) if error.kind() == std::io::ErrorKind::AlreadyExists => Ok(()),
        Err(error) => bail!("{what} {}: cannot write into folder {}: {error}", path.display(), dir.display()),
    }
}
