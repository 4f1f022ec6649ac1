//! The store: an address opened on `object_store`, with synchronous create-only writes, capped
//! reads and listings, each bounded in time.

use std::fmt;
use std::future::Future;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};

use futures_util::TryStreamExt;
use object_store::aws::AmazonS3Builder;
use object_store::local::LocalFileSystem;
use object_store::memory::InMemory;
use object_store::path::Path as ObjectPath;
use object_store::prefix::PrefixStore;
use object_store::{
    BackoffConfig, ClientOptions, GetOptions, GetRange, ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload,
    RetryConfig,
};

use self::marker::MarkerState;
pub use self::marker::StoreSpec;
use crate::layout::{Area, Key, MARKER_KEY};

/// The observation and action spec of a model of the store, with the key it was read from
/// (what uploads are compared with; kept once found).
#[derive(Clone, Debug)]
pub(crate) struct Reference {
    pub(crate) key: Key,
    pub(crate) obs: lfrl_rl::ObsSpec,
    pub(crate) actions: lfrl_rl::ActionSpec,
}
use crate::{Error, Result};

/// Longest time one store operation (a write, a read, a listing, opening) takes before it
/// fails with [`Error::Timeout`]: 15 s, whatever the network does. Within it, an S3 request
/// has [`CONNECT_TIMEOUT`] to connect and [`REQUEST_TIMEOUT`] to finish, and a failed request
/// is retried at most [`MAX_RETRIES`] times; an endpoint that refuses connections fails in
/// about a second.
pub const OPERATION_TIMEOUT: Duration = Duration::from_secs(15);
/// Time an S3 request has to connect: 3 s.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);
/// Time an S3 request has from start to end, body included: 10 s (a 64-64 model is 30 KB).
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(10);
/// Retries of a failed S3 request (connection refused, 5xx, timeout of a read).
pub const MAX_RETRIES: usize = 2;

/// Largest marker object read: 4 KiB.
const MAX_MARKER_BYTES: u64 = 4096;
/// Length a backend's message is cut to.
const MAX_REASON_CHARS: usize = 400;

/// How to reach an S3-compatible service. [`S3Settings::from_env`] reads the usual `AWS_*`
/// variables; tests fill the fields instead. Its `Debug` shows no secret.
#[derive(Clone, Default)]
pub struct S3Settings {
    /// `AWS_ACCESS_KEY_ID`.
    pub access_key_id: Option<String>,
    /// `AWS_SECRET_ACCESS_KEY`.
    pub secret_access_key: Option<String>,
    /// `AWS_SESSION_TOKEN`, for temporary credentials.
    pub session_token: Option<String>,
    /// `AWS_REGION` (or `AWS_DEFAULT_REGION`); `us-east-1` when unset.
    pub region: Option<String>,
    /// `AWS_ENDPOINT_URL` (or `AWS_ENDPOINT`), e.g. `http://127.0.0.1:9000` for MinIO; AWS
    /// itself when unset. Buckets are addressed in path style (`ENDPOINT/BUCKET/KEY`).
    pub endpoint: Option<String>,
    /// `AWS_ALLOW_HTTP` = `true` or `1`: allow a plain-HTTP endpoint.
    pub allow_http: bool,
}

impl S3Settings {
    /// The settings from the process environment: `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`,
    /// `AWS_SESSION_TOKEN`, `AWS_REGION` (or `AWS_DEFAULT_REGION`), `AWS_ENDPOINT_URL` (or
    /// `AWS_ENDPOINT`), `AWS_ALLOW_HTTP`. Empty variables count as unset.
    pub fn from_env() -> S3Settings {
        let var = |name: &str| std::env::var(name).ok().filter(|value| !value.is_empty());
        S3Settings {
            access_key_id: var("AWS_ACCESS_KEY_ID"),
            secret_access_key: var("AWS_SECRET_ACCESS_KEY"),
            session_token: var("AWS_SESSION_TOKEN"),
            region: var("AWS_REGION").or_else(|| var("AWS_DEFAULT_REGION")),
            endpoint: var("AWS_ENDPOINT_URL").or_else(|| var("AWS_ENDPOINT")),
            allow_http: var("AWS_ALLOW_HTTP").is_some_and(|v| v.eq_ignore_ascii_case("true") || v == "1"),
        }
    }

    /// The secrets to mask in messages: the keys, the token and the endpoint's userinfo.
    fn secrets(&self) -> Vec<String> {
        let userinfo = self.endpoint.as_deref().and_then(url_userinfo).map(|info| {
            let (user, password) = info.split_once(':').unwrap_or((info, ""));
            [user.to_string(), password.to_string()]
        });
        [&self.access_key_id, &self.secret_access_key, &self.session_token]
            .into_iter()
            .flatten()
            .cloned()
            .chain(userinfo.into_iter().flatten())
            .filter(|secret| !secret.is_empty())
            .collect()
    }
}

