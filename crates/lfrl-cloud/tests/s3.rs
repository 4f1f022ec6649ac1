//! The store on a real S3 server: moto, started by each test on 127.0.0.1 at a free port.
//! These tests fail (they do not skip) when `moto_server` is not installed.

#[path = "support/moto.rs"]
mod moto;

use std::time::{Duration, Instant};

use lfrl_cloud::{Area, Error, Key, OPERATION_TIMEOUT, OpenOptions, PutOutcome, Store};
use lfrl_rl::ModelFile;
use moto::{MotoServer, SECRET_ACCESS_KEY};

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
    ModelFile::builder().env_steps(1000).seed(seed).provenance(provenance).build()
}

fn private(seed: u64) -> ModelFile {
    model("private", None, seed)
}

fn shared(generation: u32, seed: u64) -> ModelFile {
    model("shared", Some(generation), seed)
}

/// A server with bucket `fleet` and a store at `s3://fleet/lab`.
fn fleet() -> (MotoServer, Store) {
    let server = MotoServer::start();
    server.create_bucket("fleet");
    let store = Store::open_with("s3://fleet/lab", &server.options()).unwrap();
    (server, store)
}

#[test]
fn models_go_up_and_come_back() {
    let (server, store) = fleet();
    assert_eq!(store.url(), "s3://fleet/lab");
    assert!(store.privates().unwrap().is_empty());
    assert_eq!(store.latest_generation().unwrap(), None);

    let robot = private(1);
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

    // Another handle on the same prefix sees it all; the bucket's root, which holds lab/.. but
    // no store.json, is not a store.
    let again = Store::open_with("s3://fleet/lab/", &server.options()).unwrap();
    assert_eq!(again.latest_generation().unwrap(), Some(3));
    let error = Store::open_with("s3://fleet", &server.options()).unwrap_err().to_string();
    assert_eq!(error, "s3://fleet is not an lfrl store: it holds other files and no store.json");
    // A corrupt object is refused on read.
    let stray = private(2).tensor_sha256();
    store.put_create(&Key::private(&stray).unwrap(), b"truncated".to_vec()).unwrap();
    assert!(matches!(store.get_private(&stray), Err(Error::Corrupt { .. })));
}

