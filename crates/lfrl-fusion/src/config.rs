//! [`FusionConfig`]: every setting of a fusion, with the paper's defaults.

use serde::{Deserialize, Serialize};

use lfrl_rl::human_bytes;

use crate::error::Error;

mod choices;

pub use choices::{LrSchedule, Method, Normalization, RolloutShares, Sampling, Shares, StudentInit, VisitedLabels};

/// Every setting of a fusion. `Default` holds the paper's settings where it has them and
/// measured ones elsewhere.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FusionConfig {
    /// K, the number of generated samples (the paper: 50,000); at least [`MIN_SAMPLES`], at
    /// most [`MAX_SAMPLES`], and their arrays at most [`MAX_FUSION_BYTES`] for the models fused
    /// ([`FusionConfig::check_memory`]).
    pub samples: usize,
    /// How samples are drawn.
    pub sampling: Sampling,
    /// How labels weigh the models.
    pub method: Method,
    /// How scores become the distribution of formula (1) (entropy confidences, also reported
    /// for the other methods).
    pub normalization: Normalization,
    /// The largest share of a sample's weight any input may take, in (0, 1]: the weights of
    /// entropy, variance, std_dev and uniform are capped by water-filling (the excess shared
    /// among the inputs under the cap in proportion to their weights), so a confident liar
    /// cannot take more; below `1 / n` every input weighs `1 / n`. `None` (the default, left
    /// out of the JSON): no cap. Not with fedavg or median, which do not weigh.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_share: Option<f64>,
    /// Hidden layer widths of the new shared model; `None`: the shared input's, else the first
    /// private model's. At most [`MAX_PARAMETERS`](lfrl_rl::network::MAX_PARAMETERS)
    /// parameters in all.
    pub hidden: Option<Vec<usize>>,
    /// Seed of the samples, the split, the network init and the batch order.
    pub seed: u64,
    /// Share of the samples held out for early stopping and the reported fit, in (0, 1).
    pub validation_fraction: f32,
    /// Passes over the training samples (the length of the cosine schedule).
    pub max_epochs: usize,
    /// Stop after this many epochs without a lower held-out MSE (0: never stop early), lower by
    /// [`FusionConfig::min_improvement`]. The best epoch's parameters are kept either way.
    pub patience: usize,
    /// Training rows an epoch takes: each epoch steps through this many of them, a fresh
    /// random choice every epoch (all of them when fewer are left), so the rounds of
    /// [`FusionConfig::rollout_steps`] add rows without adding steps. 0 (the default, left out
    /// of the JSON): every row every epoch.
    #[serde(skip_serializing_if = "is_zero")]
    pub epoch_rows: usize,
    /// Samples per Adam step. A larger batch takes fewer, better-averaged steps an epoch, and
    /// parallel shards ([`FusionConfig::gradient_shards`]) have more rows each; raise
    /// `learning_rate` with it.
    pub batch_size: usize,
    /// Adam step size (after the warm-up, at the first epoch of the cosine schedule, before any
    /// plateau reduction).
    pub learning_rate: f32,
    /// The learning rate over the epochs.
    pub lr_schedule: LrSchedule,
    /// Linear learning-rate warm-up over this many epochs' steps: step `t` (from 0) of the
    /// first `warmup_epochs x steps per epoch` takes `learning_rate x (t + 1) / that many`.
    /// 0 (the default): none. Large batches at a large rate need it (Goyal et al. 2017). A run
    /// of fewer epochs warms up over all but its last (`--epochs 2` beside a recipe's 2-epoch
    /// warm-up: one).
    #[serde(skip_serializing_if = "is_zero")]
    pub warmup_epochs: usize,
    /// Weight averaging (SWA, Izmailov et al. 2018): the student kept is the mean of the
    /// parameters after each of the schedule's last `average_epochs` epochs (after the last
    /// round of [`FusionConfig::rollout_steps`] that falls among them), not the epoch of the
    /// lowest held-out MSE (every epoch's when more than [`FusionConfig::max_epochs`]). A
    /// distillation that stops before them keeps its best epoch. 0 (the default, left out of
    /// the JSON): off.
    #[serde(skip_serializing_if = "is_zero")]
    pub average_epochs: usize,
    /// The relative decrease of the held-out MSE below the best so far that counts as an
    /// improvement for [`FusionConfig::patience`] and [`LrSchedule::Plateau`], in [0, 1): 0.01
    /// asks for 1% lower. 0 (the default): any decrease. The best epoch's parameters are kept on
    /// any decrease.
    #[serde(skip_serializing_if = "is_zero_f64")]
    pub min_improvement: f64,
    /// [`LrSchedule::Plateau`]: the factor of each reduction, in (0, 1).
    #[serde(skip_serializing_if = "is_default_plateau_factor")]
    pub plateau_factor: f32,
    /// [`LrSchedule::Plateau`]: epochs without an improvement before each reduction, at least 1.
    #[serde(skip_serializing_if = "is_default_plateau_patience")]
    pub plateau_patience: usize,
    /// Shards of every batch for a data-parallel step: each shard's gradient is computed on the
    /// fusion's threads, the shards' gradients summed in shard order, then one Adam step. The
    /// split depends on the batch size and this count only, so the bytes do not depend on the
    /// thread count; they do depend on this count (sums in another order). 1 (the default):
    /// the whole batch on the calling thread, today's step. At most [`MAX_GRADIENT_SHARDS`].
    #[serde(skip_serializing_if = "is_one")]
    pub gradient_shards: usize,
    /// Where training starts.
    pub init: StudentInit,
    /// Weight of the policy-distillation term added to the MSE of formula (6): the KL
    /// divergence from `softmax(label / T)` to `softmax(output / T)` per sample (Rusu et al.
    /// 2016). 0 (the default): the paper's MSE alone. It keeps the order of near-tied
    /// Q-values, and so the greedy actions, which the MSE alone blurs; as a prior, its shared
    /// models are better in some arenas and worse in others (docs/results.md, "Fusion fit against
    /// prior").
    pub kl_weight: f32,
    /// T of the policy-distillation term, in Q units (reward x reward_scale); > 0.
    pub kl_temperature: f32,
    /// Largest goal distance of uniform samples, m; `None`: the largest diagonal of the
    /// built-in arenas' wall bounds, `sqrt(2) x ArenaSpec::scale()` (7.07 m, the 5 m plaza).
    pub max_goal_distance: Option<f32>,
    /// [`Sampling::Mixed`]: the share of visited states among the samples, in (0, 1]; `None`:
    /// [`DEFAULT_VISITED_FRACTION`]. Left out of the JSON when `None` (a shared model records
    /// it resolved when its sampling was mixed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub visited_fraction: Option<f32>,
    /// [`Sampling::Visited`] and [`Sampling::Mixed`]: the most states the new shared model
    /// carries (a seeded reservoir of the visited states it was distilled on), at least 1, at
    /// most [`MAX_KEEP_STATES`](lfrl_rl::MAX_KEEP_STATES); `None`: [`DEFAULT_MAX_STATES`]. Left
    /// out of the JSON when `None` (recorded resolved with visited or mixed sampling).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_states: Option<usize>,
    /// Visited and mixed sampling: how the new shared model's reservoir of states
    /// ([`FusionConfig::max_states`]) is shared among the arenas its states came from.
    /// [`Shares::ByArrival`] (the default, left out of the JSON): a seeded reservoir of the
    /// visited samples, each the same chance. [`Shares::PerArena`]: every arena the same share
    /// of it, drawn from all the inputs' states, the states grouped by arena and their arenas
    /// recorded in the file (`state_arenas`), so the arenas of the generations before keep
    /// their share.
    #[serde(skip_serializing_if = "Shares::is_by_arrival")]
    pub reservoir: Shares,
    /// Visited and mixed sampling: how the visited samples are drawn from the inputs' states
    /// when they hold more than wanted. [`Shares::ByArrival`] (the default, left out of the
    /// JSON): each state the same chance. [`Shares::PerArena`]: every arena the same share of
    /// the visited samples.
    #[serde(skip_serializing_if = "Shares::is_by_arrival")]
    pub visited_shares: Shares,
    /// Visited and mixed sampling: who labels the visited samples. [`VisitedLabels::Method`]
    /// (the default, left out of the JSON): every model, by [`FusionConfig::method`].
    /// [`VisitedLabels::Owner`]: the input that carried the state.
    #[serde(skip_serializing_if = "VisitedLabels::is_method")]
    pub visited_labels: VisitedLabels,
    /// On-policy distillation (DAgger, Ross et al. 2011): in each of
    /// [`FusionConfig::rollout_rounds`] rounds during the distillation the student drives this
    /// many steps greedily in every built-in arena its inputs come from (a private's arena, the
    /// arenas of a shared input's states); the states it visits, labelled by that arena's
    /// privates (or the shared input, for the arenas of the generations before), join the
    /// samples for the epochs that remain. 0 (the default, left out of the JSON): none. Not with
    /// [`Method::Fedavg`].
    #[serde(skip_serializing_if = "is_zero")]
    pub rollout_steps: usize,
    /// Rounds of [`FusionConfig::rollout_steps`], splitting the schedule's
    /// [`FusionConfig::max_epochs`] evenly: round r of R after epoch `max_epochs x r / (R + 1)`
    /// (a distillation that stops early skips the rounds after it); at least 1.
    #[serde(skip_serializing_if = "is_default_rollout_rounds")]
    pub rollout_rounds: usize,
    /// How each round shares its steps among the arenas: [`RolloutShares::Equal`] (the
    /// default, left out of the JSON) or by the collisions of the round before.
    #[serde(skip_serializing_if = "RolloutShares::is_equal")]
    pub rollout_shares: RolloutShares,
}

