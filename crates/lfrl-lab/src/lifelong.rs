//! The paper's lifelong experiment (Fig. 6) run through model stores, as Algorithm 1 runs it:
//! each robot uploads its private model, the cloud step ([`lfrl_cloud::evolve`]) fuses it
//! onto the latest generation, and the next robot downloads that generation and trains from it.
//!
//! Every seed has a store of its own ([`seed_store_url`]: `<store>/seed-<n>`), since a store's
//! keys are fixed by its layout. Round k trains the generic run (from scratch) and the LFRL
//! robots of env k of every seed in one batch, uploads each seed's privates, then evolves every
//! seed's store into generation k side by side. A copy of every model is saved in a folder.
//!
//! Every run is deterministic on its own and every fusion is deterministic for any thread
//! count, so an experiment gives the same models and numbers (wall times aside) whatever
//! [`Settings::threads`] is. Nothing here prints: progress goes to an [`Observer`].
//!
//! The loop stops early when [`Observer::stop_requested`] says so (a Ctrl-C handler sets what it
//! reads): the training runs in progress end at their current step and their round is dropped
//! (nothing of it is saved, uploaded or fused), a fusion in progress ends after its current epoch
//! and publishes the best student so far, as `lfrl fuse` does ([`Generation::stopped_at_epoch`]),
//! and no round starts after it. What was finished stays, in the stores and in
//! [`Lifelong::stopped`]'s account.
//!
//! ```no_run
//! use lfrl_lab::lifelong::{self, Plan};
//! use lfrl_lab::{Settings, Silent};
//! let plan = Plan {
//!     envs: ["env1", "env2"].iter().map(|n| lfrl_sim::ArenaSpec::builtin(n).unwrap()).collect(),
//!     seeds: vec![1],
//!     robots: 1,
//!     settings: Settings::new(2_000, lfrl_fusion::FusionConfig::default(), None),
//!     store: "runs/ll/store".into(),
//!     models_dir: "runs/ll/models".into(),
//! };
//! let result = lifelong::run(&plan, &Silent)?;
//! assert_eq!(result.chains[0].generations.len(), 2); // 1G and 2G, in runs/ll/store/seed-1
//! # Ok::<(), lfrl_lab::Error>(())
//! ```

use std::path::{Path, PathBuf};

use lfrl_cloud::{AdmissionResult, EvolveConfig, GateReport, Key, Published, Store, StoreState, evolve};
use lfrl_fusion::{FusionConfig, FusionObserver};
use lfrl_rl::ModelFile;
use lfrl_sim::ArenaSpec;

use crate::approach::Approach;
use crate::batch::run_batch;
use crate::observer::Observer;
use crate::partial::Partial;
use crate::runs::{Run, RunResult, Settings};
use crate::{Error, Result};

/// Seed offset between robots of the same seed: robot r trains with seed + r * 1000.
pub const ROBOT_SEED_STRIDE: u64 = 1000;

/// A lifelong experiment to run.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The arenas in the order the robots meet them (at least one).
    pub envs: Vec<ArenaSpec>,
    /// The experiment seeds (each its own chain and store).
    pub seeds: Vec<u64>,
    /// Robots per generation (at least 1): they train side by side from the same generation
    /// and all their privates are fused into the next.
    pub robots: usize,
    /// Training and fusion settings of every run.
    pub settings: Settings,
    /// The stores' base address: seed n's store is [`seed_store_url`]`(store, n)`, which must be
    /// empty or absent (a local folder is created).
    pub store: String,
    /// Where copies of every model are saved: `generic-<arena>-s<seed>.st`,
    /// `private-<arena>-s<seed>-r<robot>.st`, `shared-<k>G-s<seed>.st`.
    pub models_dir: PathBuf,
}

/// A generation of one seed's store.
#[derive(Clone, Debug)]
pub struct Generation {
    /// What the evolver published.
    pub published: Published,
    /// Where its copy was saved.
    pub saved: PathBuf,
    /// A stop request ended its distillation after this many epochs: the generation is the
    /// best student so far (of epoch `published.report.best_epoch`), not what a full fusion
    /// would have published.
    pub stopped_at_epoch: Option<usize>,
}

/// What the lifelong loop of one seed produced.
#[derive(Clone, Debug)]
pub struct Chain {
    /// The experiment seed.
    pub seed: u64,
    /// The seed's store.
    pub store: Store,
    /// `generations[k]`: the (k+1)G model.
    pub generations: Vec<Generation>,
    /// Per generation (`admission[k]` for the (k+1)G), how the evolver's admission by
    /// simulation judged each private it drove, refused ones included.
    pub admission: Vec<Vec<AdmissionResult>>,
    /// Per generation, what the evolver's publish check did (`None` when it is off).
    pub gates: Vec<Option<GateReport>>,
    /// The privates an [`Intruder`] uploaded, by round, as `privates/<sha256>.st` names.
    pub intruders: Vec<Vec<String>>,
}

