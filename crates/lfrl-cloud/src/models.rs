//! Typed operations on the layout: upload and read private models, publish and read
//! generations, record refused privates.

use std::time::SystemTime;

use lfrl_rl::{MAX_MODEL_FILE_BYTES, ModelFile};
use serde::{Deserialize, Serialize};

use crate::layout::{Area, Key, parse_private_key, parse_refused_key, parse_shared_key};
use crate::store::{PutOutcome, Reference, Store, StoreSpec};
use crate::{Error, Result};

/// Largest refusal record read: 64 KiB.
const MAX_REFUSAL_BYTES: u64 = 64 * 1024;
/// Privates tried, in key order, when looking for the store's observation and action spec in a
/// store without generations.
const REFERENCE_CANDIDATES: usize = 8;

/// What [`Store::upload_private`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UploadOutcome {
    /// `privates/<sha256>.st`.
    pub key: Key,
    /// SHA-256 of the model's tensor data ([`ModelFile::tensor_sha256`]).
    pub sha256: String,
    /// `true` when this call wrote it, `false` when a model with these tensors was there already.
    pub new: bool,
    /// Why the copy the store held was replaced by this one, when it was damaged (it did not
    /// load, or its tensors did not have the hash its key names); `new` is then `true`.
    pub repaired: Option<String>,
    /// Whether this upload lifted the evolver's refusal of the private (a refusal of a damaged
    /// copy, or of a copy this upload replaced): the evolver judges the good copy again.
    pub lifted: bool,
    /// When the store kept its own copy (`new` is `false`): the robot that copy records, which
    /// is the one its lineage keeps (the key names the tensors only).
    pub stored_robot: Option<String>,
    /// The robot whose signature of these bytes the store holds, for a signed upload
    /// ([`Store::upload_private_signed`]); `None` unsigned, or when the store keeps another
    /// copy of these tensors, whose signature was left as it was.
    pub signed_by: Option<String>,
}

/// An object of the store that could not be read as what its key names, listed instead of
/// failing the whole reading (a status, an evolution).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Damaged {
    /// Its key, e.g. `refused/<sha256>.json`.
    pub key: String,
    /// What is wrong with it.
    pub reason: String,
}

/// The evolver's record of a private it refused: `refused/<sha256>.json`, JSON
/// `{"key": "privates/<sha256>.st", "sha256": .., "reason": .., "time": "2026-12-17T22:00:00Z"}`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Refusal {
    /// The refused private's hash.
    pub sha256: String,
    /// The refused private's key, `privates/<sha256>.st`.
    pub key: String,
    /// Why it was refused.
    pub reason: String,
    /// When (whole seconds, UTC).
    pub time: SystemTime,
    /// Whether the stored copy was damaged (it did not load, or its tensors did not have the
    /// hash its key names), rather than a model the evolver could not fuse: a good upload
    /// lifts such a refusal.
    pub damaged: bool,
}

/// A refusal record as JSON.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RefusalRecord {
    key: String,
    sha256: String,
    reason: String,
    time: String,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    damaged: bool,
}

/// Whether a model is a shared one (its lineage says `kind` = `shared`). Upload refuses
/// those; a generation must be one.
pub fn is_shared(model: &ModelFile) -> bool {
    model.meta.provenance.shared().is_some()
}

/// Why `model` cannot be generation `generation`, if it cannot: it is not a shared model, or
/// it records another generation.
/// Bytes of a generation read first by [`Store::generation_head_ok`].
const HEAD_BYTES: u64 = 64 * 1024;
/// Largest safetensors header [`Store::generation_head_ok`] reads.
const MAX_HEADER_BYTES: u64 = 16 * 1024 * 1024;

fn generation_problem(model: &ModelFile, generation: u32) -> Option<String> {
    match model.meta.provenance.generation() {
        None => {
            let kind = model.meta.provenance.kind().map_or("no kind".to_string(), |kind| format!("kind = {kind}"));
            Some(format!("not a shared model ({kind})"))
        }
        Some(recorded) if recorded != generation => {
            Some(format!("it records generation {recorded}, its key says {generation}"))
        }
        Some(_) => None,
    }
}

/// What is wrong with an object that `error` says is damaged: corrupt, larger than its bound,
/// or not an object; `None` for an error of the store itself (unreachable, timeout, not found).
pub(crate) fn damage_reason(error: &Error) -> Option<String> {
    match error {
        Error::Corrupt { reason, .. } => Some(reason.clone()),
        Error::TooLarge { size, max, .. } => Some(format!("{size} bytes, more than the {max} it may have")),
        Error::NotAnObject { kind, .. } => Some(format!("not an object but {kind}")),
        _ => None,
    }
}

