//! The cloud's side of the paper's Algorithm 1: read the store, fuse every pending private with
//! the latest generation, publish the next generation create-only.
//!
//! A private is *pending* until a readable generation lists its hash in its lineage
//! (`fused_from`) or a readable lineage record `lineage/<NNNNNN>.json` does, or the evolver has
//! refused it (`refused/<sha256>.json`; see [`StoreState`]). An evolution reads only the newest
//! index and what follows it ([`Books`]), whatever the history: the lineage records of the
//! generations after the index, and their models only when there is something to fuse (an
//! evolution with nothing pending checks the latest generation from its header alone). Nothing is written before the new
//! generation is complete, so a killed evolver leaves the store as it was (refusal records
//! aside, which are whole objects too). Of two evolvers publishing the same generation, one
//! wins the create-only write; the other reads the store again and fuses what is still pending
//! on top of the winner, so every private is fused exactly once.

use std::time::{Duration, Instant};

use lfrl_fusion::{FusionConfig, FusionInput, FusionObserver, FusionReport, fuse_with_threads};
use lfrl_rl::ModelFile;

use crate::admission::{AdmissionConfig, AdmissionResult, admit};
use crate::books::Books;
use crate::gate::{Gate, GateReport, evaluation_of};
use crate::layout::{Key, parse_private_key};
use crate::lineage::LineageRecord;
use crate::models::{Damaged, damage_reason};
use crate::state::GenerationInfo;
#[cfg(doc)]
use crate::state::StoreState;
use crate::store::{PutOutcome, Store};
use crate::{Error, Result};

/// How many times [`evolve`] reads the store again after losing a generation to another
/// evolver before it returns without publishing (the other evolver is doing the work).
pub const MAX_ATTEMPTS: usize = 8;
/// Writes of a new generation tried within one evolution before the fused bytes are kept for
/// the [`Evolver`]'s next one.
pub const PUBLISH_TRIES: usize = 3;
/// Pause between two tries of a publish.
const PUBLISH_PAUSE: Duration = Duration::from_secs(1);

/// Settings of one evolution.
#[derive(Clone, Debug)]
pub struct EvolveConfig {
    /// Evolve only when at least this many privates are pending (at least 1).
    pub min_privates: usize,
    /// Algorithm 2's settings.
    pub fusion: FusionConfig,
    /// Worker threads of the fusion (0: all cores); the result does not depend on it.
    pub threads: usize,
    /// Admission by simulation: each private driven in its own arena before it is fused.
    pub admission: AdmissionConfig,
}

impl Default for EvolveConfig {
    fn default() -> Self {
        EvolveConfig {
            min_privates: 1,
            fusion: FusionConfig::default(),
            threads: 0,
            admission: AdmissionConfig::default(),
        }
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
    /// these exact bytes after a write of this evolver that failed (its request landed).
    pub created: bool,
    /// Whether the fusion was an earlier evolution's, whose publish had failed: this one wrote
    /// the same bytes without fusing again.
    pub retried: bool,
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
    /// The new generation, or `None` when too few privates were pending, every pending one
    /// was refused, or another evolver published first.
    pub published: Option<Published>,
    /// The latest generation after the call.
    pub latest: Option<u32>,
    /// Privates pending when the store was last read (before this call's fusion).
    pub pending: usize,
    /// Privates refused by this call.
    pub refused: Vec<Refused>,
    /// How each private this call drove before fusing it did (admitted and refused alike), in
    /// key order; empty when admission is off or nothing was fused.
    pub admission: Vec<AdmissionResult>,
    /// Wall time of admission's evaluations, s (part of `seconds`).
    pub admission_seconds: f64,
    /// What the publish check did ([`AdmissionConfig::gate_episodes`]); `None` when it is off
    /// or nothing was fused.
    pub gate: Option<GateReport>,
    /// Times another evolver published the generation first.
    pub lost_races: usize,
    /// The generation another evolver published first, the last time this call lost one.
    pub lost_to: Option<u32>,
    /// Objects of the store that could not be read (generations first), as the store was last
    /// read; none of them changed what was fused.
    pub damaged: Vec<Damaged>,
    /// Wall time of the call, s.
    pub seconds: f64,
}

/// A fusion whose publish failed: the bytes to write again.
#[derive(Clone, Debug)]
struct Unpublished {
    published: Published,
    bytes: Vec<u8>,
    refused: Vec<Refused>,
    admission: Vec<AdmissionResult>,
    gate: Option<GateReport>,
    /// Whether a write of these bytes failed before (and may have landed).
    failed: bool,
}

/// An evolver that keeps, across evolutions, a fusion whose publish failed: its next
/// [`Evolver::evolve`] writes those bytes again (if the store's latest generation and pending
/// privates are still those it fused) instead of fusing again. `lfrl cloud run` holds one.
#[derive(Debug)]
pub struct Evolver<'s> {
    store: &'s Store,
    config: EvolveConfig,
    unpublished: Option<Unpublished>,
}

