//! The store's bookkeeping that does not grow with its history: [`Books`], what an evolution and
//! a status need (which privates are fused, by which generation; which are refused and why; the
//! latest generation), read from the newest index `index/<NNNNNN>.json` and the few generations
//! after it.
//!
//! Every [`INDEX_EVERY`] generations, the evolver that publishes a generation whose number is a
//! multiple of it writes the index of that generation, create-only: the journal position it
//! accounts for (every private of an entry up to it), the counts of privates and of fused ones,
//! the privates not fused up to it by name (pending or refused), the privates each of its last
//! [`INDEX_EVERY`] generations fused, the generations it counted and those it found damaged,
//! and the refusal records with the size and time of each (so that a reader reads again only a
//! record that changed). The hint `index/latest.json` names the newest index and its journal
//! position; it is overwritten and only a hint: readers list `index/` from it (one short
//! listing) and fall back to the whole listing when it is missing, damaged or names an index
//! that is not there.
//!
//! What one reading costs, whatever the history (`K` = [`INDEX_EVERY`]):
//! - objects read: the hint, the newest index, the lineage record of each of the fewer than
//!   `K` generations after it (its model only when the record is missing or damaged; the
//!   models of the others only by [`Books::read_models`], which an evolution that publishes
//!   and a status call, and before an index is written; an evolution with nothing pending
//!   checks the latest's header, [`Books::check_latest`]), the journal entries after the
//!   index's position (the uploads since), the refusal records not in the index (new ones);
//! - listings: `index/`, `shared/` and `lineage/` from the hint and the index, `journal/` from
//!   the index's position, and `refused/` (one key per refusal);
//! - bytes: the index holds the pending and refused privates and the last `K` generations'
//!   privates, not every fused one, so it does not grow with the history.
//!
//! An index of a build before the journal (no position; its `fused` holds every generation's
//! privates), or no index at all, is read as before: with the whole listing of `privates/`. The
//! next index written then has a position. A private the journal does not name (an older
//! build's upload into a journaled store, an upload stopped before its entry, a damaged entry)
//! is found by [`Books::reconcile`], which reads the whole store.
//!
//! Consistency: indexes are create-only and summarise only generations that are published
//! (create-only too) and journal entries that are there (numbered without gaps: an entry after
//! the position is always listed after it), so racing evolvers write indexes that are each
//! right, and one of them wins. A damaged index changes nothing fused: the reader takes the one
//! before it (and the generations and journal after that), lists the damaged one as damaged,
//! and the next evolution writes it again. A store without indexes (made before them) is read
//! from its lineage records, and its first evolution writes the index of its latest multiple of
//! `K`. An evolver killed at any point leaves at most an index or hint not yet written, which
//! the next evolution writes.

use std::collections::{BTreeMap, BTreeSet};
use std::time::SystemTime;

use lfrl_rl::{MAX_MODEL_FILE_BYTES, ModelFile};
use serde::{Deserialize, Serialize};

use crate::evaluations::GenerationEvaluation;
use crate::layout::{
    Area, GENERATION_DIGITS, Key, check_sha256, parse_evaluation_key, parse_index_key, parse_journal_key,
    parse_lineage_key, parse_private_key, parse_refused_key, parse_shared_key,
};
use crate::lineage::LineageRecord;
use crate::models::{Damaged, Refusal, damage_reason};
use crate::state::{GenerationInfo, PrivateInfo};
use crate::store::{PutOutcome, Store};
use crate::{Error, Result};

/// `format` of an index.
pub const INDEX_FORMAT: &str = "lfrl-index";
/// `format` of the hint `index/latest.json`.
pub const INDEX_HINT_FORMAT: &str = "lfrl-index-hint";
/// An index is written at every generation whose number is a multiple of this: 10.
pub const INDEX_EVERY: u32 = 10;
/// Largest index read: 64 MiB (67 bytes per fused private: about 900,000 privates).
const MAX_INDEX_BYTES: u64 = 64 * 1024 * 1024;
/// Largest hint read.
const MAX_HINT_BYTES: u64 = 4096;
/// Damaged indexes tried, newest first, before the books are read from lineage records alone.
const INDEX_TRIES: usize = 3;
/// The highest generation whose key sorts before the next one's (`shared/999999.st`, then
/// `shared/1000000.st`): listings from an offset are used below it.
const SORTED_UP_TO: u32 = 999_999;