/// An attacker of a lifelong loop, for robustness experiments ([`run_with_intruder`]): in every
/// round it uploads privates of its own into each seed's store beside the honest ones.
pub trait Intruder: Sync {
    /// The privates to upload in round `round` (0 for the first arena) into seed `seed`'s
    /// store, made from that seed's honest privates of the round (trained in `arena`) and the
    /// generation they started from (`None` in the first round).
    fn privates(
        &self,
        round: usize,
        seed: u64,
        arena: &ArenaSpec,
        honest: &[&ModelFile],
        start: Option<&ModelFile>,
    ) -> Result<Vec<ModelFile>>;
}

/// Everything a lifelong experiment computes.
#[derive(Clone, Debug)]
pub struct Lifelong {
    /// Generic (from scratch) runs, per env and seed.
    pub generic: Vec<RunResult>,
    /// LFRL runs: env1 from scratch (robot 0 is the generic run itself), env k from (k-1)G.
    pub lfrl: Vec<RunResult>,
    /// Per seed, in the order of [`Plan::seeds`].
    pub chains: Vec<Chain>,
    /// Where a stop request ended the loop; `None` when it ran to its end.
    pub stopped: Option<Stopped>,
}

/// Where a stop request ([`Observer::stop_requested`]) ended a lifelong loop.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Stopped {
    /// Rounds finished and kept: the arenas `plan.envs[..rounds]`, generations 1G to
    /// `rounds`G of every seed (the last one's fusion may have been cut short:
    /// [`Generation::stopped_at_epoch`]). `plan.envs.len()` when the stop came after the last
    /// round's training.
    pub rounds: usize,
    /// The arena of the round whose training the stop cut short. Its runs, even those that had
    /// finished, are dropped: none is saved, uploaded, fused or in [`Lifelong`]'s runs, since
    /// the round's generation needs all of them.
    pub dropped: Option<String>,
}

impl Lifelong {
    /// Whether a stop request left out anything a full loop does: a round dropped or not run,
    /// or a fusion cut short.
    pub fn is_partial(&self, rounds_planned: usize) -> bool {
        self.stopped.as_ref().is_some_and(|s| s.rounds < rounds_planned || s.dropped.is_some())
            || self.chains.iter().flat_map(|c| &c.generations).any(|g| g.stopped_at_epoch.is_some())
    }

    /// What a stop request left out of the loop over `envs` that gave this result, for the
    /// labels of its tables and pictures; `None` for a whole loop (one stopped after its last
    /// fusion ended is whole).
    pub fn partial(&self, envs: &[ArenaSpec]) -> Option<Partial> {
        if !self.is_partial(envs.len()) {
            return None;
        }
        let stopped = self.stopped.clone().unwrap_or(Stopped { rounds: envs.len(), dropped: None });
        let mut partial =
            Partial::new(format!("stopped by a signal after {} of {} rounds", stopped.rounds, envs.len()));
        // Fusions cut short, by generation: `2G's distillation was stopped after epoch 3 (seed 1), ..`.
        let mut cut: Vec<(u32, u64, usize)> = Vec::new();
        for chain in &self.chains {
            for g in &chain.generations {
                if let Some(epoch) = g.stopped_at_epoch {
                    cut.push((g.published.generation, chain.seed, epoch));
                }
            }
        }
        cut.sort();
        let mut generations: Vec<u32> = cut.iter().map(|c| c.0).collect();
        generations.dedup();
        for generation in generations {
            let epochs: Vec<String> = cut
                .iter()
                .filter(|c| c.0 == generation)
                .map(|&(_, seed, epoch)| format!("{epoch} (seed {seed})"))
                .collect();
            partial.details.push(format!(
                "{generation}G's distillation was stopped after epoch {}: it is the best student so far",
                epochs.join(", ")
            ));
        }
        let mut next = stopped.rounds;
        if let Some(arena) = &stopped.dropped {
            partial.details.push(format!("{arena}'s training was cut short and its runs dropped"));
            next += 1;
        }
        if let Some(rest) = envs.get(next..).filter(|rest| !rest.is_empty()) {
            let names: Vec<&str> = rest.iter().map(|a| a.name.as_str()).collect();
            partial.details.push(format!("{} not run", names.join(", ")));
        }
        Some(partial)
    }

    /// Rounds kept in every seed's store: the generations of the longest chain.
    pub fn rounds_kept(&self) -> usize {
        self.chains.iter().map(|c| c.generations.len()).max().unwrap_or(0)
    }

