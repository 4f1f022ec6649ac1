//! Who uploaded it: robots sign their privates with ed25519 keys, a store enrolls its robots'
//! public keys, and in an enrolled store the evolver fuses only privates signed by the key of
//! the robot they record.
//!
//! - [`RobotKey`]: a robot's secret key, PKCS#8 PEM (`-----BEGIN PRIVATE KEY-----`), made by
//!   [`RobotKey::generate`]; [`PublicKey`]: its public half, SubjectPublicKeyInfo PEM
//!   (`-----BEGIN PUBLIC KEY-----`). OpenSSL reads both (`openssl pkey -in NAME.key`).
//! - [`sign_private`]: the [`SignatureRecord`] of a private's exact bytes, stored as
//!   `signatures/<sha256>.json` beside `privates/<sha256>.st`; [`verify`] checks one.
//! - [`EnrolledRobot`]: `robots/<NAME>.json`, a robot and its public key
//!   ([`Store::enroll`]); [`Enrollments`], what a store enrolls: none is an open store.
//!
//! The signed message is `b"lfrl-private-v1\0"`, the robot's name, `b"\0"`, then the 32 bytes
//! of the SHA-256 of the file as stored: one changed byte of the file, another robot's name or
//! another key and the signature no longer verifies.

use std::fmt;
use std::path::Path;
use std::time::SystemTime;

use ed25519_dalek::pkcs8::spki::der::pem::LineEnding;
use ed25519_dalek::pkcs8::{DecodePrivateKey, DecodePublicKey, EncodePrivateKey, EncodePublicKey, KeypairBytes};
use ed25519_dalek::{Signature, Signer, SigningKey, VerifyingKey};
use lfrl_rl::ModelFile;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use zeroize::{Zeroize, Zeroizing};

use crate::layout::{Area, Key, parse_enrollment_key};
use crate::models::{Damaged, UploadOutcome, damage_reason};
use crate::store::{PutOutcome, Store, StoreSpec};
use crate::{Error, Result, Wording};

/// `format` of an enrollment, `robots/<NAME>.json`.
pub const ENROLLMENT_FORMAT: &str = "lfrl-robot";
/// `format` of a signature, `signatures/<sha256>.json`.
pub const SIGNATURE_FORMAT: &str = "lfrl-signature";
/// What the signed message starts with: the version of what is signed.
pub const SIGNED_PREFIX: &[u8] = b"lfrl-private-v1\0";
/// Largest key file read: 16 KiB (an ed25519 PEM is about 120 bytes).
pub const MAX_KEY_FILE_BYTES: u64 = 16 * 1024;
/// Largest enrollment or signature object read: 16 KiB.
const MAX_RECORD_BYTES: u64 = 16 * 1024;

/// A robot's secret ed25519 key. Its `Debug` shows the public key only; the secret is wiped
/// from memory when it is dropped, and no message of this crate ever holds it.
pub struct RobotKey {
    signing: SigningKey,
}

impl fmt::Debug for RobotKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RobotKey").field("public_key", &self.public_key().to_hex()).finish_non_exhaustive()
    }
}

impl RobotKey {
    /// A new key of 32 random bytes from the operating system.
    pub fn generate() -> Result<RobotKey> {
        let mut secret = Zeroizing::new([0u8; 32]);
        getrandom::fill(secret.as_mut()).map_err(|error| Error::KeyFile {
            file: "(new key)".to_string(),
            reason: format!("the operating system gave no random bytes: {error}"),
        })?;
        Ok(RobotKey { signing: SigningKey::from_bytes(&secret) })
    }

    /// Read a secret key file (PKCS#8 PEM, as [`RobotKey::to_pem`] writes it), with a bound of
    /// [`MAX_KEY_FILE_BYTES`]. A missing file, a file that is no PEM, a public key and a key
    /// of another kind are refused with [`Error::KeyFile`], each saying so.
    pub fn read(path: &Path) -> Result<RobotKey> {
        let text = read_key_file(path)?;
        RobotKey::from_pem(&text, &path.display().to_string())
    }

