//! What every backend of a store does alike, a function per case taking a fresh [`Backend`]
//! (run on each backend by `main.rs`).

use lfrl_cloud::{
    Area, Error, GenerationEvaluation, Key, MARKER_KEY, PutOutcome, Result, UploadOutcome, evaluate_generation,
};
use lfrl_rl::ModelFile;
use lfrl_rl::network::MlpParams;
use rand::SeedableRng;

use crate::backend::Backend;
use crate::fixture::{model, private, shared, with_nan};

pub fn put_create_twice_keeps_the_first_object(backend: &Backend) {
    let store = &backend.store;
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
}

pub fn the_marker_is_written_with_the_first_object(backend: &Backend) {
    let store = &backend.store;
    let error = store.get(&Key::marker(), 4096).unwrap_err();
    assert!(matches!(error, Error::NotFound { .. }), "opening writes nothing: {error}");
    assert_eq!(Key::marker().as_str(), MARKER_KEY);
    store.upload_private_model(&private(1)).unwrap();
    let marker: serde_json::Value = serde_json::from_slice(&store.get(&Key::marker(), 4096).unwrap()).unwrap();
    assert_eq!((&marker["format"], &marker["version"]), (&serde_json::json!("lfrl-store"), &serde_json::json!(1)));
    // The first model's spec, fixed with the marker.
    assert_eq!(marker["obs_spec"], serde_json::to_value(&private(1).meta.obs).unwrap());
    assert_eq!(marker["action_spec"], serde_json::to_value(&private(1).meta.actions).unwrap());
    assert_eq!(backend.reopen().spec(), Some(lfrl_cloud::StoreSpec::of(&private(1))));
    // Reopened, the store has its model.
    assert_eq!(backend.reopen().privates().unwrap(), vec![private(1).tensor_sha256()]);
}

/// A model goes up and comes back whole; generations are listed in order with their sizes; a
/// second handle on the store sees it all.
pub fn models_go_up_and_come_back(backend: &Backend) {
    let store = &backend.store;
    assert_eq!(store.url(), backend.url());
    assert!(store.privates().unwrap().is_empty());
    assert_eq!(store.latest_generation().unwrap(), None);

    // A 64-64 network, as robots upload (30 KB).
    let robot = model(lfrl_rl::Provenance::Private(Default::default()), &[64, 64], 1);
    let upload = store.upload_private_model(&robot).unwrap();
    assert!(upload.new);
    assert!(!store.upload_private(&robot.to_bytes().unwrap()).unwrap().new, "idempotent");
    assert_eq!(store.privates().unwrap(), vec![robot.tensor_sha256()]);
    let (back, bytes) = store.get_private(&upload.sha256).unwrap();
    assert_eq!(back, robot);
    assert_eq!(bytes, robot.to_bytes().unwrap());

    for generation in 1..=3 {
        let bytes = shared(generation, 10 + u64::from(generation)).to_bytes().unwrap();
        assert_eq!(store.put_generation(generation, &bytes).unwrap(), PutOutcome::Created);
    }
    assert_eq!(store.generations().unwrap(), vec![1, 2, 3]);
    assert_eq!(store.get_generation(3).unwrap().0, shared(3, 13));
    store.put_refused(&upload.sha256, "test").unwrap();
    assert_eq!(store.refused().unwrap()[0].reason, "test");

    let listed = store.list(Area::Shared).unwrap();
    let keys: Vec<&str> = listed.iter().map(|o| o.key.as_str()).collect();
    assert_eq!(keys, ["shared/000001.st", "shared/000002.st", "shared/000003.st"]);
    for (object, generation) in listed.iter().zip(1..) {
        assert_eq!(object.size, shared(generation, 10 + u64::from(generation)).to_bytes().unwrap().len() as u64);
    }
    // Another handle on the same store sees it all.
    let again = backend.reopen();
    assert_eq!(again.latest_generation().unwrap(), Some(3));
    assert_eq!(again.privates().unwrap(), vec![robot.tensor_sha256()]);
}

pub fn upload_is_idempotent_and_named_by_the_tensor_hash(backend: &Backend) {
    let store = &backend.store;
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
}

/// The reason of a refusal (panics on anything else).
fn refused<T: std::fmt::Debug>(result: Result<T>) -> String {
    match result {
        Err(Error::Refused(reason)) => reason,
        other => panic!("expected a refusal, got {other:?}"),
    }
}

pub fn uploads_are_refused_before_anything_is_written(backend: &Backend) {
    let store = &backend.store;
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
}

