//! Algorithm 2, top to bottom: check the inputs, generate samples, score them with every model,
//! weigh the scores into labels, train the new shared model on (x, label), measure the fit,
//! record where the model came from.

use std::path::Path;
use std::time::Instant;

use lfrl_rl::network::MlpParams;
use lfrl_rl::{FitReport, FusedInput, InputRole, ModelFile, ModelMeta, ObsScaler, Provenance, QFunction, SharedOrigin};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::{FusionConfig, Method, Normalization, Sampling, StudentInit, VisitedLabels};
use crate::distill::{Dataset, Growth, distill, measure_fit_in};
use crate::error::Error;
use crate::kept_labels::KeptLabels;
use crate::robust::LabelRule;
pub use crate::robust::{Labelled, label_samples, label_samples_with};
use crate::rollout::{Rollouts, rollout_arenas, rollout_round, round_epochs, round_steps};
use crate::samples::{generate_samples_in, in_pool, stream_rng};
use crate::visited::{
    KeptStates, NO_OWNER, draw_visited, kept_states, label_by_owner, sample_counts, shuffle_rows_and_owners,
};

/// Rows evaluated per forward call when scoring and measuring the fit. Fixed, so the bits do
/// not depend on the thread count.
pub const SCORE_CHUNK: usize = 256;
/// RNG stream of the new network's initial parameters.
const INIT_STREAM: u64 = 1;

/// One model to fuse, with the name reports and errors show (e.g. its path).
#[derive(Clone, Debug)]
pub struct FusionInput {
    /// Shown in reports and errors; its last path component is recorded in the output.
    pub name: String,
    /// The model.
    pub model: ModelFile,
    /// A prior weight from outside, finite and in [0, 1] (e.g. the share of goals it reached in
    /// simulation): each sample's weight of this model is `trust x` the method's, normalized
    /// over the models; 0 leaves it out of the labels. 1 (the default) changes no bit.
    pub trust: f64,
}

impl FusionInput {
    /// `model` named `name`, of trust 1.
    pub fn new(name: impl Into<String>, model: ModelFile) -> FusionInput {
        FusionInput { name: name.into(), model, trust: 1.0 }
    }
}

/// Progress of a fusion, for a progress bar. Stages, in order: `sampling` (total: samples),
/// `scoring` (samples), `labelling` (samples), then `distilling` (total: max epochs; also
/// [`FusionObserver::on_epoch`]) or, for fedavg, `averaging` (1).
pub trait FusionObserver {
    /// A stage starts; `total` is the count `on_progress` goes up to.
    fn on_stage(&mut self, _stage: &str, _total: u64) {}
    /// `done` units of the current stage are finished.
    fn on_progress(&mut self, _done: u64) {}
    /// An epoch of distillation ended (1-based): mean training loss over the epoch's batches
    /// (before each step) and MSE on the held-out samples.
    fn on_epoch(&mut self, _epoch: usize, _train_mse: f64, _val_mse: f64) {}
    /// Asked after every epoch of distillation: `true` ends it there, as an early stop does
    /// (the new model is the best student so far). A Ctrl-C handler sets what this reads.
    fn stop_requested(&mut self) -> bool {
        false
    }
    /// A flag checked between the steps of an epoch (a Ctrl-C handler sets it): once set, the
    /// epoch ends after the current step and the distillation after it.
    fn stop_flag(&self) -> Option<std::sync::Arc<std::sync::atomic::AtomicBool>> {
        None
    }
}

/// Observes nothing.
pub struct NoObserver;

impl FusionObserver for NoObserver {}

/// The new shared model and what happened.
#[derive(Clone, Debug)]
pub struct FusionOutcome {
    /// The (k+1)G shared model: a plain network with the inputs' observation spec.
    pub model: ModelFile,
    /// Weights, fit, timing.
    pub report: FusionReport,
}