    /// All runs, LFRL's first, as `lifelong.csv` and `curves.csv` list them.
    pub fn runs(&self) -> impl Iterator<Item = &RunResult> {
        self.lfrl.iter().chain(&self.generic)
    }
}

/// The address of seed `seed`'s store under `base`: `<base>/seed-<seed>` (a folder, or an S3
/// prefix); `memory://` stays `memory://` (every opening is a new store).
pub fn seed_store_url(base: &str, seed: u64) -> String {
    if base.starts_with("memory:") {
        return base.to_string();
    }
    format!("{}/seed-{seed}", base.trim_end_matches('/'))
}

/// Run the paper's Fig. 6 for every seed of `plan`: generic runs from scratch in each env; the
/// LFRL robot(s) train env1 from scratch, uploaded and evolved into 1G; env k from the
/// downloaded (k-1)G, evolved onto it into kG.
pub fn run(plan: &Plan, observer: &dyn Observer) -> Result<Lifelong> {
    run_with_intruder(plan, None, observer)
}

/// [`run`], with `intruder`'s privates uploaded beside the honest ones in every round. The
/// evolver may refuse or fuse them; an honest private refused is an error, as in [`run`].
pub fn run_with_intruder(plan: &Plan, intruder: Option<&dyn Intruder>, observer: &dyn Observer) -> Result<Lifelong> {
    let Plan { envs, seeds, robots, settings, store, models_dir } = plan;
    if envs.is_empty() {
        return Err(Error::Experiment("a lifelong experiment needs at least one arena".to_string()));
    }
    if *robots == 0 {
        return Err(Error::Experiment("a lifelong experiment needs at least one robot".to_string()));
    }
    std::fs::create_dir_all(models_dir)
        .map_err(|e| Error::Experiment(format!("cannot create folder {}: {e}", models_dir.display())))?;
    let mut chains = Vec::with_capacity(seeds.len());
    for &seed in seeds {
        chains.push(Chain {
            seed,
            store: empty_store(&seed_store_url(store, seed))?,
            generations: Vec::new(),
            admission: Vec::new(),
            gates: Vec::new(),
            intruders: Vec::new(),
        });
    }
    let mut generic = Vec::new();
    let mut lfrl = Vec::new();
    let mut stopped = None;
    for (k, arena) in envs.iter().enumerate() {
        if observer.stop_requested() {
            stopped = Some(Stopped { rounds: k, dropped: None });
            break;
        }
        // Download: every seed's robots start from its store's latest generation (none in env1).
        let runs = round_runs(plan, &chains, arena)?;

        // Train.
        observer.on_round(arena, seeds.len(), runs.len() - seeds.len());
        let results = run_batch(runs, settings.threads, observer)?;
        if observer.stop_requested() {
            // The round's generation needs every run of it: none is kept.
            stopped = Some(Stopped { rounds: k, dropped: Some(arena.name.clone()) });
            break;
        }
        let mut results = results.into_iter();
        let generic_here: Vec<RunResult> = results.by_ref().take(seeds.len()).collect();
        let mut lfrl_here: Vec<RunResult> = results.collect();
        if k == 0 {
            lfrl_here.extend(generic_here.iter().map(|g| RunResult { approach: Approach::Lfrl, ..g.clone() }));
            lfrl_here.sort_by_key(|r| (r.seed, r.robot));
        }

        // Upload every private model (and save a copy of every model).
        for g in &generic_here {
            save(&g.outcome.model, &models_dir.join(format!("generic-{}-s{}.st", g.arena, g.seed)))?;
        }
        let distinct = upload_round(&mut chains, &lfrl_here, intruder, k, arena, models_dir)?;

        // Evolve: every seed's store fuses its privates onto its latest generation.
        let generation = k as u32 + 1;
        observer.on_evolve(generation, chains.len());
        let published = evolve_side_by_side(&chains, settings, observer)?;
        for ((chain, (published, stopped_at_epoch, admission, gate)), expected) in
            chains.iter_mut().zip(published).zip(distinct)
        {
            let intruders = chain.intruders.last().map_or(&[][..], Vec::as_slice);
            let honest_fused = published.fused.iter().filter(|sha| expected.contains(*sha)).count();
            let others = published.fused.iter().filter(|sha| !expected.contains(*sha));
            let unknown = others.filter(|sha| !intruders.iter().any(|name| name.contains(sha.as_str()))).count();
            if published.generation != generation || honest_fused != expected.len() || unknown > 0 {
                return Err(Error::Experiment(format!(
                    "store {} published generation {} of {} privates, expected generation {generation} of \
                     {}: did another writer use the store?",
                    chain.store.url(),
                    published.generation,
                    published.fused.len(),
                    expected.len()
                )));
            }
            chain.admission.push(admission);
            chain.gates.push(gate);
            let saved = models_dir.join(format!("shared-{generation}G-s{}.st", chain.seed));
            save(&published.model, &saved)?;
            observer.on_published(chain.seed, &published, &saved);
            chain.generations.push(Generation { published, saved, stopped_at_epoch });
        }
        generic.extend(generic_here);
        lfrl.extend(lfrl_here);
    }
    if stopped.is_none() && observer.stop_requested() {
        stopped = Some(Stopped { rounds: envs.len(), dropped: None });
    }
    Ok(Lifelong { generic, lfrl, chains, stopped })
}

