//! The choices among a fusion's settings: how samples are drawn ([`Sampling`], [`Shares`],
//! [`VisitedLabels`]), how labels weigh the models ([`Method`], [`Normalization`]), where the
//! student starts ([`StudentInit`]) and its learning rate over the epochs ([`LrSchedule`]).

use serde::{Deserialize, Serialize};

#[cfg(doc)]
use super::FusionConfig;

/// How the K inputs are drawn. With the `clap` feature, also a command-line value (`uniform`,
/// `scenes`, `visited`, `mixed`, `auto`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// The paper's "randomly generated based on sensor data attributes": every laser range,
    /// the heading and the goal distance drawn independently and uniformly over their domains;
    /// min range and its index computed from the ranges.
    #[default]
    #[cfg_attr(feature = "clap", value(help = "Independent uniform sensor values (the paper's)"))]
    Uniform,
    /// Scans ray-cast by the simulator in random rooms with random circles and boxes, from a
    /// random free robot pose, towards a random goal in the room: inputs that look like real
    /// observations.
    #[cfg_attr(feature = "clap", value(help = "Scans ray-cast in random rooms with obstacles"))]
    Scenes,
    /// The states robots visited: the union of the inputs' `states` (observations a private
    /// model kept from its replay buffer, the reservoir a shared model carries), K of them
    /// drawn without replacement when there are more. The new shared model carries a reservoir
    /// of them ([`FusionConfig::max_states`]).
    #[cfg_attr(feature = "clap", value(help = "The observations the inputs' robots visited (their states)"))]
    Visited,
    /// Visited states and uniform samples, the visited ones [`FusionConfig::visited_fraction`]
    /// of the whole.
    #[cfg_attr(feature = "clap", value(help = "Visited states plus uniform samples (--visited-fraction)"))]
    Mixed,
    /// [`Sampling::Mixed`] when any input carries states, [`Sampling::Uniform`] otherwise:
    /// resolved when the fusion starts ([`FusionConfig::resolved_for`]); the new model's
    /// `fusion_config` and the report record the sampling it resolved to.
    #[cfg_attr(feature = "clap", value(help = "mixed when any input carries states, uniform otherwise"))]
    Auto,
}

impl Sampling {
    /// The name used in JSON, reports and on the command line: `uniform`, `scenes`,
    /// `visited`, `mixed`, `auto`.
    pub fn name(self) -> &'static str {
        match self {
            Sampling::Uniform => "uniform",
            Sampling::Scenes => "scenes",
            Sampling::Visited => "visited",
            Sampling::Mixed => "mixed",
            Sampling::Auto => "auto",
        }
    }

    /// Whether the samples include the inputs' states (visited, mixed): the robots must keep
    /// states (`DqnConfig::keep_states`), and the new model carries a reservoir of them.
    /// `false` for [`Sampling::Auto`], which uses them only when the inputs carry some.
    pub fn uses_states(self) -> bool {
        matches!(self, Sampling::Visited | Sampling::Mixed)
    }

    /// Whether the samples may include the inputs' states: visited, mixed, and auto (when the
    /// inputs carry some). The settings of states ([`FusionConfig::visited_fraction`],
    /// [`FusionConfig::max_states`], [`FusionConfig::reservoir`], ..) need it.
    pub fn may_use_states(self) -> bool {
        self.uses_states() || self == Sampling::Auto
    }

    /// The sampling a fusion of inputs that carry states (`any_states`) or not does:
    /// [`Sampling::Auto`] is mixed or uniform, every other one itself.
    pub fn resolve(self, any_states: bool) -> Sampling {
        match self {
            Sampling::Auto if any_states => Sampling::Mixed,
            Sampling::Auto => Sampling::Uniform,
            other => other,
        }
    }
}

/// How the states of a fusion are shared among the arenas they came from (a private model's
/// `arena`; a shared model's `state_arenas`, or its own arena `fused` when it records none).
/// Used by [`FusionConfig::reservoir`] and [`FusionConfig::visited_shares`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shares {
    /// Every state the same chance: each arena's share is its share of the states there are,
    /// so an arena's share halves with every generation that adds as many new states (the
    /// default, today's behaviour).
    #[default]
    ByArrival,
    /// Every arena the same share (of the reservoir, or of the visited samples), whatever its
    /// count of states; an arena with fewer states than its share gives all it has and the
    /// rest is shared among the others. Each arena's states are drawn from a seeded stream of
    /// its own, and a reservoir records the arena of its states (the model file's
    /// `state_arenas`), so the arenas stay equal in the generations after.
    PerArena,
}

impl Shares {
    /// The name used in JSON and reports: `by_arrival`, `per_arena`.
    pub fn name(self) -> &'static str {
        match self {
            Shares::ByArrival => "by_arrival",
            Shares::PerArena => "per_arena",
        }
    }

    /// Whether it is [`Shares::ByArrival`] (the default, left out of the JSON).
    pub fn is_by_arrival(&self) -> bool {
        *self == Shares::ByArrival
    }
}