/// The first writer's spec is the store's, in store.json; in a store made before the spec was
/// recorded there (its marker has none), the latest generation's.
pub fn the_latest_generation_is_the_spec_reference(backend: &Backend) {
    let store = &backend.store;
    let mut generation = shared(1, 9);
    generation.meta.actions.linear_velocity = 0.3;
    store.put_generation(1, &generation.to_bytes().unwrap()).unwrap();
    let error = store.upload_private_model(&private(1)).unwrap_err().to_string();
    assert!(error.contains("store.json has") && error.contains("v = 0.3 m/s"), "{error}");

    if backend.url() == "memory://" {
        return; // each opening is a new store: no older store to reopen
    }
    let old = backend.reopen();
    old.delete(&Key::marker()).unwrap();
    old.put_create(&Key::marker(), br#"{"format":"lfrl-store","version":1}"#.to_vec()).unwrap();
    let old = backend.reopen();
    assert_eq!(old.spec(), None);
    let error = old.upload_private_model(&private(1)).unwrap_err().to_string();
    assert!(error.contains("shared/000001.st has") && error.contains("v = 0.3 m/s"), "{error}");
}

/// The reason a private is corrupt (panics on anything else).
fn corrupt(store: &lfrl_cloud::Store, sha: &str) -> String {
    match store.get_private(sha) {
        Err(Error::Corrupt { reason, .. }) => reason,
        other => panic!("expected corrupt, got {:?}", other.map(|(m, _)| m.meta)),
    }
}

pub fn corrupt_objects_are_refused_on_read(backend: &Backend) {
    let store = &backend.store;
    let model = private(5);
    let sha = model.tensor_sha256();
    let key = Key::private(&sha).unwrap();
    let bytes = model.to_bytes().unwrap();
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
    // Not a model at all.
    let stray = private(10).tensor_sha256();
    store.put_create(&Key::private(&stray).unwrap(), b"truncated".to_vec()).unwrap();
    corrupt(store, &stray);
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
}

pub fn generations_are_create_only_and_checked(backend: &Backend) {
    let store = &backend.store;
    assert_eq!(store.latest_generation().unwrap(), None);
    let one = shared(1, 1).to_bytes().unwrap();
    assert_eq!(store.put_generation(1, &one).unwrap(), PutOutcome::Created);
    let other = shared(1, 2).to_bytes().unwrap();
    assert_eq!(store.put_generation(1, &other).unwrap(), PutOutcome::AlreadyExists);
    assert_eq!(store.get_generation(1).unwrap().1, one, "never overwritten");
    store.put_generation(3, &shared(3, 3).to_bytes().unwrap()).unwrap();
    assert_eq!(store.generations().unwrap(), vec![1, 3]);
    assert_eq!(store.latest_generation().unwrap(), Some(3));
    let reason = refused(store.put_generation(4, &shared(5, 1).to_bytes().unwrap()));
    assert!(reason.contains("records generation 5"), "{reason}");
    let reason = refused(store.put_generation(4, &private(1).to_bytes().unwrap()));
    assert!(reason.contains("not a shared model (kind = private)"), "{reason}");
    let reason = refused(store.put_generation(4, b"junk"));
    assert!(reason.contains("not a valid model file"), "{reason}");
    assert!(matches!(store.put_generation(0, &one), Err(Error::InvalidKey(_))));
    assert_eq!(store.generations().unwrap(), vec![1, 3]);
}

/// Two handles (as two evolvers on two machines) race for each key: one wins, its object stays.
pub fn create_only_writes_have_one_winner(backend: &Backend) {
    let store = &backend.store;
    let other = backend.reopen();
    for round in 1..=8u32 {
        let key = Key::shared(round).unwrap();
        let outcomes: Vec<PutOutcome> = std::thread::scope(|scope| {
            let a = scope.spawn(|| store.put_create(&key, vec![1; 1000]).unwrap());
            let b = scope.spawn(|| other.put_create(&key, vec![2; 1000]).unwrap());
            vec![a.join().unwrap(), b.join().unwrap()]
        });
        let created = outcomes.iter().filter(|o| **o == PutOutcome::Created).count();
        assert_eq!(created, 1, "round {round}: {outcomes:?}");
        let stored = store.get(&key, 2000).unwrap();
        let winner = if outcomes[0] == PutOutcome::Created { 1 } else { 2 };
        assert_eq!(stored, vec![winner; 1000], "round {round}: the winner's object stays");
    }
    // And through the typed call.
    let first = shared(9, 1).to_bytes().unwrap();
    assert_eq!(store.put_generation(9, &first).unwrap(), PutOutcome::Created);
    assert_eq!(other.put_generation(9, &shared(9, 2).to_bytes().unwrap()).unwrap(), PutOutcome::AlreadyExists);
    assert_eq!(store.get_generation(9).unwrap().1, first);
}

pub fn refusals_are_recorded_once(backend: &Backend) {
    let store = &backend.store;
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
}

/// 32 uploads from 8 threads, half of them on clones of one handle, half on handles of their
/// own (on S3: one client and its runtime shared, or one each).
pub fn uploads_from_many_threads_all_land(backend: &Backend) {
    let store = &backend.store;
    let models: Vec<ModelFile> = (0..32).map(|seed| private(100 + seed)).collect();
    let outcomes: Vec<UploadOutcome> = std::thread::scope(|scope| {
        let handles: Vec<_> = models
            .chunks(4)
            .enumerate()
            .map(|(thread, chunk)| {
                let store = if thread % 2 == 0 { store.clone() } else { backend.reopen() };
                scope.spawn(move || chunk.iter().map(|m| store.upload_private_model(m).unwrap()).collect::<Vec<_>>())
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
}

pub fn evaluations_are_create_only_and_only_of_generations_held(backend: &Backend) {
    let store = &backend.store;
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
}