/// The index of a generation: the JSON object of `index/<NNNNNN>.json`, `{"format":
/// "lfrl-index", "generation", "key", "generations", "fused": {"<generation>": [sha256, ..]},
/// "unreadable": [..], "unknown_lineage": [..], "refused": [..]}`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IndexRecord {
    /// [`INDEX_FORMAT`].
    pub format: String,
    /// The generation it summarises the store up to (and with).
    pub generation: u32,
    /// That generation's key, `shared/<NNNNNN>.st`.
    pub key: String,
    /// Generations present up to it.
    pub generations: u32,
    /// The privates each generation up to it fused, by generation.
    pub fused: BTreeMap<u32, Vec<String>>,
    /// Generations up to it that did not read when it was written, with the reason.
    pub unreadable: Vec<(u32, String)>,
    /// Of those, the ones no lineage record names the privates of.
    pub unknown_lineage: Vec<u32>,
    /// The refusal records when it was written.
    pub refused: Vec<IndexedRefusal>,
    /// The journal position it accounts for: every private of an entry up to it is counted
    /// here (`None`: an index of a build before the journal, whose `fused` holds every
    /// generation's privates; with it, `fused` holds only the last [`INDEX_EVERY`] generations').
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub journal: Option<u64>,
    /// Privates counted (every private of the journal up to `journal`, and those found before it).
    #[serde(default)]
    pub privates: u64,
    /// Of those, the ones a generation up to this one fused.
    #[serde(default)]
    pub fused_count: u64,
    /// The others (pending or refused), each with its key, size and upload time.
    #[serde(default)]
    pub unfused: Vec<KnownPrivate>,
}

/// A private an index keeps by name: one not fused up to its generation.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnownPrivate {
    /// Its hash.
    pub sha256: String,
    /// Bytes of the model.
    pub size: u64,
    /// When it was uploaded (RFC 3339).
    pub uploaded: String,
}

/// A refusal record as an index keeps it, with the size and time its listing showed: a record
/// listed with another size or time is read again.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IndexedRefusal {
    /// The refused private's hash.
    pub sha256: String,
    /// Why.
    pub reason: String,
    /// When (RFC 3339).
    pub time: String,
    /// Whether the stored copy was damaged.
    pub damaged: bool,
    /// Bytes of the record.
    pub size: u64,
    /// Time of the record as listed, ns since 1970.
    pub modified_ns: u64,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Hint {
    format: String,
    generation: u32,
    /// The journal position of that index (where uploaders start listing the journal).
    #[serde(default)]
    journal: u64,
}

/// The journal position the index hint names (0 when there is none): where an upload starts
/// listing the journal.
pub(crate) fn journal_hint(store: &Store) -> u64 {
    store
        .get(&Key::index_hint(), MAX_HINT_BYTES)
        .ok()
        .and_then(|bytes| serde_json::from_slice::<Hint>(&bytes).ok())
        .map_or(0, |hint| hint.journal)
}

/// What evolve and status need of a store, read with a bounded number of requests (see the
/// module docs of `books.rs` in the crate: the newest index and what follows it).
#[derive(Clone, Debug, Default)]
pub struct Books {
    /// The highest generation present.
    pub latest: Option<u32>,
    /// Generations present.
    pub generations: u32,
    /// The index the books start from, if any.
    pub index: Option<u32>,
    /// The privates each generation fused, by generation (`None` where it is unknown).
    pub fused: BTreeMap<u32, Vec<String>>,
    /// The generations whose models were read, ascending: after the index, those without a
    /// lineage record that reads, and all of them after [`Books::read_models`].
    pub recent: Vec<GenerationInfo>,
    /// The model of the latest generation that reads among those read.
    pub latest_model: Option<ModelFile>,
    /// The generations after the index (or the index's, when none follows it) whose models
    /// were not read (their lineage records say what they fused), ascending.
    pub unread: Vec<u32>,
    /// Generations that did not read (those read, and those the index records), with the reason.
    pub unreadable: Vec<(u32, String)>,
    /// Of those, the ones whose privates no lineage record names.
    pub unknown_lineage: Vec<u32>,
    /// Every other object found damaged: indexes, the hint, lineage and refusal records read,
    /// non-objects among privates, `store.json`'s spec.
    pub damaged: Vec<Damaged>,
    /// The privates this reading knows by name, in key order: every private when the books
    /// start from no index or one of a build before the journal; otherwise those the index
    /// keeps (not fused up to it) and those of the journal after it.
    pub privates: Vec<PrivateInfo>,
    /// Privates in the store, counted ([`IndexRecord::privates`] and the new ones).
    pub privates_count: u64,
    /// Of those, the ones fused.
    pub fused_count: u64,
    /// The journal position read up to.
    pub journal: u64,
    /// Whether the books start from an index with a journal position (else every private was
    /// listed).
    pub compact: bool,
    /// The index's counts and generation, which the counts of the books add to.
    base: (u64, u64, u32),
    /// The refusal records.
    pub refused: Vec<Refusal>,
    /// The indexes this reading wrote.
    pub written: Vec<u32>,
    /// The refusal records with their size and time as listed, for the next index.
    refusal_meta: Vec<IndexedRefusal>,
    /// Indexes found damaged (written again by an evolution).
    damaged_indexes: Vec<u32>,
    /// The generations present after the index's.
    present_after: BTreeSet<u32>,
}

