//! Deep Q-learning on one arena: the training loop, its config and its observer.
//!
//! Reads top to bottom as cleanrl's `dqn.py`: act (epsilon-greedy), store the transition, learn
//! (one TD update per `train_frequency` steps), sync the target network. The loop never prints;
//! it reports through [`TrainObserver`].

use std::time::Instant;

use lfrl_sim::{ArenaSpec, Env, N_ACTIONS, OBS_DIM, SimConfig, Step};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::model_file::{ModelFile, ModelMeta};
#[cfg(feature = "candle")]
use crate::network::CandleMlp;
use crate::network::{
    FastMlp, ForwardScratch, GradientSupport, LossKind, MlpParams, OptimizerConfig, OutputLoss, QNetwork,
    check_parameter_count, forward, greedy_action, set_flush_to_zero,
};
use crate::obs::{ObsScaler, action_spec, obs_spec};
use crate::provenance::{PrivateOrigin, Provenance};
use crate::qfunction::FeatureExtractor;
use crate::{Error, Result};

/// How the exploration rate changes during training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EpsilonSchedule {
    /// cleanrl: linear from `start_e` to `end_e` over the first `exploration_fraction` of
    /// `total_timesteps`, then constant.
    Linear {
        /// Exploration rate at step 0.
        start_e: f32,
        /// Exploration rate at the end of the decay.
        end_e: f32,
        /// Fraction of the budget over which epsilon decays.
        exploration_fraction: f32,
    },
    /// ROBOTIS: `epsilon *= decay` after every episode, floored at `end_e`.
    PerEpisode {
        /// Exploration rate of the first episode.
        start_e: f32,
        /// Multiplier applied at the end of each episode (ROBOTIS: 0.99).
        decay: f32,
        /// Lowest exploration rate (ROBOTIS: 0.05).
        end_e: f32,
    },
}

impl EpsilonSchedule {
    /// The schedule of parameter transfer (`lfrl transfer --mode params`, the experiments): the
    /// network starts from a trained policy, so exploration starts at 0.1 instead of 1.0 and
    /// decays over the first 10% of the budget (the paper: "reduce the probability of random
    /// action").
    pub fn parameter_transfer() -> EpsilonSchedule {
        EpsilonSchedule::Linear { start_e: 0.1, end_e: 0.02, exploration_fraction: 0.1 }
    }
}

/// Which implementation of the Q-network trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// Hand-written sgemm forward/backward and optimizer (the default; fastest).
    Fast,
    /// candle tensors and autograd (the reference implementation). Needs the cargo feature
    /// `candle`; without it the variant still parses, and [`DqnConfig::validate`] refuses it.
    Candle,
}

impl Backend {
    /// Whether this build can train with the backend: [`Backend::Candle`] needs the cargo feature
    /// `candle`.
    pub fn is_available(self) -> bool {
        match self {
            Backend::Fast => true,
            Backend::Candle => cfg!(feature = "candle"),
        }
    }
}

/// Why [`Backend::Candle`] is refused by a build without the cargo feature `candle`.
const CANDLE_MISSING: &str = "= \"candle\" needs the cargo feature `candle`, and this build was made without it \
     (rebuild with `cargo build --release --features candle`)";

/// The most bytes a replay buffer preallocates ([`ReplayBuffer::bytes`](crate::ReplayBuffer::bytes)):
/// 4 GiB, 18,199,013 transitions of the 28-value observation. `lfrl train` trains up to one run
/// per thread at once, each with its own buffer: two cores hold two, 8 GiB.
pub const MAX_REPLAY_BYTES: u64 = 4 << 30;
/// The most samples per DQN update.
pub const MAX_BATCH: usize = 1 << 20;
/// The most observations [`DqnConfig::keep_states`] may ask for: 1,000,000 (112 MB in the
/// model file), the `states` limit of model files.
pub const MAX_KEEP_STATES: usize = 1_000_000;
/// States the robots of `lfrl lifelong` and `lfrl reproduce` keep when their fusions sample
/// visited states (and what the README recommends for `lfrl train --keep-states`): 10,000
/// observations, 1.1 MB of the model file (the network is 26 KB). Fewer fused worse shared
/// models (README, "Fusing on the states robots visit").
pub const DEFAULT_KEEP_STATES: usize = 10_000;
/// RNG stream (of ChaCha8 seeded with the run's seed) that draws the kept states; training
/// draws from stream 0.
pub const STATES_STREAM: u64 = 1 << 32;

/// Every DQN hyperparameter, with cleanrl's names where they fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DqnConfig {
    /// Environment steps to train for.
    pub total_timesteps: u64,
    /// Hidden layer sizes of the Q-network: at most
    /// [`MAX_PARAMETERS`](crate::network::MAX_PARAMETERS) parameters in all.
    pub hidden: Vec<usize>,
    /// Replay buffer capacity, in transitions.
    pub buffer_size: usize,
    /// Discount factor.
    pub gamma: f32,
    /// Transitions per TD update.
    pub batch_size: usize,
    /// Environment steps before the first update.
    pub learning_starts: u64,
    /// Environment steps between TD updates (1 = one update per step, as ROBOTIS).
    pub train_frequency: u64,
    /// Environment steps between target network syncs; 0 syncs at every episode end (ROBOTIS).
    pub target_network_frequency: u64,
    /// Target sync rate: 1.0 copies the online network, smaller values blend (Polyak).
    pub tau: f32,
    /// Double DQN: the online network picks the next action, the target network values it.
    pub double_dqn: bool,
    /// Multiplier applied to rewards before they enter the TD target (returns are reported unscaled).
    pub reward_scale: f32,
    /// Exploration schedule.
    pub epsilon: EpsilonSchedule,
    /// Optimizer, learning rate, loss and gradient clipping.
    pub optimizer: OptimizerConfig,
    /// Q-network implementation.
    pub backend: Backend,
    /// Stop as soon as the arena's score requirement is met (used by the experiments).
    pub stop_at_requirement: bool,
    /// Environment steps between metric reports.
    pub metrics_interval: u64,
    /// Observations the model file keeps as its `states` tensor: drawn uniformly without
    /// replacement from the replay buffer's (its latest `buffer_size` steps) at the end of
    /// training, from an RNG stream of their own ([`STATES_STREAM`]), so the trained weights do
    /// not depend on it. 0 (the default here): none, and the file is what it was before states
    /// existed. `lfrl fuse --sampling visited` labels these observations.
    pub keep_states: usize,
}

impl Default for DqnConfig {
    fn default() -> DqnConfig {
        DqnConfig {
            total_timesteps: 250_000,
            hidden: vec![64, 64],
            buffer_size: 100_000,
            gamma: 0.99,
            batch_size: 64,
            learning_starts: 1_000,
            train_frequency: 1,
            target_network_frequency: 500,
            tau: 1.0,
            double_dqn: true,
            reward_scale: 0.01,
            epsilon: EpsilonSchedule::Linear { start_e: 1.0, end_e: 0.02, exploration_fraction: 0.3 },
            optimizer: OptimizerConfig::default(),
            backend: Backend::Fast,
            stop_at_requirement: false,
            metrics_interval: 5_000,
            keep_states: 0,
        }
    }
}

