//! The paper's Table 1: generic models 1..n (each trained from scratch in one training arena)
//! and the shared model of the lifelong loop over the same arenas, each transferred by
//! parameters into every test arena, against training from scratch there.
//!
//! The experiment is the lifelong loop ([`Plan::lifelong`], run by [`lifelong::run`]) and then
//! the test runs ([`run_tests`]); a caller writes the loop's files in between.
//!
//! ```no_run
//! use lfrl_lab::{Settings, Silent, lifelong, table1};
//! let arena = |name: &str| lfrl_sim::ArenaSpec::builtin(name).unwrap();
//! let settings = Settings::new(2_000, lfrl_fusion::FusionConfig::default(), None);
//! let plan = table1::Plan {
//!     envs: vec![arena("env1"), arena("env2")],
//!     tests: vec![arena("test1")],
//!     seeds: vec![1],
//!     test_settings: settings.clone(),
//!     settings,
//!     store: "runs/t1/store".into(),
//!     models_dir: "runs/t1/models".into(),
//! };
//! let loop_result = lifelong::run(&plan.lifelong(), &Silent)?;
//! let table = table1::run_tests(&plan, &loop_result, &Silent)?;
//! assert_eq!(table.results.len(), 4); // generic1, generic2, shared, scratch in test1
//! # Ok::<(), lfrl_lab::Error>(())
//! ```

use std::path::PathBuf;

use lfrl_sim::ArenaSpec;

use crate::approach::Approach;
use crate::batch::run_batch;
use crate::lifelong::{self, Lifelong};
use crate::observer::Observer;
use crate::partial::Partial;
use crate::runs::{Run, RunResult, Settings, mean};
use crate::{Error, Result};

/// A Table 1 experiment to run.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Training arenas: of the generic models and the lifelong loop (at least one).
    pub envs: Vec<ArenaSpec>,
    /// Test arenas the models are transferred into.
    pub tests: Vec<ArenaSpec>,
    /// The experiment seeds.
    pub seeds: Vec<u64>,
    /// Runs in the training arenas (and the loop's fusions).
    pub settings: Settings,
    /// Runs in the test arenas.
    pub test_settings: Settings,
    /// The lifelong loop's stores' base address ([`lifelong::Plan::store`]).
    pub store: String,
    /// Where the loop saves a copy of every model.
    pub models_dir: PathBuf,
}

impl Plan {
    /// The lifelong loop that makes the generic models and the shared one: one robot per
    /// generation.
    pub fn lifelong(&self) -> lifelong::Plan {
        lifelong::Plan {
            envs: self.envs.clone(),
            seeds: self.seeds.clone(),
            robots: 1,
            settings: self.settings.clone(),
            store: self.store.clone(),
            models_dir: self.models_dir.clone(),
        }
    }

    /// The table's models, in the order of its rows: `generic1..generic<n>`, `shared`, `scratch`.
    pub fn models(&self) -> Vec<Approach> {
        Approach::table1(self.envs.len())
    }

    /// Training runs of the lifelong loop (the generic run of env1 is LFRL's too).
    pub fn lifelong_runs(&self) -> usize {
        (self.envs.len() * 2 * self.seeds.len()).saturating_sub(self.seeds.len())
    }

    /// Test runs of a whole experiment: every model in every test arena for every seed.
    pub fn test_runs(&self) -> usize {
        self.tests.len() * self.seeds.len() * (self.envs.len() + 2)
    }

    /// Training runs per seed, for bounding the seeds.
    pub fn runs_per_seed(n_envs: usize, n_tests: usize) -> usize {
        (n_envs * 2).saturating_sub(1) + n_tests * (n_envs + 2)
    }
}

/// What the test runs of Table 1 measured.
#[derive(Clone, Debug)]
pub struct Table1 {
    /// The whole test runs, by test arena, seed and model (runs a stop cut short are dropped).
    pub results: Vec<RunResult>,
    /// The test runs a whole experiment has.
    pub planned: usize,
    /// What a stop left out; `None` when the loop and every test run finished.
    pub partial: Option<Partial>,
}

/// Transfer every generic model of `lifelong` (the loop of [`Plan::lifelong`]) and each seed's
/// last generation into every test arena, beside a run from scratch; none once
/// [`Observer::stop_requested`] says so. Before the batch starts, [`Observer::on_batch`].
pub fn run_tests(plan: &Plan, lifelong: &Lifelong, observer: &dyn Observer) -> Result<Table1> {
    let loop_partial = lifelong.partial(&plan.envs);
    let settings = &plan.test_settings;
    let mut runs = Vec::new();
    if !observer.stop_requested() {
        runs = test_runs(plan, lifelong)?;
    }
    let planned = plan.test_runs();
    let mut results = Vec::new();
    if !runs.is_empty() {
        observer.on_batch(&runs);
        results = run_batch(runs, settings.threads, observer)?;
    }
    // A run a stop cut short is dropped: the table holds whole runs only.
    results.retain(|r| !r.stopped);
    let partial = match &loop_partial {
        Some(partial) => Some(Partial::of_loop(partial, "no test run")),
        None => Partial::of_batch(results.len(), planned, "test runs", "a cell"),
    };
    Ok(Table1 { results, planned, partial })
}