/// What a fusion did (`--json` prints it; read back by a sharded experiment's `--collect`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FusionReport {
    /// Generation of the new shared model.
    pub generation: u32,
    /// Label method.
    pub method: Method,
    /// Sample generator.
    pub sampling: Sampling,
    /// Score normalization of formula (1).
    pub normalization: Normalization,
    /// Samples labelled (K; with visited sampling, the states there were when fewer).
    pub samples: usize,
    /// Of them the inputs' states (visited, mixed sampling; 0 otherwise).
    pub visited_samples: usize,
    /// States the new model carries (its reservoir; 0 without visited or mixed sampling).
    pub states_kept: usize,
    /// Of them held out for early stopping and the fit.
    pub held_out: usize,
    /// Hidden layer widths of the new model.
    pub hidden: Vec<usize>,
    /// Epochs trained (0 for fedavg).
    pub epochs: usize,
    /// Epoch whose parameters were kept (lowest held-out MSE; 0 for fedavg), or the last of
    /// those averaged.
    pub best_epoch: usize,
    /// Students averaged into the model kept ([`FusionConfig::average_epochs`]: the last
    /// epochs' after the last round of rollouts among them); 0: the best epoch's was kept.
    #[serde(default, skip_serializing_if = "crate::config::is_zero")]
    pub averaged_epochs: usize,
    /// Optimizer steps of the distillation over all epochs (0 for fedavg): its cost.
    #[serde(default)]
    pub steps: usize,
    /// Where training started: the file name of the input whose parameters it took, or
    /// `random` (`none` for fedavg).
    pub init: String,
    /// The built-in arenas the new model drove in ([`FusionConfig::rollout_steps`]; empty
    /// without rollouts).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rollout_arenas: Vec<String>,
    /// States the new model visited there and trained on, labelled by each arena's models, in
    /// all rounds.
    #[serde(default)]
    pub rollout_samples: usize,
    /// Each round's collisions of the new model in each arena of `rollout_arenas` (empty
    /// without rollouts): where it still crashes as it learns.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rollout_collisions: Vec<Vec<usize>>,
    /// Each round's steps in each arena of `rollout_arenas` ([`FusionConfig::rollout_shares`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rollout_arena_steps: Vec<Vec<usize>>,
    /// One entry per input: the privates in order, then the shared model.
    pub inputs: Vec<InputReport>,
    /// Fit of the new model to the labels on the held-out samples.
    pub fit: FitReport,
    /// Wall time of the whole fusion, s.
    pub seconds: f64,
}

/// One input model's part in the labels.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct InputReport {
    /// Its name ([`FusionInput::name`]).
    pub file: String,
    /// `private` or `shared`.
    pub role: String,
    /// The arena it was trained on (metadata).
    pub arena: String,
    /// Its training seed (metadata).
    pub seed: u64,
    /// Its generation, for shared models (metadata `generation`).
    pub generation: Option<u32>,
    /// SHA-256 of its tensor data (see [`tensor_sha256`]).
    pub sha256: String,
    /// Observations its file holds (`states`).
    pub states: usize,
    /// Mean over the samples of formula (1)'s `c_j`, the normalized entropy of its scores: 1 when
    /// it is unsure (all actions alike), 0 when it is sure. High means little weight under the
    /// entropy method, whatever the method.
    pub mean_entropy: f64,
    /// Mean over the samples of its weight `w_j` in the labels (1 / n for uniform and fedavg).
    pub mean_weight: f64,
    /// Mean over the samples of the spread the variance or std method weighs by (the variance or
    /// the standard deviation of its scores); `None` for the other methods.
    pub mean_spread: Option<f64>,
    /// Its trust ([`FusionInput::trust`]; 1 in reports from before trust).
    #[serde(default = "crate::robust::default_trust")]
    pub trust: f64,
}

/// Fuse `privates` and the current `shared` model (if any) into the next shared model:
/// the paper's Algorithm 2 (see the crate docs). Samples and scores on every core; see
/// [`fuse_with_threads`].
pub fn fuse(
    privates: &[FusionInput],
    shared: Option<&FusionInput>,
    config: &FusionConfig,
    observer: &mut dyn FusionObserver,
) -> Result<FusionOutcome, Error> {
    fuse_with_threads(privates, shared, config, 0, observer)
}