    /// [`RobotKey::read`] of PEM text, `file` naming it in messages.
    pub fn from_pem(text: &str, file: &str) -> Result<RobotKey> {
        let refuse = |reason: String| Error::KeyFile { file: file.to_string(), reason };
        match pem_label(text).as_deref() {
            Some("PRIVATE KEY") => {}
            Some("PUBLIC KEY") => {
                return Err(refuse(
                    "a public key (-----BEGIN PUBLIC KEY-----), where the robot's secret key is expected \
                     (the NAME.key of `lfrl robot keygen`, not its NAME.pub)"
                        .to_string(),
                ));
            }
            Some(other) => return Err(refuse(other_pem(other))),
            None => return Err(refuse(NOT_PEM.to_string())),
        }
        let signing = SigningKey::from_pkcs8_pem(text)
            .map_err(|error| refuse(format!("not an ed25519 secret key (PKCS#8): {error}")))?;
        Ok(RobotKey { signing })
    }

    /// The key as PKCS#8 PEM, `-----BEGIN PRIVATE KEY-----`: the secret, wiped when dropped.
    /// It is PKCS#8 v1 (the secret key alone), which every OpenSSL 3 reads; the public key is
    /// derived from it.
    pub fn to_pem(&self) -> Result<Zeroizing<String>> {
        let mut pair = KeypairBytes { secret_key: self.signing.to_bytes(), public_key: None };
        let pem = pair.to_pkcs8_pem(LineEnding::LF);
        pair.secret_key.zeroize();
        pem.map_err(|error| Error::KeyFile {
            file: "(new key)".to_string(),
            reason: format!("cannot encode the key as PEM: {error}"),
        })
    }

    /// Its public half.
    pub fn public_key(&self) -> PublicKey {
        PublicKey(self.signing.verifying_key())
    }
}

/// A robot's public ed25519 key. Shown (and recorded in the store) as the 64 lowercase hex
/// digits of its 32 bytes, which is also what `lfrl robot keygen` prints as its fingerprint.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct PublicKey(VerifyingKey);

impl fmt::Debug for PublicKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PublicKey({})", self.to_hex())
    }
}

impl fmt::Display for PublicKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_hex())
    }
}

impl PublicKey {
    /// Read a public key file (SubjectPublicKeyInfo PEM, as [`PublicKey::to_pem`] writes it),
    /// with a bound of [`MAX_KEY_FILE_BYTES`]. A secret key is refused ([`Error::KeyFile`]):
    /// it never leaves its robot.
    pub fn read(path: &Path) -> Result<PublicKey> {
        let text = read_key_file(path)?;
        PublicKey::from_pem(&text, &path.display().to_string())
    }

    /// [`PublicKey::read`] of PEM text, `file` naming it in messages.
    pub fn from_pem(text: &str, file: &str) -> Result<PublicKey> {
        let refuse = |reason: String| Error::KeyFile { file: file.to_string(), reason };
        match pem_label(text).as_deref() {
            Some("PUBLIC KEY") => {}
            Some("PRIVATE KEY") => {
                return Err(refuse(
                    "a secret key (-----BEGIN PRIVATE KEY-----), where a public key is expected (the \
                     robot's NAME.pub); a secret key stays on its robot"
                        .to_string(),
                ));
            }
            Some(other) => return Err(refuse(other_pem(other))),
            None => return Err(refuse(NOT_PEM.to_string())),
        }
        let key = VerifyingKey::from_public_key_pem(text)
            .map_err(|error| refuse(format!("not an ed25519 public key (SubjectPublicKeyInfo): {error}")))?;
        Ok(PublicKey(key))
    }

    /// The key as SubjectPublicKeyInfo PEM, `-----BEGIN PUBLIC KEY-----`.
    pub fn to_pem(&self) -> String {
        self.0.to_public_key_pem(LineEnding::LF).expect("an ed25519 public key encodes as PEM")
    }

    /// The 64 lowercase hex digits of its 32 bytes.
    pub fn to_hex(&self) -> String {
        hex(self.0.as_bytes())
    }

    /// The key of 64 lowercase hex digits, `None` for anything else or a point that is no key.
    pub fn from_hex(text: &str) -> Option<PublicKey> {
        VerifyingKey::from_bytes(&unhex::<32>(text)?).ok().map(PublicKey)
    }
}

