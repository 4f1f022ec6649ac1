//! The cloud's side of the paper's Algorithm 1: read the store, fuse every pending private with
//! the latest generation, publish the next generation create-only.
//!
//! A private is *pending* until a generation lists its hash in its lineage (`fused_from`) or the
//! evolver has refused it (`refused/<sha256>.json`). Nothing is written before the new
//! generation is complete, so a killed evolver leaves the store as it was (refusal records
//! aside, which are whole objects too). Of two evolvers publishing the same generation, one
//! wins the create-only write; the other reads the store again and fuses what is still pending
//! on top of the winner, so every private is fused exactly once.

use std::collections::BTreeSet;
use std::time::{Instant, SystemTime};

use lfrl_fusion::{FusionConfig, FusionInput, FusionObserver, FusionReport, fuse_with_threads};
use lfrl_rl::{FitReport, FusedInput, InputRole, ModelFile};

use crate::layout::{Area, Key, parse_private_key, parse_shared_key};
use crate::models::Refusal;
use crate::store::{PutOutcome, Store};
use crate::{Error, Result};

/// How many times [`evolve`] reads the store again after losing a generation to another
/// evolver before it returns without publishing (the other evolver is doing the work).
pub const MAX_ATTEMPTS: usize = 8;

/// One generation as the store holds it.
#[derive(Clone, Debug)]
pub struct GenerationInfo {
    /// 1 for 1G.
    pub generation: u32,
    /// `shared/<NNNNNN>.st`.
    pub key: String,
    /// SHA-256 of its tensor data.
    pub sha256: String,
    /// Its inputs, as its lineage records them.
    pub inputs: Vec<FusedInput>,
    /// Its fit to its labels.
    pub fit: FitReport,
    /// The fusion settings (JSON object).
    pub fusion_config: String,
    /// Sum of its inputs' environment steps.
    pub env_steps: u64,
    /// When it was published (the store's time of the object).
    pub published: SystemTime,
    /// Bytes of the object.
    pub size: u64,
}

impl GenerationInfo {
    /// The hashes of the private models it fused.
    pub fn private_hashes(&self) -> impl Iterator<Item = &str> {
        self.inputs.iter().filter(|input| input.role == InputRole::Private).map(|input| input.sha256.as_str())
    }
}

/// A private model in the store.
#[derive(Clone, Debug)]
pub struct PrivateInfo {
    /// SHA-256 of its tensor data (its name).
    pub sha256: String,
    /// `privates/<sha256>.st`.
    pub key: String,
    /// When it was uploaded.
    pub uploaded: SystemTime,
    /// Bytes of the object.
    pub size: u64,
    /// The generation that fused it, if one has.
    pub fused_in: Option<u32>,
    /// Whether the evolver refused it.
    pub refused: bool,
}

/// What a store holds, read once: generations, privates and refusals.
#[derive(Clone, Debug)]
pub struct StoreState {
    /// Every generation, ascending.
    pub generations: Vec<GenerationInfo>,
    /// Generations that could not be read, with the reason (a corrupt object).
    pub unreadable: Vec<(u32, String)>,
    /// Every private, in key order.
    pub privates: Vec<PrivateInfo>,
    /// The evolver's refusal records.
    pub refused: Vec<Refusal>,
    /// The model of the latest readable generation (what the next generation continues).
    pub latest_model: Option<ModelFile>,
}

impl StoreState {
    /// Read the store: list every area, read every generation's lineage (not the privates).
    pub fn read(store: &Store) -> Result<StoreState> {
        let mut generations = Vec::new();
        let mut unreadable = Vec::new();
        let mut latest_model = None;
        let mut shared: Vec<(u32, crate::store::ObjectInfo)> = store
            .list(Area::Shared)?
            .into_iter()
            .filter_map(|object| parse_shared_key(&object.key).map(|generation| (generation, object)))
            .collect();
        shared.sort_by_key(|(generation, _)| *generation);
        for (generation, object) in shared {
            match store.get_generation(generation) {
                Ok((model, _)) => {
                    generations.push(generation_info(generation, &model, &object));
                    latest_model = Some(model);
                }
                Err(Error::Corrupt { reason, .. }) => unreadable.push((generation, reason)),
                Err(other) => return Err(other),
            }
        }
        let refused = store.refused()?;
        let refused_set: BTreeSet<&str> = refused.iter().map(|r| r.sha256.as_str()).collect();
        let mut fused_in = std::collections::HashMap::new();
        for info in &generations {
            for sha in info.private_hashes() {
                fused_in.entry(sha.to_string()).or_insert(info.generation);
            }
        }
        let privates = store
            .list(Area::Privates)?
            .into_iter()
            .filter_map(|object| {
                let sha256 = parse_private_key(&object.key)?.to_string();
                Some(PrivateInfo {
                    fused_in: fused_in.get(&sha256).copied(),
                    refused: refused_set.contains(sha256.as_str()),
                    key: object.key,
                    sha256,
                    uploaded: object.last_modified,
                    size: object.size,
                })
            })
            .collect();
        Ok(StoreState { generations, unreadable, privates, refused, latest_model })
    }

