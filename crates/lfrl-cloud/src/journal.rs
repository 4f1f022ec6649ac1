//! The upload journal: `journal/<NNNNNNNNNNNN>.json`, one entry per private model uploaded,
//! numbered in upload order without gaps, so that an evolution or a status finds the privates
//! uploaded since the newest index by listing the journal from the index's position, not all of
//! `privates/` ([`crate::Books`]).
//!
//! An upload that writes a new private (`new`, not a repair of a damaged copy) then appends its
//! entry: it reads the position the index hint names, lists the journal from there, and writes
//! the next number create-only; a number another uploader took first is
//! [`PutOutcome::AlreadyExists`] and the next one is tried. So an entry is written only once
//! every number before it is taken, and a reader that has listed the journal up to `q` sees
//! every later entry after `q`. A hint that names an entry not there is not used (the listing
//! then starts at the beginning), so no number is skipped.

use std::time::SystemTime;

use serde::{Deserialize, Serialize};

use crate::layout::{Area, JOURNAL_DIGITS, Key, check_sha256, parse_journal_key};
use crate::models::{Damaged, damage_reason};
use crate::store::{PutOutcome, Store};
use crate::{Error, Result};

/// `format` of a journal entry.
pub const JOURNAL_FORMAT: &str = "lfrl-journal";
/// Largest journal entry read.
const MAX_ENTRY_BYTES: u64 = 4096;
/// Numbers tried after the last one listed before the journal is listed again.
const APPEND_TRIES: u64 = 64;
/// Listings of the journal an append makes before it gives up (many uploaders at once).
const APPEND_ROUNDS: usize = 16;

/// A journal entry, `{"format": "lfrl-journal", "sequence", "key", "sha256", "size",
/// "uploaded"}`: the private `privates/<sha256>.st` of `size` bytes, uploaded at `uploaded`
/// (RFC 3339, the uploader's clock).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JournalEntry {
    /// [`JOURNAL_FORMAT`].
    pub format: String,
    /// Its number, the one its key names.
    pub sequence: u64,
    /// `privates/<sha256>.st`.
    pub key: String,
    /// The private's hash.
    pub sha256: String,
    /// Bytes of the private.
    pub size: u64,
    /// When it was uploaded (RFC 3339, UTC).
    pub uploaded: String,
}

impl JournalEntry {
    /// When it was uploaded (the epoch when the time does not parse).
    pub fn uploaded_time(&self) -> SystemTime {
        chrono::DateTime::parse_from_rfc3339(&self.uploaded)
            .map_or(SystemTime::UNIX_EPOCH, |t| t.with_timezone(&chrono::Utc).into())
    }
}

/// What a reading of the journal after a position found.
#[derive(Clone, Debug, Default)]
pub struct JournalTail {
    /// The entries that read, in order.
    pub entries: Vec<JournalEntry>,
    /// The highest number listed (the position to read after next time).
    pub last: u64,
    /// Entries that did not read (their private is found by a reconciliation).
    pub damaged: Vec<Damaged>,
}