/// The signature of a private: `signatures/<sha256>.json`, JSON `{"format": "lfrl-signature",
/// "robot", "public_key", "file_sha256", "signature"}` (hex: 64, 64 and 128 digits).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignatureRecord {
    /// [`SIGNATURE_FORMAT`].
    pub format: String,
    /// The robot that signed, as the signed message names it.
    pub robot: String,
    /// The signer's public key, 64 hex digits.
    pub public_key: String,
    /// SHA-256 of the exact bytes stored at `privates/<sha256>.st` (the key names the tensors'
    /// hash; this one covers the metadata too).
    pub file_sha256: String,
    /// The ed25519 signature of the message, 128 hex digits.
    pub signature: String,
}

/// The message a robot signs for a file of this SHA-256.
fn signed_message(robot: &str, file_sha256: &[u8; 32]) -> Vec<u8> {
    let mut message = Vec::with_capacity(SIGNED_PREFIX.len() + robot.len() + 1 + 32);
    message.extend_from_slice(SIGNED_PREFIX);
    message.extend_from_slice(robot.as_bytes());
    message.push(0);
    message.extend_from_slice(file_sha256);
    message
}

fn sha256(bytes: &[u8]) -> [u8; 32] {
    let mut digest = [0u8; 32];
    digest.copy_from_slice(&Sha256::digest(bytes));
    digest
}

/// Robot `robot`'s signature of a private's bytes, with `key`.
pub fn sign_private(bytes: &[u8], robot: &str, key: &RobotKey) -> SignatureRecord {
    let file_sha256 = sha256(bytes);
    let signature = key.signing.sign(&signed_message(robot, &file_sha256));
    SignatureRecord {
        format: SIGNATURE_FORMAT.to_string(),
        robot: robot.to_string(),
        public_key: key.public_key().to_hex(),
        file_sha256: hex(&file_sha256),
        signature: hex(&signature.to_bytes()),
    }
}

/// Check that `record` is the signature of `bytes` by the key it names, for the robot it
/// names; the reason when it is not (the bytes changed since they were signed, a signature
/// that does not verify, a malformed record). Whether that key is the robot's is the
/// enrollment's to say ([`Enrollments::signature_problem`]).
pub fn verify(record: &SignatureRecord, bytes: &[u8]) -> std::result::Result<(), String> {
    if record.format != SIGNATURE_FORMAT {
        return Err(format!("its signature record has format {:?}, not {SIGNATURE_FORMAT}", record.format));
    }
    let Some(public_key) = PublicKey::from_hex(&record.public_key) else {
        return Err("its signature record names no ed25519 public key".to_string());
    };
    let file_sha256 = sha256(bytes);
    if hex(&file_sha256) != record.file_sha256 {
        return Err(format!("its bytes are not the bytes robot {} signed (tampered after signing)", record.robot));
    }
    let Some(signature) = unhex::<64>(&record.signature) else {
        return Err("its signature record holds no signature of 128 hex digits".to_string());
    };
    let message = signed_message(&record.robot, &file_sha256);
    public_key.0.verify_strict(&message, &Signature::from_bytes(&signature)).map_err(|_| {
        format!(
            "its signature does not verify: robot {}'s key did not sign these bytes for this robot (the signature record was altered)",
            record.robot
        )
    })
}

/// A robot the store enrolls: `robots/<NAME>.json`, JSON `{"format": "lfrl-robot", "robot",
/// "public_key" (64 hex digits), "enrolled" (RFC 3339, UTC)}`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EnrolledRobot {
    /// Its name, as models record it ([`check_enrolled_name`](crate::check_enrolled_name)).
    pub robot: String,
    /// Its public key.
    pub public_key: PublicKey,
    /// When it was enrolled (whole seconds).
    pub enrolled: SystemTime,
}

/// An enrollment as JSON.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct EnrollmentRecord {
    format: String,
    robot: String,
    public_key: String,
    enrolled: String,
}

/// What a store enrolls: its robots that read, and the enrollments that do not. A store with
/// neither is open (every upload is fused); one with any is enrolled.
#[derive(Clone, Debug, Default)]
pub struct Enrollments {
    /// The robots, by name.
    pub robots: Vec<EnrolledRobot>,
    /// Enrollments that do not read (they enroll no robot, and still make the store enrolled).
    pub damaged: Vec<Damaged>,
}