    /// The latest generation, if any.
    pub fn latest(&self) -> Option<&GenerationInfo> {
        self.generations.last()
    }

    /// The highest generation number present, readable or not.
    pub fn latest_number(&self) -> Option<u32> {
        let readable = self.latest().map(|g| g.generation);
        let unreadable = self.unreadable.iter().map(|(g, _)| *g).max();
        readable.max(unreadable)
    }

    /// The privates no generation has fused and the evolver has not refused, in key order.
    pub fn pending(&self) -> impl Iterator<Item = &PrivateInfo> {
        self.privates.iter().filter(|p| p.fused_in.is_none() && !p.refused)
    }
}

fn generation_info(generation: u32, model: &ModelFile, object: &crate::store::ObjectInfo) -> GenerationInfo {
    let shared = model.meta.provenance.shared().expect("get_generation checks the kind");
    GenerationInfo {
        generation,
        key: object.key.clone(),
        sha256: model.tensor_sha256(),
        inputs: shared.inputs.clone(),
        fit: shared.fit.clone(),
        fusion_config: shared.fusion_config.clone(),
        env_steps: model.meta.env_steps,
        published: object.last_modified,
        size: object.size,
    }
}

/// Settings of one evolution.
#[derive(Clone, Debug)]
pub struct EvolveConfig {
    /// Evolve only when at least this many privates are pending (at least 1).
    pub min_privates: usize,
    /// Algorithm 2's settings.
    pub fusion: FusionConfig,
    /// Worker threads of the fusion (0: all cores); the result does not depend on it.
    pub threads: usize,
}

impl Default for EvolveConfig {
    fn default() -> Self {
        EvolveConfig { min_privates: 1, fusion: FusionConfig::default(), threads: 0 }
    }
}

/// A generation [`evolve`] published.
#[derive(Clone, Debug)]
pub struct Published {
    /// Its number.
    pub generation: u32,
    /// `shared/<NNNNNN>.st`.
    pub key: Key,
    /// SHA-256 of its tensor data.
    pub sha256: String,
    /// The hashes of the privates it fused, in the order they were fused (key order).
    pub fused: Vec<String>,
    /// The generation it continues (`None` for 1G).
    pub previous: Option<u32>,
    /// The fusion's report (inputs, weights, fit, time).
    pub report: FusionReport,
    /// The model as published.
    pub model: ModelFile,
    /// `true` when this call's write created the object; `false` when the store already held
    /// these exact bytes (another evolver fused the same inputs onto the same generation, as
    /// fusion is deterministic, or a retried request of this call had written them).
    pub created: bool,
}

/// A private [`evolve`] refused (also recorded in the store, [`Store::refused`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Refused {
    /// Its hash.
    pub sha256: String,
    /// Why.
    pub reason: String,
}

/// What [`evolve`] did.
#[derive(Clone, Debug)]
pub struct Evolution {
    /// The new generation, or `None` when too few privates were pending.
    pub published: Option<Published>,
    /// The latest generation after the call.
    pub latest: Option<u32>,
    /// Privates pending when the store was last read (before this call's fusion).
    pub pending: usize,
    /// Privates refused by this call.
    pub refused: Vec<Refused>,
    /// Times another evolver published the generation first.
    pub lost_races: usize,
    /// Wall time of the call, s.
    pub seconds: f64,
}

