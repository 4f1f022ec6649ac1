//! Fusion that remembers: `auto` sampling, and the reservoir and visited samples shared per
//! arena ([`Shares::PerArena`]) over a chain of generations.

use lfrl_fusion::{FusionConfig, FusionInput, NoObserver, Sampling, Shares, VisitedLabels, fuse, fuse_with_threads};
use lfrl_rl::network::MlpParams;
use lfrl_rl::{ModelFile, PrivateOrigin, Provenance, StateArena};
use rand::SeedableRng;

/// A private model `28 -> 16 -> 5` of arena `env<seed>` with random parameters of `seed`, and
/// `n` states (scans of random rooms drawn with `seed`).
fn private(seed: u64, n: usize) -> ModelFile {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut params = MlpParams::new_random(&[28, 16, 5], &mut rng);
    let last = params.n_layers() - 1;
    params.weights_mut(last).iter_mut().for_each(|w| *w *= 8.0);
    params.biases_mut(last).iter_mut().for_each(|b| *b = *b * 4.0 + 3.0);
    let mut m = ModelFile::builder()
        .params(params)
        .arena(&format!("env{seed}"))
        .seed(seed)
        .provenance(Provenance::Private(PrivateOrigin::default()))
        .reward_scale(0.01)
        .build();
    if n > 0 {
        m.states = lfrl_fusion::generate_samples(&m.meta.obs, Sampling::Scenes, n, 5.0, seed).unwrap();
    }
    m
}

fn input(name: &str, model: ModelFile) -> FusionInput {
    FusionInput::new(name, model)
}

fn small(sampling: Sampling) -> FusionConfig {
    FusionConfig { samples: 2000, max_epochs: 5, patience: 0, seed: 5, sampling, ..FusionConfig::default() }
}

fn recorded_sampling(model: &ModelFile) -> String {
    let config: serde_json::Value = serde_json::from_str(&model.meta.provenance.entries()["fusion_config"]).unwrap();
    config["sampling"].as_str().unwrap().to_string()
}

/// Auto is mixed when any input carries states, uniform otherwise: the same bytes as the
/// sampling it resolves to, which the report and the recorded `fusion_config` name.
#[test]
fn auto_picks_mixed_iff_states_are_present() {
    let with = [input("a.st", private(1, 300)), input("b.st", private(2, 0))];
    let without = [input("a.st", private(1, 0)), input("b.st", private(2, 0))];
    for (privates, resolved) in [(&with, Sampling::Mixed), (&without, Sampling::Uniform)] {
        let auto = fuse(privates, None, &small(Sampling::Auto), &mut NoObserver).unwrap();
        let explicit = fuse(privates, None, &small(resolved), &mut NoObserver).unwrap();
        assert_eq!(auto.report.sampling, resolved);
        assert_eq!(recorded_sampling(&auto.model), resolved.name());
        assert_eq!(auto.model.to_bytes().unwrap(), explicit.model.to_bytes().unwrap(), "auto is {resolved:?}");
    }
    // Settings of states with auto are kept when it is mixed, dropped when it is uniform.
    let config = FusionConfig { max_states: Some(100), reservoir: Shares::PerArena, ..small(Sampling::Auto) };
    let mixed = fuse(&with, None, &config, &mut NoObserver).unwrap();
    assert_eq!((mixed.report.visited_samples, mixed.model.n_states()), (300, 100));
    let uniform = fuse(&without, None, &config, &mut NoObserver).unwrap();
    assert!(uniform.model.states.is_empty() && uniform.model.meta.state_arenas.is_empty());
    let text = &uniform.model.meta.provenance.entries()["fusion_config"];
    assert!(!text.contains("max_states") && !text.contains("reservoir"), "{text}");
}

/// How many of `model`'s states are among `of`'s.
fn count_from(model: &ModelFile, of: &ModelFile) -> usize {
    let theirs: Vec<&[f32]> = of.state_rows().collect();
    model.state_rows().filter(|row| theirs.contains(row)).count()
}

/// 1G = fuse(env1), 2G = fuse(env2, 1G), 3G = fuse(env3, 2G), each private with 300 states,
/// every generation saved and loaded; the 3G.
fn chain(config: &FusionConfig, privates: &[ModelFile]) -> ModelFile {
    let dir = tempfile::tempdir().unwrap();
    let mut shared: Option<FusionInput> = None;
    for (k, private) in privates.iter().enumerate() {
        let outcome = fuse(&[input("p.st", private.clone())], shared.as_ref(), config, &mut NoObserver).unwrap();
        let path = dir.path().join(format!("shared-{}G.st", k + 1));
        outcome.model.save(&path).unwrap();
        shared = Some(input("shared.st", ModelFile::load(&path).unwrap()));
    }
    shared.unwrap().model
}