impl DqnConfig {
    /// Reject values that would make training meaningless, panic or abort: every number
    /// outside its domain (NaN and infinities included), and hidden sizes that make a network
    /// of more than [`MAX_PARAMETERS`](crate::network::MAX_PARAMETERS) parameters (counting the
    /// [`OBS_DIM`] inputs and [`N_ACTIONS`] outputs; [`train`] checks again with a feature
    /// extractor's extra inputs), a replay buffer of more than [`MAX_REPLAY_BYTES`], or
    /// batches of more than [`MAX_BATCH`]: all before anything is allocated. Also a backend this
    /// build does not have ([`Backend::is_available`]).
    ///
    /// Errors are [`Error::InvalidConfig`], naming the field.
    pub fn validate(&self) -> Result<()> {
        if !self.backend.is_available() {
            return invalid("backend", CANDLE_MISSING.into());
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return invalid("hidden", format!("sizes must be positive, got {:?}", self.hidden));
        }
        check_parameter_count(&network_sizes(OBS_DIM, &self.hidden))?;
        for (field, value) in [("batch_size", self.batch_size), ("buffer_size", self.buffer_size)] {
            if value == 0 {
                return invalid(field, "must be at least 1, got 0".into());
            }
        }
        check_replay_bytes(self, OBS_DIM)?;
        if self.keep_states > MAX_KEEP_STATES {
            return invalid(
                "keep_states",
                format!("must be at most {MAX_KEEP_STATES}, got {} (the states of a model file)", self.keep_states),
            );
        }
        if self.batch_size > MAX_BATCH {
            return invalid("batch_size", format!("must be at most {MAX_BATCH}, got {}", self.batch_size));
        }
        crate::network::check_batch_bytes(&network_sizes(OBS_DIM, &self.hidden), self.batch_size)?;
        if !(0.0..=1.0).contains(&self.gamma) {
            return invalid("gamma", format!("must be in [0, 1], got {}", self.gamma));
        }
        if self.train_frequency == 0 {
            return invalid("train_frequency", "must be at least 1".into());
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return invalid("tau", format!("must be in (0, 1], got {}", self.tau));
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0) {
            return invalid("reward_scale", format!("must be finite and > 0, got {}", self.reward_scale));
        }
        self.validate_epsilon()?;
        self.validate_optimizer()
    }

    fn validate_epsilon(&self) -> Result<()> {
        let (EpsilonSchedule::Linear { start_e, end_e, .. } | EpsilonSchedule::PerEpisode { start_e, end_e, .. }) =
            self.epsilon;
        for (field, value) in [("start_e", start_e), ("end_e", end_e)] {
            if !(0.0..=1.0).contains(&value) {
                return invalid(field, format!("must be in [0, 1], got {value}"));
            }
        }
        match self.epsilon {
            EpsilonSchedule::Linear { exploration_fraction, .. } => {
                if !(exploration_fraction > 0.0 && exploration_fraction <= 1.0) {
                    return invalid("exploration_fraction", format!("must be in (0, 1], got {exploration_fraction}"));
                }
                // `linear_schedule` floors at the smaller rate only: a rising line would pass
                // end_e and keep rising to the end of training.
                if end_e > start_e {
                    return invalid(
                        "end_e",
                        format!("must be at most start_e = {start_e} for the linear schedule, got {end_e}"),
                    );
                }
            }
            // end_e is a floor here: a start below it is raised to it after the first episode.
            EpsilonSchedule::PerEpisode { decay, .. } => {
                if !(0.0..=1.0).contains(&decay) {
                    return invalid("decay", format!("must be in [0, 1], got {decay}"));
                }
            }
        }
        Ok(())
    }

    fn validate_optimizer(&self) -> Result<()> {
        let opt = &self.optimizer;
        for (field, value) in [
            ("learning_rate", opt.learning_rate),
            ("adam_eps", opt.adam_eps),
            ("rmsprop_eps", opt.rmsprop_eps),
            ("huber_delta", opt.huber_delta),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return invalid(field, format!("must be finite and > 0, got {value}"));
            }
        }
        // 1 would stop the moments from moving (and divide by zero in Adam's bias correction).
        for (field, value) in
            [("adam_beta1", opt.adam_beta1), ("adam_beta2", opt.adam_beta2), ("rmsprop_alpha", opt.rmsprop_alpha)]
        {
            if !(0.0..1.0).contains(&value) {
                return invalid(field, format!("must be in [0, 1), got {value}"));
            }
        }
        if let Some(norm) = opt.max_grad_norm
            && !(norm.is_finite() && norm > 0.0)
        {
            return invalid(
                "max_grad_norm",
                format!("must be finite and > 0 (leave it out for no clipping), got {norm}"),
            );
        }
        Ok(())
    }
}

/// Refuse a replay buffer of more than [`MAX_REPLAY_BYTES`] for `n_inputs`-value observations:
/// it holds min(buffer_size, total_timesteps) transitions, preallocated.
fn check_replay_bytes(dqn: &DqnConfig, n_inputs: usize) -> Result<()> {
    let capacity = (dqn.buffer_size as u64).min(dqn.total_timesteps.max(1));
    let bytes = crate::ReplayBuffer::bytes(capacity.try_into().unwrap_or(usize::MAX), n_inputs);
    if bytes > MAX_REPLAY_BYTES {
        let per_transition = crate::ReplayBuffer::bytes(1, n_inputs);
        return invalid(
            "buffer_size",
            format!(
                "{} with total_timesteps {} preallocates {capacity} transitions of {n_inputs} inputs, {} \
                 ({per_transition} bytes each); the most is 4 GiB ({} transitions)",
                dqn.buffer_size,
                dqn.total_timesteps,
                crate::human_bytes(bytes),
                MAX_REPLAY_BYTES / per_transition
            ),
        );
    }
    Ok(())
}

/// `Err(Error::InvalidConfig { field, reason })`.
fn invalid(field: &'static str, reason: String) -> Result<()> {
    Err(Error::InvalidConfig { field, reason })
}

/// `[n_in, hidden.., N_ACTIONS]`.
fn network_sizes(n_in: usize, hidden: &[usize]) -> Vec<usize> {
    crate::network::layer_sizes(n_in, hidden, N_ACTIONS)
}

/// Exploration rate at `global_step` for the linear schedule (cleanrl's `linear_schedule`).
pub fn linear_schedule(start_e: f32, end_e: f32, duration: f32, t: f32) -> f32 {
    let slope = (end_e - start_e) / duration.max(1.0);
    (slope * t + start_e).max(end_e.min(start_e))
}

/// The TD loss of one batch, `mean_b loss(Q(obs_b)[actions_b] - targets_b)`: only the taken
/// action's output has a gradient ([`GradientSupport::OnePerRow`]). [`LossKind::Mse`] is the
/// mean squared TD error (`nn.MSELoss`), [`LossKind::Huber`] PyTorch's `nn.HuberLoss` with
/// `huber_delta`.
#[derive(Clone, Copy, Debug)]
pub struct TdLoss<'a> {
    /// `[batch]`: the action taken in each row.
    pub actions: &'a [u32],
    /// `[batch]`: the TD target of each row.
    pub targets: &'a [f32],
    /// Which loss of the TD error.
    pub kind: LossKind,
    /// Huber: errors beyond this are penalized linearly.
    pub huber_delta: f32,
}

