//! The evolve loop on every backend, a function per case taking a fresh [`Backend`]:
//! generations in order, every private fused exactly once, corrupt privates refused and
//! recorded, racing evolvers.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use lfrl_cloud::{Area, EvolveConfig, Key, PutOutcome, Store, StoreState, evolve};
use lfrl_fusion::{FusionConfig, NoObserver};
use lfrl_rl::InputRole;
use lfrl_rl::network::MlpParams;
use rand::SeedableRng;

use crate::backend::Backend;
use crate::fixture::trained_private as private;

fn config(min_privates: usize) -> EvolveConfig {
    let fusion = FusionConfig { samples: 1000, max_epochs: 2, patience: 0, seed: 3, ..FusionConfig::default() };
    EvolveConfig { min_privates, fusion, threads: 1, admission: lfrl_cloud::AdmissionConfig::off() }
}

fn upload(store: &Store, seed: u64) -> String {
    store.upload_private_model(&private(seed)).unwrap().sha256
}

pub fn generations_follow_each_other_and_fuse_each_private_once(backend: &Backend) {
    let store = &backend.store;
    let nothing = evolve(store, &config(1), &mut NoObserver).unwrap();
    assert!(nothing.published.is_none());
    assert_eq!((nothing.latest, nothing.pending), (None, 0));

    let mut first = vec![upload(store, 1), upload(store, 2)];
    first.sort();
    let waiting = evolve(store, &config(3), &mut NoObserver).unwrap();
    assert!(waiting.published.is_none(), "2 pending, 3 asked for");
    assert_eq!(waiting.pending, 2);

    let one = evolve(store, &config(2), &mut NoObserver).unwrap().published.expect("1G");
    assert_eq!((one.generation, one.previous, one.key.as_str()), (1, None, "shared/000001.st"));
    assert_eq!(one.fused, first, "privates in key order");
    assert!(evolve(store, &config(1), &mut NoObserver).unwrap().published.is_none(), "nothing pending");

    let third = upload(store, 3);
    let two = evolve(store, &config(1), &mut NoObserver).unwrap().published.expect("2G");
    assert_eq!((two.generation, two.previous), (2, Some(1)));
    assert_eq!(two.fused, vec![third.clone()]);
    let (stored, _) = store.get_generation(2).unwrap();
    let lineage = stored.meta.provenance.shared().unwrap();
    assert_eq!(lineage.inputs.len(), 2);
    assert_eq!((lineage.inputs[0].role, lineage.inputs[0].sha256.as_str()), (InputRole::Private, third.as_str()));
    assert_eq!(lineage.inputs[1].role, InputRole::Shared);
    assert_eq!(lineage.inputs[1].sha256, one.sha256, "2G records the hash of the 1G it continues");
    assert_eq!(lineage.tensor_sha256.as_deref(), Some(two.sha256.as_str()));

    let state = StoreState::read(store).unwrap();
    assert_eq!(state.generations.iter().map(|g| g.generation).collect::<Vec<_>>(), [1, 2]);
    assert_eq!(state.pending().count(), 0);
    assert!(state.privates.iter().all(|p| p.fused_in.is_some()));
}

/// The same privates give the same generation bytes, on this backend and on another store.
pub fn the_same_privates_give_the_same_generation_bytes(backend: &Backend) {
    let bytes = |store: &Store| {
        for seed in [5, 6, 7] {
            upload(store, seed);
        }
        evolve(store, &config(1), &mut NoObserver).unwrap().published.unwrap();
        store.get_generation(1).unwrap().1
    };
    assert_eq!(bytes(&backend.store), bytes(&Store::open("memory://").unwrap()));
}

pub fn corrupt_and_foreign_privates_are_refused_and_recorded(backend: &Backend) {
    let store = &backend.store;
    let good = upload(store, 1);
    // A model stored under another model's hash, a truncated file and a NaN.
    let named_wrong = Key::private(&"ab".repeat(32)).unwrap();
    assert_eq!(store.put_create(&named_wrong, private(2).to_bytes().unwrap()).unwrap(), PutOutcome::Created);
    let mut truncated = private(3).to_bytes().unwrap();
    truncated.truncate(truncated.len() / 2);
    let truncated_key = Key::private(&private(3).tensor_sha256()).unwrap();
    store.put_create(&truncated_key, truncated).unwrap();
    let mut other_spec = private(4);
    other_spec.params = MlpParams::new_random(&[26, 16, 5], &mut rand_chacha::ChaCha8Rng::seed_from_u64(4));
    other_spec.meta.obs.n_inputs = 26;
    other_spec.meta.obs.input_scale.truncate(26);
    let other_key = Key::private(&other_spec.tensor_sha256()).unwrap();
    store.put_create(&other_key, other_spec.to_bytes().unwrap()).unwrap();

    let evolution = evolve(store, &config(1), &mut NoObserver).unwrap();
    let published = evolution.published.expect("the good private makes 1G");
    assert_eq!(published.fused, vec![good]);
    assert_eq!(evolution.refused.len(), 3, "{:?}", evolution.refused);
    let refusals = store.refused().unwrap();
    assert_eq!(refusals.len(), 3);
    let reason = |key: &Key| refusals.iter().find(|r| r.key == key.as_str()).map(|r| r.reason.clone()).unwrap();
    assert!(reason(&named_wrong).contains("not the one its key names"), "{}", reason(&named_wrong));
    assert!(reason(&truncated_key).contains("truncated") || reason(&truncated_key).contains("safetensors"));
    assert!(reason(&other_key).contains("26 inputs"), "{}", reason(&other_key));
    // Refused privates are no longer pending: the next evolution has nothing to do.
    let again = evolve(store, &config(1), &mut NoObserver).unwrap();
    assert!(again.published.is_none() && again.refused.is_empty());
}

