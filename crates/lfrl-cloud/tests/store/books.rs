//! The bookkeeping that does not grow with the history ([`Books`]), on every backend: the
//! requests of a reading are the same for 10 and 1,000 generations, a damaged index changes
//! nothing fused, a store without indexes is read from its lineage records, racing evolvers
//! fuse each private once across an index.

use std::collections::BTreeMap;

use lfrl_cloud::{Books, EvolveConfig, GenerationInfo, INDEX_EVERY, Key, LineageRecord, Store, StoreState, evolve};
use lfrl_fusion::{FusionConfig, NoObserver};
use lfrl_rl::{FitReport, FusedInput, InputRole, ModelFile, Provenance, SharedOrigin};

use crate::backend::Backend;
use crate::fixture::trained_private;

fn config() -> EvolveConfig {
    let fusion = FusionConfig { samples: 1000, max_epochs: 2, patience: 0, seed: 3, ..FusionConfig::default() };
    EvolveConfig { min_privates: 1, fusion, threads: 1 }
}

/// Generations `from..=to` as evolve writes them, each fusing one new private (seed = its
/// number) onto the one before; with `indexes`, the index of every tenth. The books of the
/// writer are kept in `books`.
fn populate(store: &Store, books: &mut Books, from: u32, to: u32, indexes: bool) {
    for generation in from..=to {
        let private = trained_private(u64::from(generation));
        let sha = store.upload_private_model(&private).unwrap().sha256;
        let mut inputs = vec![FusedInput {
            file: format!("{sha}.st"),
            role: InputRole::Private,
            arena: private.meta.arena.clone(),
            seed: 0,
            generation: None,
            sha256: sha.clone(),
        }];
        if generation > 1 {
            let previous = store.get_generation(generation - 1).unwrap().0.tensor_sha256();
            inputs.push(FusedInput {
                file: "previous.st".into(),
                role: InputRole::Shared,
                arena: "fused".into(),
                seed: 0,
                generation: Some(generation - 1),
                sha256: previous,
            });
        }
        let origin = SharedOrigin {
            generation,
            tensor_sha256: None,
            inputs: inputs.clone(),
            fusion_config: "{}".into(),
            fit: FitReport { r2: 1.0, mse: 0.0, action_agreement: 1.0, mean_regret: 0.0 },
        };
        let mut model = crate::fixture::model(Provenance::Shared(origin.clone()), &[16], 500 + u64::from(generation));
        model.meta.reward_scale = Some(0.01);
        store.put_generation(generation, &model.to_bytes().unwrap()).unwrap();
        let previous = (generation > 1).then(|| generation - 1);
        store
            .put_lineage(&LineageRecord::new(generation, &model.tensor_sha256(), previous, vec![sha]).unwrap())
            .unwrap();
        if indexes {
            books.publish(store, info(generation, &model, origin), model).unwrap();
        }
    }
}

fn info(generation: u32, model: &ModelFile, origin: SharedOrigin) -> GenerationInfo {
    GenerationInfo {
        generation,
        key: Key::shared(generation).unwrap().to_string(),
        sha256: model.tensor_sha256(),
        inputs: origin.inputs,
        fit: origin.fit,
        fusion_config: origin.fusion_config,
        env_steps: 0,
        published: std::time::SystemTime::now(),
        size: 0,
    }
}

/// Which generation fused each private, as the books read it.
fn fused_in(books: &Books) -> BTreeMap<String, Option<u32>> {
    books.privates.iter().map(|p| (p.sha256.clone(), p.fused_in)).collect()
}

/// The requests of a reading of the books (as status makes it) and of one evolution that fuses
/// one new private.
fn costs(backend: &Backend, seed: u64) -> (lfrl_cloud::Requests, lfrl_cloud::Requests) {
    let store = backend.reopen();
    store.upload_private_model(&trained_private(seed)).unwrap();
    let store = backend.reopen();
    store.reset_requests();
    Books::read(&store, false).unwrap();
    let reading = store.requests();
    let store = backend.reopen();
    store.reset_requests();
    let evolution = evolve(&store, &config(), &mut NoObserver).unwrap();
    assert_eq!(evolution.published.as_ref().map(|p| p.fused.len()), Some(1), "{evolution:?}");
    (reading, store.requests())
}

