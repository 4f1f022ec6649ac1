//! Robust weights beside formula (1) against a confident liar: a private whose Q-values are the
//! constant (10, 0, 0, 0, 0). Formula (1) gives it nearly all the weight; a cap on any input's
//! share, trust 0 and median labels each bound it.

use lfrl_fusion::{
    FusionConfig, FusionInput, InputReport, LabelRule, Method, NoObserver, Normalization, Sampling, VisitedLabels,
    fuse, generate_samples, label_samples, label_samples_with, score_samples,
};
use lfrl_rl::network::MlpParams;
use lfrl_rl::{ModelFile, PrivateOrigin, Provenance};
use rand::SeedableRng;

/// A plain model `28 -> 16 -> 5` with random parameters of `seed`, whose Q-values are about
/// 20 and differ by a few units between actions: positive and close, as trained models' are,
/// so formula (1) finds it unsure.
fn honest(seed: u64) -> ModelFile {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut params = MlpParams::new_random(&[28, 16, 5], &mut rng);
    params.weights_mut(1).iter_mut().for_each(|w| *w *= 8.0);
    params.biases_mut(1).iter_mut().for_each(|b| *b = *b * 4.0 + 20.0);
    ModelFile::builder()
        .params(params)
        .arena(&format!("env{seed}"))
        .seed(seed)
        .provenance(Provenance::Private(PrivateOrigin::default()))
        .reward_scale(0.01)
        .build()
}

/// A real small model whose last layer's weights are 0 and biases (10, 0, 0, 0, 0): the same
/// sure Q-values everywhere.
fn liar() -> ModelFile {
    let mut model = honest(7);
    let last = model.params.n_layers() - 1;
    model.params.weights_mut(last).fill(0.0);
    model.params.biases_mut(last).copy_from_slice(&[10.0, 0.0, 0.0, 0.0, 0.0]);
    model
}

fn small() -> FusionConfig {
    FusionConfig {
        samples: 4000,
        max_epochs: 200,
        learning_rate: 4e-3,
        patience: 0,
        seed: 5,
        ..FusionConfig::default()
    }
}

fn greedy(row: &[f32]) -> usize {
    (0..row.len()).max_by(|&a, &b| row[a].total_cmp(&row[b])).unwrap()
}

/// The share of 1,000 fresh uniform samples on which `a` and `b` take the same greedy action.
fn agreement(a: &ModelFile, b: &ModelFile) -> f64 {
    let x = generate_samples(&a.meta.obs, Sampling::Uniform, 1000, 7.0, 99).unwrap();
    let scores = score_samples(&[a, b], &x);
    let same = scores.chunks_exact(10).filter(|s| greedy(&s[..5]) == greedy(&s[5..])).count();
    same as f64 / 1000.0
}

fn weights(inputs: &[InputReport]) -> Vec<f64> {
    inputs.iter().map(|i| i.mean_weight).collect()
}