/// A per-arena reservoir holds every arena's equal share after three generations, records
/// their arenas, and is seeded; the reservoir by arrival lets the first arena fade.
#[test]
fn a_balanced_reservoir_holds_every_arena_s_share() {
    let privates: Vec<ModelFile> = (1..=3).map(|seed| private(seed, 300)).collect();
    let by_arrival = FusionConfig { max_states: Some(90), ..small(Sampling::Visited) };
    let per_arena = FusionConfig { reservoir: Shares::PerArena, ..by_arrival.clone() };
    let faded = chain(&by_arrival, &privates);
    let kept = chain(&per_arena, &privates);
    assert_eq!((faded.n_states(), kept.n_states()), (90, 90));
    assert!(faded.meta.state_arenas.is_empty(), "by arrival records no arenas (today's files)");
    let runs = |pairs: &[(&str, usize)]| -> Vec<StateArena> {
        pairs.iter().map(|&(arena, states)| StateArena { arena: arena.to_string(), states }).collect()
    };
    assert_eq!(kept.meta.state_arenas, runs(&[("env3", 30), ("env2", 30), ("env1", 30)]));
    let counts: Vec<usize> = privates.iter().map(|p| count_from(&kept, p)).collect();
    assert_eq!(counts, [30, 30, 30], "every arena an equal share");
    let env1_by_arrival = count_from(&faded, &privates[0]);
    assert!(env1_by_arrival < 15, "by arrival env1 fades: {env1_by_arrival} of 90");
    assert_eq!(chain(&per_arena, &privates), kept, "seeded");
    let other = chain(&FusionConfig { seed: 6, ..per_arena.clone() }, &privates);
    assert_ne!(other.states, kept.states, "another seed, another reservoir");
    let config: serde_json::Value = serde_json::from_str(&kept.meta.provenance.entries()["fusion_config"]).unwrap();
    assert_eq!(config["reservoir"], "per_arena");
}

/// Visited samples shared per arena: a small arena gets as many as a large one.
#[test]
fn per_arena_visited_samples_give_each_arena_an_equal_share() {
    let privates = [input("a.st", private(1, 300)), input("b.st", private(2, 60))];
    // 100 visited samples; the reservoir (by arrival, under its cap) is exactly them.
    let by_arrival = FusionConfig { samples: 100, ..small(Sampling::Visited) };
    let per_arena = FusionConfig { visited_shares: Shares::PerArena, ..by_arrival.clone() };
    let pooled = fuse(&privates, None, &by_arrival, &mut NoObserver).unwrap().model;
    let balanced = fuse(&privates, None, &per_arena, &mut NoObserver).unwrap().model;
    let small_share = |m: &ModelFile| count_from(m, &privates[1].model);
    assert_eq!((balanced.n_states(), small_share(&balanced)), (100, 50));
    assert!(small_share(&pooled) < 30, "by arrival: {} of 100 from the 60-state arena", small_share(&pooled));
}

/// Per-arena shares give the same bytes for any thread count.
#[test]
fn per_arena_fusion_does_not_depend_on_the_thread_count() {
    let privates = [input("a.st", private(1, 300)), input("b.st", private(2, 100))];
    let config = FusionConfig {
        max_states: Some(80),
        reservoir: Shares::PerArena,
        visited_shares: Shares::PerArena,
        visited_fraction: Some(0.1),
        ..small(Sampling::Auto)
    };
    let one = fuse_with_threads(&privates, None, &config, 1, &mut NoObserver).unwrap();
    let two = fuse_with_threads(&privates, None, &config, 2, &mut NoObserver).unwrap();
    assert_eq!(one.model.to_bytes().unwrap(), two.model.to_bytes().unwrap());
    assert_eq!(one.model.meta.state_arenas.iter().map(|r| r.states).collect::<Vec<_>>(), [40, 40]);
}

