//! Greedy evaluation: success, collision and timeout rates, SPL, and the paper's score.

use lfrl_sim::{ArenaSpec, DT, Env, LINEAR_VELOCITY, N_ACTIONS, Observation, SimConfig, Step};
use serde::{Deserialize, Serialize};

use crate::model_file::ModelFile;
use crate::network::greedy_action;
use crate::obs::ObsHistory;
use crate::qfunction::QFunction;
use crate::{Error, Result};

/// A model acting greedily on raw observations.
pub struct GreedyPolicy {
    q_function: QFunction,
    q: [f32; N_ACTIONS],
    /// The last observations of a history model (`[dqn] history`), else `None`.
    history: Option<ObsHistory>,
}

impl GreedyPolicy {
    /// The greedy policy of a loaded model (call [`ModelFile::check_compatible`] first).
    pub fn new(model: &ModelFile) -> GreedyPolicy {
        let history = (model.meta.obs.history > 1).then(|| ObsHistory::new(&model.meta.obs));
        GreedyPolicy { q_function: QFunction::new(model, 1), q: [0.0; N_ACTIONS], history }
    }

    /// An episode starts: the next observation fills a history model's history, and a
    /// recurrent model's state goes back to zero. Call after every reset of the environment
    /// (nothing for a model with neither).
    pub fn start_episode(&mut self) {
        if let Some(history) = self.history.as_mut() {
            history.start_episode();
        }
        self.q_function.start_episode();
    }

    /// Q-values of every action for a raw observation (the newest of a history model's).
    pub fn q_values(&mut self, observation: &Observation) -> &[f32; N_ACTIONS] {
        match self.history.as_mut() {
            Some(history) => self.q_function.q_values(history.push(observation), 1, &mut self.q),
            None => self.q_function.q_values(observation, 1, &mut self.q),
        }
        &self.q
    }

    /// The action with the largest Q-value (first on ties).
    pub fn act(&mut self, observation: &Observation) -> usize {
        greedy_action(self.q_values(observation))
    }
}

/// How to evaluate.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    /// Navigation episodes, each ending at the first goal (at least 1).
    pub episodes: usize,
    /// Training-style episodes (goals respawn until collision or the step limit) for the score
    /// (at least 1).
    pub score_episodes: usize,
    /// Navigation episode `i` is seeded with `seed + i`, score episode `i` with `seed +`
    /// [`SCORE_SEED_OFFSET`] `+ i`; both ranges must stay below 2^64.
    pub seed: u64,
}

/// Offset of the score episodes' seeds from the navigation episodes'.
pub const SCORE_SEED_OFFSET: u64 = 1_000_000;

impl Default for EvalConfig {
    fn default() -> EvalConfig {
        EvalConfig { episodes: 100, score_episodes: 100, seed: 0 }
    }
}

/// Evaluation results; the JSON form of `lfrl eval --json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Arena name.
    pub env: String,
    /// Navigation episodes run.
    pub episodes: usize,
    /// Fraction of episodes that reached the goal.
    pub success_rate: f64,
    /// Fraction that ended in a collision.
    pub collision_rate: f64,
    /// Fraction that hit the step limit.
    pub timeout_rate: f64,
    /// Mean steps of the successful episodes (`null` when none succeeded).
    pub mean_steps_to_goal: Option<f64>,
    /// Success weighted by (geodesic shortest path / max(path taken, shortest path)), as Habitat.
    pub spl: f64,
    /// Mean return of training-style episodes: the paper's score.
    pub mean_score: f64,
    /// Training-style episodes behind `mean_score`.
    pub score_episodes: usize,
    /// First episode seed.
    pub seed: u64,
}