impl Enrollments {
    /// Whether the store enrolls robots: it then fuses only their signed privates.
    pub fn is_enrolled(&self) -> bool {
        !self.robots.is_empty() || !self.damaged.is_empty()
    }

    /// The robot of this name.
    pub fn robot(&self, name: &str) -> Option<&EnrolledRobot> {
        self.robots.iter().find(|r| r.robot == name)
    }

    /// The robot enrolled with this key.
    pub fn owner(&self, key: &PublicKey) -> Option<&EnrolledRobot> {
        self.robots.iter().find(|r| r.public_key == *key)
    }

    /// The names, in order.
    pub fn names(&self) -> Vec<&str> {
        self.robots.iter().map(|r| r.robot.as_str()).collect()
    }

    /// `2: tb3-a, tb3-b`, with the damaged enrollments counted.
    pub fn summary(&self) -> String {
        let mut text = format!("{}: {}", self.robots.len(), self.names().join(", "));
        if !self.damaged.is_empty() {
            text.push_str(&format!("; {} enrollment(s) damaged", self.damaged.len()));
        }
        text
    }

    /// Why an upload for `robot`, signed with `key` (or unsigned), is refused by a store of
    /// these enrollments; `None` when it is accepted. Signed uploads name their robot, in any
    /// store; an enrolled store takes only signed uploads, by the key its robot is enrolled
    /// with. `wording` names the caller's parameters.
    pub fn signer_problem(&self, key: Option<&PublicKey>, robot: Option<&str>, wording: Wording) -> Option<String> {
        let (key, robot) = match (key, robot) {
            (None, _) if self.is_enrolled() => {
                return Some(format!(
                    "the store enrolls robots ({}) and fuses only their signed privates: sign the upload with {}",
                    self.summary(),
                    wording.key
                ));
            }
            (None, _) => return None,
            (Some(_), None) => {
                return Some(format!("{} signs for a robot: give {} NAME", wording.key, wording.robot));
            }
            (Some(key), Some(robot)) => (key, robot),
        };
        if !self.is_enrolled() {
            return None;
        }
        let owner = self.owner(key).map(|o| o.robot.as_str());
        match (self.robot(robot), owner) {
            (Some(enrolled), _) if enrolled.public_key == *key => None,
            (Some(_), Some(owner)) => {
                Some(format!("robot {robot} is enrolled with another key; this key is robot {owner}'s"))
            }
            (Some(_), None) => {
                Some(format!("robot {robot} is enrolled with another key; this key is not enrolled in the store"))
            }
            (None, Some(owner)) => Some(format!(
                "robot {robot} is not enrolled in the store ({}); this key is robot {owner}'s",
                self.summary()
            )),
            (None, None) => Some(format!(
                "this key is not enrolled in the store, nor is robot {robot} (enrolled: {}); `lfrl cloud enroll` enrolls a robot's public key",
                self.summary()
            )),
        }
    }

    /// Why the evolver of a store of these enrollments refuses a private signed by `record`,
    /// of `bytes` as stored, `model` as they load; `None` when its signature holds: by an
    /// enrolled robot's own key, of these very bytes, for the robot the model records.
    pub fn signature_problem(&self, record: &SignatureRecord, model: &ModelFile, bytes: &[u8]) -> Option<String> {
        let Some(enrolled) = self.robot(&record.robot) else {
            return Some(format!("signed as robot {}, which the store does not enroll", record.robot));
        };
        if record.public_key != enrolled.public_key.to_hex() {
            return Some(format!("signed by a key robot {} is not enrolled with", record.robot));
        }
        if let Err(reason) = verify(record, bytes) {
            return Some(reason);
        }
        match recorded_robot(model) {
            Some(recorded) if recorded == record.robot => None,
            Some(recorded) => Some(format!("it records robot {recorded}, but robot {} signed it", record.robot)),
            None => Some(format!("it records no robot, but robot {} signed it", record.robot)),
        }
    }
}

/// What [`Store::enroll`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EnrollOutcome {
    /// The robot was enrolled.
    Enrolled,
    /// The robot was enrolled with this key already: nothing was written.
    AlreadyEnrolled,
    /// The robot was enrolled with another key, which this one replaced (`force`).
    Replaced {
        /// The key it had.
        previous: PublicKey,
    },
}

