//! Run and output folders: `config.toml` ([`RunConfig`]), fresh folder names, and the checks
//! that keep a run from writing over another's files or its own inputs.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use lfrl_rl::DqnConfig;
use lfrl_sim::SimConfig;
use serde::{Deserialize, Serialize};

/// The resolved configuration of a run, written to `config.toml` before step 0.
#[derive(Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// DQN hyperparameters.
    pub dqn: DqnConfig,
    /// Simulator settings.
    pub sim: SimConfig,
}

/// `--config`'s [dqn] and [sim] tables, or the defaults.
pub fn read_config(path: Option<&Path>) -> Result<RunConfig> {
    match path {
        Some(path) => crate::inputs::read_toml::<RunConfig>("config", path),
        None => Ok(RunConfig::default()),
    }
}

/// The simulator settings of `--config` (a run's `config.toml`; its `[dqn]` table is parsed,
/// unknown keys refused, but not used), or the defaults.
pub fn sim_config(config: Option<&Path>) -> Result<SimConfig> {
    Ok(read_config(config)?.sim)
}

/// `runs/<name>`, or `runs/<name>-2`, `-3`, .. when it exists (runs started in the same second).
pub fn fresh_run_dir(name: &str) -> PathBuf {
    (1..)
        .map(|k| Path::new("runs").join(if k == 1 { name.to_string() } else { format!("{name}-{k}") }))
        .find(|dir| !dir.exists())
        .expect("an unused folder name")
}

/// Refuse an output file that is one of `inputs` (by any path to it): it would be overwritten.
pub fn check_not_an_input(what: &str, out: &Path, inputs: &[&Path]) -> Result<()> {
    let Ok(out_canonical) = std::fs::canonicalize(out) else {
        return Ok(()); // not there yet, so not an input
    };
    if let Some(input) = inputs.iter().find(|i| std::fs::canonicalize(i).is_ok_and(|c| c == out_canonical)) {
        bail!("{what} {} is also an input ({}); write to another file", out.display(), input.display());
    }
    Ok(())
}

/// Refuse a run or output folder that holds anything, unless `force` (`--force`): a second run
/// would overwrite some of the first one's files and leave others, a mix of two runs. `what`
/// names the flag, e.g. `--run-dir`.
pub fn check_fresh_folder(what: &str, dir: &Path, force: bool) -> Result<()> {
    let metadata = match std::fs::metadata(dir) {
        Ok(metadata) => metadata,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(error) => bail!("{what} {}: {error}", dir.display()),
    };
    if !metadata.is_dir() {
        bail!("{what} {} is a file, not a folder", dir.display());
    }
    let mut entries = std::fs::read_dir(dir).with_context(|| format!("cannot read folder {}", dir.display()))?;
    if !force && entries.next().is_some() {
        bail!(
            "{what} {} is not empty (a previous run's files?); give a new folder, or --force to write into it",
            dir.display()
        );
    }
    Ok(())
}

/// The lock file of a run folder that a training process holds ([`lock`]).
pub const LOCK_FILE: &str = "lfrl.lock";

/// Take the run folder's lock for as long as the returned file lives: an OS file lock on
/// `dir/lfrl.lock`, released when the process ends, however it ends. A second process that
/// trains in the same folder (two `train --resume R` at once) is refused.
pub fn lock(dir: &Path) -> Result<std::fs::File> {
    let path = dir.join(LOCK_FILE);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("cannot open the run folder's lock file {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => bail!(
            "run folder {} is in use: another lfrl process trains in it (it holds {}); wait for it to end",
            dir.display(),
            path.display()
        ),
        Err(std::fs::TryLockError::Error(error)) => {
            Err(error).with_context(|| format!("cannot lock the run folder's lock file {}", path.display()))
        }
    }
}