impl fmt::Debug for S3Settings {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let hidden = |value: &Option<String>| value.as_ref().map(|_| "***");
        f.debug_struct("S3Settings")
            .field("access_key_id", &hidden(&self.access_key_id))
            .field("secret_access_key", &hidden(&self.secret_access_key))
            .field("session_token", &hidden(&self.session_token))
            .field("region", &self.region)
            .field("endpoint", &self.endpoint.as_deref().map(hide_userinfo))
            .field("allow_http", &self.allow_http)
            .finish()
    }
}

/// How [`Store::open_with`] opens an address.
#[derive(Clone, Debug, Default)]
pub struct OpenOptions {
    /// Create a local folder that does not exist (writing commands); otherwise a missing
    /// folder is [`Error::NoStore`]. Buckets are never created.
    pub create: bool,
    /// How to reach S3, for `s3://` addresses.
    pub s3: S3Settings,
}

/// What a create-only write found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PutOutcome {
    /// The object was written.
    Created,
    /// An object was already there under the key; it was left as it was.
    AlreadyExists,
}

/// An object of a listing.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ObjectInfo {
    /// Its key, e.g. `shared/000001.st`. Listings show every object under the prefix, also
    /// those whose key is not of the layout.
    pub key: String,
    /// Its size in bytes.
    pub size: u64,
    /// When it was written, as the store says.
    pub last_modified: SystemTime,
}

/// The requests a [`Store`] made, by kind ([`Store::requests`]): what `--stats` prints and the
/// tests bound. A listing is one request here whatever its length (S3 pages it by 1,000 keys;
/// `listed` counts the keys).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Requests {
    /// Objects read (`GET`).
    pub get: u64,
    /// Bytes those reads returned.
    pub bytes: u64,
    /// Listings (`LIST`, each however many pages).
    pub list: u64,
    /// Keys the listings returned.
    pub listed: u64,
    /// Objects written (`PUT`).
    pub put: u64,
    /// Objects removed (`DELETE`).
    pub delete: u64,
}

impl Requests {
    /// Objects read and listings: what a reading costs.
    pub fn reads(&self) -> u64 {
        self.get + self.list
    }

    /// The requests made since `before` was taken.
    pub fn since(&self, before: &Requests) -> Requests {
        Requests {
            get: self.get - before.get,
            bytes: self.bytes - before.bytes,
            list: self.list - before.list,
            listed: self.listed - before.listed,
            put: self.put - before.put,
            delete: self.delete - before.delete,
        }
    }
}

impl fmt::Display for Requests {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} get ({} bytes), {} list ({} keys), {} put, {} delete",
            self.get, self.bytes, self.list, self.listed, self.put, self.delete
        )
    }
}

/// A model store: a local folder, an S3 prefix or memory, with the layout of the crate docs.
///
/// Every method is synchronous: the store owns a current-thread tokio runtime and blocks on it,
/// so it must not be called from async code. A `Store` is cheap to clone (the clones share the
/// connection) and can be used from many threads at once.
#[derive(Clone)]
pub struct Store {
    inner: Arc<Inner>,
}

struct Inner {
    /// The address as shown in messages (no credentials).
    url: String,
    objects: Arc<dyn ObjectStore>,
    /// Taken on drop, to shut down without waiting for a blocked file operation.
    runtime: Option<tokio::runtime::Runtime>,
    /// Strings masked in messages.
    secrets: Vec<String>,
    /// The folder of a local store, where what stands at a key is checked before it is read.
    folder: Option<PathBuf>,
    /// What is known of the marker.
    marker: Mutex<MarkerState>,
    /// Observation and action spec of the store's models, once one was read.
    reference: Mutex<Option<Reference>>,
    /// The requests made so far, by kind.
    requests: Mutex<Requests>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        // A file operation stuck in the kernel (what no check foresaw) is left behind instead
        // of holding the process open: every operation already gave up at its time bound.
        if let Some(runtime) = self.runtime.take() {
            runtime.shutdown_background();
        }
    }
}

impl fmt::Debug for Store {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Store").field("url", &self.inner.url).finish_non_exhaustive()
    }
}

/// Where an address points.
#[derive(Debug, PartialEq)]
enum Location {
    Local(PathBuf),
    S3 { bucket: String, prefix: String },
    Memory,
}

