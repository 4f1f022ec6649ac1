//! Where a training job's files go: the models (`--out`), the run folder's files, the MCAP
//! recordings and metrics logs of several runs.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Result, bail};

/// Where `--mcap [FILE]` puts each run's recording: FILE (default `RUN_DIR/run.mcap`) for one
/// run; for several, FILE's stem plus `-<run>` beside it.
pub(super) fn mcap_paths(file: Option<&Path>, run_dir: &Path, names: &[String]) -> Vec<PathBuf> {
    per_run_paths(&file.map_or_else(|| run_dir.join("run.mcap"), Path::to_path_buf), names, "mcap")
}

/// A file of each run named `names`: `file` itself for one run; for several, `file`'s stem plus
/// `-<run>.<extension>` beside it (`metrics.csv` -> `metrics-env1.csv`, `metrics-env2.csv`).
pub(super) fn per_run_paths(file: &Path, names: &[String], extension: &str) -> Vec<PathBuf> {
    if names.len() == 1 {
        return vec![file.to_path_buf()];
    }
    let stem = file.file_stem().map_or_else(|| "run".into(), |s| s.to_string_lossy().into_owned());
    names.iter().map(|name| file.with_file_name(format!("{stem}-{name}.{extension}"))).collect()
}

/// Refuse a folder, FIFO, device or socket where the run folder's files go (a `--force`d
/// `--run-dir` may hold anything), before any training.
pub(super) fn check_run_files(
    run_dir: &Path,
    names: &[String],
    outputs: &[PathBuf],
    metrics: &[PathBuf],
) -> Result<()> {
    let logs = names.iter().map(|name| run_dir.join(format!("episodes-{name}.csv")));
    let files = ["config.toml", "summary.json"].map(|file| run_dir.join(file));
    for file in files.into_iter().chain(logs).chain(metrics.iter().cloned()) {
        crate::output::check_target("run folder file", &file)?;
    }
    for out in outputs {
        crate::output::check_target("model file", out)?;
    }
    Ok(())
}

pub(super) fn default_run_dir(names: &[String], seed: u64) -> PathBuf {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let mut label = names.join("+");
    if label.len() > 40 {
        label = format!("{}-models", names.len());
    }
    crate::run_dir::fresh_run_dir(&format!("{secs}-{label}-s{seed}"))
}

pub(super) fn output_paths(out: Option<&Path>, run_dir: &Path, names: &[String]) -> Result<Vec<PathBuf>> {
    // A folder (an existing one, or a path ending in `/`) takes `<arena>.st` files.
    let is_folder = |path: &Path| path.is_dir() || path.as_os_str().to_string_lossy().ends_with(['/', '\\']);
    match (out, names.len()) {
        (Some(path), 1) if !is_folder(path) => Ok(vec![path.to_path_buf()]),
        (Some(dir), n) => {
            // `x.st/`: the path names a folder; refuse it when a file is there already.
            let bare = PathBuf::from(dir.as_os_str().to_string_lossy().trim_end_matches(['/', '\\']));
            if bare.is_file() {
                bail!("--out {} names a folder, but {} is a file", dir.display(), bare.display());
            }
            if n > 1 && dir.extension().is_some_and(|e| e == "st") {
                bail!("several arenas train several models: --out must be a folder, got {}", dir.display());
            }
            Ok(names.iter().map(|n| dir.join(format!("{n}.st"))).collect())
        }
        (None, _) => Ok(names.iter().map(|n| run_dir.join(format!("{n}.st"))).collect()),
    }
}