pub fn reads_do_not_grow_with_the_history(backend: &Backend) {
    let store = &backend.store;
    let mut books = Books::default();
    populate(store, &mut books, 1, 10, true);
    let (small_read, small_evolve) = costs(backend, 10_001);
    let mut books = Books::read(store, false).unwrap();
    assert_eq!((books.index, books.latest), (Some(10), Some(11)));
    populate(store, &mut books, 12, 1000, true);
    let (large_read, large_evolve) = costs(backend, 10_002);
    // The same requests for 10 and 1,000 generations (only the listing of privates/ is longer).
    assert_eq!((large_read.get, large_read.list), (small_read.get, small_read.list), "{small_read} / {large_read}");
    assert_eq!(
        (large_evolve.get, large_evolve.list),
        (small_evolve.get, small_evolve.list),
        "{small_evolve} / {large_evolve}"
    );
    assert!(large_read.reads() <= 8, "{large_read}");
    // Between two indexes: at most two objects per generation after the index.
    let mut books = Books::read(store, false).unwrap();
    populate(store, &mut books, 1002, 1007, true);
    let store = backend.reopen();
    store.reset_requests();
    let books = Books::read(&store, false).unwrap();
    assert_eq!((books.index, books.latest, books.generations), (Some(1000), Some(1007), 1007));
    assert!(store.requests().get <= small_read.get + 2 * u64::from(INDEX_EVERY), "{}", store.requests());
    assert_eq!(books.pending().count(), 0);
    assert!(books.privates.iter().all(|p| p.fused_in.is_some()), "every private fused, by index or lineage");
}

pub fn a_damaged_index_changes_nothing_fused(backend: &Backend) {
    let store = &backend.store;
    let mut books = Books::default();
    populate(store, &mut books, 1, 25, true);
    store.upload_private_model(&trained_private(777)).unwrap();
    let before = Books::read(store, false).unwrap();
    assert_eq!(before.index, Some(20));
    assert_eq!(before.pending().count(), 1);
    for key in [Key::index(20).unwrap(), Key::index_hint()] {
        store.delete(&key).unwrap();
        store.put_create(&key, b"garbage".to_vec()).unwrap();
    }
    let damaged = Books::read(&backend.reopen(), false).unwrap();
    assert_eq!(damaged.index, Some(10), "the index before the damaged one");
    assert_eq!(fused_in(&damaged), fused_in(&before), "nothing fused changed");
    let keys: Vec<&str> = damaged.damaged.iter().map(|d| d.key.as_str()).collect();
    assert_eq!(keys, ["index/latest.json", "index/000020.json"], "{:?}", damaged.damaged);
    // The next evolution fuses the pending private once and writes the index again.
    let published = evolve(&backend.reopen(), &config(), &mut NoObserver).unwrap().published.unwrap();
    assert_eq!(published.generation, 26);
    let after = Books::read(&backend.reopen(), false).unwrap();
    assert!(after.damaged.is_empty(), "{:?}", after.damaged);
    assert_eq!(after.index, Some(20));
    assert_eq!(after.pending().count(), 0);
}

pub fn a_store_without_indexes_is_read_from_its_lineage(backend: &Backend) {
    let store = &backend.store;
    populate(store, &mut Books::default(), 1, 23, false);
    store.upload_private_model(&trained_private(888)).unwrap();
    let books = Books::read(store, false).unwrap();
    let state = StoreState::read(store).unwrap();
    assert_eq!(books.index, None);
    let full: BTreeMap<String, Option<u32>> = state.privates.iter().map(|p| (p.sha256.clone(), p.fused_in)).collect();
    assert_eq!(fused_in(&books), full, "the books agree with the whole store");
    assert_eq!((books.generations, books.latest), (23, Some(23)));
    // Its first evolution writes the index of 20G (as an evolver killed before it would have).
    evolve(&backend.reopen(), &config(), &mut NoObserver).unwrap().published.unwrap();
    let books = Books::read(&backend.reopen(), false).unwrap();
    assert_eq!((books.index, books.latest, books.pending().count()), (Some(20), Some(24), 0));
    assert_eq!(store.get_index(20).unwrap().fused.len(), 20);
}

pub fn racing_evolvers_fuse_each_private_once_across_an_index(backend: &Backend) {
    let store = &backend.store;
    populate(store, &mut Books::default(), 1, 8, true);
    for seed in 0..6 {
        store.upload_private_model(&trained_private(2000 + seed)).unwrap();
        std::thread::scope(|scope| {
            for _ in 0..2 {
                let store = backend.reopen();
                scope.spawn(move || evolve(&store, &config(), &mut NoObserver).unwrap());
            }
        });
    }
    let state = StoreState::read(store).unwrap();
    let mut times: BTreeMap<&str, usize> = BTreeMap::new();
    for record in &state.lineage {
        for sha in &record.privates {
            *times.entry(sha.as_str()).or_default() += 1;
        }
    }
    assert!(state.privates.iter().all(|p| times.get(p.sha256.as_str()) == Some(&1)), "each fused exactly once");
    let books = Books::read(store, false).unwrap();
    assert_eq!(books.index, Some(10));
    assert_eq!(books.latest, Some(14));
    let index = store.get_index(10).unwrap();
    for record in state.lineage.iter().filter(|r| r.generation <= 10) {
        assert_eq!(
            index.fused[&record.generation], record.privates,
            "index 10 holds {}G's privates",
            record.generation
        );
    }
}