/// [`fuse`] with `threads` worker threads for sampling and scoring (0: all cores).
///
/// Deterministic: the same inputs and config give the same model, bit for bit, whatever
/// `threads`, which is why the thread count is not part of [`FusionConfig`]. Sets
/// flush-to-zero on the calling thread, as training does.
pub fn fuse_with_threads(
    privates: &[FusionInput],
    shared: Option<&FusionInput>,
    config: &FusionConfig,
    threads: usize,
    observer: &mut dyn FusionObserver,
) -> Result<FusionOutcome, Error> {
    let started = Instant::now();

    // Check the inputs.
    let Checked { inputs, reward_scale, gamma, generation, hidden } = check_inputs(privates, shared, config)?;
    // An input of trust 0 weighs nothing, and its states do not shape the samples either.
    let stateless: Vec<Option<ModelFile>> = inputs.iter().map(|(i, _)| without_states(i)).collect();
    let sampled: Vec<&ModelFile> =
        inputs.iter().zip(&stateless).map(|((i, _), s)| s.as_ref().unwrap_or(&i.model)).collect();
    // `auto` sampling resolved: mixed when any input carries states, else uniform.
    let config = &config.resolved_for(sampled.iter().any(|m| m.n_states() > 0));
    let reference = &privates[0];
    let (obs, n_actions) = (reference.model.meta.obs.clone(), reference.model.meta.actions.angular_velocities.len());
    let n_inputs = obs.n_inputs;
    // The new model's layer sizes, checked before the samples are generated.
    let sizes = lfrl_rl::network::layer_sizes(n_inputs, &hidden, n_actions);
    lfrl_rl::network::check_parameter_count(&sizes).map_err(Error::config_of)?;
    let n_models = inputs.len();
    let models: Vec<&ModelFile> = inputs.iter().map(|(i, _)| &i.model).collect();
    // Visited states: how many, and how many generated beside them. The samples count from
    // here on is the one the fusion takes.
    let (n_visited, n_generated) = visited_and_generated(config, &inputs, &sampled)?;
    let config = &FusionConfig { samples: n_visited + n_generated, ..config.clone() };
    config.check_memory(n_models, n_inputs, n_actions)?;
    // Distillation trains on batches of at most the training samples.
    let batch = config.batch_size.min(config.samples - config.held_out());
    lfrl_rl::network::check_batch_bytes(&sizes, batch).map_err(Error::config_of)?;
    let pool = fusion_pool(threads)?;

    // Generate samples, or take the visited states (and uniform samples beside them, mixed).
    // x: [K, n_inputs]
    let k = config.samples;
    observer.on_stage("sampling", k as u64);
    let (x, owners, (states_kept, state_arenas)) =
        draw_samples(&pool, &sampled, &obs, config, n_visited, n_generated, observer)?;
    observer.on_progress(k as u64);

    // Score. scores: [K, n_models, n_actions]
    observer.on_stage("scoring", k as u64);
    let scores = score_samples_in(Some(&pool), &models, &x, &mut |done| observer.on_progress(done));
    check_finite_scores(&inputs, &scores, &x, n_inputs, n_actions)?;

    // Label: confidences, weights, y = sum_j w_j score_j. [K, n_models], [K, n_actions]
    observer.on_stage("labelling", k as u64);
    let (labelled, kept_labels) = label(&pool, &inputs, &scores, &x, &owners, config);
    observer.on_progress(k as u64);
    let input_reports = input_reports(&inputs, &labelled, k, config.method);

    // Split: the last `held_out` samples are the validation set.
    let (n_val, n_train) = (config.held_out(), k - config.held_out());
    let scaled = scaled_rows(&obs, &x); // [K, n_inputs]
    let (train_x, val_x) = scaled.split_at(n_train * n_inputs);
    let (train_y, val_y) = labelled.labels.split_at(n_train * n_actions);

    // Train the new shared model (formulas (6), (7)), or average parameters.
    let data = Dataset { train_x, train_y, val_x, val_y, n_inputs, n_actions };
    let Student { params, epochs, best_epoch, averaged_epochs, steps, init, fit, rollouts } =
        train_student(&inputs, &input_reports, &sizes, &data, config, &pool, observer)?;
    let fit = fit.unwrap_or_else(|| measure_fit_in(Some(&pool), &params, val_x, val_y)); // distillation's, or now

    // Record where it came from.
    let lineage = Lineage { generation, reward_scale, gamma, hidden: &hidden };
    let meta = shared_meta(reference, &inputs, config, &lineage, &fit);
    let n_states_kept = states_kept.len() / n_inputs;
    let state_labels = kept_labels.map_or_else(Vec::new, |kept| kept.of_reservoir(&states_kept, n_inputs));
    let model = sealed(
        ModelFile { params, extractor: None, recurrent: None, meta, states: states_kept, state_labels },
        state_arenas,
    );
    let report = FusionReport {
        generation,
        method: config.method,
        sampling: config.sampling,
        normalization: config.normalization,
        samples: k,
        visited_samples: n_visited,
        states_kept: n_states_kept,
        held_out: n_val,
        hidden,
        epochs,
        best_epoch,
        averaged_epochs,
        steps,
        init,
        rollout_arenas: rollouts.arenas,
        rollout_samples: rollouts.samples,
        rollout_collisions: rollouts.collisions,
        rollout_arena_steps: rollouts.steps,
        inputs: input_reports,
        fit,
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok(FusionOutcome { model, report })
}

/// Raw observations `[n, n_inputs]` scaled as the networks take them (`spec`'s input scale).
pub(crate) fn scaled_rows(spec: &lfrl_rl::ObsSpec, raw: &[f32]) -> Vec<f32> {
    let (scaler, n_inputs) = (ObsScaler::new(spec), spec.n_inputs);
    let mut scaled = vec![0.0f32; raw.len()];
    for (raw, out) in raw.chunks_exact(n_inputs).zip(scaled.chunks_exact_mut(n_inputs)) {
        scaler.scale(raw, out);
    }
    scaled
}

/// The checked inputs of a fusion and what they agree on.
struct Checked<'a> {
    /// The privates, then the shared model.
    inputs: Vec<(&'a FusionInput, InputRole)>,
    reward_scale: Option<f32>,
    gamma: Option<Vec<f32>>,
    /// The generation the new model is.
    generation: u32,
    /// The new model's hidden widths.
    hidden: Vec<usize>,
}

/// Checks the config and the inputs (consistent, of one spec and reward scale, a shared model
/// of a generation that has a next) before any work.
fn check_inputs<'a>(
    privates: &'a [FusionInput],
    shared: Option<&'a FusionInput>,
    config: &FusionConfig,
) -> Result<Checked<'a>, Error> {
    config.validate()?;
    let reference = privates.first().ok_or(Error::NoPrivates)?;
    let inputs: Vec<(&FusionInput, InputRole)> =
        privates.iter().map(|p| (p, InputRole::Private)).chain(shared.map(|s| (s, InputRole::Shared))).collect();
    for (input, _) in &inputs {
        check_consistent(input)?;
    }
    crate::robust::check_trust(&inputs, config.method)?;
    for (input, _) in &inputs[1..] {
        check_same_spec(reference, input)?;
    }
    let reward_scale = common_reward_scale(&inputs)?;
    let gamma = inputs.iter().map(|(i, _)| i.model.meta.gamma).collect::<Option<Vec<_>>>();
    let generation = match shared {
        None => 1,
        Some(shared) => shared_generation(shared)?.checked_add(1).ok_or_else(|| Error::Input {
            file: shared.name.clone(),
            reason: "generation is already the largest number".to_string(),
        })?,
    };
    let hidden = match (&config.hidden, shared) {
        (Some(hidden), _) => hidden.clone(),
        (None, Some(shared)) => shared.model.meta.hidden.clone(),
        (None, None) => reference.model.meta.hidden.clone(),
    };
    if config.method == Method::Fedavg {
        check_fedavg(&inputs, &hidden)?;
    }
    Ok(Checked { inputs, reward_scale, gamma, generation, hidden })
}