/// [`FusionConfig::rollout_rounds`] by default.
pub const DEFAULT_ROLLOUT_ROUNDS: usize = 1;

fn is_default_rollout_rounds(value: &usize) -> bool {
    *value == DEFAULT_ROLLOUT_ROUNDS
}

/// Most [`FusionConfig::gradient_shards`].
pub const MAX_GRADIENT_SHARDS: usize = 256;
/// [`FusionConfig::plateau_factor`] by default: halve the rate.
pub const DEFAULT_PLATEAU_FACTOR: f32 = 0.5;
/// [`FusionConfig::plateau_patience`] by default.
pub const DEFAULT_PLATEAU_PATIENCE: usize = 5;

pub(crate) fn is_zero(value: &usize) -> bool {
    *value == 0
}

fn is_one(value: &usize) -> bool {
    *value == 1
}

fn is_zero_f64(value: &f64) -> bool {
    *value == 0.0
}

fn is_default_plateau_factor(value: &f32) -> bool {
    *value == DEFAULT_PLATEAU_FACTOR
}

fn is_default_plateau_patience(value: &usize) -> bool {
    *value == DEFAULT_PLATEAU_PATIENCE
}

/// The share of visited states in [`Sampling::Mixed`] by default: half.
pub const DEFAULT_VISITED_FRACTION: f32 = 0.5;
/// States a shared model carries at most by default ([`FusionConfig::max_states`]): 20,000
/// observations, 2.2 MB of its file (the network is 26 KB): two robots' worth at the 10,000
/// `lfrl train --keep-states` keeps, so a generation fused from one new private keeps a third
/// of its reservoir new and two thirds from the arenas before.
pub const DEFAULT_MAX_STATES: usize = 20_000;

