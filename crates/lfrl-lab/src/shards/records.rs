//! The records a shard writes into the seeds' stores, and their gathering back into what one
//! process computes.
//!
//! Floats are written so that they read back bit for bit: the `f32` returns widened to `f64`
//! (exact), every `f64` as its shortest round-trip text (serde_json's `float_roundtrip`).

use std::path::Path;

use lfrl_cloud::{Key, Published, PutOutcome, Store};
use lfrl_fusion::FusionReport;
use lfrl_rl::{EvalReport, MAX_MODEL_FILE_BYTES, ModelFile, TrainOutcome};
use serde::{Deserialize, Serialize};

use super::{Shard, has};
use crate::approach::Approach;
use crate::batch::run_batch;
use crate::lifelong::{Chain, Generation, Lifelong, Plan, seed_store_url};
use crate::observer::Observer;
use crate::retention::{Retention, RetentionRow};
use crate::runs::RunResult;
use crate::table1;
use crate::{Error, Result};

/// `format` of every record.
pub const RECORD_FORMAT: &str = "lfrl-shard-results";
/// `version` of the records this build writes and reads.
pub const RECORD_VERSION: u32 = 1;
/// The largest record read.
const MAX_RECORD_BYTES: u64 = 512 << 20;

/// A finished run, its model named by the hash of its tensor data.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunRecord {
    approach: Approach,
    arena: String,
    /// The round of the lifelong loop (0-based); 0 for a test run.
    round: usize,
    seed: u64,
    robot: usize,
    budget: u64,
    model: String,
    episodes: u64,
    env_steps: u64,
    requirement_step: Option<u64>,
    requirement_wall_s: Option<f64>,
    wall_s: f64,
    returns: Vec<f64>,
    curve: Vec<(u64, f64)>,
    stopped: bool,
}

impl RunRecord {
    fn of(run: &RunResult, round: usize) -> RunRecord {
        let o = &run.outcome;
        RunRecord {
            approach: run.approach,
            arena: run.arena.clone(),
            round,
            seed: run.seed,
            robot: run.robot,
            budget: run.budget,
            model: o.model.tensor_sha256(),
            episodes: o.episodes,
            env_steps: o.env_steps,
            requirement_step: o.requirement_step,
            requirement_wall_s: o.requirement_wall_s,
            wall_s: o.wall_s,
            returns: o.returns.iter().map(|&r| f64::from(r)).collect(),
            curve: run.curve.iter().map(|&(step, r)| (step, f64::from(r))).collect(),
            stopped: run.stopped,
        }
    }

    /// The run back, with `model`.
    fn result(self, model: ModelFile) -> RunResult {
        RunResult {
            approach: self.approach,
            arena: self.arena,
            seed: self.seed,
            robot: self.robot,
            budget: self.budget,
            outcome: TrainOutcome {
                model,
                episodes: self.episodes,
                env_steps: self.env_steps,
                requirement_step: self.requirement_step,
                requirement_wall_s: self.requirement_wall_s,
                wall_s: self.wall_s,
                returns: self.returns.iter().map(|&r| r as f32).collect(),
                stopped: self.stopped,
            },
            curve: self.curve.iter().map(|&(step, r)| (step, r as f32)).collect(),
            stopped: self.stopped,
        }
    }
}

/// A published generation; its model is `shared/<NNNNNN>.st` of the seed's store.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GenerationRecord {
    generation: u32,
    sha256: String,
    fused: Vec<String>,
    previous: Option<u32>,
    report: FusionReport,
    stopped_at_epoch: Option<usize>,
}

/// A row of the retention evaluation.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RetentionRecord {
    generation: u32,
    model: String,
    report: EvalReport,
}

