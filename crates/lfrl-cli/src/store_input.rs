//! Model stores on the command line: `--store URL`, `--upload URL`, `--robot NAME`, and model
//! inputs that name a generation of a store (`URL@latest`, `URL@N`).

use std::path::Path;

use anyhow::{Context, Result, bail};
use lfrl_cloud::{Key, Store, UploadOutcome};
use lfrl_rl::{ModelFile, PrivateOrigin, Provenance};
use lfrl_sim::SimConfig;
use serde::Serialize;

/// Longest `--robot` name, in characters.
pub const MAX_ROBOT_CHARS: usize = 64;

/// Parse `--robot`: 1 to [`MAX_ROBOT_CHARS`] printable characters, no whitespace at either end.
pub fn parse_robot(text: &str) -> Result<String, String> {
    if text.is_empty() {
        return Err("a robot name cannot be empty".to_string());
    }
    if text.chars().count() > MAX_ROBOT_CHARS {
        return Err(format!("a robot name has at most {MAX_ROBOT_CHARS} characters, got {}", text.chars().count()));
    }
    // Control characters, and the invisible ones that reorder or hide text (U+202E, U+2028,
    // U+200B, ..): a name is shown in listings and must read as what it is.
    let invisible =
        |c: char| matches!(c, '\u{200B}'..='\u{200F}' | '\u{2028}'..='\u{202E}' | '\u{2060}'..='\u{206F}' | '\u{FEFF}');
    if let Some(c) = text.chars().find(|&c| c.is_control() || invisible(c)) {
        return Err(format!(
            "a robot name is printable text, got the invisible or control character {:?} in {:?}",
            c.escape_unicode().to_string(),
            text.escape_debug().to_string()
        ));
    }
    if text.trim() != text {
        return Err(format!("a robot name has no spaces at either end, got {text:?}"));
    }
    Ok(text.to_string())
}

/// `--robot`'s value parser: [`parse_robot`], whose refusal is the whole message (clap's own
/// would echo the raw value, escape characters and all).
#[derive(Clone, Copy, Debug)]
pub struct RobotName;

impl clap::builder::TypedValueParser for RobotName {
    type Value = String;

    fn parse_ref(
        &self,
        _cmd: &clap::Command,
        _arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<String, clap::Error> {
        let text = value.to_str().ok_or_else(|| {
            clap::Error::raw(clap::error::ErrorKind::InvalidUtf8, "--robot: a robot name is UTF-8 text\n")
        })?;
        parse_robot(text)
            .map_err(|reason| clap::Error::raw(clap::error::ErrorKind::InvalidValue, format!("--robot: {reason}\n")))
    }
}

/// A generation of a store: the latest one, or a number.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Generation {
    /// The highest generation present.
    Latest,
    /// Generation N (1 is 1G).
    Number(u32),
}

/// Parse `latest` or a generation number (1 or more).
pub fn parse_generation(text: &str) -> Result<Generation, String> {
    if text == "latest" {
        return Ok(Generation::Latest);
    }
    if text.is_empty() || !text.bytes().all(|b| b.is_ascii_digit()) {
        return Err(format!("a generation is `latest` or a number such as 3, got {text:?}"));
    }
    match text.parse::<u32>() {
        Ok(0) => Err("generations start at 1 (1G)".to_string()),
        Ok(n) => Ok(Generation::Number(n)),
        Err(_) => Err(format!("generation {text} is too large")),
    }
}

/// A model input that names a generation of a store: `URL@latest` or `URL@N`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoreModel {
    /// The store's address.
    pub url: String,
    /// Which generation.
    pub generation: Generation,
}

/// The store generation a model input names, if it names one: an existing file wins;
/// otherwise `X@latest` or `X@<digits>` is generation of the store at `X`. Anything else is a
/// file path (`None`).
pub fn store_model(input: &Path) -> Option<Result<StoreModel>> {
    if input.is_file() {
        return None;
    }
    let text = input.to_str()?;
    let (url, suffix) = text.rsplit_once('@')?;
    if url.is_empty() || !(suffix == "latest" || (!suffix.is_empty() && suffix.bytes().all(|b| b.is_ascii_digit()))) {
        return None;
    }
    Some(
        parse_generation(suffix)
            .map(|generation| StoreModel { url: url.to_string(), generation })
            // Not the address itself: it is checked for credentials only when opened.
            .map_err(|reason| anyhow::anyhow!("store address ending in @{suffix}: {reason}")),
    )
}

