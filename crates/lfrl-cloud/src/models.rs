//! Typed operations on the layout: upload and read private models, publish and read
//! generations, record refused privates.

use std::time::SystemTime;

use lfrl_rl::{MAX_MODEL_FILE_BYTES, ModelFile};
use serde::{Deserialize, Serialize};

use crate::layout::{Area, Key, parse_private_key, parse_refused_key, parse_shared_key};
use crate::store::{PutOutcome, Reference, Store};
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
}

/// A refusal record as JSON.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RefusalRecord {
    key: String,
    sha256: String,
    reason: String,
    time: String,
}

/// Whether a model is a shared one (its lineage says `kind` = `shared`). Upload refuses
/// those; a generation must be one.
pub fn is_shared(model: &ModelFile) -> bool {
    model.meta.provenance.shared().is_some()
}

/// Why `model` cannot be generation `generation`, if it cannot: it is not a shared model, or
/// it records another generation.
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
    /// ([`is_shared`]), a model whose observations or actions differ from the store's models
    /// (the latest generation's, or in a store without generations the first private that
    /// loads). Idempotent: uploading a model whose tensors are there already writes nothing and
    /// gives `new: false`.
    pub fn upload_private(&self, bytes: &[u8]) -> Result<UploadOutcome> {
        if bytes.len() as u64 > MAX_MODEL_FILE_BYTES {
            return Err(Error::Refused(format!(
                "{} bytes is more than the {MAX_MODEL_FILE_BYTES} a model file may have",
                bytes.len()
            )));
        }
        let model = ModelFile::from_bytes(bytes)
            .map_err(|error| Error::Refused(format!("not a valid model file: {}", model_reason(error))))?;
        self.upload_checked(&model, bytes)
    }

    /// [`Store::upload_private`] of a model in memory (stored as [`ModelFile::to_bytes`] writes it).
    pub fn upload_private_model(&self, model: &ModelFile) -> Result<UploadOutcome> {
        let bytes =
            model.to_bytes().map_err(|error| Error::Refused(format!("not a valid model: {}", model_reason(error))))?;
        self.upload_checked(model, &bytes)
    }

    fn upload_checked(&self, model: &ModelFile, bytes: &[u8]) -> Result<UploadOutcome> {
        self.check_private(model)?;
        let sha256 = model.tensor_sha256();
        let key = Key::private(&sha256)?;
        let outcome = self.put_create(&key, bytes.to_vec())?;
        Ok(UploadOutcome { key, sha256, new: outcome == PutOutcome::Created })
    }

    /// The checks of [`Store::upload_private`] on a loaded model, writing nothing: refused with
    /// [`Error::Refused`] when it is a shared model or its observations or actions differ from
    /// the store's models. A caller uploading several models checks them all first, so that a
    /// bad one leaves nothing written.
    pub fn check_private(&self, model: &ModelFile) -> Result<()> {
        if is_shared(model) {
            return Err(Error::Refused("a shared model (kind = shared): upload is for private models".to_string()));
        }
        if let Some(reference) = self.reference()?
            && model.check_compatible(&reference.obs, &reference.actions).is_err()
        {
            return Err(Error::Refused(format!(
                "its observations or actions differ from the store's: it has {}; {} has {}",
                lfrl_rl::describe_spec(&model.meta.obs, &model.meta.actions),
                reference.key,
                lfrl_rl::describe_spec(&reference.obs, &reference.actions)
            )));
        }
        Ok(())
    }

    /// The spec the store's models share: the latest generation's, else the first private in
    /// key order that loads; `None` in a store without models. Kept once found.
    fn reference(&self) -> Result<Option<Reference>> {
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
        let model = ModelFile::from_bytes(&bytes).map_err(|error| self.corrupt(&key, model_reason(error)))?;
        if let Some(problem) = generation_problem(&model, generation) {
            return Err(self.corrupt(&key, problem));
        }
        Ok((model, bytes))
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
        self.put_create(&key, bytes.to_vec())
    }

    /// Record that the private of this hash was refused, and why (create-only: a second
    /// record of the same private is [`PutOutcome::AlreadyExists`] and leaves the first).
    pub fn put_refused(&self, sha256: &str, reason: &str) -> Result<PutOutcome> {
        let key = Key::refused(sha256)?;
        let record = RefusalRecord {
            key: Key::private(sha256)?.to_string(),
            sha256: sha256.to_string(),
            reason: reason.to_string(),
            time: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
        };
        let bytes = serde_json::to_vec_pretty(&record).expect("a refusal record serializes");
        self.put_create(&key, bytes)
    }

    /// The refusal records, in key order (keys of `refused/` that are not `<sha256>.json` are
    /// left out; a record that does not parse is [`Error::Corrupt`]).
    pub fn refused(&self) -> Result<Vec<Refusal>> {
        let mut refusals = Vec::new();
        for object in self.list(Area::Refused)? {
            let Some(sha256) = parse_refused_key(&object.key) else { continue };
            let key = Key::refused(sha256)?;
            let bytes = self.get(&key, MAX_REFUSAL_BYTES)?;
            let record: RefusalRecord = serde_json::from_slice(&bytes)
                .map_err(|error| self.corrupt(&key, format!("not a refusal record: {error}")))?;
            if record.sha256 != sha256 || record.key != Key::private(sha256)?.as_str() {
                return Err(self.corrupt(&key, format!("it records {}, not the private its key names", record.key)));
            }
            let time = chrono::DateTime::parse_from_rfc3339(&record.time)
                .map_err(|error| self.corrupt(&key, format!("time {:?}: {error}", record.time)))?;
            refusals.push(Refusal {
                sha256: record.sha256,
                key: record.key,
                reason: record.reason,
                time: time.with_timezone(&chrono::Utc).into(),
            });
        }
        Ok(refusals)
    }

    fn corrupt(&self, key: &Key, reason: String) -> Error {
        Error::Corrupt { url: self.url().to_string(), key: key.to_string(), reason }
    }
}