/// Upload round `k`'s privates into every chain's store (a copy of each saved in `models_dir`),
/// and `intruder`'s beside them (recorded in [`Chain::intruders`]); per chain, the hashes of its
/// honest privates. Robots whose models are bit-identical (runs shorter than learning_starts
/// upload the shared model's parameters unchanged) are one private in the store.
fn upload_round(
    chains: &mut [Chain],
    lfrl_here: &[RunResult],
    intruder: Option<&dyn Intruder>,
    k: usize,
    arena: &ArenaSpec,
    models_dir: &Path,
) -> Result<Vec<std::collections::BTreeSet<String>>> {
    let mut distinct = Vec::new();
    for chain in chains.iter_mut() {
        let mut keys = std::collections::BTreeSet::new();
        let mut honest = Vec::new();
        for r in lfrl_here.iter().filter(|r| r.seed == chain.seed) {
            save(&r.outcome.model, &models_dir.join(format!("private-{}-s{}-r{}.st", r.arena, r.seed, r.robot)))?;
            keys.insert(chain.store.upload_private_model(&r.outcome.model)?.sha256);
            honest.push(&r.outcome.model);
        }
        let mut intruders = Vec::new();
        if let Some(intruder) = intruder {
            let start = chain.generations.last().map(|g| &g.published.model);
            for model in intruder.privates(k, chain.seed, arena, &honest, start)? {
                let sha = chain.store.upload_private_model(&model)?.sha256;
                intruders.push(Key::private(&sha)?.to_string());
            }
        }
        chain.intruders.push(intruders);
        distinct.push(keys);
    }
    Ok(distinct)
}

/// The runs of a round in `arena`: every seed's generic run from scratch, then every chain's
/// LFRL robots from its store's latest generation (robot 0 of the first round is the generic
/// run itself, so it is not trained twice).
fn round_runs(plan: &Plan, chains: &[Chain], arena: &ArenaSpec) -> Result<Vec<Run>> {
    let Plan { seeds, robots, settings, .. } = plan;
    let mut runs = Vec::new();
    for &seed in seeds {
        runs.push(Run { approach: Approach::Generic, seed, robot: 0, request: settings.scratch(arena, seed) });
    }
    for chain in chains {
        let latest = match chain.generations.last() {
            None => None,
            Some(g) => Some((chain.store.get_generation(g.published.generation)?.0, g.published.key.to_string())),
        };
        for robot in 0..*robots {
            if latest.is_none() && robot == 0 {
                continue; // the generic run is this run
            }
            let run_seed = chain.seed + ROBOT_SEED_STRIDE * robot as u64;
            let request = match &latest {
                None => settings.scratch(arena, run_seed),
                Some((model, key)) => settings.transfer_params(arena, run_seed, model, key),
            };
            runs.push(Run { approach: Approach::Lfrl, seed: chain.seed, robot, request });
        }
    }
    Ok(runs)
}

/// The store at `url`, created if absent; refused unless it is empty.
fn empty_store(url: &str) -> Result<Store> {
    let store = Store::open_or_create(url)?;
    refuse_used(&store)?;
    claim(&store)?;
    Ok(store)
}

/// Write the store's [`Key::loop_claim`], create-only: of two loops started on one store at
/// once, the one that did not write it stops here, before it uploads anything.
fn claim(store: &Store) -> Result<()> {
    let started = chrono::Utc::now();
    let claim = serde_json::json!({
        "format": "lfrl-loop-claim",
        "pid": std::process::id(),
        "started": started.to_rfc3339_opts(chrono::SecondsFormat::Nanos, true),
    });
    let bytes = claim.to_string().into_bytes();
    if store.put_create(&Key::loop_claim(), bytes.clone())? == lfrl_cloud::PutOutcome::Created {
        return Ok(());
    }
    // A create retried after its answer was lost reports the object it wrote itself as there.
    let stored = store.get(&Key::loop_claim(), 4096)?;
    if stored == bytes {
        return Ok(());
    }
    Err(Error::Experiment(format!(
        "store {} was claimed by another lifelong loop as this one started ({}: {}); one seed's store takes one \
         loop at a time",
        store.url(),
        Key::loop_claim(),
        String::from_utf8_lossy(&stored)
    )))
}