impl Store {
    /// Open an existing store for reading and writing, with S3 settings from the environment
    /// ([`S3Settings::from_env`]).
    ///
    /// The address is a folder (a plain path or `file:///absolute/path`), `s3://bucket/prefix`,
    /// or `memory://` (a new empty store held by this `Store` and its clones). A folder that
    /// does not exist is [`Error::NoStore`]. The location is checked: a marker `store.json` of
    /// another format, or objects but no marker, is [`Error::NotAStore`]; an empty location is
    /// an empty store (its marker is written with its first object).
    pub fn open(url: &str) -> Result<Store> {
        Store::open_with(url, &OpenOptions { create: false, s3: S3Settings::from_env() })
    }

    /// [`Store::open`], creating a local folder that does not exist (for writing commands).
    pub fn open_or_create(url: &str) -> Result<Store> {
        Store::open_with(url, &OpenOptions { create: true, s3: S3Settings::from_env() })
    }

    /// [`Store::open`] with explicit options.
    pub fn open_with(url: &str, options: &OpenOptions) -> Result<Store> {
        let location = parse_address(url)?;
        let shown = match &location {
            Location::Local(_) => url.to_string(),
            Location::S3 { bucket, prefix } if prefix.is_empty() => format!("s3://{bucket}"),
            Location::S3 { bucket, prefix } => format!("s3://{bucket}/{prefix}"),
            Location::Memory => "memory://".to_string(),
        };
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(|error| {
            Error::Backend { url: shown.clone(), action: "open", key: String::new(), reason: error.to_string() }
        })?;
        let mut secrets = Vec::new();
        let folder = match &location {
            Location::Local(path) => Some(path.clone()),
            _ => None,
        };
        let objects: Arc<dyn ObjectStore> = match location {
            Location::Memory => Arc::new(InMemory::new()),
            Location::Local(path) => Arc::new(open_folder(url, &path, options.create)?),
            Location::S3 { bucket, prefix } => {
                secrets = options.s3.secrets();
                let s3 = s3_builder(&shown, &bucket, &options.s3)?.build().map_err(|error| Error::Settings {
                    url: shown.clone(),
                    reason: mask(&error.to_string(), &secrets),
                })?;
                if prefix.is_empty() { Arc::new(s3) } else { Arc::new(PrefixStore::new(s3, prefix.as_str())) }
            }
        };
        let store = Store {
            inner: Arc::new(Inner {
                url: shown,
                objects,
                runtime: Some(runtime),
                secrets,
                folder,
                marker: Mutex::new(MarkerState::default()),
                reference: Mutex::new(None),
                requests: Mutex::new(Requests::default()),
            }),
        };
        store.check_marker()?;
        Ok(store)
    }

    /// The address as messages show it: the path as given, `s3://bucket/prefix` or `memory://`.
    pub fn url(&self) -> &str {
        &self.inner.url
    }

    /// Where the store's observation and action spec is kept once found.
    pub(crate) fn reference_cell(&self) -> &Mutex<Option<Reference>> {
        &self.inner.reference
    }

    /// Write `bytes` under `key` unless an object is there already (`PutMode::Create`).
    ///
    /// Of several writers of one key at once, exactly one gets [`PutOutcome::Created`]. The
    /// object appears whole or not at all (see the crate docs for each backend). The first
    /// write to an empty store writes the marker `store.json` first.
    ///
    /// On S3, a create whose answer was lost and that was retried reports
    /// [`PutOutcome::AlreadyExists`] for the object it wrote itself, and a write that failed
    /// with [`Error::Timeout`] may still land: a caller that must know compares the stored
    /// object with its own.
    pub fn put_create(&self, key: &Key, bytes: Vec<u8>) -> Result<PutOutcome> {
        self.put_create_with(key, bytes, None)
    }

    /// [`Store::put_create`] of a model of `spec`: the marker written first records it.
    pub(crate) fn put_create_with(&self, key: &Key, bytes: Vec<u8>, spec: Option<&StoreSpec>) -> Result<PutOutcome> {
        if key.as_str() != MARKER_KEY {
            self.ensure_marker(spec)?;
        }
        self.put_create_raw(key, bytes)
    }

    /// Remove the object under `key` (nothing when there is none). Only repairs remove: a
    /// damaged object (one that does not read back as what its key names) is removed by the
    /// upload or evolver that writes a good one in its place; see the crate docs. And a
    /// refusal record is removed when its refusal is lifted ([`Store::readmit`]).
    pub fn delete(&self, key: &Key) -> Result<()> {
        let objects = &self.inner.objects;
        let path = ObjectPath::from(key.as_str());
        if let Some(kind) = self.non_object(key.as_str()) {
            // A folder or FIFO is not an object: removing it is the operator's.
            return Err(self.not_an_object(key.as_str(), kind));
        }
        self.count(|r| r.delete += 1);
        match self.block("delete", key.as_str(), objects.delete(&path))? {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(error) => Err(self.backend_error("delete", key.as_str(), error)),
        }
    }