/// A generation read from a store, checked ([`Store::get_generation`]: it loads, all values
/// finite, and is the shared model of that generation).
pub struct Fetched {
    /// Its generation number.
    pub generation: u32,
    /// `shared/<NNNNNN>.st`.
    pub key: Key,
    /// The model.
    pub model: ModelFile,
    /// The object's bytes, as stored.
    pub bytes: Vec<u8>,
}

/// Read a generation of `store`; a clear error when the store has none yet or not that one.
pub fn fetch_generation(store: &Store, which: Generation, latest_hint: &str) -> Result<Fetched> {
    let url = store.url();
    let generations = store.generations()?;
    let Some(&latest) = generations.last() else {
        bail!("the store {url} has no shared model yet; `lfrl cloud evolve --store {url}` makes 1G");
    };
    let generation = match which {
        Generation::Latest => latest,
        Generation::Number(n) if generations.binary_search(&n).is_ok() => n,
        Generation::Number(n) => {
            let has = match generations.as_slice() {
                [only] => format!("only {only}G"),
                [first, .., last] if usize::try_from(last - first).is_ok_and(|span| span + 1 == generations.len()) => {
                    format!("{first}G..{last}G")
                }
                many => format!("{} generations", many.len()),
            };
            bail!("the store {url} has no generation {n}: it has {has}; the latest is {latest} ({latest_hint})");
        }
    };
    let (model, bytes) = store.get_generation(generation)?;
    Ok(Fetched { generation, key: Key::shared(generation)?, model, bytes })
}

/// A model input of `train` / `transfer`: a model file, or `URL@latest` / `URL@N` (downloaded
/// and checked). Either must fit the simulator. Gives the model and its name for the trained
/// model's lineage: the path as given, or `URL@N` with the generation resolved.
///
/// `empty_is_none`: `URL@latest` of a store without a generation yet (the first robot of a
/// fleet) gives `None` and a warning instead of an error.
pub fn load_model_input(input: &Path, sim: &SimConfig, empty_is_none: bool) -> Result<Option<(ModelFile, String)>> {
    let Some(address) = store_model(input) else {
        return Ok(Some((crate::inputs::load_model(input, sim)?, input.display().to_string())));
    };
    let address = address?;
    check_lasting("the store of", &address.url)?;
    let scratch_if_empty = empty_is_none && address.generation == Generation::Latest;
    // A missing local folder is a typo, not an empty fleet: only an S3 prefix (which exists
    // once something is written under it) may be missing for `@latest`.
    let is_s3 = address.url.to_ascii_lowercase().starts_with("s3://");
    let store = match Store::open(&address.url) {
        Err(lfrl_cloud::Error::NoStore { .. }) if scratch_if_empty && is_s3 => None,
        store => Some(store?),
    };
    let empty = match &store {
        Some(store) => scratch_if_empty && store.latest_generation()?.is_none(),
        None => true,
    };
    let (Some(store), false) = (store, empty) else {
        eprintln!("warning: {} has no shared model yet; training starts from scratch", address.url);
        return Ok(None);
    };
    let fetched = fetch_generation(&store, address.generation, &format!("{}@latest", address.url))?;
    let name = format!("{}@{}", store.url(), fetched.generation);
    fetched
        .model
        .check_compatible(&lfrl_rl::obs_spec(sim), &lfrl_rl::action_spec())
        .with_context(|| format!("cannot use model {name} ({})", fetched.key))?;
    Ok(Some((fetched.model, name)))
}

/// Record `robot` as the robot that trained `model` (a model without lineage becomes a private
/// one). Refused for a shared model, and for a private one that records another robot.
pub fn set_robot(model: &mut ModelFile, robot: &str, name: &str) -> Result<()> {
    match &mut model.meta.provenance {
        Provenance::Private(private) => match &private.robot {
            Some(recorded) if recorded != robot => {
                bail!("{name} records robot {recorded:?}; --robot {robot:?} would replace it")
            }
            _ => private.robot = Some(robot.to_string()),
        },
        Provenance::Unrecorded => {
            model.meta.provenance =
                Provenance::Private(PrivateOrigin { robot: Some(robot.to_string()), ..PrivateOrigin::default() });
        }
        Provenance::Shared(_) => bail!("{name} is a shared model: upload and --robot are for private models"),
    }
    Ok(())
}

