//! [`DqnConfig`]: every DQN hyperparameter (cleanrl's names), its defaults and its checks, and
//! the limits the checks enforce.

use lfrl_sim::{N_ACTIONS, OBS_DIM};
use serde::{Deserialize, Serialize};

use crate::network::{OptimizerConfig, check_parameter_count};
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
pub(crate) const CANDLE_MISSING: &str = "= \"candle\" needs the cargo feature `candle`, and this build was made without it \
     (rebuild with `cargo build --release --features candle`)";

/// The most bytes a replay buffer preallocates ([`ReplayBuffer::bytes`](crate::ReplayBuffer::bytes)):
/// 4 GiB, 18,199,013 transitions of the 28-value observation. `lfrl train` trains up to one run
/// per thread at once, each with its own buffer: two cores hold two, 8 GiB.
pub const MAX_REPLAY_BYTES: u64 = 4 << 30;
/// The most rewards an n-step TD target sums ([`DqnConfig::n_step`]): an episode's 500 steps.
pub const MAX_N_STEP: usize = 500;
/// The most samples per DQN update.
pub const MAX_BATCH: usize = 1 << 20;
/// The most observations [`DqnConfig::keep_states`] may ask for: 1,000,000 (112 MB in the
/// model file), the `states` limit of model files.
pub const MAX_KEEP_STATES: usize = 1_000_000;
/// States the robots of `lfrl lifelong` and `lfrl reproduce` keep when their fusions sample
/// visited states (and what docs/guide.md recommends for `lfrl train --keep-states`): 10,000
/// observations, 1.1 MB of the model file (the network is 26 KB). Fewer fused worse shared
/// models (docs/results.md, "Retention: fusing on the states robots visit").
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
    /// n-step returns (Sutton & Barto 2018, ch. 7; Rainbow's 3): the TD target sums the next
    /// `n_step` rewards of the same episode, discounted, and bootstraps from the observation
    /// after them with `gamma^n_step`; fewer where the episode ends or the buffer's newest
    /// transition comes first. 1: one-step targets, ROBOTIS's.
    pub n_step: usize,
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
    /// A dueling head (Wang et al. 2016): the output layer learns as `Q = V + A - mean A`, a
    /// value and advantages on the last hidden layer, so a TD error on one action moves every
    /// action's value. The model stays a plain Q-network (the heads are linear: their sum is one
    /// layer), so it fuses and transfers as any other. The fast backend only. Off by default.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub dueling: bool,
    /// Observations the network sees at once (frame stacking, as Atari DQN's 4): the current
    /// one and the `history - 1` before it, newest first, an episode's first repeated; the
    /// model's observation spec records it (`ObsSpec::history`), and models of other histories
    /// neither fuse nor transfer. 1 (the default): the current observation. At most
    /// [`MAX_HISTORY`].
    #[serde(skip_serializing_if = "is_one")]
    pub history: usize,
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
    /// What a run that starts from a trained model does to keep what it knows (`[dqn.transfer]`;
    /// every default off, and a run from scratch ignores it).
    pub transfer: crate::transfer::TransferConfig,
    /// Prioritized replay (`[dqn.prioritized]`; off by default: uniform draws).
    pub prioritized: crate::replay::priority::PrioritizedConfig,
    /// A curriculum over goal distance (`[dqn.goal_curriculum]`; off by default).
    pub goal_curriculum: GoalCurriculum,
    /// A recurrent layer (GRU) whose state the network sees beside the observation
    /// (`[dqn.recurrent]`; off by default, and then left out of a written config).
    #[serde(skip_serializing_if = "crate::RecurrentConfig::is_default")]
    pub recurrent: crate::RecurrentConfig,
}

/// `[dqn.goal_curriculum]`: for the first `steps` environment steps every goal drawn lies
/// within a radius of the robot ([`lfrl_sim::Env::set_goal_range`]) that grows linearly from
/// `start` to `end` metres; after them, the arena's rule alone. Off with `steps = 0` (the
/// default), the bits of a run without it. A grid rule's `min_separation` (1 m per axis in
/// ROBOTIS's arenas) puts no goal nearer than it, so `start` should exceed it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GoalCurriculum {
    /// Environment steps the curriculum lasts; 0: off.
    pub steps: u64,
    /// The radius at step 0, m.
    pub start: f32,
    /// The radius at step `steps`, m, at least `start`.
    pub end: f32,
}

impl Default for GoalCurriculum {
    fn default() -> GoalCurriculum {
        GoalCurriculum { steps: 0, start: 1.5, end: 4.0 }
    }
}

impl GoalCurriculum {
    /// The goal radius at `step`: `None` when off or over.
    pub fn range_at(&self, step: u64) -> Option<f32> {
        (step < self.steps).then(|| self.start + (self.end - self.start) * (step as f64 / self.steps as f64) as f32)
    }

