//! The cloud side of LFRL: the model store that robots upload private models to and download
//! shared models from, on the `object_store` crate.
//!
//! A store is a local folder (a plain path or `file:///path`, nothing to start),
//! `s3://bucket/prefix` on any S3-compatible service (AWS S3, MinIO, SeaweedFS, Ceph, moto,
//! reached with the `AWS_*` variables of [`S3Settings::from_env`]), or `memory://` for tests.
//! The API is synchronous: a [`Store`] owns a current-thread tokio runtime.
//!
//! A robot uploads its private model; the cloud publishes generation 1 (1G); the robot reads
//! the latest generation back:
//!
//! ```
//! use lfrl_cloud::{PutOutcome, Store};
//! # use lfrl_rl::ModelFile;
//! # fn model(kind: &str, seed: u64) -> ModelFile {
//! #     let provenance = if kind == "shared" {
//! #         lfrl_rl::Provenance::Shared(lfrl_rl::SharedOrigin {
//! #             tensor_sha256: None, generation: 1, inputs: vec![], fusion_config: "{}".into(),
//! #             fit: lfrl_rl::FitReport { r2: 1.0, mse: 0.0, action_agreement: 1.0, mean_regret: 0.0 },
//! #         })
//! #     } else {
//! #         lfrl_rl::Provenance::Private(Default::default())
//! #     };
//! #     ModelFile::builder().hidden(&[8]).seed(seed).provenance(provenance).build()
//! # }
//! let store = Store::open("memory://")?;
//! let private: ModelFile = model("private", 1); // e.g. `train(..)?.model`
//! let upload = store.upload_private_model(&private)?;
//! assert!(upload.new);
//! assert_eq!(upload.key.as_str(), format!("privates/{}.st", private.tensor_sha256()));
//! assert!(!store.upload_private_model(&private)?.new, "uploads are idempotent");
//!
//! let shared: ModelFile = model("shared", 2); // e.g. `fuse(..)?.model`
//! assert_eq!(store.put_generation(1, &shared.to_bytes()?)?, PutOutcome::Created);
//! assert_eq!(store.put_generation(1, &shared.to_bytes()?)?, PutOutcome::AlreadyExists);
//! assert_eq!(store.latest_generation()?, Some(1));
//! let (latest, _bytes) = store.get_generation(1)?;
//! assert_eq!(latest, shared);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! A robot's uploads and downloads, as `lfrl upload` / `lfrl download` and Python's
//! `lfrl.upload` / `lfrl.download` make them (every file checked before anything is written;
//! the generation looked up with a clear error), are [`PrivateUpload::read`], [`plan_upload`]
//! and [`download_generation`], with errors of [`TransferError`].
//!
//! Robots sign their uploads with a [`RobotKey`] ([`Store::upload_private_signed`],
//! [`plan_upload_signed`]); a store that enrolls robots ([`Store::enroll`]) takes only those, and
//! its evolver fuses only privates whose signature holds ([`verify`], [`Enrollments`]).
//!
//! The cloud step of the paper's Algorithm 1 is [`evolve`]: fuse every pending private onto the
//! latest generation and publish the next. [`evaluate_generation`] evaluates a generation and
//! [`Store::put_evaluation`] keeps the result beside it. The paper's experiments, run through
//! stores, are the `lfrl-lab` crate's.
//!
//! # Layout (a stable contract)
//!
//! Keys are relative to the store's root (the folder, or the bucket's prefix), and are built
//! only from SHA-256 hashes (64 lowercase hex digits, checked), generation numbers and robot
//! names of ASCII letters, digits, `.`, `_` and `-` ([`check_enrolled_name`]), never from
//! user-supplied paths ([`Key`]).
//!
//! | key | what | written |
//! |---|---|---|
//! | `store.json` | marker `{"format":"lfrl-store","version":1,"obs_spec":{..},"action_spec":{..}}`: the spec every model of the store has ([`StoreSpec`]; a store made before it was recorded has only `format` and `version`, and takes its latest generation's) | create-only, before the first other object ([`Store::init`], or the first upload or generation): the spec is fixed once; one whose spec does not read is written again by the next good upload |
//! | `privates/<sha256>.st` | an uploaded private model, named by the SHA-256 of its tensor data ([`lfrl_rl::ModelFile::tensor_sha256`]) | create-only: a second upload of the same tensors writes nothing once it has checked the stored copy; a damaged copy is replaced |
//! | `shared/<NNNNNN>.st` | the shared model of generation N, zero-padded to 6 digits (`000001.st` is 1G) | create-only: exactly one evolver wins a generation number; never overwritten |
//! | `refused/<sha256>.json` | why the evolver refused the private `privates/<sha256>.st`: `{"key", "sha256", "reason", "time"}` (RFC 3339, UTC), and `"damaged": true` when the stored copy was damaged | create-only; removed by an upload that wrote the copy, or found the refusal of a damaged one, or by `lfrl cloud readmit` ([`Store::readmit`]: the private is pending again); a damaged record is written again |
//! | `lineage/<NNNNNN>.json` | the privates generation N fused ([`LineageRecord`]): `{"format":"lfrl-lineage", "generation", "key", "sha256", "previous", "privates"}` | create-only, right after the generation, by its evolver; any evolution writes a readable generation's missing record |
//! | `evals/<NNNNNN>.json` | the greedy evaluation of generation N without further training ([`GenerationEvaluation`]): `{"format":"lfrl-eval", "generation", "key", "sha256", "time", "seconds", "results"}`, `results` holding one `lfrl eval --json` object per arena | create-only, only for a generation the store holds with that `sha256` |
//! | `results/lifelong.json`, `results/test-<NNNNNN>.json`, `results/<sha256>.st` | a sharded experiment's results (`lfrl_lab::shards`): a seed's lifelong loop, a test run, a model that is no private; the evolver never reads them | create-only, by the shard that ran them |
//! | `results/lifelong-claim.json` | `{"format":"lfrl-loop-claim", "pid", "started"}`: a lifelong loop runs on this store ([`Key::loop_claim`]) | create-only, by the loop, before its first upload; of two loops at once only its writer goes on |
//!
//! | `index/<NNNNNN>.json` | the bookkeeping up to generation N, N a multiple of [`INDEX_EVERY`] ([`IndexRecord`]): the journal position it accounts for, the counts of privates and fused ones, the privates not fused up to it, which privates each of its last 10 generations fused, the generations counted and found damaged, the refusal records with their listed size and time | create-only, by the evolver of generation N or the next evolution; a damaged one is written again |
//! | `index/latest.json` | hint `{"format":"lfrl-index-hint","generation":N,"journal":Q}` naming the newest index and its journal position | overwritten (with a signature and a forced enrollment, the only objects that are): only a hint, checked against the listing of `index/` (and, by uploaders, of `journal/`) |
//! | `robots/<NAME>.json` | a robot the store enrolls ([`EnrolledRobot`]): `{"format":"lfrl-robot", "robot", "public_key", "enrolled"}`; a store with any fuses only privates signed by its robots ([`Enrollments`]) | create-only, by [`Store::enroll`] (the administrator); replaced only when forced |
//! | `signatures/<sha256>.json` | robot `robot`'s signature of the exact bytes of `privates/<sha256>.st` ([`SignatureRecord`]): `{"format":"lfrl-signature", "robot", "public_key", "file_sha256", "signature"}` | by a signed upload ([`Store::upload_private_signed`]), before the private; overwritten by a signed upload of the same bytes |
//! | `journal/<NNNNNNNNNNNN>.json` | the upload journal ([`JournalEntry`]): `{"format":"lfrl-journal", "sequence", "key", "sha256", "size", "uploaded"}`, one per private new to the store, numbered in upload order without gaps (12 digits) | create-only, by the upload, right after the private; a number taken is [`PutOutcome::AlreadyExists`] and the next is tried |
//!
//! "Latest" is the highest generation present; there is no mutable pointer. A private is fused
//! when a readable generation's `fused_from` or a readable lineage record lists it, so one
//! damaged object does not change which privates are fused ([`StoreState`]).
//!
//! Every object is read with a bound; one that does not read as what its key names, is larger,
//! or (folder store) is not a regular file is listed as [`Damaged`], never fatal, and only a
//! damaged object is ever removed ([`Store::delete`]), by the write that replaces it, and a
//! refusal record, when its refusal is lifted ([`Store::readmit`]). Model files are
//! the `.st` files of `lfrl_rl::ModelFile` (safetensors, readable by PyTorch).
//!
//! A location is a store when it holds `store.json` of format `lfrl-store` and version 1, or
//! when it is empty (the marker is then written with the first object). Anything else is
//! refused ([`Error::NotAStore`]): a folder or prefix with other objects and no marker, another
//! marker, a regular file given as the folder. Reading a folder that does not exist is
//! [`Error::NoStore`]; [`Store::open_or_create`] creates it.
//!
//! # Writes are whole or absent
//!
//! No reader ever sees part of an object under its final key, even when the writer is killed:
//! - local folder: `object_store` writes to a staging file `<key>#<n>` beside the object,
//!   fsyncs it, then hard-links it to the key (create-only; fails if the key exists) and
//!   fsyncs the folder. A killed writer leaves at most a staging file, which listings skip.
//! - S3: one `PUT` with `If-None-Match: *` (no multipart upload); S3 makes the object visible
//!   only once the whole body has arrived, and answers `412 Precondition Failed` when the key
//!   exists.
//! - memory: the object is inserted under a lock, complete.
//!
//! A damaged object is replaced by removing it and writing the good one create-only: between
//! the two, readers see no object (a pending private is then judged at the next evolution).
//!
//! # Time bounds
//!
//! Every operation gives up within [`OPERATION_TIMEOUT`] (15 s) with [`Error::Timeout`] or the
//! backend's error: S3 requests have [`CONNECT_TIMEOUT`] to connect and [`REQUEST_TIMEOUT`] to
//! finish, and at most [`MAX_RETRIES`] retries. S3 credentials are taken only from the settings
//! (never from instance metadata or config files), so a missing credential is an immediate
//! error, and they never appear in messages or `Debug` output. In a folder store, what stands
//! at a key is looked at before it is opened: a FIFO (whose opening would block) or a folder is
//! [`Error::NotAnObject`] at once.