    /// The keys under `area/` of a folder store where something other than a regular file
    /// stands (a folder, a FIFO, a device), with what it is; always empty for other stores.
    /// Listings skip those; readers report them ([`Error::NotAnObject`]).
    pub fn non_objects(&self, area: Area) -> Result<Vec<(String, &'static str)>> {
        let Some(folder) = &self.inner.folder else { return Ok(Vec::new()) };
        let entries = match std::fs::read_dir(folder.join(area.prefix())) {
            Ok(entries) => entries,
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(error) => {
                return Err(Error::Backend {
                    url: self.inner.url.clone(),
                    action: "list",
                    key: format!("{}/", area.prefix()),
                    reason: error.to_string(),
                });
            }
        };
        let mut found = Vec::new();
        for entry in entries.flatten() {
            let Some(name) = entry.file_name().to_str().map(str::to_string) else { continue };
            let key = format!("{}/{name}", area.prefix());
            if crate::layout::is_layout_key(&key)
                && let Some(kind) = self.non_object(&key)
            {
                found.push((key, kind));
            }
        }
        found.sort();
        Ok(found)
    }

    /// What stands at `key` in a folder store when it is not a regular file (`None` for a
    /// regular file, nothing, or another backend). Symlinks are followed, as reads follow them.
    fn non_object(&self, key: &str) -> Option<&'static str> {
        let folder = self.inner.folder.as_ref()?;
        let metadata = std::fs::metadata(folder.join(key)).ok()?;
        lfrl_sim::FileKind::not_a_regular_file(&metadata.file_type()).map(lfrl_sim::FileKind::write_noun)
    }

    fn not_an_object(&self, key: &str, kind: &'static str) -> Error {
        Error::NotAnObject { url: self.inner.url.clone(), key: key.to_string(), kind }
    }

    /// The object under `key`, refused without reading it when larger than `max_bytes`.
    pub fn get(&self, key: &Key, max_bytes: u64) -> Result<Vec<u8>> {
        self.get_raw(key.as_str(), max_bytes)
    }

    /// Every object under `area/`, sorted by key (the backend pages through long listings).
    pub fn list(&self, area: Area) -> Result<Vec<ObjectInfo>> {
        self.list_raw(Some(area.prefix()))
    }

    /// The objects under `area/` whose keys sort after `after` (a key or the start of one, e.g.
    /// `shared/000010.st`), sorted by key, at most `max` of them (`None`: all). On S3 this is
    /// one listing that starts there (`start-after`), so its length is what follows `after`,
    /// not the whole area; a folder store reads its folder and keeps what follows.
    pub fn list_after(&self, area: Area, after: &str, max: Option<usize>) -> Result<Vec<ObjectInfo>> {
        let objects = &self.inner.objects;
        let prefix = ObjectPath::from(area.prefix());
        let shown = format!("{}/", area.prefix());
        let offset = ObjectPath::from(after);
        let max = max.unwrap_or(usize::MAX);
        let listing = async {
            let mut stream = objects.list_with_offset(Some(&prefix), &offset);
            let mut metas = Vec::new();
            // The stream asks for the next page only when it is read: stop at `max`.
            while metas.len() < max {
                match stream.try_next().await? {
                    Some(meta) => metas.push(meta),
                    None => break,
                }
            }
            Ok::<_, object_store::Error>(metas)
        };
        self.count(|r| r.list += 1);
        let metas = self.block("list", &shown, listing)?.map_err(|error| self.backend_error("list", &shown, error))?;
        Ok(self.infos(metas))
    }

    /// Write `bytes` under `key`, replacing what is there: only for hints, objects that may be
    /// stale or missing and are checked against create-only objects before use.
    pub(crate) fn put_overwrite(&self, key: &Key, bytes: Vec<u8>) -> Result<()> {
        if let Some(kind) = self.non_object(key.as_str()) {
            return Err(self.not_an_object(key.as_str(), kind));
        }
        self.ensure_marker(None)?;
        let path = ObjectPath::from(key.as_str());
        self.count(|r| r.put += 1);
        let result = self.block("write", key.as_str(), self.inner.objects.put(&path, PutPayload::from(bytes)))?;
        result.map(|_| ()).map_err(|error| self.backend_error("write", key.as_str(), error))
    }

    /// The object under `key` with its size and time, refused without reading it when larger
    /// than `max_bytes`.
    pub fn get_with_info(&self, key: &Key, max_bytes: u64) -> Result<(Vec<u8>, ObjectInfo)> {
        self.get_meta_raw(key.as_str(), max_bytes)
    }

    /// The requests this store (and its clones) made so far, by kind.
    pub fn requests(&self) -> Requests {
        *self.inner.requests.lock().expect("requests poisoned")
    }

    /// Count the requests from zero again.
    pub fn reset_requests(&self) {
        *self.inner.requests.lock().expect("requests poisoned") = Requests::default();
    }

    fn count(&self, change: impl FnOnce(&mut Requests)) {
        change(&mut self.inner.requests.lock().expect("requests poisoned"));
    }

    fn infos(&self, metas: Vec<object_store::ObjectMeta>) -> Vec<ObjectInfo> {
        self.count(|r| r.listed += metas.len() as u64);
        let mut infos: Vec<ObjectInfo> = metas
            .into_iter()
            .map(|meta| ObjectInfo {
                key: meta.location.to_string(),
                size: meta.size,
                last_modified: meta.last_modified.into(),
            })
            .collect();
        infos.sort_by(|a, b| a.key.cmp(&b.key));
        infos
    }

    // ----- Raw operations, each bounded by OPERATION_TIMEOUT.

    fn put_create_raw(&self, key: &Key, bytes: Vec<u8>) -> Result<PutOutcome> {
        if let Some(kind) = self.non_object(key.as_str()) {
            return Err(self.not_an_object(key.as_str(), kind));
        }
        let objects = &self.inner.objects;
        let path = ObjectPath::from(key.as_str());
        let options = PutOptions::from(PutMode::Create);
        self.count(|r| r.put += 1);
        let result = self.block("write", key.as_str(), objects.put_opts(&path, PutPayload::from(bytes), options))?;
        match result {
            Ok(_) => Ok(PutOutcome::Created),
            Err(object_store::Error::AlreadyExists { .. }) => Ok(PutOutcome::AlreadyExists),
            Err(error) => Err(self.backend_error("write", key.as_str(), error)),
        }
    }

    fn get_raw(&self, key: &str, max_bytes: u64) -> Result<Vec<u8>> {
        self.get_meta_raw(key, max_bytes).map(|(bytes, _)| bytes)
    }

    fn get_meta_raw(&self, key: &str, max_bytes: u64) -> Result<(Vec<u8>, ObjectInfo)> {
        // A FIFO would block the read forever, a folder is no object: never opened.
        if let Some(kind) = self.non_object(key) {
            return Err(self.not_an_object(key, kind));
        }
        let objects = &self.inner.objects;
        let path = ObjectPath::from(key);
        let read = async {
            let result = objects.get(&path).await?;
            let meta = result.meta.clone();
            if meta.size > max_bytes {
                return Ok(Err(meta.size));
            }
            Ok(Ok((result.bytes().await?, meta)))
        };
        self.count(|r| r.get += 1);
        match self.block("read", key, read)? {
            Ok(Ok((bytes, meta))) => {
                self.count(|r| r.bytes += bytes.len() as u64);
                let info =
                    ObjectInfo { key: key.to_string(), size: meta.size, last_modified: meta.last_modified.into() };
                Ok((bytes.to_vec(), info))
            }
            Ok(Err(size)) => {
                Err(Error::TooLarge { url: self.inner.url.clone(), key: key.to_string(), size, max: max_bytes })
            }
            Err(error) => Err(self.backend_error("read", key, error)),
        }
    }

    /// The first `len` bytes of the object under `key` (all of it when shorter) and its size.
    pub(crate) fn get_prefix(&self, key: &Key, len: u64) -> Result<(Vec<u8>, u64)> {
        if let Some(kind) = self.non_object(key.as_str()) {
            return Err(self.not_an_object(key.as_str(), kind));
        }
        let options = GetOptions { range: Some(GetRange::Bounded(0..len.max(1))), ..GetOptions::default() };
        let path = ObjectPath::from(key.as_str());
        let read = async {
            let result = self.inner.objects.get_opts(&path, options).await?;
            let size = result.meta.size;
            Ok::<_, object_store::Error>((result.bytes().await?, size))
        };
        self.count(|r| r.get += 1);
        let (bytes, size) =
            self.block("read", key.as_str(), read)?.map_err(|error| self.backend_error("read", key.as_str(), error))?;
        self.count(|r| r.bytes += bytes.len() as u64);
        Ok((bytes.to_vec(), size))
    }

    fn list_raw(&self, prefix: Option<&str>) -> Result<Vec<ObjectInfo>> {
        let objects = &self.inner.objects;
        let path = prefix.map(ObjectPath::from);
        let shown = prefix.map_or(String::new(), |p| format!("{p}/"));
        let listing = objects.list(path.as_ref()).try_collect::<Vec<_>>();
        self.count(|r| r.list += 1);
        let metas = self.block("list", &shown, listing)?.map_err(|error| self.backend_error("list", &shown, error))?;
        Ok(self.infos(metas))
    }

    /// The first object of the whole location, if any.
    fn list_first(&self) -> Result<Option<String>> {
        let objects = &self.inner.objects;
        // A zero-byte `prefix/` object is a folder marker (S3 consoles make them), not content.
        let first = async {
            let mut stream = objects.list(None);
            loop {
                match stream.try_next().await {
                    Ok(Some(meta)) if meta.size == 0 && is_folder_marker(meta.location.as_ref()) => continue,
                    other => break other,
                }
            }
        };
        self.count(|r| r.list += 1);
        let meta = self.block("list", "", first)?.map_err(|error| self.backend_error("list", "", error))?;
        Ok(meta.map(|meta| meta.location.to_string()))
    }

    /// Run `future` on the store's runtime, failing after [`OPERATION_TIMEOUT`].
    fn block<T>(&self, action: &'static str, key: &str, future: impl Future<Output = T>) -> Result<T> {
        let runtime = self.inner.runtime.as_ref().expect("the runtime lives as long as the store");
        runtime.block_on(async { tokio::time::timeout(OPERATION_TIMEOUT, future).await }).map_err(|_| Error::Timeout {
            url: self.inner.url.clone(),
            action,
            key: key.to_string(),
            seconds: OPERATION_TIMEOUT.as_secs(),
        })
    }

    /// One clear line for a backend error, secrets masked.
    fn backend_error(&self, action: &'static str, key: &str, error: object_store::Error) -> Error {
        let url = self.inner.url.clone();
        let key = key.to_string();
        let text = error_chain(&error);
        let reason = if text.contains("NoSuchBucket") {
            "the bucket does not exist".to_string()
        } else if let object_store::Error::NotFound { .. } = error {
            return Error::NotFound { url, key };
        } else if matches!(
            error,
            object_store::Error::PermissionDenied { .. } | object_store::Error::Unauthenticated { .. }
        ) || text.contains("InvalidAccessKeyId")
            || text.contains("SignatureDoesNotMatch")
        {
            format!(
                "access denied (check AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY): {}",
                short_reason(&text, &self.inner.secrets)
            )
        } else {
            short_reason(&text, &self.inner.secrets)
        };
        Error::Backend { url, action, key, reason }
    }
}