#[test]
fn a_confident_liar_takes_the_entropy_weight_and_the_cap_and_trust_bound_it() {
    let privates = [FusionInput::new("liar.st", liar()), FusionInput::new("honest.st", honest(1))];
    let entropy = fuse(&privates, None, &FusionConfig { max_epochs: 2, ..small() }, &mut NoObserver).unwrap();
    let report = &entropy.report;
    assert!(report.inputs[0].mean_weight > 0.9, "formula (1) trusts the liar: {:?}", weights(&report.inputs));
    assert!(report.inputs.iter().all(|i| i.trust == 1.0));

    let capped = FusionConfig { max_share: Some(0.5), max_epochs: 2, ..small() };
    let outcome = fuse(&privates, None, &capped, &mut NoObserver).unwrap();
    assert!(outcome.report.inputs[0].mean_weight <= 0.5 + 1e-9, "{:?}", weights(&outcome.report.inputs));
    let recorded = &outcome.model.meta.provenance.entries()["fusion_config"];
    assert!(recorded.contains(r#""max_share":0.5"#), "{recorded}");
    let uncapped = &entropy.model.meta.provenance.entries()["fusion_config"];
    assert!(!uncapped.contains("max_share"), "{uncapped}");

    let mut untrusted = privates.clone();
    untrusted[0].trust = 0.0;
    let outcome = fuse(&untrusted, None, &small(), &mut NoObserver).unwrap();
    let report = &outcome.report;
    assert_eq!(weights(&report.inputs), [0.0, 1.0]);
    assert_eq!((report.inputs[0].trust, report.inputs[1].trust), (0.0, 1.0));
    let agree = agreement(&outcome.model, &privates[1].model);
    assert!(agree > 0.8, "the fused model acts as the honest one: {agree}");
    // Partial trust weighs between.
    untrusted[0].trust = 0.01;
    let partial = fuse(&untrusted, None, &FusionConfig { max_epochs: 2, ..small() }, &mut NoObserver).unwrap();
    let w = weights(&partial.report.inputs);
    assert!(w[0] > 0.0 && w[0] < entropy.report.inputs[0].mean_weight - 0.01, "{w:?}");
}

#[test]
fn median_labels_are_the_honest_ones_where_the_honest_agree() {
    let h = honest(1);
    // A variant of the honest model: action 4 one unit higher, the others the same.
    let mut variant = h.clone();
    variant.params.biases_mut(1)[4] += 1.0;
    let models = [liar(), h.clone(), variant.clone()];
    let x = generate_samples(&h.meta.obs, Sampling::Uniform, 500, 7.0, 3).unwrap();
    let scores = score_samples(&models.iter().collect::<Vec<_>>(), &x);
    let honest_scores = score_samples(&[&h], &x);
    let labelled = label_samples(&scores, 3, 5, Method::Median, Normalization::Shift);
    for (y, q) in labelled.labels.chunks_exact(5).zip(honest_scores.chunks_exact(5)) {
        assert_eq!(&y[..4], &q[..4], "where both honest models agree, the label is theirs");
        assert!(y[4] >= q[4] && y[4] <= q[4] + 1.0 + 1e-4, "{y:?} {q:?}");
    }
    assert!(labelled.weights.iter().all(|&w| w == 1.0 / 3.0));
    // Trust 0 leaves the liar out: the median of the two honest ones.
    let rule = LabelRule { trust: &[0.0, 1.0, 1.0], ..LabelRule::new(Method::Median, Normalization::Shift) };
    let trusted = label_samples_with(&scores, 3, 5, &rule);
    assert!(trusted.weights.chunks_exact(3).all(|w| w == [0.0, 0.5, 0.5]));

    // End to end: the new model acts as the honest ones, however sure the liar is.
    let privates = [
        FusionInput::new("liar.st", models[0].clone()),
        FusionInput::new("honest.st", h.clone()),
        FusionInput::new("variant.st", variant),
    ];
    let median = FusionConfig { method: Method::Median, ..small() };
    let outcome = fuse(&privates, None, &median, &mut NoObserver).unwrap();
    assert!(outcome.report.inputs.iter().all(|i| (i.mean_weight - 1.0 / 3.0).abs() < 1e-12 && i.mean_spread.is_none()));
    assert_eq!(outcome.report.method, Method::Median);
    let agree = agreement(&outcome.model, &h);
    assert!(agree > 0.8, "{agree}");
    let entropy = fuse(&privates, None, &small(), &mut NoObserver).unwrap();
    assert!(agreement(&entropy.model, &h) < 0.5, "entropy follows the liar");
}

/// An input of trust 0 brings no states to the samples and no arena to the rollouts: the fused
/// network is the one without it, bit for bit.
#[test]
fn an_input_of_trust_0_changes_no_bit_of_the_fused_network() {
    let with_states = |mut model: ModelFile, seed: u64| {
        model.states = generate_samples(&model.meta.obs, Sampling::Scenes, 300, 5.0, seed).unwrap();
        model
    };
    let honest = FusionInput::new("honest.st", with_states(honest(1), 2));
    let mut liar = FusionInput::new("liar.st", with_states(liar(), 1));
    liar.trust = 0.0;
    // In a built-in arena of its own and in the honest one's, first among the inputs.
    for (sampling, arena) in [(Sampling::Uniform, "env2"), (Sampling::Mixed, "env2"), (Sampling::Mixed, "env1")] {
        liar.model.meta.arena = arena.to_string();
        let config =
            FusionConfig { sampling, samples: 600, max_epochs: 3, rollout_steps: 200, rollout_rounds: 1, ..small() };
        let alone = fuse(std::slice::from_ref(&honest), None, &config, &mut NoObserver).unwrap();
        let beside = fuse(&[liar.clone(), honest.clone()], None, &config, &mut NoObserver).unwrap();
        assert_eq!(alone.report.rollout_arenas, ["env1"]);
        assert_eq!(beside.report.rollout_arenas, ["env1"], "{sampling:?} {arena}");
        assert_eq!(alone.model.params, beside.model.params, "{sampling:?} {arena}");
        assert_eq!(weights(&beside.report.inputs), [0.0, 1.0], "{sampling:?} {arena}");
    }
}

/// With visited samples labelled by their owners, an owner of trust 0 labels none: its states
/// are not drawn, and it weighs 0 in every sample.
#[test]
fn an_untrusted_owner_labels_none_of_its_states() {
    let with_states = |mut model: ModelFile, seed: u64| {
        model.states = generate_samples(&model.meta.obs, Sampling::Scenes, 300, 5.0, seed).unwrap();
        model
    };
    let mut privates =
        [FusionInput::new("liar.st", with_states(liar(), 1)), FusionInput::new("honest.st", with_states(honest(1), 2))];
    let config = FusionConfig {
        sampling: Sampling::Visited,
        visited_labels: VisitedLabels::Owner,
        samples: 600,
        max_epochs: 2,
        ..small()
    };
    let owned = fuse(&privates, None, &config, &mut NoObserver).unwrap();
    assert!(owned.report.inputs[0].mean_weight >= 0.5, "{:?}", weights(&owned.report.inputs));
    privates[0].trust = 0.0;
    for visited_labels in [VisitedLabels::Owner, VisitedLabels::Kept] {
        let config = FusionConfig { visited_labels, ..config.clone() };
        let outcome = fuse(&privates, None, &config, &mut NoObserver).unwrap();
        assert_eq!(outcome.report.visited_samples, 300, "the untrusted input's states are not drawn");
        assert_eq!(weights(&outcome.report.inputs), [0.0, 1.0], "{visited_labels:?}");
    }
}

#[test]
fn trust_outside_0_1_and_beside_fedavg_is_refused_naming_the_input() {
    let mut privates = [FusionInput::new("a.st", honest(1)), FusionInput::new("b.st", honest(2))];
    for (trust, needle) in [
        (1.5, "b.st: trust must be finite and in [0, 1], got 1.5"),
        (-0.1, "b.st: trust must be finite and in [0, 1], got -0.1"),
        (f64::NAN, "b.st: trust must be finite and in [0, 1], got NaN"),
    ] {
        privates[1].trust = trust;
        let err = fuse(&privates, None, &small(), &mut NoObserver).unwrap_err();
        assert!(matches!(&err, lfrl_fusion::Error::Input { file, .. } if file == "b.st"), "{err}");
        assert_eq!(err.to_string(), needle);
    }
    privates[1].trust = 0.5;
    let fedavg = FusionConfig { method: Method::Fedavg, ..small() };
    let err = fuse(&privates, None, &fedavg, &mut NoObserver).unwrap_err().to_string();
    assert!(err.starts_with("b.st: trust 0.5: fedavg averages every input's parameters with equal weights"), "{err}");
    privates[1].trust = 1.0;
    fuse(&privates, None, &fedavg, &mut NoObserver).unwrap();
}

/// Reports written before trust existed read back with trust 1.
#[test]
fn input_reports_without_trust_read_as_trust_1() {
    let old = r#"{"file": "a.st", "role": "private", "arena": "env1", "seed": 1, "generation": null,
        "sha256": "00", "states": 0, "mean_entropy": 0.9, "mean_weight": 0.5, "mean_spread": null}"#;
    let report: InputReport = serde_json::from_str(old).unwrap();
    assert_eq!(report.trust, 1.0);
}
