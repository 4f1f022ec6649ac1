//! Unit tests on `memory://` and on temporary folders.

use lfrl_rl::ModelFile;
use lfrl_rl::network::MlpParams;
use rand::SeedableRng;

use crate::*;

/// A small model (28 -> 8 -> 5) of the simulator's spec, `kind` and `generation` as given.
fn model(kind: &str, generation: Option<u32>, seed: u64) -> ModelFile {
    let provenance = match (kind, generation) {
        ("shared", Some(generation)) => lfrl_rl::Provenance::Shared(lfrl_rl::SharedOrigin {
            tensor_sha256: None,
            generation,
            inputs: Vec::new(),
            fusion_config: "{}".to_string(),
            fit: lfrl_rl::FitReport { r2: 1.0, mse: 0.0, action_agreement: 1.0, mean_regret: 0.0 },
        }),
        ("private", None) => lfrl_rl::Provenance::Private(lfrl_rl::PrivateOrigin::default()),
        _ => lfrl_rl::Provenance::Unrecorded,
    };
    ModelFile::builder().hidden(&[8]).env_steps(1000).seed(seed).provenance(provenance).build()
}

fn private(seed: u64) -> ModelFile {
    model("private", None, seed)
}

fn shared(generation: u32, seed: u64) -> ModelFile {
    model("shared", Some(generation), seed)
}

/// `model`'s file with its last parameter replaced by NaN (the data section is at the end).
fn with_nan(model: &ModelFile) -> Vec<u8> {
    let mut bytes = model.to_bytes().unwrap();
    let n = bytes.len();
    bytes[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    bytes
}

fn memory() -> Store {
    Store::open("memory://").unwrap()
}

/// A store in a new temporary folder (kept alive by the returned guard).
fn folder() -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().to_str().unwrap()).unwrap();
    (dir, store)
}

fn on_both(test: impl Fn(&Store)) {
    test(&memory());
    let (_dir, store) = folder();
    test(&store);
}

#[test]
fn put_create_twice_keeps_the_first_object() {
    on_both(|store| {
        let key = Key::private(&private(1).tensor_sha256()).unwrap();
        assert_eq!(store.put_create(&key, b"first".to_vec()).unwrap(), PutOutcome::Created);
        assert_eq!(store.put_create(&key, b"second".to_vec()).unwrap(), PutOutcome::AlreadyExists);
        assert_eq!(store.get(&key, 100).unwrap(), b"first");
        let error = store.get(&key, 4).unwrap_err();
        assert!(matches!(error, Error::TooLarge { size: 5, max: 4, .. }), "{error}");
        let missing = Key::shared(7).unwrap();
        let error = store.get(&missing, 100).unwrap_err();
        assert!(matches!(error, Error::NotFound { .. }), "{error}");
        assert!(error.to_string().contains("shared/000007.st not found"), "{error}");
    });
}

#[test]
fn the_marker_is_written_with_the_first_object() {
    let (dir, store) = folder();
    assert!(!dir.path().join(MARKER_KEY).exists(), "opening writes nothing");
    store.upload_private_model(&private(1)).unwrap();
    let marker: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join(MARKER_KEY)).unwrap()).unwrap();
    assert_eq!(marker, serde_json::json!({"format": "lfrl-store", "version": 1}));
    // Reopened, the store has its model.
    let again = Store::open(dir.path().to_str().unwrap()).unwrap();
    assert_eq!(again.privates().unwrap(), vec![private(1).tensor_sha256()]);
}

#[test]
fn upload_is_idempotent_and_named_by_the_tensor_hash() {
    on_both(|store| {
        let model = private(3);
        let first = store.upload_private(&model.to_bytes().unwrap()).unwrap();
        assert!(first.new);
        assert_eq!(first.sha256, model.tensor_sha256());
        assert_eq!(first.key.as_str(), format!("privates/{}.st", first.sha256));
        // The same tensors with other metadata are the same private.
        let mut renamed = model.clone();
        renamed.meta.extra.insert("note".to_string(), "r2".to_string());
        let second = store.upload_private_model(&renamed).unwrap();
        assert_eq!((second.key.clone(), second.new), (first.key.clone(), false));
        assert_eq!(store.privates().unwrap(), vec![first.sha256.clone()]);
        let (back, bytes) = store.get_private(&first.sha256).unwrap();
        assert_eq!(back, model, "the first upload's file stays");
        assert_eq!(bytes, model.to_bytes().unwrap());
        let listed = store.list(Area::Privates).unwrap();
        assert_eq!(listed.len(), 1);
        assert_eq!(listed[0].key, first.key.as_str());
        assert_eq!(listed[0].size, bytes.len() as u64);
    });
}

