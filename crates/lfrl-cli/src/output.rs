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
/// be a regular file or nothing (a symlink counts as its target, [`check_target`]), and its
/// folder must exist and take a (removed) probe file. No folder is made: a missing one is an
/// error naming it. `what` names the flag, e.g. `--out`.
pub fn check_writable(what: &str, path: &Path) -> Result<()> {
    check_writable_in(what, path, &[])
}

/// [`check_writable`] for a command that makes the folders `made` itself (a run folder, an
/// `--out DIR/`): `path` may lie in one of them before it exists; the nearest existing folder
/// above it takes the probe then.
pub fn check_writable_in(what: &str, path: &Path, made: &[&Path]) -> Result<()> {
    if path.file_name().is_none() {
        bail!("{what} {:?} is not a file name", path.display().to_string());
    }
    if path.is_dir() {
        bail!("{what} {} is a folder; give a file name", path.display());
    }
    let target = check_target(what, path)?;
    let dir = folder_of(&target);
    if target != path && !dir.is_dir() {
        bail!("{what} {} is a symlink to {}, whose folder does not exist", path.display(), target.display());
    }
    if let Some(file) = dir.ancestors().find(|a| a.exists()).filter(|a| !a.is_dir()) {
        bail!("{what} {}: {} is a file, not a folder", path.display(), file.display());
    }
    let probe_dir = if dir.is_dir() {
        dir
    } else if made.iter().any(|m| same_path(m, dir)) {
        dir.ancestors().find(|a| a.is_dir()).unwrap_or(Path::new("."))
    } else {
        bail!(
            "{what} {}: folder {} does not exist; make it first (mkdir -p {}), or give a path in an existing folder",
            path.display(),
            dir.display(),
            dir.display()
        );
    };
    let probe = probe_dir.join(format!(".lfrl-probe-{}", std::process::id()));
    match std::fs::OpenOptions::new().write(true).create_new(true).open(&probe) {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(error) if error.kind() == std::io::ErrorKind::AlreadyExists => Ok(()),
        Err(error) => bail!("{what} {}: cannot write into folder {}: {error}", path.display(), probe_dir.display()),
    }
}

/// The one rule for an output file the user names or may have put there (the models of
/// `train`, `transfer`, `fuse` and `download`, `--mcap`, `plot --out`): [`check_writable_in`],
/// then an existing file is kept unless `force` (`--force`).
pub fn check_replaceable(what: &str, path: &Path, force: bool, made: &[&Path]) -> Result<()> {
    check_writable_in(what, path, made)?;
    // A symlink counts as its target: a dangling one replaces nothing.
    if !force && std::fs::metadata(path).is_ok() {
        bail!("{what} {} already exists; give a new file name, or --force to replace it", path.display());
    }
    Ok(())
}

/// Refuse two outputs of one command on one file (`--out x.st --mcap x.st`, `--out
/// R/summary.json` beside the run folder R), before any work: each `(what, path)` names the
/// output, e.g. `("--mcap", ..)`.
pub fn check_distinct(outputs: &[(String, PathBuf)]) -> Result<()> {
    for (i, (what_a, a)) in outputs.iter().enumerate() {
        if let Some((what_b, b)) = outputs[..i].iter().find(|(_, b)| same_path(a, b)) {
            bail!(
                "{what_b} {} and {what_a} {} are the same file: one would overwrite the other; give each its own path",
                b.display(),
                a.display()
            );
        }
    }
    Ok(())
}

/// Whether `a` and `b` name one file: the same absolute path once `.` and `..` are resolved
/// lexically and an existing folder's symlinks are followed.
pub fn same_path(a: &Path, b: &Path) -> bool {
    resolved(a) == resolved(b)
}

/// `path` relative to `folder` when it lies inside it (both resolved as [`same_path`] does).
pub fn relative_inside(path: &Path, folder: &Path) -> Option<PathBuf> {
    let relative = resolved(path).strip_prefix(resolved(folder)).ok()?.to_path_buf();
    (!relative.as_os_str().is_empty()).then_some(relative)
}

fn resolved(path: &Path) -> PathBuf {
    let absolute = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut lexical = PathBuf::new();
    for part in absolute.components() {
        match part {
            std::path::Component::ParentDir => {
                lexical.pop();
            }
            std::path::Component::CurDir => {}
            other => lexical.push(other),
        }
    }
    match (lexical.parent().and_then(|p| p.canonicalize().ok()), lexical.file_name()) {
        (Some(parent), Some(name)) => parent.join(name),
        _ => lexical,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_path_sees_through_dots_and_trailing_separators() {
        assert!(same_path(Path::new("a/./b.st"), Path::new("a/b.st")));
        assert!(same_path(Path::new("a/c/../b.st"), Path::new("a/b.st")));
        assert!(!same_path(Path::new("a/b.st"), Path::new("a/b.mcap")));
        let outputs =
            vec![("--out".to_string(), PathBuf::from("x.st")), ("--mcap".to_string(), PathBuf::from("./x.st"))];
        let error = check_distinct(&outputs).unwrap_err().to_string();
        assert!(error.contains("--out x.st and --mcap ./x.st are the same file"), "{error}");
    }
}
