//! On-policy distillation ([`FusionConfig::rollout_steps`]): the new shared model drives in
//! the built-in arenas its inputs come from, the states it visits are labelled by each arena's
//! own models, and they join its samples as it trains ([`round_epochs`]). DAgger (Ross et al. 2011) with the
//! student's own policy: a student fitted on its teachers' states goes wrong where its small
//! errors take it off them, and there it has no labels; the rollouts bring it the labels of the
//! states its own mistakes lead to.
//!
//! Arena `a` of [`rollout_arenas`] in round `r` (from 0) draws its episode seeds from
//! [`ROLLOUT_STREAM`]` + (r << 16) + a` of the fusion seed; the rollouts of the arenas run on
//! the fusion's threads, each on its own, so the bytes do not depend on the thread count.

use lfrl_rl::network::{ForwardScratch, MlpParams, forward, greedy_action};
use lfrl_rl::{InputRole, ModelFile, ObsHistory, ObsScaler, ObsSpec};
use lfrl_sim::{ArenaSpec, Env, OBS_DIM, SimConfig};
use rand::Rng;
use rand::seq::SliceRandom;
use rayon::prelude::*;

use crate::config::{FusionConfig, RolloutShares};
use crate::distill::Grown;
use crate::error::Error;
use crate::fusion::{FusionInput, scaled_rows, score_samples_in};
use crate::robust::{LabelRule, label_samples_with};
use crate::samples::stream_rng;

/// RNG stream of the rollouts' episode seeds (see the module docs).
pub const ROLLOUT_STREAM: u64 = 8 << 40;
/// RNG stream that splits a round's rollout states into training and held-out ones.
const ROLLOUT_SPLIT_STREAM: u64 = 9 << 40;

/// An arena the new model drives in and the inputs that label its states there.
pub(crate) struct RolloutArena {
    /// The arena.
    pub(crate) spec: ArenaSpec,
    /// Indices (in the fusion's inputs) of its labellers: the privates trained on it, or else
    /// the shared input, whose lineage learned it.
    pub(crate) teachers: Vec<usize>,
}