/// `results/lifelong.json`: one seed's lifelong loop.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LoopRecord {
    format: String,
    version: u32,
    /// The experiment's settings ([`super::fingerprint`]).
    settings: String,
    seed: u64,
    /// Generic runs, then LFRL runs, each by round (and robot).
    generic: Vec<RunRecord>,
    lfrl: Vec<RunRecord>,
    generations: Vec<GenerationRecord>,
    /// The retention evaluation's rows of the seed, and its share of the evaluation's seconds.
    retention: Option<(Vec<RetentionRecord>, f64)>,
}

/// `results/test-<NNNNNN>.json`: one test run.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TestRecord {
    format: String,
    version: u32,
    settings: String,
    index: u32,
    run: RunRecord,
}

/// Write `bytes` under `key` create-only; `false` when an object was there already (the first
/// one is kept).
fn put(store: &Store, key: &Key, bytes: Vec<u8>) -> Result<bool> {
    Ok(store.put_create(key, bytes)? == PutOutcome::Created)
}

/// Keep `model` as `results/<sha256>.st` (nothing when it is there).
fn put_model(store: &Store, model: &ModelFile) -> Result<()> {
    let bytes = model.to_bytes().map_err(|e| Error::Experiment(format!("cannot encode a model: {e}")))?;
    put(store, &Key::results_model(&model.tensor_sha256())?, bytes)?;
    Ok(())
}

/// The model of hash `sha256` in `store`: `results/<sha256>.st`, else the private.
fn get_model(store: &Store, sha256: &str) -> Result<ModelFile> {
    let key = Key::results_model(sha256)?;
    if has(store, &key)? {
        let bytes = store.get(&key, MAX_MODEL_FILE_BYTES)?;
        return ModelFile::from_bytes(&bytes)
            .map_err(|e| Error::Experiment(format!("store {}: {key} is no model file: {e}", store.url())));
    }
    Ok(store.get_private(sha256)?.0)
}

/// Write the record of every seed of `result` (the outcome of `plan`, whole: a caller does not
/// record a loop a stop cut short) into its store, after the generic models; with each seed's
/// rows of `retention`. Returns the seeds whose record was there already (kept as it was).
pub fn put_loops(plan: &Plan, result: &Lifelong, retention: Option<&Retention>, settings: &str) -> Result<Vec<u64>> {
    let mut kept = Vec::new();
    let shares = result.chains.len().max(1) as f64;
    for chain in &result.chains {
        let seed = chain.seed;
        let generic: Vec<&RunResult> = result.generic.iter().filter(|r| r.seed == seed).collect();
        for run in &generic {
            put_model(&chain.store, &run.outcome.model)?;
        }
        let lfrl: Vec<&RunResult> = result.lfrl.iter().filter(|r| r.seed == seed).collect();
        let record = LoopRecord {
            format: RECORD_FORMAT.to_string(),
            version: RECORD_VERSION,
            settings: settings.to_string(),
            seed,
            generic: generic.iter().enumerate().map(|(round, r)| RunRecord::of(r, round)).collect(),
            lfrl: lfrl.iter().enumerate().map(|(i, r)| RunRecord::of(r, i / plan.robots.max(1))).collect(),
            generations: chain
                .generations
                .iter()
                .map(|g| GenerationRecord {
                    generation: g.published.generation,
                    sha256: g.published.sha256.clone(),
                    fused: g.published.fused.clone(),
                    previous: g.published.previous,
                    report: g.published.report.clone(),
                    stopped_at_epoch: g.stopped_at_epoch,
                })
                .collect(),
            retention: retention.map(|r| {
                let rows = r.rows.iter().filter(|row| row.seed == seed);
                let rows = rows
                    .map(|row| RetentionRecord {
                        generation: row.generation,
                        model: row.model.clone(),
                        report: row.report.clone(),
                    })
                    .collect();
                (rows, r.seconds / shares)
            }),
        };
        let bytes = serde_json::to_vec(&record).map_err(|e| Error::Experiment(format!("cannot encode: {e}")))?;
        if !put(&chain.store, &Key::loop_results(), bytes)? {
            kept.push(seed);
        }
    }
    Ok(kept)
}

