//! Knowledge fusion of LFRL (the paper's Section "Knowledge fusion algorithm in cloud",
//! formulas (1)-(7), Algorithm 2): private models and the current shared model (kG) become the
//! next shared model ((k+1)G).
//!
//! Two robots train in stages 1 and 2; the cloud fuses their private models into the first
//! shared model (what `lfrl train` and `lfrl fuse env1.st env2.st --out shared-1G.st` do, here
//! with small budgets):
//!
//! ```
//! use lfrl_fusion::{FusionConfig, FusionInput, NoObserver, fuse};
//! use lfrl_rl::{DqnConfig, ModelFile, Start, TrainRequest, train};
//! use lfrl_sim::{ArenaSpec, SimConfig};
//!
//! let mut privates = Vec::new();
//! for name in ["env1", "env2"] {
//!     let request = TrainRequest {
//!         arena: ArenaSpec::builtin(name).unwrap(),
//!         sim: SimConfig::default(),
//!         dqn: DqnConfig { total_timesteps: 3_000, ..DqnConfig::default() },
//!         seed: 1,
//!         start: Start::Scratch,
//!     };
//!     let model = train(&request, &mut lfrl_rl::NoObserver)?.model;
//!     privates.push(FusionInput::new(format!("{name}.st"), model));
//! }
//! // The paper's K is 50,000 (the default); 2,000 samples and 30 epochs keep the example quick.
//! let config = FusionConfig { samples: 2_000, max_epochs: 30, ..FusionConfig::default() };
//! let outcome = fuse(&privates, None, &config, &mut NoObserver)?;
//! assert_eq!(outcome.report.generation, 1);
//! println!("R^2 {:.3}, action agreement {:.3}", outcome.report.fit.r2, outcome.report.fit.action_agreement);
//!
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("shared-1G.st");
//! outcome.model.save(&path)?;
//! let shared = ModelFile::load(&path)?;
//! assert_eq!(shared.meta.provenance.kind(), Some("shared"));
//! assert_eq!(shared.meta.provenance.generation(), Some(1));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # The algorithm
//!
//! 1. **Samples** ([`generate_samples`]): K raw observations `x = [x~, x^]` drawn from the
//!    observation spec the models carry: 24 ranges in [0.13 m, `range_max`], heading in
//!    (-pi, pi], goal distance in [0.2 m, `max_goal_distance`], then the indirect features `x^`
//!    (min range, its index) computed from the ranges. [`Sampling::Uniform`] draws every value
//!    independently (the paper's); [`Sampling::Scenes`] ray-casts scans with `lfrl_sim::Env` in
//!    random rooms with random obstacles.
//! 2. **Scores** ([`score_samples`]): every private model and the shared model give their
//!    Q-values for every sample, `[K, n_models, n_actions]`, through `lfrl_rl::QFunction` (input
//!    scaling and embedded feature extractors included), in chunks of [`SCORE_CHUNK`] rows.
//! 3. **Confidence**, formula (1) ([`entropy_confidence`]): for model j with scores `s_ij` over
//!    the m actions, `p_ij = s_ij / sum_i s_ij` and `c_j = -(1 / ln m) sum_i p_ij ln p_ij`, the
//!    normalized entropy: 1 for a uniform (unsure) vector, 0 for a one-hot (sure) one.
//! 4. **Weights**, formulas (2)/(4) ([`entropy_weights`]): `w_j = (1 - c_j) / sum_j (1 - c_j)`,
//!    so the sharper score vector weighs more. For the paper's example, private
//!    `(85, 85, 84, 83, 86)` has `c = 0.82071` and the shared `(20, 20, 100, 10, 10)` has
//!    `c = 0.37290` with [`Normalization::MinShift`]: weights 0.22233 and 0.77767. With the
//!    default [`Normalization::Shift`], `c = 0.99995` and `0.72086`: weights 0.00016 and
//!    0.99984.
//! 5. **Labels**, formulas (3)/(5) ([`fused_label`]): `y = sum_j w_j score_j`, per sample.
//! 6. **Distillation**, formulas (6)/(7): a fresh network (hidden sizes of the shared input,
//!    else of the first private, or [`FusionConfig::hidden`]) trained by Adam on the MSE to the
//!    labels, mini-batches of [`FusionConfig::batch_size`], early stopping on a held-out share
//!    (the best epoch's parameters are kept). Options that fit better, measured as priors in
//!    "Fusion fit against prior" in docs/results.md: [`FusionConfig::kl_weight`] adds
//!    the policy-distillation KL divergence between the softmaxes of labels and outputs at
//!    [`FusionConfig::kl_temperature`], which weighs the order of near-tied actions (Q-values'
//!    action gaps are small against their spread: median 0.2 against 3.7 on uniform samples);
//!    [`LrSchedule::Cosine`]; [`StudentInit::Teacher`] starts from the heaviest input. The
//!    held-out samples measure the fit ([`FitReport`]): MSE; `R^2 = 1 - SSE / SST` pooled over
//!    all actions, SST around each action's own mean label; action agreement, the share of
//!    samples where the network's greedy action is the label's; and the mean regret
//!    `max y - y[greedy(network)]`.
//!
//! # Normalization and degenerate cases
//!
//! Q-values may be negative; formula (1) needs a distribution. [`Normalization::Shift`] (the
//! default) shifts a vector by `-min(0, min s)`: vectors without negative entries are used
//! exactly as the paper writes them, others get their smallest entry moved to 0, so a model
//! that predicts a collision (a negative Q-value) weighs more. [`Normalization::MinShift`]
//! subtracts every vector's smallest entry: confidences then ignore the Q-values' offset, the
//! labels fit better and the shared models transfer worse (measured in docs/results.md).
//! [`Normalization::Softmax`] uses `softmax(s / T)` instead. Degenerate cases: `0 ln 0 = 0`;
//! all-equal scores (also all zero) give `c = 1`; a single action gives `c = 1`; when every
//! `1 - c_j` is 0 the weights are equal (`1 / n`); non-finite Q-values are refused with the
//! model's name.
//!
//! # Other methods (ablation)
//!
//! [`Method::Variance`] and [`Method::StdDev`] weigh by the spread of each score vector (larger
//! spread = more confident), `w_j = v_j / sum v_j` (equal when all are 0). [`Method::Uniform`]
//! weighs every model `1 / n`. [`Method::Fedavg`] skips labels and training: the new parameters
//! are the elementwise mean of the inputs' (equal weights, privates and shared alike), for
//! identical layer sizes without extractors only; its fit is measured against uniform-weight
//! labels.
//!
//! # Robust weights (off by default)
//!
//! Formula (1) trusts a model's own sharpness: a private whose Q-values are the constant
//! `(10, 0, 0, 0, 0)` takes about 97% of the weight. Three bounds on such a confident liar, each
//! leaving the default labels bit for bit as they are ([`sample_label`]):
//!
//! - [`FusionInput::trust`], a prior weight in [0, 1] from outside (e.g. the share of goals the
//!   input reached in simulation): each sample's weight is `trust_j x w_j`, normalized
//!   ([`apply_trust`]); trust 0 leaves the input out. Fedavg refuses a trust other than 1.
//! - [`FusionConfig::max_share`]: no input takes more than this share of a sample's weight; the
//!   excess is shared among the others by water-filling ([`cap_shares`]).
//! - [`Method::Median`]: each action's label is the median of the models' scores for it
//!   ([`median_label`]), which one model in three cannot move.
//!
//! # The output
//!
//! A plain model file (no extractor) with the observation and action spec of the inputs (the
//! first private's `input_scale`), `arena = fused`, `env_steps` = the inputs' sum, `seed` = the
//! fusion seed, and metadata entries: `kind = shared`; `generation` = the shared input's + 1,
//! or 1 without one (a shared input without a `generation` entry counts as 0, one that is not a
//! whole number is refused); `fused_from`, a JSON list of `{file, role, arena, seed,
//! generation?, sha256}` per input ([`tensor_sha256`]); `fusion_config`, the [`FusionConfig`]
//! as JSON (hidden and max goal distance resolved); `fusion_fit`, the
//! [`FitReport`] as JSON; `reward_scale` and `gamma` when the inputs agree (inputs with
//! different `reward_scale` are refused: their Q-values are in different units).
//!
//! Inputs must share the observation and action spec (inputs, beams, laser range, layout,
//! actions; compared as `ModelFile::check_compatible` does); they may differ in hidden sizes
//! and embed feature extractors.
//!
//! # Determinism
//!
//! Every random draw comes from ChaCha8 streams of [`FusionConfig::seed`] (one per chunk of
//! samples, one for the initial parameters, one for the batch order), scoring uses fixed
//! chunks and training runs on one thread, or with [`FusionConfig::gradient_shards`] in a fixed
//! number of shards whose gradients are summed in shard order: the same inputs and config give
//! the same bytes, whatever the thread count of [`fuse_with_threads`].