/// How many of the samples are the inputs' visited states and how many are generated beside them.
fn visited_and_generated(
    config: &FusionConfig,
    inputs: &[(&FusionInput, InputRole)],
    sampled: &[&ModelFile],
) -> Result<(usize, usize), Error> {
    if !config.sampling.uses_states() {
        return Ok((0, config.samples));
    }
    let states: usize = sampled.iter().map(|m| m.n_states()).sum();
    let names: Vec<&str> = inputs.iter().map(|(i, _)| i.name.as_str()).collect();
    sample_counts(config, states, &names)
}

/// The new model with the arenas of its states, and the hash of its own tensors recorded.
fn sealed(mut model: ModelFile, state_arenas: Vec<lfrl_rl::StateArena>) -> ModelFile {
    model.meta.state_arenas = state_arenas;
    let own_hash = model.tensor_sha256();
    if let Provenance::Shared(shared) = &mut model.meta.provenance {
        shared.tensor_sha256 = Some(own_hash);
    }
    model
}

/// The model of an input of trust 0 that carries states, without them (and their labels), for
/// sampling only; `None` for any other input.
fn without_states(input: &FusionInput) -> Option<ModelFile> {
    if input.trust != 0.0 || input.model.n_states() == 0 {
        return None;
    }
    let mut model = input.model.clone();
    model.states.clear();
    model.state_labels.clear();
    model.meta.state_arenas.clear();
    Some(model)
}

/// The pool of sampling and scoring (flush-to-zero on every thread and on the calling one, as
/// training sets it).
fn fusion_pool(threads: usize) -> Result<rayon::ThreadPool, Error> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .start_handler(|_| lfrl_rl::network::set_flush_to_zero())
        .build()
        .map_err(|e| Error::Threads { threads, reason: e.to_string() })?;
    lfrl_rl::network::set_flush_to_zero();
    Ok(pool)
}

/// The K samples, visited states first (then shuffled among the generated ones when states are
/// used), the input each came from ([`NO_OWNER`] for a generated one), and the reservoir of
/// states the new model carries forward with their arenas.
fn draw_samples(
    pool: &rayon::ThreadPool,
    models: &[&ModelFile],
    obs: &lfrl_rl::ObsSpec,
    config: &FusionConfig,
    n_visited: usize,
    n_generated: usize,
    observer: &mut dyn FusionObserver,
) -> Result<(Vec<f32>, Vec<u32>, KeptStates), Error> {
    let n_inputs = obs.n_inputs;
    let (visited, mut owners) = draw_visited(models, n_visited, config); // [n_visited, n_inputs], [n_visited]
    let generator = if config.sampling.uses_states() { Sampling::Uniform } else { config.sampling };
    let mut x = visited.clone();
    x.extend(generate_samples_in(
        Some(pool),
        obs,
        generator,
        n_generated,
        config.resolved_max_goal_distance(),
        config.seed,
        &mut |done| observer.on_progress(n_visited as u64 + done),
    )?);
    owners.resize(x.len() / n_inputs, NO_OWNER);
    if config.sampling.uses_states() {
        // The held-out share then mixes every input's states and the generated samples.
        shuffle_rows_and_owners(&mut x, &mut owners, n_inputs, config.seed);
    }
    // The states the new model carries forward: a reservoir of the visited ones (or per arena).
    let states_kept = kept_states(models, &visited, n_inputs, config);
    Ok((x, owners, states_kept))
}