/// The robot a model records, if any.
pub(crate) fn recorded_robot(model: &ModelFile) -> Option<String> {
    model.meta.provenance.private().and_then(|p| p.robot.clone())
}

impl Store {
    /// Enroll robot `robot` with `key`: write `robots/<NAME>.json`. From then on the store is
    /// enrolled and fuses only privates signed by its robots' keys. Enrolling a robot with the
    /// key it has writes nothing ([`EnrollOutcome::AlreadyEnrolled`]); another key for it is
    /// refused unless `force` (which replaces its enrollment); a key another robot is enrolled
    /// with is refused. The store must exist (`store.json`): enrolling makes no store, whose
    /// spec the first model would otherwise fix ([`Store::init`] makes one).
    pub fn enroll(&self, robot: &str, key: &PublicKey, force: bool) -> Result<EnrollOutcome> {
        let object = Key::enrollment(robot).map_err(|error| Error::Enroll(error.to_string()))?;
        self.refresh_marker();
        if !self.marker_state().present {
            return Err(Error::Enroll(format!(
                "{} is no store yet: make it with `lfrl cloud init --store {}` (which fixes its models' spec), then enroll its robots",
                self.url(),
                self.url()
            )));
        }
        let enrollments = self.enrollments()?;
        if let Some(owner) = enrollments.owner(key).filter(|o| o.robot != robot) {
            return Err(Error::Enroll(format!(
                "this key is robot {}'s already: each robot has a key of its own (`lfrl robot keygen --robot {robot}`)",
                owner.robot
            )));
        }
        let mut outcome = EnrollOutcome::Enrolled;
        if let Some(enrolled) = enrollments.robot(robot) {
            if enrolled.public_key == *key {
                return Ok(EnrollOutcome::AlreadyEnrolled);
            }
            if !force {
                return Err(Error::Enroll(format!(
                    "robot {robot} is enrolled with another key ({}); `lfrl cloud enroll --force` replaces it",
                    enrolled.public_key
                )));
            }
            outcome = EnrollOutcome::Replaced { previous: enrolled.public_key };
            self.delete(&object)?;
        } else if enrollments.damaged.iter().any(|d| d.key == object.as_str()) {
            // A damaged enrollment of this name: replaced by the good one.
            self.delete(&object)?;
        }
        let record = EnrollmentRecord {
            format: ENROLLMENT_FORMAT.to_string(),
            robot: robot.to_string(),
            public_key: key.to_hex(),
            enrolled: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
        };
        let bytes = serde_json::to_vec_pretty(&record).expect("an enrollment serializes");
        match self.put_create(&object, bytes)? {
            PutOutcome::Created => Ok(outcome),
            PutOutcome::AlreadyExists => Err(Error::Enroll(format!(
                "another enrollment of robot {robot} was written at the same time: look at `lfrl cloud status` and enroll again"
            ))),
        }
    }

    /// The enrollment of robot `robot`, checked: [`Error::Corrupt`] when it does not parse, has
    /// another format, names another robot or holds no public key.
    pub fn get_enrollment(&self, robot: &str) -> Result<EnrolledRobot> {
        let key = Key::enrollment(robot)?;
        let corrupt = |reason: String| Error::Corrupt { url: self.url().to_string(), key: key.to_string(), reason };
        let bytes = self.get(&key, MAX_RECORD_BYTES)?;
        let record: EnrollmentRecord =
            serde_json::from_slice(&bytes).map_err(|error| corrupt(format!("not an enrollment: {error}")))?;
        if record.format != ENROLLMENT_FORMAT {
            return Err(corrupt(format!("format {:?}, not {ENROLLMENT_FORMAT}", record.format)));
        }
        if record.robot != robot {
            return Err(corrupt(format!("it enrolls robot {:?}, not the robot its key names", record.robot)));
        }
        let public_key = PublicKey::from_hex(&record.public_key)
            .ok_or_else(|| corrupt("its public_key is no ed25519 key of 64 hex digits".to_string()))?;
        let enrolled = chrono::DateTime::parse_from_rfc3339(&record.enrolled)
            .map_err(|error| corrupt(format!("enrolled {:?}: {error}", record.enrolled)))?;
        Ok(EnrolledRobot { robot: record.robot, public_key, enrolled: enrolled.with_timezone(&chrono::Utc).into() })
    }