#[test]
fn create_only_writes_have_one_winner() {
    let (server, store) = fleet();
    // Two separate clients (as two evolvers on two machines) race for each key.
    let other = Store::open_with("s3://fleet/lab", &server.options()).unwrap();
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

#[test]
fn uploads_from_eight_threads_all_land() {
    let (server, store) = fleet();
    let models: Vec<ModelFile> = (0..32).map(|seed| private(100 + seed)).collect();
    std::thread::scope(|scope| {
        for (thread, chunk) in models.chunks(4).enumerate() {
            let options = server.options();
            let shared_handle = store.clone();
            scope.spawn(move || {
                // Half the threads share one client (and its runtime), half have their own.
                let store =
                    if thread % 2 == 0 { shared_handle } else { Store::open_with("s3://fleet/lab", &options).unwrap() };
                for model in chunk {
                    assert!(store.upload_private_model(model).unwrap().new);
                }
            });
        }
    });
    let mut expected: Vec<String> = models.iter().map(ModelFile::tensor_sha256).collect();
    expected.sort();
    assert_eq!(store.privates().unwrap(), expected);
}

#[test]
fn an_unreachable_endpoint_fails_within_the_timeout() {
    let closed = moto::free_port();
    let mut options = OpenOptions { create: true, ..OpenOptions::default() };
    options.s3 = lfrl_cloud::S3Settings {
        access_key_id: Some("AKIAUNREACHABLE".to_string()),
        secret_access_key: Some(SECRET_ACCESS_KEY.to_string()),
        endpoint: Some(format!("http://127.0.0.1:{closed}")),
        allow_http: true,
        ..lfrl_cloud::S3Settings::default()
    };
    let start = Instant::now();
    let error = Store::open_with("s3://fleet/lab", &options).unwrap_err();
    let elapsed = start.elapsed();
    assert!(elapsed < OPERATION_TIMEOUT + Duration::from_secs(5), "took {elapsed:?}: {error}");
    assert!(elapsed < Duration::from_secs(60));
    let message = error.to_string();
    assert!(message.starts_with("store s3://fleet/lab: cannot read store.json: "), "{message}");
    assert!(!message.contains(SECRET_ACCESS_KEY) && !message.contains('\n'), "{message}");
}

#[test]
fn a_missing_bucket_is_named() {
    let server = MotoServer::start();
    let error = Store::open_with("s3://nobucket/lab", &server.options()).unwrap_err().to_string();
    assert!(error.contains("s3://nobucket/lab") && error.contains("the bucket does not exist"), "{error}");
}

#[test]
fn wrong_credentials_are_named_and_not_shown() {
    // Told to check credentials, moto knows none of the test's.
    let server = MotoServer::start_with_env(&[("INITIAL_NO_AUTH_ACTION_COUNT", "0")]);
    let options = server.options();
    let start = Instant::now();
    let error = Store::open_with("s3://fleet/lab", &options).unwrap_err().to_string();
    assert!(start.elapsed() < Duration::from_secs(60));
    assert!(error.contains("access denied (check AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY)"), "{error}");
    assert!(!error.contains(SECRET_ACCESS_KEY) && !error.contains(moto::ACCESS_KEY_ID), "{error}");
    assert!(!error.contains('\n'), "{error}");
}

#[test]
fn a_server_that_never_answers_fails_within_the_timeout() {
    // Accepts connections and never answers: the request timeout, not the connect one, ends it.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let port = listener.local_addr().unwrap().port();
    let stop = std::sync::atomic::AtomicBool::new(false);
    std::thread::scope(|scope| {
        scope.spawn(|| {
            let mut held = Vec::new();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                if let Ok((connection, _)) = listener.accept() {
                    held.push(connection);
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        let options = OpenOptions {
            create: true,
            s3: lfrl_cloud::S3Settings {
                access_key_id: Some("AKIASILENT".to_string()),
                secret_access_key: Some(SECRET_ACCESS_KEY.to_string()),
                endpoint: Some(format!("http://127.0.0.1:{port}")),
                allow_http: true,
                ..lfrl_cloud::S3Settings::default()
            },
        };
        let start = Instant::now();
        let result = Store::open_with("s3://fleet/lab", &options);
        let elapsed = start.elapsed();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let error = result.unwrap_err().to_string();
        assert!(elapsed <= OPERATION_TIMEOUT + Duration::from_secs(5), "took {elapsed:?}: {error}");
        assert!(error.starts_with("store s3://fleet/lab: cannot read store.json: "), "{error}");
    });
}

/// Two evolvers with different fusion seeds (so their models for one generation differ) race
/// over several generations on S3 while privates arrive: each generation is published once and
/// every private is fused exactly once.
#[test]
fn racing_evolvers_on_s3_fuse_each_private_once() {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    let (server, store) = fleet();
    let done = AtomicBool::new(false);
    let lost = AtomicUsize::new(0);
    let mut uploaded = Vec::new();
    std::thread::scope(|scope| {
        let evolvers: Vec<_> = (0..2u64)
            .map(|i| {
                let (options, done, lost) = (server.options(), &done, &lost);
                scope.spawn(move || {
                    let store = Store::open_with("s3://fleet/lab", &options).unwrap();
                    let fusion = lfrl_fusion::FusionConfig {
                        samples: 1000,
                        max_epochs: 2,
                        patience: 0,
                        seed: 3 + i,
                        ..lfrl_fusion::FusionConfig::default()
                    };
                    let config = lfrl_cloud::EvolveConfig { min_privates: 1, fusion, threads: 1 };
                    let mut created = Vec::new();
                    while !done.load(Ordering::SeqCst) {
                        let evolution = lfrl_cloud::evolve(&store, &config, &mut lfrl_fusion::NoObserver).unwrap();
                        lost.fetch_add(evolution.lost_races, Ordering::SeqCst);
                        created.extend(evolution.published.filter(|p| p.created).map(|p| p.generation));
                    }
                    created
                })
            })
            .collect();
        for seed in 0..10 {
            uploaded.push(store.upload_private_model(&private(200 + seed)).unwrap().sha256);
            std::thread::sleep(Duration::from_millis(30));
        }
        done.store(true, Ordering::SeqCst);
        let mut created: Vec<u32> = evolvers.into_iter().flat_map(|e| e.join().unwrap()).collect();
        created.sort_unstable();
        let before = created.len();
        created.dedup();
        assert_eq!(created.len(), before, "a generation created twice");
    });
    let config = lfrl_cloud::EvolveConfig {
        fusion: lfrl_fusion::FusionConfig { samples: 1000, max_epochs: 2, ..lfrl_fusion::FusionConfig::default() },
        ..lfrl_cloud::EvolveConfig::default()
    };
    lfrl_cloud::evolve(&store, &config, &mut lfrl_fusion::NoObserver).unwrap();
    let state = lfrl_cloud::StoreState::read(&store).unwrap();
    let numbers: Vec<u32> = state.generations.iter().map(|g| g.generation).collect();
    assert_eq!(numbers, (1..=numbers.len() as u32).collect::<Vec<_>>());
    let mut fused: Vec<&str> = state.generations.iter().flat_map(|g| g.private_hashes()).collect();
    fused.sort_unstable();
    uploaded.sort();
    assert_eq!(fused, uploaded.iter().map(String::as_str).collect::<Vec<_>>(), "each private exactly once");
    eprintln!("{} generations, {} lost races", numbers.len(), lost.load(Ordering::SeqCst));
}