/// How a sample's label weighs the models' scores. Spelled `std_dev` etc. in JSON and reports;
/// with the `clap` feature, also a command-line value, where [`Method::StdDev`] is `std`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The paper's: weights from the normalized information entropy of each model's scores,
    /// formulas (1), (2)/(4); a sharper score vector weighs more.
    #[default]
    #[cfg_attr(feature = "clap", value(help = "The paper's entropy confidence, formulas (1)-(5)"))]
    Entropy,
    /// Every model weighs `1 / n` (the baseline the confidence is meant to beat).
    #[cfg_attr(feature = "clap", value(help = "Equal weights"))]
    Uniform,
    /// No labels: the new model is the elementwise mean of the inputs' parameters (FedAvg with
    /// equal weights). Needs identical layer sizes and no feature extractors.
    #[cfg_attr(feature = "clap", value(help = "Parameter averaging (identical shapes only)"))]
    Fedavg,
    /// Weights proportional to the variance of each model's scores (an alternative the paper
    /// weighs against entropy).
    #[cfg_attr(feature = "clap", value(help = "Weights proportional to the variance of each model's scores"))]
    Variance,
    /// Weights proportional to the standard deviation of each model's scores.
    #[cfg_attr(feature = "clap", value(name = "std", help = "Weights proportional to their standard deviation"))]
    StdDev,
    /// The label of each action is the median over the models of their score for it (the mean
    /// of the two middle ones for an even count), so one model in three cannot move it however
    /// sure it is; the models of trust 0 are left out. Confidences as for uniform, weights
    /// reported `1 / n`.
    #[cfg_attr(
        feature = "clap",
        value(help = "Per-action median of the models' scores (robust to one outlier in three)")
    )]
    Median,
}

impl Method {
    /// The name used in JSON and reports: `entropy`, `uniform`, `fedavg`, `variance`,
    /// `std_dev`, `median`.
    pub fn name(self) -> &'static str {
        match self {
            Method::Entropy => "entropy",
            Method::Uniform => "uniform",
            Method::Fedavg => "fedavg",
            Method::Variance => "variance",
            Method::StdDev => "std_dev",
            Method::Median => "median",
        }
    }
}

/// How a score vector becomes the distribution formula (1) takes.
///
/// Q-values can be negative, while `p_i = s_i / sum s` needs non-negative scores. With the
/// `clap` feature, also a command-line value: `shift`, `min-shift` or `softmax` (at temperature
/// 1; the CLI takes the temperature from a flag of its own).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Normalization {
    /// `s - min(0, min s)`, then `p = s / sum s`: a vector without negative entries is used as
    /// the paper writes it; one with negative entries is shifted so its smallest entry is 0.
    /// The confidence then depends on the scores' offset (the state's value, the same for
    /// every action): large positive Q-values look unsure, a negative entry (a predicted
    /// collision) looks sure, and the weights jump between models as their smallest Q-value
    /// crosses 0.
    #[default]
    Shift,
    /// `s - min s`, then `p = s / sum s`: every vector shifted so its smallest entry is 0. The
    /// confidence depends only on how the actions' scores differ, not on their offset or scale;
    /// the paper's example still gives the shared model the larger weight (0.78). The weights
    /// are smoother and the labels fit better, but the shared models are worse priors (docs/results.md,
    /// "Fusion fit against prior"): the offset is information, since a model that predicts a
    /// collision has a negative Q-value, and `Shift` trusts it.
    MinShift,
    /// `p = softmax(s / temperature)`: positive for any scores, invariant to shifts.
    Softmax {
        /// In the units of the scores (reward x reward_scale); > 0.
        temperature: f32,
    },
}

// Written out, since derive(ValueEnum) takes only unit variants.
#[cfg(feature = "clap")]
impl clap::ValueEnum for Normalization {
    fn value_variants<'a>() -> &'a [Self] {
        &[Normalization::Shift, Normalization::MinShift, Normalization::Softmax { temperature: 1.0 }]
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(match self {
            Normalization::Shift => "shift",
            Normalization::MinShift => "min-shift",
            Normalization::Softmax { .. } => "softmax",
        }))
    }
}

/// Who labels the visited samples ([`FusionConfig::visited_labels`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VisitedLabels {
    /// Every model, weighed by [`FusionConfig::method`], as the generated samples are (the
    /// default, today's behaviour).
    #[default]
    Method,
    /// The input that carried the state alone (weight 1): a private model's states by that
    /// private, the states a shared model carries (its reservoir of the arenas before) by the
    /// shared model. Each teacher labels the states of its own arena, as in multi-task policy
    /// distillation (Rusu et al. 2016), so a private that forgot an older arena cannot pull
    /// the labels of that arena's states; the generated samples are weighed by the method.
    /// Measured on the lifelong chain (docs/results.md, "Fusion that remembers"): a better prior
    /// for env4 but a worse memory (the 4G keeps env3 in 58% of episodes against mixed's 77%).
    Owner,
    /// [`VisitedLabels::Owner`], and every state keeps its label across generations: the new
    /// model carries, beside each state of its reservoir, the label its owner gave it (the
    /// file's `state_labels`), and a later fusion labels a state a shared input carries with
    /// the label kept for it, not with the shared model's own outputs. Each arena's states are
    /// labelled by that arena's private in every generation, not by a copy of a copy, as dark
    /// experience replay keeps a replayed example's logits (Buzzega et al. 2020). A shared
    /// input without kept labels (fused otherwise) labels its states itself, as with `owner`.
    Kept,
}