impl Books {
    /// Read the books. `repair` (an evolution): write the lineage records missing after the
    /// index, the index of the latest multiple of [`INDEX_EVERY`] when it is missing, damaged
    /// indexes again, and the hint. Only a failing store is an error.
    pub fn read(store: &Store, repair: bool) -> Result<Books> {
        store.refresh_marker();
        let mut books = Books::default();
        let base = books.find_index(store)?;
        let after = base.as_ref().map_or(0, |index| index.generation);
        if let Some(index) = &base {
            books.index = Some(index.generation);
            books.generations = index.generations;
            books.fused = index.fused.clone();
            books.unreadable = index.unreadable.clone();
            books.unknown_lineage = index.unknown_lineage.clone();
            books.latest = Some(index.generation);
        }
        let mut listed = generations_after(store, Area::Shared, after)?;
        books.present_after.extend(listed.iter().copied());
        // Lineage records of generations no longer listed (deleted) still say what they fused.
        let records: BTreeSet<u32> = generations_after(store, Area::Lineage, after)?.into_iter().collect();
        if listed.is_empty() && after > 0 {
            // The latest is the index's: read its model (what the next generation continues).
            listed.push(after);
        }
        for &generation in &listed {
            if generation > after {
                books.read_generation(store, generation, records.contains(&generation), repair)?;
            } else {
                books.unread.push(generation);
            }
        }
        let orphans: Vec<u32> = records.iter().copied().filter(|g| !books.present_after.contains(g)).collect();
        for generation in orphans {
            if let Some(record) = books.read_lineage(store, generation)? {
                books.fused.insert(generation, record.privates);
            }
        }
        for (key, kind) in store.non_objects(Area::Shared)? {
            if let Some(generation) = parse_shared_key(&key).filter(|g| *g > after)
                && !books.unreadable.iter().any(|(g, _)| *g == generation)
            {
                books.unreadable.push((generation, format!("not an object but {kind}")));
                if books.present_after.insert(generation) {
                    books.generations += 1;
                }
                books.latest = books.latest.max(Some(generation));
                if !books.fused.contains_key(&generation) {
                    books.unknown_lineage.push(generation);
                }
            }
        }
        books.unreadable.sort_by_key(|(g, _)| *g);
        books.unknown_lineage.sort_unstable();
        books.unknown_lineage.dedup();
        books.read_privates(store, base.as_ref())?;
        if let Some(reason) = store.marker_damage() {
            books.damaged.push(Damaged { key: Key::marker().to_string(), reason });
        }
        if repair {
            books.write_indexes(store, after)?;
        }
        Ok(books)
    }

    /// The privates no generation has fused and the evolver has not refused, in key order.
    pub fn pending(&self) -> impl Iterator<Item = &PrivateInfo> {
        self.privates.iter().filter(|p| p.fused_in.is_none() && !p.refused)
    }

    /// The latest generation that reads, among those read.
    pub fn latest_readable(&self) -> Option<&GenerationInfo> {
        self.recent.last()
    }

    /// Read the models of the generations [`Books::unread`] names (what an evolution that fuses
    /// and a status do: the latest model to fuse onto, every generation after the index
    /// checked, a damaged one listed).
    pub fn read_models(&mut self, store: &Store) -> Result<()> {
        for generation in std::mem::take(&mut self.unread) {
            self.read_model(store, generation)?;
        }
        self.unreadable.sort_by_key(|(g, _)| *g);
        Ok(())
    }

    /// What an evolution with nothing to fuse checks of the latest generation: that it looks
    /// whole from its header (a few KiB), else its model is read, and listed if damaged.
    pub fn check_latest(&mut self, store: &Store) -> Result<()> {
        let Some(latest) = self.latest.filter(|g| self.unread.contains(g)) else { return Ok(()) };
        // One an index lists as damaged is read whole (it may be damaged past its header).
        if self.unreadable.iter().any(|(g, _)| *g == latest) || !store.generation_head_ok(latest) {
            self.unread.retain(|g| *g != latest);
            self.read_model(store, latest)?;
            self.unreadable.sort_by_key(|(g, _)| *g);
        }
        Ok(())
    }

