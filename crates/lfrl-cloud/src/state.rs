//! [`StoreState`]: what a store holds, read once, every object with a bound and a damaged one
//! listed as damaged, never fatal.

use std::collections::{BTreeMap, BTreeSet};
use std::time::SystemTime;

use lfrl_rl::{FitReport, FusedInput, InputRole, ModelFile};

use crate::Result;
use crate::layout::{Area, Key, parse_private_key, parse_shared_key};
use crate::lineage::LineageRecord;
use crate::models::{Damaged, Refusal, damage_reason};
use crate::store::{ObjectInfo, Store};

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
    /// Whether the evolver refused it (a refusal whose record is damaged does not count: the
    /// evolver judges the private again).
    pub refused: bool,
}

/// What a store holds, read once: generations, privates and refusals.
#[derive(Clone, Debug)]
pub struct StoreState {
    /// Every generation, ascending.
    pub generations: Vec<GenerationInfo>,
    /// Generations that could not be read, with the reason (a corrupt object, one larger than
    /// a model may be, something that is not an object).
    pub unreadable: Vec<(u32, String)>,
    /// Generations present but unreadable whose privates no lineage record lists: what they
    /// fused is unknown (a store made before lineage records, with a damaged generation).
    pub unknown_lineage: Vec<u32>,
    /// Every other object that could not be read: refusal records, lineage records, what
    /// stands at a private's key in a folder store and is no object, and `store.json`'s spec (evaluations are [`Store::read_evaluations`]'s).
    pub damaged: Vec<Damaged>,
    /// The lineage records that read, by generation.
    pub lineage: Vec<LineageRecord>,
    /// Every private, in key order.
    pub privates: Vec<PrivateInfo>,
    /// The evolver's refusal records.
    pub refused: Vec<Refusal>,
    /// The model of the latest readable generation (what the next generation continues).
    pub latest_model: Option<ModelFile>,
}

impl StoreState {
    /// Read the store: list every area, read every generation's lineage (not the privates).
    /// Which privates are fused is the union of the readable generations' inputs and the
    /// readable lineage records, so one damaged object does not change it. Only a failing
    /// store (unreachable, a timeout) is an error.
    pub fn read(store: &Store) -> Result<StoreState> {
        store.refresh_marker();
        let (generations, unreadable, latest_model) = read_generations(store)?;
        let (lineage, mut damaged) = store.read_lineage()?;
        let (refused, damaged_refusals) = store.read_refusals()?;
        damaged.extend(damaged_refusals);
        for (key, kind) in store.non_objects(Area::Privates)? {
            damaged.push(Damaged { key, reason: format!("not an object but {kind}") });
        }
        if let Some(reason) = store.marker_damage() {
            damaged.push(Damaged { key: Key::marker().to_string(), reason });
        }
        let refused_set: BTreeSet<&str> = refused.iter().map(|r| r.sha256.as_str()).collect();
        let mut fused_in = BTreeMap::new();
        for info in &generations {
            for sha in info.private_hashes() {
                fused_in.entry(sha.to_string()).or_insert(info.generation);
            }
        }
        for record in &lineage {
            for sha in &record.privates {
                let entry = fused_in.entry(sha.clone()).or_insert(record.generation);
                *entry = (*entry).min(record.generation);
            }
        }
        let recorded: BTreeSet<u32> = lineage.iter().map(|r| r.generation).collect();
        let unknown_lineage = unreadable.iter().map(|(g, _)| *g).filter(|g| !recorded.contains(g)).collect();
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
        Ok(StoreState { generations, unreadable, unknown_lineage, damaged, lineage, privates, refused, latest_model })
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

    /// Every damaged object, generations first, as `(key, reason)`.
    pub fn damaged_objects(&self) -> Vec<Damaged> {
        let generations = self.unreadable.iter().map(|(generation, reason)| Damaged {
            key: Key::shared(*generation).map_or_else(|_| generation.to_string(), |k| k.to_string()),
            reason: reason.clone(),
        });
        generations.chain(self.damaged.iter().cloned()).collect()
    }
}

/// The generations that read, those that do not with the reason, and the latest readable model.
type Generations = (Vec<GenerationInfo>, Vec<(u32, String)>, Option<ModelFile>);

/// Every generation that reads with its lineage, those that do not with the reason, and the
/// model of the latest readable one.
fn read_generations(store: &Store) -> Result<Generations> {
    let mut generations = Vec::new();
    let mut unreadable = Vec::new();
    let mut latest_model = None;
    let mut shared: Vec<(u32, ObjectInfo)> = store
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
            Err(error) => unreadable.push((generation, damage_reason(&error).ok_or(error)?)),
        }
    }
    for (key, kind) in store.non_objects(Area::Shared)? {
        if let Some(generation) = parse_shared_key(&key)
            && !unreadable.iter().any(|(g, _)| *g == generation)
        {
            unreadable.push((generation, format!("not an object but {kind}")));
        }
    }
    unreadable.sort_by_key(|(generation, _)| *generation);
    Ok((generations, unreadable, latest_model))
}

pub(crate) fn generation_info(generation: u32, model: &ModelFile, object: &ObjectInfo) -> GenerationInfo {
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