impl VisitedLabels {
    /// The name used in JSON and reports: `method`, `owner`, `kept`.
    pub fn name(self) -> &'static str {
        match self {
            VisitedLabels::Method => "method",
            VisitedLabels::Owner => "owner",
            VisitedLabels::Kept => "kept",
        }
    }

    /// Whether it is [`VisitedLabels::Method`] (the default, left out of the JSON).
    pub fn is_method(&self) -> bool {
        *self == VisitedLabels::Method
    }
}

/// Where the new shared model's training starts. With the `clap` feature, also a command-line
/// value (`teacher`, `first-teacher`, `lineage`, `random`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StudentInit {
    /// From the parameters of the input model with the largest mean weight, when it has the
    /// new model's layer sizes and no feature extractor; random otherwise. A better fit, but
    /// the model keeps its teacher's trained parameters and is a worse prior (docs/results.md, "Fusion
    /// fit against prior").
    Teacher,
    /// [`StudentInit::Teacher`] for a first generation (no shared input: the 1G, distilled from
    /// the first robots alone), [`StudentInit::Random`] after. One private distilled alone then
    /// stays that private, whose parameters are the better prior for the next arena
    /// (docs/results.md, "Knowledge that carries").
    FirstTeacher,
    /// [`StudentInit::FirstTeacher`] for a first generation, and from the shared model it
    /// extends after: every generation continues its predecessor's parameters, so the chain
    /// never leaves the parameters a robot trained.
    Lineage,
    /// Random (He-uniform) parameters from the fusion seed (the default).
    #[default]
    Random,
}

impl StudentInit {
    /// The name used on the command line and in reports: `teacher`, `first-teacher`, `lineage`,
    /// `random`.
    pub fn name(self) -> &'static str {
        match self {
            StudentInit::Teacher => "teacher",
            StudentInit::FirstTeacher => "first-teacher",
            StudentInit::Lineage => "lineage",
            StudentInit::Random => "random",
        }
    }
}

// Written out: derive(ValueEnum) would print the variants' docs in `lfrl fuse --help`, and
// `--init`'s own help says it shorter.
#[cfg(feature = "clap")]
impl clap::ValueEnum for StudentInit {
    fn value_variants<'a>() -> &'a [Self] {
        &[StudentInit::Teacher, StudentInit::FirstTeacher, StudentInit::Lineage, StudentInit::Random]
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()))
    }
}

/// The learning rate over the epochs (after the warm-up of [`FusionConfig::warmup_epochs`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// `learning_rate` throughout (the default).
    #[default]
    Constant,
    /// Cosine from `learning_rate` at the first epoch after the warm-up to 0 after
    /// `max_epochs` (SGDR without restarts), set once an epoch: the late small steps settle the
    /// fine structure the greedy actions need. Use it with `patience: 0`, or early stopping
    /// ends it before the small steps. Over 500 epochs, a better fit and a worse prior
    /// (docs/results.md, "Fusion fit against prior"); after a warm-up at 4x the rate over 55
    /// epochs, the fast fusion of `examples/fusion-fast.json` (docs/results.md, "Fast fusion").
    Cosine,
    /// Reduce on plateau: `learning_rate` until [`FusionConfig::plateau_patience`] epochs pass
    /// without a held-out MSE better by [`FusionConfig::min_improvement`], then times
    /// [`FusionConfig::plateau_factor`], again after each such run of epochs
    /// (`ReduceLROnPlateau` without cooldown).
    Plateau,
}

/// How a round of rollouts shares its steps among the arenas ([`FusionConfig::rollout_shares`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RolloutShares {
    /// [`FusionConfig::rollout_steps`] in every arena, every round (the default).
    #[default]
    Equal,
    /// The first round as `equal`; each later round shares the same total (rollout_steps times
    /// the arenas) by the collisions of the round before: every arena a quarter of
    /// rollout_steps, the rest in proportion to its collisions plus one. The arenas where the
    /// student crashes get the labels it lacks there.
    Failures,
}

impl RolloutShares {
    /// The name used in JSON and reports: `equal`, `failures`.
    pub fn name(self) -> &'static str {
        match self {
            RolloutShares::Equal => "equal",
            RolloutShares::Failures => "failures",
        }
    }

    /// Whether it is [`RolloutShares::Equal`] (the default, left out of the JSON).
    pub fn is_equal(&self) -> bool {
        *self == RolloutShares::Equal
    }
}

#[cfg(feature = "clap")]
impl clap::ValueEnum for RolloutShares {
    fn value_variants<'a>() -> &'a [Self] {
        &[RolloutShares::Equal, RolloutShares::Failures]
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()))
    }
}