impl<'a> TdLoss<'a> {
    /// The TD loss `opt` configures ([`OptimizerConfig::loss`], [`OptimizerConfig::huber_delta`]).
    pub fn new(opt: &OptimizerConfig, actions: &'a [u32], targets: &'a [f32]) -> TdLoss<'a> {
        TdLoss { actions, targets, kind: opt.loss, huber_delta: opt.huber_delta }
    }

    /// [`OutputLoss::loss_and_gradient`] with what the batch says besides the loss: the mean
    /// Q-value of the taken actions and the mean |TD error|. The loss and `grad` are the same
    /// bits either way.
    pub fn loss_gradient_and_stats(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> TdStats {
        assert!(self.targets.len() >= batch, "targets hold {} values for {batch} rows", self.targets.len());
        let scale = 1.0 / batch as f32;
        let (mut loss_sum, mut q_sum, mut abs_error_sum) = (0.0f32, 0.0f32, 0.0f32);
        for b in 0..batch {
            let q_taken = q[b * n_out + self.actions[b] as usize];
            let td_error = q_taken - self.targets[b];
            let (loss, d_loss) = match self.kind {
                LossKind::Mse => (td_error * td_error, 2.0 * td_error),
                LossKind::Huber => huber(td_error, self.huber_delta),
            };
            loss_sum += loss;
            q_sum += q_taken;
            abs_error_sum += td_error.abs();
            grad[b] = d_loss * scale;
        }
        TdStats { loss: loss_sum * scale, mean_q: q_sum * scale, mean_abs_td_error: abs_error_sum * scale }
    }
}

/// One batch's TD loss and what else it shows ([`TdLoss::loss_gradient_and_stats`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TdStats {
    /// The loss, what [`OutputLoss::loss_and_gradient`] returns.
    pub loss: f32,
    /// Mean `Q(obs_b)[actions_b]`: the network's value of the taken actions before the step
    /// (cleanrl's `old_val.mean()`).
    pub mean_q: f32,
    /// Mean `|Q(obs_b)[actions_b] - targets_b|`.
    pub mean_abs_td_error: f32,
}

impl OutputLoss for TdLoss<'_> {
    fn support(&self) -> GradientSupport<'_> {
        GradientSupport::OnePerRow(self.actions)
    }

    /// `grad[b] = d loss / d Q(obs_b)[actions_b]`; returns the loss.
    fn loss_and_gradient(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> f32 {
        self.loss_gradient_and_stats(q, batch, n_out, grad).loss
    }
}

/// A [`TdLoss`] that keeps its batch's [`TdStats`] for the metrics (a network hands the loss
/// only `&self`).
struct RecordedTdLoss<'a> {
    loss: TdLoss<'a>,
    stats: std::cell::Cell<TdStats>,
}

impl OutputLoss for RecordedTdLoss<'_> {
    fn support(&self) -> GradientSupport<'_> {
        self.loss.support()
    }

    fn loss_and_gradient(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> f32 {
        let stats = self.loss.loss_gradient_and_stats(q, batch, n_out, grad);
        self.stats.set(stats);
        stats.loss
    }
}

/// Huber loss (PyTorch `nn.HuberLoss`) of one error and its derivative.
fn huber(error: f32, delta: f32) -> (f32, f32) {
    if error.abs() < delta {
        (0.5 * error * error, error)
    } else {
        (delta * (error.abs() - 0.5 * delta), delta * error.signum())
    }
}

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

/// Episodes in a row that must reach the score requirement (the paper's "5 consecutive times").
pub const REQUIREMENT_STREAK: u32 = 5;

/// What a training run starts from.
#[derive(Clone, Debug, Default)]
pub enum Start {
    /// Random initial parameters, no feature extractor.
    #[default]
    Scratch,
    /// Parameter transfer: `model`'s parameters are the initial Q-network. A model trained on
    /// a feature extractor brings it along, frozen (continued training of such a model), with
    /// the name its metadata records (`features`). `name` is recorded as the output's `init`.
    Params {
        /// The model to start from (boxed: a model is large beside the other variants).
        model: Box<ModelFile>,
        /// Its name (a file name) for the output's metadata.
        name: String,
    },
    /// Feature-extractor transfer (the paper's Fig. 5): a new random network whose inputs are
    /// the scaled observation plus `extractor`'s outputs for it; the output file embeds the
    /// extractor. It takes the 28 observation values and gives one value per action. `name` is
    /// recorded as the output's `features`.
    Features {
        /// The frozen network.
        extractor: MlpParams,
        /// Its model's name (a file name) for the output's metadata.
        name: String,
    },
}

impl Start {
    /// The initial parameters, for parameter transfer.
    pub fn initial_params(&self) -> Option<&MlpParams> {
        match self {
            Start::Params { model, .. } => Some(&model.params),
            Start::Scratch | Start::Features { .. } => None,
        }
    }

    /// The name of the model the parameters come from (the output's `init` entry).
    pub fn init_name(&self) -> Option<&str> {
        match self {
            Start::Params { name, .. } => Some(name),
            Start::Scratch | Start::Features { .. } => None,
        }
    }

    /// The frozen feature extractor, if any (given, or brought along by a `Params` model).
    pub fn extractor(&self) -> Option<&MlpParams> {
        match self {
            Start::Scratch => None,
            Start::Params { model, .. } => model.extractor.as_ref(),
            Start::Features { extractor, .. } => Some(extractor),
        }
    }

    /// The name of the extractor's model (the output's `features` entry), if known.
    pub fn extractor_name(&self) -> Option<&str> {
        match self {
            Start::Scratch => None,
            Start::Params { model, .. } => {
                model.extractor.as_ref().and(model.meta.provenance.private()?.features.as_deref())
            }
            Start::Features { name, .. } => Some(name),
        }
    }
}

/// One training run: what to train, where, from what.
#[derive(Clone, Debug)]
pub struct TrainRequest {
    /// The arena to train in.
    pub arena: ArenaSpec,
    /// Simulator settings.
    pub sim: SimConfig,
    /// DQN hyperparameters.
    pub dqn: DqnConfig,
    /// Seed of everything random in the run.
    pub seed: u64,
    /// Random parameters, a model's parameters, or a new network on a frozen extractor.
    pub start: Start,
}

impl TrainRequest {
    /// Training from scratch: random initial parameters, no feature extractor.
    pub fn new(arena: ArenaSpec, sim: SimConfig, dqn: DqnConfig, seed: u64) -> TrainRequest {
        TrainRequest { arena, sim, dqn, seed, start: Start::Scratch }
    }

    /// Number of network inputs: the observation, plus the extractor's outputs if any.
    pub fn n_inputs(&self) -> usize {
        OBS_DIM + self.start.extractor().map_or(0, MlpParams::n_outputs)
    }
}

/// What a run produced.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// The trained private model.
    pub model: ModelFile,
    /// Episodes finished.
    pub episodes: u64,
    /// Environment steps taken.
    pub env_steps: u64,
    /// Environment step at which 5 consecutive episodes first reached the requirement.
    pub requirement_step: Option<u64>,
    /// Wall time (s) from the start of training to that step.
    pub requirement_wall_s: Option<f64>,
    /// Whole training wall time (s).
    pub wall_s: f64,
    /// Return of every episode, in order.
    pub returns: Vec<f32>,
    /// [`TrainObserver::stop_requested`] ended the run before its budget (and before the
    /// requirement, with `stop_at_requirement`).
    pub stopped: bool,
}

