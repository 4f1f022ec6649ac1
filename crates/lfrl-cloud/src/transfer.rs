//! A robot's side of a store, as `lfrl upload` / `lfrl download` and Python's `lfrl.upload` /
//! `lfrl.download` do it: one code path, so a model is checked, and an error worded, the same
//! way in both.
//!
//! - Upload: [`PrivateUpload::read`] reads and checks each file (it loads, is not a shared
//!   model, records the robot given), [`plan_upload`] checks them against each other and the
//!   store before anything is written (a folder that does not exist yet is created only by
//!   [`UploadPlan::run`]), and [`UploadPlan::run`] uploads them ([`Store::upload_private`]).
//! - Download: [`download_generation`] reads the latest or a numbered generation, checked.
//!
//! The messages name the caller's parameters through [`Wording`]: `--store` on the command line,
//! `store` in Python.

use std::path::Path;

use lfrl_rl::{MAX_MODEL_FILE_BYTES, ModelFile, PrivateOrigin, Provenance};
use serde::Serialize;

use crate::{Enrollments, Error, Key, RobotKey, Store, UploadOutcome};

/// How a caller names its parameters in messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Wording {
    /// The store's parameter, e.g. `--store`.
    pub store: &'static str,
    /// The robot's parameter, e.g. `--robot`.
    pub robot: &'static str,
    /// How to ask for the latest generation, e.g. `--generation latest`.
    pub latest: &'static str,
    /// When a `memory://` store is gone, e.g. `this command exits`.
    pub lifetime: &'static str,
    /// How to sign an upload, e.g. `--key`.
    pub key: &'static str,
}

impl Wording {
    /// The `lfrl` command line's flags.
    pub const CLI: Wording = Wording {
        store: "--store",
        robot: "--robot",
        latest: "--generation latest",
        lifetime: "this command exits",
        key: "--key",
    };
    /// Python's keywords (`lfrl.upload`, `lfrl.download`).
    pub const PYTHON: Wording = Wording {
        store: "store",
        robot: "robot",
        latest: "generation=None",
        lifetime: "this call returns",
        key: "a robot's key (`lfrl upload --key`; lfrl.upload does not sign)",
    };
}

