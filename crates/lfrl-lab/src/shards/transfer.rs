//! Sharded Fig. 8 ([`crate::transfer`]): its runs spread over shards by number, recorded as
//! `results/transfer-<NNNNNN>.json` in the store of their seed, and gathered back.
//!
//! The experiment's work items are, in order: the lifelong loop that makes the shared model
//! (when there is no given model: one seed's, in that seed's store), then the transfer runs
//! numbered as [`crate::transfer::run`] runs them (by seed, then approach). Item `i` goes to
//! shard `i mod N + 1`: the loop to shard 1, transfer run `j` to shard `(j + 1) mod N + 1`
//! (`j mod N + 1` with a given model). A run from scratch needs nothing; parameter transfer
//! and the feature extractor need the shared model, so a shard without the loop waits for
//! its record.

use lfrl_cloud::Key;

use super::records::{put_run, read_run};
use super::{GatheredTests, Shard, TestShard, recorded};
use crate::Approach;
use crate::batch::run_batch;
use crate::observer::Observer;
use crate::transfer::{Plan, Shared};
use crate::{Error, Result};

/// How Fig. 8's work is split: its plan, the stores' base and whether a lifelong loop makes the
/// shared model (the first work item, shard 1's).
#[derive(Clone, Copy, Debug)]
pub struct TransferSplit<'a> {
    /// The transfer runs.
    pub plan: &'a Plan,
    /// The stores' base address (seed n's store is `<base>/seed-<n>`).
    pub base: &'a str,
    /// Whether the experiment runs the lifelong loop (no given shared model).
    pub looped: bool,
}

impl TransferSplit<'_> {
    /// The shard (1-based) of transfer run `j` of `count` shards.
    pub fn shard_of(&self, j: usize, count: usize) -> usize {
        Shard::of(j + usize::from(self.looped), count)
    }

    /// Whether `shard` runs the lifelong loop.
    pub fn runs_loop(&self, shard: Shard) -> bool {
        self.looped && shard.index() == 1
    }

    /// The transfer runs `shard` owns and has not recorded yet, by number.
    pub fn to_do(&self, shard: Shard) -> Result<Vec<u32>> {
        let mut todo = Vec::new();
        for j in (0..self.plan.planned()).filter(|&j| self.shard_of(j, shard.count()) == shard.index()) {
            let index = number(j)?;
            if !recorded(self.base, self.plan.run_of(j).0, &Key::transfer_results(index))? {
                todo.push(index);
            }
        }
        Ok(todo)
    }

    /// Whether transfer run `index` starts from the shared model.
    pub fn needs_shared(&self, index: u32) -> bool {
        self.plan.run_of(index as usize).1 != Approach::Scratch
    }

    /// Run the transfer runs `indices` (from `shared`, which those that
    /// [`TransferSplit::needs_shared`] need), and record each whole one (its model first) in
    /// its seed's store with `settings`.
    pub fn run(
        &self,
        indices: &[u32],
        shared: Option<Shared<'_>>,
        settings: &str,
        observer: &dyn Observer,
    ) -> Result<TestShard> {
        let mut outcome = TestShard::default();
        if indices.is_empty() || observer.stop_requested() {
            return Ok(outcome);
        }
        let mut runs = Vec::new();
        for &index in indices {
            let (seed, approach) = self.plan.run_of(index as usize);
            runs.push(self.plan.request(seed, approach, shared).ok_or_else(|| {
                Error::Experiment(format!("transfer run {index} ({approach}, seed {seed}) needs the shared model"))
            })?);
        }
        observer.on_batch(&runs);
        let results = run_batch(runs, self.plan.settings.threads, observer)?;
        for (&index, result) in indices.iter().zip(results) {
            if result.stopped {
                outcome.stopped += 1;
                continue;
            }
            put_run(self.base, &Key::transfer_results(index), index, &result, settings)?;
            outcome.ran += 1;
        }
        Ok(outcome)
    }

    /// Read every transfer run's record (in the order of [`crate::transfer::run`]) made with
    /// `settings`; with `shard`, only that shard's.
    pub fn gather(&self, settings: &str, shard: Option<Shard>) -> Result<GatheredTests> {
        let (mut results, mut missing) = (Vec::new(), Vec::new());
        for j in 0..self.plan.planned() {
            if shard.is_some_and(|s| self.shard_of(j, s.count()) != s.index()) {
                continue;
            }
            let (seed, index) = (self.plan.run_of(j).0, number(j)?);
            match read_run(self.base, &Key::transfer_results(index), index, seed, settings)? {
                Some(result) => results.push(result),
                None => missing.push((index, seed)),
            }
        }
        Ok(GatheredTests { results, missing })
    }
}

fn number(j: usize) -> Result<u32> {
    u32::try_from(j).map_err(|_| Error::Experiment(format!("transfer run {j} is too many")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runs::Settings;

    #[test]
    fn the_loop_is_shard_1s_first_item_and_runs_go_round_robin() {
        let settings = Settings::new(1000, lfrl_fusion::FusionConfig::default(), Some(1));
        let test = lfrl_sim::ArenaSpec::builtin("test1").unwrap();
        let plan = Plan { test, seeds: vec![1, 2], settings };
        assert_eq!(plan.run_of(4), (2, Approach::Params));
        let looped = TransferSplit { plan: &plan, base: "memory://", looped: true };
        let shards: Vec<usize> = (0..plan.planned()).map(|j| looped.shard_of(j, 2)).collect();
        assert_eq!(shards, [2, 1, 2, 1, 2, 1]);
        assert!(looped.runs_loop(Shard::new(1, 2).unwrap()) && !looped.runs_loop(Shard::new(2, 2).unwrap()));
        let given = TransferSplit { looped: false, ..looped };
        let shards: Vec<usize> = (0..plan.planned()).map(|j| given.shard_of(j, 2)).collect();
        assert_eq!(shards, [1, 2, 1, 2, 1, 2]);
        assert!(!given.runs_loop(Shard::new(1, 2).unwrap()));
        assert!(!looped.needs_shared(0) && looped.needs_shared(1) && looped.needs_shared(5));
    }
}
