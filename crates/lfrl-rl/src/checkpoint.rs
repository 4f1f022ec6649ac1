//! Checkpoints of a training run: its whole state between two steps, written as a safetensors
//! file and read back, so a run resumed from step N ends with the model, bit for bit, of the
//! run that never stopped (`lfrl train --checkpoint-every N`, `lfrl train --resume RUN_DIR`).
//!
//! The file is a safetensors file ([`TensorWriter`]) whose metadata says `format =
//! lfrl-train-state` and holds the run's request (arena as TOML, sim and DQN configs as JSON,
//! seed, what it started from) and the caller's entries; every part of the loop's state is
//! saved under a name of its own by its [`Persist`](crate::tensors::Persist) implementation
//! (`persist.rs` lists every entry: `online.layers.0.weight`, `replay.obs`, `env.robot`,
//! `episodes.returns`, ..). Floats are stored as tensors, never as decimal text, so nothing is
//! rounded; integers are metadata text; the configs' text is checked to read back to the same
//! values before it is written.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::dqn::{Checkpoint, Clock, Run, TrainObserver, TrainOutcome, TrainRequest};
use crate::tensors::TensorReader;
use crate::{Error, Result};

use self::persist::SavedRun;

mod persist;

/// The `format` metadata entry of a training state file.
pub const STATE_FORMAT: &str = crate::model_file::TRAIN_STATE_FORMAT;
/// The `format_version` this build writes and reads: 2, whose entries are named (version 1
/// packed numbers by position and is refused).
pub const STATE_FORMAT_VERSION: u32 = 3;
/// The largest training state file read: two replay buffers' worth of the 4 GiB limit (the
/// buffer and the `--keep-states` log beside it) and 1 GiB for the rest.
pub const MAX_STATE_FILE_BYTES: u64 = 2 * crate::dqn::MAX_REPLAY_BYTES + (1 << 30);

impl Checkpoint<'_> {
    /// Write the run's whole state to `path` (a temporary file renamed over it), with `extra`
    /// (the caller's own entries, such as where the model goes, as JSON) beside it; returns the
    /// file's size in bytes. [`TrainState::load`] reads it back, [`TrainState::extra`] the entries.
    pub fn save(&self, path: &Path, extra: &impl Serialize) -> Result<u64> {
        let error = |reason: String| Error::State { path: path.display().to_string(), reason };
        let extra = serde_json::to_string(extra).map_err(|e| error(format!("its caller's entries: {e}")))?;
        let optimizer = self.run.q_network.optimizer_state().ok_or_else(|| {
            error(format!(
                "the {:?} backend cannot give its optimizer state: checkpoints need the fast backend",
                self.request.dqn.backend
            ))
        })?;
        let parts = (optimizer, self.run.env.state());
        let mut out = persist::encode(self.request, self.run, &parts, extra).map_err(error)?;
        let checksum = out.data_sha256();
        out.meta(persist::CHECKSUM, checksum);
        let header = out.header().map_err(error)?;
        if path.file_name().is_none() {
            return Err(error("is not a file name".into()));
        }
        lfrl_sim::write_atomic_with(path, |tmp| {
            let mut file = std::io::BufWriter::new(std::fs::File::create(tmp)?);
            out.write(&header, &mut file)?;
            std::io::Write::flush(&mut file)
        })
        .map_err(|error| Error::Io { action: "write training state", path: path.to_path_buf(), error })?;
        std::fs::metadata(path).map(|m| m.len()).map_err(|error| Error::Io {
            action: "read training state",
            path: path.to_path_buf(),
            error,
        })
    }
}

/// A training state read back from a file: the run's request, the caller's entries, and the
/// state [`resume`](crate::resume) continues from.
pub struct TrainState {
    pub(crate) request: TrainRequest,
    /// The caller's entries, JSON.
    pub(crate) extra: String,
    pub(crate) saved: SavedRun,
}

impl std::fmt::Debug for TrainState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrainState")
            .field("arena", &self.request.arena.name)
            .field("seed", &self.request.seed)
            .field("steps_done", &self.saved.steps_done)
            .finish_non_exhaustive()
    }
}

impl TrainState {
    /// Read and check a training state file written by [`Checkpoint::save`]. A model file, a
    /// truncated file or one of another version is refused, naming what it is.
    pub fn load(path: &Path) -> Result<TrainState> {
        let error = |reason: String| Error::State { path: path.display().to_string(), reason };
        let size = lfrl_sim::regular_file_size(path).map_err(|e| match e {
            lfrl_sim::ReadError::Io(error) => {
                Error::Io { action: "read training state", path: path.to_path_buf(), error }
            }
            refused => error(refused.to_string()),
        })?;
        if size > MAX_STATE_FILE_BYTES {
            return Err(error(format!(
                "the file has {size} bytes, more than the {MAX_STATE_FILE_BYTES} of the largest state"
            )));
        }
        let bytes = std::fs::read(path).map_err(|e| Error::Io {
            action: "read training state",
            path: path.to_path_buf(),
            error: e,
        })?;
        let file = TensorReader::parse(&bytes).map_err(error)?;
        persist::verify_checksum(&file, &bytes).map_err(error)?;
        persist::decode(&file).map_err(error)
    }