/// The model in the bytes of an upload: refused ([`Error::Refused`]) over
/// [`MAX_MODEL_FILE_BYTES`] or when they are not a valid model file.
pub(crate) fn model_to_upload(bytes: &[u8]) -> Result<ModelFile> {
    if bytes.len() as u64 > MAX_MODEL_FILE_BYTES {
        return Err(Error::Refused(format!(
            "{} bytes is more than the {MAX_MODEL_FILE_BYTES} a model file may have",
            bytes.len()
        )));
    }
    ModelFile::from_bytes(bytes)
        .map_err(|error| Error::Refused(format!("not a valid model file: {}", model_reason(error))))
}

/// The bytes a model in memory is uploaded as.
pub(crate) fn model_bytes(model: &ModelFile) -> Result<Vec<u8>> {
    model.to_bytes().map_err(|error| Error::Refused(format!("not a valid model: {}", model_reason(error))))
}

/// The reason of a model-file error, without the "(in memory)" file name.
fn model_reason(error: lfrl_rl::Error) -> String {
    match error {
        lfrl_rl::Error::Model { reason, .. } => reason,
        other => other.to_string(),
    }
}

impl Store {
    /// Upload the bytes of a private model file as `privates/<sha256>.st`.
    ///
    /// Refused with [`Error::Refused`], before anything is written: bytes that are not a model
    /// file (every value must be finite; at most [`MAX_MODEL_FILE_BYTES`]), a shared model
    /// ([`is_shared`]), a model whose observations or actions differ from the store's spec
    /// ([`Store::check_spec`]; the first upload into an empty store fixes it in `store.json`,
    /// create-only, so of two first uploads of different specs one is refused). Idempotent:
    /// uploading a model whose tensors are there already writes nothing and gives `new: false`,
    /// once the stored copy is checked (it loads and its tensors have the hash of its key); a
    /// damaged copy is replaced (`repaired`). The evolver's refusal of a damaged copy, or of a
    /// copy this upload wrote, is lifted (`lifted`). A store that enrolls robots refuses it:
    /// it takes only signed uploads ([`Store::upload_private_signed`]).
    pub fn upload_private(&self, bytes: &[u8]) -> Result<UploadOutcome> {
        self.upload_signed(&model_to_upload(bytes)?, bytes, None)
    }

    /// [`Store::upload_private`] of a model in memory (stored as [`ModelFile::to_bytes`] writes it).
    pub fn upload_private_model(&self, model: &ModelFile) -> Result<UploadOutcome> {
        self.upload_signed(model, &model_bytes(model)?, None)
    }

    /// The upload of a model checked by [`Store::upload_signed`] (its signature, if any,
    /// written): the marker, the private, its journal entry.
    pub(crate) fn upload_checked(&self, model: &ModelFile, bytes: &[u8]) -> Result<UploadOutcome> {
        self.check_private(model)?;
        let spec = StoreSpec::of(model);
        // The first writer of an empty store fixes its spec; another writer's marker, written
        // first, is read back and this model checked against it.
        if self.ensure_marker(Some(&spec))? == PutOutcome::AlreadyExists {
            self.check_private(model)?;
        }
        self.repair_marker(&spec)?;
        let sha256 = model.tensor_sha256();
        let key = Key::private(&sha256)?;
        let mut outcome = UploadOutcome {
            new: self.put_create_with(&key, bytes.to_vec(), Some(&spec))? == PutOutcome::Created,
            key,
            sha256,
            repaired: None,
            lifted: false,
            stored_robot: None,
            signed_by: None,
        };
        if outcome.new {
            // A private new to the store enters the journal, where evolutions find it.
            let hint = crate::books::journal_hint(self);
            self.append_journal(&outcome.sha256, bytes.len() as u64, hint)?;
        } else {
            // Verify the stored copy: it must load and its tensors have the hash of its key.
            match self.get_private(&outcome.sha256) {
                Ok((stored, _)) => {
                    outcome.stored_robot = stored.meta.provenance.private().and_then(|p| p.robot.clone())
                }
                Err(Error::NotFound { .. }) => {
                    outcome.new = self.put_create(&outcome.key, bytes.to_vec())? == PutOutcome::Created;
                }
                Err(error) => {
                    let Some(reason) = damage_reason(&error) else { return Err(error) };
                    self.delete(&outcome.key)?;
                    outcome.new = self.put_create(&outcome.key, bytes.to_vec())? == PutOutcome::Created;
                    outcome.repaired = Some(reason);
                }
            }
        }
        outcome.lifted = self.lift_refusal(&outcome.sha256, outcome.new)?;
        Ok(outcome)
    }