impl Default for FusionConfig {
    fn default() -> FusionConfig {
        FusionConfig {
            samples: 50_000,
            sampling: Sampling::Uniform,
            method: Method::Entropy,
            normalization: Normalization::Shift,
            max_share: None,
            hidden: None,
            seed: 0,
            validation_fraction: 0.1,
            // 500 epochs leave room for the fits that still improve late (a private fused with
            // a shared model); early stopping ends the others. Batch 64 fits better than 128 at
            // the same cost per epoch. The options that fit the labels better made no prior
            // better on every count. Measured in docs/results.md, "Fusion fit against prior".
            max_epochs: 500,
            patience: 40,
            epoch_rows: 0,
            batch_size: 64,
            learning_rate: 1e-3,
            lr_schedule: LrSchedule::Constant,
            warmup_epochs: 0,
            average_epochs: 0,
            min_improvement: 0.0,
            plateau_factor: DEFAULT_PLATEAU_FACTOR,
            plateau_patience: DEFAULT_PLATEAU_PATIENCE,
            gradient_shards: 1,
            init: StudentInit::Random,
            kl_weight: 0.0,
            kl_temperature: 0.1,
            max_goal_distance: None,
            visited_fraction: None,
            max_states: None,
            reservoir: Shares::ByArrival,
            visited_shares: Shares::ByArrival,
            visited_labels: VisitedLabels::Method,
            rollout_steps: 0,
            rollout_rounds: DEFAULT_ROLLOUT_ROUNDS,
            rollout_shares: RolloutShares::Equal,
        }
    }
}

/// Fewest samples a fusion takes.
pub const MIN_SAMPLES: usize = 10;
/// Most samples a fusion takes: 200 times the paper's 50,000 (3.1 GB of arrays with one model,
/// [`sample_bytes`]).
pub const MAX_SAMPLES: usize = 10_000_000;
/// Most bytes the arrays of a fusion's samples may take ([`sample_bytes`]): 8 GiB, so two
/// fusions side by side (`lfrl lifelong` on two cores) fit in 24 GB.
pub const MAX_FUSION_BYTES: u64 = 8 << 30;

/// Bytes a fusion allocates per sample for `n_models` models of `n_inputs` inputs and
/// `n_actions` actions: the raw and the scaled inputs (`2 x n_inputs` f32), the scores
/// (`n_models x n_actions` f32), the label and the fit's prediction (`2 x n_actions` f32), the
/// confidences, weights and entropies (`3 x n_models` f64) and the batch order (one u32). 268 +
/// 44 per model for the ROBOTIS observation (28 inputs, 5 actions).
pub fn sample_bytes(n_models: usize, n_inputs: usize, n_actions: usize) -> u64 {
    let (m, i, a) = (n_models as u64, n_inputs as u64, n_actions as u64);
    4 * (2 * i + m * a + 2 * a) + 8 * 3 * m + 4
}

