//! The lineage records `lineage/<NNNNNN>.json`: which privates each generation fused, kept
//! beside the generation so that what is fused never depends on every generation's model file
//! being readable.
//!
//! A generation's model records its inputs (`fused_from`); its lineage record repeats its
//! private inputs. The evolver that won the generation writes the record create-only right after
//! publishing it, and every evolution writes the record of any readable generation that lacks
//! one (a store made before records were kept, an evolver killed between the two writes). A
//! private is fused when a readable generation or a readable record lists it, so one damaged or
//! deleted object (a model file or a record) changes nothing.
//!
//! Why a record per generation written after the generation, not before it: a record written
//! first would claim the generation number for privates that a killed evolver never published,
//! and the evolver that then wins the number could not write its own (create-only).

use serde::{Deserialize, Serialize};

use crate::layout::{Area, Key, check_sha256, parse_lineage_key};
use crate::models::{Damaged, damage_reason};
use crate::store::{PutOutcome, Store};
use crate::{Error, Result};

/// `format` of a lineage record.
pub const LINEAGE_FORMAT: &str = "lfrl-lineage";
/// Largest lineage record read: 16 MiB (67 bytes per private, 100,000 privates take 6.7 MB).
const MAX_LINEAGE_BYTES: u64 = 16 * 1024 * 1024;

/// What a generation fused: the JSON object of `lineage/<NNNNNN>.json`, `{"format":
/// "lfrl-lineage", "generation", "key", "sha256", "previous", "privates": [..]}`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LineageRecord {
    /// [`LINEAGE_FORMAT`].
    pub format: String,
    /// The generation (1 for 1G).
    pub generation: u32,
    /// Its key, `shared/<NNNNNN>.st`.
    pub key: String,
    /// SHA-256 of its tensor data.
    pub sha256: String,
    /// The generation it continues (`None` for 1G).
    pub previous: Option<u32>,
    /// The hashes of the privates it fused, in the order they were fused.
    pub privates: Vec<String>,
}

impl LineageRecord {
    /// The record of generation `generation` (tensor hash `sha256`) fusing `privates` onto
    /// `previous`.
    pub fn new(generation: u32, sha256: &str, previous: Option<u32>, privates: Vec<String>) -> Result<Self> {
        Ok(LineageRecord {
            format: LINEAGE_FORMAT.to_string(),
            generation,
            key: Key::shared(generation)?.to_string(),
            sha256: sha256.to_string(),
            previous,
            privates,
        })
    }
}

impl Store {
    /// Store the lineage record of a generation, create-only (a record already there is kept,
    /// [`PutOutcome::AlreadyExists`], unless it is damaged: then it is replaced).
    pub fn put_lineage(&self, record: &LineageRecord) -> Result<PutOutcome> {
        let key = Key::lineage(record.generation)?;
        for sha in &record.privates {
            check_sha256(sha)?;
        }
        let bytes = serde_json::to_vec_pretty(record).expect("a lineage record serializes");
        let outcome = self.put_create(&key, bytes.clone())?;
        if outcome == PutOutcome::AlreadyExists
            && let Err(error) = self.get_lineage(record.generation)
        {
            damage_reason(&error).ok_or(error)?;
            self.delete(&key)?;
            return self.put_create(&key, bytes);
        }
        Ok(outcome)
    }

    /// The lineage record of a generation, checked: it parses, names that generation and lists
    /// only hashes; otherwise [`Error::Corrupt`]. [`Error::NotFound`] when there is none.
    pub fn get_lineage(&self, generation: u32) -> Result<LineageRecord> {
        let key = Key::lineage(generation)?;
        let bytes = self.get(&key, MAX_LINEAGE_BYTES)?;
        let corrupt = |reason: String| Error::Corrupt { url: self.url().to_string(), key: key.to_string(), reason };
        let record: LineageRecord =
            serde_json::from_slice(&bytes).map_err(|e| corrupt(format!("not a lineage record: {e}")))?;
        if record.format != LINEAGE_FORMAT
            || record.generation != generation
            || record.key != Key::shared(generation)?.as_str()
        {
            return Err(corrupt(format!(
                "it records {} (format {:?}), not the generation its key names",
                record.key, record.format
            )));
        }
        if let Some(bad) = record.privates.iter().chain([&record.sha256]).find(|sha| check_sha256(sha).is_err()) {
            return Err(corrupt(format!("it lists {bad:?}, which is no sha256")));
        }
        Ok(record)
    }

    /// Every lineage record that reads, by generation, and those that do not, listed as
    /// [`Damaged`]; only a failing store is an error.
    pub fn read_lineage(&self) -> Result<(Vec<LineageRecord>, Vec<Damaged>)> {
        self.read_records(Area::Lineage, parse_lineage_key, |generation| self.get_lineage(generation))
    }
}
