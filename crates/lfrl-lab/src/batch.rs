//! [`run_batch`]: training runs side by side on a thread pool of their own, each reported to the
//! experiment's [`Observer`] as it ends.

use lfrl_rl::{EpisodeReport, MetricsReport, TrainObserver};

use crate::observer::Observer;
use crate::runs::{Run, RunResult};
use crate::{Error, Result};

/// Keeps a run's curve, passes every event on to the caller's observer and asks the
/// experiment's observer whether to stop.
struct Recorder<'a> {
    curve: Vec<(u64, f32)>,
    inner: Box<dyn TrainObserver + Send + 'a>,
    experiment: &'a dyn Observer,
}

impl TrainObserver for Recorder<'_> {
    fn on_start(&mut self) {
        self.inner.on_start();
    }
    fn on_episode_end(&mut self, report: &EpisodeReport) {
        self.curve.push((report.global_step, report.episodic_return));
        self.inner.on_episode_end(report);
    }
    fn on_metrics(&mut self, report: &MetricsReport) {
        self.inner.on_metrics(report);
    }
    fn stop_requested(&mut self) -> bool {
        // Asked only before a step the budget still holds: `true` cuts the run short.
        self.experiment.stop_requested() || self.inner.stop_requested()
    }
}

/// Train `runs` on `threads` cores; results in the order of `runs`, each passed to
/// [`Observer::on_run_end`] as soon as it ends (from its worker thread). Every run is
/// deterministic on its own (`lfrl_rl::train`), so the results do not depend on `threads`. Once
/// [`Observer::stop_requested`] says so, the runs in progress end at their current step and those
/// not started yet take none ([`RunResult::stopped`]); a run that had finished is as before.
pub fn run_batch(runs: Vec<Run>, threads: usize, observer: &dyn Observer) -> Result<Vec<RunResult>> {
    use rayon::prelude::*;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::Experiment(format!("cannot start the training runs on {threads} threads: {e}")))?;
    let results: Vec<Result<RunResult>> = pool.install(|| {
        runs.into_par_iter()
            .map(|run| {
                let mut recorder =
                    Recorder { curve: Vec::new(), inner: observer.run_observer(&run), experiment: observer };
                let outcome = lfrl_rl::train(&run.request, &mut recorder)
                    .map_err(|e| Error::Experiment(format!("training {} failed: {e}", run.name())))?;
                let finished = RunResult {
                    arena: run.request.arena.name.clone(),
                    seed: run.seed,
                    robot: run.robot,
                    budget: run.request.dqn.total_timesteps,
                    curve: recorder.curve,
                    stopped: outcome.stopped,
                    approach: run.approach,
                    outcome,
                };
                observer.on_run_end(&finished);
                Ok(finished)
            })
            .collect()
    });
    results.into_iter().collect()
}
