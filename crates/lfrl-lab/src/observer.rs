//! What an experiment reports as it goes, and asks: the [`Observer`] every experiment of this
//! crate takes (the CLI's progress bar is one).

use std::path::Path;

use lfrl_cloud::Published;
use lfrl_rl::TrainObserver;
use lfrl_sim::ArenaSpec;

use crate::runs::{Run, RunResult};

/// What an experiment reports as it goes. Every method has an empty default; the calls come
/// from the worker threads, so an implementation is `Sync`.
pub trait Observer: Sync {
    /// The observer of one training run's episodes and metrics (the run's curve is kept
    /// whatever this returns).
    fn run_observer(&self, _run: &Run) -> Box<dyn TrainObserver + Send + '_> {
        Box::new(NoTrainObserver)
    }
    /// A run finished (`env_steps` below its budget when it stopped early).
    fn on_run_end(&self, _result: &RunResult) {}
    /// A batch of runs outside the lifelong loop starts: Table 1's test runs, Fig. 8's runs.
    fn on_batch(&self, _runs: &[Run]) {}
    /// A round starts training `generic` runs from scratch and `lfrl` robots in `arena`.
    fn on_round(&self, _arena: &ArenaSpec, _generic: usize, _lfrl: usize) {}
    /// The stores of `stores` seeds evolve into `generation`.
    fn on_evolve(&self, _generation: u32, _stores: usize) {}
    /// An epoch of seed `seed`'s fusion ended.
    fn on_fusion_epoch(&self, _seed: u64, _epoch: usize, _train_mse: f64, _val_mse: f64) {}
    /// Seed `seed`'s store published a generation; its copy is at `saved`.
    fn on_published(&self, _seed: u64, _published: &Published, _saved: &Path) {}
    /// Asked before every training step of every run, after every epoch of every fusion and
    /// between rounds: `true` stops the experiment where it can keep what it finished (see the
    /// module's documentation). Once `true`, it should stay so.
    fn stop_requested(&self) -> bool {
        false
    }
}

/// An [`Observer`] that ignores everything.
pub struct Silent;

impl Observer for Silent {}

pub(crate) struct NoTrainObserver;

impl TrainObserver for NoTrainObserver {}