/// The built-in arenas the inputs come from, in the order they first appear: each private's
/// arena (but a private's of trust 0, which labels nothing), then the arenas the shared input's
/// states came from (`state_arenas`) or, without them, its own inputs' arenas. Names that are no
/// built-in arena (`fused`, an arena file's) are left out: the cloud has no simulator for them.
pub(crate) fn rollout_arenas(inputs: &[(&FusionInput, InputRole)]) -> Vec<RolloutArena> {
    let mut names: Vec<String> = Vec::new();
    let shared = inputs.iter().position(|(_, role)| *role == InputRole::Shared);
    for (input, role) in inputs {
        let model = &input.model;
        let arenas: Vec<String> = match role {
            // A private of trust 0 weighs nothing: it brings no arena and labels none.
            InputRole::Private if input.trust == 0.0 => Vec::new(),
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
                .filter(|(_, (input, role))| {
                    *role == InputRole::Private && input.model.meta.arena == name && input.trust > 0.0
                })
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
    /// Each round's collisions in each arena.
    pub(crate) collisions: Vec<Vec<usize>>,
    /// Each round's steps in each arena.
    pub(crate) steps: Vec<Vec<usize>>,
}

/// The epochs (1-based) after which the rounds of rollouts run: round `r` (from 1) of `R`
/// after epoch `max_epochs x r / (R + 1)` (at least 1), so the rounds split the schedule evenly;
/// rounds that would fall on one epoch run once.
pub(crate) fn round_epochs(config: &FusionConfig) -> Vec<usize> {
    let rounds = config.rollout_rounds;
    let mut epochs: Vec<usize> = (1..=rounds).map(|r| (config.max_epochs * r / (rounds + 1)).max(1)).collect();
    epochs.dedup();
    epochs
}

/// The steps of each arena in a round: [`FusionConfig::rollout_steps`] each, or with
/// [`RolloutShares::Failures`] and the collisions of a round before, the same total shared as
/// it says (a quarter of rollout_steps each, the rest by collisions plus one, the remainder of
/// the division to the arenas in order).
pub(crate) fn round_steps(config: &FusionConfig, arenas: usize, collisions: Option<&[usize]>) -> Vec<usize> {
    let steps = config.rollout_steps;
    let (RolloutShares::Failures, Some(collisions)) = (config.rollout_shares, collisions) else {
        return vec![steps; arenas];
    };
    let floor = steps / 4;
    let rest = (steps - floor) * arenas;
    let weights: Vec<usize> = collisions.iter().map(|c| c + 1).collect();
    let total: usize = weights.iter().sum();
    let mut shares: Vec<usize> = weights.iter().map(|w| floor + rest * w / total).collect();
    // Each share lost less than one step to the division: fewer steps left than arenas.
    let left = steps * arenas - shares.iter().sum::<usize>();
    for share in shares.iter_mut().take(left) {
        *share += 1;
    }
    shares
}

/// One round of rollouts: `student` drives `steps[a]` steps in arena `a` of `arenas` (in
/// parallel on `pool`), its states are labelled by the arena's teachers (by the fusion's
/// method among them) and scaled, and a share [`FusionConfig::validation_fraction`] of each
/// arena's is held out (a seeded draw). Returns them and each arena's collisions.
#[allow(clippy::too_many_arguments)]
pub(crate) fn rollout_round(
    (inputs, trust): (&[&ModelFile], &[f64]),
    arenas: &[RolloutArena],
    steps: &[usize],
    student: &MlpParams,
    obs: &ObsSpec,
    config: &FusionConfig,
    pool: &rayon::ThreadPool,
    round: usize,
) -> Result<(Grown, Vec<usize>), Error> {
    check_simulator_observation(obs)?;
    let (n_inputs, n_actions) = (obs.n_inputs, student.n_outputs());
    let visited: Vec<Result<(Vec<f32>, usize), Error>> = pool.install(|| {
        arenas
            .par_iter()
            .zip(steps)
            .enumerate()
            .map(|(a, (arena, &steps))| {
                let stream = ROLLOUT_STREAM + ((round as u64) << 16) + a as u64;
                drive(student, &arena.spec, obs, steps, stream_rng(config.seed, stream))
            })
            .collect()
    });
    let mut grown = Grown::default();
    let mut collisions = Vec::with_capacity(arenas.len());
    for (a, (arena, visited)) in arenas.iter().zip(visited).enumerate() {
        let (states, crashes) = visited?;
        collisions.push(crashes);
        if states.is_empty() {
            continue;
        }
        let teachers: Vec<&ModelFile> = arena.teachers.iter().map(|&j| inputs[j]).collect();
        let scores = score_samples_in(Some(pool), &teachers, &states, &mut |_| {});
        let trust: Vec<f64> = arena.teachers.iter().map(|&j| trust[j]).collect();
        let rule = LabelRule::of(config, &trust);
        let labels = pool.install(|| label_samples_with(&scores, teachers.len(), n_actions, &rule).labels);
        let scaled = scaled_rows(obs, &states);
        let n = states.len() / n_inputs;
        let mut order: Vec<usize> = (0..n).collect();
        let stream = ROLLOUT_SPLIT_STREAM + ((round as u64) << 16) + a as u64;
        order.shuffle(&mut stream_rng(config.seed, stream));
        let n_val = ((n as f64 * f64::from(config.validation_fraction)).round() as usize).min(n);
        for (rank, &i) in order.iter().enumerate() {
            let (x, y) = if rank < n_val {
                (&mut grown.val_x, &mut grown.val_y)
            } else {
                (&mut grown.train_x, &mut grown.train_y)
            };
            x.extend_from_slice(&scaled[i * n_inputs..][..n_inputs]);
            y.extend_from_slice(&labels[i * n_actions..][..n_actions]);
        }
    }
    Ok((grown, collisions))
}

/// The rollouts step the simulator, whose observation the inputs must share.
fn check_simulator_observation(obs: &ObsSpec) -> Result<(), Error> {
    let simulator = lfrl_rl::obs_spec(&SimConfig { waypoints: obs.is_waypoints(), ..SimConfig::default() });
    if obs.n_inputs != OBS_DIM * obs.history || obs.layout != simulator.layout {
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

/// `steps` raw observations `[steps, n_inputs]` (with the ones before each of a history, as
/// `ObsHistory` keeps them) of `student` driving greedily in `arena`, in
/// training-style episodes (goals respawn until a collision or the step limit) whose first goal
/// is drawn from the arena's rule, each episode seeded from `rng`; and the collisions.
fn drive(
    student: &MlpParams,
    arena: &ArenaSpec,
    obs: &ObsSpec,
    steps: usize,
    mut rng: rand_chacha::ChaCha8Rng,
) -> Result<(Vec<f32>, usize), Error> {
    let sim = SimConfig {
        laser_range: obs.range_max,
        random_first_goal: true,
        waypoints: obs.is_waypoints(),
        ..SimConfig::default()
    };
    let mut env = Env::new(arena.clone(), sim)?;
    let scaler = ObsScaler::new(obs);
    let mut scratch = ForwardScratch::new(student.sizes(), 1);
    let (mut scaled, mut q) = (vec![0.0f32; obs.n_inputs], vec![0.0f32; student.n_outputs()]);
    let mut history = ObsHistory::new(obs);
    let mut out = Vec::with_capacity(steps * obs.n_inputs);
    let mut observation = *env.reset(Some(rng.random()));
    let mut collisions = 0;
    for _ in 0..steps {
        let row = history.push(&observation);
        out.extend_from_slice(row);
        scaler.scale(row, &mut scaled);
        forward(student, &scaled, 1, &mut scratch, &mut q);
        let step = env.step(greedy_action(&q));
        collisions += usize::from(step.terminated);
        observation = if step.terminated || step.truncated {
            history.start_episode();
            *env.reset(Some(rng.random()))
        } else {
            *env.observation()
        };
    }
    Ok((out, collisions))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failures_share_a_round_by_the_collisions_before_it() {
        let equal = FusionConfig { rollout_steps: 5_000, ..FusionConfig::default() };
        assert_eq!(round_steps(&equal, 4, Some(&[0, 0, 8, 4])), vec![5_000; 4], "equal ignores collisions");
        let failures = FusionConfig { rollout_shares: RolloutShares::Failures, ..equal };
        assert_eq!(round_steps(&failures, 4, None), vec![5_000; 4], "the first round is equal");
        // Weights 1, 1, 26, 7 of 35 over the 15,000 steps above the floors of 1,250.
        let shares = round_steps(&failures, 4, Some(&[0, 0, 25, 6]));
        assert_eq!(shares.iter().sum::<usize>(), 20_000, "{shares:?}");
        assert_eq!(shares, vec![1_250 + 428 + 1, 1_250 + 428 + 1, 1_250 + 11_142, 1_250 + 3_000], "{shares:?}");
        assert_eq!(round_steps(&failures, 3, Some(&[0, 0, 0])), vec![5_000; 3], "no collisions: equal");
    }
}
