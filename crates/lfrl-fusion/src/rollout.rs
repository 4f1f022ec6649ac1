//! On-policy distillation ([`FusionConfig::rollout_steps`]): the new shared model drives in
//! the built-in arenas its inputs come from, the states it visits are labelled by each arena's
//! own models, and it trains on them beside the samples. DAgger (Ross et al. 2011) with the
//! student's own policy: a student fitted on its teachers' states goes wrong where its small
//! errors take it off them, and there it has no labels; the rollouts bring it the labels of the
//! states its own mistakes lead to.
//!
//! Arena `a` of [`rollout_arenas`] in round `r` (from 0) draws its episode seeds from
//! [`ROLLOUT_STREAM`]` + (r << 16) + a` of the fusion seed; the rollouts of the arenas run on
//! the fusion's threads, each on its own, so the bytes do not depend on the thread count.

use lfrl_rl::network::{ForwardScratch, MlpParams, forward, greedy_action};
use lfrl_rl::{FitReport, InputRole, ModelFile, ObsScaler, ObsSpec};
use lfrl_sim::{ArenaSpec, Env, OBS_DIM, SimConfig};
use rand::Rng;
use rand::seq::SliceRandom;
use rayon::prelude::*;

use crate::config::{FusionConfig, LrSchedule};
use crate::distill::{Dataset, distill};
use crate::error::Error;
use crate::fusion::{FusionInput, FusionObserver, label_samples, score_samples_in};
use crate::samples::stream_rng;

/// RNG stream of the rollouts' episode seeds (see the module docs).
pub const ROLLOUT_STREAM: u64 = 8 << 40;
/// RNG stream that splits a round's rollout states into training and held-out ones.
const ROLLOUT_SPLIT_STREAM: u64 = 9 << 40;
/// The learning rate of the epochs after a round, as a share of [`FusionConfig::learning_rate`]:
/// the student is already fitted, and a fresh Adam at the full rate would undo much of it.
const ROLLOUT_LR_SHARE: f32 = 0.5;

/// An arena the new model drives in and the inputs that label its states there.
pub(crate) struct RolloutArena {
    /// The arena.
    pub(crate) spec: ArenaSpec,
    /// Indices (in the fusion's inputs) of its labellers: the privates trained on it, or else
    /// the shared input, whose lineage learned it.
    pub(crate) teachers: Vec<usize>,
}

/// The built-in arenas the inputs come from, in the order they first appear: each private's
/// arena, then the arenas the shared input's states came from (`state_arenas`) or, without
/// them, its own inputs' arenas. Names that are no built-in arena (`fused`, an arena file's) are
/// left out: the cloud has no simulator for them.
pub(crate) fn rollout_arenas(inputs: &[(&FusionInput, InputRole)]) -> Vec<RolloutArena> {
    let mut names: Vec<String> = Vec::new();
    let shared = inputs.iter().position(|(_, role)| *role == InputRole::Shared);
    for (input, role) in inputs {
        let model = &input.model;
        let arenas: Vec<String> = match role {
            InputRole::Private => vec![model.meta.arena.clone()],
            InputRole::Shared if !model.meta.state_arenas.is_empty() => {
                model.meta.state_arenas.iter().map(|run| run.arena.clone()).collect()
            }
            InputRole::Shared => match &model.meta.provenance {
                lfrl_rl::Provenance::Shared(origin) => origin.inputs.iter().map(|i| i.arena.clone()).collect(),
                _ => Vec::new(),
            },
        };
        for arena in arenas {
            if !names.contains(&arena) {
                names.push(arena);
            }
        }
    }
    names
        .into_iter()
        .filter_map(|name| {
            let spec = ArenaSpec::builtin(&name)?;
            let privates: Vec<usize> = inputs
                .iter()
                .enumerate()
                .filter(|(_, (input, role))| *role == InputRole::Private && input.model.meta.arena == name)
                .map(|(j, _)| j)
                .collect();
            let teachers = if privates.is_empty() { shared.into_iter().collect() } else { privates };
            (!teachers.is_empty()).then_some(RolloutArena { spec, teachers })
        })
        .collect()
}

/// What the rollouts did, for the report.
#[derive(Clone, Debug, Default)]
pub(crate) struct Rollouts {
    /// The arenas driven in.
    pub(crate) arenas: Vec<String>,
    /// States visited and labelled, over all rounds and arenas.
    pub(crate) samples: usize,
    /// Epochs trained after the rounds, in all.
    pub(crate) epochs: usize,
    /// The held-out fit after the last round (on the samples' and the rollouts' held-out states).
    pub(crate) fit: Option<FitReport>,
}