impl EvalConfig {
    /// Refuse 0 episodes (of either kind), whose rates would be meaningless, and a seed whose
    /// episode seeds would pass 2^64 - 1 (they wrapped to 0), with an [`Error::InvalidConfig`]
    /// naming the field.
    pub fn validate(&self) -> Result<()> {
        for (field, value) in [("episodes", self.episodes), ("score_episodes", self.score_episodes)] {
            if value == 0 {
                return Err(Error::InvalidConfig { field, reason: "must be at least 1, got 0".into() });
            }
        }
        let last = |offset: u64, episodes: usize| self.seed.checked_add(offset)?.checked_add(episodes as u64 - 1);
        if last(0, self.episodes).is_none() || last(SCORE_SEED_OFFSET, self.score_episodes).is_none() {
            return Err(Error::InvalidConfig {
                field: "seed",
                reason: format!(
                    "{} is too large: {} episodes and {} score episodes (seeds from seed + {SCORE_SEED_OFFSET}) \
                     take seeds past {}; the largest first seed is {}",
                    self.seed,
                    self.episodes,
                    self.score_episodes,
                    u64::MAX,
                    u64::MAX
                        - SCORE_SEED_OFFSET
                            .saturating_add(self.score_episodes as u64 - 1)
                            .max(self.episodes as u64 - 1)
                ),
            });
        }
        Ok(())
    }
}

/// Watches the episodes of [`evaluate_observed`] step by step (a recorder, a viewer); every
/// method does nothing by default, and `()` watches nothing.
pub trait EvalObserver {
    /// Asked before every episode: `true` ends the evaluation there with
    /// [`Error::EvaluationStopped`](crate::Error::EvaluationStopped) (a Ctrl-C handler sets
    /// what this reads).
    fn stop_requested(&mut self) -> bool {
        false
    }

    /// `env` was just reset with `seed` for a navigation episode (`score` false) or a
    /// training-style score episode (`score` true).
    fn on_reset(&mut self, env: &Env, seed: u64, score: bool) {
        let _ = (env, seed, score);
    }

    /// The policy chose `action` on `q_values` and `env` stepped to `step`'s outcome.
    fn on_step(&mut self, env: &Env, action: usize, q_values: &[f32; N_ACTIONS], step: &Step) {
        let _ = (env, action, q_values, step);
    }
}

impl EvalObserver for () {}

/// Evaluate `model` greedily in `arena`. Refuses 0 episodes, whose rates would be meaningless.
pub fn evaluate(model: &ModelFile, arena: &ArenaSpec, sim: &SimConfig, config: &EvalConfig) -> Result<EvalReport> {
    evaluate_observed(model, arena, sim, config, &mut ())
}

