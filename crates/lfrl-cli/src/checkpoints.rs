//! `lfrl train --checkpoint-every N` and `lfrl train --resume RUN_DIR`: where a run folder keeps
//! its checkpoints, and the part of the training observer that writes them.
//!
//! `RUN_DIR/checkpoints/<run>-<step>.st` is the model after `step` steps (a model file like any
//! other), one per checkpoint; `RUN_DIR/checkpoints/<run>.state` is the whole training state of
//! the latest one ([`lfrl_rl::TrainState`]), replaced each time, also written when a signal stops
//! the run, and removed when the run finishes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use lfrl_rl::Checkpoint;
use serde::{Deserialize, Serialize};

/// The run folder's subfolder of checkpoints.
pub const FOLDER: &str = "checkpoints";

/// `RUN_DIR/checkpoints/<run>.state`.
pub fn state_path(run_dir: &Path, run: &str) -> PathBuf {
    run_dir.join(FOLDER).join(format!("{run}.state"))
}

/// `RUN_DIR/checkpoints/<run>-<step>.st`.
pub fn model_path(run_dir: &Path, run: &str, step: u64) -> PathBuf {
    run_dir.join(FOLDER).join(format!("{run}-{step}.st"))
}

/// The entries a training state carries for `lfrl train --resume`, beside the run's request
/// (the state's `extra` entry, JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResumeEntries {
    /// The run's name (`env2`, `env2-1`).
    pub name: String,
    /// Where its model goes, as given.
    pub out: PathBuf,
    /// The same, absolute (a resume from another folder writes there).
    pub out_absolute: PathBuf,
    /// Where the model goes relative to the run folder, when it lies inside it: a resumed
    /// run writes there, in the folder it resumes, wherever that folder now is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub out_in_run: Option<PathBuf>,
    /// Evaluation episodes after training.
    pub eval_episodes: usize,
    /// `--upload`'s store, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upload: Option<String>,
    /// `--robot`, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    /// `--key`, absolute, if any: the resumed run reads the key again to sign its uploads.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key: Option<PathBuf>,
    /// `--checkpoint-every`, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_every: Option<u64>,
    /// The run's metrics log, a file name in the run folder (`metrics.csv`, `metrics-env2.csv`).
    pub metrics: String,
    /// `--tensorboard`: the run's event file, relative to the run folder when inside it, else
    /// absolute.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tensorboard: Option<PathBuf>,
    /// The lfrl version that wrote the state.
    pub lfrl_version: String,
}

impl ResumeEntries {
    /// The event file of a run resumed from `run_dir` (`--tensorboard`), if it had one; a
    /// relative path that would leave the run folder is refused.
    pub fn tensorboard(&self, run_dir: &Path) -> std::result::Result<Option<PathBuf>, String> {
        let Some(file) = &self.tensorboard else { return Ok(None) };
        if file.is_absolute() {
            return Ok(Some(file.clone()));
        }
        if file.as_os_str().is_empty() || !file.components().all(|c| matches!(c, std::path::Component::Normal(_))) {
            return Err(format!("its event file {} leaves the run folder", file.display()));
        }
        Ok(Some(run_dir.join(file)))
    }

    /// Where the model of a run resumed from `run_dir` goes: inside `run_dir` when it was inside
    /// the run folder (`out_in_run`); else the path as given, unless resumed from another
    /// working folder (then the absolute one). A `metrics` or `out_in_run` that would leave the
    /// run folder is refused.
    pub fn out(&self, run_dir: &Path) -> std::result::Result<PathBuf, String> {
        let inside = |path: &Path| {
            !path.as_os_str().is_empty() && path.components().all(|c| matches!(c, std::path::Component::Normal(_)))
        };
        if !inside(Path::new(&self.metrics)) || Path::new(&self.metrics).components().count() != 1 {
            return Err(format!("its metrics log {:?} is not a file name in the run folder", self.metrics));
        }
        if let Some(relative) = &self.out_in_run {
            if !inside(relative) {
                return Err(format!("its model path {} leaves the run folder", relative.display()));
            }
            return Ok(run_dir.join(relative));
        }
        Ok(self.given_out())
    }