/// The labels of the samples `x` from the `inputs`' `scores` (`[K, n_models, n_actions]`):
/// by the method (and the inputs' trust), then by the owners of the visited ones (`owners`,
/// [`VisitedLabels`]; an owner of trust 0 leaves its states to the method), and with `kept`
/// labels the labels every input keeps for its states.
fn label(
    pool: &rayon::ThreadPool,
    inputs: &[(&FusionInput, InputRole)],
    scores: &[f32],
    x: &[f32],
    owners: &[u32],
    config: &FusionConfig,
) -> (Labelled, Option<KeptLabels>) {
    let models: Vec<&ModelFile> = inputs.iter().map(|(i, _)| &i.model).collect();
    let trust: Vec<f64> = inputs.iter().map(|(i, _)| i.trust).collect();
    let (n_models, n_inputs, n_actions) = (models.len(), models[0].meta.obs.n_inputs, models[0].n_actions());
    // `sample_weights` gives `fedavg` equal weights, so its fit is measured against uniform labels.
    let rule = LabelRule::of(config, &trust);
    let mut labelled = pool.install(|| label_samples_with(scores, n_models, n_actions, &rule));
    let trusted_owners = crate::robust::trusted_owners(owners, &trust);
    let owners = trusted_owners.as_deref().unwrap_or(owners);
    label_by_owner(config, &mut labelled, scores, owners);
    let kept = (config.visited_labels == VisitedLabels::Kept && config.sampling.uses_states()).then(|| {
        KeptLabels::new(&models, n_actions, &mut |j| {
            score_samples_in(Some(pool), &models[j..=j], &models[j].states, &mut |_| {})
        })
    });
    if let Some(kept) = &kept {
        kept.relabel(&mut labelled, x, owners, n_inputs);
    }
    (labelled, kept)
}

/// Refuse an input whose Q-values of a generated sample are not finite, naming the input.
fn check_finite_scores(
    inputs: &[(&FusionInput, InputRole)],
    scores: &[f32],
    x: &[f32],
    n_inputs: usize,
    n_actions: usize,
) -> Result<(), Error> {
    let n_models = inputs.len();
    let k = x.len() / n_inputs;
    for (j, (input, _)) in inputs.iter().enumerate() {
        let bad = (0..k).find(|&i| {
            let row = &scores[(i * n_models + j) * n_actions..][..n_actions];
            !row.iter().all(|q| q.is_finite())
        });
        if let Some(i) = bad {
            return Err(Error::Input {
                file: input.name.clone(),
                reason: format!("gives non-finite Q-values for sample {i}: {:?}", &x[i * n_inputs..][..n_inputs]),
            });
        }
    }
    Ok(())
}

/// Each input's role, origin and mean entropy, weight and (variance and std methods) spread over
/// the `k` samples.
fn input_reports(
    inputs: &[(&FusionInput, InputRole)],
    labelled: &Labelled,
    k: usize,
    method: Method,
) -> Vec<InputReport> {
    let n_models = inputs.len();
    inputs
        .iter()
        .enumerate()
        .map(|(j, (input, role))| {
            let mean = |v: &[f64]| v.iter().skip(j).step_by(n_models).sum::<f64>() / k as f64;
            InputReport {
                file: input.name.clone(),
                role: role.as_str().to_string(),
                arena: input.model.meta.arena.clone(),
                seed: input.model.meta.seed,
                generation: input.model.meta.provenance.generation(),
                sha256: tensor_sha256(&input.model),
                states: input.model.n_states(),
                mean_entropy: mean(&labelled.entropies),
                mean_weight: mean(&labelled.weights),
                mean_spread: matches!(method, Method::Variance | Method::StdDev).then(|| mean(&labelled.confidences)),
                trust: input.trust,
            }
        })
        .collect()
}

/// The new shared model's parameters and how they were reached.
struct Student {
    params: MlpParams,
    epochs: usize,
    best_epoch: usize,
    /// Students averaged into `params` (0: the best epoch's).
    averaged_epochs: usize,
    /// Optimizer steps taken.
    steps: usize,
    /// Where the student started: `random`, `none` (fedavg) or the teacher's name.
    init: String,
    /// Its held-out fit, when the distillation measured it.
    fit: Option<FitReport>,
    /// Its rollouts ([`FusionConfig::rollout_steps`]).
    rollouts: Rollouts,
}