    /// Whether the highest generation present is damaged (then it cannot be evolved).
    pub fn latest_damaged(&self) -> Option<&(u32, String)> {
        self.unreadable.iter().max_by_key(|(g, _)| *g).filter(|(g, _)| {
            let good = self.recent.iter().map(|r| r.generation).chain(self.unread.iter().copied()).max();
            good.is_none_or(|good| good < *g)
        })
    }

    /// Every damaged object, generations first, as `(key, reason)`.
    pub fn damaged_objects(&self) -> Vec<Damaged> {
        let generations = self.unreadable.iter().map(|(generation, reason)| Damaged {
            key: Key::shared(*generation).map_or_else(|_| generation.to_string(), |k| k.to_string()),
            reason: reason.clone(),
        });
        generations.chain(self.damaged.iter().cloned()).collect()
    }

    /// Record a generation this process published (its lineage written), and write its index
    /// when its number is a multiple of [`INDEX_EVERY`].
    pub fn publish(&mut self, store: &Store, info: GenerationInfo, model: ModelFile) -> Result<()> {
        let generation = info.generation;
        let hashes: BTreeSet<&str> = info.private_hashes().collect();
        for private in self.privates.iter_mut().filter(|p| p.fused_in.is_none() && hashes.contains(p.sha256.as_str())) {
            private.fused_in = Some(generation);
        }
        self.fused_count = self.fused_up_to(u32::MAX);
        self.fused.insert(generation, info.private_hashes().map(str::to_string).collect());
        if self.present_after.insert(generation) {
            self.generations += 1;
        }
        self.latest = Some(generation);
        self.recent.push(info);
        self.latest_model = Some(model);
        if generation.is_multiple_of(INDEX_EVERY) {
            self.write_index(store, generation)?;
            self.write_hint(store, generation)?;
        }
        Ok(())
    }

    /// The newest index that reads, trying at most [`INDEX_TRIES`] damaged ones.
    fn find_index(&mut self, store: &Store) -> Result<Option<IndexRecord>> {
        let hint = match store.get(&Key::index_hint(), MAX_HINT_BYTES) {
            Ok(bytes) => match serde_json::from_slice::<Hint>(&bytes) {
                Ok(hint) if hint.format == INDEX_HINT_FORMAT && hint.generation > 0 => Some(hint.generation),
                _ => {
                    let reason = "not an index hint".to_string();
                    self.damaged.push(Damaged { key: Key::index_hint().to_string(), reason });
                    None
                }
            },
            Err(Error::NotFound { .. }) => None,
            Err(error) => {
                let reason = damage_reason(&error).ok_or(error)?;
                self.damaged.push(Damaged { key: Key::index_hint().to_string(), reason });
                None
            }
        };
        let mut tries = 0;
        let mut tried = BTreeSet::new();
        let from_hint = match hint.filter(|h| *h <= SORTED_UP_TO) {
            Some(h) => Some(store.list_after(Area::Index, &format!("index/{h:0GENERATION_DIGITS$}"), None)?),
            None => None,
        };
        for listing in [from_hint, None] {
            let listing = match listing {
                Some(listing) => listing,
                None => store.list(Area::Index)?,
            };
            let mut candidates: Vec<u32> = listing.iter().filter_map(|o| parse_index_key(&o.key)).collect();
            candidates.sort_unstable_by(|a, b| b.cmp(a));
            for generation in candidates {
                if !tried.insert(generation) {
                    continue;
                }
                match store.get_index(generation) {
                    Ok(index) => return Ok(Some(index)),
                    Err(Error::NotFound { .. }) => {}
                    Err(error) => {
                        let reason = damage_reason(&error).ok_or(error)?;
                        self.damaged.push(Damaged { key: Key::index(generation)?.to_string(), reason });
                        self.damaged_indexes.push(generation);
                        tries += 1;
                        if tries >= INDEX_TRIES {
                            return Ok(None);
                        }
                    }
                }
            }
        }
        Ok(None)
    }

    /// Read a generation after the index: its lineage record when one is listed, and its model
    /// only when the record is missing or damaged (`repair`: the record is then written again).
    fn read_generation(&mut self, store: &Store, generation: u32, listed_record: bool, repair: bool) -> Result<()> {
        self.generations += 1;
        self.latest = self.latest.max(Some(generation));
        if listed_record && let Some(record) = self.read_lineage(store, generation)? {
            self.fused.insert(generation, record.privates);
            self.unread.push(generation);
            return Ok(());
        }
        let Some(model) = self.read_model(store, generation)? else {
            self.unknown_lineage.push(generation);
            return Ok(());
        };
        let shared = model.meta.provenance.shared().expect("get_generation checks the kind");
        let privates: Vec<String> =
            shared.inputs.iter().filter(|i| i.role == lfrl_rl::InputRole::Private).map(|i| i.sha256.clone()).collect();
        if repair {
            let previous = shared.inputs.iter().find_map(|i| i.generation);
            let record = LineageRecord::new(generation, &model.tensor_sha256(), previous, privates.clone())?;
            match store.put_lineage(&record) {
                Ok(_) => {}
                Err(error) if damage_reason(&error).is_some() => {}
                Err(error) => return Err(error),
            }
        }
        self.fused.insert(generation, privates);
        Ok(())
    }