/// Where `url` points, or why it is no address this crate opens.
fn parse_address(url: &str) -> Result<Location> {
    let refuse = |reason: &str| Error::Address { url: hide_userinfo(url), reason: reason.to_string() };
    if url.trim().is_empty() {
        return Err(refuse("the address is empty"));
    }
    let Some((scheme, rest)) = url.split_once("://") else {
        // `s3:/fleet/lab`, `file:x`, `s3//fleet/lab`: a URL mistyped, not a folder to make.
        let lower = url.to_ascii_lowercase();
        let mistyped = ["s3", "file", "memory", "http", "https"]
            .iter()
            .any(|scheme| lower.starts_with(&format!("{scheme}:")) || lower.starts_with(&format!("{scheme}//")));
        if mistyped {
            return Err(refuse("a malformed URL: write s3://bucket/prefix, file:///path, memory://, or a folder path"));
        }
        return Ok(Location::Local(PathBuf::from(url)));
    };
    match scheme.to_ascii_lowercase().as_str() {
        "file" => {
            let path = rest.strip_prefix("localhost").unwrap_or(rest);
            if !path.starts_with('/') {
                return Err(refuse("a file:// address takes an absolute path: file:///path/to/store"));
            }
            Ok(Location::Local(PathBuf::from(path)))
        }
        "memory" if rest.is_empty() => Ok(Location::Memory),
        "memory" => Err(refuse("a memory store has no path: use memory://")),
        "s3" => {
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            if bucket.contains('@') || bucket.contains(':') {
                return Err(refuse(
                    "credentials go in AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY, the endpoint in AWS_ENDPOINT_URL, not in the address",
                ));
            }
            if rest.contains(['?', '#']) {
                return Err(refuse("an s3:// address has no query or fragment"));
            }
            check_bucket(bucket).map_err(|reason| refuse(&reason))?;
            let prefix = prefix.trim_end_matches('/');
            if !prefix.is_empty() {
                let bad = prefix.split('/').find(|segment| segment.is_empty() || *segment == "." || *segment == "..");
                if let Some(segment) = bad {
                    return Err(refuse(&format!("the prefix has a segment {segment:?}")));
                }
                ObjectPath::parse(prefix).map_err(|error| refuse(&format!("invalid prefix: {error}")))?;
            }
            Ok(Location::S3 { bucket: bucket.to_string(), prefix: prefix.to_string() })
        }
        _ => Err(refuse("use a folder, file://, s3:// or memory://")),
    }
}