    /// What the store enrolls (one listing of `robots/` and a read of each enrollment); only a
    /// failing store is an error.
    pub fn enrollments(&self) -> Result<Enrollments> {
        let (robots, damaged) = self.read_records(
            Area::Robots,
            |key| parse_enrollment_key(key).map(str::to_string),
            |robot| self.get_enrollment(&robot),
        )?;
        Ok(Enrollments { robots, damaged })
    }

    /// The robots the store enrolls, by name (empty: an open store; see [`Store::enrollments`]
    /// for the enrollments that do not read).
    pub fn enrolled_robots(&self) -> Result<Vec<EnrolledRobot>> {
        Ok(self.enrollments()?.robots)
    }

    /// The signature of the private `sha256`, as stored: [`Error::Corrupt`] when it does not
    /// parse as one.
    pub fn get_signature(&self, sha256: &str) -> Result<SignatureRecord> {
        let key = Key::signature(sha256)?;
        let bytes = self.get(&key, MAX_RECORD_BYTES)?;
        serde_json::from_slice(&bytes).map_err(|error| Error::Corrupt {
            url: self.url().to_string(),
            key: key.to_string(),
            reason: format!("not a signature record: {error}"),
        })
    }

    /// Refuse, with [`Error::Refused`], an upload for `robot` signed with `key` (or unsigned)
    /// that the store would refuse ([`Enrollments::signer_problem`]), writing nothing: what
    /// `lfrl train --upload` asks before training.
    pub fn check_signer(&self, key: Option<&PublicKey>, robot: Option<&str>, wording: Wording) -> Result<()> {
        match self.enrollments()?.signer_problem(key, robot, wording) {
            Some(problem) => Err(Error::Refused(problem)),
            None => Ok(()),
        }
    }

    /// [`Store::upload_private`] signed by `key` (`None`: unsigned) for the robot the model
    /// records. Before anything is written, the upload is refused ([`Error::Refused`]) when the
    /// store would not fuse it: unsigned into an enrolled store, signed for no robot, or with a
    /// key that is not its robot's enrolled key ([`Enrollments::signer_problem`]). The
    /// signature is written first (`signatures/<sha256>.json`, replacing one that is there),
    /// then the private, so an evolver never sees a signed private without its signature. When
    /// the store keeps another copy of these tensors (other bytes), that copy's signature is
    /// left as it is ([`UploadOutcome::signed_by`] is `None`). A new signature lifts the
    /// evolver's refusal of the private: it is judged again.
    pub fn upload_private_signed(&self, bytes: &[u8], key: Option<&RobotKey>) -> Result<UploadOutcome> {
        let model = crate::models::model_to_upload(bytes)?;
        self.upload_signed(&model, bytes, key)
    }

    /// [`Store::upload_private_signed`] of a model in memory (stored as
    /// [`ModelFile::to_bytes`] writes it).
    pub fn upload_private_model_signed(&self, model: &ModelFile, key: Option<&RobotKey>) -> Result<UploadOutcome> {
        let bytes = crate::models::model_bytes(model)?;
        self.upload_signed(model, &bytes, key)
    }

    pub(crate) fn upload_signed(
        &self,
        model: &ModelFile,
        bytes: &[u8],
        key: Option<&RobotKey>,
    ) -> Result<UploadOutcome> {
        self.check_private(model)?;
        let robot = recorded_robot(model);
        let public_key = key.map(RobotKey::public_key);
        if let Some(problem) = self.enrollments()?.signer_problem(public_key.as_ref(), robot.as_deref(), Wording::CLI) {
            return Err(Error::Refused(problem));
        }
        let (Some(key), Some(robot)) = (key, robot) else { return self.upload_checked(model, bytes) };
        let sha256 = model.tensor_sha256();
        // The signature is of these bytes: stored only when the store holds (or will hold) them.
        let ours = match self.get_private(&sha256) {
            Ok((_, stored)) => stored == bytes,
            Err(Error::NotFound { .. }) => true,
            Err(error) => damage_reason(&error).map(|_| true).ok_or(error)?,
        };
        let mut changed = false;
        if ours {
            let spec = StoreSpec::of(model);
            if self.ensure_marker(Some(&spec))? == PutOutcome::AlreadyExists {
                self.check_private(model)?;
            }
            changed = self.put_signature(&sha256, &sign_private(bytes, &robot, key))?;
        }
        let mut outcome = self.upload_checked(model, bytes)?;
        if changed && !outcome.lifted {
            outcome.lifted = self.lift_refusal(&sha256, true)?;
        }
        outcome.signed_by = ours.then_some(robot);
        Ok(outcome)
    }

