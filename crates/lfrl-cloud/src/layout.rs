//! Object keys of a store: built only from SHA-256 hashes and generation numbers.

use std::fmt;

use crate::{Error, Result};

/// Key of the store's marker object, `{"format":"lfrl-store","version":1}`.
pub const MARKER_KEY: &str = "store.json";
/// `format` of the marker object.
pub const STORE_FORMAT: &str = "lfrl-store";
/// Store layout version this build writes and reads.
pub const STORE_VERSION: u32 = 1;

/// Name of a seed's lifelong loop record in `results/` ([`Key::loop_results`]).
pub const LOOP_RESULTS: &str = "lifelong.json";
/// Name of the claim a lifelong loop writes in `results/` before it starts ([`Key::loop_claim`]).
pub const LOOP_CLAIM: &str = "lifelong-claim.json";

/// Digits of a shared model's key: `shared/000001.st` is generation 1. Larger generations
/// take more digits (`shared/1000000.st`).
pub const GENERATION_DIGITS: usize = 6;

/// Digits of a journal entry's key: `journal/000000000001.json` is the first.
pub const JOURNAL_DIGITS: usize = 12;
/// The highest journal sequence (12 digits).
pub const MAX_JOURNAL_SEQUENCE: u64 = 999_999_999_999;

/// The folders of a store, as [`Store::list`](crate::Store::list) takes them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Area {
    /// `privates/`: uploaded private models, `<sha256>.st`.
    Privates,
    /// `shared/`: shared models, `<NNNNNN>.st`.
    Shared,
    /// `refused/`: the evolver's records of privates it refused, `<sha256>.json`.
    Refused,
    /// `evals/`: greedy evaluations of generations, `<NNNNNN>.json`.
    Evals,
    /// `lineage/`: what each generation fused, `<NNNNNN>.json`, written after it is published.
    Lineage,
    /// `index/`: the store's bookkeeping up to a generation, `<NNNNNN>.json`, and the hint
    /// `latest.json` naming the newest.
    Index,
    /// `results/`: an experiment's results kept beside the models it made, for a sharded
    /// experiment's `--collect`: `lifelong.json` (a seed's lifelong loop), `test-<NNNNNN>.json`
    /// (a test run), `transfer-<NNNNNN>.json` (a transfer run), `<sha256>.st` (a run's model that is no private). The evolver never reads it.
    Results,
    /// `journal/`: one entry per private uploaded, `<NNNNNNNNNNNN>.json`, numbered in upload
    /// order without gaps ([`Key::journal`]).
    Journal,
    /// `robots/`: the robots the store enrolls, `<NAME>.json` each with the robot's public key
    /// ([`Key::enrollment`]); written by whoever administers the store. A store with none is open.
    Robots,
    /// `signatures/`: the robots' signatures of their privates, `<sha256>.json` beside
    /// `privates/<sha256>.st` ([`Key::signature`]).
    Signatures,
}

impl Area {
    /// The key prefix, without the trailing `/`: `privates`, `shared`, `refused`, `evals`, `lineage`,
    /// `index`, `results`, `journal`, `robots` or `signatures`.
    pub fn prefix(self) -> &'static str {
        match self {
            Area::Privates => "privates",
            Area::Shared => "shared",
            Area::Refused => "refused",
            Area::Evals => "evals",
            Area::Lineage => "lineage",
            Area::Index => "index",
            Area::Results => "results",
            Area::Journal => "journal",
            Area::Robots => "robots",
            Area::Signatures => "signatures",
        }
    }
}

/// The key of an object of the layout. It can only be built from a validated hash or
/// generation number, so no user-supplied path ever becomes a key.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Key(String);

impl Key {
    /// `privates/<sha256>.st`, the private model whose tensor data has this hash.
    pub fn private(sha256: &str) -> Result<Key> {
        check_sha256(sha256)?;
        Ok(Key(format!("{}/{sha256}.st", Area::Privates.prefix())))
    }