/// S3's bucket naming rules, in short: 3 to 63 lowercase letters, digits, dots and hyphens,
/// starting and ending with a letter or digit.
fn check_bucket(bucket: &str) -> std::result::Result<(), String> {
    let allowed = bucket.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'.' || b == b'-');
    let ends = |b: Option<u8>| b.is_some_and(|b| b.is_ascii_lowercase() || b.is_ascii_digit());
    if (3..=63).contains(&bucket.len()) && allowed && ends(bucket.bytes().next()) && ends(bucket.bytes().last()) {
        Ok(())
    } else {
        Err(format!(
            "invalid bucket name {bucket:?}: 3 to 63 lowercase letters, digits, dots and hyphens, s3://bucket/prefix"
        ))
    }
}

/// `scheme://user:password@rest` shown as `scheme://***@rest`.
fn hide_userinfo(url: &str) -> String {
    match url.split_once("://") {
        Some((scheme, rest)) => match rest.split_once('/').unwrap_or((rest, "")) {
            (authority, path) if authority.contains('@') => {
                let host = authority.rsplit_once('@').map_or("", |(_, host)| host);
                let slash = if rest.contains('/') { "/" } else { "" };
                format!("{scheme}://***@{host}{slash}{path}")
            }
            _ => url.to_string(),
        },
        None => url.to_string(),
    }
}