fn make_network(dqn: &DqnConfig, params: MlpParams) -> Result<Box<dyn QNetwork>> {
    Ok(match dqn.backend {
        Backend::Fast => Box::new(FastMlp::new(params, dqn.optimizer.clone(), dqn.batch_size)),
        #[cfg(feature = "candle")]
        Backend::Candle => Box::new(CandleMlp::new(params, dqn.optimizer.clone())?),
        #[cfg(not(feature = "candle"))]
        Backend::Candle => return Err(Error::InvalidConfig { field: "backend", reason: CANDLE_MISSING.into() }),
    })
}

/// Train one private Q-network with DQN.
///
/// Deterministic: the same request gives the same model, bit for bit. Sets flush-to-zero on the
/// calling thread (subnormal Adam moments otherwise slow updates down). When the observer asks
/// ([`TrainObserver::checkpoint_due`]), and when it stops the run, it is handed a
/// [`Checkpoint`] of the whole state, from which [`resume`](crate::resume) continues.
pub fn train(request: &TrainRequest, observer: &mut dyn TrainObserver) -> Result<TrainOutcome> {
    request.dqn.validate()?;
    check_extractor(request.start.extractor())?;
    set_flush_to_zero();
    let clock = Clock { started: Instant::now(), before_s: 0.0 };
    observer.on_start();
    let run = Run::new(request, clock)?;
    run.go(request, observer)
}

/// A run between two steps, handed to
/// [`TrainObserver::on_checkpoint`](crate::TrainObserver::on_checkpoint): everything it would
/// need to go on, borrowed from the loop.
pub struct Checkpoint<'a> {
    pub(crate) request: &'a TrainRequest,
    pub(crate) run: &'a Run,
}

impl Checkpoint<'_> {
    /// Environment steps taken so far.
    pub fn steps_done(&self) -> u64 {
        self.run.steps_done
    }

    /// Episodes finished so far.
    pub fn episodes(&self) -> u64 {
        self.run.episodes.episode
    }

    /// The online network as a model file of the steps so far (no `states`: those are drawn
    /// when training ends), with `checkpoint_step` in its metadata.
    pub fn model(&self) -> ModelFile {
        let mut model = model_of(self.request, self.run.q_network.params(), self.run, Vec::new());
        model.meta.extra.insert("checkpoint_step".into(), self.run.steps_done.to_string());
        model
    }
}

/// Wall time of a run, across a resume.
pub(crate) struct Clock {
    pub(crate) started: Instant,
    /// Seconds the run took before it was resumed.
    pub(crate) before_s: f64,
}

impl Clock {
    pub(crate) fn elapsed_s(&self) -> f64 {
        self.before_s + self.started.elapsed().as_secs_f64()
    }
}

/// The network input of a raw observation: scaled, then the extractor's outputs appended.
struct Inputs {
    scaler: ObsScaler,
    extractor: Option<FeatureExtractor>,
    scaled: [f32; OBS_DIM],
}

impl Inputs {
    fn observe(&mut self, raw: &[f32; OBS_DIM], out: &mut [f32]) {
        self.scaler.scale(raw, &mut self.scaled);
        match &mut self.extractor {
            Some(e) => e.append(&self.scaled, 1, out),
            None => out.copy_from_slice(&self.scaled),
        }
    }
}

/// Everything a training run carries from one step to the next: what a [`Checkpoint`] saves.
pub(crate) struct Run {
    pub(crate) rng: ChaCha8Rng,
    pub(crate) env: Env,
    inputs: Inputs,
    pub(crate) q_network: Box<dyn QNetwork>,
    pub(crate) target_params: MlpParams,
    pub(crate) replay: crate::replay::ReplayBuffer,
    /// The raw observations of the replay buffer's transitions, for `keep_states`.
    pub(crate) state_log: Option<crate::replay::StateLog>,
    td_update: TdUpdate,
    q_one: [f32; N_ACTIONS],
    /// The network input of the current observation.
    pub(crate) obs: Vec<f32>,
    next_obs: Vec<f32>,
    pub(crate) episodes: EpisodeTracker,
    pub(crate) epsilon: f32,
    pub(crate) losses: LossMean,
    /// Environment steps taken.
    pub(crate) steps_done: u64,
    pub(crate) clock: Clock,
}

impl Run {
    /// A run at step 0: seeded RNG, environment reset, initial parameters, empty buffers.
    pub(crate) fn new(request: &TrainRequest, clock: Clock) -> Result<Run> {
        let TrainRequest { arena, sim, dqn, seed, start } = request;
        let mut rng = ChaCha8Rng::seed_from_u64(*seed);
        let env_seed: u64 = rng.random();
        let mut env = Env::new(arena.clone(), sim.clone())?;
        let n_in = request.n_inputs();
        let extractor = start.extractor().cloned().map(|f| FeatureExtractor::new(f, 1));
        let mut inputs = Inputs { scaler: ObsScaler::new(&obs_spec(sim)), extractor, scaled: [0.0; OBS_DIM] };

        let sizes = network_sizes(n_in, &dqn.hidden);
        check_parameter_count(&sizes)?;
        crate::network::check_batch_bytes(&sizes, dqn.batch_size)?;
        check_replay_bytes(dqn, n_in)?;
        let params = initial_params(start, &sizes, &mut rng)?;
        let q_network = make_network(dqn, params.clone())?;

        let capacity = dqn.buffer_size.min(dqn.total_timesteps.max(1) as usize);
        let replay = crate::replay::ReplayBuffer::new(capacity, n_in)?;
        let state_log = if dqn.keep_states > 0 { Some(crate::replay::StateLog::new(capacity, OBS_DIM)?) } else { None };
        let mut obs = vec![0.0f32; n_in];
        inputs.observe(env.reset(Some(env_seed)), &mut obs);
        let epsilon = match dqn.epsilon {
            EpsilonSchedule::Linear { start_e, .. } | EpsilonSchedule::PerEpisode { start_e, .. } => start_e,
        };
        Ok(Run {
            rng,
            env,
            inputs,
            q_network,
            target_params: params,
            replay,
            state_log,
            td_update: TdUpdate::new(dqn, &sizes),
            q_one: [0.0; N_ACTIONS],
            obs,
            next_obs: vec![0.0f32; n_in],
            episodes: EpisodeTracker::new(arena.score_requirement),
            epsilon,
            losses: LossMean::default(),
            steps_done: 0,
            clock,
        })
    }

