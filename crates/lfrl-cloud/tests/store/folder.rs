//! What only a local folder has: files beside the objects, paths that are not folders.

use lfrl_cloud::{Area, MARKER_KEY, Store};

use crate::backend::Backend;
use crate::fixture::{private, shared};

#[test]
fn the_marker_is_a_file_in_the_folder() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().to_str().unwrap()).unwrap();
    assert!(!dir.path().join(MARKER_KEY).exists(), "opening writes nothing");
    store.upload_private_model(&private(1)).unwrap();
    let marker: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join(MARKER_KEY)).unwrap()).unwrap();
    assert_eq!((&marker["format"], &marker["version"]), (&serde_json::json!("lfrl-store"), &serde_json::json!(1)));
    assert!(marker["obs_spec"].is_object() && marker["action_spec"].is_object(), "{marker}");
}

#[test]
fn stray_files_in_a_folder_are_not_models() {
    let backend = Backend::folder();
    let (dir, store) = (std::path::Path::new(backend.url()), &backend.store);
    store.put_generation(2, &shared(2, 1).to_bytes().unwrap()).unwrap();
    let sha = private(1).tensor_sha256();
    for stray in ["shared/2.st", "shared/000002.st.tmp", "shared/notes.txt", "privates/abc.st"] {
        std::fs::create_dir_all(dir.join(stray).parent().unwrap()).unwrap();
        std::fs::write(dir.join(stray), b"x").unwrap();
    }
    // What a writer killed mid-write leaves: a staging file, never listed.
    std::fs::write(dir.join(format!("privates/{sha}.st#1")), b"half").unwrap();
    assert_eq!(store.generations().unwrap(), vec![2]);
    assert!(store.privates().unwrap().is_empty());
    let listed: Vec<String> = store.list(Area::Privates).unwrap().into_iter().map(|o| o.key).collect();
    assert_eq!(listed, vec!["privates/abc.st".to_string()]);
    // The upload still goes through.
    assert!(store.upload_private_model(&private(1)).unwrap().new);
    assert_eq!(store.get_private(&sha).unwrap().0, private(1));
}