/// Two evolvers on handles of their own, with different fusion seeds (so their models for one
/// generation differ), race over several generations while privates arrive: each generation
/// is published once and every private is fused exactly once.
pub fn racing_evolvers_publish_each_generation_once_and_fuse_each_private_once(backend: &Backend) {
    let uploader = &backend.store;
    let mut uploaded = Vec::new();
    let done = AtomicBool::new(false);
    let lost = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        let evolvers: Vec<_> = (0..2u64)
            .map(|i| {
                let (store, done, lost) = (backend.reopen(), &done, &lost);
                scope.spawn(move || {
                    let mut mine = Vec::new();
                    let mut config = config(1);
                    config.fusion.seed += i;
                    while !done.load(Ordering::SeqCst) {
                        let evolution = evolve(&store, &config, &mut NoObserver).unwrap();
                        lost.fetch_add(evolution.lost_races, Ordering::SeqCst);
                        mine.extend(evolution.published.filter(|p| p.created).map(|p| p.generation));
                    }
                    mine
                })
            })
            .collect();
        for seed in 0..12 {
            uploaded.push(upload(uploader, 10 + seed));
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        done.store(true, Ordering::SeqCst);
        let mut won: Vec<u32> = evolvers.into_iter().flat_map(|e| e.join().unwrap()).collect();
        won.sort_unstable();
        let unique: std::collections::BTreeSet<u32> = won.iter().copied().collect();
        assert_eq!(unique.len(), won.len(), "a generation published twice: {won:?}");
    });
    // A last evolution picks up what arrived after the racers stopped.
    evolve(uploader, &config(1), &mut NoObserver).unwrap();
    let state = StoreState::read(uploader).unwrap();
    let numbers: Vec<u32> = state.generations.iter().map(|g| g.generation).collect();
    assert_eq!(numbers, (1..=numbers.len() as u32).collect::<Vec<_>>(), "generations 1..N without gaps");
    let mut fused: Vec<&str> = state.generations.iter().flat_map(|g| g.private_hashes()).collect();
    fused.sort_unstable();
    uploaded.sort();
    assert_eq!(fused, uploaded.iter().map(String::as_str).collect::<Vec<_>>(), "each private exactly once");
    assert_eq!(uploader.list(Area::Shared).unwrap().len(), numbers.len(), "no stray objects");
    eprintln!("{} generations, {} lost races", numbers.len(), lost.load(Ordering::SeqCst));
}

/// A private uploaded while a fusion runs is not in that generation, and the next evolution
/// fuses it.
pub fn an_upload_during_a_fusion_lands_in_the_next_generation(backend: &Backend) {
    /// Uploads one private when the fusion starts distilling.
    struct UploadMidway<'a> {
        store: &'a Store,
        uploaded: Option<String>,
    }
    impl lfrl_fusion::FusionObserver for UploadMidway<'_> {
        fn on_stage(&mut self, stage: &str, _total: u64) {
            if stage == "distilling" && self.uploaded.is_none() {
                self.uploaded = Some(upload(self.store, 99));
            }
        }
    }
    let store = &backend.store;
    let first = upload(store, 1);
    let mut observer = UploadMidway { store, uploaded: None };
    let one = evolve(store, &config(1), &mut observer).unwrap().published.unwrap();
    let late = observer.uploaded.expect("uploaded during the fusion");
    assert_eq!(one.fused, vec![first]);
    let state = StoreState::read(store).unwrap();
    assert_eq!(state.pending().map(|p| p.sha256.clone()).collect::<Vec<_>>(), vec![late.clone()]);
    let two = evolve(store, &config(1), &mut NoObserver).unwrap().published.unwrap();
    assert_eq!((two.generation, two.fused), (2, vec![late]));
}

/// With visited sampling the latest generation's reservoir is an input's states: a private
/// without states evolves onto a 1G that carries some, and a store whose inputs have none is
/// a clear error, not a refused private.
pub fn visited_sampling_evolves_on_the_latest_generation_s_states(backend: &Backend) {
    let store = &backend.store;
    let fusion = FusionConfig { sampling: lfrl_fusion::Sampling::Visited, max_states: Some(150), ..config(1).fusion };
    let visited = EvolveConfig { fusion, ..config(1) };
    store.upload_private_model(&private(5)).unwrap();
    let err = evolve(store, &visited, &mut NoObserver).unwrap_err().to_string();
    assert!(err.contains("none of privates/") && err.contains("has any"), "{err}");
    assert_eq!(StoreState::read(store).unwrap().refused.len(), 0, "no private is refused for it");

    for seed in [1, 2] {
        let mut model = private(seed);
        model.states =
            lfrl_fusion::generate_samples(&model.meta.obs, lfrl_fusion::Sampling::Uniform, 100, 5.0, seed).unwrap();
        store.upload_private_model(&model).unwrap();
    }
    let one = evolve(store, &visited, &mut NoObserver).unwrap().published.expect("1G");
    assert_eq!((one.report.samples, one.report.states_kept), (200, 150));
    let (stored, _) = store.get_generation(1).unwrap();
    assert_eq!(stored.n_states(), 150, "the store keeps the reservoir");

    store.upload_private_model(&private(6)).unwrap();
    let two = evolve(store, &visited, &mut NoObserver).unwrap().published.expect("2G");
    assert_eq!((two.generation, two.report.samples, two.report.visited_samples), (2, 150, 150));
    assert_eq!(two.report.inputs.last().unwrap().states, 150, "the 1G's states");
}