    /// Train from `steps_done` to the end of the budget, a stop request, or the requirement.
    pub(crate) fn go(mut self, request: &TrainRequest, observer: &mut dyn TrainObserver) -> Result<TrainOutcome> {
        let dqn = &request.dqn;
        // An episode resumed mid-way is not shown: it started before the observer was there.
        let mut recording = self.steps_done == 0 && observer.records_episode(0);
        if recording {
            observer.on_reset(&self.env);
        }
        for global_step in self.steps_done..dqn.total_timesteps {
            if observer.stop_requested() {
                observer.on_checkpoint(&Checkpoint { request, run: &self });
                return Ok(self.finish(request, true));
            }
            // Act.
            if let EpsilonSchedule::Linear { start_e, end_e, exploration_fraction } = dqn.epsilon {
                let duration = exploration_fraction * dqn.total_timesteps as f32;
                self.epsilon = linear_schedule(start_e, end_e, duration, global_step as f32);
            }
            let explore = self.rng.random::<f32>() < self.epsilon;
            let action = if explore {
                self.rng.random_range(0..N_ACTIONS)
            } else {
                self.q_network.forward(&self.obs, 1, &mut self.q_one);
                greedy_action(&self.q_one)
            };
            if let Some(log) = &mut self.state_log {
                log.push(self.env.observation()); // the state `obs` was observed from
            }
            let step = self.env.step(action);
            self.inputs.observe(self.env.observation(), &mut self.next_obs);
            if recording {
                observer.on_step(&self.env, action, (!explore).then_some(&self.q_one), self.epsilon, &step);
            }

            // Store transition. Truncation is not termination: the target still bootstraps.
            self.replay.push(&self.obs, action, step.reward * dqn.reward_scale, &self.next_obs, step.terminated);
            self.episodes.record_step(step.reward, step.goal_reached);

            if step.terminated || step.truncated {
                let report = self.episodes.end_episode(global_step + 1, &step, self.epsilon, &self.clock);
                observer.on_episode_end(&report);
                if let EpsilonSchedule::PerEpisode { decay, end_e, .. } = dqn.epsilon {
                    self.epsilon = (self.epsilon * decay).max(end_e);
                }
                if dqn.target_network_frequency == 0 {
                    sync_target(&mut self.target_params, self.q_network.params(), dqn.tau);
                }
                self.inputs.observe(self.env.reset(None), &mut self.obs);
                recording = observer.records_episode(self.episodes.episode);
                if recording {
                    observer.on_reset(&self.env);
                }
                if report.requirement_met && dqn.stop_at_requirement {
                    self.steps_done = global_step + 1;
                    return Ok(self.finish(request, false));
                }
            } else {
                self.obs.copy_from_slice(&self.next_obs);
            }

            // Learn.
            if global_step >= dqn.learning_starts && global_step % dqn.train_frequency == 0 && !self.replay.is_empty() {
                self.replay.sample(&mut self.rng, &mut self.td_update.batch);
                self.losses.add(self.td_update.step(dqn, self.q_network.as_mut(), &self.target_params));
            }

            // Sync target.
            if dqn.target_network_frequency > 0 && (global_step + 1) % dqn.target_network_frequency == 0 {
                sync_target(&mut self.target_params, self.q_network.params(), dqn.tau);
            }

            if dqn.metrics_interval > 0 && (global_step + 1) % dqn.metrics_interval == 0 {
                let mean_abs_q = if self.losses.count > 0 { self.td_update.mean_abs_q_next() } else { f32::NAN };
                let grad_norm = if self.losses.count > 0 { self.q_network.grad_norm() } else { f32::NAN };
                let means = self.losses.take();
                observer.on_metrics(&MetricsReport {
                    global_step: global_step + 1,
                    td_loss: means.loss,
                    q_values: means.mean_q,
                    td_error_abs: means.mean_abs_td_error,
                    grad_norm,
                    sps: (global_step + 1) as f64 / self.clock.elapsed_s().max(1e-9),
                    epsilon: self.epsilon,
                    mean_return: self.episodes.recent_mean_return(),
                    episodes: self.episodes.episode,
                    mean_abs_q,
                });
            }
            self.steps_done = global_step + 1;
            if self.steps_done < dqn.total_timesteps && observer.checkpoint_due(self.steps_done) {
                observer.on_checkpoint(&Checkpoint { request, run: &self });
            }
        }
        Ok(self.finish(request, false))
    }

    /// The trained model with its metadata (and its kept states), and the run's figures.
    fn finish(self, request: &TrainRequest, stopped: bool) -> TrainOutcome {
        let states = kept_states(self.state_log.as_ref(), request.dqn.keep_states, request.seed);
        let model = model_of(request, self.q_network.params(), &self, states);
        let wall_s = self.clock.elapsed_s();
        let EpisodeTracker { episode: episodes, requirement_step, requirement_wall_s, returns, .. } = self.episodes;
        TrainOutcome {
            model,
            episodes,
            env_steps: self.steps_done,
            requirement_step,
            requirement_wall_s,
            wall_s,
            returns,
            stopped,
        }
    }
}

/// The model file of `params` after `run.steps_done` steps of `request`.
pub(crate) fn model_of(request: &TrainRequest, params: &MlpParams, run: &Run, states: Vec<f32>) -> ModelFile {
    let provenance = Provenance::Private(PrivateOrigin {
        robot: None,
        init: request.start.init_name().map(str::to_string),
        features: request.start.extractor_name().map(str::to_string),
    });
    let mut meta = ModelMeta {
        format_version: crate::model_file::FORMAT_VERSION,
        obs: obs_spec(&request.sim),
        actions: action_spec(),
        hidden: request.dqn.hidden.clone(),
        arena: request.arena.name.clone(),
        env_steps: run.steps_done,
        seed: request.seed,
        provenance,
        extra: Default::default(),
    };
    meta.extra.insert("episodes".into(), run.episodes.episode.to_string());
    // Q-values are in units of reward * reward_scale, discounted by gamma.
    meta.extra.insert("reward_scale".into(), request.dqn.reward_scale.to_string());
    meta.extra.insert("gamma".into(), request.dqn.gamma.to_string());
    if let Some(step) = run.episodes.requirement_step {
        meta.extra.insert("requirement_step".into(), step.to_string());
    }
    ModelFile { params: params.clone(), extractor: request.start.extractor().cloned(), meta, states }
}

/// `keep` observations of `log` (all when it holds fewer), drawn from [`STATES_STREAM`] of
/// `seed`; none without a log.
fn kept_states(log: Option<&crate::replay::StateLog>, keep: usize, seed: u64) -> Vec<f32> {
    let Some(log) = log else { return Vec::new() };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(STATES_STREAM);
    log.sample(keep, &mut rng)
}

/// Refuse a feature extractor that does not map the observation to the action values.
pub(crate) fn check_extractor(features: Option<&MlpParams>) -> Result<()> {
    match features {
        Some(f) if f.n_inputs() != OBS_DIM || f.n_outputs() != N_ACTIONS => Err(Error::Incompatible(format!(
            "a feature extractor must map the {OBS_DIM} observation values to {N_ACTIONS} action values, this one has layer sizes {:?}",
            f.sizes()
        ))),
        _ => Ok(()),
    }
}

/// The online network's first parameters: the start's (parameter transfer), which must have
/// the layer sizes `sizes`, or PyTorch's random init drawn from `rng`.
fn initial_params(start: &Start, sizes: &[usize], rng: &mut ChaCha8Rng) -> Result<MlpParams> {
    check_parameter_count(sizes)?;
    match start.initial_params() {
        Some(p) if p.sizes() != sizes => Err(Error::Incompatible(format!(
            "initial model has layer sizes {:?}, training expects {:?} (use --hidden to match)",
            p.sizes(),
            sizes
        ))),
        Some(p) => Ok(p.clone()),
        None => Ok(MlpParams::new_random(sizes, rng)),
    }
}

/// The TD update's buffers, allocated once: a sampled minibatch, the target network's (and for
/// Double DQN the online network's) Q-values of the next observations, and the TD targets.
struct TdUpdate {
    batch: crate::replay::Batch,
    scratch: ForwardScratch,
    /// `[batch, n_actions]`
    q_next: Vec<f32>,
    /// `[batch, n_actions]`
    q_next_online: Vec<f32>,
    /// `[batch]`
    td_target: Vec<f32>,
}