#![warn(missing_docs)]

pub use crate::admission::{ADMIT_EPISODES, AdmissionConfig, AdmissionResult, GATE_EPISODES, admit};
pub use crate::books::{
    Books, GenerationPage, INDEX_EVERY, INDEX_FORMAT, INDEX_HINT_FORMAT, IndexRecord, IndexedRefusal, KnownPrivate,
};
pub use crate::error::{Error, Result};
pub use crate::evaluations::{EVALUATION_FORMAT, GenerationEvaluation, evaluate_generation};
pub use crate::evolve::{Evolution, EvolveConfig, Evolver, MAX_ATTEMPTS, PUBLISH_TRIES, Published, Refused, evolve};
pub use crate::gate::GateReport;
pub use crate::journal::{JOURNAL_FORMAT, JournalEntry, JournalTail};
pub use crate::layout::{
    Area, GENERATION_DIGITS, JOURNAL_DIGITS, Key, LOOP_RESULTS, MARKER_KEY, STORE_FORMAT, STORE_VERSION, check_sha256,
    is_layout_key, is_results_key, is_sha256, parse_evaluation_key, parse_index_key, parse_journal_key,
    parse_lineage_key, parse_private_key, parse_refused_key, parse_shared_key,
};
pub use crate::layout::{check_enrolled_name, parse_enrollment_key, parse_signature_key};
pub use crate::lineage::{LINEAGE_FORMAT, LineageRecord};
pub use crate::models::{Damaged, Refusal, UploadOutcome, is_shared};
pub use crate::readmit::{MIN_PREFIX_DIGITS, Readmission};
pub use crate::signing::{
    ENROLLMENT_FORMAT, EnrollOutcome, EnrolledRobot, Enrollments, MAX_KEY_FILE_BYTES, PublicKey, RobotKey,
    SIGNATURE_FORMAT, SIGNED_PREFIX, SignatureRecord, sign_private, verify,
};
pub use crate::state::{GenerationInfo, PrivateInfo, StoreState};
pub use crate::store::{
    CONNECT_TIMEOUT, MAX_RETRIES, OPERATION_TIMEOUT, ObjectInfo, OpenOptions, PutOutcome, REQUEST_TIMEOUT, Requests,
    S3Settings, Store, StoreSpec,
};
pub use crate::transfer::{
    Fetched, Generation, MAX_ROBOT_CHARS, PrivateUpload, TransferError, UploadPlan, UploadRecord, Wording,
    check_lasting, download_generation, download_generation_hinted, parse_generation, parse_robot, plan_upload,
    plan_upload_signed, set_robot,
};

mod admission;
mod books;
mod error;
mod evaluations;
mod evolve;
mod gate;
mod journal;
mod layout;
mod lineage;
mod models;
mod readmit;
mod signing;
mod state;
mod store;
mod transfer;