/// What [`gather_loops`] found in the stores.
#[derive(Debug)]
pub struct GatheredLoops {
    /// The loops of the seeds found, merged as one process runs them.
    pub lifelong: Lifelong,
    /// Their retention rows, by seed, and the seconds of their evaluations; `None` when no
    /// record has them.
    pub retention: Option<(Vec<RetentionRow>, f64)>,
    /// The seeds of the plan whose record is not there.
    pub missing: Vec<u64>,
}

/// Read every seed's loop record of `plan` from its store, check it was made with `settings`,
/// and rebuild the loops as one process computes them, in its order; a copy of every model is
/// saved in `plan.models_dir` under the names [`crate::lifelong::run`] gives them.
pub fn gather_loops(plan: &Plan, settings: &str) -> Result<GatheredLoops> {
    std::fs::create_dir_all(&plan.models_dir)
        .map_err(|e| Error::Experiment(format!("cannot create folder {}: {e}", plan.models_dir.display())))?;
    // (round, seed position, robot) orders the runs as the loop does.
    let mut generic: Vec<((usize, usize, usize), RunResult)> = Vec::new();
    let mut lfrl: Vec<((usize, usize, usize), RunResult)> = Vec::new();
    let mut chains = Vec::new();
    let mut retention: Option<(Vec<RetentionRow>, f64)> = None;
    let mut missing = Vec::new();
    for (position, &seed) in plan.seeds.iter().enumerate() {
        let Some((store, record)) = read_loop(&seed_store_url(&plan.store, seed), settings, seed)? else {
            missing.push(seed);
            continue;
        };
        for r in record.generic {
            let model = get_model(&store, &r.model)?;
            save(&model, &plan.models_dir.join(format!("generic-{}-s{seed}.st", r.arena)))?;
            generic.push(((r.round, position, r.robot), r.result(model)));
        }
        for r in record.lfrl {
            let model = get_model(&store, &r.model)?;
            save(&model, &plan.models_dir.join(format!("private-{}-s{seed}-r{}.st", r.arena, r.robot)))?;
            lfrl.push(((r.round, position, r.robot), r.result(model)));
        }
        let mut generations = Vec::new();
        for g in record.generations {
            let (model, _) = store.get_generation(g.generation)?;
            let saved = plan.models_dir.join(format!("shared-{}G-s{seed}.st", g.generation));
            save(&model, &saved)?;
            let published = Published {
                generation: g.generation,
                key: Key::shared(g.generation)?,
                sha256: g.sha256,
                fused: g.fused,
                previous: g.previous,
                report: g.report,
                model,
                created: false,
                retried: false,
            };
            generations.push(Generation { published, saved, stopped_at_epoch: g.stopped_at_epoch });
        }
        if let Some((rows, seconds)) = record.retention {
            let all = retention.get_or_insert_with(|| (Vec::new(), 0.0));
            all.0.extend(rows.into_iter().map(|r| RetentionRow {
                generation: r.generation,
                seed,
                model: r.model,
                report: r.report,
            }));
            all.1 += seconds;
        }
        chains.push(Chain {
            seed,
            store,
            generations,
            admission: Vec::new(),
            gates: Vec::new(),
            intruders: Vec::new(),
        });
    }
    generic.sort_by_key(|(key, _)| *key);
    lfrl.sort_by_key(|(key, _)| *key);
    let lifelong = Lifelong {
        generic: generic.into_iter().map(|(_, r)| r).collect(),
        lfrl: lfrl.into_iter().map(|(_, r)| r).collect(),
        chains,
        stopped: None,
    };
    Ok(GatheredLoops { lifelong, retention, missing })
}

