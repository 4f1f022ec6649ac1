//! The store fault suite, on every backend: each kind of object (private, generation, lineage
//! record, refusal, evaluation, the store's spec) is damaged in place, and the store reports
//! it, evolution neither fuses a private twice nor loses one, and a good write repairs it.

use std::sync::atomic::{AtomicUsize, Ordering};

use lfrl_cloud::{EvolveConfig, GenerationEvaluation, Key, Store, StoreSpec, StoreState, evolve};
use lfrl_fusion::{FusionConfig, FusionObserver, NoObserver};

use crate::backend::Backend;
use crate::fixture::{private as plain_private, trained_private as private};

fn config() -> EvolveConfig {
    let fusion = FusionConfig { samples: 1000, max_epochs: 2, patience: 0, seed: 3, ..FusionConfig::default() };
    EvolveConfig { min_privates: 1, fusion, threads: 1, admission: lfrl_cloud::AdmissionConfig::off() }
}

/// Replace the object under `key` by `bytes`, as a disk or a hand would damage it.
fn damage(store: &Store, key: &Key, bytes: &[u8]) {
    store.delete(key).unwrap();
    store.put_create(key, bytes.to_vec()).unwrap();
}

fn upload(store: &Store, seed: u64) -> String {
    store.upload_private_model(&private(seed)).unwrap().sha256
}

/// Every private the store's generations and lineage records say were fused, each as often
/// as it was fused (readable generations only).
fn fused_counts(store: &Store) -> std::collections::BTreeMap<String, usize> {
    let mut counts = std::collections::BTreeMap::new();
    for generation in StoreState::read(store).unwrap().generations {
        for sha in generation.private_hashes() {
            *counts.entry(sha.to_string()).or_insert(0) += 1;
        }
    }
    counts
}

fn damaged_keys(state: &StoreState) -> Vec<String> {
    state.damaged_objects().into_iter().map(|d| d.key).collect()
}

/// A truncated private is refused as damaged, once; the intact file uploaded again replaces
/// it and lifts the refusal, and the next generation fuses it (issue 24, item 9).
pub fn a_damaged_private_is_repaired_by_a_good_upload(backend: &Backend) {
    let store = &backend.store;
    let (a, b) = (upload(store, 1), upload(store, 2));
    let key_a = Key::private(&a).unwrap();
    let bytes = private(1).to_bytes().unwrap();
    damage(store, &key_a, &bytes[..bytes.len() / 2]);

    let one = evolve(store, &config(), &mut NoObserver).unwrap();
    assert_eq!(one.published.expect("1G").fused, vec![b.clone()]);
    assert_eq!(one.refused.iter().map(|r| r.sha256.as_str()).collect::<Vec<_>>(), [a.as_str()]);
    let state = StoreState::read(store).unwrap();
    let refusal = state.refused.iter().find(|r| r.sha256 == a).expect("recorded");
    assert!(refusal.damaged, "{refusal:?}");

    // The intact file again: not "already there", the damaged copy replaced, the refusal lifted.
    let again = backend.reopen().upload_private_model(&private(1)).unwrap();
    assert!(again.new && again.lifted, "{again:?}");
    assert!(again.repaired.is_some(), "{again:?}");
    assert_eq!(store.get_private(&a).unwrap().0, private(1));
    let state = StoreState::read(store).unwrap();
    assert_eq!(state.pending().map(|p| p.sha256.as_str()).collect::<Vec<_>>(), [a.as_str()]);
    assert!(state.refused.is_empty());

    let two = evolve(store, &config(), &mut NoObserver).unwrap().published.expect("2G");
    assert_eq!(two.fused, vec![a.clone()]);
    assert!(fused_counts(store).values().all(|&n| n == 1), "{:?}", fused_counts(store));

    // Deleted by hand, then uploaded again: new, and judged again (nothing refused stays).
    let c = upload(store, 3);
    damage(store, &Key::private(&c).unwrap(), b"garbage");
    evolve(store, &config(), &mut NoObserver).unwrap();
    assert!(StoreState::read(store).unwrap().refused.iter().any(|r| r.sha256 == c));
    store.delete(&Key::private(&c).unwrap()).unwrap();
    let back = store.upload_private_model(&private(3)).unwrap();
    assert!(back.new && back.lifted, "{back:?}");
    assert_eq!(evolve(store, &config(), &mut NoObserver).unwrap().published.expect("3G").fused, vec![c]);
}