/// Every test run of `plan` from the models of `lifelong`, in the order [`run_tests`] runs them
/// (and a sharded experiment numbers them): by test arena, seed, then model
/// (`generic1..generic<n>`, `shared`, `scratch`).
pub fn test_runs(plan: &Plan, lifelong: &Lifelong) -> Result<Vec<Run>> {
    let settings = &plan.test_settings;
    let mut runs = Vec::new();
    for test in &plan.tests {
        for &seed in &plan.seeds {
            for (k, env) in plan.envs.iter().enumerate() {
                let generic =
                    lifelong.generic.iter().find(|r| r.seed == seed && r.arena == env.name).ok_or_else(|| {
                        Error::Experiment(format!("the lifelong loop has no generic run of {} (seed {seed})", env.name))
                    })?;
                let name = format!("generic-{}-s{seed}.st", env.name);
                let request = settings.transfer_params(test, seed, &generic.outcome.model, &name);
                runs.push(Run { approach: Approach::GenericModel(k + 1), seed, robot: 0, request });
            }
            let shared = lifelong
                .chains
                .iter()
                .find(|chain| chain.seed == seed)
                .and_then(|chain| chain.generations.last())
                .ok_or_else(|| Error::Experiment(format!("the lifelong loop has no generation of seed {seed}")))?;
            let name = shared
                .saved
                .file_name()
                .map_or_else(|| shared.saved.display().to_string(), |n| n.to_string_lossy().into_owned());
            let request = settings.transfer_params(test, seed, &shared.published.model, &name);
            runs.push(Run { approach: Approach::Shared, seed, robot: 0, request });
            runs.push(Run { approach: Approach::Scratch, seed, robot: 0, request: settings.scratch(test, seed) });
        }
    }
    Ok(runs)
}

impl Table1 {
    /// The runs of `model` in the test arena `test`, by seed.
    pub fn runs(&self, model: Approach, test: &str) -> Vec<&RunResult> {
        self.results.iter().filter(|r| r.approach == model && r.arena == test).collect()
    }

    /// Each run's steps to the requirement of `model` in `test` (`None`: not met).
    pub fn steps(&self, model: Approach, test: &str) -> Vec<Option<u64>> {
        self.runs(model, test).iter().map(|r| r.steps_to_requirement()).collect()
    }

    /// The transferred models (all of `models` but scratch) ranked in `test` by mean steps to
    /// the requirement (a run that did not meet it counted as its budget), lower first; a model
    /// without runs is left out.
    pub fn ranking(&self, models: &[Approach], test: &str) -> Vec<(f64, Approach)> {
        let mut ranked: Vec<(f64, Approach)> = models
            .iter()
            .filter(|m| **m != Approach::Scratch)
            .filter_map(|&m| Some((self.mean_steps(m, test)?, m)))
            .collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
        ranked
    }

    /// The mean steps to the requirement of `model` in `test`, a run that did not meet it counted
    /// as its budget; `None` without runs.
    pub fn mean_steps(&self, model: Approach, test: &str) -> Option<f64> {
        mean(self.runs(model, test).iter().map(|r| r.steps_or_budget() as f64))
    }
}

/// The ranks `who` shares in `ranked` (sorted by mean, lower first): `(first, last)`, equal
/// when no other has its mean; `None` when absent.
pub fn rank_of(ranked: &[(f64, Approach)], who: Approach) -> Option<(usize, usize)> {
    let &(mean, _) = ranked.iter().find(|(_, m)| *m == who)?;
    let first = 1 + ranked.iter().filter(|(s, _)| *s < mean).count();
    let last = ranked.iter().filter(|(s, _)| *s <= mean).count();
    Some((first, last))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_means_share_a_rank() {
        use Approach::{GenericModel as G, Scratch, Shared};
        let tied = [(20_000.0, G(1)), (20_000.0, G(2)), (20_000.0, Shared)];
        assert_eq!(rank_of(&tied, Shared), Some((1, 3)));
        let mixed = [(10_000.0, G(3)), (21_500.0, Shared), (21_500.0, G(1)), (30_000.0, G(2))];
        assert_eq!(rank_of(&mixed, Shared), Some((2, 3)));
        let alone = [(10_000.0, Shared), (12_000.0, G(1))];
        assert_eq!(rank_of(&alone, Shared), Some((1, 1)));
        assert_eq!(rank_of(&alone, Scratch), None);
    }
}
