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

/// Whether `--out` names a folder (an existing one, or a path ending in `/`), which takes
/// `<arena>.st` files.
pub(super) fn is_folder(path: &Path) -> bool {
    path.is_dir() || path.as_os_str().to_string_lossy().ends_with(['/', '\\'])
}

/// Warn when a model of `arena` is written under another built-in arena's name
/// (`--out private/env1.st` for an env2 run).
pub(super) fn warn_other_arena(out: &Path, arena: &str) {
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    if stem != arena && lfrl_sim::ArenaSpec::builtin(&stem).is_some() {
        eprintln!("warning: {} is named for arena {stem}, but this model is trained in {arena}", out.display());
    }
}

/// Refuse two of a job's outputs on one file: the models, the MCAP recordings, the metrics logs
/// and the run folder's own files.
pub(super) fn check_distinct(
    run_dir: &Path,
    names: &[String],
    what: &str,
    outputs: &[PathBuf],
    mcap: &[Option<PathBuf>],
    metrics: &[PathBuf],
) -> Result<()> {
    let mut all: Vec<(String, PathBuf)> = Vec::new();
    for file in ["config.toml", "summary.json"] {
        all.push(("the run folder's file".to_string(), run_dir.join(file)));
    }
    for name in names {
        all.push(("the episode log".into(), run_dir.join(format!("episodes-{name}.csv"))));
    }
    all.extend(metrics.iter().map(|m| ("the metrics log".to_string(), m.clone())));
    all.extend(outputs.iter().map(|o| (what.to_string(), o.clone())));
    all.extend(mcap.iter().flatten().map(|m| ("--mcap".to_string(), m.clone())));
    crate::output::check_distinct(&all)
}

pub(super) fn output_paths(out: Option<&Path>, run_dir: &Path, names: &[String]) -> Result<Vec<PathBuf>> {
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