    /// `shared/<NNNNNN>.st`, the shared model of a generation (1 is 1G; 0 is refused).
    pub fn shared(generation: u32) -> Result<Key> {
        generation_key(Area::Shared, generation, ".st")
    }

    /// `evals/<NNNNNN>.json`, the evaluation of a generation (numbered as [`Key::shared`]).
    pub fn evaluation(generation: u32) -> Result<Key> {
        generation_key(Area::Evals, generation, ".json")
    }

    /// `lineage/<NNNNNN>.json`, the record of what a generation fused (numbered as
    /// [`Key::shared`]).
    pub fn lineage(generation: u32) -> Result<Key> {
        generation_key(Area::Lineage, generation, ".json")
    }

    /// `index/<NNNNNN>.json`, the bookkeeping of the store up to a generation (numbered as
    /// [`Key::shared`]).
    pub fn index(generation: u32) -> Result<Key> {
        generation_key(Area::Index, generation, ".json")
    }

    /// `index/latest.json`, the hint naming the newest index (overwritten; only a hint).
    pub fn index_hint() -> Key {
        Key(format!("{}/{INDEX_HINT_NAME}", Area::Index.prefix()))
    }

    /// `journal/<NNNNNNNNNNNN>.json`, entry `sequence` of the upload journal (1 is the first;
    /// [`JOURNAL_DIGITS`] digits, so keys sort as the sequence does).
    pub fn journal(sequence: u64) -> Result<Key> {
        if sequence == 0 || sequence > MAX_JOURNAL_SEQUENCE {
            return Err(Error::InvalidKey(format!("invalid journal sequence {sequence}: 1 to {MAX_JOURNAL_SEQUENCE}")));
        }
        Ok(Key(format!("{}/{sequence:0JOURNAL_DIGITS$}.json", Area::Journal.prefix())))
    }

    /// `refused/<sha256>.json`, the record of why the evolver refused the private of that hash.
    pub fn refused(sha256: &str) -> Result<Key> {
        check_sha256(sha256)?;
        Ok(Key(format!("{}/{sha256}.json", Area::Refused.prefix())))
    }

    /// `robots/<NAME>.json`, the enrollment of robot `robot` ([`check_enrolled_name`]: letters,
    /// digits, `.`, `_` and `-`, so that the name is the key as it stands).
    pub fn enrollment(robot: &str) -> Result<Key> {
        check_enrolled_name(robot)?;
        Ok(Key(format!("{}/{robot}.json", Area::Robots.prefix())))
    }

    /// `signatures/<sha256>.json`, the signature of the private `privates/<sha256>.st`.
    pub fn signature(sha256: &str) -> Result<Key> {
        check_sha256(sha256)?;
        Ok(Key(format!("{}/{sha256}.json", Area::Signatures.prefix())))
    }

    /// `results/lifelong.json`, the record of a seed's lifelong loop, written when it ended.
    pub fn loop_results() -> Key {
        Key(format!("{}/{LOOP_RESULTS}", Area::Results.prefix()))
    }

    /// `results/lifelong-claim.json`, written create-only by a lifelong loop before its first
    /// upload: of two loops started on one store at once, only the one that wrote it goes on.
    pub fn loop_claim() -> Key {
        Key(format!("{}/{LOOP_CLAIM}", Area::Results.prefix()))
    }

    /// `results/test-<NNNNNN>.json`, the record of test run `index` (0-based, of the
    /// experiment's test runs in their order; [`GENERATION_DIGITS`] digits or more).
    pub fn test_results(index: u32) -> Key {
        Key(format!("{}/test-{index:0width$}.json", Area::Results.prefix(), width = GENERATION_DIGITS))
    }

    /// `results/transfer-<NNNNNN>.json`, the record of Fig. 8's transfer run `index` (0-based,
    /// of the experiment's transfer runs in their order; [`GENERATION_DIGITS`] digits or more).
    pub fn transfer_results(index: u32) -> Key {
        Key(format!("{}/transfer-{index:0width$}.json", Area::Results.prefix(), width = GENERATION_DIGITS))
    }