/// Check, without creating anything, that `url` is a store [`run`] can start from: absent (a
/// local folder) or empty. For callers that check their inputs before they make folders.
pub fn check_store(url: &str) -> Result<()> {
    match Store::open(url) {
        Ok(store) => refuse_used(&store),
        Err(lfrl_cloud::Error::NoStore { .. }) => Ok(()),
        Err(other) => Err(other.into()),
    }
}

pub(crate) fn refuse_used(store: &Store) -> Result<()> {
    let state = StoreState::read(store)?;
    let generations = state.generations.len() + state.unreadable.len();
    if generations > 0 || !state.privates.is_empty() || !state.refused.is_empty() {
        return Err(Error::Experiment(format!(
            "store {} already holds {generations} generations and {} privates; a lifelong experiment starts from \
             an empty store",
            store.url(),
            state.privates.len()
        )));
    }
    if crate::shards::has(store, &Key::loop_claim())? {
        return Err(Error::Experiment(format!(
            "store {} holds {}: a lifelong loop started there (remove the store to start again); a lifelong \
             experiment starts from an empty store",
            store.url(),
            Key::loop_claim()
        )));
    }
    Ok(())
}

fn save(model: &lfrl_rl::ModelFile, path: &Path) -> Result<()> {
    model.save(path).map_err(|e| Error::Experiment(format!("cannot save {}: {e}", path.display())))
}

/// Passes a fusion's epochs on to the experiment's observer, and its stop requests back.
struct Epochs<'a> {
    observer: &'a dyn Observer,
    seed: u64,
    /// The last epoch ended.
    epoch: usize,
    /// The epoch after which a stop request ended the distillation.
    stopped_at: Option<usize>,
}

impl FusionObserver for Epochs<'_> {
    fn on_epoch(&mut self, epoch: usize, train_mse: f64, val_mse: f64) {
        self.epoch = epoch;
        self.observer.on_fusion_epoch(self.seed, epoch, train_mse, val_mse);
    }
    fn stop_requested(&mut self) -> bool {
        let stop = self.observer.stop_requested();
        if stop && self.stopped_at.is_none() {
            self.stopped_at = Some(self.epoch);
        }
        stop
    }
}

/// What one chain's evolution gave: the generation, the epoch a stop request ended its
/// distillation after, admission's judgements and the publish check's.
type Evolved = (Published, Option<usize>, Vec<AdmissionResult>, Option<GateReport>);