    /// Read a generation's model into [`Books::recent`] (and [`Books::latest_model`] when it is
    /// the highest read), or list it as unreadable.
    fn read_model(&mut self, store: &Store, generation: u32) -> Result<Option<ModelFile>> {
        match store.get_generation_info(generation) {
            Ok((model, info)) => {
                let at = self.recent.partition_point(|r| r.generation < generation);
                if at == self.recent.len() {
                    self.latest_model = Some(model.clone());
                }
                self.recent.insert(at, info);
                Ok(Some(model))
            }
            Err(error) => {
                let reason = match &error {
                    Error::NotFound { .. } => format!("missing, though index/{generation:06}.json names it"),
                    _ => damage_reason(&error).ok_or(error)?,
                };
                self.unreadable.retain(|(g, _)| *g != generation);
                self.unreadable.push((generation, reason));
                Ok(None)
            }
        }
    }

    /// A generation's lineage record, `None` when it is missing or damaged (then listed).
    fn read_lineage(&mut self, store: &Store, generation: u32) -> Result<Option<LineageRecord>> {
        match store.get_lineage(generation) {
            Ok(record) => Ok(Some(record)),
            Err(Error::NotFound { .. }) => Ok(None),
            Err(error) => {
                let reason = damage_reason(&error).ok_or(error)?;
                self.damaged.push(Damaged { key: Key::lineage(generation)?.to_string(), reason });
                Ok(None)
            }
        }
    }

    /// Read the refusals, then the privates: those the index keeps and the journal after it,
    /// or (no index, or one without a journal position) the whole listing of `privates/`.
    fn read_privates(&mut self, store: &Store, base: Option<&IndexRecord>) -> Result<()> {
        self.read_refusals(store, base)?;
        for (key, kind) in store.non_objects(Area::Privates)? {
            self.damaged.push(Damaged { key, reason: format!("not an object but {kind}") });
        }
        let refused: BTreeSet<String> = self.refused.iter().map(|r| r.sha256.clone()).collect();
        let mut fused_in: BTreeMap<String, u32> = BTreeMap::new();
        for (generation, privates) in &self.fused {
            for sha in privates {
                fused_in.entry(sha.clone()).or_insert(*generation);
            }
        }
        match base.and_then(|index| index.journal.map(|position| (index, position))) {
            Some((index, position)) => self.read_journal(store, index, position, &fused_in, &refused)?,
            None => {
                // Entries up to this position name privates written before it: the listing
                // after it holds them.
                let journal = store.list(Area::Journal)?;
                self.journal = journal.iter().filter_map(|o| parse_journal_key(&o.key)).max().unwrap_or(0);
                self.privates = store
                    .list(Area::Privates)?
                    .into_iter()
                    .filter_map(|object| {
                        let sha256 = parse_private_key(&object.key)?.to_string();
                        Some(PrivateInfo {
                            fused_in: fused_in.get(sha256.as_str()).copied(),
                            refused: refused.contains(sha256.as_str()),
                            key: object.key,
                            sha256,
                            uploaded: object.last_modified,
                            size: object.size,
                        })
                    })
                    .collect();
                self.privates_count = self.privates.len() as u64;
            }
        }
        self.fused_count = self.fused_up_to(u32::MAX);
        Ok(())
    }

    /// The privates the index keeps and those of the journal after its position.
    fn read_journal(
        &mut self,
        store: &Store,
        index: &IndexRecord,
        position: u64,
        fused_in: &BTreeMap<String, u32>,
        refused: &BTreeSet<String>,
    ) -> Result<()> {
        let tail = store.read_journal_after(position)?;
        self.damaged.extend(tail.damaged);
        self.journal = tail.last;
        self.compact = true;
        self.base = (index.privates, index.fused_count, index.generation);
        let info = |sha256: &str, size: u64, uploaded: SystemTime| PrivateInfo {
            fused_in: fused_in.get(sha256).copied(),
            refused: refused.contains(sha256),
            key: Key::private(sha256).map_or_else(|_| String::new(), |k| k.to_string()),
            sha256: sha256.to_string(),
            uploaded,
            size,
        };
        let mut known: BTreeMap<String, PrivateInfo> = BTreeMap::new();
        for private in &index.unfused {
            known.insert(private.sha256.clone(), info(&private.sha256, private.size, parse_time(&private.uploaded)));
        }
        let mut new = 0;
        for entry in tail.entries {
            // A second entry of a private, or a late one of a private the index counted.
            if known.contains_key(&entry.sha256) || fused_in.get(&entry.sha256).is_some_and(|g| *g <= index.generation)
            {
                continue;
            }
            new += 1;
            known.insert(entry.sha256.clone(), info(&entry.sha256, entry.size, entry.uploaded_time()));
        }
        self.privates = known.into_values().collect();
        self.privates_count = index.privates + new;
        Ok(())
    }