impl FusionConfig {
    /// Refuse values outside their domains with an [`Error::InvalidConfig`] naming the field
    /// and the value.
    pub fn validate(&self) -> Result<(), Error> {
        if self.samples < MIN_SAMPLES {
            return invalid("samples", format!("must be at least {MIN_SAMPLES}, got {}", self.samples));
        }
        if self.samples > MAX_SAMPLES {
            let bytes = (self.samples as u64).saturating_mul(sample_bytes(1, lfrl_sim::OBS_DIM, lfrl_sim::N_ACTIONS));
            return invalid(
                "samples",
                format!(
                    "must be at most {MAX_SAMPLES}, got {}: their arrays would take {} with one model",
                    self.samples,
                    human_bytes(bytes)
                ),
            );
        }
        let fraction = self.validation_fraction;
        if !(fraction.is_finite() && fraction > 0.0 && fraction < 1.0) {
            return invalid("validation_fraction", format!("must be in (0, 1), got {fraction}"));
        }
        self.check_schedule()?;
        if self.rollout_steps > MAX_SAMPLES {
            return invalid("rollout_steps", format!("must be at most {MAX_SAMPLES}, got {}", self.rollout_steps));
        }
        if self.rollout_steps > 0 && self.method == Method::Fedavg {
            return invalid("rollout_steps", "needs a method that distills, got fedavg".to_string());
        }
        for (field, value) in
            [("max_epochs", self.max_epochs), ("batch_size", self.batch_size), ("rollout_rounds", self.rollout_rounds)]
        {
            if value == 0 {
                return invalid(field, "must be at least 1, got 0".to_string());
            }
        }
        for (field, value) in [("learning_rate", self.learning_rate), ("kl_temperature", self.kl_temperature)] {
            if !(value.is_finite() && value > 0.0) {
                return invalid(field, format!("must be finite and > 0, got {value}"));
            }
        }
        if !(self.kl_weight.is_finite() && self.kl_weight >= 0.0) {
            return invalid("kl_weight", format!("must be finite and >= 0, got {}", self.kl_weight));
        }
        if let Normalization::Softmax { temperature } = self.normalization
            && !(temperature.is_finite() && temperature > 0.0)
        {
            return invalid("normalization.temperature", format!("must be finite and > 0, got {temperature}"));
        }
        self.check_max_share()?;
        if let Some(hidden) = &self.hidden {
            // At least one layer, as DQN needs to train from the shared model.
            if hidden.is_empty() || hidden.contains(&0) {
                return invalid("hidden", format!("sizes must be positive, and at least one, got {hidden:?}"));
            }
            // The ROBOTIS observation and actions; `fuse` checks again with the inputs' sizes.
            let sizes = lfrl_rl::network::layer_sizes(lfrl_sim::OBS_DIM, hidden, lfrl_sim::N_ACTIONS);
            lfrl_rl::network::check_parameter_count(&sizes).map_err(Error::config_of)?;
        }
        if let Some(fraction) = self.visited_fraction
            && !(fraction.is_finite() && fraction > 0.0 && fraction <= 1.0)
        {
            return invalid("visited_fraction", format!("must be in (0, 1], got {fraction}"));
        }
        if let Some(states) = self.max_states
            && !(1..=lfrl_rl::MAX_KEEP_STATES).contains(&states)
        {
            return invalid("max_states", format!("must be between 1 and {}, got {states}", lfrl_rl::MAX_KEEP_STATES));
        }
        if let Some(distance) = self.max_goal_distance
            && !(distance.is_finite() && distance > lfrl_sim::GOAL_RADIUS)
        {
            return invalid(
                "max_goal_distance",
                format!("must be finite and above the goal radius {} m, got {distance}", lfrl_sim::GOAL_RADIUS),
            );
        }
        self.check_sampling_rules()
    }

    /// [`FusionConfig::max_share`] in (0, 1], and with a method that weighs the inputs.
    fn check_max_share(&self) -> Result<(), Error> {
        let Some(share) = self.max_share else { return Ok(()) };
        if !(share.is_finite() && share > 0.0 && share <= 1.0) {
            return invalid("max_share", format!("must be in (0, 1], got {share}"));
        }
        if matches!(self.method, Method::Fedavg | Method::Median) {
            return invalid(
                "max_share",
                format!("needs `method` entropy, uniform, variance or std_dev, got {}", self.method.name()),
            );
        }
        Ok(())
    }

    /// The schedule's and the data-parallel step's fields in their domains.
    fn check_schedule(&self) -> Result<(), Error> {
        let improvement = self.min_improvement;
        if !(improvement.is_finite() && (0.0..1.0).contains(&improvement)) {
            return invalid("min_improvement", format!("must be in [0, 1), got {improvement}"));
        }
        let factor = self.plateau_factor;
        if !(factor.is_finite() && factor > 0.0 && factor < 1.0) {
            return invalid("plateau_factor", format!("must be in (0, 1), got {factor}"));
        }
        if self.plateau_patience == 0 {
            return invalid("plateau_patience", "must be at least 1, got 0".to_string());
        }
        if !(1..=MAX_GRADIENT_SHARDS).contains(&self.gradient_shards) {
            return invalid(
                "gradient_shards",
                format!("must be between 1 and {MAX_GRADIENT_SHARDS}, got {}", self.gradient_shards),
            );
        }
        Ok(())
    }