    fn given_out(&self) -> PathBuf {
        if std::path::absolute(&self.out).ok().as_ref() != Some(&self.out_absolute) {
            self.out_absolute.clone()
        } else {
            self.out.clone()
        }
    }
}

/// What a run's checkpoints cost, for its summary.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CheckpointRecord {
    /// Training states written (every `--checkpoint-every` steps, and at a stop).
    pub saved: u64,
    /// The step of the latest.
    pub last_step: u64,
    /// `RUN_DIR/checkpoints/<run>.state` of the latest; removed when the run finished.
    pub state: String,
    /// Its size in bytes.
    pub state_bytes: u64,
    /// Mean seconds a checkpoint took (the state and the model file).
    pub mean_s: f64,
    /// The longest.
    pub max_s: f64,
}

/// Writes a run's checkpoints: every `every` steps (the model and the state), and the state
/// when a signal stops the run.
pub struct CheckpointWriter {
    run_dir: PathBuf,
    run: String,
    every: Option<u64>,
    entries: ResumeEntries,
    /// `checkpoint_due` said yes: the next checkpoint is a periodic one (else a stop's).
    due: bool,
    record: CheckpointRecord,
    total_s: f64,
    /// The first failure.
    error: Option<anyhow::Error>,
}

impl CheckpointWriter {
    /// A writer for run `run` of `run_dir`, every `every` steps (`None`: only at a stop), whose
    /// states carry `entries`.
    pub fn new(run_dir: &Path, run: &str, every: Option<u64>, entries: ResumeEntries) -> CheckpointWriter {
        CheckpointWriter {
            run_dir: run_dir.to_path_buf(),
            run: run.to_string(),
            every,
            entries,
            due: false,
            record: CheckpointRecord::default(),
            total_s: 0.0,
            error: None,
        }
    }

    /// Whether to take a checkpoint after `steps_done` steps.
    pub fn due(&mut self, steps_done: u64) -> bool {
        self.due = self.every.is_some_and(|every| steps_done.is_multiple_of(every));
        self.due
    }

    /// Write the checkpoint: the state, and for a periodic one the model. The line to show, or
    /// the error (kept for [`CheckpointWriter::finish`] too).
    pub fn save(&mut self, checkpoint: &Checkpoint<'_>) -> std::result::Result<String, String> {
        let started = Instant::now();
        let step = checkpoint.steps_done();
        let periodic = std::mem::take(&mut self.due);
        match self.write(checkpoint, periodic) {
            Ok(bytes) => {
                let seconds = started.elapsed().as_secs_f64();
                self.total_s += seconds;
                let state = state_path(&self.run_dir, &self.run);
                self.record.saved += 1;
                self.record.last_step = step;
                self.record.state = state.display().to_string();
                self.record.state_bytes = bytes;
                self.record.mean_s = self.total_s / self.record.saved as f64;
                self.record.max_s = self.record.max_s.max(seconds);
                Ok(format!(
                    "{}: checkpoint at step {} ({}, {} in {seconds:.2} s)",
                    self.run,
                    indicatif::HumanCount(step),
                    state.display(),
                    lfrl_rl::human_bytes(bytes)
                ))
            }
            Err(error) => {
                let line = format!("warning: {}: the checkpoint at step {step} failed: {error:#}", self.run);
                if self.error.is_none() {
                    self.error = Some(error);
                }
                Err(line)
            }
        }
    }

    fn write(&self, checkpoint: &Checkpoint<'_>, periodic: bool) -> Result<u64> {
        let folder = self.run_dir.join(FOLDER);
        std::fs::create_dir_all(&folder).with_context(|| format!("cannot create {}", folder.display()))?;
        if periodic {
            checkpoint.model().save(&model_path(&self.run_dir, &self.run, checkpoint.steps_done()))?;
        }
        Ok(checkpoint.save(&state_path(&self.run_dir, &self.run), &self.entries)?)
    }

    /// What the checkpoints cost (none written: `None`), and the first failure.
    pub fn finish(self) -> (Option<CheckpointRecord>, Option<anyhow::Error>) {
        ((self.record.saved > 0).then_some(self.record), self.error)
    }
}
