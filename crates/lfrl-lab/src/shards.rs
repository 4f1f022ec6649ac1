//! Sharded experiments: one experiment split over processes (a Slurm job array, a Kubernetes
//! Indexed Job) that share one store, and gathered from it.
//!
//! A [`Shard`] `K/N` (1-based) runs the seeds at positions `K-1, K-1+N, ..` of the plan's seeds
//! ([`Shard::owns`]: seed position `i` belongs to shard `i mod N + 1`), writes each seed's
//! lifelong loop as a record (`results/lifelong.json`, [`lfrl_cloud::Key::loop_results`]) in
//! that seed's store, and the models that are no private (generic runs) as `results/<sha256>.st`.
//! Table 1's test runs are numbered in the order a single process runs them
//! ([`crate::table1::test_runs`]) and test run `j` belongs to shard `j mod N + 1`; its record is
//! `results/test-<j>.json` in the store of its seed. A shard whose test runs need a loop of
//! another shard's seed waits for its record ([`wait_for_loops`]). Fig. 8's split is
//! [`TransferSplit`]'s.
//!
//! Every record is written create-only and last (after the models it names), so a record
//! present means its work is whole; a shard run again finds its records and runs nothing
//! ([`seed_state`], [`test_done`]): it changes no object. Each record carries the experiment's
//! settings ([`fingerprint`]), and one made with other settings is refused by name.
//! [`gather_loops`] and [`gather_tests`] rebuild what a single process computes, in its order,
//! and name what is missing.

use std::time::{Duration, Instant};

use lfrl_cloud::{Key, Store};
use lfrl_sim::ArenaSpec;
use serde::Serialize;

use crate::lifelong::{self, seed_store_url};
use crate::runs::Settings;
use crate::{Error, Result};

pub use self::records::{
    GatheredLoops, GatheredTests, RECORD_FORMAT, RECORD_VERSION, TestShard, gather_loops, gather_tests, put_loops,
    run_test_shard, test_run_seed, test_runs_to_do,
};
pub use self::transfer::TransferSplit;

mod records;
mod transfer;

/// One shard of a sharded experiment: `index` of `count`, 1-based.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    index: usize,
    count: usize,
}

impl Shard {
    /// Shard `index` of `count` (1 <= `index` <= `count`); the error says which rule it breaks.
    pub fn new(index: usize, count: usize) -> std::result::Result<Shard, String> {
        if count == 0 {
            return Err("the shard count must be at least 1".to_string());
        }
        if index == 0 || index > count {
            return Err(format!("shard {index} of {count} is not one of 1..={count}"));
        }
        Ok(Shard { index, count })
    }

    /// The 1-based index.
    pub fn index(&self) -> usize {
        self.index
    }

    /// How many shards there are.
    pub fn count(&self) -> usize {
        self.count
    }

    /// The shard (1-based) of item `position` (0-based) of `count` shards: `position mod count + 1`.
    pub fn of(position: usize, count: usize) -> usize {
        position % count.max(1) + 1
    }

    /// Whether item `position` (a seed's position in the plan, a test run's number) is this
    /// shard's.
    pub fn owns(&self, position: usize) -> bool {
        Shard::of(position, self.count) == self.index
    }