#[test]
fn uploads_are_refused_before_anything_is_written() {
    on_both(|store| {
        let refused = |result: Result<UploadOutcome>| match result {
            Err(Error::Refused(reason)) => reason,
            other => panic!("expected a refusal, got {other:?}"),
        };
        let reason = refused(store.upload_private(b"not a model"));
        assert!(reason.contains("not a valid model file"), "{reason}");
        let reason = refused(store.upload_private(&with_nan(&private(1))));
        assert!(reason.contains("not a valid model file") && reason.contains("NaN"), "{reason}");
        let bytes = private(1).to_bytes().unwrap();
        let reason = refused(store.upload_private(&bytes[..bytes.len() - 3]));
        assert!(reason.contains("not a valid model file"), "{reason}");
        let reason = refused(store.upload_private_model(&shared(1, 1)));
        assert!(reason.contains("a shared model"), "{reason}");
        assert!(store.list(Area::Privates).unwrap().is_empty());

        // Once the store has a model, another observation spec is refused.
        store.upload_private_model(&private(1)).unwrap();
        let mut other = private(2);
        other.meta.obs.range_max = 5.0;
        let reason = refused(store.upload_private_model(&other));
        assert!(reason.contains("differ from the store's") && reason.contains("laser range 5 m"), "{reason}");
        let mut fewer_actions = private(4);
        fewer_actions.meta.actions.angular_velocities.pop();
        fewer_actions.params = MlpParams::new_random(&[28, 8, 4], &mut rand_chacha::ChaCha8Rng::seed_from_u64(4));
        let reason = refused(store.upload_private_model(&fewer_actions));
        assert!(reason.contains("4 actions"), "{reason}");
        assert_eq!(store.privates().unwrap().len(), 1);
    });
}

#[test]
fn the_latest_generation_is_the_spec_reference() {
    let store = memory();
    let mut generation = shared(1, 9);
    generation.meta.actions.linear_velocity = 0.3;
    store.put_generation(1, &generation.to_bytes().unwrap()).unwrap();
    let error = store.upload_private_model(&private(1)).unwrap_err().to_string();
    assert!(error.contains("shared/000001.st has") && error.contains("v = 0.3 m/s"), "{error}");
}

#[test]
fn corrupt_objects_are_refused_on_read() {
    on_both(|store| {
        let model = private(5);
        let sha = model.tensor_sha256();
        let key = Key::private(&sha).unwrap();
        let bytes = model.to_bytes().unwrap();
        let corrupt = |store: &Store, sha: &str| match store.get_private(sha) {
            Err(Error::Corrupt { reason, .. }) => reason,
            other => panic!("expected corrupt, got {:?}", other.map(|(m, _)| m.meta)),
        };
        // Truncated.
        store.put_create(&key, bytes[..bytes.len() / 2].to_vec()).unwrap();
        let reason = corrupt(store, &sha);
        assert!(!reason.is_empty(), "{reason}");
        let error = store.get_private(&sha).unwrap_err().to_string();
        assert!(error.contains(&format!("privates/{sha}.st is corrupt")), "{error}");
        // Foreign.
        let foreign = private(6).tensor_sha256();
        store.put_create(&Key::private(&foreign).unwrap(), b"{\"hello\": 1}".repeat(10)).unwrap();
        corrupt(store, &foreign);
        // NaN.
        let nan = private(7).tensor_sha256();
        store.put_create(&Key::private(&nan).unwrap(), with_nan(&private(7))).unwrap();
        let reason = corrupt(store, &nan);
        assert!(reason.contains("NaN"), "{reason}");
        // Another model's tensors under this name.
        let named = private(8).tensor_sha256();
        store.put_create(&Key::private(&named).unwrap(), private(9).to_bytes().unwrap()).unwrap();
        let reason = corrupt(store, &named);
        assert!(reason.contains(&format!("sha256 {}", private(9).tensor_sha256())), "{reason}");
        // A private under a generation's key.
        store.put_create(&Key::shared(1).unwrap(), bytes.clone()).unwrap();
        match store.get_generation(1) {
            Err(Error::Corrupt { reason, .. }) => assert!(reason.contains("not a shared model"), "{reason}"),
            other => panic!("expected corrupt, got {:?}", other.map(|(m, _)| m.meta)),
        }
        // Hashes that are not hashes never become keys.
        let error = store.get_private("../../etc/passwd").unwrap_err();
        assert!(matches!(error, Error::InvalidKey(_)), "{error}");
    });
}