/// Why an upload or a download did not happen. Messages are one line and name the file or the
/// store (never credentials: a store's address is shown as [`Store::url`] gives it).
#[derive(Debug, thiserror::Error)]
pub enum TransferError {
    /// A model file that could not be read (missing, not a regular file, too large).
    #[error("cannot upload {file}: {reason}")]
    Unreadable {
        /// The file, as given.
        file: String,
        /// Why.
        reason: String,
    },
    /// A file that is not a valid model file (truncated, foreign, a non-finite value).
    #[error("cannot upload {file}: not a valid model file: {reason}")]
    InvalidModel {
        /// The file, as given.
        file: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A shared model given as a private one.
    #[error("cannot upload {file}: it is a shared model (kind = shared); upload is for private models")]
    SharedModel {
        /// The file, as given.
        file: String,
    },
    /// Two files of one upload with different observation or action specs.
    #[error("{first} and {other} have different observations or actions ({reason}); a store holds models of one kind")]
    Mixed {
        /// The first file.
        first: String,
        /// The file that differs.
        other: String,
        /// How.
        reason: String,
    },
    /// A robot name given for a model that records another robot.
    #[error("{name} records robot {recorded:?}; {flag} {robot:?} would replace it")]
    RobotConflict {
        /// The model's name.
        name: String,
        /// The robot it records.
        recorded: String,
        /// The robot given.
        robot: String,
        /// The parameter that gave it.
        flag: &'static str,
    },
    /// A robot name given for a shared model.
    #[error("{name} is a shared model: upload and {flag} are for private models")]
    SharedRobot {
        /// The model's name.
        name: String,
        /// The robot's parameter.
        flag: &'static str,
    },
    /// A robot name that is not one ([`parse_robot`]).
    #[error("{flag}: {reason}")]
    InvalidRobot {
        /// The robot's parameter.
        flag: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The store refused a model ([`Error::Refused`]), e.g. another observation spec.
    #[error("cannot upload {file}: {reason}")]
    Refused {
        /// The file, as given.
        file: String,
        /// The store's reason.
        reason: String,
    },
    /// A `memory://` store, which would be gone when the caller ends.
    #[error("{flag} {url} keeps nothing after {lifetime}: give a folder or s3://bucket/prefix")]
    NotLasting {
        /// The store's parameter.
        flag: &'static str,
        /// The address.
        url: String,
        /// When it would be gone.
        lifetime: &'static str,
    },
    /// A store without any generation.
    #[error("the store {url} has no shared model yet; `lfrl cloud evolve --store {url}` makes 1G")]
    NoGeneration {
        /// The store's address.
        url: String,
    },
    /// A generation number the store does not hold.
    #[error("the store {url} has no generation {generation}: it has {has}; the latest is {latest} ({hint})")]
    MissingGeneration {
        /// The store's address.
        url: String,
        /// The generation asked for.
        generation: u32,
        /// What the store has, e.g. `1G..3G`.
        has: String,
        /// Its latest generation.
        latest: u32,
        /// How to ask for the latest.
        hint: String,
    },
    /// A model that could not be written again with the robot recorded.
    #[error(transparent)]
    Model(#[from] lfrl_rl::Error),
    /// The store failed (unreachable, not a store, a corrupt generation, ..).
    #[error(transparent)]
    Store(#[from] Error),
}

/// Longest robot name, in characters.
pub const MAX_ROBOT_CHARS: usize = 64;

/// Check a robot name: 1 to [`MAX_ROBOT_CHARS`] printable characters, no whitespace at either
/// end. The refusal says why.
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

/// Refuse `memory://` where nothing would survive: a memory store is gone when the process
/// (or, from Python, the call) that opened it ends.
pub fn check_lasting(url: &str, wording: Wording) -> Result<(), TransferError> {
    if url.to_ascii_lowercase().starts_with("memory://") {
        return Err(TransferError::NotLasting {
            flag: wording.store,
            url: url.to_string(),
            lifetime: wording.lifetime,
        });
    }
    Ok(())
}

/// Record `robot` as the robot that trained `model` (a model without lineage becomes a private
/// one), `name` naming the model in messages. Refused for a shared model, and for a private one
/// that records another robot.
pub fn set_robot(model: &mut ModelFile, robot: &str, name: &str, wording: Wording) -> Result<(), TransferError> {
    match &mut model.meta.provenance {
        Provenance::Private(private) => match &private.robot {
            Some(recorded) if recorded != robot => {
                return Err(TransferError::RobotConflict {
                    name: name.to_string(),
                    recorded: recorded.clone(),
                    robot: robot.to_string(),
                    flag: wording.robot,
                });
            }
            _ => private.robot = Some(robot.to_string()),
        },
        Provenance::Unrecorded => {
            model.meta.provenance =
                Provenance::Private(PrivateOrigin { robot: Some(robot.to_string()), ..PrivateOrigin::default() });
        }
        Provenance::Shared(_) => {
            return Err(TransferError::SharedRobot { name: name.to_string(), flag: wording.robot });
        }
    }
    Ok(())
}

/// A private model to upload, read and checked, with the bytes to store.
#[derive(Clone, Debug)]
pub struct PrivateUpload {
    /// The file, as given.
    pub file: std::path::PathBuf,
    /// The model (with the robot recorded, when one was given).
    pub model: ModelFile,
    /// The bytes to store: the file's, or the model written again with the robot recorded.
    pub bytes: Vec<u8>,
}

impl PrivateUpload {
    /// Read a model file and check it can be uploaded: it loads (every value finite) and is not
    /// a shared model; with `robot`, the bytes are the model with the robot in its lineage
    /// ([`set_robot`]).
    pub fn read(file: &Path, robot: Option<&str>, wording: Wording) -> Result<PrivateUpload, TransferError> {
        let name = file.display().to_string();
        let bytes = lfrl_sim::read_capped(file, MAX_MODEL_FILE_BYTES, "a model file")
            .map_err(|error| TransferError::Unreadable { file: name.clone(), reason: error.to_string() })?;
        let mut model = ModelFile::from_bytes(&bytes).map_err(|error| match error {
            lfrl_rl::Error::Model { reason, .. } => TransferError::InvalidModel { file: name.clone(), reason },
            other => TransferError::Unreadable { file: name.clone(), reason: other.to_string() },
        })?;
        if crate::is_shared(&model) {
            return Err(TransferError::SharedModel { file: name });
        }
        let bytes = match robot {
            Some(robot) => {
                set_robot(&mut model, robot, &name, wording)?;
                model.to_bytes()?
            }
            None => bytes,
        };
        Ok(PrivateUpload { file: file.to_path_buf(), model, bytes })
    }
}

/// Uploads with every model checked against each other and the store, nothing written yet.
pub struct UploadPlan {
    url: String,
    /// The store, opened; `None` for a local folder that does not exist yet.
    store: Option<Store>,
    uploads: Vec<PrivateUpload>,
    /// The key that signs every upload, if any.
    key: Option<RobotKey>,
}

/// Check `uploads` against each other (one observation and action spec) and against the store
/// at `url` ([`Store::check_private`]), writing nothing. A local folder that does not exist
/// yet is an empty store, made by [`UploadPlan::run`].
pub fn plan_upload(url: &str, uploads: Vec<PrivateUpload>, wording: Wording) -> Result<UploadPlan, TransferError> {
    plan_upload_signed(url, uploads, None, wording)
}

/// [`plan_upload`] of uploads signed with `key` (`None`: unsigned), each for the robot its
/// model records (`--robot`'s, when given to [`PrivateUpload::read`]). Also refused before
/// anything is written ([`Enrollments::signer_problem`]): an unsigned upload into a store that
/// enrolls robots, a signed one that names no robot, a key that is not its robot's enrolled key.
pub fn plan_upload_signed(
    url: &str,
    uploads: Vec<PrivateUpload>,
    key: Option<RobotKey>,
    wording: Wording,
) -> Result<UploadPlan, TransferError> {
    if let Some((first, rest)) = uploads.split_first() {
        for other in rest {
            if let Err(error) = other.model.check_compatible(&first.model.meta.obs, &first.model.meta.actions) {
                return Err(TransferError::Mixed {
                    first: first.file.display().to_string(),
                    other: other.file.display().to_string(),
                    reason: error.to_string(),
                });
            }
        }
    }
    check_lasting(url, wording)?;
    let store = match Store::open(url) {
        Ok(store) => {
            for upload in &uploads {
                store.check_private(&upload.model).map_err(|error| refused(&upload.file, error))?;
            }
            Some(store)
        }
        // A folder still to be made: an empty store, nothing to check against.
        Err(Error::NoStore { .. }) => None,
        Err(error) => return Err(error.into()),
    };
    let enrollments = match &store {
        Some(store) => store.enrollments()?,
        None => Enrollments::default(),
    };
    let public_key = key.as_ref().map(RobotKey::public_key);
    for upload in &uploads {
        let robot = crate::signing::recorded_robot(&upload.model);
        if let Some(reason) = enrollments.signer_problem(public_key.as_ref(), robot.as_deref(), wording) {
            return Err(TransferError::Refused { file: upload.file.display().to_string(), reason });
        }
    }
    Ok(UploadPlan { url: url.to_string(), store, uploads, key })
}

impl UploadPlan {
    /// The models to upload, in order.
    pub fn uploads(&self) -> &[PrivateUpload] {
        &self.uploads
    }

    /// Upload every model in order (creating a folder store that did not exist), calling
    /// `each` with the record of each upload as it is done. Gives the store's address
    /// ([`Store::url`]) and the records.
    pub fn run(self, mut each: impl FnMut(&UploadRecord)) -> Result<(String, Vec<UploadRecord>), TransferError> {
        let store = match self.store {
            Some(store) => store,
            None => Store::open_or_create(&self.url)?,
        };
        let mut records = Vec::new();
        for upload in &self.uploads {
            let outcome = store
                .upload_private_signed(&upload.bytes, self.key.as_ref())
                .map_err(|error| refused(&upload.file, error))?;
            let record = UploadRecord::new(&upload.file, &upload.model, outcome);
            each(&record);
            records.push(record);
        }
        Ok((store.url().to_string(), records))
    }
}

/// A store's refusal of a file, naming the file.
fn refused(file: &Path, error: Error) -> TransferError {
    match error {
        Error::Refused(reason) => TransferError::Refused { file: file.display().to_string(), reason },
        other => other.into(),
    }
}

/// One upload, as `lfrl upload --json` prints it and `lfrl.upload` returns it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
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
    /// The robot whose signature of the stored bytes this upload wrote or found (`--key`),
    /// if any.
    pub signed_by: Option<String>,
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
            signed_by: outcome.signed_by,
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
        if let Some(robot) = &self.signed_by {
            words.push(format!("signed by robot {robot}"));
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

/// A generation read from a store, checked ([`Store::get_generation`]: it loads, all values
/// finite, and is the shared model of that generation).
#[derive(Clone, Debug)]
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

/// Read generation `which` of `store`; a clear error when the store has none yet or not that
/// one (naming the latest, and `wording.latest` to ask for it).
pub fn download_generation(store: &Store, which: Generation, wording: Wording) -> Result<Fetched, TransferError> {
    download_generation_hinted(store, which, wording.latest)
}

/// [`download_generation`] with the hint to ask for the latest given as text (e.g.
/// `URL@latest`).
pub fn download_generation_hinted(store: &Store, which: Generation, hint: &str) -> Result<Fetched, TransferError> {
    let url = store.url();
    let generations = store.generations()?;
    let Some(&latest) = generations.last() else {
        return Err(TransferError::NoGeneration { url: url.to_string() });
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
            return Err(TransferError::MissingGeneration {
                url: url.to_string(),
                generation: n,
                has,
                latest,
                hint: hint.to_string(),
            });
        }
    };
    let (model, bytes) = store.get_generation(generation)?;
    Ok(Fetched { generation, key: Key::shared(generation)?, model, bytes })
}

#[cfg(test)]
mod tests {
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
    fn generations_parse() {
        assert_eq!(parse_generation("latest"), Ok(Generation::Latest));
        assert_eq!(parse_generation("3"), Ok(Generation::Number(3)));
        assert!(parse_generation("0").unwrap_err().contains("start at 1"));
        assert!(parse_generation("x").unwrap_err().contains("`latest` or a number"));
    }

    #[test]
    fn memory_stores_are_refused_in_the_callers_words() {
        let cli = check_lasting("memory://", Wording::CLI).unwrap_err().to_string();
        assert_eq!(
            cli,
            "--store memory:// keeps nothing after this command exits: give a folder or s3://bucket/prefix"
        );
        let py = check_lasting("MEMORY://x", Wording::PYTHON).unwrap_err().to_string();
        assert!(py.starts_with("store MEMORY://x keeps nothing after this call returns"), "{py}");
        check_lasting("runs/store", Wording::CLI).unwrap();
    }

    #[test]
    fn a_missing_generation_names_what_the_store_has() {
        let store = Store::open("memory://").unwrap();
        let error = download_generation(&store, Generation::Latest, Wording::PYTHON).unwrap_err();
        assert!(matches!(error, TransferError::NoGeneration { .. }), "{error}");
        assert!(error.to_string().contains("has no shared model yet"), "{error}");
    }
}