/// Train the new shared model on the labels (formulas (6), (7)), or average parameters.
fn train_student(
    inputs: &[(&FusionInput, InputRole)],
    input_reports: &[InputReport],
    sizes: &[usize],
    data: &Dataset,
    config: &FusionConfig,
    pool: &rayon::ThreadPool,
    observer: &mut dyn FusionObserver,
) -> Result<Student, Error> {
    if config.method == Method::Fedavg {
        observer.on_stage("averaging", 1);
        let models: Vec<&ModelFile> = inputs.iter().map(|(i, _)| &i.model).collect();
        let params = average_params(&models);
        observer.on_progress(1);
        let rollouts = Rollouts::default();
        let init = "none".to_string();
        Ok(Student { params, epochs: 0, best_epoch: 0, averaged_epochs: 0, steps: 0, init, fit: None, rollouts })
    } else {
        let first = inputs.iter().all(|(_, role)| *role != InputRole::Shared);
        let fits = |input: &FusionInput| input.model.extractor.is_none() && input.model.params.sizes() == sizes;
        let teacher = match config.init {
            StudentInit::Random => None,
            StudentInit::FirstTeacher if !first => None,
            StudentInit::Lineage if !first => inputs
                .iter()
                .find(|(_, role)| *role == InputRole::Shared)
                .map(|(input, _)| *input)
                .filter(|input| fits(input)),
            // The heaviest input, if the new model can take its parameters (a lighter one is
            // a worse start than random: measured on the tests' models).
            StudentInit::Teacher | StudentInit::FirstTeacher | StudentInit::Lineage => input_reports
                .iter()
                .zip(inputs)
                .max_by(|(a, _), (b, _)| a.mean_weight.total_cmp(&b.mean_weight))
                .map(|(_, (input, _))| *input)
                .filter(|input| fits(input)),
        };
        let init = match teacher {
            Some(teacher) => teacher.model.params.clone(),
            None => MlpParams::new_random(sizes, &mut stream_rng(config.seed, INIT_STREAM)),
        };
        // On-policy distillation: rounds in which the student drives in the inputs' arenas and
        // their labels there join its samples.
        let arenas = if config.rollout_steps > 0 { rollout_arenas(inputs) } else { Vec::new() };
        let models: Vec<&ModelFile> = inputs.iter().map(|(i, _)| &i.model).collect();
        let trust: Vec<f64> = inputs.iter().map(|(i, _)| i.trust).collect();
        let obs = &inputs[0].0.model.meta.obs;
        let mut samples = 0;
        let (mut collisions, mut arena_steps): (Vec<Vec<usize>>, Vec<Vec<usize>>) = (Vec::new(), Vec::new());
        let mut grow = |round: usize, student: &MlpParams| {
            let steps = round_steps(config, arenas.len(), collisions.last().map(Vec::as_slice));
            let (grown, crashes) =
                rollout_round((&models, &trust), &arenas, &steps, student, obs, config, pool, round)?;
            collisions.push(crashes);
            arena_steps.push(steps);
            samples += (grown.train_x.len() + grown.val_x.len()) / obs.n_inputs;
            Ok(grown)
        };
        let growth = (!arenas.is_empty()).then(|| Growth { after_epochs: round_epochs(config), grow: &mut grow });
        observer.on_stage("distilling", config.max_epochs as u64);
        let (params, epochs, best_epoch, fit, steps, averaged_epochs) =
            distill(data, init, config, pool, observer, growth)?;
        let init = teacher.map_or_else(|| "random".to_string(), |t| t.name.clone());
        let arenas = arenas.iter().map(|a| a.spec.name.clone()).collect();
        let rollouts = Rollouts { arenas, samples, collisions, steps: arena_steps };
        Ok(Student { params, epochs, best_epoch, averaged_epochs, steps, init, fit: Some(fit), rollouts })
    }
}

/// What a shared model's metadata records beyond its inputs.
struct Lineage<'a> {
    generation: u32,
    reward_scale: Option<f32>,
    /// Every input's `gamma`, if all have one.
    gamma: Option<Vec<f32>>,
    hidden: &'a [usize],
}

/// The new shared model's metadata: the first private's specs, and its lineage (`kind`,
/// `generation`, `fused_from` with tensor hashes, the config, the fit).
fn shared_meta(
    reference: &FusionInput,
    inputs: &[(&FusionInput, InputRole)],
    config: &FusionConfig,
    lineage: &Lineage,
    fit: &FitReport,
) -> ModelMeta {
    let provenance = Provenance::Shared(SharedOrigin {
        generation: lineage.generation,
        // Set once the parameters are in the model.
        tensor_sha256: None,
        inputs: fused_from(inputs),
        fusion_config: config_json(config, lineage.hidden),
        fit: fit.clone(),
    });
    // A gamma only when every input has the same one.
    let gamma = lineage.gamma.as_ref().filter(|g| g.windows(2).all(|w| w[0] == w[1])).map(|g| g[0]);
    ModelMeta {
        format_version: reference.model.meta.format_version,
        arena: "fused".to_string(),
        env_steps: inputs.iter().fold(0u64, |sum, (i, _)| sum.saturating_add(i.model.meta.env_steps)),
        seed: config.seed,
        provenance,
        reward_scale: lineage.reward_scale,
        gamma,
        ..ModelMeta::new(
            reference.model.meta.obs.clone(),
            reference.model.meta.actions.clone(),
            lineage.hidden.to_vec(),
        )
    }
}