/// [`FusionConfig::rollout_rounds`] rounds: the student drives [`FusionConfig::rollout_steps`]
/// steps in every arena of `arenas`, its states are labelled by the arena's teachers (by the
/// fusion's method among them), a share [`FusionConfig::validation_fraction`] of them joins the
/// held-out samples and the rest the training ones, and the student trains
/// [`FusionConfig::rollout_epochs`] more epochs on all of them (a one-epoch warm-up, then a
/// cosine from half the learning rate), keeping the epoch of the lowest held-out MSE.
#[allow(clippy::too_many_arguments)]
pub(crate) fn refine(
    inputs: &[&ModelFile],
    arenas: &[RolloutArena],
    mut params: MlpParams,
    data: &Dataset,
    obs: &ObsSpec,
    config: &FusionConfig,
    pool: &rayon::ThreadPool,
    observer: &mut dyn FusionObserver,
) -> Result<(MlpParams, Rollouts), Error> {
    let mut report = Rollouts { arenas: arenas.iter().map(|a| a.spec.name.clone()).collect(), ..Rollouts::default() };
    if config.rollout_steps == 0 || arenas.is_empty() {
        return Ok((params, report));
    }
    check_simulator_observation(obs)?;
    let (n_inputs, n_actions) = (data.n_inputs, data.n_actions);
    let scaler = ObsScaler::new(obs);
    let (mut train_x, mut train_y) = (data.train_x.to_vec(), data.train_y.to_vec());
    let (mut val_x, mut val_y) = (data.val_x.to_vec(), data.val_y.to_vec());
    for round in 0..config.rollout_rounds {
        observer.on_stage("rolling out", (config.rollout_steps * arenas.len()) as u64);
        let student = &params;
        let visited: Vec<Result<Vec<f32>, Error>> = pool.install(|| {
            arenas
                .par_iter()
                .enumerate()
                .map(|(a, arena)| {
                    let stream = ROLLOUT_STREAM + ((round as u64) << 16) + a as u64;
                    drive(student, &arena.spec, obs, config.rollout_steps, stream_rng(config.seed, stream))
                })
                .collect()
        });
        observer.on_progress((config.rollout_steps * arenas.len()) as u64);
        for (arena, states) in arenas.iter().zip(visited) {
            let states = states?;
            let teachers: Vec<&ModelFile> = arena.teachers.iter().map(|&j| inputs[j]).collect();
            let scores = score_samples_in(Some(pool), &teachers, &states, &mut |_| {});
            let labels = pool.install(|| {
                label_samples(&scores, teachers.len(), n_actions, config.method, config.normalization).labels
            });
            let mut scaled = vec![0.0f32; states.len()];
            for (raw, out) in states.chunks_exact(n_inputs).zip(scaled.chunks_exact_mut(n_inputs)) {
                scaler.scale(raw, out);
            }
            let n = states.len() / n_inputs;
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(&mut stream_rng(config.seed, ROLLOUT_SPLIT_STREAM + ((round as u64) << 16)));
            let n_val = ((n as f64 * f64::from(config.validation_fraction)).round() as usize).min(n);
            for (rank, &i) in order.iter().enumerate() {
                let (x, y) = if rank < n_val { (&mut val_x, &mut val_y) } else { (&mut train_x, &mut train_y) };
                x.extend_from_slice(&scaled[i * n_inputs..][..n_inputs]);
                y.extend_from_slice(&labels[i * n_actions..][..n_actions]);
            }
            report.samples += n;
        }
        let epochs = FusionConfig {
            max_epochs: config.rollout_epochs,
            learning_rate: config.learning_rate * ROLLOUT_LR_SHARE,
            lr_schedule: LrSchedule::Cosine,
            warmup_epochs: 1,
            patience: 0,
            seed: config.seed.wrapping_add(round as u64 + 1),
            ..config.clone()
        };
        let data = Dataset { train_x: &train_x, train_y: &train_y, val_x: &val_x, val_y: &val_y, n_inputs, n_actions };
        observer.on_stage("distilling", epochs.max_epochs as u64);
        let (refined, ran, _, fit) = distill(&data, params, &epochs, pool, observer);
        params = refined;
        report.epochs += ran;
        report.fit = Some(fit);
    }
    Ok((params, report))
}

/// The rollouts step the simulator, whose observation the inputs must share.
fn check_simulator_observation(obs: &ObsSpec) -> Result<(), Error> {
    let simulator = lfrl_rl::obs_spec(&SimConfig::default());
    if obs.n_inputs != OBS_DIM || obs.layout != simulator.layout {
        return Err(Error::InvalidConfig {
            field: "rollout_steps",
            reason: format!(
                "drives the simulator, whose observation is {OBS_DIM} inputs `{}`; the inputs have {} `{}`",
                simulator.layout, obs.n_inputs, obs.layout
            ),
        });
    }
    Ok(())
}

/// `steps` raw observations `[steps, OBS_DIM]` of `student` driving greedily in `arena`, in
/// training-style episodes (goals respawn until a collision or the step limit) whose first goal
/// is drawn from the arena's rule, each episode seeded from `rng`.
fn drive(
    student: &MlpParams,
    arena: &ArenaSpec,
    obs: &ObsSpec,
    steps: usize,
    mut rng: rand_chacha::ChaCha8Rng,
) -> Result<Vec<f32>, Error> {
    let sim = SimConfig { laser_range: obs.range_max, random_first_goal: true, ..SimConfig::default() };
    let mut env = Env::new(arena.clone(), sim)?;
    let scaler = ObsScaler::new(obs);
    let mut scratch = ForwardScratch::new(student.sizes(), 1);
    let (mut scaled, mut q) = ([0.0f32; OBS_DIM], vec![0.0f32; student.n_outputs()]);
    let mut out = Vec::with_capacity(steps * OBS_DIM);
    let mut observation = *env.reset(Some(rng.random()));
    for _ in 0..steps {
        out.extend_from_slice(&observation);
        scaler.scale(&observation, &mut scaled);
        forward(student, &scaled, 1, &mut scratch, &mut q);
        let step = env.step(greedy_action(&q));
        observation =
            if step.terminated || step.truncated { *env.reset(Some(rng.random())) } else { *env.observation() };
    }
    Ok(out)
}