    /// Privates fused by the generations up to `generation`: the index's count and those of
    /// the privates known by name fused after it.
    fn fused_up_to(&self, generation: u32) -> u64 {
        let (_, fused, after) = self.base;
        let later = self.privates.iter().filter(|p| p.fused_in.is_some_and(|g| g > after && g <= generation)).count();
        fused + later as u64
    }

    /// List the refusals; read the refusal records the index does not hold.
    fn read_refusals(&mut self, store: &Store, base: Option<&IndexRecord>) -> Result<()> {
        let indexed: BTreeMap<&str, &IndexedRefusal> =
            base.map(|b| b.refused.iter().map(|r| (r.sha256.as_str(), r)).collect()).unwrap_or_default();
        for object in store.list(Area::Refused)? {
            let Some(sha256) = parse_refused_key(&object.key) else { continue };
            let (size, modified_ns) = (object.size, nanos(object.last_modified));
            let refusal = match indexed.get(sha256) {
                Some(kept) if kept.size == size && kept.modified_ns == modified_ns => refusal_of(kept),
                _ => match store.get_refusal(sha256) {
                    Ok(refusal) => refusal,
                    Err(Error::NotFound { .. }) => continue,
                    Err(error) => {
                        let reason = damage_reason(&error).ok_or(error)?;
                        self.damaged.push(Damaged { key: object.key, reason });
                        continue;
                    }
                },
            };
            self.refusal_meta.push(IndexedRefusal {
                sha256: refusal.sha256.clone(),
                reason: refusal.reason.clone(),
                time: chrono::DateTime::<chrono::Utc>::from(refusal.time)
                    .to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
                damaged: refusal.damaged,
                size,
                modified_ns,
            });
            self.refused.push(refusal);
        }
        for (key, kind) in store.non_objects(Area::Refused)? {
            self.damaged.push(Damaged { key, reason: format!("not an object but {kind}") });
        }
        Ok(())
    }

    /// Write the index of the latest multiple of [`INDEX_EVERY`] after `after` and the damaged
    /// ones after it, then the hint.
    fn write_indexes(&mut self, store: &Store, after: u32) -> Result<()> {
        let Some(latest) = self.latest else { return Ok(()) };
        let newest = latest - latest % INDEX_EVERY;
        let mut targets: BTreeSet<u32> = self.damaged_indexes.iter().copied().filter(|g| *g > after).collect();
        if newest > after {
            targets.insert(newest);
        }
        // Only generations all known (present or damaged) up to the target are summarised.
        targets.retain(|target| *target <= latest);
        if !targets.is_empty() {
            // An index lists the damaged generations it summarises: every model is checked.
            self.read_models(store)?;
        }
        for &target in &targets {
            self.write_index(store, target)?;
        }
        let best = targets.last().copied().or(self.index);
        if let Some(best) = best {
            self.write_hint(store, best)?;
        }
        Ok(())
    }

    /// Write the index of `generation` from the books (create-only; a damaged one is replaced).
    fn write_index(&mut self, store: &Store, generation: u32) -> Result<()> {
        let later = u32::try_from(self.present_after.range(generation + 1..).count()).unwrap_or(u32::MAX);
        let record = IndexRecord {
            format: INDEX_FORMAT.to_string(),
            generation,
            key: Key::shared(generation)?.to_string(),
            generations: self.generations.saturating_sub(later),
            fused: self
                .fused
                .range(generation.saturating_sub(INDEX_EVERY) + 1..=generation)
                .map(|(g, p)| (*g, p.clone()))
                .collect(),
            unreadable: self.unreadable.iter().filter(|(g, _)| *g <= generation).cloned().collect(),
            unknown_lineage: self.unknown_lineage.iter().copied().filter(|g| *g <= generation).collect(),
            refused: self.refusal_meta.clone(),
            journal: Some(self.journal),
            privates: self.privates_count,
            fused_count: self.fused_up_to(generation),
            unfused: self
                .privates
                .iter()
                .filter(|p| p.fused_in.is_none_or(|g| g > generation))
                .map(|p| KnownPrivate {
                    sha256: p.sha256.clone(),
                    size: p.size,
                    uploaded: chrono::DateTime::<chrono::Utc>::from(p.uploaded)
                        .to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
                })
                .collect(),
        };
        match store.put_index(&record) {
            Ok(_) => {
                self.written.push(generation);
                Ok(())
            }
            Err(error) if damage_reason(&error).is_some() => Ok(()),
            Err(error) => Err(error),
        }
    }