/// Q-values of every model for every sample: `samples` `[K, n_inputs]` raw observations ->
/// `[K, n_models, n_actions]`. Batched in chunks of [`SCORE_CHUNK`] rows on the current rayon
/// pool; the result does not depend on its size.
///
/// # Panics
/// If the models do not share the input and action counts, or `samples` is not whole rows.
pub fn score_samples(models: &[&ModelFile], samples: &[f32]) -> Vec<f32> {
    score_samples_in(None, models, samples, &mut |_| {})
}

pub(crate) fn score_samples_in(
    pool: Option<&rayon::ThreadPool>,
    models: &[&ModelFile],
    samples: &[f32],
    progress: &mut dyn FnMut(u64),
) -> Vec<f32> {
    let n_inputs = models[0].meta.obs.n_inputs;
    let n_actions = models[0].params.n_outputs();
    assert!(models.iter().all(|m| m.meta.obs.n_inputs == n_inputs && m.params.n_outputs() == n_actions));
    assert_eq!(samples.len() % n_inputs, 0, "samples are not whole rows of {n_inputs}");
    let n_models = models.len();
    let k = samples.len() / n_inputs;
    let mut scores = vec![0.0f32; k * n_models * n_actions];
    let block_rows = SCORE_CHUNK * 32;
    for (b, (x_block, s_block)) in
        samples.chunks(block_rows * n_inputs).zip(scores.chunks_mut(block_rows * n_models * n_actions)).enumerate()
    {
        let run = || {
            x_block
                .par_chunks(SCORE_CHUNK * n_inputs)
                .zip(s_block.par_chunks_mut(SCORE_CHUNK * n_models * n_actions))
                .for_each_init(
                    || {
                        (
                            models.iter().map(|m| QFunction::new(m, SCORE_CHUNK)).collect::<Vec<_>>(),
                            vec![0.0f32; SCORE_CHUNK * n_actions],
                        )
                    },
                    |(q_functions, q), (x, s)| {
                        let rows = x.len() / n_inputs;
                        for (j, q_function) in q_functions.iter_mut().enumerate() {
                            q_function.q_values(x, rows, q); // [rows, n_actions]
                            for (i, q_row) in q[..rows * n_actions].chunks_exact(n_actions).enumerate() {
                                s[(i * n_models + j) * n_actions..][..n_actions].copy_from_slice(q_row);
                            }
                        }
                    },
                )
        };
        in_pool(pool, run);
        progress(((b + 1) * block_rows).min(k) as u64);
    }
    scores
}

/// Elementwise mean of the models' parameters (equal weights), summed in f64 in input order.
///
/// # Panics
/// If the shapes differ (checked by [`fuse`] before).
pub fn average_params(models: &[&ModelFile]) -> MlpParams {
    let first = &models[0].params;
    assert!(models.iter().all(|m| m.params.same_shape(first)), "average_params of different shapes");
    let n = models.len() as f64;
    let mean = |pick: &dyn Fn(&MlpParams) -> &[f32], i: usize| -> f32 {
        (models.iter().map(|m| f64::from(pick(&m.params)[i])).sum::<f64>() / n) as f32
    };
    let mut out = first.clone();
    for l in 0..out.n_layers() {
        for (i, w) in out.weights_mut(l).iter_mut().enumerate() {
            *w = mean(&|p| p.weights(l), i);
        }
        for (i, b) in out.biases_mut(l).iter_mut().enumerate() {
            *b = mean(&|p| p.biases(l), i);
        }
    }
    out
}

/// SHA-256 (lowercase hex) of a model's tensor data: [`ModelFile::tensor_sha256`], kept here
/// under its earlier name.
pub fn tensor_sha256(model: &ModelFile) -> String {
    model.tensor_sha256()
}

/// The generation of the model given as the shared one (at least 1, as fusion writes 1 for
/// the first); 0 for a private model as the shared one (the new model is then generation 1).
fn shared_generation(shared: &FusionInput) -> Result<u32, Error> {
    match shared.model.meta.provenance.generation() {
        Some(0) => Err(Error::Input {
            file: shared.name.clone(),
            reason: "metadata entry generation is 0; fused models start at generation 1".to_string(),
        }),
        generation => Ok(generation.unwrap_or(0)),
    }
}