/// The local folder of a store, created if asked.
fn open_folder(url: &str, path: &std::path::Path, create: bool) -> Result<LocalFileSystem> {
    let io_error = |error: std::io::Error| Error::Backend {
        url: url.to_string(),
        action: "open",
        key: String::new(),
        reason: error.to_string(),
    };
    match std::fs::metadata(path) {
        Ok(meta) if meta.is_dir() => {}
        Ok(_) => {
            return Err(Error::NotAStore { url: url.to_string(), reason: "it is a file, not a folder".to_string() });
        }
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => {
            if !create {
                return Err(Error::NoStore { path: url.to_string() });
            }
            std::fs::create_dir_all(path).map_err(io_error)?;
        }
        Err(error) => return Err(io_error(error)),
    }
    let folder = LocalFileSystem::new_with_prefix(path).map_err(|error| Error::Backend {
        url: url.to_string(),
        action: "open",
        key: String::new(),
        reason: error.to_string(),
    })?;
    // Durable objects: each write is fsynced with its folder before it counts as done.
    Ok(folder.with_fsync(true))
}

/// The S3 client of a bucket: explicit settings only (no instance metadata, no config files),
/// bounded timeouts and retries, create-only writes with `If-None-Match: *`.
fn s3_builder(url: &str, bucket: &str, settings: &S3Settings) -> Result<AmazonS3Builder> {
    let settings_error = |reason: String| Error::Settings { url: url.to_string(), reason };
    let (Some(access_key_id), Some(secret_access_key)) = (&settings.access_key_id, &settings.secret_access_key) else {
        return Err(settings_error("no credentials: set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY".to_string()));
    };
    let mut client = ClientOptions::new().with_connect_timeout(CONNECT_TIMEOUT).with_timeout(REQUEST_TIMEOUT);
    if settings.endpoint.as_deref().is_some_and(|endpoint| endpoint.starts_with("http://")) {
        // A plain-HTTP endpoint verifies no certificate: skip reading the system trust store,
        // about 8 ms of the 38 a whole `lfrl download` took against a local moto.
        client = client.with_no_system_certificates(true);
    }
    let retry = RetryConfig {
        backoff: BackoffConfig {
            init_backoff: Duration::from_millis(200),
            max_backoff: Duration::from_secs(2),
            base: 2.0,
        },
        max_retries: MAX_RETRIES,
        retry_timeout: Duration::from_secs(8),
    };
    let mut builder = AmazonS3Builder::new()
        .with_bucket_name(bucket)
        .with_region(settings.region.as_deref().unwrap_or("us-east-1"))
        .with_access_key_id(access_key_id)
        .with_secret_access_key(secret_access_key)
        .with_client_options(client)
        .with_allow_http(settings.allow_http)
        .with_retry(retry)
        // Create-only writes send `If-None-Match: *` (AWS S3, MinIO, moto, R2 honour it).
        .with_conditional_put(object_store::aws::S3ConditionalPut::ETagMatch);
    if let Some(token) = &settings.session_token {
        builder = builder.with_token(token);
    }
    if let Some(endpoint) = &settings.endpoint {
        if endpoint.starts_with("http://") && !settings.allow_http {
            return Err(settings_error(format!(
                "the endpoint {endpoint} is plain HTTP: set AWS_ALLOW_HTTP=true to use it"
            )));
        }
        builder = builder.with_endpoint(endpoint);
    }
    Ok(builder)
}