/// Seed `seed`'s store at `url` and its loop record; `None` when either is not there.
fn read_loop(url: &str, settings: &str, seed: u64) -> Result<Option<(Store, LoopRecord)>> {
    let store = match Store::open(url) {
        Ok(store) => store,
        Err(lfrl_cloud::Error::NoStore { .. }) => return Ok(None),
        Err(other) => return Err(other.into()),
    };
    let bytes = match store.get(&Key::loop_results(), MAX_RECORD_BYTES) {
        Ok(bytes) => bytes,
        Err(lfrl_cloud::Error::NotFound { .. }) => return Ok(None),
        Err(other) => return Err(other.into()),
    };
    let record: LoopRecord = decode(&store, &Key::loop_results(), &bytes)?;
    check(&store, &Key::loop_results(), &record.format, record.version, &record.settings, settings)?;
    if record.seed != seed {
        return Err(Error::Experiment(format!(
            "store {}: {} is seed {}'s, not seed {seed}'s",
            store.url(),
            Key::loop_results(),
            record.seed
        )));
    }
    Ok(Some((store, record)))
}

fn decode<T: for<'de> Deserialize<'de>>(store: &Store, key: &Key, bytes: &[u8]) -> Result<T> {
    serde_json::from_slice(bytes).map_err(|e| {
        Error::Experiment(format!("store {}: {key} is not a record of a sharded experiment: {e}", store.url()))
    })
}

fn check(store: &Store, key: &Key, format: &str, version: u32, made_with: &str, settings: &str) -> Result<()> {
    if format != RECORD_FORMAT || version != RECORD_VERSION {
        return Err(Error::Experiment(format!(
            "store {}: {key} is {format} version {version}, not {RECORD_FORMAT} version {RECORD_VERSION}",
            store.url()
        )));
    }
    if made_with != settings {
        return Err(Error::Experiment(format!(
            "store {}: {key} was made with other settings than these (arenas, steps, fusion, recipe, retention \
             or shared model): run every shard and --collect with the same flags",
            store.url()
        )));
    }
    Ok(())
}

fn save(model: &ModelFile, path: &Path) -> Result<()> {
    model.save(path).map_err(|e| Error::Experiment(format!("cannot save {}: {e}", path.display())))
}

/// What [`run_test_shard`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TestShard {
    /// Test runs trained and recorded.
    pub ran: usize,
    /// Test runs of the shard already recorded (by an earlier run of it): not run again.
    pub done: usize,
    /// Test runs a stop cut short: not recorded.
    pub stopped: usize,
}

/// Run `shard`'s test runs of `plan` (those [`table1::test_runs`] numbers `j` with
/// [`Shard::owns`]`(j)`) from `lifelong` (every seed's loop), except those already recorded,
/// and record each whole one (its model first) in its seed's store.
pub fn run_test_shard(
    plan: &table1::Plan,
    lifelong: &Lifelong,
    shard: Shard,
    settings: &str,
    observer: &dyn Observer,
) -> Result<TestShard> {
    let mut outcome = TestShard::default();
    let mut runs = Vec::new();
    let mut indices = Vec::new();
    for (j, run) in table1::test_runs(plan, lifelong)?.into_iter().enumerate() {
        if !shard.owns(j) {
            continue;
        }
        let index = u32::try_from(j).map_err(|_| Error::Experiment(format!("test run {j} is too many")))?;
        if super::test_done(&plan.store, run.seed, index)? {
            outcome.done += 1;
        } else {
            runs.push(run);
            indices.push(index);
        }
    }
    if runs.is_empty() || observer.stop_requested() {
        return Ok(outcome);
    }
    observer.on_batch(&runs);
    let results = run_batch(runs, plan.test_settings.threads, observer)?;
    for (index, result) in indices.into_iter().zip(results) {
        if result.stopped {
            outcome.stopped += 1;
            continue;
        }
        put_run(&plan.store, &Key::test_results(index), index, &result, settings)?;
        outcome.ran += 1;
    }
    Ok(outcome)
}

/// The seed of test run `j` of `plan` (numbered as [`table1::test_runs`] orders them: by test
/// arena, seed, then model).
pub fn test_run_seed(plan: &table1::Plan, j: usize) -> u64 {
    let per_seed = plan.envs.len() + 2;
    plan.seeds[(j / per_seed) % plan.seeds.len().max(1)]
}