/// The `reward_scale` every input recording one agrees on, compared as numbers (`0.01` and
/// `1e-2` are one scale); an error naming two inputs that disagree (their Q-values would be in
/// different units).
fn common_reward_scale(inputs: &[(&FusionInput, InputRole)]) -> Result<Option<f32>, Error> {
    let mut found: Option<(&FusionInput, f32)> = None;
    for (input, _) in inputs {
        let Some(value) = input.model.meta.reward_scale else { continue };
        match found {
            Some((first, first_value)) if first_value != value => {
                return Err(Error::Incompatible {
                    file: input.name.clone(),
                    reference: first.name.clone(),
                    reason: format!(
                        "{} has reward_scale = {value}, {} has reward_scale = {first_value}: their Q-values are in different units",
                        input.name, first.name
                    ),
                });
            }
            Some(_) => {}
            None => found = Some((input, value)),
        }
    }
    Ok(found.map(|(_, value)| value))
}

/// Refuse a hand-built model whose parameters do not fit its metadata (a loaded file always
/// does): the checks `ModelFile::save` makes.
fn check_consistent(input: &FusionInput) -> Result<(), Error> {
    if let Some(gru) = &input.model.recurrent {
        return Err(Error::Input {
            file: input.name.clone(),
            reason: format!(
                "has a recurrent layer ({} units, [dqn.recurrent]): its Q-values depend on the episode so far, not \
                 on one observation, so it cannot label samples; fuse feed-forward models",
                gru.units()
            ),
        });
    }
    match input.model.to_bytes() {
        Ok(_) => Ok(()),
        Err(lfrl_rl::Error::Model { reason, .. }) => Err(Error::Input { file: input.name.clone(), reason }),
        Err(other) => Err(Error::Input { file: input.name.clone(), reason: other.to_string() }),
    }
}

/// Refuse an input whose observations or actions differ from the reference's (compared as
/// `ModelFile::check_compatible` compares: inputs, beams, laser range, layout, actions).
fn check_same_spec(reference: &FusionInput, input: &FusionInput) -> Result<(), Error> {
    let (a, b) = (&reference.model.meta, &input.model.meta);
    if input.model.check_compatible(&a.obs, &a.actions).is_ok() {
        return Ok(());
    }
    Err(Error::Incompatible {
        file: input.name.clone(),
        reference: reference.name.clone(),
        reason: format!(
            "{} has {}; {} has {}",
            input.name,
            lfrl_rl::describe_spec(&b.obs, &b.actions),
            reference.name,
            lfrl_rl::describe_spec(&a.obs, &a.actions)
        ),
    })
}

/// Fedavg needs the same layer sizes everywhere, no extractors, and no other hidden sizes asked.
fn check_fedavg(inputs: &[(&FusionInput, InputRole)], hidden: &[usize]) -> Result<(), Error> {
    if let Some((input, _)) = inputs.iter().find(|(i, _)| i.model.extractor.is_some()) {
        return Err(Error::Fedavg(format!(
            "{} embeds a feature extractor (its network takes {} inputs)",
            input.name,
            input.model.params.n_inputs()
        )));
    }
    let (first, _) = inputs[0];
    for (input, _) in &inputs[1..] {
        if !input.model.params.same_shape(&first.model.params) {
            return Err(Error::Fedavg(format!(
                "{} has layers {:?}, {} has {:?}",
                input.name,
                input.model.params.sizes(),
                first.name,
                first.model.params.sizes()
            )));
        }
    }
    if first.model.params.hidden() != hidden {
        return Err(Error::Fedavg(format!(
            "the average keeps the inputs' hidden sizes {:?}, hidden sizes {hidden:?} were asked for",
            first.model.params.hidden()
        )));
    }
    Ok(())
}

/// One entry of the `fused_from` metadata. Typed (not a JSON map), so the bytes do not depend
/// on serde_json's `preserve_order` feature.
/// `fused_from`: every input's file name, role, origin and tensor hash.
fn fused_from(inputs: &[(&FusionInput, InputRole)]) -> Vec<FusedInput> {
    inputs
        .iter()
        .map(|&(input, role)| FusedInput {
            file: Path::new(&input.name).file_name().map_or(input.name.clone(), |n| n.to_string_lossy().into()),
            role,
            arena: input.model.meta.arena.clone(),
            seed: input.model.meta.seed,
            generation: input.model.meta.provenance.generation(),
            sha256: tensor_sha256(&input.model),
        })
        .collect()
}

/// The `fusion_config` metadata: the [`FusionConfig`] as JSON, with `hidden` and
/// `max_goal_distance` resolved, and with visited or mixed sampling `max_states` (and for
/// mixed `visited_fraction`); `samples` is the count the fusion took.
fn config_json(config: &FusionConfig, hidden: &[usize]) -> String {
    let sampling = config.sampling;
    let recorded = FusionConfig {
        hidden: Some(hidden.to_vec()),
        max_goal_distance: Some(config.resolved_max_goal_distance()),
        max_states: sampling.uses_states().then(|| config.resolved_max_states()).or(config.max_states),
        visited_fraction: (sampling == Sampling::Mixed)
            .then(|| config.resolved_visited_fraction())
            .or(config.visited_fraction),
        ..config.clone()
    };
    serde_json::to_string(&recorded).expect("config serializes")
}