#[test]
fn what_is_not_a_store_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_string();

    // A path that does not exist: reading refuses it, writing creates it.
    let missing = path("missing/store");
    let error = Store::open(&missing).unwrap_err().to_string();
    assert_eq!(error, format!("no store at {missing}"));
    let created = Store::open_or_create(&format!("file://{missing}")).unwrap();
    assert!(std::path::Path::new(&missing).is_dir());
    created.upload_private_model(&private(1)).unwrap();
    assert_eq!(Store::open(&missing).unwrap().privates().unwrap().len(), 1);

    // A regular file.
    std::fs::write(path("model.st"), private(1).to_bytes().unwrap()).unwrap();
    for open in [Store::open, Store::open_or_create] {
        let error = open(&path("model.st")).unwrap_err().to_string();
        assert!(error.ends_with("is not an lfrl store: it is a file, not a folder"), "{error}");
    }

    // A folder of other files.
    std::fs::create_dir(path("runs")).unwrap();
    std::fs::write(path("runs/notes.txt"), b"hello").unwrap();
    let error = Store::open_or_create(&path("runs")).unwrap_err().to_string();
    assert_eq!(error, format!("{} is not an lfrl store: it holds other files and no store.json", path("runs")));

    // Another marker, another version.
    for (marker, needle) in [
        (r#"{"format":"something","version":1}"#, "has format \"something\""),
        (r#"{"format":"lfrl-store","version":2}"#, "layout version 2"),
        ("not json", "not an lfrl store marker"),
    ] {
        let name = format!("m{}", marker.len());
        std::fs::create_dir(path(&name)).unwrap();
        std::fs::write(path(&name).to_string() + "/store.json", marker).unwrap();
        let error = Store::open(&path(&name)).unwrap_err().to_string();
        assert!(error.contains(needle), "{error}");
    }

    // An empty folder is an empty store.
    std::fs::create_dir(path("empty")).unwrap();
    let empty = Store::open(&path("empty")).unwrap();
    assert!(empty.privates().unwrap().is_empty() && empty.generations().unwrap().is_empty());
    assert!(empty.refused().unwrap().is_empty());
}

/// `mkfifo` at `path`.
fn mkfifo(path: &std::path::Path) {
    let status = std::process::Command::new("mkfifo").arg(path).status().unwrap();
    assert!(status.success(), "mkfifo {}", path.display());
}

/// A FIFO or a folder where an object should be is reported as such at once, never opened
/// (a FIFO would block the read, and the process at its exit) (issue 24, item 11).
#[test]
fn a_fifo_or_a_folder_where_an_object_should_be_is_reported() {
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    mkfifo(&dir.path().join(MARKER_KEY));
    let started = Instant::now();
    let error = Store::open(dir.path().to_str().unwrap()).unwrap_err().to_string();
    assert!(started.elapsed() < Duration::from_secs(5), "{:?}", started.elapsed());
    assert!(error.contains("store.json is not an object but a FIFO"), "{error}");

    let config = || lfrl_cloud::EvolveConfig {
        min_privates: 1,
        fusion: lfrl_fusion::FusionConfig { samples: 500, max_epochs: 1, patience: 0, ..Default::default() },
        threads: 1,
        admission: lfrl_cloud::AdmissionConfig::off(),
    };
    for make in [mkfifo as fn(&std::path::Path), |p: &std::path::Path| std::fs::create_dir(p).unwrap()] {
        let backend = Backend::folder();
        let (root, store) = (std::path::Path::new(backend.url()), &backend.store);
        for generation in [1, 2] {
            store.put_generation(generation, &shared(generation, generation.into()).to_bytes().unwrap()).unwrap();
        }
        store.upload_private_model(&crate::fixture::trained_private(1)).unwrap();
        make(&root.join("shared/000003.st"));
        let started = Instant::now();
        let state = lfrl_cloud::StoreState::read(store).unwrap();
        assert_eq!(state.unreadable.len(), 1, "{:?}", state.unreadable);
        assert_eq!(state.unreadable[0].0, 3);
        assert!(state.unreadable[0].1.starts_with("not an object but a "), "{:?}", state.unreadable);
        let error = lfrl_cloud::evolve(store, &config(), &mut lfrl_fusion::NoObserver).unwrap_err().to_string();
        assert!(error.contains("shared/000003.st") && error.contains("not an object but a "), "{error}");
        assert!(started.elapsed() < Duration::from_secs(5), "no fusion, no wait: {:?}", started.elapsed());
        // A private's key: the upload says so instead of "already there".
        let sha = private(9).tensor_sha256();
        make(&root.join(format!("privates/{sha}.st")));
        let error = store.upload_private_model(&private(9)).unwrap_err().to_string();
        assert!(error.contains(&format!("privates/{sha}.st is not an object but a ")), "{error}");
        let damaged = lfrl_cloud::StoreState::read(store).unwrap().damaged;
        assert!(damaged.iter().any(|d| d.key == format!("privates/{sha}.st")), "{damaged:?}");
    }
}

/// A 700 MB sparse file where a generation should be is listed as damaged without being read
/// (issue 24, item 10).
#[test]
fn a_huge_generation_is_listed_as_damaged_unread() {
    let backend = Backend::folder();
    let (root, store) = (std::path::Path::new(backend.url()), &backend.store);
    for generation in [1, 2] {
        store.put_generation(generation, &shared(generation, generation.into()).to_bytes().unwrap()).unwrap();
    }
    let file = std::fs::File::create(root.join("shared/000003.st")).unwrap();
    file.set_len(700_000_000).unwrap();
    let state = lfrl_cloud::StoreState::read(store).unwrap();
    assert_eq!(state.generations.len(), 2);
    assert_eq!(state.unreadable.len(), 1);
    assert!(state.unreadable[0].1.contains("700000000 bytes, more than the"), "{:?}", state.unreadable);
}

/// Counts the epochs of the fusions it observes, and breaks the store's `shared/` (a file in
/// its place) at the first one when asked.
struct Breaker {
    root: std::path::PathBuf,
    epochs: usize,
    break_at_first: bool,
}

impl lfrl_fusion::FusionObserver for Breaker {
    fn on_epoch(&mut self, _epoch: usize, _train: f64, _val: f64) {
        self.epochs += 1;
        if self.break_at_first && self.epochs == 1 {
            std::fs::write(self.root.join("shared"), b"in the way").unwrap();
        }
    }
}

/// A publish that fails after the fusion is written again by the evolver's next evolution with
/// the fused bytes, without fusing again (issue 24, item 12).
#[test]
fn a_failed_publish_is_written_again_without_fusing_again() {
    let backend = Backend::folder();
    let (root, store) = (std::path::Path::new(backend.url()), &backend.store);
    let sha = store.upload_private_model(&crate::fixture::trained_private(1)).unwrap().sha256;
    let config = lfrl_cloud::EvolveConfig {
        min_privates: 1,
        fusion: lfrl_fusion::FusionConfig { samples: 500, max_epochs: 2, patience: 0, ..Default::default() },
        threads: 1,
        admission: lfrl_cloud::AdmissionConfig::off(),
    };
    let mut evolver = lfrl_cloud::Evolver::new(store, config);
    let mut breaker = Breaker { root: root.to_path_buf(), epochs: 0, break_at_first: true };
    let error = evolver.evolve(&mut breaker).unwrap_err().to_string();
    assert!(error.contains("cannot write shared/000001.st"), "{error}");
    assert_eq!(evolver.unpublished(), Some(1));
    assert!(store.generations().unwrap().is_empty());

    std::fs::remove_file(root.join("shared")).unwrap();
    let mut counter = Breaker { root: root.to_path_buf(), epochs: 0, break_at_first: false };
    let evolution = evolver.evolve(&mut counter).unwrap();
    let published = evolution.published.expect("1G written");
    assert!(published.retried && published.created);
    assert_eq!(counter.epochs, 0, "no second fusion");
    assert_eq!(published.fused, vec![sha]);
    assert_eq!(store.get_generation(1).unwrap().0, published.model);
    assert_eq!(evolver.unpublished(), None);
}