/// A middle generation made garbage, or deleted: its privates stay fused (the lineage records
/// say so), status names it, and the next generation fuses only what is new (issue 24, item 6).
pub fn a_damaged_generation_changes_nothing_fused(backend: &Backend) {
    let store = &backend.store;
    let first = [upload(store, 1), upload(store, 2)];
    evolve(store, &config(), &mut NoObserver).unwrap().published.expect("1G");
    upload(store, 3);
    evolve(store, &config(), &mut NoObserver).unwrap().published.expect("2G");
    damage(store, &Key::shared(1).unwrap(), b"garbage");

    let state = StoreState::read(store).unwrap();
    assert_eq!(state.unreadable.iter().map(|(g, _)| *g).collect::<Vec<_>>(), [1]);
    assert!(state.unknown_lineage.is_empty(), "lineage/000001.json knows 1G's privates");
    assert_eq!(state.pending().count(), 0, "{:?}", state.privates);
    for sha in &first {
        assert_eq!(state.privates.iter().find(|p| &p.sha256 == sha).unwrap().fused_in, Some(1));
    }
    let new = upload(store, 4);
    let three = evolve(store, &config(), &mut NoObserver).unwrap();
    assert!(three.damaged.iter().any(|d| d.key == "shared/000001.st"), "{:?}", three.damaged);
    let three = three.published.expect("3G");
    assert_eq!((three.generation, three.previous, three.fused.clone()), (3, Some(2), vec![new]));

    // The latest generation damaged: its privates are not pending, and evolving is refused.
    upload(store, 5);
    let four = evolve(store, &config(), &mut NoObserver).unwrap().published.expect("4G");
    damage(store, &Key::shared(4).unwrap(), b"garbage");
    let state = StoreState::read(store).unwrap();
    assert_eq!(state.pending().count(), 0, "4G's private is fused: {:?}", four.fused);
    let error = evolve(store, &config(), &mut NoObserver).unwrap_err().to_string();
    assert!(error.contains("shared/000004.st") && error.contains("cannot be evolved"), "{error}");
}

/// A damaged lineage record is listed, changes nothing (its generation still says what it
/// fused), and the next evolution writes it again.
pub fn a_damaged_lineage_record_is_written_again(backend: &Backend) {
    let store = &backend.store;
    let a = upload(store, 1);
    evolve(store, &config(), &mut NoObserver).unwrap().published.expect("1G");
    damage(store, &Key::lineage(1).unwrap(), b"{}");
    let state = StoreState::read(store).unwrap();
    assert_eq!(damaged_keys(&state), ["lineage/000001.json"]);
    assert_eq!(state.privates[0].fused_in, Some(1));
    upload(store, 2);
    let two = evolve(store, &config(), &mut NoObserver).unwrap().published.expect("2G");
    assert!(!two.fused.contains(&a));
    assert_eq!(store.get_lineage(1).unwrap().privates, vec![a]);
    assert!(damaged_keys(&StoreState::read(store).unwrap()).is_empty());
}

/// A refusal record holding `{}`, or over 64 KiB, is listed as damaged; reading the store goes
/// on, the private is judged again, and its record written again (issue 24, item 10).
pub fn a_damaged_refusal_record_is_listed_and_written_again(backend: &Backend) {
    let store = &backend.store;
    let good = upload(store, 1);
    let bad = upload(store, 2);
    damage(store, &Key::private(&bad).unwrap(), b"garbage");
    damage(store, &Key::refused(&bad).unwrap(), b"{}");
    let big = upload(store, 3);
    damage(store, &Key::refused(&big).unwrap(), &vec![b' '; 65 * 1024]);

    let state = StoreState::read(store).unwrap();
    let keys = damaged_keys(&state);
    assert!(keys.contains(&format!("refused/{bad}.json")) && keys.contains(&format!("refused/{big}.json")), "{keys:?}");
    assert_eq!(state.pending().count(), 3, "a damaged refusal does not count");
    let evolution = evolve(store, &config(), &mut NoObserver).unwrap();
    let mut fused = evolution.published.expect("1G").fused;
    fused.sort();
    let mut expected = vec![good, big.clone()];
    expected.sort();
    assert_eq!(fused, expected);
    let refusal = store.get_refusal(&bad).unwrap();
    assert!(refusal.damaged, "written again: {refusal:?}");
    // The fused private's damaged record stays listed until its upload comes again.
    assert_eq!(damaged_keys(&StoreState::read(store).unwrap()), [format!("refused/{big}.json")]);
    assert!(store.upload_private_model(&private(3)).unwrap().lifted);
    assert!(damaged_keys(&StoreState::read(store).unwrap()).is_empty());
    assert_eq!(StoreState::read(store).unwrap().pending().count(), 0, "fused once, not pending again");
}