    /// The rules between fields: `visited_fraction` needs mixed or auto sampling;
    /// `max_states`, a `per_arena` `reservoir` or `visited_shares`, `owner` `visited_labels`
    /// need visited, mixed or auto.
    /// The reason names the other field in backquotes (`` `sampling` ``), so a caller can name
    /// its flag instead.
    fn check_sampling_rules(&self) -> Result<(), Error> {
        let sampling = self.sampling.name();
        if self.visited_fraction.is_some() && !matches!(self.sampling, Sampling::Mixed | Sampling::Auto) {
            return invalid("visited_fraction", format!("needs `sampling` mixed or auto, got {sampling}"));
        }
        if self.sampling.may_use_states() {
            return Ok(());
        }
        let state_settings = [
            ("max_states", self.max_states.is_some()),
            ("reservoir", !self.reservoir.is_by_arrival()),
            ("visited_shares", !self.visited_shares.is_by_arrival()),
            ("visited_labels", !self.visited_labels.is_method()),
        ];
        match state_settings.into_iter().find(|&(_, set)| set) {
            Some((field, _)) => invalid(field, format!("needs `sampling` visited, mixed or auto, got {sampling}")),
            None => Ok(()),
        }
    }

    /// The config a fusion of inputs that carry states (`any_states`) or not runs:
    /// [`Sampling::Auto`] resolved ([`Sampling::resolve`]); resolved to uniform, the settings
    /// of states are dropped (`visited_fraction`, `max_states`, `reservoir`, `visited_shares`,
    /// `visited_labels` to their defaults), so the config recorded is a valid uniform one. Any other sampling:
    /// the config as it is.
    pub fn resolved_for(&self, any_states: bool) -> FusionConfig {
        match self.sampling.resolve(any_states) {
            Sampling::Uniform if self.sampling == Sampling::Auto => FusionConfig {
                sampling: Sampling::Uniform,
                visited_fraction: None,
                max_states: None,
                reservoir: Shares::ByArrival,
                visited_shares: Shares::ByArrival,
                visited_labels: VisitedLabels::Method,
                ..self.clone()
            },
            sampling => FusionConfig { sampling, ..self.clone() },
        }
    }

    /// Refuse samples whose arrays ([`sample_bytes`]) would take more than
    /// [`MAX_FUSION_BYTES`] for `n_models` models of `n_inputs` inputs and `n_actions` actions,
    /// with an [`Error::InvalidConfig`] naming `samples` and the bytes.
    pub fn check_memory(&self, n_models: usize, n_inputs: usize, n_actions: usize) -> Result<(), Error> {
        let bytes = (self.samples as u64).saturating_mul(sample_bytes(n_models, n_inputs, n_actions));
        if bytes > MAX_FUSION_BYTES {
            return invalid(
                "samples",
                format!(
                    "{} with {} would take {} for the samples, scores and labels; the most is 8 GiB: \
                     give fewer samples or models",
                    self.samples,
                    if n_models == 1 { "1 model".to_string() } else { format!("{n_models} models") },
                    human_bytes(bytes)
                ),
            );
        }
        Ok(())
    }

    /// Samples held out: `round(samples x validation_fraction)`, at least 1 and leaving at
    /// least 1 for training.
    pub fn held_out(&self) -> usize {
        let n = (self.samples as f64 * f64::from(self.validation_fraction)).round() as usize;
        n.clamp(1, self.samples.saturating_sub(1).max(1))
    }

    /// [`FusionConfig::visited_fraction`] or its default.
    pub fn resolved_visited_fraction(&self) -> f32 {
        self.visited_fraction.unwrap_or(DEFAULT_VISITED_FRACTION)
    }

    /// [`FusionConfig::max_states`] or its default.
    pub fn resolved_max_states(&self) -> usize {
        self.max_states.unwrap_or(DEFAULT_MAX_STATES)
    }

    /// [`FusionConfig::max_goal_distance`] or its default.
    pub fn resolved_max_goal_distance(&self) -> f32 {
        self.max_goal_distance.unwrap_or_else(default_max_goal_distance)
    }
}

/// `Err(Error::InvalidConfig { field, reason })`.
fn invalid(field: &'static str, reason: String) -> Result<(), Error> {
    Err(Error::InvalidConfig { field, reason })
}