/// One evolution: fuse every pending private with the latest generation (none for 1G) into
/// the next generation, if at least `config.min_privates` are pending.
///
/// A pending private that cannot be fused (it does not load, its hash is not its name, its
/// spec differs from the store's, its Q-values are not finite, its reward scale differs) is
/// refused: recorded under `refused/` with the reason and left out. Privates are fused in key
/// order, so the same store state gives the same model.
pub fn evolve(store: &Store, config: &EvolveConfig, observer: &mut dyn FusionObserver) -> Result<Evolution> {
    let started = Instant::now();
    if config.min_privates == 0 {
        return Err(Error::Evolve("min_privates must be at least 1".to_string()));
    }
    let mut refused = Vec::new();
    let mut lost_races = 0;
    loop {
        let state = StoreState::read(store)?;
        if let Some((generation, reason)) = state.unreadable.iter().max_by_key(|(g, _)| *g)
            && state.latest().is_none_or(|latest| latest.generation < *generation)
        {
            return Err(Error::Corrupt {
                url: store.url().to_string(),
                key: Key::shared(*generation)?.to_string(),
                reason: format!("{reason}; the latest generation cannot be evolved"),
            });
        }
        let latest = state.latest().map(|g| g.generation);
        let pending: Vec<String> = state.pending().map(|p| p.sha256.clone()).collect();
        let finish = |published, refused, lost_races| Evolution {
            published,
            latest,
            pending: pending.len(),
            refused,
            lost_races,
            seconds: started.elapsed().as_secs_f64(),
        };
        if pending.len() < config.min_privates {
            return Ok(finish(None, refused, lost_races));
        }
        let shared = match (latest, state.latest_model) {
            (Some(generation), Some(model)) => Some(FusionInput { name: Key::shared(generation)?.to_string(), model }),
            _ => None,
        };
        let (inputs, newly_refused) = load_pending(store, &pending, shared.as_ref())?;
        refused.extend(newly_refused);
        let Some((outcome, fused)) = fuse_refusing(store, inputs, shared.as_ref(), config, observer, &mut refused)?
        else {
            // Everything pending was refused: nothing to publish this time.
            return Ok(finish(None, refused, lost_races));
        };
        let next = latest
            .map_or(Some(1), |g| g.checked_add(1))
            .ok_or_else(|| Error::Evolve("the store's latest generation is already the largest number".to_string()))?;
        let bytes = outcome.model.to_bytes().map_err(|e| Error::Evolve(format!("cannot encode the new model: {e}")))?;
        let key = Key::shared(next)?;
        let created = store.put_generation(next, &bytes)? == PutOutcome::Created;
        if created || store.get(&key, bytes.len() as u64 + 1).is_ok_and(|stored| stored == bytes) {
            let published = Published {
                generation: next,
                key,
                sha256: outcome.model.tensor_sha256(),
                fused,
                previous: latest,
                report: outcome.report,
                model: outcome.model,
                created,
            };
            let mut evolution = finish(Some(published), refused, lost_races);
            evolution.latest = Some(next);
            return Ok(evolution);
        }
        lost_races += 1;
        if lost_races >= MAX_ATTEMPTS {
            // Another evolver keeps publishing first: it is doing the work.
            return Ok(finish(None, refused, lost_races));
        }
    }
}

/// The pending privates that load and match the store's spec, and those refused (recorded).
fn load_pending(
    store: &Store,
    pending: &[String],
    shared: Option<&FusionInput>,
) -> Result<(Vec<FusionInput>, Vec<Refused>)> {
    let mut inputs: Vec<FusionInput> = Vec::new();
    let mut refused = Vec::new();
    for sha in pending {
        let problem = match store.get_private(sha) {
            Ok((model, _)) => {
                let reference = shared.or(inputs.first()).map(|input| &input.model);
                match reference.map(|r| model.check_compatible(&r.meta.obs, &r.meta.actions)) {
                    Some(Err(error)) => Some(format!("its spec differs from the store's: {error}")),
                    _ if model.meta.provenance.shared().is_some() => {
                        Some("a shared model among the privates".to_string())
                    }
                    _ => {
                        inputs.push(FusionInput { name: Key::private(sha)?.to_string(), model });
                        None
                    }
                }
            }
            Err(Error::Corrupt { reason, .. }) => Some(reason),
            Err(Error::TooLarge { size, max, .. }) => {
                Some(format!("{size} bytes, more than the {max} a model may have"))
            }
            Err(other) => return Err(other),
        };
        if let Some(reason) = problem {
            store.put_refused(sha, &reason)?;
            refused.push(Refused { sha256: sha.clone(), reason });
        }
    }
    Ok((inputs, refused))
}

/// Fuse `inputs` onto `shared`; an input the fusion refuses by name is recorded as refused and
/// the fusion runs again without it. `None` when no input is left.
fn fuse_refusing(
    store: &Store,
    mut inputs: Vec<FusionInput>,
    shared: Option<&FusionInput>,
    config: &EvolveConfig,
    observer: &mut dyn FusionObserver,
    refused: &mut Vec<Refused>,
) -> Result<Option<(lfrl_fusion::FusionOutcome, Vec<String>)>> {
    loop {
        if inputs.is_empty() {
            return Ok(None);
        }
        match fuse_with_threads(&inputs, shared, &config.fusion, config.threads, observer) {
            Ok(outcome) => {
                let fused = inputs.iter().map(|input| hash_of_name(&input.name).to_string()).collect();
                return Ok(Some((outcome, fused)));
            }
            Err(lfrl_fusion::Error::Input { file, reason } | lfrl_fusion::Error::Incompatible { file, reason, .. })
                if inputs.iter().any(|input| input.name == file) =>
            {
                let sha = hash_of_name(&file).to_string();
                store.put_refused(&sha, &reason)?;
                refused.push(Refused { sha256: sha, reason });
                inputs.retain(|input| input.name != file);
            }
            Err(other) => return Err(Error::Fusion(other)),
        }
    }
}

/// The hash in a private's input name `privates/<sha256>.st`.
fn hash_of_name(name: &str) -> &str {
    parse_private_key(name).unwrap_or(name)
}