impl TdUpdate {
    fn new(dqn: &DqnConfig, sizes: &[usize]) -> TdUpdate {
        let n_in = sizes[0];
        TdUpdate {
            batch: crate::replay::Batch::new(dqn.batch_size, n_in),
            scratch: ForwardScratch::new(sizes, dqn.batch_size),
            q_next: vec![0.0; dqn.batch_size * N_ACTIONS],
            q_next_online: vec![0.0; dqn.batch_size * N_ACTIONS],
            td_target: vec![0.0; dqn.batch_size],
        }
    }

    /// One TD step on the sampled `batch`: `target = r + gamma * (1 - terminated) * Q'(s',
    /// a*)`, with `a*` the online network's greedy action (Double DQN) or the target's; returns
    /// the loss and the batch's statistics, before the step.
    fn step(&mut self, dqn: &DqnConfig, q_network: &mut dyn QNetwork, target_params: &MlpParams) -> TdStats {
        let (batch, b) = (&self.batch, dqn.batch_size);
        forward(target_params, &batch.next_obs, b, &mut self.scratch, &mut self.q_next);
        if dqn.double_dqn {
            q_network.forward(&batch.next_obs, b, &mut self.q_next_online);
        }
        for i in 0..b {
            let row = &self.q_next[i * N_ACTIONS..(i + 1) * N_ACTIONS];
            let next_value = if dqn.double_dqn {
                row[greedy_action(&self.q_next_online[i * N_ACTIONS..(i + 1) * N_ACTIONS])]
            } else {
                row.iter().copied().fold(f32::NEG_INFINITY, f32::max)
            };
            self.td_target[i] = batch.rewards[i] + dqn.gamma * (1.0 - batch.terminated[i]) * next_value;
        }
        let td_loss = RecordedTdLoss {
            loss: TdLoss::new(&dqn.optimizer, &batch.actions, &self.td_target),
            stats: Default::default(),
        };
        q_network.train_step(&batch.obs, b, &td_loss);
        td_loss.stats.get()
    }
}

impl TdUpdate {
    /// Mean |Q| of the target network's values of the last update's next observations.
    fn mean_abs_q_next(&self) -> f32 {
        (self.q_next.iter().map(|q| f64::from(q.abs())).sum::<f64>() / self.q_next.len() as f64) as f32
    }
}

/// The means of the TD updates' [`TdStats`] since they were last taken: the TD loss, the mean
/// Q-value and the mean |TD error|.
#[derive(Default)]
pub(crate) struct LossMean {
    /// Sums of loss, mean Q, mean |TD error|.
    pub(crate) sums: [f64; 3],
    pub(crate) count: u64,
}

impl LossMean {
    fn add(&mut self, stats: TdStats) {
        let TdStats { loss, mean_q, mean_abs_td_error } = stats;
        for (sum, value) in self.sums.iter_mut().zip([loss, mean_q, mean_abs_td_error]) {
            *sum += f64::from(value);
        }
        self.count += 1;
    }

    /// The means of every field (NaN without updates), then start over.
    fn take(&mut self) -> TdStats {
        let [loss, mean_q, mean_abs_td_error] =
            self.sums.map(|sum| if self.count > 0 { (sum / self.count as f64) as f32 } else { f32::NAN });
        *self = LossMean::default();
        TdStats { loss, mean_q, mean_abs_td_error }
    }
}

/// The running episode's counters, every episode's return, and the score requirement's streak.
pub(crate) struct EpisodeTracker {
    requirement: Option<f32>,
    pub(crate) streak: u32,
    pub(crate) requirement_step: Option<u64>,
    pub(crate) requirement_wall_s: Option<f64>,
    pub(crate) episode: u64,
    pub(crate) episodic_return: f32,
    pub(crate) length: u32,
    pub(crate) goals: u32,
    pub(crate) returns: Vec<f32>,
}

impl EpisodeTracker {
    fn new(requirement: Option<f32>) -> EpisodeTracker {
        EpisodeTracker {
            requirement,
            streak: 0,
            requirement_step: None,
            requirement_wall_s: None,
            episode: 0,
            episodic_return: 0.0,
            length: 0,
            goals: 0,
            returns: Vec::new(),
        }
    }

    fn record_step(&mut self, reward: f32, goal_reached: bool) {
        self.episodic_return += reward;
        self.length += 1;
        self.goals += u32::from(goal_reached);
    }

    /// Close the running episode after `global_step` env steps: update the requirement's streak
    /// (5 consecutive episodes at or above it), keep the return, start counting the next one.
    fn end_episode(&mut self, global_step: u64, step: &lfrl_sim::Step, epsilon: f32, clock: &Clock) -> EpisodeReport {
        let mut requirement_met = false;
        if let Some(req) = self.requirement {
            self.streak = if self.episodic_return >= req { self.streak + 1 } else { 0 };
            if self.streak >= REQUIREMENT_STREAK && self.requirement_step.is_none() {
                self.requirement_step = Some(global_step);
                self.requirement_wall_s = Some(clock.elapsed_s());
                requirement_met = true;
            }
        }
        let report = EpisodeReport {
            episode: self.episode,
            global_step,
            episodic_return: self.episodic_return,
            length: self.length,
            goals: self.goals,
            terminated: step.terminated,
            truncated: step.truncated,
            epsilon,
            requirement_met,
        };
        self.returns.push(self.episodic_return);
        self.episode += 1;
        self.episodic_return = 0.0;
        self.length = 0;
        self.goals = 0;
        report
    }

    /// Mean return of the last 20 episodes (NaN before the first).
    fn recent_mean_return(&self) -> f32 {
        let recent = &self.returns[self.returns.len().saturating_sub(20)..];
        if recent.is_empty() { f32::NAN } else { recent.iter().sum::<f32>() / recent.len() as f32 }
    }
}

/// `target <- tau * online + (1 - tau) * target`, in place (a deep copy when `tau == 1`).
fn sync_target(target: &mut MlpParams, online: &MlpParams, tau: f32) {
    for (t, o) in target.tensors_mut().zip(online.tensors()) {
        if tau >= 1.0 {
            t.copy_from_slice(o);
        } else {
            for (t, o) in t.iter_mut().zip(o) {
                *t = tau * o + (1.0 - tau) * *t;
            }
        }
    }
}

/// The rayon pool of `threads` threads (at least one) that runs training runs side by side.
pub(crate) fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| Error::Threads { threads, reason: e.to_string() })
}