/// Owner labels: every visited sample is labelled by the input that carried it alone, so an
/// input's mean weight is its share of the visited samples; the generated ones keep the
/// method's weights.
#[test]
fn owner_labels_give_each_state_its_own_teacher() {
    let privates = [input("a.st", private(1, 300)), input("b.st", private(2, 60))];
    let owner = FusionConfig { visited_labels: VisitedLabels::Owner, ..small(Sampling::Visited) };
    let report = fuse(&privates, None, &owner, &mut NoObserver).unwrap().report;
    let weights: Vec<f64> = report.inputs.iter().map(|i| i.mean_weight).collect();
    assert!((weights[0] - 300.0 / 360.0).abs() < 1e-12 && (weights[1] - 60.0 / 360.0).abs() < 1e-12, "{weights:?}");
    let by_method = fuse(&privates, None, &small(Sampling::Visited), &mut NoObserver).unwrap().report;
    assert!((by_method.inputs[1].mean_weight - 60.0 / 360.0).abs() > 0.05, "{:?}", by_method.inputs);
    // Mixed: the 360 visited samples are the owners', the 360 uniform ones weighed as before.
    let mixed = FusionConfig { sampling: Sampling::Mixed, ..owner.clone() };
    let report = fuse(&privates, None, &mixed, &mut NoObserver).unwrap().report;
    let sum: f64 = report.inputs.iter().map(|i| i.mean_weight).sum();
    assert!((sum - 1.0).abs() < 1e-9 && (report.inputs[1].mean_weight - 30.0 / 360.0).abs() > 1e-6);
    let one = fuse_with_threads(&privates, None, &mixed, 1, &mut NoObserver).unwrap().model;
    let two = fuse_with_threads(&privates, None, &mixed, 2, &mut NoObserver).unwrap().model;
    assert_eq!(one.to_bytes().unwrap(), two.to_bytes().unwrap(), "any thread count, the same bytes");
}

/// Kept labels: the 1G carries, beside each of its states, its private's Q-values of it; the 2G
/// labels the 1G's states with those kept labels (not with the 1G's own outputs, which only
/// approximate them) and carries them on, and the new private's states with its Q-values.
#[test]
fn kept_labels_travel_with_the_states_across_generations() {
    let kept = FusionConfig {
        visited_labels: VisitedLabels::Kept,
        reservoir: Shares::PerArena,
        max_states: Some(400),
        ..small(Sampling::Mixed)
    };
    let a = private(1, 300);
    let b = private(2, 200);
    let q = |model: &ModelFile, states: &[f32]| lfrl_fusion::score_samples(&[model], states);
    let g1 = fuse(&[input("a.st", a.clone())], None, &kept, &mut NoObserver).unwrap().model;
    assert_eq!(g1.n_states(), 300);
    assert_eq!(g1.state_labels, q(&a, &g1.states), "the 1G keeps a's labels of a's states");
    let g1 = ModelFile::from_bytes(&g1.to_bytes().unwrap()).unwrap();
    assert_ne!(q(&g1, &g1.states), g1.state_labels, "the 1G's outputs only approximate them");

    let g2 = fuse(&[input("b.st", b.clone())], Some(&input("1G.st", g1.clone())), &kept, &mut NoObserver).unwrap();
    let g2 = g2.model;
    assert_eq!(g2.meta.state_arenas.iter().map(|r| r.states).collect::<Vec<_>>(), [200, 200]);
    let n_actions = 5;
    let (mut from_a, mut from_b) = (0, 0);
    for (row, label) in g2.state_rows().zip(g2.state_labels.chunks_exact(n_actions)) {
        if let Some(r) = a.state_rows().position(|s| s == row) {
            assert_eq!(label, &q(&a, &a.states)[r * n_actions..][..n_actions], "a's state keeps a's label");
            from_a += 1;
        } else {
            let r = b.state_rows().position(|s| s == row).expect("every state is a's or b's");
            assert_eq!(label, &q(&b, &b.states)[r * n_actions..][..n_actions], "b's state is labelled by b");
            from_b += 1;
        }
    }
    assert_eq!((from_a, from_b), (200, 200));
    // Owner labels instead label the 1G's states with the 1G's outputs, and keep no labels.
    let owner = FusionConfig { visited_labels: VisitedLabels::Owner, ..kept.clone() };
    let by_owner = fuse(&[input("b.st", b)], Some(&input("1G.st", g1)), &owner, &mut NoObserver).unwrap().model;
    assert!(by_owner.state_labels.is_empty());
    assert_eq!(by_owner.states, g2.states, "the same reservoir");
    assert_ne!(by_owner.params, g2.params, "trained on other labels");
}

/// `examples/fusion-remember.json` (the measured config of docs/results.md, "Fusion that
/// remembers") is a valid config: auto sampling, every arena an equal share.
#[test]
fn the_remembering_example_config_is_valid() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/fusion-remember.json");
    let config: FusionConfig = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    config.validate().unwrap();
    assert_eq!(
        (config.sampling, config.reservoir, config.visited_shares),
        (Sampling::Auto, Shares::PerArena, Shares::PerArena)
    );
}