/// A corrupt evaluation hides no other; one left under a generation's number before that
/// generation existed is replaced by the real one (issue 24, item 10).
pub fn a_damaged_evaluation_is_listed_and_replaced(backend: &Backend) {
    let store = &backend.store;
    upload(store, 1);
    damage(store, &Key::evaluation(2).unwrap(), b"garbage");
    let one = evolve(store, &config(), &mut NoObserver).unwrap().published.expect("1G");
    let evaluation = GenerationEvaluation::new(1, &one.model, Vec::new(), 0.5).unwrap();
    store.put_evaluation(&evaluation).unwrap();
    let (evaluations, damaged) = store.read_evaluations().unwrap();
    assert_eq!(evaluations, std::slice::from_ref(&evaluation));
    assert_eq!(damaged.iter().map(|d| d.key.as_str()).collect::<Vec<_>>(), ["evals/000002.json"]);

    upload(store, 2);
    let two = evolve(store, &config(), &mut NoObserver).unwrap().published.expect("2G");
    let real = GenerationEvaluation::new(2, &two.model, Vec::new(), 0.5).unwrap();
    assert_eq!(store.put_evaluation(&real).unwrap(), lfrl_cloud::PutOutcome::Created);
    assert_eq!(store.get_evaluation(2).unwrap(), real);
    // A second evaluation of the same model keeps the first.
    let second = GenerationEvaluation::new(2, &two.model, Vec::new(), 9.0).unwrap();
    assert_eq!(store.put_evaluation(&second).unwrap(), lfrl_cloud::PutOutcome::AlreadyExists);
    assert_eq!(store.get_evaluation(2).unwrap(), real);
}

/// `store.json` whose spec does not read: listed as damaged, the store's models give the spec,
/// and the next good upload writes the marker again.
pub fn a_damaged_store_spec_is_listed_and_written_again(backend: &Backend) {
    if backend.url() == "memory://" {
        return; // each opening is a new store: nothing to reopen
    }
    let store = &backend.store;
    upload(store, 1);
    damage(store, &Key::marker(), br#"{"format":"lfrl-store","version":1,"obs_spec":7,"action_spec":[]}"#);
    let reopened = backend.reopen();
    assert!(reopened.spec().is_none());
    let state = StoreState::read(&reopened).unwrap();
    assert_eq!(damaged_keys(&state), ["store.json"]);
    let mut other = private(2);
    other.meta.obs.range_max = 4.0;
    let error = reopened.upload_private_model(&other).unwrap_err().to_string();
    assert!(error.contains("laser range 4 m"), "the first private is the reference: {error}");
    reopened.upload_private_model(&private(3)).unwrap();
    assert_eq!(backend.reopen().spec(), Some(StoreSpec::of(&private(1))));
    assert!(damaged_keys(&StoreState::read(&backend.reopen()).unwrap()).is_empty());
}

/// Two robots upload into an empty store at once, with different observation specs: one spec
/// wins store.json, the other robot's model is refused (issue 24, item 7).
pub fn the_first_writer_fixes_the_store_s_spec(backend: &Backend) {
    let handles = [backend.reopen(), backend.reopen()];
    let mut odd = plain_private(2);
    odd.meta.obs.range_max = 4.0;
    let models = [plain_private(1), odd];
    // Both check before either writes, as two robots starting together do.
    for (store, model) in handles.iter().zip(&models) {
        store.check_private(model).unwrap();
    }
    let results: Vec<_> = std::thread::scope(|scope| {
        let joins: Vec<_> = handles
            .iter()
            .zip(&models)
            .map(|(store, model)| scope.spawn(|| store.upload_private_model(model)))
            .collect();
        joins.into_iter().map(|j| j.join().unwrap()).collect()
    });
    assert_eq!(results.iter().filter(|r| r.is_ok()).count(), 1, "{results:?}");
    let winner = results.iter().position(Result::is_ok).unwrap();
    let error = results[1 - winner].as_ref().unwrap_err().to_string();
    // The loser names what it was checked against: the winner's `store.json`, or, when the
    // winner's whole upload ended before the loser's first check, the winner's private.
    let winner_private = format!("privates/{}.st has", models[winner].tensor_sha256());
    assert!(
        error.contains("differ from the store's")
            && (error.contains("store.json has") || error.contains(&winner_private)),
        "{error}"
    );
    assert_eq!(backend.reopen().spec(), Some(StoreSpec::of(&models[winner])));
    assert_eq!(backend.store.privates().unwrap(), vec![models[winner].tensor_sha256()]);
}

/// Runs another evolver's whole evolution at the first epoch of this one's fusion.
struct RivalFirst<'a> {
    rival: &'a Store,
    ran: AtomicUsize,
}

impl FusionObserver for RivalFirst<'_> {
    fn on_epoch(&mut self, _epoch: usize, _train: f64, _val: f64) {
        if self.ran.fetch_add(1, Ordering::SeqCst) == 0 {
            evolve(self.rival, &config(), &mut NoObserver).unwrap().published.expect("the rival publishes");
        }
    }
}

/// The loser of a race says it lost, even when the winner wrote the very same bytes (the same
/// inputs fused the same way) (issue 24, item 12).
pub fn the_loser_of_a_race_says_it_lost(backend: &Backend) {
    let store = &backend.store;
    upload(store, 1);
    let rival = backend.reopen();
    let mut observer = RivalFirst { rival: &rival, ran: AtomicUsize::new(0) };
    let evolution = evolve(store, &config(), &mut observer).unwrap();
    assert!(evolution.published.is_none(), "{:?}", evolution.published.map(|p| p.generation));
    assert_eq!((evolution.lost_races, evolution.lost_to, evolution.latest), (1, Some(1), Some(1)));
    assert_eq!(store.generations().unwrap(), [1]);
}