/// The error and its sources, one after the other, each only once.
fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let message = cause.to_string();
        // object_store's errors nest with the same `Generic S3 error: ` at every level.
        let message = match message.split_once(" error: ") {
            Some((kind, rest)) if text.contains(&format!("{kind} error: ")) => rest.to_string(),
            _ => message,
        };
        if !text.contains(&message) {
            text.push_str(": ");
            text.push_str(&message);
        }
        source = cause.source();
    }
    text
}

/// A backend's message made one short line: an S3 error body's code and message when there is
/// one, whitespace collapsed, secrets masked, cut to [`MAX_REASON_CHARS`].
fn short_reason(text: &str, secrets: &[String]) -> String {
    let tag = |name: &str| {
        let start = text.find(&format!("<{name}>"))? + name.len() + 2;
        let end = start + text[start..].find(&format!("</{name}>"))?;
        Some(text[start..end].to_string())
    };
    let status = text.find("status code: ").map(|i| {
        let rest = &text[i + "status code: ".len()..];
        rest.split(':').next().unwrap_or(rest).trim().to_string()
    });
    let line = match (tag("Code"), tag("Message")) {
        (Some(code), Some(message)) => match status {
            Some(status) => format!("{status}: {code}: {message}"),
            None => format!("{code}: {message}"),
        },
        _ => text.split_whitespace().collect::<Vec<_>>().join(" "),
    };
    let line = mask(&line, secrets);
    if line.chars().count() > MAX_REASON_CHARS {
        let cut: String = line.chars().take(MAX_REASON_CHARS).collect();
        format!("{cut}...")
    } else {
        line
    }
}

/// Whether `key` (relative to the store) names a folder marker: empty, or ending in `/`.
fn is_folder_marker(key: &str) -> bool {
    key.is_empty() || key.ends_with('/')
}

/// The `user:password` of `scheme://user:password@host/..`, if any.
fn url_userinfo(url: &str) -> Option<&str> {
    let rest = url.split_once("://")?.1;
    let authority = rest.split(['/', '?', '#']).next().unwrap_or(rest);
    authority.rsplit_once('@').map(|(info, _)| info)
}

/// `text` with the userinfo of every URL in it (`http://user:pass@host` -> `http://***@host`)
/// and every secret replaced by `***`. A secret is masked where it stands as a whole word
/// (not inside a longer run of letters and digits), so a one-letter key does not mask every
/// such letter of the message.
fn mask(text: &str, secrets: &[String]) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(at) = rest.find("://") {
        let (head, tail) = rest.split_at(at + 3);
        out.push_str(head);
        let authority_len =
            tail.find(|c: char| c == '/' || c == '?' || c == '#' || c.is_whitespace()).unwrap_or(tail.len());
        match tail[..authority_len].rfind('@') {
            Some(userinfo_end) => {
                out.push_str("***");
                rest = &tail[userinfo_end..];
            }
            None => rest = tail,
        }
    }
    out.push_str(rest);
    secrets.iter().filter(|s| !s.is_empty()).fold(out, |text, secret| mask_word(&text, secret))
}

/// `text` with `secret` replaced by `***` where no letter or digit touches it on either side.
fn mask_word(text: &str, secret: &str) -> String {
    let word = |c: Option<char>| c.is_some_and(char::is_alphanumeric);
    let mut out = String::with_capacity(text.len());
    let mut last = 0;
    for (at, _) in text.match_indices(secret) {
        if at < last {
            continue;
        }
        let before = text[..at].chars().next_back();
        let after = text[at + secret.len()..].chars().next();
        if !word(before) && !word(after) {
            out.push_str(&text[last..at]);
            out.push_str("***");
            last = at + secret.len();
        }
    }
    out.push_str(&text[last..]);
    out
}

mod marker;
#[cfg(test)]
mod tests;
