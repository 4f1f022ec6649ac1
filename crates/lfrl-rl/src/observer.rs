//! What the training loop reports and asks while it runs: [`TrainObserver`] (episode ends,
//! metrics, recorded episodes' steps, stop requests, checkpoints), with [`EpisodeReport`] and
//! [`MetricsReport`]. The loop never prints; the CLI implements the trait.

use lfrl_sim::{Env, N_ACTIONS, Step};
use serde::Serialize;

use crate::dqn::Checkpoint;
#[cfg(doc)]
use crate::network::QNetwork;

/// What the loop reports at the end of every episode.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeReport {
    /// 0-based episode index.
    pub episode: u64,
    /// Environment steps taken so far, including this episode.
    pub global_step: u64,
    /// Undiscounted, unscaled return: the paper's score.
    pub episodic_return: f32,
    /// Steps in this episode.
    pub length: u32,
    /// Goals reached in this episode.
    pub goals: u32,
    /// Ended by a collision.
    pub terminated: bool,
    /// Ended by the step limit.
    pub truncated: bool,
    /// Exploration rate during the episode's last step.
    pub epsilon: f32,
    /// Set on the episode that first completes 5 consecutive episodes at or above the requirement.
    pub requirement_met: bool,
}

/// Periodic training metrics.
#[derive(Clone, Debug, Serialize)]
pub struct MetricsReport {
    /// Environment steps taken so far.
    pub global_step: u64,
    /// Mean TD loss over the updates since the last report (`losses/td_loss`); NaN when none ran.
    pub td_loss: f32,
    /// Mean Q-value the online network gave the taken actions of those updates' batches, before
    /// each step (`losses/q_values`, cleanrl's `old_val.mean()`); NaN when none ran.
    pub q_values: f32,
    /// Mean |TD error| over those batches (`losses/td_error_abs`); NaN when none ran.
    pub td_error_abs: f32,
    /// The gradient's global L2 norm before clipping in the last of those updates
    /// ([`QNetwork::grad_norm`], `losses/grad_norm`; one update's, as computing it for every
    /// update would cost 2% of training); NaN when none ran.
    pub grad_norm: f32,
    /// Environment steps per second since training started (`charts/SPS`).
    pub sps: f64,
    /// Current exploration rate.
    pub epsilon: f32,
    /// Mean return of the last (up to) 20 episodes.
    pub mean_return: f32,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Mean |Q| of the target network over the last update's batch and actions (NaN when no
    /// update ran since the last report): how large the Q-values have grown.
    pub mean_abs_q: f32,
}

/// Largest mean |Q| [`MetricsReport::divergence`] takes as sane: rewards are at most a few
/// hundred and scaled by `reward_scale`, so Q-values stay far below it unless training diverges.
pub const MAX_SANE_Q: f32 = 1e6;

impl MetricsReport {
    /// Why the report looks like a diverging run, if it does: a TD loss that is not finite
    /// although updates ran, or a mean |Q| that is not finite or above [`MAX_SANE_Q`] (a
    /// learning rate far too large trains to Q-values of 1e21).
    pub fn divergence(&self) -> Option<String> {
        let updated = !self.mean_abs_q.is_nan();
        if updated && !self.td_loss.is_finite() {
            return Some(format!("the TD loss is {} at step {}", self.td_loss, self.global_step));
        }
        if !(self.mean_abs_q.is_nan() || self.mean_abs_q <= MAX_SANE_Q) {
            return Some(format!(
                "the mean |Q| is {:e} at step {} (sane values stay below {MAX_SANE_Q:e})",
                self.mean_abs_q, self.global_step
            ));
        }
        None
    }
}

/// Receives training progress. Every method has an empty default.
pub trait TrainObserver {
    /// Called once when the run starts (a run queued behind others on a thread pool starts
    /// when its turn comes, not when it was requested); wall times are measured from here.
    fn on_start(&mut self) {}
    /// Called after every episode.
    fn on_episode_end(&mut self, _report: &EpisodeReport) {}
    /// Called every `metrics_interval` environment steps.
    fn on_metrics(&mut self, _report: &MetricsReport) {}
    /// Asked once at each reset, `episode` being the 0-based number of the episode starting:
    /// whether to show it step by step ([`TrainObserver::on_reset`], [`TrainObserver::on_step`]).
    /// Default: no episode, and the loop does nothing more per step than test a flag.
    fn records_episode(&mut self, _episode: u64) -> bool {
        false
    }
    /// A recorded episode began: `env` was just reset.
    fn on_reset(&mut self, _env: &Env) {}
    /// A recorded episode's step: the action taken, its Q-values when it was chosen greedily
    /// (`None` for a random one), the exploration rate, and the outcome; `env` is after the step.
    fn on_step(
        &mut self,
        _env: &Env,
        _action: usize,
        _q_values: Option<&[f32; N_ACTIONS]>,
        _epsilon: f32,
        _step: &Step,
    ) {
    }
    /// Asked before every step: `true` ends the run there, as if its budget were spent (the
    /// outcome, model and counts cover the steps taken). A Ctrl-C handler sets what this reads.
    fn stop_requested(&mut self) -> bool {
        false
    }
    /// Asked after every step but the last, with the steps taken: whether to take a checkpoint
    /// now ([`TrainObserver::on_checkpoint`]). Default: never.
    fn checkpoint_due(&mut self, _steps_done: u64) -> bool {
        false
    }
    /// The run's whole state, between two steps: when [`TrainObserver::checkpoint_due`] said
    /// so, and when [`TrainObserver::stop_requested`] stopped the run (so a stopped run can be
    /// resumed). [`Checkpoint::save`] writes it; [`resume`](crate::resume) continues from the file.
    fn on_checkpoint(&mut self, _checkpoint: &Checkpoint<'_>) {}
}

/// An observer that ignores everything.
pub struct NoObserver;
impl TrainObserver for NoObserver {}