    /// The run's request, as it was given when the run started.
    pub fn request(&self) -> &TrainRequest {
        &self.request
    }

    /// The caller's entries given to [`Checkpoint::save`], read back as `T` (an error says
    /// what does not fit).
    pub fn extra<T: DeserializeOwned>(&self) -> std::result::Result<T, serde_json::Error> {
        serde_json::from_str(&self.extra)
    }

    /// Environment steps taken before the state was saved.
    pub fn steps_done(&self) -> u64 {
        self.saved.steps_done
    }

    /// Episodes finished before the state was saved.
    pub fn episodes(&self) -> u64 {
        self.saved.episodes.episode
    }

    /// The return of every episode finished before the state was saved.
    pub fn returns(&self) -> &[f32] {
        &self.saved.episodes.returns
    }

    /// Wall seconds the run had trained before the state was saved.
    pub fn wall_s(&self) -> f64 {
        self.saved.wall_s
    }
}

/// Continue a run from a training state a [`Checkpoint`] saved: the outcome, and the model bit
/// for bit, are those the run would have had without stopping (the observer sees the episodes
/// and metrics from the checkpoint on; its wall times count the time before it too).
pub fn resume(state: TrainState, observer: &mut dyn TrainObserver) -> Result<TrainOutcome> {
    let TrainState { request, saved, .. } = state;
    request.dqn.validate()?;
    crate::dqn::check_extractor(request.start.extractor(), request.dqn.history)?;
    crate::network::set_flush_to_zero();
    let clock = Clock { started: Instant::now(), before_s: saved.wall_s };
    observer.on_start();
    let mut run = Run::new(&request, clock)?;
    run.restore(&request, saved).map_err(|reason| Error::State { path: "(resumed)".into(), reason })?;
    run.go(&request, observer)
}

/// [`resume`] several runs at once, as [`train_parallel`](crate::train_parallel) trains them:
/// `observers[i]` watching `states[i]`'s run, on a pool of `threads` threads.
pub fn resume_parallel<O: TrainObserver + Send>(
    states: Vec<TrainState>,
    observers: &mut [O],
    threads: usize,
) -> Result<Vec<Result<TrainOutcome>>> {
    use rayon::prelude::*;
    assert_eq!(states.len(), observers.len(), "one observer per state");
    Ok(crate::dqn::thread_pool(threads)?.install(|| {
        states.into_par_iter().zip(observers.par_iter_mut()).map(|(state, observer)| resume(state, observer)).collect()
    }))
}

impl Run {
    /// Put back a saved run's state into this fresh run of the same request.
    fn restore(&mut self, request: &TrainRequest, saved: SavedRun) -> Result<(), String> {
        if saved.steps_done > request.dqn.total_timesteps {
            return Err(format!(
                "it is at step {}, past the run's {} steps",
                saved.steps_done, request.dqn.total_timesteps
            ));
        }
        self.rng = saved.rng;
        self.env.set_state(&saved.env).map_err(|e| e.to_string())?;
        self.q_network.set_params(&saved.online);
        if !self.q_network.set_optimizer_state(&saved.optimizer) {
            return Err(format!("the {:?} backend cannot take an optimizer state", request.dqn.backend));
        }
        self.target_params = saved.target;
        self.replay = saved.replay;
        match (&self.state_log, saved.state_log) {
            (Some(_), Some(log)) => self.state_log = Some(log),
            (None, None) => {}
            _ => return Err("its state log does not match keep_states".into()),
        }
        if saved.obs.len() != self.obs.len() {
            return Err(format!("its observation has {} inputs, the network {}", saved.obs.len(), self.obs.len()));
        }
        self.obs = saved.obs;
        match saved.history {
            Some(row) => self.inputs.history.set_row(&row),
            None => self.inputs.history.set_row(self.env.observation()),
        }
        match (saved.recurrence, &mut self.inputs.recurrence, &mut self.sequence) {
            (Some(saved), Some((gru, state)), Some(sequence)) => {
                *gru = saved.online;
                state.set_state(&saved.state);
                sequence.target = saved.target;
                sequence.optimizer = saved.optimizer;
            }
            (None, None, None) => {}
            _ => return Err("its recurrent layer does not match [dqn.recurrent]".into()),
        }
        self.epsilon = saved.epsilon;
        self.losses = saved.losses;
        self.episodes = saved.episodes;
        if self.jumpstart.is_some() {
            self.jumpstart = crate::transfer::JumpStart::replayed(&request.dqn.transfer, &self.episodes.returns);
        }
        self.steps_done = saved.steps_done;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