/// Evolve every chain's store once, side by side on `threads` cores (shared out among them;
/// the result does not depend on it). A chain's fusion seed is its seed plus `fusion.seed`.
/// With each generation, the epoch after which a stop request ended its distillation.
fn evolve_side_by_side(chains: &[Chain], settings: &Settings, observer: &dyn Observer) -> Result<Vec<Evolved>> {
    use rayon::prelude::*;
    let (fusion, threads) = (&settings.fusion, settings.threads);
    let side_by_side = threads.max(1).min(chains.len().max(1));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(side_by_side)
        .build()
        .map_err(|e| Error::Experiment(format!("cannot start {side_by_side} threads: {e}")))?;
    let threads_per_store = (threads / side_by_side).max(1);
    pool.install(|| {
        chains
            .par_iter()
            .map(|chain| {
                let config = EvolveConfig {
                    min_privates: 1,
                    fusion: FusionConfig { seed: chain.seed.wrapping_add(fusion.seed), ..fusion.clone() },
                    threads: threads_per_store,
                    admission: settings.admission.clone(),
                };
                let mut epochs = Epochs { observer, seed: chain.seed, epoch: 0, stopped_at: None };
                let evolution = evolve(&chain.store, &config, &mut epochs)?;
                // An intruder's private may be refused; an honest one may not.
                let intruders = chain.intruders.last().map_or(&[][..], Vec::as_slice);
                let honest_refused =
                    evolution.refused.iter().find(|r| !intruders.iter().any(|name| name.contains(&r.sha256)));
                if let Some(refused) = honest_refused {
                    let hint = if refused.reason.starts_with("admission:") {
                        " (a run too short to learn its arena fails admission: train longer, or give \
                         --admit-episodes 0 to fuse every private untested)"
                    } else if refused.reason.starts_with("publish check:") {
                        " (the generation fell under the previous one: give --gate-tolerance a larger \
                         rate, or --gate-episodes 0 to publish every fusion unchecked)"
                    } else {
                        ""
                    };
                    return Err(Error::Experiment(format!(
                        "store {} refused the private {}: {}{hint}",
                        chain.store.url(),
                        Key::private(&refused.sha256)?,
                        refused.reason
                    )));
                }
                let published = evolution.published.ok_or_else(|| {
                    Error::Experiment(format!("store {} had no private to evolve", chain.store.url()))
                })?;
                Ok((published, epochs.stopped_at, evolution.admission, evolution.gate))
            })
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use lfrl_rl::TrainObserver;

    use lfrl_cloud::AdmissionConfig;

    use super::*;
    use crate::Silent;
    use crate::observer::NoTrainObserver;
    use crate::retention::{cautious, retention, retention_config};

    #[test]
    fn every_seed_has_a_store_of_its_own() {
        assert_eq!(seed_store_url("runs/x/store", 3), "runs/x/store/seed-3");
        assert_eq!(seed_store_url("s3://bucket/prefix/", 1), "s3://bucket/prefix/seed-1");
        assert_eq!(seed_store_url("file:///tmp/s", 2), "file:///tmp/s/seed-2");
        assert_eq!(seed_store_url("memory://", 2), "memory://");
    }

    fn plan(store: &str, models: &Path) -> Plan {
        Plan {
            envs: ["env1", "env2"].iter().map(|n| ArenaSpec::builtin(n).unwrap()).collect(),
            seeds: vec![1],
            robots: 1,
            // Runs this short do not pass admission: the loop is tested without it.
            settings: Settings {
                admission: AdmissionConfig::off(),
                ..Settings::new(300, FusionConfig { samples: 200, ..FusionConfig::default() }, Some(1))
            },
            store: store.to_string(),
            models_dir: models.to_path_buf(),
        }
    }

    #[test]
    fn the_loop_runs_through_the_store_and_refuses_a_used_one() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("store").display().to_string();
        let result = run(&plan(&store, &dir.path().join("models")), &Silent).unwrap();
        let chain = &result.chains[0];
        let state = StoreState::read(&Store::open(&seed_store_url(&store, 1)).unwrap()).unwrap();
        assert_eq!(state.generations.iter().map(|g| g.generation).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(state.privates.len(), 2);
        assert_eq!(state.pending().count(), 0, "every private is fused");
        // env2's robot trained from the downloaded 1G; 2G fused its private onto 1G.
        let env2 = result.lfrl.iter().find(|r| r.arena == "env2").unwrap();
        let init = env2.outcome.model.meta.provenance.private().and_then(|p| p.init.clone());
        assert_eq!(init.as_deref(), Some("shared/000001.st"));
        let two = &chain.generations[1].published;
        assert_eq!((two.previous, two.fused.clone()), (Some(1), vec![env2.outcome.model.tensor_sha256()]));
        assert_eq!(lfrl_rl::ModelFile::load(&chain.generations[1].saved).unwrap(), two.model);

        let err = run(&plan(&store, &dir.path().join("again")), &Silent).unwrap_err().to_string();
        assert!(err.contains("already holds 2 generations and 2 privates"), "{err}");
        let err = check_store(&seed_store_url(&store, 1)).unwrap_err().to_string();
        assert!(err.contains("already holds 2 generations and 2 privates"), "{err}");
        check_store(&seed_store_url(&store, 2)).expect("an absent store is one to start from");
        assert!(!dir.path().join("store/seed-2").exists(), "checking creates nothing");
        let err = run(&Plan { envs: vec![], ..plan("memory://", dir.path()) }, &Silent).unwrap_err().to_string();
        assert_eq!(err, "a lifelong experiment needs at least one arena");
    }

    /// Where [`StopAt`] asks the loop to stop.
    #[derive(Clone, Copy)]
    enum When {
        /// Once this generation is published.
        Published(u32),
        /// At the first episode of a run in this arena.
        Training(&'static str),
        /// After this epoch of this generation's fusion.
        Fusion(u32, usize),
    }

    /// An observer that asks the loop to stop at one point, and from then on.
    struct StopAt {
        when: When,
        stop: std::sync::atomic::AtomicBool,
        generation: std::sync::atomic::AtomicU32,
    }

    impl StopAt {
        fn new(when: When) -> StopAt {
            StopAt { when, stop: Default::default(), generation: Default::default() }
        }
        fn set(&self) {
            self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        }
    }

    struct FirstEpisode<'a>(&'a StopAt);

    impl TrainObserver for FirstEpisode<'_> {
        fn on_episode_end(&mut self, _report: &lfrl_rl::EpisodeReport) {
            self.0.set();
        }
    }

    impl Observer for StopAt {
        fn run_observer(&self, run: &Run) -> Box<dyn TrainObserver + Send + '_> {
            match self.when {
                When::Training(arena) if run.request.arena.name == arena => Box::new(FirstEpisode(self)),
                _ => Box::new(NoTrainObserver),
            }
        }
        fn on_evolve(&self, generation: u32, _stores: usize) {
            self.generation.store(generation, std::sync::atomic::Ordering::SeqCst);
        }
        fn on_fusion_epoch(&self, _seed: u64, epoch: usize, _train_mse: f64, _val_mse: f64) {
            if let When::Fusion(generation, at) = self.when
                && self.generation.load(std::sync::atomic::Ordering::SeqCst) == generation
                && epoch == at
            {
                self.set();
            }
        }
        fn on_published(&self, _seed: u64, published: &Published, _saved: &Path) {
            if let When::Published(generation) = self.when
                && published.generation == generation
            {
                self.set();
            }
        }
        fn stop_requested(&self) -> bool {
            self.stop.load(std::sync::atomic::Ordering::SeqCst)
        }
    }

    /// The generations and privates of seed 1's store under `store`, and the privates not fused.
    fn stored(store: &str) -> (Vec<u32>, usize, usize) {
        let state = StoreState::read(&Store::open(&seed_store_url(store, 1)).unwrap()).unwrap();
        (state.generations.iter().map(|g| g.generation).collect(), state.privates.len(), state.pending().count())
    }

    /// Regression: two robots that trained less than learning_starts upload the shared model's
    /// parameters unchanged, one private in the store; the loop stopped, "expected 2 privates".
    #[test]
    fn robots_with_identical_models_are_one_private() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("store").display().to_string();
        let result = run(&Plan { robots: 2, ..plan(&store, &dir.path().join("models")) }, &Silent).unwrap();
        let env2: Vec<&RunResult> = result.lfrl.iter().filter(|r| r.arena == "env2").collect();
        assert_eq!(env2.len(), 2);
        assert_eq!(env2[0].outcome.model.tensor_sha256(), env2[1].outcome.model.tensor_sha256());
        let two = &result.chains[0].generations[1].published;
        assert_eq!((two.generation, two.fused.len()), (2, 1));
    }

    #[test]
    fn a_stop_between_rounds_keeps_the_finished_ones() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("store").display().to_string();
        let result = run(&plan(&store, &dir.path().join("models")), &StopAt::new(When::Published(1))).unwrap();
        assert_eq!(result.stopped, Some(Stopped { rounds: 1, dropped: None }));
        assert!(result.is_partial(2));
        assert_eq!(result.chains[0].generations.len(), 1);
        assert_eq!(result.chains[0].generations[0].stopped_at_epoch, None, "1G's fusion ran to its end");
        assert_eq!((result.generic.len(), result.lfrl.len()), (1, 1));
        assert_eq!(stored(&store), (vec![1], 1, 0));
        assert!(!dir.path().join("models/generic-env2-s1.st").exists());
    }

    #[test]
    fn a_stop_during_training_drops_the_round() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("store").display().to_string();
        let result = run(&plan(&store, &dir.path().join("models")), &StopAt::new(When::Training("env2"))).unwrap();
        assert_eq!(result.stopped, Some(Stopped { rounds: 1, dropped: Some("env2".to_string()) }));
        assert!(result.generic.iter().chain(&result.lfrl).all(|r| r.arena == "env1" && !r.stopped));
        assert_eq!(result.chains[0].generations.len(), 1);
        // env2's runs are neither uploaded nor saved: the store holds 1G and env1's private.
        assert_eq!(stored(&store), (vec![1], 1, 0));
        let saved: Vec<String> = std::fs::read_dir(dir.path().join("models"))
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert!(saved.iter().all(|name| !name.contains("env2")), "{saved:?}");
    }

    #[test]
    fn a_stop_during_a_fusion_publishes_the_best_student_so_far() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("store").display().to_string();
        let plan = plan(&store, &dir.path().join("models"));
        let result = run(&plan, &StopAt::new(When::Fusion(2, 3))).unwrap();
        assert_eq!(result.stopped, Some(Stopped { rounds: 2, dropped: None }));
        let two = &result.chains[0].generations[1];
        assert_eq!(two.stopped_at_epoch, Some(3));
        assert_eq!(two.published.report.epochs, 3, "the distillation ended after the epoch the stop came in");
        assert!(result.is_partial(2), "a fusion cut short is not the full loop's");
        assert_eq!(stored(&store), (vec![1, 2], 2, 0));
        // The first generation is the one a full loop makes.
        let whole =
            run(&Plan { store: "memory://".into(), models_dir: dir.path().join("whole"), ..plan }, &Silent).unwrap();
        assert_eq!(whole.stopped, None);
        assert!(!whole.is_partial(2));
        assert_eq!(whole.chains[0].generations[0].published.model, result.chains[0].generations[0].published.model);
        assert_ne!(whole.chains[0].generations[1].published.model, two.published.model);
    }

    #[test]
    fn retention_evaluates_every_generation_everywhere_and_privates_at_home() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("store").display().to_string();
        let plan = plan(&store, &dir.path().join("models"));
        let result = run(&plan, &Silent).unwrap();
        let models_before: Vec<lfrl_rl::ModelFile> =
            result.chains[0].generations.iter().map(|g| g.published.model.clone()).collect();
        let test1 = ArenaSpec::builtin("test1").unwrap();
        let retention = retention(&plan, &result, std::slice::from_ref(&test1), 4).unwrap();
        assert_eq!(retention.arenas, ["env1", "env2", "test1"]);
        let cells: Vec<(u32, &str, &str)> =
            retention.rows.iter().map(|r| (r.generation, r.model.as_str(), r.report.env.as_str())).collect();
        assert_eq!(
            cells,
            [
                (1, "1G", "env1"),
                (1, "1G", "env2"),
                (1, "1G", "test1"),
                (1, "private-env1-r0", "env1"),
                (2, "2G", "env1"),
                (2, "2G", "env2"),
                (2, "2G", "test1"),
                (2, "private-env2-r0", "env2"),
            ]
        );
        for row in &retention.rows {
            let r = &row.report;
            assert_eq!((r.episodes, r.score_episodes, r.seed, row.seed), (4, 4, 1, 1));
            assert_eq!(r.success_rate + r.collision_rate + r.timeout_rate, 1.0, "{r:?}");
        }
        // Each row is what `evaluate` gives alone, whatever the threads.
        let private = &result.lfrl.iter().find(|r| r.arena == "env2").unwrap().outcome.model;
        let alone = lfrl_rl::evaluate(private, &plan.envs[1], &plan.settings.sim, &retention_config(1, 4)).unwrap();
        assert_eq!(retention.rows[7].report, alone);
        // Stored with each generation.
        let seed_store = Store::open(&seed_store_url(&store, 1)).unwrap();
        let stored = seed_store.evaluations().unwrap();
        assert_eq!(stored.iter().map(|e| e.generation).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(stored[1].results, retention.rows[4..7].iter().map(|r| r.report.clone()).collect::<Vec<_>>());
        // Nothing trained or fused changed.
        let after: Vec<lfrl_rl::ModelFile> = (1..=2).map(|g| seed_store.get_generation(g).unwrap().0).collect();
        assert_eq!(after, models_before);
        let cautious = cautious(&retention.rows);
        let pairs: Vec<(u32, &str, &str)> =
            cautious.iter().map(|r| (r.generation, r.arena.as_str(), r.input.as_str())).collect();
        assert_eq!(pairs, [(1, "env1", "private-env1-r0"), (2, "env1", "1G"), (2, "env2", "private-env2-r0")]);
    }

    /// An intruder claiming an arena the evolver cannot build: refused in every round, the
    /// honest private fused, the loop goes on.
    #[test]
    fn an_intruder_the_evolver_refuses_leaves_the_honest_chain_as_it_was() {
        struct Nowhere;
        impl Intruder for Nowhere {
            fn privates(
                &self,
                round: usize,
                _seed: u64,
                _arena: &ArenaSpec,
                honest: &[&ModelFile],
                _start: Option<&ModelFile>,
            ) -> Result<Vec<ModelFile>> {
                let mut model = honest[0].clone();
                model.meta.arena = format!("nowhere-{round}");
                model.params.biases_mut(model.params.n_layers() - 1)[0] += 1.0;
                Ok(vec![model])
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let admission = AdmissionConfig {
            min_success: 0.0,
            max_collision: 1.0,
            tolerance: 1.0,
            episodes: 2,
            ..AdmissionConfig::default()
        };
        let base = plan("memory://", &dir.path().join("honest"));
        let plan = Plan { settings: Settings { admission, ..base.settings.clone() }, ..base };
        let honest = run(&Plan { models_dir: dir.path().join("h"), ..plan.clone() }, &Silent).unwrap();
        let attacked =
            run_with_intruder(&Plan { models_dir: dir.path().join("a"), ..plan }, Some(&Nowhere), &Silent).unwrap();
        let chain = &attacked.chains[0];
        assert_eq!(chain.intruders.iter().map(Vec::len).collect::<Vec<_>>(), [1, 1]);
        for (k, generation) in chain.generations.iter().enumerate() {
            let intruder = &chain.admission[k].iter().find(|r| r.name == chain.intruders[k][0]).unwrap();
            let reason = intruder.refusal.as_deref().unwrap();
            assert!(reason.contains(&format!("`nowhere-{k}` is not one the cloud can build")), "{reason}");
            assert!(
                chain.admission[k].iter().any(|r| r.name != intruder.name && r.refusal.is_none()),
                "honest admitted"
            );
            assert_eq!(generation.published.sha256, honest.chains[0].generations[k].published.sha256);
        }
    }
}