    /// Point the hint at `generation`'s index unless it already names it.
    fn write_hint(&self, store: &Store, generation: u32) -> Result<()> {
        let current = store
            .get(&Key::index_hint(), MAX_HINT_BYTES)
            .ok()
            .and_then(|bytes| serde_json::from_slice::<Hint>(&bytes).ok())
            .map(|h| h.generation);
        if current.is_some_and(|g| g >= generation) {
            return Ok(());
        }
        let hint = Hint { format: INDEX_HINT_FORMAT.to_string(), generation, journal: self.journal };
        store.put_overwrite(&Key::index_hint(), serde_json::to_vec(&hint).expect("a hint serializes"))
    }
}

/// The generations of `area` (`shared/` or `lineage/`) after `after`, ascending (a listing
/// from `<area>/<after>`).
fn generations_after(store: &Store, area: Area, after: u32) -> Result<Vec<u32>> {
    let listing = if after == 0 || after > SORTED_UP_TO {
        store.list(area)?
    } else {
        store.list_after(area, &format!("{}/{after:0GENERATION_DIGITS$}.", area.prefix()), None)?
    };
    let parse = |key: &str| if area == Area::Shared { parse_shared_key(key) } else { parse_lineage_key(key) };
    let mut generations: Vec<u32> = listing.iter().filter_map(|o| parse(&o.key)).filter(|g| *g > after).collect();
    generations.sort_unstable();
    Ok(generations)
}