/// The largest diagonal of the paper's arenas' wall bounds: `sqrt(2) x max scale` (7.07 m). The
/// paper's arenas only, so that a new builtin arena leaves the paper's fusion as it was.
pub fn default_max_goal_distance() -> f32 {
    lfrl_sim::ArenaSpec::paper_names()
        .iter()
        .filter_map(|name| lfrl_sim::ArenaSpec::builtin(name))
        .map(|arena| arena.scale() * std::f32::consts::SQRT_2)
        .fold(0.0, f32::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_the_paper_s() {
        let config = FusionConfig::default();
        config.validate().unwrap();
        assert_eq!(config.samples, 50_000);
        assert_eq!(config.method, Method::Entropy);
        assert_eq!(config.held_out(), 5_000);
        assert!((default_max_goal_distance() - 5.0 * std::f32::consts::SQRT_2).abs() < 1e-5);
    }

    #[test]
    fn rules_between_fields_name_both() {
        let mixed_only = FusionConfig { visited_fraction: Some(0.3), ..FusionConfig::default() };
        let err = mixed_only.validate().unwrap_err().to_string();
        assert_eq!(err, "invalid fusion config: visited_fraction needs `sampling` mixed or auto, got uniform");
        FusionConfig { sampling: Sampling::Mixed, ..mixed_only.clone() }.validate().unwrap();
        FusionConfig { sampling: Sampling::Auto, ..mixed_only }.validate().unwrap();
        let states = FusionConfig { max_states: Some(10), sampling: Sampling::Scenes, ..FusionConfig::default() };
        let err = states.validate().unwrap_err().to_string();
        assert_eq!(err, "invalid fusion config: max_states needs `sampling` visited, mixed or auto, got scenes");
        FusionConfig { sampling: Sampling::Visited, ..states.clone() }.validate().unwrap();
        FusionConfig { sampling: Sampling::Auto, ..states }.validate().unwrap();
        for (config, field) in [
            (FusionConfig { reservoir: Shares::PerArena, ..FusionConfig::default() }, "reservoir"),
            (FusionConfig { visited_shares: Shares::PerArena, ..FusionConfig::default() }, "visited_shares"),
            (FusionConfig { visited_labels: VisitedLabels::Owner, ..FusionConfig::default() }, "visited_labels"),
        ] {
            let err = config.validate().unwrap_err().to_string();
            assert_eq!(
                err,
                format!("invalid fusion config: {field} needs `sampling` visited, mixed or auto, got uniform")
            );
            FusionConfig { sampling: Sampling::Auto, ..config }.validate().unwrap();
        }
    }

    /// Auto is mixed when any input carries states, uniform otherwise; resolved to uniform, it
    /// drops the settings of states, so the recorded config is a valid uniform one.
    #[test]
    fn auto_resolves_to_mixed_iff_states_are_present() {
        assert_eq!((Sampling::Auto.resolve(true), Sampling::Auto.resolve(false)), (Sampling::Mixed, Sampling::Uniform));
        assert_eq!(Sampling::Scenes.resolve(true), Sampling::Scenes);
        assert!(Sampling::Auto.may_use_states() && !Sampling::Auto.uses_states() && !Sampling::Scenes.may_use_states());
        let auto = FusionConfig {
            sampling: Sampling::Auto,
            visited_fraction: Some(0.7),
            max_states: Some(40_000),
            reservoir: Shares::PerArena,
            visited_shares: Shares::PerArena,
            visited_labels: VisitedLabels::Owner,
            ..FusionConfig::default()
        };
        let mixed = auto.resolved_for(true);
        assert_eq!(mixed, FusionConfig { sampling: Sampling::Mixed, ..auto.clone() });
        let uniform = auto.resolved_for(false);
        assert_eq!(uniform, FusionConfig { sampling: Sampling::Uniform, seed: auto.seed, ..FusionConfig::default() });
        uniform.validate().unwrap();
        let config: FusionConfig = serde_json::from_str(r#"{"sampling": "auto", "reservoir": "per_arena"}"#).unwrap();
        assert_eq!(
            (config.sampling, config.reservoir, config.visited_shares),
            (Sampling::Auto, Shares::PerArena, Shares::ByArrival)
        );
        assert_eq!(FusionConfig::default().sampling, Sampling::Uniform, "the default stays the paper's");
    }

    #[test]
    fn bad_values_are_refused_with_their_name() {
        let cases: [(FusionConfig, &str); 8] = [
            (FusionConfig { samples: 9, ..FusionConfig::default() }, "samples must be at least 10, got 9"),
            (FusionConfig { validation_fraction: 1.0, ..FusionConfig::default() }, "validation_fraction"),
            (FusionConfig { validation_fraction: f32::NAN, ..FusionConfig::default() }, "validation_fraction"),
            (FusionConfig { batch_size: 0, ..FusionConfig::default() }, "batch_size"),
            (
                FusionConfig { normalization: Normalization::Softmax { temperature: 0.0 }, ..FusionConfig::default() },
                "temperature",
            ),
            (FusionConfig { hidden: Some(vec![64, 0]), ..FusionConfig::default() }, "hidden sizes"),
            (FusionConfig { hidden: Some(vec![]), ..FusionConfig::default() }, "and at least one, got []"),
            (
                FusionConfig { hidden: Some(vec![100_000, 100_000]), ..FusionConfig::default() },
                "hidden sizes [100000, 100000] make a network of 10,003,500,005 parameters (28 inputs, 5 outputs); \
                 the most is 50,000,000",
            ),
        ];
        for (config, needle) in cases {
            let err = config.validate().unwrap_err().to_string();
            assert!(err.starts_with("invalid fusion config: ") && err.contains(needle), "{err}");
        }
    }

    /// Regression: `fuse --samples 18446744073709551615` panicked (capacity overflow) and
    /// `--samples 1000000000` aborted on a 112 GB allocation.
    #[test]
    fn huge_sample_counts_are_refused_with_their_memory() {
        let err = FusionConfig { samples: usize::MAX, ..FusionConfig::default() }.validate().unwrap_err().to_string();
        assert!(err.contains("samples must be at most 10000000, got 18446744073709551615"), "{err}");
        let err = FusionConfig { samples: 1_000_000_000, ..FusionConfig::default() }.validate().unwrap_err();
        assert_eq!(
            err.to_string(),
            "invalid fusion config: samples must be at most 10000000, got 1000000000: their arrays would take \
             312.0 GB with one model"
        );
        let most = FusionConfig { samples: MAX_SAMPLES, ..FusionConfig::default() };
        most.validate().unwrap();
        // 268 + 44 per model bytes per sample: 10M samples fit 8 GiB with up to 13 models.
        assert_eq!(sample_bytes(2, 28, 5), 356);
        most.check_memory(13, 28, 5).unwrap();
        let err = most.check_memory(14, 28, 5).unwrap_err().to_string();
        assert_eq!(
            err,
            "invalid fusion config: samples 10000000 with 14 models would take 8.8 GB for the samples, scores and \
             labels; the most is 8 GiB: give fewer samples or models"
        );
    }

    #[test]
    fn config_reads_partial_json_with_tagged_normalization() {
        let config: FusionConfig = serde_json::from_str(
            r#"{"samples": 2000, "method": "std_dev", "normalization": {"kind": "softmax", "temperature": 0.5}}"#,
        )
        .unwrap();
        assert_eq!(config.samples, 2000);
        assert_eq!(config.method, Method::StdDev);
        assert_eq!(config.normalization, Normalization::Softmax { temperature: 0.5 });
        assert_eq!(config.batch_size, FusionConfig::default().batch_size);
        assert!(serde_json::from_str::<FusionConfig>(r#"{"sample": 1}"#).is_err(), "unknown fields are refused");
        let text = serde_json::to_string(&FusionConfig::default()).unwrap();
        assert!(text.contains(r#""normalization":{"kind":"shift"}"#), "{text}");
    }

    /// Old `--fusion-config` files and recorded `fusion_config` entries stay valid, and a
    /// config without the state settings writes the JSON it wrote before they existed.
    #[test]
    fn state_settings_are_optional_in_json() {
        let text = serde_json::to_string(&FusionConfig::default()).unwrap();
        assert!(!text.contains("visited_fraction") && !text.contains("max_states"), "{text}");
        assert!(!text.contains("reservoir") && !text.contains("visited_shares"), "{text}");
        assert!(!text.contains("visited_labels"), "{text}");
        let config: FusionConfig =
            serde_json::from_str(r#"{"sampling": "mixed", "visited_fraction": 0.25, "max_states": 500}"#).unwrap();
        assert_eq!(config.sampling, Sampling::Mixed);
        assert_eq!((config.resolved_visited_fraction(), config.resolved_max_states()), (0.25, 500));
        config.validate().unwrap();
        let old: FusionConfig = serde_json::from_str(r#"{"sampling": "scenes", "samples": 100}"#).unwrap();
        assert_eq!((old.resolved_visited_fraction(), old.resolved_max_states()), (0.5, 20_000));
        assert!(Sampling::Visited.uses_states() && Sampling::Mixed.uses_states() && !Sampling::Uniform.uses_states());
        for (config, needle) in [
            (
                FusionConfig { visited_fraction: Some(0.0), ..FusionConfig::default() },
                "visited_fraction must be in (0, 1], got 0",
            ),
            (FusionConfig { visited_fraction: Some(1.5), ..FusionConfig::default() }, "visited_fraction"),
            (
                FusionConfig { max_states: Some(0), ..FusionConfig::default() },
                "max_states must be between 1 and 1000000, got 0",
            ),
        ] {
            let err = config.validate().unwrap_err().to_string();
            assert!(err.contains(needle), "{err}");
        }
    }

    /// `max_share` is refused out of (0, 1] and beside the methods that do not weigh, with its
    /// name; left out, the JSON is the bytes it was before the field existed.
    #[test]
    fn max_share_is_checked_and_optional_in_json() {
        for (share, method, needle) in [
            (0.0, Method::Entropy, "max_share must be in (0, 1], got 0"),
            (1.5, Method::Entropy, "max_share must be in (0, 1], got 1.5"),
            (f64::NAN, Method::Variance, "max_share must be in (0, 1], got NaN"),
            (0.5, Method::Fedavg, "max_share needs `method` entropy, uniform, variance or std_dev, got fedavg"),
            (0.5, Method::Median, "got median"),
        ] {
            let config = FusionConfig { max_share: Some(share), method, ..FusionConfig::default() };
            let err = config.validate().unwrap_err().to_string();
            assert!(err.starts_with("invalid fusion config: ") && err.contains(needle), "{err}");
        }
        for method in [Method::Entropy, Method::Uniform, Method::Variance, Method::StdDev] {
            FusionConfig { max_share: Some(1.0), method, ..FusionConfig::default() }.validate().unwrap();
        }
        FusionConfig { method: Method::Median, ..FusionConfig::default() }.validate().unwrap();
        // Without max_share: the JSON of before, and it reads back to the same bytes.
        let before = r#"{"samples":50000,"sampling":"uniform","method":"entropy","normalization":{"kind":"shift"},"hidden":null,"seed":0,"validation_fraction":0.1,"max_epochs":500,"patience":40,"batch_size":64,"learning_rate":0.001,"lr_schedule":"constant","init":"random","kl_weight":0.0,"kl_temperature":0.1,"max_goal_distance":null}"#;
        assert_eq!(serde_json::to_string(&FusionConfig::default()).unwrap(), before);
        let back: FusionConfig = serde_json::from_str(before).unwrap();
        assert_eq!((serde_json::to_string(&back).unwrap().as_str(), back.max_share), (before, None));
        let capped: FusionConfig = serde_json::from_str(r#"{"max_share": 0.5, "method": "median"}"#).unwrap();
        assert_eq!((capped.max_share, capped.method), (Some(0.5), Method::Median));
        let text = serde_json::to_string(&FusionConfig { max_share: Some(0.5), ..FusionConfig::default() }).unwrap();
        assert!(text.contains(r#""max_share":0.5"#), "{text}");
    }

    #[test]
    fn schedule_and_shard_values_are_checked() {
        let cases = [
            (
                FusionConfig { min_improvement: 1.0, ..FusionConfig::default() },
                "min_improvement must be in [0, 1), got 1",
            ),
            (FusionConfig { min_improvement: -0.1, ..FusionConfig::default() }, "min_improvement"),
            (
                FusionConfig { plateau_factor: 1.0, ..FusionConfig::default() },
                "plateau_factor must be in (0, 1), got 1",
            ),
            (FusionConfig { plateau_patience: 0, ..FusionConfig::default() }, "plateau_patience must be at least 1"),
            (
                FusionConfig { gradient_shards: 0, ..FusionConfig::default() },
                "gradient_shards must be between 1 and 256, got 0",
            ),
            (FusionConfig { gradient_shards: 257, ..FusionConfig::default() }, "gradient_shards"),
        ];
        for (config, needle) in cases {
            let err = config.validate().unwrap_err().to_string();
            assert!(err.contains(needle), "{err}");
        }
        let fast: FusionConfig =
            serde_json::from_str(r#"{"gradient_shards": 4, "warmup_epochs": 2, "lr_schedule": "plateau"}"#).unwrap();
        fast.validate().unwrap();
        assert_eq!((fast.gradient_shards, fast.warmup_epochs, fast.lr_schedule), (4, 2, LrSchedule::Plateau));
        let text = serde_json::to_string(&fast).unwrap();
        assert!(text.contains(r#""warmup_epochs":2"#) && !text.contains("plateau_factor"), "{text}");
    }

    /// The fast settings of the examples folder are a valid config with the fields they name.
    #[test]
    fn the_fast_example_is_valid() {
        let fast: FusionConfig = serde_json::from_str(include_str!("../../../examples/fusion-fast.json")).unwrap();
        fast.validate().unwrap();
        assert_eq!((fast.max_epochs, fast.warmup_epochs, fast.lr_schedule), (55, 2, LrSchedule::Cosine));
    }

    #[test]
    fn held_out_keeps_both_parts_non_empty() {
        let tiny = FusionConfig { samples: 10, validation_fraction: 0.01, ..FusionConfig::default() };
        assert_eq!(tiny.held_out(), 1);
        let most = FusionConfig { samples: 10, validation_fraction: 0.99, ..FusionConfig::default() };
        assert_eq!(most.held_out(), 9);
    }
}
