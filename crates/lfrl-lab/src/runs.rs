//! Training runs of an experiment: the settings every run shares, a run, and what a finished
//! run measured ([`run_batch`](crate::run_batch) trains them).

use lfrl_cloud::AdmissionConfig;
use lfrl_fusion::FusionConfig;
use lfrl_rl::{DqnConfig, ModelFile, Start, TrainOutcome, TrainRequest};
use lfrl_sim::{ArenaSpec, DT, SimConfig};
use serde::Serialize;

use crate::approach::Approach;
use crate::recipe::Recipe;

/// The experiments' settings shared by every run.
#[derive(Clone, Debug, Serialize)]
pub struct Settings {
    /// The recipe the transfer runs and fusions follow ([`Recipe`]).
    pub recipe: Recipe,
    /// DQN of runs from scratch (the defaults with the budget applied).
    pub dqn: DqnConfig,
    /// DQN of parameter-transfer runs: the same with the recipe's exploration and
    /// `[dqn.transfer]` ([`Recipe::transfer_dqn`]).
    pub dqn_transfer: DqnConfig,
    /// The simulator of every run.
    pub sim: SimConfig,
    /// Algorithm 2's settings of every fusion (each run's seed is added to its `seed`).
    pub fusion: FusionConfig,
    /// Worker threads (at least 1); results do not depend on it.
    pub threads: usize,
    /// The evolvers' admission by simulation ([`AdmissionConfig`]; the default's).
    pub admission: AdmissionConfig,
}

impl Settings {
    /// [`Settings::with_recipe`] of the paper's recipe.
    pub fn new(steps: u64, fusion: FusionConfig, threads: Option<usize>) -> Settings {
        Settings::with_recipe(Recipe::Paper, steps, fusion, threads)
    }

    /// Runs of `steps` environment steps with the recipe's n-step targets
    /// ([`Recipe::n_step`]), transfers as `recipe` does them, fusions with
    /// `fusion`, on `threads` threads (all cores when `None`). When fusion samples visited
    /// states ([`Recipe::keeps_states`]), every run keeps
    /// [`DEFAULT_KEEP_STATES`](lfrl_rl::DEFAULT_KEEP_STATES) of them.
    pub fn with_recipe(recipe: Recipe, steps: u64, fusion: FusionConfig, threads: Option<usize>) -> Settings {
        let keep_states = if recipe.keeps_states(&fusion) { lfrl_rl::DEFAULT_KEEP_STATES } else { 0 };
        let dqn = DqnConfig { total_timesteps: steps, keep_states, n_step: recipe.n_step(), ..DqnConfig::default() };
        let dqn_transfer = recipe.transfer_dqn(&dqn);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        Settings {
            recipe,
            dqn,
            dqn_transfer,
            sim: SimConfig::default(),
            fusion,
            threads: threads.unwrap_or(cores).max(1),
            admission: AdmissionConfig::default(),
        }
    }

    /// These settings with `n_step`-step TD targets in every run ([`DqnConfig::n_step`]).
    pub fn with_n_step(mut self, n_step: usize) -> Settings {
        self.dqn.n_step = n_step;
        self.dqn_transfer.n_step = n_step;
        self
    }

    /// A run from scratch.
    pub fn scratch(&self, arena: &ArenaSpec, seed: u64) -> TrainRequest {
        TrainRequest::new(arena.clone(), self.sim.clone(), self.dqn.clone(), seed)
    }

    /// A parameter-transfer run from `model`, recorded as started from `name`.
    pub fn transfer_params(&self, arena: &ArenaSpec, seed: u64, model: &ModelFile, name: &str) -> TrainRequest {
        TrainRequest {
            dqn: DqnConfig { hidden: model.params.hidden().to_vec(), ..self.dqn_transfer.clone() },
            start: Start::Params { model: Box::new(model.clone()), name: name.to_string() },
            ..self.scratch(arena, seed)
        }
    }

    /// A feature-extractor run on top of `model` (a plain network), recorded as `name`.
    pub fn transfer_features(&self, arena: &ArenaSpec, seed: u64, model: &ModelFile, name: &str) -> TrainRequest {
        TrainRequest {
            start: Start::Features { extractor: model.params.clone(), name: name.to_string() },
            ..self.scratch(arena, seed)
        }
    }
}

/// One training run of an experiment and what identifies it in tables.
#[derive(Clone, Debug)]
pub struct Run {
    /// What the run stands for in the tables and pictures.
    pub approach: Approach,
    /// Experiment seed (the run's own seed adds the robot offset).
    pub seed: u64,
    /// 0-based robot index (multi-robot lifelong runs).
    pub robot: usize,
    /// What to train.
    pub request: TrainRequest,
}

impl Run {
    /// `lfrl in env2 (seed 1, robot 0)`.
    pub fn name(&self) -> String {
        format!("{} in {} (seed {}, robot {})", self.approach, self.request.arena.name, self.seed, self.robot)
    }
}

/// A finished run.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// As in its [`Run`].
    pub approach: Approach,
    /// The arena's name.
    pub arena: String,
    /// Experiment seed.
    pub seed: u64,
    /// 0-based robot index.
    pub robot: usize,
    /// Its budget of environment steps.
    pub budget: u64,
    /// What training returned, with the model.
    pub outcome: TrainOutcome,
    /// `(global_step, episodic_return)` of every episode.
    pub curve: Vec<(u64, f32)>,
    /// A stop request ([`Observer::stop_requested`](crate::Observer::stop_requested)) ended the run before its budget: its
    /// outcome covers the `outcome.env_steps` steps taken.
    pub stopped: bool,
}

impl RunResult {
    /// `lfrl in env2 (seed 1, robot 0)`, as its [`Run::name`].
    pub fn name(&self) -> String {
        format!("{} in {} (seed {}, robot {})", self.approach, self.arena, self.seed, self.robot)
    }

    /// Environment steps to 5 consecutive episodes at or above the requirement.
    pub fn steps_to_requirement(&self) -> Option<u64> {
        self.outcome.requirement_step
    }

    /// Simulated seconds to the requirement (steps x 0.2 s).
    pub fn sim_s_to_requirement(&self) -> Option<f64> {
        self.outcome.requirement_step.map(|s| s as f64 * f64::from(DT))
    }

    /// Mean return over every training episode (the paper's "average score").
    pub fn mean_return(&self) -> Option<f64> {
        mean(self.outcome.returns.iter().map(|&r| f64::from(r)))
    }

    /// Mean return of the last five training episodes.
    pub fn last5_return(&self) -> Option<f64> {
        let r = &self.outcome.returns;
        mean(r[r.len().saturating_sub(5)..].iter().map(|&r| f64::from(r)))
    }

    /// Steps to requirement, or the budget when not met (for ranking; a censored value).
    pub fn steps_or_budget(&self) -> u64 {
        self.outcome.requirement_step.unwrap_or(self.budget)
    }
}

/// The mean of `values`, `None` for none.
pub fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Mean and sample standard deviation (0 for one value), or `None` for none.
pub fn mean_std(values: &[f64]) -> Option<(f64, f64)> {
    let m = mean(values.iter().copied())?;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (values.len() - 1) as f64
    } else {
        0.0
    };
    Some((m, var.sqrt()))
}