#[test]
fn generations_are_create_only_and_checked() {
    on_both(|store| {
        assert_eq!(store.latest_generation().unwrap(), None);
        let one = shared(1, 1).to_bytes().unwrap();
        assert_eq!(store.put_generation(1, &one).unwrap(), PutOutcome::Created);
        let other = shared(1, 2).to_bytes().unwrap();
        assert_eq!(store.put_generation(1, &other).unwrap(), PutOutcome::AlreadyExists);
        assert_eq!(store.get_generation(1).unwrap().1, one, "never overwritten");
        store.put_generation(3, &shared(3, 3).to_bytes().unwrap()).unwrap();
        assert_eq!(store.generations().unwrap(), vec![1, 3]);
        assert_eq!(store.latest_generation().unwrap(), Some(3));
        let refused = |result: Result<PutOutcome>| match result {
            Err(Error::Refused(reason)) => reason,
            other => panic!("expected a refusal, got {other:?}"),
        };
        let reason = refused(store.put_generation(4, &shared(5, 1).to_bytes().unwrap()));
        assert!(reason.contains("records generation 5"), "{reason}");
        let reason = refused(store.put_generation(4, &private(1).to_bytes().unwrap()));
        assert!(reason.contains("not a shared model (kind = private)"), "{reason}");
        let reason = refused(store.put_generation(4, b"junk"));
        assert!(reason.contains("not a valid model file"), "{reason}");
        assert!(matches!(store.put_generation(0, &one), Err(Error::InvalidKey(_))));
        assert_eq!(store.generations().unwrap(), vec![1, 3]);
    });
}

#[test]
fn stray_files_in_a_folder_are_not_models() {
    let (dir, store) = folder();
    store.put_generation(2, &shared(2, 1).to_bytes().unwrap()).unwrap();
    let sha = private(1).tensor_sha256();
    for stray in ["shared/2.st", "shared/000002.st.tmp", "shared/notes.txt", "privates/abc.st"] {
        std::fs::create_dir_all(dir.path().join(stray).parent().unwrap()).unwrap();
        std::fs::write(dir.path().join(stray), b"x").unwrap();
    }
    // What a writer killed mid-write leaves: a staging file, never listed.
    std::fs::write(dir.path().join(format!("privates/{sha}.st#1")), b"half").unwrap();
    assert_eq!(store.generations().unwrap(), vec![2]);
    assert!(store.privates().unwrap().is_empty());
    let listed: Vec<String> = store.list(Area::Privates).unwrap().into_iter().map(|o| o.key).collect();
    assert_eq!(listed, vec!["privates/abc.st".to_string()]);
    // The upload still goes through.
    assert!(store.upload_private_model(&private(1)).unwrap().new);
    assert_eq!(store.get_private(&sha).unwrap().0, private(1));
}