/// One upload, as `--json` prints it.
#[derive(Serialize)]
pub struct UploadRecord {
    /// The file uploaded (or the trained model's file).
    pub file: String,
    /// `privates/<sha256>.st`.
    pub key: String,
    /// SHA-256 of the model's tensor data.
    pub sha256: String,
    /// Whether this upload wrote it (`false`: it was there already).
    pub new: bool,
    /// The robot the stored copy's lineage records, if any (when it was there already: that
    /// copy's, which the store keeps).
    pub robot: Option<String>,
    /// The robot this upload's model records, when it is not the stored copy's.
    pub robot_not_recorded: Option<String>,
    /// Why the store's copy was replaced (it was damaged), if it was.
    pub repaired: Option<String>,
    /// Whether the evolver's refusal of the private was lifted.
    pub lifted: bool,
}

impl UploadRecord {
    /// The record of `outcome`, the upload of `model` from `file`.
    pub fn new(file: &Path, model: &ModelFile, outcome: UploadOutcome) -> UploadRecord {
        let asked = model.meta.provenance.private().and_then(|private| private.robot.clone());
        let robot = if outcome.new { asked.clone() } else { outcome.stored_robot };
        UploadRecord {
            file: file.display().to_string(),
            key: outcome.key.to_string(),
            sha256: outcome.sha256,
            new: outcome.new,
            robot_not_recorded: asked.filter(|asked| robot.as_ref() != Some(asked)),
            robot,
            repaired: outcome.repaired,
            lifted: outcome.lifted,
        }
    }

    /// `runs/a.st: privates/<sha256>.st (new)`, or `(already there)`, with the robot the
    /// stored copy records, a replaced damaged copy and a lifted refusal.
    pub fn line(&self) -> String {
        let mut words = vec![match (&self.repaired, self.new) {
            (Some(reason), _) => format!("new: replaced a damaged copy ({reason})"),
            (None, true) => "new".to_string(),
            (None, false) => "already there".to_string(),
        }];
        match (&self.robot, self.new) {
            (Some(robot), false) if self.robot_not_recorded.is_some() => {
                words.push(format!("the stored copy's robot {robot}"));
            }
            (Some(robot), _) => words.push(format!("robot {robot}")),
            (None, false) if self.robot_not_recorded.is_some() => {
                words.push("the stored copy records no robot".to_string());
            }
            (None, _) => {}
        }
        if let Some(asked) = &self.robot_not_recorded {
            words.push(format!("robot {asked} not recorded: the store keeps the first copy"));
        }
        if self.lifted {
            words.push("its refusal lifted: the evolver judges it again".to_string());
        }
        format!("{}: {} ({})", self.file, self.key, words.join(", "))
    }
}

/// Refuse `memory://` where nothing would survive: every `lfrl` command but the experiments runs
/// in one process, so a memory store is gone when the command exits (`--store memory://` on
/// `upload` reported "new" and lost the model).
pub fn check_lasting(flag: &str, url: &str) -> Result<()> {
    if url.to_ascii_lowercase().starts_with("memory://") {
        bail!("{flag} {url} keeps nothing after this command exits: give a folder or s3://bucket/prefix");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    #[test]
    fn robot_names_are_short_printable_and_trimmed() {
        assert_eq!(parse_robot("tb3-a").unwrap(), "tb3-a");
        assert_eq!(parse_robot("robot 7 (lab)").unwrap(), "robot 7 (lab)");
        assert!(parse_robot("").unwrap_err().contains("empty"));
        assert!(parse_robot(&"r".repeat(65)).unwrap_err().contains("at most 64"));
        assert!(parse_robot("a\nb").unwrap_err().contains("control character"));
        assert!(parse_robot(" a").unwrap_err().contains("either end"));
    }

    #[test]
    fn store_addresses_and_paths_are_told_apart() {
        let at = |url: &str, generation| Some(StoreModel { url: url.to_string(), generation });
        let parse = |text: &str| store_model(Path::new(text)).map(|r| r.unwrap());
        assert_eq!(parse("s3://fleet/lab@latest"), at("s3://fleet/lab", Generation::Latest));
        assert_eq!(parse("runs/store@3"), at("runs/store", Generation::Number(3)));
        assert_eq!(parse("file:///x/s@12"), at("file:///x/s", Generation::Number(12)));
        for path in ["model.st", "a@b.st", "x@", "@3", "x@3a", "x@Latest"] {
            assert_eq!(parse(path), None, "{path}");
        }
        let error = store_model(Path::new("s@0")).unwrap().unwrap_err().to_string();
        assert!(error.contains("generations start at 1"), "{error}");
        // An existing file wins.
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("m@3");
        std::fs::write(&file, b"x").unwrap();
        assert!(store_model(&file).is_none());
    }

    #[test]
    fn the_help_states_the_library_timeout() {
        assert_eq!(lfrl_cloud::OPERATION_TIMEOUT, std::time::Duration::from_secs(15), "update the --help texts");
    }
}