    /// Remove the refusal of the private `sha256` when it no longer holds: it was of a damaged
    /// copy, its record is itself damaged, or `written` (this upload wrote the copy the store
    /// now holds, so the refused object is gone). `true` when a refusal was lifted.
    pub(crate) fn lift_refusal(&self, sha256: &str, written: bool) -> Result<bool> {
        let key = Key::refused(sha256)?;
        let lift = match self.get_refusal(sha256) {
            Ok(refusal) => written || refusal.damaged,
            Err(Error::NotFound { .. }) => false,
            Err(error) if damage_reason(&error).is_some() => true,
            Err(error) => return Err(error),
        };
        if lift {
            self.delete(&key)?;
        }
        Ok(lift)
    }

    /// The checks of [`Store::upload_private`] on a loaded model, writing nothing: refused with
    /// [`Error::Refused`] when it is a shared model or its observations or actions differ from
    /// the store's models. A caller uploading several models checks them all first, so that a
    /// bad one leaves nothing written.
    pub fn check_private(&self, model: &ModelFile) -> Result<()> {
        if is_shared(model) {
            return Err(Error::Refused("a shared model (kind = shared): upload is for private models".to_string()));
        }
        if let Some(gru) = &model.recurrent {
            return Err(Error::Refused(format!(
                "a recurrent model ({} units, [dqn.recurrent]): the cloud fuses feed-forward models only",
                gru.units()
            )));
        }
        self.check_spec(&StoreSpec::of(model))
    }

    /// Refuse, with [`Error::Refused`], models of `spec` when the store's models have another:
    /// the spec `store.json` records, else (a store made before it was recorded) the latest
    /// generation's or the first private's. `lfrl train --upload` asks this before training.
    pub fn check_spec(&self, spec: &StoreSpec) -> Result<()> {
        if let Some(reference) = self.reference()? {
            let recorded = StoreSpec { obs: reference.obs, actions: reference.actions };
            if !spec.matches(&recorded) {
                return Err(Error::Refused(format!(
                    "its observations or actions differ from the store's: it has {}; {} has {}",
                    lfrl_rl::describe_spec(&spec.obs, &spec.actions),
                    reference.key,
                    lfrl_rl::describe_spec(&recorded.obs, &recorded.actions)
                )));
            }
        }
        Ok(())
    }

    /// The spec the store's models share: the latest generation's, else the first private in
    /// key order that loads; `None` in a store without models. Kept once found.
    pub(crate) fn reference(&self) -> Result<Option<Reference>> {
        if let Some(spec) = self.spec() {
            return Ok(Some(Reference { key: Key::marker(), obs: spec.obs, actions: spec.actions }));
        }
        if let Some(reference) = self.reference_cell().lock().expect("reference poisoned").clone() {
            return Ok(Some(reference));
        }
        let mut candidates = Vec::new();
        if let Some(generation) = self.latest_generation()? {
            candidates.push(Key::shared(generation)?);
        }
        for sha in self.privates()?.into_iter().take(REFERENCE_CANDIDATES) {
            candidates.push(Key::private(&sha)?);
        }
        for key in candidates {
            let bytes = match self.get(&key, MAX_MODEL_FILE_BYTES) {
                Ok(bytes) => bytes,
                Err(Error::NotFound { .. } | Error::TooLarge { .. }) => continue,
                Err(other) => return Err(other),
            };
            if let Ok(model) = ModelFile::from_bytes(&bytes) {
                let reference = Reference { key, obs: model.meta.obs, actions: model.meta.actions };
                *self.reference_cell().lock().expect("reference poisoned") = Some(reference.clone());
                return Ok(Some(reference));
            }
        }
        Ok(None)
    }

    /// The hashes of the private models, sorted (keys of `privates/` that are not
    /// `<sha256>.st` are left out).
    pub fn privates(&self) -> Result<Vec<String>> {
        let objects = self.list(Area::Privates)?;
        Ok(objects.iter().filter_map(|object| parse_private_key(&object.key)).map(str::to_string).collect())
    }

    /// The private model of this hash, checked: it loads (finite values included) and its
    /// tensor data has this hash; otherwise [`Error::Corrupt`].
    pub fn get_private(&self, sha256: &str) -> Result<(ModelFile, Vec<u8>)> {
        let key = Key::private(sha256)?;
        let bytes = self.get(&key, MAX_MODEL_FILE_BYTES)?;
        let model = ModelFile::from_bytes(&bytes).map_err(|error| self.corrupt(&key, model_reason(error)))?;
        let actual = model.tensor_sha256();
        if actual != sha256 {
            return Err(self.corrupt(&key, format!("its tensor data has sha256 {actual}, not the one its key names")));
        }
        Ok((model, bytes))
    }