impl Store {
    /// Append the entry of the private `sha256` (`size` bytes) to the journal, starting from
    /// the position `hint` names when its entry is there; the number written.
    pub fn append_journal(&self, sha256: &str, size: u64, hint: u64) -> Result<u64> {
        let key = Key::private(sha256)?.to_string();
        let uploaded = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true);
        let mut from = hint;
        for _ in 0..APPEND_ROUNDS {
            let mut last = self.journal_end(from)?;
            for _ in 0..APPEND_TRIES {
                let sequence = last + 1;
                let entry = JournalEntry {
                    format: JOURNAL_FORMAT.to_string(),
                    sequence,
                    key: key.clone(),
                    sha256: sha256.to_string(),
                    size,
                    uploaded: uploaded.clone(),
                };
                let bytes = serde_json::to_vec(&entry).expect("a journal entry serializes");
                match self.put_create(&Key::journal(sequence)?, bytes)? {
                    PutOutcome::Created => return Ok(sequence),
                    PutOutcome::AlreadyExists => last = sequence,
                }
            }
            from = last;
        }
        Err(Error::Backend {
            url: self.url().to_string(),
            action: "write",
            key: "journal/".to_string(),
            reason: "every journal number tried was taken by another uploader".to_string(),
        })
    }

    /// The highest number of the journal, listing it from `from` when entry `from` is there
    /// (else from the start).
    fn journal_end(&self, from: u64) -> Result<u64> {
        if from > 0 {
            let listing = self.list_after(Area::Journal, &journal_offset(from - 1), None)?;
            let numbers: Vec<u64> = listing.iter().filter_map(|o| parse_journal_key(&o.key)).collect();
            if numbers.first() == Some(&from) {
                return Ok(numbers.into_iter().max().unwrap_or(from));
            }
        }
        let listing = self.list(Area::Journal)?;
        Ok(listing.iter().filter_map(|o| parse_journal_key(&o.key)).max().unwrap_or(0))
    }

    /// The journal's entries after `after` (0: all), each read and checked; `last` is at least
    /// `after`.
    pub fn read_journal_after(&self, after: u64) -> Result<JournalTail> {
        let listing = if after == 0 {
            self.list(Area::Journal)?
        } else {
            self.list_after(Area::Journal, &journal_offset(after), None)?
        };
        let mut tail = JournalTail { last: after, ..JournalTail::default() };
        let mut numbers: Vec<u64> =
            listing.iter().filter_map(|o| parse_journal_key(&o.key)).filter(|s| *s > after).collect();
        numbers.sort_unstable();
        for sequence in numbers {
            tail.last = tail.last.max(sequence);
            match self.get_journal(sequence) {
                Ok(entry) => tail.entries.push(entry),
                Err(Error::NotFound { .. }) => {}
                Err(error) => {
                    let reason = damage_reason(&error).ok_or(error)?;
                    tail.damaged.push(Damaged { key: Key::journal(sequence)?.to_string(), reason });
                }
            }
        }
        for (key, kind) in self.non_objects(Area::Journal)? {
            if parse_journal_key(&key).is_some_and(|s| s > after) {
                tail.damaged.push(Damaged { key, reason: format!("not an object but {kind}") });
            }
        }
        Ok(tail)
    }

    /// Journal entry `sequence`, checked: it parses, names its own number and a private's key
    /// and hash; otherwise [`Error::Corrupt`].
    pub fn get_journal(&self, sequence: u64) -> Result<JournalEntry> {
        let key = Key::journal(sequence)?;
        let bytes = self.get(&key, MAX_ENTRY_BYTES)?;
        let corrupt = |reason: String| Error::Corrupt { url: self.url().to_string(), key: key.to_string(), reason };
        let entry: JournalEntry =
            serde_json::from_slice(&bytes).map_err(|e| corrupt(format!("not a journal entry: {e}")))?;
        if entry.format != JOURNAL_FORMAT || entry.sequence != sequence {
            return Err(corrupt(format!(
                "entry {} (format {:?}), not the one its key names",
                entry.sequence, entry.format
            )));
        }
        check_sha256(&entry.sha256).map_err(|_| corrupt(format!("it names {:?}, which is no sha256", entry.sha256)))?;
        if entry.key != Key::private(&entry.sha256)?.as_str() {
            return Err(corrupt(format!("it names {}, not the private of its hash", entry.key)));
        }
        Ok(entry)
    }
}

/// The listing offset just after entry `sequence` (`journal/<NNNNNNNNNNNN>.json`; 0: the start).
fn journal_offset(sequence: u64) -> String {
    format!("{}/{sequence:0JOURNAL_DIGITS$}.json", Area::Journal.prefix())
}

impl crate::Books {
    /// A full reconciliation: find the privates no journal entry names (uploaded by a build
    /// before the journal, or by an uploader stopped between the model and its entry) that no
    /// generation fused and the evolver did not refuse, and write their entries, so that the
    /// books (and the next evolution) find them. Reads the whole store ([`StoreState`]: every
    /// generation, lineage record and private listed), so it costs what the history holds; only
    /// privates uploaded at least `min_age` ago are taken (a younger one's uploader may still be
    /// writing its entry). The hashes whose entries were written.
    pub fn reconcile(store: &Store, min_age: std::time::Duration) -> Result<Vec<String>> {
        let books = crate::Books::read(store, false)?;
        if !books.compact {
            // The books listed every private.
            return Ok(Vec::new());
        }
        let known: std::collections::BTreeSet<&str> = books.privates.iter().map(|p| p.sha256.as_str()).collect();
        let state = StoreState::read(store)?;
        let now = SystemTime::now();
        let mut adopted = Vec::new();
        for private in state.pending() {
            let old = now.duration_since(private.uploaded).is_ok_and(|age| age >= min_age);
            if old && !known.contains(private.sha256.as_str()) {
                store.append_journal(&private.sha256, private.size, books.journal)?;
                adopted.push(private.sha256.clone());
            }
        }
        Ok(adopted)
    }
}

use crate::state::StoreState;