/// [`evaluate`], showing `observer` every reset and step.
pub fn evaluate_observed(
    model: &ModelFile,
    arena: &ArenaSpec,
    sim: &SimConfig,
    config: &EvalConfig,
    observer: &mut dyn EvalObserver,
) -> Result<EvalReport> {
    config.validate()?;
    let mut policy = GreedyPolicy::new(model);

    let nav_sim = SimConfig { end_at_goal: true, random_first_goal: true, ..sim.clone() };
    let mut env = Env::new(arena.clone(), nav_sim)?;
    let (mut successes, mut collisions, mut timeouts) = (0usize, 0usize, 0usize);
    let mut steps_to_goal = 0u64;
    let mut spl_sum = 0.0f64;
    for i in 0..config.episodes {
        if observer.stop_requested() {
            return Err(crate::Error::EvaluationStopped { episodes: i });
        }
        let seed = config.seed + i as u64;
        let mut observation = *env.reset(Some(seed));
        policy.start_episode();
        observer.on_reset(&env, seed, false);
        let start = env.pose();
        let shortest = env.geodesic_distance([start.x, start.y], env.goal());
        let mut steps = 0u64;
        loop {
            let q_values = *policy.q_values(&observation);
            let action = greedy_action(&q_values);
            let step = env.step(action);
            observer.on_step(&env, action, &q_values, &step);
            steps += 1;
            observation = *env.observation();
            if step.goal_reached {
                successes += 1;
                steps_to_goal += steps;
                if let Some(shortest) = shortest {
                    let taken = steps as f64 * f64::from(LINEAR_VELOCITY * DT);
                    let shortest = f64::from(shortest);
                    spl_sum += shortest / taken.max(shortest).max(1e-9);
                }
                break;
            }
            if step.terminated {
                collisions += 1;
                break;
            }
            if step.truncated {
                timeouts += 1;
                break;
            }
        }
    }

    let mut env = Env::new(arena.clone(), sim.clone())?;
    let mut score_sum = 0.0f64;
    for i in 0..config.score_episodes {
        if observer.stop_requested() {
            return Err(crate::Error::EvaluationStopped { episodes: config.episodes + i });
        }
        let seed = config.seed + SCORE_SEED_OFFSET + i as u64;
        let mut observation = *env.reset(Some(seed));
        policy.start_episode();
        observer.on_reset(&env, seed, true);
        loop {
            let q_values = *policy.q_values(&observation);
            let action = greedy_action(&q_values);
            let step = env.step(action);
            observer.on_step(&env, action, &q_values, &step);
            observation = *env.observation();
            score_sum += f64::from(step.reward);
            if step.terminated || step.truncated {
                break;
            }
        }
    }

    let n = config.episodes as f64;
    Ok(EvalReport {
        env: arena.name.clone(),
        episodes: config.episodes,
        success_rate: successes as f64 / n,
        collision_rate: collisions as f64 / n,
        timeout_rate: timeouts as f64 / n,
        mean_steps_to_goal: (successes > 0).then(|| steps_to_goal as f64 / successes as f64),
        spl: spl_sum / n,
        mean_score: score_sum / config.score_episodes as f64,
        score_episodes: config.score_episodes,
        seed: config.seed,
    })
}

/// One evaluation of [`evaluate_parallel`]: `model` greedily in `arena`.
#[derive(Clone, Copy, Debug)]
pub struct EvalJob<'a> {
    /// The model.
    pub model: &'a ModelFile,
    /// The arena.
    pub arena: &'a ArenaSpec,
    /// The simulator settings.
    pub sim: &'a SimConfig,
    /// Episodes and seeds.
    pub config: &'a EvalConfig,
}

/// Run several evaluations at once on an explicit rayon pool of `threads` threads (0: one per
/// core), one evaluation per task. Each gives what [`evaluate`] gives alone (episodes are seeded, and
/// nothing is shared between tasks), so the results do not depend on `threads`. A model whose
/// observations or actions do not fit `sim` is an error of its job. Results in the order of
/// `jobs`.
pub fn evaluate_parallel(jobs: &[EvalJob<'_>], threads: usize) -> Result<Vec<Result<EvalReport>>> {
    use rayon::prelude::*;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Threads { threads, reason: e.to_string() })?;
    Ok(pool.install(|| {
        jobs.par_iter()
            .map(|job| {
                let obs = crate::with_history(crate::obs_spec(job.sim), job.model.meta.obs.history);
                job.model.check_compatible(&obs, &crate::action_spec())?;
                evaluate(job.model, job.arena, job.sim, job.config)
            })
            .collect()
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression: episode seeds `seed + i` wrapped silently from 2^64 - 1 to 0.
    #[test]
    fn seeds_whose_episode_seeds_overflow_are_refused() {
        let config = |seed| EvalConfig { episodes: 100, score_episodes: 100, seed };
        let largest = u64::MAX - SCORE_SEED_OFFSET - 99;
        config(largest).validate().unwrap();
        let err = config(largest + 1).validate().unwrap_err().to_string();
        assert_eq!(
            err,
            format!(
                "invalid config: seed {} is too large: 100 episodes and 100 score episodes (seeds from seed + \
                 1000000) take seeds past 18446744073709551615; the largest first seed is {largest}",
                largest + 1
            )
        );
        assert!(config(u64::MAX).validate().is_err());
    }
}