fn nanos(time: SystemTime) -> u64 {
    time.duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

fn parse_time(text: &str) -> SystemTime {
    chrono::DateTime::parse_from_rfc3339(text).map_or(SystemTime::UNIX_EPOCH, |t| t.with_timezone(&chrono::Utc).into())
}

fn refusal_of(kept: &IndexedRefusal) -> Refusal {
    let time = parse_time(&kept.time);
    Refusal {
        sha256: kept.sha256.clone(),
        key: Key::private(&kept.sha256).map_or_else(|_| String::new(), |k| k.to_string()),
        reason: kept.reason.clone(),
        time,
        damaged: kept.damaged,
    }
}

/// A page of the generation listing `lfrl cloud status` shows.
#[derive(Clone, Debug, Default)]
pub struct GenerationPage {
    /// The generations of the page that read, ascending.
    pub generations: Vec<GenerationInfo>,
    /// Those that did not, with the reason.
    pub unreadable: Vec<(u32, String)>,
    /// The first generation asked for.
    pub since: u32,
}

impl Books {
    /// The page of at most `limit` generations (`None`: all) from `since` on; without `since`,
    /// the latest `limit`. Reads the models of the page that the books did not.
    pub fn page(&self, store: &Store, since: Option<u32>, limit: Option<usize>) -> Result<GenerationPage> {
        let latest = self.latest.unwrap_or(0);
        let since = since.unwrap_or_else(|| match limit {
            Some(n) => latest.saturating_sub(u32::try_from(n).unwrap_or(u32::MAX)).saturating_add(1).max(1),
            None => 1,
        });
        let mut page = GenerationPage { since, ..GenerationPage::default() };
        let listing = if since <= 1 || since > SORTED_UP_TO {
            store.list(Area::Shared)?
        } else {
            store.list_after(Area::Shared, Key::shared(since - 1)?.as_str(), limit)?
        };
        let mut numbers: Vec<u32> =
            listing.iter().filter_map(|o| parse_shared_key(&o.key)).filter(|g| *g >= since).collect();
        for (key, _) in store.non_objects(Area::Shared)? {
            numbers.extend(parse_shared_key(&key).filter(|g| *g >= since));
        }
        numbers.sort_unstable();
        numbers.dedup();
        numbers.truncate(limit.unwrap_or(usize::MAX));
        for generation in numbers {
            if let Some(info) = self.recent.iter().find(|g| g.generation == generation) {
                page.generations.push(info.clone());
            } else if let Some((_, reason)) = self.unreadable.iter().find(|(g, _)| *g == generation) {
                page.unreadable.push((generation, reason.clone()));
            } else {
                match store.get_generation_info(generation) {
                    Ok((_, info)) => page.generations.push(info),
                    Err(error) => page.unreadable.push((generation, damage_reason(&error).ok_or(error)?)),
                }
            }
        }
        Ok(page)
    }
}

impl GenerationPage {
    /// The first and last generation of the page, if it has any.
    pub fn range(&self) -> Option<(u32, u32)> {
        let numbers = self.generations.iter().map(|g| g.generation).chain(self.unreadable.iter().map(|(g, _)| *g));
        numbers.fold(None, |range, g| match range {
            None => Some((g, g)),
            Some((first, last)) => Some((first.min(g), last.max(g))),
        })
    }

    /// The stored evaluations of the page's generations that read, and those that do not (a
    /// listing of `evals/` from the page's first generation, and a read of each).
    pub fn evaluations(&self, store: &Store) -> Result<(Vec<GenerationEvaluation>, Vec<Damaged>)> {
        let Some((first, last)) = self.range() else { return Ok((Vec::new(), Vec::new())) };
        let most = usize::try_from(last - first + 1).unwrap_or(usize::MAX);
        let listing = if first <= 1 || first > SORTED_UP_TO {
            store.list(Area::Evals)?
        } else {
            store.list_after(Area::Evals, Key::evaluation(first - 1)?.as_str(), Some(most))?
        };
        let in_page = |g: &u32| (first..=last).contains(g);
        let mut evaluations = Vec::new();
        let mut damaged = Vec::new();
        for object in listing {
            let Some(generation) = parse_evaluation_key(&object.key).filter(in_page) else { continue };
            match store.get_evaluation(generation) {
                Ok(evaluation) => evaluations.push(evaluation),
                Err(Error::NotFound { .. }) => {}
                Err(error) => damaged.push(Damaged { key: object.key, reason: damage_reason(&error).ok_or(error)? }),
            }
        }
        for (key, kind) in store.non_objects(Area::Evals)? {
            if parse_evaluation_key(&key).is_some_and(|g| in_page(&g)) {
                damaged.push(Damaged { key, reason: format!("not an object but {kind}") });
            }
        }
        Ok((evaluations, damaged))
    }
}

impl Store {
    /// The shared model of a generation, checked as [`Store::get_generation`], with what the
    /// store holds of it.
    pub fn get_generation_info(&self, generation: u32) -> Result<(ModelFile, GenerationInfo)> {
        let key = Key::shared(generation)?;
        let (bytes, object) = self.get_with_info(&key, MAX_MODEL_FILE_BYTES)?;
        let model = self.generation_from_bytes(generation, &bytes)?;
        let info = crate::state::generation_info(generation, &model, &object);
        Ok((model, info))
    }

    /// Store an index, create-only (one already there is kept unless it is damaged: then it
    /// is replaced).
    pub fn put_index(&self, record: &IndexRecord) -> Result<PutOutcome> {
        let key = Key::index(record.generation)?;
        let bytes = serde_json::to_vec(record).expect("an index serializes");
        let outcome = self.put_create(&key, bytes.clone())?;
        if outcome == PutOutcome::AlreadyExists
            && let Err(error) = self.get_index(record.generation)
        {
            damage_reason(&error).ok_or(error)?;
            self.delete(&key)?;
            return self.put_create(&key, bytes);
        }
        Ok(outcome)
    }

    /// The index of a generation, checked: it parses, names that generation, lists only hashes
    /// and no generation after its own; otherwise [`Error::Corrupt`].
    pub fn get_index(&self, generation: u32) -> Result<IndexRecord> {
        let key = Key::index(generation)?;
        let bytes = self.get(&key, MAX_INDEX_BYTES)?;
        let corrupt = |reason: String| Error::Corrupt { url: self.url().to_string(), key: key.to_string(), reason };
        let record: IndexRecord = serde_json::from_slice(&bytes).map_err(|e| corrupt(format!("not an index: {e}")))?;
        if record.format != INDEX_FORMAT
            || record.generation != generation
            || record.key != Key::shared(generation)?.as_str()
        {
            return Err(corrupt(format!(
                "it indexes {} (format {:?}), not the generation its key names",
                record.key, record.format
            )));
        }
        if record.fused.keys().chain(record.unknown_lineage.iter()).any(|g| *g > generation || *g == 0) {
            return Err(corrupt("it lists a generation after its own".to_string()));
        }
        let hashes = record
            .fused
            .values()
            .flatten()
            .chain(record.refused.iter().map(|r| &r.sha256))
            .chain(record.unfused.iter().map(|p| &p.sha256));
        if let Some(bad) = hashes.into_iter().find(|sha| check_sha256(sha).is_err()) {
            return Err(corrupt(format!("it lists {bad:?}, which is no sha256")));
        }
        Ok(record)
    }
}