/// The test runs of `plan` that `shard` owns and has not recorded yet, by number.
pub fn test_runs_to_do(plan: &table1::Plan, shard: Shard) -> Result<Vec<u32>> {
    let mut todo = Vec::new();
    for j in (0..plan.test_runs()).filter(|&j| shard.owns(j)) {
        let index = u32::try_from(j).map_err(|_| Error::Experiment(format!("test run {j} is too many")))?;
        if !super::test_done(&plan.store, test_run_seed(plan, j), index)? {
            todo.push(index);
        }
    }
    Ok(todo)
}

/// What [`gather_tests`] found.
#[derive(Debug)]
pub struct GatheredTests {
    /// The recorded test runs, in the order of [`table1::test_runs`].
    pub results: Vec<RunResult>,
    /// The numbers of the test runs not recorded, with their seeds.
    pub missing: Vec<(u32, u64)>,
}

/// Read every test run's record of `plan` (its seeds' and models' order: the number `j` of
/// [`table1::test_runs`], in the store of its seed), with `shard` only that shard's, and check
/// it was made with `settings`.
pub fn gather_tests(plan: &table1::Plan, settings: &str, shard: Option<Shard>) -> Result<GatheredTests> {
    let mut results = Vec::new();
    let mut missing = Vec::new();
    for j in (0..plan.test_runs()).filter(|&j| shard.is_none_or(|s| s.owns(j))) {
        let seed = test_run_seed(plan, j);
        let index = u32::try_from(j).map_err(|_| Error::Experiment(format!("test run {j} is too many")))?;
        match read_run(&plan.store, &Key::test_results(index), index, seed, settings)? {
            Some(result) => results.push(result),
            None => missing.push((index, seed)),
        }
    }
    Ok(GatheredTests { results, missing })
}

/// Record the whole run `result`, number `index`, under `key` in the store of its seed under
/// `base`, create-only, after its model (`results/<sha256>.st`).
pub(super) fn put_run(base: &str, key: &Key, index: u32, result: &RunResult, settings: &str) -> Result<()> {
    let store = Store::open_or_create(&seed_store_url(base, result.seed))?;
    put_model(&store, &result.outcome.model)?;
    let record = TestRecord {
        format: RECORD_FORMAT.to_string(),
        version: RECORD_VERSION,
        settings: settings.to_string(),
        index,
        run: RunRecord::of(result, 0),
    };
    let bytes = serde_json::to_vec(&record).map_err(|e| Error::Experiment(format!("cannot encode: {e}")))?;
    put(&store, key, bytes)?;
    Ok(())
}

/// The run recorded under `key` (number `index`, of `seed`) in the store of `seed` under
/// `base`, checked to be made with `settings`; `None` when the store or the record is not there.
pub(super) fn read_run(base: &str, key: &Key, index: u32, seed: u64, settings: &str) -> Result<Option<RunResult>> {
    let store = match Store::open(&seed_store_url(base, seed)) {
        Ok(store) => store,
        Err(lfrl_cloud::Error::NoStore { .. }) => return Ok(None),
        Err(other) => return Err(other.into()),
    };
    let bytes = match store.get(key, MAX_RECORD_BYTES) {
        Ok(bytes) => bytes,
        Err(lfrl_cloud::Error::NotFound { .. }) => return Ok(None),
        Err(other) => return Err(other.into()),
    };
    let record: TestRecord = decode(&store, key, &bytes)?;
    check(&store, key, &record.format, record.version, &record.settings, settings)?;
    if record.index != index || record.run.seed != seed {
        return Err(Error::Experiment(format!("store {}: {key} is not run {index} of seed {seed}", store.url())));
    }
    let model = get_model(&store, &record.run.model)?;
    Ok(Some(record.run.result(model)))
}
