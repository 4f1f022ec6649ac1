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