/// Train several private models at once on an explicit rayon pool of `threads` threads, one
/// agent per task, `observers[i]` watching `requests[i]` (the caller keeps them, to read what
/// they gathered). Each run is as deterministic as when trained alone. Results in the order of
/// `requests`.
pub fn train_parallel<O: TrainObserver + Send>(
    requests: &[TrainRequest],
    observers: &mut [O],
    threads: usize,
) -> Result<Vec<Result<TrainOutcome>>> {
    use rayon::prelude::*;
    assert_eq!(requests.len(), observers.len(), "one observer per request");
    Ok(thread_pool(threads)?.install(|| {
        requests.par_iter().zip(observers.par_iter_mut()).map(|(request, observer)| train(request, observer)).collect()
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config_error(config: &DqnConfig) -> String {
        config.validate().unwrap_err().to_string()
    }

    /// `backend = "candle"` parses in every build; without the cargo feature `candle` it is
    /// refused by name instead of reaching a network that does not exist.
    #[test]
    fn the_candle_backend_parses_and_needs_its_feature() {
        let backend: Backend = serde_json::from_str("\"candle\"").unwrap();
        let config = DqnConfig { backend, ..DqnConfig::default() };
        assert_eq!(backend.is_available(), cfg!(feature = "candle"));
        if cfg!(feature = "candle") {
            config.validate().unwrap();
        } else {
            assert!(config_error(&config).contains("needs the cargo feature `candle`"), "{}", config_error(&config));
        }
        assert!(Backend::Fast.is_available());
    }

    /// Regression: `[dqn.epsilon] start_e = 2.0`, a negative reward_scale or max_grad_norm, a
    /// zero huber_delta and the like were accepted from a `--config` file.
    #[test]
    fn out_of_domain_values_are_refused_with_their_name() {
        DqnConfig::default().validate().unwrap();
        let linear = |start_e, end_e, exploration_fraction| DqnConfig {
            epsilon: EpsilonSchedule::Linear { start_e, end_e, exploration_fraction },
            ..DqnConfig::default()
        };
        let per_episode = |start_e, decay, end_e| DqnConfig {
            epsilon: EpsilonSchedule::PerEpisode { start_e, decay, end_e },
            ..DqnConfig::default()
        };
        let optimizer = |optimizer: OptimizerConfig| DqnConfig { optimizer, ..DqnConfig::default() };
        let opt = OptimizerConfig::default;
        let cases = [
            (linear(2.0, 0.02, 0.3), "start_e must be in [0, 1], got 2"),
            (linear(1.0, -0.1, 0.3), "end_e must be in [0, 1], got -0.1"),
            (linear(f32::NAN, 0.02, 0.3), "start_e must be in [0, 1], got NaN"),
            (linear(0.1, 0.5, 0.3), "end_e must be at most start_e = 0.1 for the linear schedule, got 0.5"),
            (linear(1.0, 0.02, 0.0), "exploration_fraction must be in (0, 1], got 0"),
            (linear(1.0, 0.02, 1.5), "exploration_fraction must be in (0, 1], got 1.5"),
            (per_episode(5.0, 0.99, 0.05), "start_e must be in [0, 1], got 5"),
            (per_episode(1.0, 0.99, 1.5), "end_e must be in [0, 1], got 1.5"),
            (per_episode(1.0, 1.01, 0.05), "decay must be in [0, 1], got 1.01"),
            (
                DqnConfig { buffer_size: usize::MAX, total_timesteps: u64::MAX, ..DqnConfig::default() },
                "preallocates 18446744073709551615 transitions of 28 inputs, 18446744.1 TB (236 bytes each); the \
                 most is 4 GiB (18199013 transitions)",
            ),
            (
                DqnConfig { buffer_size: 50_000_000, total_timesteps: 50_000_000, ..DqnConfig::default() },
                "buffer_size 50000000 with total_timesteps 50000000 preallocates 50000000 transitions of 28 inputs, \
                 11.8 GB (236 bytes each); the most is 4 GiB (18199013 transitions)",
            ),
            (
                DqnConfig { batch_size: 1 << 21, ..DqnConfig::default() },
                "batch_size must be at most 1048576, got 2097152",
            ),
            (
                DqnConfig { batch_size: 1 << 20, hidden: vec![4096, 4096], ..DqnConfig::default() },
                "batch_size 1048576 with layer sizes [28, 4096, 4096, 5] would take 103.4 GB for one training step; \
                 the most is 4 GiB",
            ),
            (DqnConfig { reward_scale: -1.0, ..DqnConfig::default() }, "reward_scale must be finite and > 0, got -1"),
            (DqnConfig { reward_scale: 0.0, ..DqnConfig::default() }, "reward_scale must be finite and > 0, got 0"),
            (
                DqnConfig { reward_scale: f32::INFINITY, ..DqnConfig::default() },
                "reward_scale must be finite and > 0, got inf",
            ),
            (
                optimizer(OptimizerConfig { max_grad_norm: Some(-1.0), ..opt() }),
                "max_grad_norm must be finite and > 0 (leave it out for no clipping), got -1",
            ),
            (optimizer(OptimizerConfig { max_grad_norm: Some(0.0), ..opt() }), "max_grad_norm must be finite"),
            (optimizer(OptimizerConfig { max_grad_norm: Some(f32::NAN), ..opt() }), "max_grad_norm must be finite"),
            (
                optimizer(OptimizerConfig { loss: crate::network::LossKind::Huber, huber_delta: 0.0, ..opt() }),
                "huber_delta must be finite and > 0, got 0",
            ),
            (optimizer(OptimizerConfig { huber_delta: f32::NAN, ..opt() }), "huber_delta must be finite and > 0"),
            (
                optimizer(OptimizerConfig { learning_rate: f32::INFINITY, ..opt() }),
                "learning_rate must be finite and > 0, got inf",
            ),
            (optimizer(OptimizerConfig { learning_rate: 0.0, ..opt() }), "learning_rate must be finite and > 0"),
            (optimizer(OptimizerConfig { adam_eps: 0.0, ..opt() }), "adam_eps must be finite and > 0, got 0"),
            (optimizer(OptimizerConfig { rmsprop_eps: -1e-6, ..opt() }), "rmsprop_eps must be finite and > 0"),
            (optimizer(OptimizerConfig { adam_beta1: 1.0, ..opt() }), "adam_beta1 must be in [0, 1), got 1"),
            (optimizer(OptimizerConfig { adam_beta2: -0.5, ..opt() }), "adam_beta2 must be in [0, 1), got -0.5"),
            (optimizer(OptimizerConfig { rmsprop_alpha: f32::NAN, ..opt() }), "rmsprop_alpha must be in [0, 1)"),
            (DqnConfig { gamma: f32::NAN, ..DqnConfig::default() }, "gamma must be in [0, 1], got NaN"),
            (DqnConfig { tau: 0.0, ..DqnConfig::default() }, "tau must be in (0, 1], got 0"),
        ];
        for (config, needle) in cases {
            let err = config_error(&config);
            assert!(err.starts_with("invalid config: ") && err.contains(needle), "{needle}: {err}");
        }
        // The edges of every domain are accepted.
        for config in [
            linear(0.0, 0.0, 1.0),
            per_episode(0.02, 0.0, 0.05),
            optimizer(OptimizerConfig { max_grad_norm: Some(10.0), loss: crate::network::LossKind::Huber, ..opt() }),
            optimizer(OptimizerConfig { adam_beta1: 0.0, rmsprop_alpha: 0.0, ..opt() }),
        ] {
            config.validate().unwrap();
        }
    }

    /// Values read from a config file (the CLI's `--config` TOML goes through the same serde
    /// derive) are refused the same way.
    #[test]
    fn deserialized_values_are_validated() {
        let parse = |text: &str| serde_json::from_str::<DqnConfig>(text).unwrap();
        let config =
            parse(r#"{"epsilon": {"kind": "linear", "start_e": 2.0, "end_e": 0.02, "exploration_fraction": 0.3}}"#);
        assert!(config_error(&config).contains("start_e must be in [0, 1], got 2"));
        let config = parse(r#"{"optimizer": {"loss": "huber", "huber_delta": 0.0}}"#);
        assert!(config_error(&config).contains("huber_delta must be finite and > 0, got 0"));
        let config = parse(r#"{"reward_scale": -1.0, "optimizer": {"max_grad_norm": -1.0}}"#);
        assert!(config_error(&config).contains("reward_scale must be finite and > 0, got -1"));
    }

    /// Regression: `--hidden 100000,100000` passed validation and aborted the process with
    /// "memory allocation of 40000000000 bytes failed".
    #[test]
    fn networks_above_the_parameter_cap_are_refused() {
        let config = DqnConfig { hidden: vec![100_000, 100_000], ..DqnConfig::default() };
        let err = config_error(&config);
        assert_eq!(
            err,
            "invalid config: hidden sizes [100000, 100000] make a network of 10,003,500,005 parameters \
             (28 inputs, 5 outputs); the most is 50,000,000"
        );
        let err = config_error(&DqnConfig { hidden: vec![usize::MAX, usize::MAX], ..DqnConfig::default() });
        assert!(err.contains("parameters (28 inputs, 5 outputs); the most is 50,000,000"), "{err}");
        // 28 -> 4096 -> 4096 -> 5: 16.9M parameters, allowed.
        DqnConfig { hidden: vec![4096, 4096], ..DqnConfig::default() }.validate().unwrap();

        // With a feature extractor the network has 33 inputs, which train() counts: [7053, 7053]
        // makes 49,991,669 parameters from 28 inputs and 50,026,934 from 33.
        let config = DqnConfig { hidden: vec![7053, 7053], ..DqnConfig::default() };
        config.validate().unwrap();
        let mut request = TrainRequest::new(ArenaSpec::builtin("env1").unwrap(), SimConfig::default(), config, 1);
        let extractor = MlpParams::new_random(&[OBS_DIM, 8, N_ACTIONS], &mut ChaCha8Rng::seed_from_u64(1));
        request.start = Start::Features { extractor, name: "extractor.st".into() };
        let err = train(&request, &mut NoObserver).expect_err("refused").to_string();
        assert_eq!(
            err,
            "invalid config: hidden sizes [7053, 7053] make a network of 50,026,934 parameters \
             (33 inputs, 5 outputs); the most is 50,000,000"
        );
    }

    /// Regression: a learning rate of 1e6 trained to Q-values of 1e21 with no warning.
    #[test]
    fn diverging_metrics_are_told_apart_from_sane_ones() {
        let report = |td_loss: f32, mean_abs_q: f32| MetricsReport {
            global_step: 5000,
            td_loss,
            q_values: 1.0,
            td_error_abs: 0.5,
            grad_norm: 0.1,
            sps: 1.0,
            epsilon: 0.1,
            mean_return: 0.0,
            episodes: 3,
            mean_abs_q,
        };
        assert_eq!(report(0.5, 2.0).divergence(), None);
        assert_eq!(report(f32::NAN, f32::NAN).divergence(), None, "no update yet");
        assert_eq!(report(f32::INFINITY, 2.0).divergence().unwrap(), "the TD loss is inf at step 5000");
        assert_eq!(
            report(1e30, 1e21).divergence().unwrap(),
            "the mean |Q| is 1e21 at step 5000 (sane values stay below 1e6)"
        );
        assert!(report(0.5, f32::INFINITY).divergence().is_some());

        let dqn = DqnConfig {
            total_timesteps: 2000,
            learning_starts: 100,
            metrics_interval: 1000,
            optimizer: OptimizerConfig { learning_rate: 1e6, ..OptimizerConfig::default() },
            ..DqnConfig::default()
        };
        struct Last(Vec<MetricsReport>);
        impl TrainObserver for Last {
            fn on_metrics(&mut self, report: &MetricsReport) {
                self.0.push(report.clone());
            }
        }
        let mut last = Last(Vec::new());
        let request = TrainRequest::new(ArenaSpec::builtin("env1").unwrap(), SimConfig::default(), dqn, 1);
        train(&request, &mut last).unwrap();
        assert!(last.0.iter().any(|r| r.divergence().is_some()), "{:?}", last.0);
        let sane =
            DqnConfig { total_timesteps: 2000, learning_starts: 100, metrics_interval: 1000, ..DqnConfig::default() };
        let mut last = Last(Vec::new());
        train(&TrainRequest::new(ArenaSpec::builtin("env1").unwrap(), SimConfig::default(), sane, 1), &mut last)
            .unwrap();
        assert!(last.0.iter().all(|r| r.divergence().is_none() && r.mean_abs_q.is_finite()), "{:?}", last.0);
    }

    #[test]
    fn linear_schedule_matches_cleanrl() {
        assert_eq!(linear_schedule(1.0, 0.05, 100.0, 0.0), 1.0);
        assert!((linear_schedule(1.0, 0.05, 100.0, 50.0) - 0.525).abs() < 1e-6);
        assert_eq!(linear_schedule(1.0, 0.05, 100.0, 1000.0), 0.05);
    }

    #[test]
    fn huber_matches_pytorch() {
        // torch.nn.HuberLoss(delta=1.0): 0.5 x^2 inside, |x| - 0.5 outside.
        assert_eq!(huber(0.5, 1.0), (0.125, 0.5));
        assert_eq!(huber(-3.0, 1.0), (2.5, -1.0));
        assert_eq!(huber(3.0, 2.0), (4.0, 2.0));
    }

    #[test]
    fn td_loss_matches_hand_computed_values() {
        // q = [[1, 2], [3, 4]], actions [1, 0], targets [0, 5]: errors 2 and -2.
        // MSE: (4 + 4) / 2 = 4, grad = 2 * error / 2 = [2, -2].
        // Huber (delta 1): (1.5 + 1.5) / 2 = 1.5, grad = sign(error) / 2 = [0.5, -0.5].
        let q = [1.0, 2.0, 3.0, 4.0];
        let (actions, targets) = ([1, 0], [0.0, 5.0]);
        let mut grad = [0.0; 2];
        // Either way the taken actions' Q-values are 2 and 3 (mean 2.5), the mean |error| 2.
        let mse = TdLoss { actions: &actions, targets: &targets, kind: LossKind::Mse, huber_delta: 1.0 };
        assert_eq!(mse.loss_and_gradient(&q, 2, 2, &mut grad), 4.0);
        assert_eq!(grad, [2.0, -2.0]);
        let stats = TdStats { loss: 4.0, mean_q: 2.5, mean_abs_td_error: 2.0 };
        assert_eq!(mse.loss_gradient_and_stats(&q, 2, 2, &mut grad), stats);
        let huber = TdLoss { kind: LossKind::Huber, ..mse };
        assert_eq!(huber.loss_and_gradient(&q, 2, 2, &mut grad), 1.5);
        assert_eq!(grad, [0.5, -0.5]);
        assert_eq!(huber.loss_gradient_and_stats(&q, 2, 2, &mut grad), TdStats { loss: 1.5, ..stats });
        assert!(matches!(huber.support(), GradientSupport::OnePerRow(a) if a == [1, 0]));
    }

    #[test]
    fn soft_sync_blends_and_hard_sync_copies() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let a = MlpParams::new_random(&[3, 4, 2], &mut rng);
        let mut t = MlpParams::new_random(&[3, 4, 2], &mut rng);
        let before = t.weights(0)[0];
        sync_target(&mut t, &a, 0.5);
        assert!((t.weights(0)[0] - 0.5 * (before + a.weights(0)[0])).abs() < 1e-6);
        sync_target(&mut t, &a, 1.0);
        assert_eq!(t, a);
    }
}
