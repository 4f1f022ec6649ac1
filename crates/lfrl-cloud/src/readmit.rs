//! Lifting the evolver's refusals (`lfrl cloud readmit`): a refusal record
//! `refused/<sha256>.json` is removed, so the private is pending again and the next evolution
//! judges it as any other, with the settings it is given then (an arena file admission lacked,
//! `--trust`, other bars).
//!
//! Nothing else needs to change: the books list `refused/` at every reading and take a refusal
//! from an index only for a record still listed, and an index keeps a refused private among the
//! privates not fused, so a private whose record is gone is pending, whatever index was written
//! since its refusal.

use crate::books::Books;
use crate::layout::{Key, check_sha256};
use crate::models::Refusal;
use crate::store::Store;
use crate::{Error, Result};

/// Fewest hex digits of a prefix of a sha256 that [`Store::readmit`] takes.
pub const MIN_PREFIX_DIGITS: usize = 8;

/// What [`Store::readmit_all`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Readmission {
    /// The refusals lifted, in key order: their privates are pending again.
    pub lifted: Vec<Refusal>,
    /// The refusals left, each with why: of privates a generation fused (lifting them would not
    /// make them pending), or of privates the store does not hold.
    pub kept: Vec<(Refusal, String)>,
}

impl Store {
    /// Remove the refusal record of the private `sha256`, whatever the private is: the refusal
    /// that was lifted, `None` when there was none. A record that does not read is an error
    /// ([`Error::Corrupt`]; it does not count as a refusal, and the evolver writes it again).
    /// [`Store::readmit`] first checks that the private will then be pending.
    pub fn lift_refused(&self, sha256: &str) -> Result<Option<Refusal>> {
        let refusal = match self.get_refusal(sha256) {
            Ok(refusal) => refusal,
            Err(Error::NotFound { .. }) => return Ok(None),
            Err(error) => return Err(error),
        };
        self.delete(&Key::refused(sha256)?)?;
        Ok(Some(refusal))
    }

    /// Readmit refused privates: lift the refusal of each (its sha256, or the first
    /// [`MIN_PREFIX_DIGITS`] or more hex digits of one refused private's), so that the next
    /// evolution judges it again. Every one is checked before any is lifted: one that is not
    /// refused, a prefix of none or of several refused privates, and a private a generation
    /// fused are [`Error::Readmit`]; a malformed hash is [`Error::InvalidKey`]. The refusals
    /// lifted, in the order given (a private named twice once).
    pub fn readmit(&self, privates: &[&str]) -> Result<Vec<Refusal>> {
        let books = Books::read(self, false)?;
        let mut chosen: Vec<&Refusal> = Vec::new();
        for given in privates {
            let refusal = find_refusal(&books, given)?;
            if let Some(why) = not_pending(&books, &refusal.sha256) {
                return Err(Error::Readmit(format!(
                    "private {} {why}: lifting its refusal would not make it pending",
                    refusal.sha256
                )));
            }
            if !chosen.iter().any(|c| c.sha256 == refusal.sha256) {
                chosen.push(refusal);
            }
        }
        let mut lifted = Vec::with_capacity(chosen.len());
        for refusal in chosen {
            // Lifted by another in the meantime: nothing left to lift.
            lifted.extend(self.lift_refused(&refusal.sha256)?);
        }
        Ok(lifted)
    }

    /// Readmit every refused private that is then pending: lift its refusal. The refusals of
    /// privates a generation fused, or that the store does not hold, are left and listed.
    pub fn readmit_all(&self) -> Result<Readmission> {
        let books = Books::read(self, false)?;
        let mut readmission = Readmission::default();
        for refusal in &books.refused {
            match not_pending(&books, &refusal.sha256) {
                Some(why) => readmission.kept.push((refusal.clone(), why)),
                None => readmission.lifted.extend(self.lift_refused(&refusal.sha256)?),
            }
        }
        Ok(readmission)
    }
}

/// The refusal `given` names: a sha256 (any case) or a prefix of one refused private's.
fn find_refusal<'b>(books: &'b Books, given: &str) -> Result<&'b Refusal> {
    let text = given.to_ascii_lowercase();
    if check_sha256(&text).is_ok() {
        return books.refused.iter().find(|r| r.sha256 == text).ok_or_else(|| not_refused(books, &text));
    }
    if text.len() < MIN_PREFIX_DIGITS || text.len() > 64 || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(Error::InvalidKey(format!(
            "invalid sha256 {given:?}: expected 64 hex digits, or the first {MIN_PREFIX_DIGITS} or more of a refused private's"
        )));
    }
    let matching: Vec<&Refusal> = books.refused.iter().filter(|r| r.sha256.starts_with(&text)).collect();
    match matching.as_slice() {
        [one] => Ok(one),
        [] => {
            Err(Error::Readmit(format!("private {text}.. is not refused: no refused private's sha256 starts with it")))
        }
        many => {
            let names: Vec<String> =
                many.iter().map(|r| format!("{}..", &r.sha256[..(text.len() + 4).min(64)])).collect();
            Err(Error::Readmit(format!(
                "{text}.. starts the sha256 of {} refused privates ({}): give more digits",
                many.len(),
                names.join(", ")
            )))
        }
    }
}

/// `private <sha256> is not refused`, with what the books know of it.
fn not_refused(books: &Books, sha256: &str) -> Error {
    let record = Key::refused(sha256).map(|k| k.to_string()).unwrap_or_default();
    let known = books.privates.iter().find(|p| p.sha256 == sha256);
    let why = if let Some(damaged) = books.damaged.iter().find(|d| d.key == record) {
        format!(
            ": its record {record} is damaged ({}) and does not count; the next evolution judges it",
            damaged.reason
        )
    } else if let Some(generation) = fused_by(books, sha256) {
        format!(": it was fused by {generation}G")
    } else if known.is_some() {
        ": it is pending (the next evolution judges it)".to_string()
    } else {
        String::new()
    };
    Error::Readmit(format!("private {sha256} is not refused{why}"))
}

/// The generation the books know fused `sha256`, if any.
fn fused_by(books: &Books, sha256: &str) -> Option<u32> {
    let known = books.privates.iter().find(|p| p.sha256 == sha256).and_then(|p| p.fused_in);
    known.or_else(|| books.fused.iter().find(|(_, privates)| privates.iter().any(|s| s == sha256)).map(|(g, _)| *g))
}

/// Why the refused private `sha256` would not be pending once its refusal is lifted: a
/// generation fused it, or the store does not hold it; `None` when it would be.
fn not_pending(books: &Books, sha256: &str) -> Option<String> {
    if let Some(generation) = fused_by(books, sha256) {
        return Some(format!("was fused by {generation}G"));
    }
    if books.privates.iter().any(|p| p.sha256 == sha256) {
        return None;
    }
    // An index keeps every private not fused up to it, refused ones included.
    Some(match books.index.filter(|_| books.compact) {
        Some(index) => {
            format!("was fused by a generation up to {index}G (the index {index}G does not list it unfused)")
        }
        None => format!("is not in the store (no {})", Key::private(sha256).map(|k| k.to_string()).unwrap_or_default()),
    })
}
