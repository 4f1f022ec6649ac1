//! The backends a store runs on, each as a fresh, empty store: a local folder, `memory://`, and
//! S3 on two servers started for the test (bucket `fleet`, prefix `lab`): moto, a mock, and
//! SeaweedFS, a real store with its own consistency behaviour.

use lfrl_cloud::{OpenOptions, Store};

use crate::moto::MotoServer;
use crate::seaweedfs::SeaweedServer;

/// What keeps a backend alive: its folder or its server.
enum Guard {
    Folder(#[allow(dead_code)] tempfile::TempDir),
    Memory,
    S3(#[allow(dead_code)] MotoServer),
    SeaweedFs(#[allow(dead_code)] SeaweedServer),
}

/// A fresh store, and the means to open other handles on it.
pub struct Backend {
    /// The store the case works on.
    pub store: Store,
    url: String,
    options: OpenOptions,
    guard: Guard,
}

impl Backend {
    /// A store in a new temporary folder.
    pub fn folder() -> Backend {
        let dir = tempfile::tempdir().unwrap();
        let url = dir.path().to_str().unwrap().to_string();
        let options = OpenOptions::default();
        Backend { store: Store::open_with(&url, &options).unwrap(), url, options, guard: Guard::Folder(dir) }
    }

    /// A `memory://` store.
    pub fn memory() -> Backend {
        let (url, options) = ("memory://".to_string(), OpenOptions::default());
        Backend { store: Store::open_with(&url, &options).unwrap(), url, options, guard: Guard::Memory }
    }

    /// `s3://fleet/lab` on a moto server of its own.
    pub fn s3() -> Backend {
        let server = MotoServer::start();
        server.create_bucket("fleet");
        let (url, options) = ("s3://fleet/lab".to_string(), server.options());
        Backend { store: Store::open_with(&url, &options).unwrap(), url, options, guard: Guard::S3(server) }
    }

    /// `s3://fleet/lab` on a SeaweedFS server of its own (`weed mini`).
    pub fn seaweedfs() -> Backend {
        let server = SeaweedServer::start();
        let (url, options) = ("s3://fleet/lab".to_string(), server.options());
        Backend { store: Store::open_with(&url, &options).unwrap(), url, options, guard: Guard::SeaweedFs(server) }
    }

    /// The store's address.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Another handle on the same store, as another process or machine opens it (a clone for
    /// `memory://`, where each opening is a new store).
    pub fn reopen(&self) -> Store {
        match self.guard {
            Guard::Memory => self.store.clone(),
            Guard::Folder(_) | Guard::S3(_) | Guard::SeaweedFs(_) => {
                Store::open_with(&self.url, &self.options).unwrap()
            }
        }
    }

    /// The options the store was opened with.
    pub fn options(&self) -> &OpenOptions {
        &self.options
    }
}