    /// The generations present, ascending (keys of `shared/` that are not `<NNNNNN>.st` are
    /// left out).
    pub fn generations(&self) -> Result<Vec<u32>> {
        let objects = self.list(Area::Shared)?;
        let mut generations: Vec<u32> = objects.iter().filter_map(|object| parse_shared_key(&object.key)).collect();
        generations.sort_unstable();
        Ok(generations)
    }

    /// The highest generation present, `None` before 1G.
    pub fn latest_generation(&self) -> Result<Option<u32>> {
        Ok(self.generations()?.last().copied())
    }

    /// The shared model of a generation, checked: it loads (finite values included), is a
    /// shared model and records no other generation; otherwise [`Error::Corrupt`].
    pub fn get_generation(&self, generation: u32) -> Result<(ModelFile, Vec<u8>)> {
        let key = Key::shared(generation)?;
        let bytes = self.get(&key, MAX_MODEL_FILE_BYTES)?;
        let model = self.generation_from_bytes(generation, &bytes)?;
        Ok((model, bytes))
    }

    /// Whether a generation looks whole without reading its tensors (a few KiB instead of its
    /// megabytes): its safetensors header, from its first bytes, parses, and its tensors end
    /// where the object does (a truncated or overwritten model does not). `false` is no
    /// verdict: the caller reads the model ([`Store::get_generation`]) to know why.
    pub(crate) fn generation_head_ok(&self, generation: u32) -> bool {
        let Ok(key) = Key::shared(generation) else { return false };
        let Ok((mut head, size)) = self.get_prefix(&key, HEAD_BYTES) else { return false };
        let Some(n) = head.get(..8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes"))) else { return false };
        let Some(end) = n.checked_add(8).filter(|end| *end <= size.min(MAX_HEADER_BYTES)) else { return false };
        if size > MAX_MODEL_FILE_BYTES {
            return false;
        }
        if end > head.len() as u64 {
            match self.get_prefix(&key, end) {
                Ok((whole, _)) => head = whole,
                Err(_) => return false,
            }
        }
        let Some(header) = usize::try_from(end).ok().and_then(|end| head.get(8..end)) else { return false };
        let Ok(serde_json::Value::Object(entries)) = serde_json::from_slice::<serde_json::Value>(header) else {
            return false;
        };
        let mut data = 0;
        for (name, entry) in &entries {
            if name == "__metadata__" {
                continue;
            }
            match entry.get("data_offsets").and_then(|o| o.as_array()).map(Vec::as_slice) {
                Some([start, stop]) if start.as_u64().is_some_and(|a| stop.as_u64().is_some_and(|b| a <= b)) => {
                    data = data.max(stop.as_u64().unwrap_or(0));
                }
                _ => return false,
            }
        }
        entries.contains_key("__metadata__") && end.checked_add(data) == Some(size)
    }

    /// The shared model of generation `generation` in `bytes` read from its key, checked as
    /// [`Store::get_generation`] checks it.
    pub(crate) fn generation_from_bytes(&self, generation: u32, bytes: &[u8]) -> Result<ModelFile> {
        let key = Key::shared(generation)?;
        let model = ModelFile::from_bytes(bytes).map_err(|error| self.corrupt(&key, model_reason(error)))?;
        if let Some(problem) = generation_problem(&model, generation) {
            return Err(self.corrupt(&key, problem));
        }
        Ok(model)
    }

    /// Publish the bytes of a shared model as generation `generation`, create-only: of several
    /// evolvers publishing one generation, exactly one gets [`PutOutcome::Created`]; the others
    /// get [`PutOutcome::AlreadyExists`] and nothing is overwritten. Refused with
    /// [`Error::Refused`], before anything is written: bytes that are not a model file, a model
    /// that is not shared or that records another generation.
    pub fn put_generation(&self, generation: u32, bytes: &[u8]) -> Result<PutOutcome> {
        let key = Key::shared(generation)?;
        let model = ModelFile::from_bytes(bytes)
            .map_err(|error| Error::Refused(format!("not a valid model file: {}", model_reason(error))))?;
        if let Some(problem) = generation_problem(&model, generation) {
            return Err(Error::Refused(format!("cannot be generation {generation}: {problem}")));
        }
        self.put_create_with(&key, bytes.to_vec(), Some(&StoreSpec::of(&model)))
    }

    /// Record that the private of this hash was refused, and why (create-only: a second
    /// record of the same private is [`PutOutcome::AlreadyExists`] and leaves the first).
    pub fn put_refused(&self, sha256: &str, reason: &str) -> Result<PutOutcome> {
        self.put_refusal(sha256, reason, false)
    }

    /// [`Store::put_refused`], saying whether the stored copy was damaged. A record already
    /// there that is itself damaged is replaced.
    pub(crate) fn put_refusal(&self, sha256: &str, reason: &str, damaged: bool) -> Result<PutOutcome> {
        let key = Key::refused(sha256)?;
        let record = RefusalRecord {
            key: Key::private(sha256)?.to_string(),
            sha256: sha256.to_string(),
            reason: reason.to_string(),
            time: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
            damaged,
        };
        let bytes = serde_json::to_vec_pretty(&record).expect("a refusal record serializes");
        let outcome = self.put_create(&key, bytes.clone())?;
        if outcome == PutOutcome::AlreadyExists
            && let Err(error) = self.get_refusal(sha256)
        {
            damage_reason(&error).ok_or(error)?;
            self.delete(&key)?;
            return self.put_create(&key, bytes);
        }
        Ok(outcome)
    }

    /// The refusal record of the private `sha256`, checked: [`Error::Corrupt`] when it does not
    /// parse or names another private, [`Error::TooLarge`] over 64 KiB.
    pub fn get_refusal(&self, sha256: &str) -> Result<Refusal> {
        let key = Key::refused(sha256)?;
        let bytes = self.get(&key, MAX_REFUSAL_BYTES)?;
        let record: RefusalRecord = serde_json::from_slice(&bytes)
            .map_err(|error| self.corrupt(&key, format!("not a refusal record: {error}")))?;
        if record.sha256 != sha256 || record.key != Key::private(sha256)?.as_str() {
            return Err(self.corrupt(&key, format!("it records {}, not the private its key names", record.key)));
        }
        let time = chrono::DateTime::parse_from_rfc3339(&record.time)
            .map_err(|error| self.corrupt(&key, format!("time {:?}: {error}", record.time)))?;
        Ok(Refusal {
            sha256: record.sha256,
            key: record.key,
            reason: record.reason,
            time: time.with_timezone(&chrono::Utc).into(),
            damaged: record.damaged,
        })
    }

    /// The refusal records, in key order (keys of `refused/` that are not `<sha256>.json` are
    /// left out; a record that does not read is [`Error::Corrupt`]: see [`Store::read_refusals`]
    /// for a reading that lists it instead).
    pub fn refused(&self) -> Result<Vec<Refusal>> {
        let (refusals, damaged) = self.read_refusals()?;
        match damaged.into_iter().next() {
            Some(damaged) => {
                Err(Error::Corrupt { url: self.url().to_string(), key: damaged.key, reason: damaged.reason })
            }
            None => Ok(refusals),
        }
    }

    /// The refusal records that read, in key order, and those that do not (each read with a
    /// bound of 64 KiB), listed as [`Damaged`]; only a failing store is an error.
    pub fn read_refusals(&self) -> Result<(Vec<Refusal>, Vec<Damaged>)> {
        self.read_records(
            Area::Refused,
            |key| parse_refused_key(key).map(str::to_string),
            |sha256| self.get_refusal(&sha256),
        )
    }

    /// The records of `area` whose keys `id_of` parses, each read by `get`: those that read, in
    /// the order of their ids, and those that do not, listed as [`Damaged`] with the area's
    /// non-objects (a FIFO, a folder); only a failing store is an error.
    pub(crate) fn read_records<I: Ord, T>(
        &self,
        area: Area,
        id_of: impl Fn(&str) -> Option<I>,
        get: impl Fn(I) -> Result<T>,
    ) -> Result<(Vec<T>, Vec<Damaged>)> {
        let mut ids: Vec<(I, String)> =
            self.list(area)?.into_iter().filter_map(|object| Some((id_of(&object.key)?, object.key))).collect();
        ids.sort_by(|a, b| a.0.cmp(&b.0));
        let mut records = Vec::new();
        let mut damaged = Vec::new();
        for (id, key) in ids {
            match get(id) {
                Ok(record) => records.push(record),
                Err(error) => {
                    let reason = damage_reason(&error).ok_or(error)?;
                    damaged.push(Damaged { key, reason });
                }
            }
        }
        for (key, kind) in self.non_objects(area)? {
            damaged.push(Damaged { key, reason: format!("not an object but {kind}") });
        }
        Ok((records, damaged))
    }

    fn corrupt(&self, key: &Key, reason: String) -> Error {
        Error::Corrupt { url: self.url().to_string(), key: key.to_string(), reason }
    }
}