/// One evolution: fuse every pending private with the latest generation (none for 1G) into
/// the next generation, if at least `config.min_privates` are pending.
///
/// A pending private that cannot be fused (it does not load, its hash is not its name, its
/// spec differs from the store's, its Q-values are not finite, its reward scale differs) is
/// refused: recorded under `refused/` with the reason and left out. Privates are fused in key
/// order, so the same store state gives the same model.
pub fn evolve(store: &Store, config: &EvolveConfig, observer: &mut dyn FusionObserver) -> Result<Evolution> {
    Evolver::new(store, config.clone()).evolve(observer)
}

impl<'s> Evolver<'s> {
    /// An evolver of `store` with these settings.
    pub fn new(store: &'s Store, config: EvolveConfig) -> Evolver<'s> {
        Evolver { store, config, unpublished: None }
    }

    /// The generation of a fusion whose publish failed and that the next evolution writes
    /// again, if any.
    pub fn unpublished(&self) -> Option<u32> {
        self.unpublished.as_ref().map(|u| u.published.generation)
    }

    /// One evolution, as [`evolve`]; first the write of a fusion whose publish failed, if it
    /// still continues the store's latest generation with privates still pending.
    pub fn evolve(&mut self, observer: &mut dyn FusionObserver) -> Result<Evolution> {
        let started = Instant::now();
        if self.config.min_privates == 0 {
            return Err(Error::Evolve("min_privates must be at least 1".to_string()));
        }
        let mut refused = Vec::new();
        let mut admission = Vec::new();
        let mut gate: Option<GateReport>;
        let mut lost_races = 0;
        let mut lost_to = None;
        loop {
            // The newest index and what follows it (lineage records), the missing records written.
            let mut state = Books::read(self.store, true)?;
            let latest = state.latest;
            let pending: Vec<String> = state.pending().map(|p| p.sha256.clone()).collect();
            if pending.len() >= self.config.min_privates || self.unpublished.is_some() {
                // Something to publish: the models after the index checked, the latest to fuse onto.
                state.read_models(self.store)?;
            } else {
                // Nothing to fuse: the latest generation only checked from its header.
                state.check_latest(self.store)?;
            }
            check_latest_readable(self.store, &state)?;
            let damaged = state.damaged_objects();
            let finish = |published, refused, admission: Vec<AdmissionResult>, lost_races, lost_to| Evolution {
                published,
                latest,
                pending: pending.len(),
                refused,
                admission_seconds: admission.iter().map(|r| r.seconds).fold(0.0, |a, b| a + b),
                admission,
                gate: None,
                lost_races,
                lost_to,
                damaged: damaged.clone(),
                seconds: started.elapsed().as_secs_f64(),
            };
            let (unpublished, retried) = match self.unpublished.take() {
                Some(kept)
                    if kept.published.previous == latest
                        && kept.published.fused.iter().all(|sha| pending.contains(sha)) =>
                {
                    refused.extend(kept.refused.iter().cloned());
                    admission = kept.admission.clone();
                    gate = kept.gate.clone();
                    (kept, true)
                }
                _ => {
                    if pending.len() < self.config.min_privates {
                        return Ok(finish(None, refused, admission, lost_races, lost_to));
                    }
                    admission.clear();
                    gate = None;
                    let fused = self.fuse(&state, &pending, observer, &mut refused, &mut admission, &mut gate)?;
                    let Some(fused) = fused else {
                        // Everything pending was refused: nothing to publish this time.
                        let mut evolution = finish(None, refused, admission, lost_races, lost_to);
                        evolution.gate = gate;
                        return Ok(evolution);
                    };
                    (fused, false)
                }
            };
            match self.publish(unpublished, &refused)? {
                Some(mut published) => {
                    published.retried = retried;
                    // The index of a multiple of INDEX_EVERY; one that fails to be written is
                    // written by the next evolution.
                    let info = published_info(&published);
                    let _ = state.publish(self.store, info, published.model.clone());
                    if let Some(report) = &gate {
                        // Kept beside the generation for the next check; one that fails to be
                        // written is driven again by the next evolution.
                        let evaluation = evaluation_of(published.generation, &published.model, report)?;
                        let _ = self.store.put_evaluation(&evaluation);
                    }
                    let mut evolution = finish(Some(published), refused, admission, lost_races, None);
                    evolution.latest = evolution.published.as_ref().map(|p| p.generation);
                    evolution.gate = gate;
                    return Ok(evolution);
                }
                None => {
                    lost_races += 1;
                    lost_to = latest.map_or(Some(1), |g| g.checked_add(1));
                }
            }
            if lost_races >= MAX_ATTEMPTS {
                // Another evolver keeps publishing first: it is doing the work.
                return Ok(finish(None, refused, admission, lost_races, lost_to));
            }
        }
    }

    /// Load the pending privates (refusing those that cannot be fused) and fuse them onto the
    /// latest generation; `None` when every one was refused.
    fn fuse(
        &self,
        state: &Books,
        pending: &[String],
        observer: &mut dyn FusionObserver,
        refused: &mut Vec<Refused>,
        admission: &mut Vec<AdmissionResult>,
        gate: &mut Option<GateReport>,
    ) -> Result<Option<Unpublished>> {
        let latest = state.latest;
        let shared = match (latest, &state.latest_model) {
            (Some(generation), Some(model)) => {
                Some(FusionInput::new(Key::shared(generation)?.to_string(), model.clone()))
            }
            _ => None,
        };
        let (mut inputs, newly_refused) = load_pending(self.store, pending, shared.as_ref())?;
        refused.extend(newly_refused);
        if self.config.admission.is_active() && !inputs.is_empty() {
            let candidates: Vec<(&str, &ModelFile)> =
                inputs.iter().map(|input| (input.name.as_str(), &input.model)).collect();
            let previous = shared.as_ref().map(|s| &s.model);
            *admission = admit(&candidates, previous, &self.config.admission, self.config.threads)?;
            for result in admission.iter() {
                if let Some(reason) = &result.refusal {
                    let sha = hash_of_name(&result.name).to_string();
                    self.store.put_refused(&sha, reason)?;
                    refused.push(Refused { sha256: sha, reason: reason.clone() });
                }
            }
            inputs.retain(|input| admission.iter().any(|r| r.name == input.name && r.refusal.is_none()));
            if self.config.admission.calibrate {
                // A confidence calibrated by what the private did, not only by how sure it looks.
                for input in &mut inputs {
                    let measured = admission.iter().find(|r| r.name == input.name).and_then(|r| r.report.as_ref());
                    if let Some(report) = measured {
                        input.trust = report.success_rate;
                    }
                }
            }
        }
        let Some(mut outcome) =
            fuse_refusing(self.store, &mut inputs, shared.as_ref(), &self.config, observer, refused)?
        else {
            return Ok(None);
        };
        if self.config.admission.gate_is_active() {
            // Publish only what does no harm: the privates responsible are left out, refused.
            let previous = latest.zip(shared.as_ref());
            let check = Gate { store: self.store, config: &self.config, previous, admission };
            let (checked, report) = check.check(&mut inputs, outcome, observer, refused)?;
            *gate = Some(report);
            let Some(checked) = checked else { return Ok(None) };
            outcome = checked;
        }
        let fused: Vec<String> = inputs.iter().map(|input| hash_of_name(&input.name).to_string()).collect();
        let next = latest
            .map_or(Some(1), |g| g.checked_add(1))
            .ok_or_else(|| Error::Evolve("the store's latest generation is already the largest number".to_string()))?;
        let bytes = outcome.model.to_bytes().map_err(|e| Error::Evolve(format!("cannot encode the new model: {e}")))?;
        let published = Published {
            generation: next,
            key: Key::shared(next)?,
            sha256: outcome.model.tensor_sha256(),
            fused,
            previous: latest,
            report: outcome.report,
            model: outcome.model,
            created: true,
            retried: false,
        };
        Ok(Some(Unpublished {
            published,
            bytes,
            refused: refused.clone(),
            admission: admission.clone(),
            gate: gate.clone(),
            failed: false,
        }))
    }

    /// Write the new generation create-only, trying [`PUBLISH_TRIES`] times; then its lineage
    /// record. `None` when another evolver published the generation first (the same bytes
    /// included: a fusion of the same inputs); an error, with the bytes kept for the next
    /// evolution, when every try failed.
    fn publish(&mut self, unpublished: Unpublished, refused: &[Refused]) -> Result<Option<Published>> {
        let Unpublished { mut published, bytes, mut failed, admission, gate, .. } = unpublished;
        let mut tries = 0;
        let outcome = loop {
            tries += 1;
            match self.store.put_generation(published.generation, &bytes) {
                Ok(outcome) => break outcome,
                Err(error @ (Error::Backend { .. } | Error::Timeout { .. })) => {
                    failed = true;
                    if tries >= PUBLISH_TRIES {
                        let refused = refused.to_vec();
                        self.unpublished = Some(Unpublished { published, bytes, refused, admission, gate, failed });
                        return Err(error);
                    }
                    std::thread::sleep(PUBLISH_PAUSE);
                }
                Err(other) => return Err(other),
            }
        };
        if outcome == PutOutcome::AlreadyExists {
            // Ours only if a write of ours failed and may have landed; otherwise another
            // evolver won, whatever it wrote.
            let ours =
                failed && self.store.get(&published.key, bytes.len() as u64 + 1).is_ok_and(|stored| stored == bytes);
            if !ours {
                return Ok(None);
            }
            published.created = false;
        }
        let record =
            LineageRecord::new(published.generation, &published.sha256, published.previous, published.fused.clone())?;
        // The generation is published and holds its lineage; a record that fails to be written
        // is written by the next evolution.
        let _ = self.store.put_lineage(&record);
        Ok(Some(published))
    }
}

/// Refuse to evolve a store whose highest generation does not read: the next one would not
/// continue it.
fn check_latest_readable(store: &Store, state: &Books) -> Result<()> {
    if let Some((generation, reason)) = state.latest_damaged() {
        return Err(Error::Corrupt {
            url: store.url().to_string(),
            key: Key::shared(*generation)?.to_string(),
            reason: format!("{reason}; the latest generation cannot be evolved"),
        });
    }
    Ok(())
}

/// What the books keep of a generation this evolver published.
fn published_info(published: &Published) -> GenerationInfo {
    let shared = published.model.meta.provenance.shared().expect("a fusion gives a shared model");
    GenerationInfo {
        generation: published.generation,
        key: published.key.to_string(),
        sha256: published.sha256.clone(),
        inputs: shared.inputs.clone(),
        fit: shared.fit.clone(),
        fusion_config: shared.fusion_config.clone(),
        env_steps: published.model.meta.env_steps,
        published: std::time::SystemTime::now(),
        size: 0,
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
    // The spec store.json records, else the latest generation's, else the first input's.
    let recorded = store.spec();
    // A store that enrolls robots fuses only privates signed by them (read once).
    let enrollments = store.enrollments()?;
    for sha in pending {
        let problem = match store.get_private(sha) {
            Ok((model, bytes)) => {
                let reference = match &recorded {
                    Some(spec) => Some((&spec.obs, &spec.actions)),
                    None => shared.or(inputs.first()).map(|input| (&input.model.meta.obs, &input.model.meta.actions)),
                };
                let unsigned = store.signature_problem(&enrollments, sha, &model, &bytes)?;
                match reference.map(|(obs, actions)| model.check_compatible(obs, actions)) {
                    _ if unsigned.is_some() => unsigned,
                    Some(Err(error)) => Some(format!("its spec differs from the store's: {error}")),
                    _ if model.meta.provenance.shared().is_some() => {
                        Some("a shared model among the privates".to_string())
                    }
                    _ if model.recurrent.is_some() => {
                        Some("a recurrent model: fusion takes feed-forward models".to_string())
                    }
                    _ => {
                        inputs.push(FusionInput::new(Key::private(sha)?.to_string(), model));
                        None
                    }
                }
            }
            // Removed since the listing (a repair under way): judged at the next evolution.
            Err(Error::NotFound { .. }) => continue,
            Err(error) => {
                let reason = damage_reason(&error).ok_or(error)?;
                // A damaged copy: a good upload lifts this refusal.
                store.put_refusal(sha, &reason, true)?;
                refused.push(Refused { sha256: sha.clone(), reason });
                continue;
            }
        };
        if let Some(reason) = problem {
            store.put_refused(sha, &reason)?;
            refused.push(Refused { sha256: sha.clone(), reason });
        }
    }
    Ok((inputs, refused))
}

/// Fuse `inputs` onto `shared`; an input the fusion refuses by name is recorded as refused and
/// the fusion runs again without it (`inputs` keeps those fused). `None` when no input is left.
fn fuse_refusing(
    store: &Store,
    inputs: &mut Vec<FusionInput>,
    shared: Option<&FusionInput>,
    config: &EvolveConfig,
    observer: &mut dyn FusionObserver,
    refused: &mut Vec<Refused>,
) -> Result<Option<lfrl_fusion::FusionOutcome>> {
    loop {
        if inputs.is_empty() {
            return Ok(None);
        }
        match fuse_with_threads(inputs, shared, &config.fusion, config.threads, observer) {
            Ok(outcome) => return Ok(Some(outcome)),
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