    /// `results/<sha256>.st`, a model an experiment trained that is no private (a generic run's,
    /// a test run's), by the hash of its tensor data.
    pub fn results_model(sha256: &str) -> Result<Key> {
        check_sha256(sha256)?;
        Ok(Key(format!("{}/{sha256}.st", Area::Results.prefix())))
    }

    /// `store.json`, the marker object.
    pub fn marker() -> Key {
        Key(MARKER_KEY.to_string())
    }

    /// The key as the store names the object, e.g. `shared/000001.st`.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

fn generation_key(area: Area, generation: u32, extension: &str) -> Result<Key> {
    if generation == 0 {
        return Err(Error::InvalidKey("invalid generation 0: generations start at 1".to_string()));
    }
    Ok(Key(format!("{}/{generation:0width$}{extension}", area.prefix(), width = GENERATION_DIGITS)))
}

/// Whether `text` is a SHA-256 as keys (and lineage) hold it: 64 lowercase hex digits.
pub use lfrl_rl::provenance::is_sha256;

/// Refuse anything but 64 lowercase hex digits.
pub fn check_sha256(text: &str) -> Result<()> {
    if is_sha256(text) {
        Ok(())
    } else {
        Err(Error::InvalidKey(format!("invalid sha256 {text:?}: expected 64 lowercase hex digits")))
    }
}

/// Refuse a robot name a store cannot enroll: one [`parse_robot`](crate::parse_robot) refuses,
/// or one with other characters than ASCII letters, digits, `.`, `_` and `-`, or starting
/// with `.` (its enrollment's key is `robots/<NAME>.json`, the name as it stands).
pub fn check_enrolled_name(robot: &str) -> Result<()> {
    crate::parse_robot(robot).map_err(Error::InvalidKey)?;
    let allowed = robot.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'));
    if !allowed || robot.starts_with('.') {
        return Err(Error::InvalidKey(format!(
            "robot {robot:?} cannot be enrolled: an enrolled robot's name has ASCII letters, digits, '.', '_' and '-' only, and does not start with '.'"
        )));
    }
    Ok(())
}

/// The robot in a key of `robots/` (`robots/<NAME>.json`), `None` for any other key.
pub fn parse_enrollment_key(key: &str) -> Option<&str> {
    let name = key.strip_prefix(Area::Robots.prefix())?.strip_prefix('/')?.strip_suffix(".json")?;
    check_enrolled_name(name).is_ok().then_some(name)
}

/// The hash in a key of `signatures/` (`signatures/<sha256>.json`), `None` for any other key.
pub fn parse_signature_key(key: &str) -> Option<&str> {
    parse_hash_key(key, Area::Signatures, ".json")
}

/// The hash in a key of `privates/` (`privates/<sha256>.st`), `None` for any other key.
pub fn parse_private_key(key: &str) -> Option<&str> {
    parse_hash_key(key, Area::Privates, ".st")
}

/// The hash in a key of `refused/` (`refused/<sha256>.json`), `None` for any other key.
pub fn parse_refused_key(key: &str) -> Option<&str> {
    parse_hash_key(key, Area::Refused, ".json")
}

/// The generation in a key of `shared/` as [`Key::shared`] writes it (`shared/000012.st` is
/// 12), `None` for any other key (`shared/12.st`, `shared/000000.st`, `shared/x.st`).
pub fn parse_shared_key(key: &str) -> Option<u32> {
    parse_generation_key(key, Area::Shared, ".st")
}

/// The generation in a key of `evals/` as [`Key::evaluation`] writes it (`evals/000012.json`
/// is 12), `None` for any other key.
pub fn parse_evaluation_key(key: &str) -> Option<u32> {
    parse_generation_key(key, Area::Evals, ".json")
}

/// The generation in a key of `lineage/` as [`Key::lineage`] writes it, `None` for any other key.
pub fn parse_lineage_key(key: &str) -> Option<u32> {
    parse_generation_key(key, Area::Lineage, ".json")
}

/// The generation in a key of `index/` as [`Key::index`] writes it, `None` for any other key
/// (the hint `index/latest.json` included).
pub fn parse_index_key(key: &str) -> Option<u32> {
    parse_generation_key(key, Area::Index, ".json")
}

/// The sequence in a key of `journal/` as [`Key::journal`] writes it, `None` for any other key.
pub fn parse_journal_key(key: &str) -> Option<u64> {
    let digits = key.strip_prefix(Area::Journal.prefix())?.strip_prefix('/')?.strip_suffix(".json")?;
    if digits.len() != JOURNAL_DIGITS || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok().filter(|s| *s > 0)
}

/// Name of the index hint in `index/`.
const INDEX_HINT_NAME: &str = "latest.json";

/// Whether `key` is a key of the layout (the marker, a private, a generation, a refusal, an
/// evaluation, a lineage record, an index, a journal entry, an enrollment, a signature, a result).
pub fn is_layout_key(key: &str) -> bool {
    key == MARKER_KEY
        || parse_private_key(key).is_some()
        || parse_refused_key(key).is_some()
        || parse_shared_key(key).is_some()
        || parse_evaluation_key(key).is_some()
        || parse_lineage_key(key).is_some()
        || parse_index_key(key).is_some()
        || key == Key::index_hint().as_str()
        || parse_journal_key(key).is_some()
        || parse_enrollment_key(key).is_some()
        || parse_signature_key(key).is_some()
        || is_results_key(key)
}

/// Whether `key` is a key of `results/` as [`Key::loop_results`], [`Key::loop_claim`], [`Key::test_results`],
/// [`Key::transfer_results`] and [`Key::results_model`] write them.
pub fn is_results_key(key: &str) -> bool {
    let Some(name) = key.strip_prefix(Area::Results.prefix()).and_then(|k| k.strip_prefix('/')) else {
        return false;
    };
    if name == LOOP_RESULTS || name == LOOP_CLAIM {
        return true;
    }
    if let Some(index) = name.strip_prefix("test-").and_then(|n| n.strip_suffix(".json")) {
        return index.bytes().all(|b| b.is_ascii_digit())
            && index.parse::<u32>().is_ok_and(|i| Key::test_results(i).as_str() == key);
    }
    if let Some(index) = name.strip_prefix("transfer-").and_then(|n| n.strip_suffix(".json")) {
        return index.bytes().all(|b| b.is_ascii_digit())
            && index.parse::<u32>().is_ok_and(|i| Key::transfer_results(i).as_str() == key);
    }
    parse_hash_key(key, Area::Results, ".st").is_some()
}

fn parse_generation_key(key: &str, area: Area, extension: &str) -> Option<u32> {
    let digits = key.strip_prefix(area.prefix())?.strip_prefix('/')?.strip_suffix(extension)?;
    if !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let generation: u32 = digits.parse().ok()?;
    (generation_key(area, generation, extension).ok()?.as_str() == key).then_some(generation)
}

fn parse_hash_key<'k>(key: &'k str, area: Area, extension: &str) -> Option<&'k str> {
    let hash = key.strip_prefix(area.prefix())?.strip_prefix('/')?.strip_suffix(extension)?;
    is_sha256(hash).then_some(hash)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HASH: &str = "0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef";

    #[test]
    fn keys_are_built_from_hashes_and_generations_only() {
        assert_eq!(Key::private(HASH).unwrap().as_str(), format!("privates/{HASH}.st"));
        assert_eq!(Key::refused(HASH).unwrap().as_str(), format!("refused/{HASH}.json"));
        assert_eq!(Key::shared(1).unwrap().as_str(), "shared/000001.st");
        assert_eq!(Key::shared(123_456).unwrap().as_str(), "shared/123456.st");
        assert_eq!(Key::shared(1_234_567).unwrap().as_str(), "shared/1234567.st");
        for bad in ["", "../../etc/passwd", &HASH.to_uppercase(), &HASH[1..], &format!("{HASH}0"), "privates/x"] {
            let error = Key::private(bad).unwrap_err().to_string();
            assert!(error.contains("expected 64 lowercase hex digits"), "{error}");
            assert!(Key::refused(bad).is_err());
        }
        let mut slash = HASH.to_string();
        slash.replace_range(10..11, "/");
        assert!(Key::private(&slash).is_err());
        assert!(Key::shared(0).unwrap_err().to_string().contains("generations start at 1"));
    }

    #[test]
    fn keys_parse_back_and_strays_do_not() {
        for generation in [1, 9, 10, 999_999, 1_000_000, u32::MAX] {
            assert_eq!(parse_shared_key(Key::shared(generation).unwrap().as_str()), Some(generation));
        }
        for stray in [
            "shared/1.st",
            "shared/000000.st",
            "shared/0000001.st",
            "shared/00001x.st",
            "shared/000001.st.tmp",
            "shared/+00001.st",
            "shared/sub/000001.st",
            "privates/000001.st",
            "shared/99999999999.st",
        ] {
            assert_eq!(parse_shared_key(stray), None, "{stray}");
        }
        assert_eq!(parse_private_key(&format!("privates/{HASH}.st")), Some(HASH));
        assert_eq!(parse_private_key(&format!("privates/{HASH}.json")), None);
        assert_eq!(parse_private_key(&format!("refused/{HASH}.st")), None);
        assert_eq!(parse_refused_key(&format!("refused/{HASH}.json")), Some(HASH));
        assert_eq!(Key::evaluation(3).unwrap().as_str(), "evals/000003.json");
        assert!(Key::evaluation(0).is_err());
        for generation in [1, 12, 1_000_000, u32::MAX] {
            assert_eq!(parse_evaluation_key(Key::evaluation(generation).unwrap().as_str()), Some(generation));
        }
        for stray in ["evals/1.json", "evals/000000.json", "evals/000001.st", "shared/000001.json", "evals/x.json"] {
            assert_eq!(parse_evaluation_key(stray), None, "{stray}");
        }
        assert_eq!(parse_private_key(&format!("privates/{}.st", HASH.to_uppercase())), None);
    }

    #[test]
    fn results_keys_are_fixed_names_numbers_and_hashes() {
        assert_eq!(Key::loop_results().as_str(), "results/lifelong.json");
        assert_eq!(Key::test_results(7).as_str(), "results/test-000007.json");
        assert_eq!(Key::transfer_results(7).as_str(), "results/transfer-000007.json");
        assert_eq!(Key::results_model(HASH).unwrap().as_str(), format!("results/{HASH}.st"));
        assert!(Key::results_model("../x").is_err());
        for key in [
            "results/lifelong.json",
            "results/test-000000.json",
            "results/test-1234567.json",
            "results/transfer-000003.json",
        ] {
            assert!(is_layout_key(key), "{key}");
        }
        for stray in [
            "results/test-1.json",
            "results/test-00000x.json",
            "results/x.json",
            "results/lifelong.st",
            "results/transfer-1.json",
        ] {
            assert!(!is_results_key(stray), "{stray}");
        }
    }

    #[test]
    fn enrollment_and_signature_keys_are_names_and_hashes() {
        assert_eq!(Key::enrollment("tb3-a").unwrap().as_str(), "robots/tb3-a.json");
        assert_eq!(Key::signature(HASH).unwrap().as_str(), format!("signatures/{HASH}.json"));
        assert_eq!(parse_enrollment_key("robots/tb3-a.json"), Some("tb3-a"));
        assert_eq!(parse_signature_key(&format!("signatures/{HASH}.json")), Some(HASH));
        for bad in ["", "a/b", "../x", ".hidden", "robot 7", "r\u{e9}", "a\nb", &"r".repeat(65)] {
            assert!(Key::enrollment(bad).is_err(), "{bad:?}");
        }
        for stray in ["robots/a b.json", "robots/.x.json", "robots/a.st", "robots/sub/a.json", "signatures/x.json"] {
            assert!(!is_layout_key(stray), "{stray}");
        }
        assert!(is_layout_key("robots/tb3-a.json") && is_layout_key(&format!("signatures/{HASH}.json")));
        assert!(Key::signature("../x").is_err());
    }
}
