//! The bookkeeping that does not grow with the history ([`Books`]), on every backend: the
//! requests of a reading are the same for 10 and 1,000 generations, a damaged index changes
//! nothing fused, a store without indexes is read from its lineage records, racing evolvers
//! fuse each private once across an index.

use std::collections::BTreeMap;

use lfrl_cloud::{Books, EvolveConfig, INDEX_EVERY, Key, LineageRecord, Store, StoreState, evolve};
use lfrl_fusion::{FusionConfig, NoObserver};
use lfrl_rl::{FitReport, FusedInput, InputRole, Provenance, SharedOrigin};

use crate::backend::Backend;
use crate::fixture::trained_private;

fn config() -> EvolveConfig {
    let fusion = FusionConfig { samples: 1000, max_epochs: 2, patience: 0, seed: 3, ..FusionConfig::default() };
    EvolveConfig { min_privates: 1, fusion, threads: 1, admission: lfrl_cloud::AdmissionConfig::off() }
}

/// Generations `from..=to` as evolve writes them, each fusing one new private (seed = its
/// number) onto the one before; with `indexes`, the index of every tenth, as its evolver
/// writes it (from its reading of the store). Without, the store is one of a build before
/// indexes and the journal: privates are written without journal entries.
fn populate(store: &Store, from: u32, to: u32, indexes: bool) {
    populate_with_states(store, from, to, indexes, 0);
}

/// [`populate`], each generation's model with a reservoir of `states` observations (as a
/// fusion of trained models keeps them: 112 bytes each).
fn populate_with_states(store: &Store, from: u32, to: u32, indexes: bool, states: usize) {
    for generation in from..=to {
        let private = trained_private(u64::from(generation));
        let sha = if indexes {
            store.upload_private_model(&private).unwrap().sha256
        } else {
            let sha = private.tensor_sha256();
            store.put_create(&Key::private(&sha).unwrap(), private.to_bytes().unwrap()).unwrap();
            sha
        };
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
        if states > 0 {
            let scenes = lfrl_fusion::Sampling::Scenes;
            model.states = lfrl_fusion::generate_samples(&model.meta.obs, scenes, states, 5.0, 1).unwrap();
        }
        store.put_generation(generation, &model.to_bytes().unwrap()).unwrap();
        let previous = (generation > 1).then(|| generation - 1);
        store
            .put_lineage(&LineageRecord::new(generation, &model.tensor_sha256(), previous, vec![sha]).unwrap())
            .unwrap();
        if indexes && generation.is_multiple_of(INDEX_EVERY) {
            let books = Books::read(store, true).unwrap();
            assert_eq!(books.written.last(), Some(&generation), "the index of {generation}G is written");
        }
    }
}

/// Which generation fused each private the books know by name.
fn fused_in(books: &Books) -> BTreeMap<String, Option<u32>> {
    books.privates.iter().map(|p| (p.sha256.clone(), p.fused_in)).collect()
}

/// The pending privates and the counts of the books.
fn summary(books: &Books) -> (Vec<String>, u64, u64) {
    (books.pending().map(|p| p.sha256.clone()).collect(), books.privates_count, books.fused_count)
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
    populate(store, 1, 10, true);
    let (small_read, small_evolve) = costs(backend, 10_001);
    let books = Books::read(store, false).unwrap();
    assert_eq!((books.index, books.latest), (Some(10), Some(11)));
    populate(store, 12, 1000, true);
    let (large_read, large_evolve) = costs(backend, 10_002);
    // The same requests, keys listed and (within the models' own sizes) bytes for 10 and 1,000
    // generations.
    for (small, large) in [(small_read, large_read), (small_evolve, large_evolve)] {
        assert_eq!((large.get, large.list, large.listed), (small.get, small.list, small.listed), "{small} / {large}");
        assert!(large.bytes <= small.bytes + small.bytes / 10, "{small} / {large}");
    }
    assert!(large_read.reads() <= 12, "{large_read}");
    assert!(large_read.bytes < 64 * 1024, "{large_read}");
    // Between two indexes: at most three objects per generation after the index (its model,
    // its lineage record, its private's journal entry).
    populate(store, 1002, 1007, true);
    let store = backend.reopen();
    store.reset_requests();
    let books = Books::read(&store, false).unwrap();
    assert_eq!((books.index, books.latest, books.generations), (Some(1000), Some(1007), 1007));
    assert!(store.requests().get <= small_read.get + 3 * u64::from(INDEX_EVERY), "{}", store.requests());
    assert_eq!(books.pending().count(), 0);
    assert_eq!((books.privates_count, books.fused_count), (1007, 1007), "every private counted and fused");
    let state = StoreState::read(&store).unwrap();
    assert_eq!(state.privates.len(), 1007);
    assert!(state.privates.iter().all(|p| p.fused_in.is_some()));
}