    /// Write the signature of the private `sha256`, replacing what is there; `false` when the
    /// same record was there already (nothing written).
    fn put_signature(&self, sha256: &str, record: &SignatureRecord) -> Result<bool> {
        let key = Key::signature(sha256)?;
        let bytes = serde_json::to_vec_pretty(record).expect("a signature serializes");
        match self.get(&key, MAX_RECORD_BYTES) {
            Ok(stored) if stored == bytes => return Ok(false),
            Ok(_) | Err(Error::NotFound { .. }) => {}
            Err(error) => {
                damage_reason(&error).ok_or(error)?;
            }
        }
        self.put_overwrite(&key, bytes)?;
        Ok(true)
    }

    /// Why the evolver refuses the pending private `sha256` (`model` as its `bytes` load) in a
    /// store of `enrollments`: `None` in an open store, or when its signature holds
    /// ([`Enrollments::signature_problem`]). A private without a signature, or whose signature
    /// does not read, is refused.
    pub(crate) fn signature_problem(
        &self,
        enrollments: &Enrollments,
        sha256: &str,
        model: &ModelFile,
        bytes: &[u8],
    ) -> Result<Option<String>> {
        if !enrollments.is_enrolled() {
            return Ok(None);
        }
        let record = match self.get_signature(sha256) {
            Ok(record) => record,
            Err(Error::NotFound { .. }) => {
                return Ok(Some("unsigned: the store enrolls robots and fuses only signed privates".to_string()));
            }
            Err(error) => {
                let reason = damage_reason(&error).ok_or(error)?;
                return Ok(Some(format!("its signature {} does not read: {reason}", Key::signature(sha256)?)));
            }
        };
        Ok(enrollments.signature_problem(&record, model, bytes))
    }
}

/// A key file's text, read with a bound; refused when missing, too large or not UTF-8.
fn read_key_file(path: &Path) -> Result<String> {
    let refuse = |reason: String| Error::KeyFile { file: path.display().to_string(), reason };
    let bytes = Zeroizing::new(
        lfrl_sim::read_capped(path, MAX_KEY_FILE_BYTES, "a key file")
            .map_err(|error| refuse(format!("cannot read it: {error}")))?,
    );
    match std::str::from_utf8(&bytes) {
        Ok(text) => Ok(text.to_string()),
        Err(_) => Err(refuse(NOT_PEM.to_string())),
    }
}

const NOT_PEM: &str =
    "not a PEM key file (no -----BEGIN ...----- line): `lfrl robot keygen` writes NAME.key and NAME.pub";

fn other_pem(label: &str) -> String {
    format!("a PEM of {label:?}, not an ed25519 key of `lfrl robot keygen` (PRIVATE KEY or PUBLIC KEY)")
}

/// The label of the first `-----BEGIN LABEL-----` line of `text`, if any.
fn pem_label(text: &str) -> Option<String> {
    text.lines().find_map(|line| {
        let label = line.trim().strip_prefix("-----BEGIN ")?.strip_suffix("-----")?;
        Some(label.to_string())
    })
}

/// Lowercase hex of `bytes`.
fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The `N` bytes of `2 N` lowercase hex digits, `None` for anything else.
fn unhex<const N: usize>(text: &str) -> Option<[u8; N]> {
    let digits = text.as_bytes();
    if digits.len() != 2 * N || !digits.iter().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(b)) {
        return None;
    }
    let mut bytes = [0u8; N];
    for (byte, pair) in bytes.iter_mut().zip(digits.chunks_exact(2)) {
        *byte = u8::from_str_radix(std::str::from_utf8(pair).ok()?, 16).ok()?;
    }
    Some(bytes)
}

#[cfg(test)]
mod tests;