    /// This shard's items of `items`, in their order.
    pub fn pick<T: Clone>(&self, items: &[T]) -> Vec<T> {
        items.iter().enumerate().filter(|(i, _)| self.owns(*i)).map(|(_, item)| item.clone()).collect()
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The settings a record of an experiment is made with, as canonical JSON: the arenas, the
/// robots, every setting but the thread count (results do not depend on it) and `extra` (what
/// else the experiment fixes, e.g. its retention episodes or its test arenas). Two shards, or a
/// shard and `--collect`, must agree on it.
pub fn fingerprint(envs: &[ArenaSpec], robots: usize, settings: &[&Settings], extra: &impl Serialize) -> String {
    let settings: Vec<Settings> = settings.iter().map(|s| Settings { threads: 0, ..(*s).clone() }).collect();
    let value = serde_json::json!({ "envs": envs, "robots": robots, "settings": settings, "extra": extra });
    value.to_string()
}

/// What a seed's store holds for a shard about to run the seed's lifelong loop.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SeedState {
    /// Nothing: the loop is to run.
    Fresh,
    /// The loop's record: it ran, and runs not again.
    Done,
    /// Models or a claim but no record: another copy runs the loop now, or an earlier attempt
    /// stopped part-way. The message says what to do.
    Started(String),
}

/// The state of the store at `url` (a seed's store) for a shard.
pub fn seed_state(url: &str) -> Result<SeedState> {
    let store = match Store::open(url) {
        Ok(store) => store,
        Err(lfrl_cloud::Error::NoStore { .. }) => return Ok(SeedState::Fresh),
        Err(other) => return Err(other.into()),
    };
    if has(&store, &Key::loop_results())? {
        return Ok(SeedState::Done);
    }
    Ok(match lifelong::refuse_used(&store) {
        Ok(()) => SeedState::Fresh,
        Err(error) => SeedState::Started(format!(
            "{error}, but no {}: the loop has not recorded its end; unless another process runs it now, an earlier \
             run of its shard stopped part-way: remove that store to run the seed again",
            Key::loop_results()
        )),
    })
}

/// Whether `store` holds an object under `key`.
pub(crate) fn has(store: &Store, key: &Key) -> Result<bool> {
    match store.get(key, 0) {
        Ok(_) | Err(lfrl_cloud::Error::TooLarge { .. }) => Ok(true),
        Err(lfrl_cloud::Error::NotFound { .. }) => Ok(false),
        Err(other) => Err(other.into()),
    }
}

/// Whether the store of `seed` under `base` holds its loop's record (an absent store does not).
pub fn loop_done(base: &str, seed: u64) -> Result<bool> {
    match Store::open(&seed_store_url(base, seed)) {
        Ok(store) => has(&store, &Key::loop_results()),
        Err(lfrl_cloud::Error::NoStore { .. }) => Ok(false),
        Err(other) => Err(other.into()),
    }
}

/// Whether test run `index`, of seed `seed`, has its record in the seed's store under `base`.
pub fn test_done(base: &str, seed: u64, index: u32) -> Result<bool> {
    match Store::open(&seed_store_url(base, seed)) {
        Ok(store) => has(&store, &Key::test_results(index)),
        Err(lfrl_cloud::Error::NoStore { .. }) => Ok(false),
        Err(other) => Err(other.into()),
    }
}

/// Whether the store of `seed` under `base` holds an object under `key` (an absent store does not).
pub fn recorded(base: &str, seed: u64, key: &Key) -> Result<bool> {
    match Store::open(&seed_store_url(base, seed)) {
        Ok(store) => has(&store, key),
        Err(lfrl_cloud::Error::NoStore { .. }) => Ok(false),
        Err(other) => Err(other.into()),
    }
}

/// How often [`wait_for_loops`] looks at the stores.
pub const POLL_INTERVAL: Duration = Duration::from_secs(5);

/// Wait until every seed of `seeds` has its loop's record in its store under `base`, looking
/// every [`POLL_INTERVAL`] (or sooner when `timeout` is shorter); `on_wait` is told once which
/// seeds are waited for. Fails after `timeout`, naming the seeds and the record, or when `stop`
/// says so.
pub fn wait_for_loops(
    base: &str,
    seeds: &[u64],
    timeout: Duration,
    on_wait: &dyn Fn(&[u64]),
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let started = Instant::now();
    let mut told = false;
    loop {
        let mut missing = Vec::new();
        for &seed in seeds {
            if !loop_done(base, seed)? {
                missing.push(seed);
            }
        }
        if missing.is_empty() {
            return Ok(());
        }
        if !told {
            on_wait(&missing);
            told = true;
        }
        let waited = started.elapsed();
        if waited >= timeout || stop() {
            let stores: Vec<String> = missing.iter().map(|&s| seed_store_url(base, s)).collect();
            return Err(Error::Experiment(format!(
                "waited {} s for the lifelong loop of {} ({} in {}), which another shard runs: did it run, and with \
                 these flags?",
                waited.as_secs(),
                seeds_text(&missing),
                Key::loop_results(),
                stores.join(", ")
            )));
        }
        std::thread::sleep(POLL_INTERVAL.min(timeout.saturating_sub(waited)).max(Duration::from_millis(50)));
    }
}

/// `seed 2` or `seeds 2, 5`.
pub fn seeds_text(seeds: &[u64]) -> String {
    let list: Vec<String> = seeds.iter().map(u64::to_string).collect();
    format!("{} {}", if seeds.len() == 1 { "seed" } else { "seeds" }, list.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_and_test_runs_go_round_robin() {
        let shards: Vec<Shard> = (1..=3).map(|k| Shard::new(k, 3).unwrap()).collect();
        let seeds = [1u64, 2, 3, 4, 5, 6, 7];
        assert_eq!(shards[0].pick(&seeds), [1, 4, 7]);
        assert_eq!(shards[1].pick(&seeds), [2, 5]);
        assert_eq!(shards[2].pick(&seeds), [3, 6]);
        assert_eq!(Shard::of(4, 3), 2);
        assert_eq!(shards[1].to_string(), "2/3");
        assert_eq!(Shard::new(0, 3).unwrap_err(), "shard 0 of 3 is not one of 1..=3");
        assert_eq!(Shard::new(4, 3).unwrap_err(), "shard 4 of 3 is not one of 1..=3");
        assert!(Shard::new(1, 0).is_err());
        assert_eq!(Shard::new(1, 1).unwrap().pick(&seeds), seeds);
    }

    #[test]
    fn a_fingerprint_ignores_threads_only() {
        let envs = vec![ArenaSpec::builtin("env1").unwrap()];
        let one = Settings::new(1000, lfrl_fusion::FusionConfig::default(), Some(1));
        let two = Settings { threads: 2, ..one.clone() };
        assert_eq!(fingerprint(&envs, 1, &[&one], &0), fingerprint(&envs, 1, &[&two], &0));
        let longer = Settings::new(2000, lfrl_fusion::FusionConfig::default(), Some(1));
        assert_ne!(fingerprint(&envs, 1, &[&one], &0), fingerprint(&envs, 1, &[&longer], &0));
        assert_ne!(fingerprint(&envs, 1, &[&one], &0), fingerprint(&envs, 2, &[&one], &0));
    }

    #[test]
    fn a_missing_loop_is_waited_for_and_named() {
        let dir = tempfile::tempdir().unwrap();
        let base = dir.path().join("store").display().to_string();
        let told = std::cell::RefCell::new(Vec::<u64>::new());
        let err =
            wait_for_loops(&base, &[1, 2], Duration::from_millis(100), &|s| told.borrow_mut().extend(s), &|| false)
                .unwrap_err()
                .to_string();
        assert_eq!(*told.borrow(), [1, 2]);
        assert!(err.contains("for the lifelong loop of seeds 1, 2 (results/lifelong.json in"), "{err}");
        assert!(matches!(seed_state(&seed_store_url(&base, 1)).unwrap(), SeedState::Fresh));
    }
}
