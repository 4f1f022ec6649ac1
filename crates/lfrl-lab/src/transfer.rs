//! The paper's Fig. 8: training from scratch, parameter transfer and a feature extractor in one
//! test arena, over seeds, from one shared model (given, or the last generation of a lifelong
//! loop the caller runs first).

use lfrl_rl::ModelFile;
use lfrl_sim::ArenaSpec;

use crate::approach::Approach;
use crate::batch::run_batch;
use crate::observer::Observer;
use crate::partial::Partial;
use crate::runs::{Run, RunResult, Settings, mean_std};
use crate::{Error, Result};

/// A Fig. 8 experiment to run.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The test arena.
    pub test: ArenaSpec,
    /// The experiment seeds.
    pub seeds: Vec<u64>,
    /// Runs in the test arena.
    pub settings: Settings,
}

impl Plan {
    /// The runs of a whole experiment: one per approach and seed.
    pub fn planned(&self) -> usize {
        Approach::TRANSFER.len() * self.seeds.len()
    }

    /// Run `j` of the experiment as [`run`] orders them, by seed, then approach
    /// ([`Approach::TRANSFER`]): its seed and approach.
    pub fn run_of(&self, j: usize) -> (u64, Approach) {
        let n = Approach::TRANSFER.len();
        (self.seeds[(j / n) % self.seeds.len().max(1)], Approach::TRANSFER[j % n])
    }

    /// The run of `approach` and `seed`; `None` for an approach that starts from the shared
    /// model when there is none (training from scratch needs none).
    pub fn request(&self, seed: u64, approach: Approach, shared: Option<Shared<'_>>) -> Option<Run> {
        let (test, settings) = (&self.test, &self.settings);
        let request = match (approach, shared) {
            (Approach::Scratch, _) => settings.scratch(test, seed),
            (Approach::Params, Some(Shared { model, name })) => settings.transfer_params(test, seed, model, name),
            (Approach::Features, Some(Shared { model, name })) => settings.transfer_features(test, seed, model, name),
            _ => return None,
        };
        Some(Run { approach, seed, robot: 0, request })
    }
}

/// The shared model Fig. 8 transfers.
#[derive(Clone, Copy, Debug)]
pub struct Shared<'a> {
    /// The model: a plain network ([`check_plain`]).
    pub model: &'a ModelFile,
    /// How the runs record where they started: the model's file name.
    pub name: &'a str,
}

/// What Fig. 8's runs measured.
#[derive(Clone, Debug)]
pub struct Transfer {
    /// The whole runs, by seed and approach (runs a stop cut short are dropped).
    pub results: Vec<RunResult>,
    /// The runs a whole experiment has.
    pub planned: usize,
    /// What a stop left out; `None` when every run finished.
    pub partial: Option<Partial>,
}

/// Refuse a shared model that embeds a feature extractor: Fig. 8 transfers a plain network.
pub fn check_plain(model: &ModelFile, name: &str) -> Result<()> {
    if model.extractor.is_some() {
        return Err(Error::Experiment(format!(
            "{name} embeds a feature extractor; transfer a plain network such as a fused shared model"
        )));
    }
    Ok(())
}

/// Train every approach of [`Approach::TRANSFER`] in `plan.test` for every seed from `shared`;
/// no run when there is no shared model (a stopped loop made none, its label `loop_partial`)
/// or once [`Observer::stop_requested`] says so.
pub fn run(
    plan: &Plan,
    shared: Option<Shared<'_>>,
    loop_partial: Option<&Partial>,
    observer: &dyn Observer,
) -> Result<Transfer> {
    if let Some(shared) = shared {
        check_plain(shared.model, shared.name)?;
    }
    let mut runs = Vec::new();
    if shared.is_some() && !observer.stop_requested() {
        runs = (0..plan.planned())
            .filter_map(|j| {
                let (seed, approach) = plan.run_of(j);
                plan.request(seed, approach, shared)
            })
            .collect();
    }
    let planned = plan.planned();
    let mut results = Vec::new();
    if !runs.is_empty() {
        observer.on_batch(&runs);
        results = run_batch(runs, plan.settings.threads, observer)?;
    }
    // A run a stop cut short is dropped: the table holds whole runs only.
    results.retain(|r| !r.stopped);
    let partial = match loop_partial {
        Some(partial) => Some(Partial::of_loop(partial, "no transfer run")),
        None => Partial::of_batch(results.len(), planned, "runs", "an approach"),
    };
    Ok(Transfer { results, planned, partial })
}

impl Transfer {
    /// The runs of `approach`, by seed.
    pub fn runs(&self, approach: Approach) -> Vec<&RunResult> {
        self.results.iter().filter(|r| r.approach == approach).collect()
    }
}

/// Spread between seeds of the return curves: the mean over evaluation points (every 5% of
/// the budget) of the standard deviation across seeds of the mean return of the episodes
/// ending in that window.
pub fn curve_spread(runs: &[&RunResult], budget: u64) -> Option<f64> {
    let windows = 20u64;
    let width = (budget / windows).max(1);
    let mut spreads = Vec::new();
    for w in 0..windows {
        let (lo, hi) = (w * width, (w + 1) * width);
        let means: Vec<f64> = runs
            .iter()
            .filter_map(|r| {
                let v: Vec<f64> =
                    r.curve.iter().filter(|(s, _)| *s > lo && *s <= hi).map(|(_, ret)| f64::from(*ret)).collect();
                mean_std(&v).map(|(m, _)| m)
            })
            .collect();
        if means.len() == runs.len() && means.len() > 1 {
            spreads.push(mean_std(&means)?.1);
        }
    }
    mean_std(&spreads).map(|(m, _)| m)
}