    fn validate(&self) -> Result<()> {
        if !(self.start.is_finite() && self.start > 0.0) {
            return invalid("goal_curriculum.start", format!("must be finite and > 0, got {}", self.start));
        }
        if !(self.end.is_finite() && self.end >= self.start) {
            return invalid(
                "goal_curriculum.end",
                format!("must be finite and at least start = {}, got {}", self.start, self.end),
            );
        }
        Ok(())
    }
}

/// Most [`DqnConfig::history`].
pub const MAX_HISTORY: usize = 8;

fn is_one(value: &usize) -> bool {
    *value == 1
}

impl Default for DqnConfig {
    fn default() -> DqnConfig {
        DqnConfig {
            total_timesteps: 250_000,
            hidden: vec![64, 64],
            buffer_size: 100_000,
            gamma: 0.99,
            n_step: 1,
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
            transfer: crate::transfer::TransferConfig::default(),
            prioritized: crate::replay::priority::PrioritizedConfig::default(),
            goal_curriculum: GoalCurriculum::default(),
            dueling: false,
            history: 1,
            recurrent: crate::RecurrentConfig::default(),
        }
    }
}

impl DqnConfig {
    /// Reject values that would make training meaningless, panic or abort: every number
    /// outside its domain (NaN and infinities included), and hidden sizes that make a network
    /// of more than [`MAX_PARAMETERS`](crate::network::MAX_PARAMETERS) parameters (counting the
    /// [`OBS_DIM`] inputs and [`N_ACTIONS`] outputs; [`train`](crate::train) checks again with a feature
    /// extractor's extra inputs), a replay buffer of more than [`MAX_REPLAY_BYTES`], or
    /// batches of more than [`MAX_BATCH`]: all before anything is allocated. Also a backend this
    /// build does not have ([`Backend::is_available`]).
    ///
    /// Errors are [`Error::InvalidConfig`], naming the field.
    pub fn validate(&self) -> Result<()> {
        if !self.backend.is_available() {
            return invalid("backend", CANDLE_MISSING.into());
        }
        self.transfer.validate()?;
        self.prioritized.validate()?;
        self.goal_curriculum.validate()?;
        self.recurrent.validate(self)?;
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return invalid("hidden", format!("sizes must be positive, got {:?}", self.hidden));
        }
        if !(1..=MAX_HISTORY).contains(&self.history) {
            return invalid("history", format!("must be in 1..={MAX_HISTORY}, got {}", self.history));
        }
        let n_obs = OBS_DIM * self.history;
        check_parameter_count(&network_sizes(n_obs, &self.hidden))?;
        for (field, value) in [("batch_size", self.batch_size), ("buffer_size", self.buffer_size)] {
            if value == 0 {
                return invalid(field, "must be at least 1, got 0".into());
            }
        }
        check_replay_bytes(self, n_obs)?;
        if self.keep_states > MAX_KEEP_STATES {
            return invalid(
                "keep_states",
                format!("must be at most {MAX_KEEP_STATES}, got {} (the states of a model file)", self.keep_states),
            );
        }
        if self.batch_size > MAX_BATCH {
            return invalid("batch_size", format!("must be at most {MAX_BATCH}, got {}", self.batch_size));
        }
        crate::network::check_batch_bytes(&network_sizes(n_obs, &self.hidden), self.batch_size)?;
        if !(0.0..=1.0).contains(&self.gamma) {
            return invalid("gamma", format!("must be in [0, 1], got {}", self.gamma));
        }
        if !(1..=MAX_N_STEP).contains(&self.n_step) {
            return invalid("n_step", format!("must be in 1..={MAX_N_STEP}, got {}", self.n_step));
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
/// it holds min(buffer_size, total_timesteps) transitions, preallocated (and their priorities'
/// sum tree with `[dqn.prioritized]`).
pub(crate) fn check_replay_bytes(dqn: &DqnConfig, n_inputs: usize) -> Result<()> {
    let capacity = (dqn.buffer_size as u64).min(dqn.total_timesteps.max(1));
    let slots = capacity.try_into().unwrap_or(usize::MAX);
    let mut bytes = crate::ReplayBuffer::bytes(slots, n_inputs);
    if dqn.prioritized.is_active() {
        // Capped so that `next_power_of_two` cannot overflow; such a buffer is refused anyway.
        bytes = bytes.saturating_add(crate::replay::priority::Priorities::bytes(slots.min(1 << 40)));
    }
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
pub(crate) fn network_sizes(n_in: usize, hidden: &[usize]) -> Vec<usize> {
    crate::network::layer_sizes(n_in, hidden, N_ACTIONS)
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
}