#![warn(missing_docs)]

pub use crate::confidence::{
    entropy_confidence, entropy_weights, fused_label, normalize_scores, normalized_entropy, sample_weights,
    score_std_dev, score_variance, spread_weights,
};
pub use crate::config::{
    DEFAULT_MAX_STATES, DEFAULT_PLATEAU_FACTOR, DEFAULT_PLATEAU_PATIENCE, DEFAULT_ROLLOUT_ROUNDS,
    DEFAULT_VISITED_FRACTION, FusionConfig, LrSchedule, MAX_FUSION_BYTES, MAX_GRADIENT_SHARDS, MAX_SAMPLES,
    MIN_SAMPLES, Method, Normalization, RolloutShares, Sampling, Shares, StudentInit, VisitedLabels,
    default_max_goal_distance, sample_bytes,
};
pub use crate::error::{Error, Result};
pub use lfrl_rl::FitReport;

pub use crate::distill::measure_fit;
pub use crate::fusion::{
    FusionInput, FusionObserver, FusionOutcome, FusionReport, InputReport, Labelled, NoObserver, SCORE_CHUNK,
    average_params, fuse, fuse_with_threads, label_samples, label_samples_with, score_samples, tensor_sha256,
};
pub use crate::robust::{LabelRule, apply_trust, cap_shares, median_label, sample_label};
pub use crate::rollout::ROLLOUT_STREAM;
pub use crate::samples::{SCENE_SAMPLES, UNIFORM_CHUNK, check_layout, generate_samples, goal_terms, indirect_features};
pub use crate::visited::{MIX_STREAM, RESERVOIR_STREAM, VISITED_STREAM, reservoir, sample_counts, visited_samples};

mod confidence;
mod config;
mod distill;
mod distill_loss;
mod error;
mod fusion;
mod kept_labels;
mod robust;
mod rollout;
mod samples;
mod visited;