#[test]
fn refusals_are_recorded_once() {
    on_both(|store| {
        let sha = private(1).tensor_sha256();
        let before = std::time::SystemTime::now() - std::time::Duration::from_secs(2);
        assert_eq!(store.put_refused(&sha, "its spec differs").unwrap(), PutOutcome::Created);
        assert_eq!(store.put_refused(&sha, "another reason").unwrap(), PutOutcome::AlreadyExists);
        let refused = store.refused().unwrap();
        assert_eq!(refused.len(), 1);
        assert_eq!(refused[0].sha256, sha);
        assert_eq!(refused[0].key, format!("privates/{sha}.st"));
        assert_eq!(refused[0].reason, "its spec differs");
        assert!(refused[0].time >= before && refused[0].time <= std::time::SystemTime::now());
        assert!(store.put_refused("nothex", "x").is_err());
        // A record that is not one is named.
        let other = private(2).tensor_sha256();
        store.put_create(&Key::refused(&other).unwrap(), b"{}".to_vec()).unwrap();
        let error = store.refused().unwrap_err().to_string();
        assert!(error.contains(&format!("refused/{other}.json is corrupt")), "{error}");
    });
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

#[test]
fn s3_needs_credentials_and_https_unless_allowed() {
    let no_credentials = OpenOptions::default();
    let error = Store::open_with("s3://fleet/lab", &no_credentials).unwrap_err().to_string();
    assert!(error.contains("no credentials: set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY"), "{error}");
    let plain_http = OpenOptions {
        create: false,
        s3: S3Settings {
            access_key_id: Some("AKIAEXAMPLE".into()),
            secret_access_key: Some("hunter2".into()),
            endpoint: Some("http://127.0.0.1:1".into()),
            ..S3Settings::default()
        },
    };
    let error = Store::open_with("s3://fleet/lab", &plain_http).unwrap_err().to_string();
    assert!(error.contains("set AWS_ALLOW_HTTP=true"), "{error}");
    assert!(!error.contains("hunter2") && !error.contains("AKIAEXAMPLE"), "{error}");
}

#[test]
fn uploads_from_many_threads_all_land() {
    on_both(|store| {
        let models: Vec<ModelFile> = (0..32).map(|seed| private(100 + seed)).collect();
        let outcomes: Vec<UploadOutcome> = std::thread::scope(|scope| {
            let handles: Vec<_> = models
                .chunks(4)
                .map(|chunk| {
                    let store = store.clone();
                    scope
                        .spawn(move || chunk.iter().map(|m| store.upload_private_model(m).unwrap()).collect::<Vec<_>>())
                })
                .collect();
            handles.into_iter().flat_map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(outcomes.len(), 32);
        assert!(outcomes.iter().all(|o| o.new));
        let mut expected: Vec<String> = models.iter().map(ModelFile::tensor_sha256).collect();
        expected.sort();
        assert_eq!(store.privates().unwrap(), expected);
        for sha in &expected {
            store.get_private(sha).unwrap();
        }
    });
}

#[test]
fn a_memory_store_is_shared_by_its_clones_only() {
    let store = memory();
    let clone = store.clone();
    clone.upload_private_model(&private(1)).unwrap();
    assert_eq!(store.privates().unwrap().len(), 1);
    assert!(memory().privates().unwrap().is_empty());
    assert_eq!(format!("{store:?}"), "Store { url: \"memory://\", .. }");
}

#[test]
fn evaluations_are_create_only_and_only_of_generations_held() {
    on_both(|store| {
        let one = shared(1, 7);
        store.put_generation(1, &one.to_bytes().unwrap()).unwrap();
        let arenas = [lfrl_sim::ArenaSpec::builtin("env1").unwrap(), lfrl_sim::ArenaSpec::builtin("test1").unwrap()];
        let config = lfrl_rl::EvalConfig { episodes: 3, score_episodes: 2, seed: 5 };
        let sim = lfrl_sim::SimConfig::default();
        let evaluation = evaluate_generation(1, &one, &arenas, &sim, &config, 2).unwrap();
        assert_eq!(evaluation.results.iter().map(|r| r.env.as_str()).collect::<Vec<_>>(), ["env1", "test1"]);
        let alone = lfrl_rl::evaluate(&one, &arenas[1], &sim, &config).unwrap();
        assert_eq!(evaluation.result("test1"), Some(&alone), "each arena as `evaluate` alone gives it");
        assert!(store.evaluations().unwrap().is_empty());

        // Refused before anything is written: no such generation, another model, another format.
        let two = GenerationEvaluation { generation: 2, key: "shared/000002.st".into(), ..evaluation.clone() };
        let err = store.put_evaluation(&two).unwrap_err().to_string();
        assert_eq!(err, "model refused: an evaluation of shared/000002.st, which the store does not hold");
        let other = GenerationEvaluation { sha256: shared(1, 8).tensor_sha256(), ..evaluation.clone() };
        let err = store.put_evaluation(&other).unwrap_err().to_string();
        assert!(err.contains(&format!("but shared/000001.st has {}", one.tensor_sha256())), "{err}");
        let foreign = GenerationEvaluation { format: "x".into(), ..evaluation.clone() };
        assert!(store.put_evaluation(&foreign).unwrap_err().to_string().contains("expected format \"lfrl-eval\""));
        assert!(store.list(Area::Evals).unwrap().is_empty());

        assert_eq!(store.put_evaluation(&evaluation).unwrap(), PutOutcome::Created);
        let again = GenerationEvaluation { seconds: 99.0, ..evaluation.clone() };
        assert_eq!(store.put_evaluation(&again).unwrap(), PutOutcome::AlreadyExists);
        assert_eq!(store.evaluations().unwrap(), std::slice::from_ref(&evaluation));
        assert_eq!(store.get_evaluation(1).unwrap(), evaluation);
        assert!(matches!(store.get_evaluation(2), Err(Error::NotFound { .. })));

        // A record under another generation's key is corrupt.
        let two_key = Key::evaluation(2).unwrap();
        store.put_create(&two_key, serde_json::to_vec(&evaluation).unwrap()).unwrap();
        let err = store.evaluations().unwrap_err().to_string();
        assert!(err.contains("evals/000002.json is corrupt: it records shared/000001.st"), "{err}");
    });
}

#[test]
fn an_evaluation_of_a_model_that_does_not_fit_the_simulator_is_an_error() {
    let one = shared(1, 7);
    let arenas = [lfrl_sim::ArenaSpec::builtin("env1").unwrap()];
    let sim = lfrl_sim::SimConfig { laser_range: 2.0, ..lfrl_sim::SimConfig::default() };
    let config = lfrl_rl::EvalConfig { episodes: 1, score_episodes: 1, seed: 0 };
    let err = evaluate_generation(1, &one, &arenas, &sim, &config, 1).unwrap_err().to_string();
    assert!(err.starts_with("cannot evaluate: generation 1 in env1: ") && err.contains("laser range"), "{err}");
}