pub fn a_damaged_index_changes_nothing_fused(backend: &Backend) {
    let store = &backend.store;
    populate(store, 1, 25, true);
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
    assert_eq!(summary(&damaged), summary(&before), "nothing pending or counted changed");
    for private in &damaged.privates {
        assert_eq!(fused_in(&before).get(&private.sha256).copied().unwrap_or(private.fused_in), private.fused_in);
    }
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
    populate(store, 1, 23, false);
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
    // The index keeps the last ten generations' privates by generation, counts the rest, and
    // names only those not fused up to it.
    let index = store.get_index(20).unwrap();
    assert_eq!(index.fused.keys().copied().collect::<Vec<u32>>(), (11..=20).collect::<Vec<u32>>());
    assert_eq!((index.privates, index.fused_count, index.unfused.len()), (24, 20, 4));
}

pub fn racing_evolvers_fuse_each_private_once_across_an_index(backend: &Backend) {
    let store = &backend.store;
    populate(store, 1, 8, true);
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

/// Every private fused exactly once, by the store's whole reading (lineage records).
fn assert_each_fused_once(store: &Store) {
    let state = StoreState::read(store).unwrap();
    let mut times: BTreeMap<&str, usize> = BTreeMap::new();
    for record in &state.lineage {
        for sha in &record.privates {
            *times.entry(sha.as_str()).or_default() += 1;
        }
    }
    for private in &state.privates {
        assert_eq!(times.get(private.sha256.as_str()), Some(&1), "{} fused once", private.sha256);
    }
}

pub fn racing_uploads_and_evolvers_journal_each_private_once(backend: &Backend) {
    let store = &backend.store;
    populate(store, 1, 8, true);
    // Four uploaders and two evolvers at once, across the index of 10G.
    std::thread::scope(|scope| {
        for uploader in 0..4u64 {
            let store = backend.reopen();
            scope.spawn(move || {
                for i in 0..4 {
                    store.upload_private_model(&trained_private(3000 + 10 * uploader + i)).unwrap();
                }
            });
        }
        for _ in 0..2 {
            let store = backend.reopen();
            scope.spawn(move || {
                for _ in 0..3 {
                    evolve(&store, &config(), &mut NoObserver).unwrap();
                }
            });
        }
    });
    evolve(&backend.reopen(), &config(), &mut NoObserver).unwrap();
    // The journal numbers its 8 + 16 entries 1..24 without a gap, one per private.
    let mut named: Vec<String> = (1..=24).map(|n| store.get_journal(n).unwrap().sha256).collect();
    assert!(store.get_journal(25).is_err(), "no entry after the last upload");
    named.sort();
    named.dedup();
    assert_eq!(named.len(), 24, "each private has one entry");
    let books = Books::read(&backend.reopen(), false).unwrap();
    assert_eq!((books.privates_count, books.fused_count, books.pending().count()), (24, 24, 0));
    assert_each_fused_once(store);
}

pub fn privates_without_journal_entries_are_found_by_a_reconciliation(backend: &Backend) {
    let store = &backend.store;
    populate(store, 1, 10, true);
    // An old build's upload (no journal entry) and a journal entry damaged in place.
    let old = trained_private(4001);
    let old_sha = old.tensor_sha256();
    store.put_create(&Key::private(&old_sha).unwrap(), old.to_bytes().unwrap()).unwrap();
    let good = store.upload_private_model(&trained_private(4002)).unwrap().sha256;
    let damaged = trained_private(4003);
    let damaged_sha = store.upload_private_model(&damaged).unwrap().sha256;
    let entry = Key::journal(12).unwrap();
    assert_eq!(store.get_journal(12).unwrap().sha256, damaged_sha);
    store.delete(&entry).unwrap();
    store.put_create(&entry, b"{not json".to_vec()).unwrap();
    let books = Books::read(&backend.reopen(), false).unwrap();
    let pending: Vec<&str> = books.pending().map(|p| p.sha256.as_str()).collect();
    assert_eq!(pending, [good.as_str()], "only the journaled private is seen");
    assert_eq!(books.damaged.iter().map(|d| d.key.as_str()).collect::<Vec<_>>(), [entry.as_str()]);
    // The reconciliation writes entries for the two others; one evolution fuses all three once.
    let mut adopted = Books::reconcile(&backend.reopen(), std::time::Duration::ZERO).unwrap();
    adopted.sort();
    let mut expected = vec![old_sha, damaged_sha];
    expected.sort();
    assert_eq!(adopted, expected);
    assert!(Books::reconcile(&backend.reopen(), std::time::Duration::ZERO).unwrap().is_empty(), "once");
    let published = evolve(&backend.reopen(), &config(), &mut NoObserver).unwrap().published.unwrap();
    assert_eq!(published.fused.len(), 3);
    assert_each_fused_once(store);
    assert_eq!(Books::read(&backend.reopen(), false).unwrap().pending().count(), 0);
}

/// An evolution with nothing pending reads the lineage records of the generations after the
/// index, not their models (each 1.1 MB here, with its state reservoir): the latest is checked
/// from its header. One with a private to fuse reads them all (the latest to fuse onto).
pub fn an_idle_evolution_reads_no_generation_model(backend: &Backend) {
    let store = &backend.store;
    populate(store, 1, 10, true);
    populate_with_states(store, 11, 14, true, 10_000);
    let sizes: Vec<u64> = store
        .list(lfrl_cloud::Area::Shared)
        .unwrap()
        .into_iter()
        .filter(|o| lfrl_cloud::parse_shared_key(&o.key).is_some_and(|g| g > 10))
        .map(|o| o.size)
        .collect();
    assert_eq!(sizes.len(), 4);
    assert!(sizes.iter().all(|size| *size > 1_000_000), "{sizes:?}");
    let smallest = *sizes.iter().min().unwrap();

    let idle_store = backend.reopen();
    idle_store.reset_requests();
    let idle = evolve(&idle_store, &config(), &mut NoObserver).unwrap();
    assert!(idle.published.is_none() && idle.pending == 0 && idle.damaged.is_empty(), "{idle:?}");
    assert_eq!(idle.latest, Some(14));
    let idle = idle_store.requests();
    assert!(idle.bytes < smallest / 4, "an idle evolution read {idle}, a model is {smallest} bytes");

    // The latest damaged: the header check finds it, and evolving is refused as before.
    let key = Key::shared(14).unwrap();
    let whole = store.get(&key, u64::MAX).unwrap();
    store.delete(&key).unwrap();
    store.put_create(&key, whole[..whole.len() - 100].to_vec()).unwrap();
    let error = evolve(&backend.reopen(), &config(), &mut NoObserver).unwrap_err().to_string();
    assert!(error.contains("shared/000014.st") && error.contains("cannot be evolved"), "{error}");
    store.delete(&key).unwrap();
    store.put_create(&key, whole).unwrap();

    store.upload_private_model(&trained_private(20_001)).unwrap();
    let busy_store = backend.reopen();
    busy_store.reset_requests();
    let busy = evolve(&busy_store, &config(), &mut NoObserver).unwrap();
    assert_eq!(busy.published.as_ref().map(|p| (p.generation, p.fused.len())), Some((15, 1)), "{busy:?}");
    let busy = busy_store.requests();
    assert!(busy.bytes >= sizes.iter().sum::<u64>(), "an evolution that fuses read {busy}, the models {sizes:?}");
}

/// A readmitted private is pending again, though the index written since its refusal keeps the
/// refusal record (and its size and time) and the private among the unfused; the next evolution
/// fuses it. Only a refused private that would then be pending is readmitted.
pub fn a_readmitted_private_is_pending_again_across_an_index(backend: &Backend) {
    let store = &backend.store;
    populate(store, 1, 9, true);
    let refused = store.upload_private_model(&trained_private(5001)).unwrap().sha256;
    let other = store.upload_private_model(&trained_private(5002)).unwrap().sha256;
    store.put_refused(&refused, "admission: its arena `corridor` is not one the cloud can build").unwrap();
    store.put_refused(&other, "another reason").unwrap();
    populate(store, 10, 10, true);
    let index = store.get_index(10).unwrap();
    assert!(index.refused.iter().any(|r| r.sha256 == refused), "the index keeps the refusal");
    assert!(index.unfused.iter().any(|p| p.sha256 == refused), "and the private among the unfused");
    let books = Books::read(&backend.reopen(), false).unwrap();
    assert_eq!((books.index, books.pending().count()), (Some(10), 0));

    // A prefix of 10 hex digits names it; checked before anything is lifted.
    let fused = trained_private(3).tensor_sha256();
    let bad = |privates: &[&str]| backend.reopen().readmit(privates).unwrap_err().to_string();
    let error = bad(&[&refused[..10], "xyz"]);
    assert!(error.starts_with("invalid sha256 \"xyz\": expected 64 hex digits"), "{error}");
    let error = bad(&[&refused[..10], &fused]);
    assert_eq!(error, format!("cannot readmit: private {fused} is not refused: it was fused by 3G"));
    assert_eq!(store.refused().unwrap().len(), 2, "nothing lifted");
    let lifted = backend.reopen().readmit(&[&refused[..10]]).unwrap();
    assert_eq!(lifted.len(), 1);
    assert_eq!(
        (lifted[0].sha256.as_str(), lifted[0].reason.as_str()),
        (refused.as_str(), "admission: its arena `corridor` is not one the cloud can build")
    );

    let books = Books::read(&backend.reopen(), false).unwrap();
    assert_eq!(books.pending().map(|p| p.sha256.as_str()).collect::<Vec<_>>(), [refused.as_str()]);
    assert_eq!(books.refused.iter().map(|r| r.sha256.as_str()).collect::<Vec<_>>(), [other.as_str()]);
    let state = StoreState::read(&backend.reopen()).unwrap();
    assert_eq!(state.pending().map(|p| p.sha256.as_str()).collect::<Vec<_>>(), [refused.as_str()]);
    let error = bad(&[&refused]);
    assert_eq!(
        error,
        format!("cannot readmit: private {refused} is not refused: it is pending (the next evolution judges it)")
    );

    // A refusal of a private fused (before the index) is kept by --all, refused by name.
    store.put_refused(&fused, "a refusal of a private fused").unwrap();
    let error = bad(&[&fused]);
    assert_eq!(
        error,
        format!("cannot readmit: private {fused} was fused by 3G: lifting its refusal would not make it pending")
    );
    let all = backend.reopen().readmit_all().unwrap();
    assert_eq!(all.lifted.iter().map(|r| r.sha256.as_str()).collect::<Vec<_>>(), [other.as_str()]);
    assert_eq!(
        all.kept.iter().map(|(r, why)| (r.sha256.as_str(), why.as_str())).collect::<Vec<_>>(),
        [(fused.as_str(), "was fused by 3G")]
    );

    let published = evolve(&backend.reopen(), &config(), &mut NoObserver).unwrap().published.unwrap();
    let mut expected = vec![refused, other];
    expected.sort();
    assert_eq!(published.fused, expected, "both readmitted privates are fused");
    assert_each_fused_once(store);
}
