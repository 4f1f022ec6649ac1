//! End-to-end fusions of small models: shapes, extractors, fedavg, determinism, metadata,
//! refusals.

use lfrl_fusion::{
    Error, FusionConfig, FusionInput, FusionObserver, LrSchedule, Method, NoObserver, Normalization, Sampling,
    StudentInit, fuse, fuse_with_threads, tensor_sha256,
};
use lfrl_rl::network::MlpParams;
use lfrl_rl::{FitReport, ModelFile, PrivateOrigin, Provenance, SharedOrigin};
use rand::SeedableRng;
use sha2::{Digest, Sha256};

/// A plain model `28 -> hidden -> 5` with random parameters of `seed`.
fn model(hidden: &[usize], seed: u64) -> ModelFile {
    let mut sizes = vec![28];
    sizes.extend_from_slice(hidden);
    sizes.push(5);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut params = MlpParams::new_random(&sizes, &mut rng);
    // Q-values of a few units with a positive offset, as trained models give.
    let last = params.n_layers() - 1;
    params.weights_mut(last).iter_mut().for_each(|w| *w *= 8.0);
    params.biases_mut(last).iter_mut().for_each(|b| *b = *b * 4.0 + 3.0);
    ModelFile::builder()
        .params(params)
        .arena(&format!("env{seed}"))
        .env_steps(1000 * seed)
        .seed(seed)
        .provenance(Provenance::Private(PrivateOrigin::default()))
        .reward_scale(0.01)
        .build()
}

fn input(name: &str, model: ModelFile) -> FusionInput {
    FusionInput::new(name, model)
}

/// A shared model of generation `generation`.
fn shared(generation: u32) -> FusionInput {
    let mut m = model(&[32, 32], 9);
    m.meta.arena = "fused".to_string();
    m.meta.provenance = Provenance::Shared(SharedOrigin {
        tensor_sha256: None,
        generation,
        inputs: Vec::new(),
        fusion_config: "{}".to_string(),
        fit: FitReport { r2: 0.0, mse: 0.0, action_agreement: 0.0, mean_regret: 0.0 },
    });
    input("dir/shared-kG.st", m)
}

fn small() -> FusionConfig {
    FusionConfig { samples: 2000, max_epochs: 40, patience: 0, seed: 5, ..FusionConfig::default() }
}

fn metadata(model: &ModelFile, key: &str) -> serde_json::Value {
    let entries = model.meta.provenance.entries();
    serde_json::from_str(&entries[key]).unwrap_or_else(|e| panic!("{key} is not JSON: {e}"))
}

#[test]
fn models_of_different_hidden_sizes_fuse_and_the_network_fits_the_labels() {
    let privates =
        [input("c.st", model(&[64, 64], 3)), input("a.st", model(&[16], 1)), input("b.st", model(&[32, 16], 2))];
    let config = FusionConfig { max_epochs: 300, init: StudentInit::Teacher, ..small() };
    let outcome = fuse(&privates, None, &config, &mut NoObserver).unwrap();
    let report = &outcome.report;
    assert_eq!(outcome.model.params.sizes(), [28, 64, 64, 5], "hidden sizes of the first private by default");
    let heaviest = report.inputs.iter().max_by(|a, b| a.mean_weight.total_cmp(&b.mean_weight)).unwrap();
    assert_eq!(heaviest.file, "c.st");
    assert_eq!(report.init, "c.st", "training starts from the heaviest input of the same sizes");
    assert!(outcome.model.extractor.is_none());
    assert!(report.fit.r2 > 0.9, "held-out R^2 {}", report.fit.r2);
    assert!(report.fit.action_agreement > 0.9, "agreement {}", report.fit.action_agreement);
    assert_eq!(report.held_out, 200);
    let weights: f64 = report.inputs.iter().map(|i| i.mean_weight).sum();
    assert!((weights - 1.0).abs() < 1e-9, "mean weights sum to 1: {weights}");
    assert!(report.inputs.iter().all(|i| (0.0..=1.0).contains(&i.mean_entropy) && i.mean_spread.is_none()));
    // The recorded fit is the reported one, and the file round-trips.
    let fit = metadata(&outcome.model, "fusion_fit");
    assert!((fit["r2"].as_f64().unwrap() - report.fit.r2).abs() < 1e-12, "{fit}");
    let bytes = outcome.model.to_bytes().unwrap();
    assert_eq!(ModelFile::from_bytes(&bytes).unwrap(), outcome.model);
    // Other hidden sizes on request.
    let wide =
        fuse(&privates, None, &FusionConfig { hidden: Some(vec![24, 12]), max_epochs: 2, ..small() }, &mut NoObserver)
            .unwrap();
    assert_eq!(wide.model.params.sizes(), [28, 24, 12, 5]);
    assert_eq!(wide.model.meta.hidden, [24, 12]);
}

#[test]
fn every_method_and_sampling_fuses() {
    let privates = [input("a.st", model(&[16], 1)), input("b.st", model(&[16], 2))];
    for method in [Method::Entropy, Method::Uniform, Method::Variance, Method::StdDev, Method::Fedavg] {
        for sampling in [Sampling::Uniform, Sampling::Scenes] {
            let config = FusionConfig { method, sampling, samples: 500, max_epochs: 3, ..small() };
            let report = fuse(&privates, None, &config, &mut NoObserver).unwrap().report;
            assert!(report.fit.mse.is_finite() && report.fit.r2.is_finite(), "{method:?} {sampling:?}");
            if matches!(method, Method::Uniform | Method::Fedavg) {
                assert!(report.inputs.iter().all(|i| i.mean_weight == 0.5), "{method:?}");
            }
        }
    }
    let soft = FusionConfig { normalization: Normalization::Softmax { temperature: 0.5 }, max_epochs: 2, ..small() };
    let report = fuse(&privates, None, &soft, &mut NoObserver).unwrap().report;
    assert!(report.inputs.iter().all(|i| i.mean_entropy < 1.0));
}

#[test]
fn the_sharper_model_weighs_more() {
    // b is a with a 20-unit preference for action 0: lower entropy, larger weight, under every
    // method and normalization.
    let a = model(&[16], 1);
    let mut b = a.clone();
    b.params.biases_mut(1)[0] += 20.0;
    let privates = [input("a.st", a), input("b.st", b)];
    for (method, normalization) in [
        (Method::Entropy, Normalization::MinShift),
        (Method::Entropy, Normalization::Shift),
        (Method::Variance, Normalization::MinShift),
        (Method::StdDev, Normalization::MinShift),
    ] {
        let config = FusionConfig { method, normalization, max_epochs: 1, ..small() };
        let inputs = fuse(&privates, None, &config, &mut NoObserver).unwrap().report.inputs;
        assert!(inputs[1].mean_weight > 0.7, "{method:?} {normalization:?}: {inputs:?}");
    }
    // Under shift, a vector's offset matters too: b's outputs spread 10x wider than a's.
    let a = model(&[16], 1);
    let mut b = model(&[16], 2);
    b.params.weights_mut(1).iter_mut().for_each(|w| *w *= 10.0);
    let privates = [input("a.st", a), input("b.st", b)];
    let config = FusionConfig { normalization: Normalization::Shift, max_epochs: 1, ..small() };
    let inputs = fuse(&privates, None, &config, &mut NoObserver).unwrap().report.inputs;
    assert!(inputs[1].mean_weight > 0.7, "{inputs:?}");
}

#[test]
fn fedavg_is_the_elementwise_mean() {
    let models = [model(&[16, 8], 1), model(&[16, 8], 2), model(&[16, 8], 3)];
    let privates: Vec<FusionInput> =
        models[..2].iter().enumerate().map(|(i, m)| input(&format!("{i}.st"), m.clone())).collect();
    let mut s = models[2].clone();
    s.meta.provenance = shared(1).model.meta.provenance;
    let shared = input("shared.st", s);
    let config = FusionConfig { method: Method::Fedavg, ..small() };
    let outcome = fuse(&privates, Some(&shared), &config, &mut NoObserver).unwrap();
    let p = &outcome.model.params;
    for l in 0..p.n_layers() {
        for (i, &w) in p.weights(l).iter().enumerate() {
            let mean = (models.iter().map(|m| f64::from(m.params.weights(l)[i])).sum::<f64>() / 3.0) as f32;
            assert_eq!(w, mean);
        }
        for (i, &b) in p.biases(l).iter().enumerate() {
            let mean = (models.iter().map(|m| f64::from(m.params.biases(l)[i])).sum::<f64>() / 3.0) as f32;
            assert_eq!(b, mean);
        }
    }
    let report = &outcome.report;
    assert_eq!((report.epochs, report.generation), (0, 2));
    assert!(report.inputs.iter().all(|i| (i.mean_weight - 1.0 / 3.0).abs() < 1e-12));
    assert!(report.fit.mse.is_finite() && report.fit.mse > 0.0, "fit against uniform-weight labels");
}

#[test]
fn fedavg_refuses_other_shapes_and_extractors_naming_them() {
    let privates = [input("a.st", model(&[16, 8], 1)), input("b.st", model(&[32], 2))];
    let config = FusionConfig { method: Method::Fedavg, ..small() };
    let err = fuse(&privates, None, &config, &mut NoObserver).unwrap_err().to_string();
    assert_eq!(
        err,
        "fedavg averages parameters of identical networks only: b.st has layers [28, 32, 5], a.st has [28, 16, 8, 5]"
    );
    let privates = [input("a.st", model(&[16], 1)), input("fx.st", with_extractor(2))];
    let err = fuse(&privates, None, &config, &mut NoObserver).unwrap_err().to_string();
    assert!(err.contains("fx.st embeds a feature extractor"), "{err}");
    let privates = [input("a.st", model(&[16], 1)), input("b.st", model(&[16], 2))];
    let hidden = FusionConfig { hidden: Some(vec![8]), ..config };
    let err = fuse(&privates, None, &hidden, &mut NoObserver).unwrap_err().to_string();
    assert!(err.contains("keeps the inputs' hidden sizes [16]"), "{err}");
}

/// A model trained with a frozen feature extractor: `[28 + 5] -> 16 -> 5` on top of
/// `28 -> 8 -> 5`.
fn with_extractor(seed: u64) -> ModelFile {
    let mut m = model(&[16], seed);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed + 100);
    m.params = MlpParams::new_random(&[33, 16, 5], &mut rng);
    // Q-values of a few units with a clear preference for action 0: it outweighs plain models.
    m.params.weights_mut(1).iter_mut().for_each(|w| *w *= 8.0);
    m.params.biases_mut(1)[0] += 10.0;
    m.extractor = Some(MlpParams::new_random(&[28, 8, 5], &mut rng));
    ModelFile::from_bytes(&m.to_bytes().unwrap()).expect("a valid extractor model")
}

#[test]
fn a_model_with_a_feature_extractor_fuses_into_a_plain_model() {
    let fx = with_extractor(4);
    let privates = [input("fx.st", fx.clone()), input("b.st", model(&[16], 2))];
    // The MSE alone: the labels' fit measures that the extractor model was scored right.
    let config = FusionConfig { max_epochs: 400, kl_weight: 0.0, init: StudentInit::Teacher, ..small() };
    let outcome = fuse(&privates, None, &config, &mut NoObserver).unwrap();
    assert!(outcome.model.extractor.is_none());
    assert_eq!(outcome.model.params.sizes(), [28, 16, 5], "the extractor model's hidden sizes, 28 inputs");
    assert!(outcome.report.inputs[0].mean_weight > outcome.report.inputs[1].mean_weight);
    assert_eq!(outcome.report.init, "random", "the heaviest input has an extractor: no teacher start");
    assert!(outcome.report.fit.r2 > 0.6, "{:?}", outcome.report.fit);
    // Its hash covers the extractor too.
    let mut plain = fx.clone();
    plain.extractor.as_mut().unwrap().biases_mut(0)[0] += 1.0;
    assert_ne!(tensor_sha256(&fx), tensor_sha256(&plain));
}

#[test]
fn same_seed_same_bytes_whatever_the_thread_count() {
    let privates = [input("a.st", model(&[16], 1)), input("b.st", model(&[24], 2))];
    let shared = shared(1);
    for sampling in [Sampling::Uniform, Sampling::Scenes] {
        let run = |threads: usize, seed: u64| {
            let config = FusionConfig { seed, sampling, samples: 1000, max_epochs: 5, ..small() };
            fuse_with_threads(&privates, Some(&shared), &config, threads, &mut NoObserver)
                .unwrap()
                .model
                .to_bytes()
                .unwrap()
        };
        let one = run(1, 3);
        assert_eq!(one, run(2, 3), "{sampling:?}: 1 vs 2 threads");
        assert_eq!(one, run(0, 3), "{sampling:?}: 1 thread vs all cores");
        assert_ne!(one, run(1, 4), "{sampling:?}: another seed");
    }
}

#[test]
fn other_observation_specs_are_refused_naming_both_files() {
    let mut other = model(&[16], 2);
    other.meta.obs.range_max = 5.0;
    let privates = [input("a.st", model(&[16], 1)), input("far.st", other)];
    let err = fuse(&privates, None, &small(), &mut NoObserver).unwrap_err();
    assert!(matches!(err, Error::Incompatible { .. }));
    let err = err.to_string();
    assert!(err.starts_with("cannot fuse far.st with a.st: far.st has 28 inputs"), "{err}");
    assert!(err.contains("laser range 5 m") && err.contains("laser range 3.5 m"), "{err}");

    let mut fewer = model(&[16], 3);
    fewer.meta.actions.angular_velocities.pop();
    fewer.params = MlpParams::new_random(&[28, 16, 4], &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
    let s = input("s.st", fewer);
    let privates = [input("a.st", model(&[16], 1))];
    let err = fuse(&privates, Some(&s), &small(), &mut NoObserver).unwrap_err().to_string();
    assert!(err.contains("s.st has 28 inputs") && err.contains("4 actions") && err.contains("5 actions"), "{err}");

    let mut units = model(&[16], 2);
    units.meta.reward_scale = Some(1.0);
    let privates = [input("a.st", model(&[16], 1)), input("u.st", units)];
    let err = fuse(&privates, None, &small(), &mut NoObserver).unwrap_err().to_string();
    assert!(err.contains("u.st has reward_scale = 1, a.st has reward_scale = 0.01"), "{err}");
}

/// Regression: fusion compared `reward_scale` entries as text, so a model whose file says
/// `1e-2` (another tool's spelling of 0.01) was refused beside one that says `0.01`.
#[test]
fn reward_scales_are_compared_as_numbers_not_as_text() {
    let bytes = model(&[16], 2).to_bytes().unwrap();
    let (from, to) = (b"\"reward_scale\":\"0.01\"", b"\"reward_scale\":\"1e-2\"");
    let at = bytes.windows(from.len()).position(|w| w == from).expect("the reward_scale entry");
    let mut spelled = bytes.clone();
    spelled[at..at + from.len()].copy_from_slice(to);
    let other = ModelFile::from_bytes(&spelled).unwrap();
    assert_eq!(other.meta.reward_scale, Some(0.01));
    let privates = [input("a.st", model(&[16], 1)), input("b.st", other)];
    let fused = fuse(&privates, None, &small(), &mut NoObserver).unwrap();
    assert_eq!(fused.model.meta.reward_scale, Some(0.01));
}

#[test]
fn generation_counts_up_from_the_shared_model() {
    let privates = [input("a.st", model(&[16], 1))];
    let config = FusionConfig { max_epochs: 1, ..small() };
    let generation = |shared: Option<&FusionInput>| {
        let outcome = fuse(&privates, shared, &config, &mut NoObserver).unwrap();
        assert_eq!(outcome.model.meta.provenance.generation(), Some(outcome.report.generation));
        outcome.report.generation
    };
    assert_eq!(generation(None), 1);
    assert_eq!(generation(Some(&shared(1))), 2);
    assert_eq!(generation(Some(&shared(7))), 8);
    let outcome = fuse(&privates, Some(&shared(3)), &config, &mut NoObserver).unwrap();
    assert_eq!(outcome.model.params.sizes(), [28, 32, 32, 5], "hidden sizes of the shared model by default");
}

/// A shared model of generation 0 (built in memory: a file saying so does not load) or of the
/// largest generation is refused. Files with a missing or malformed `generation` entry are
/// refused on load (lfrl-rl's provenance tests).
#[test]
fn shared_models_without_a_proper_generation_are_refused() {
    let privates = [input("a.st", model(&[16], 1))];
    let config = FusionConfig { max_epochs: 1, ..small() };
    let error = |shared: &FusionInput| fuse(&privates, Some(shared), &config, &mut NoObserver).unwrap_err().to_string();
    let err = error(&shared(0));
    assert_eq!(err, "dir/shared-kG.st: metadata entry generation is 0; fused models start at generation 1");
    let err = error(&shared(u32::MAX));
    assert_eq!(err, "dir/shared-kG.st: generation is already the largest number");
    // A private model given as the shared one has no generation: the new model is generation 1.
    let outcome = fuse(&privates, Some(&input("b.st", model(&[16], 2))), &config, &mut NoObserver).unwrap();
    assert_eq!(outcome.report.generation, 1);
}

#[test]
fn metadata_records_the_inputs_config_and_fit() {
    let privates = [input("runs/x/a.st", model(&[16], 1)), input("b.st", model(&[16], 2))];
    let s = shared(2);
    let config = FusionConfig { max_epochs: 2, ..small() };
    let outcome = fuse_with_threads(&privates, Some(&s), &config, 2, &mut NoObserver).unwrap();
    let m = &outcome.model;
    assert_eq!(m.meta.provenance.kind(), Some("shared"));
    assert_eq!(m.meta.provenance.generation(), Some(3));
    assert_eq!(m.meta.reward_scale, Some(0.01));
    assert_eq!(m.meta.recorded_entries()["reward_scale"], "0.01", "the entry's text is the inputs'");
    assert_eq!(m.meta.arena, "fused");
    assert_eq!(m.meta.seed, 5);
    assert_eq!(m.meta.env_steps, 1000 + 2000 + 9000);
    assert_eq!(m.meta.obs, privates[0].model.meta.obs);
    let from = metadata(m, "fused_from");
    let from = from.as_array().unwrap();
    assert_eq!(from.len(), 3);
    assert_eq!(from[0]["file"], "a.st", "the file name, not the folder");
    assert_eq!(from[0]["role"], "private");
    assert_eq!(from[0]["arena"], "env1");
    assert_eq!(from[2]["role"], "shared");
    assert_eq!(from[2]["generation"], 2);
    assert!(from[0].get("generation").is_none());
    for (entry, input) in from.iter().zip(privates.iter().chain([&s])) {
        // The hash is the SHA-256 of the file's tensor data section.
        let bytes = input.model.to_bytes().unwrap();
        let header = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let digest: String = Sha256::digest(&bytes[8 + header..]).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(entry["sha256"], digest);
        assert_eq!(entry["sha256"], tensor_sha256(&input.model));
    }
    let recorded = metadata(m, "fusion_config");
    assert!(recorded.get("threads").is_none(), "threads do not change the result");
    assert_eq!(recorded["hidden"], serde_json::json!([32, 32]));
    assert_eq!(recorded["samples"], 2000);
    assert_eq!(recorded["validation_fraction"], serde_json::json!(0.1), "f32 values as written");
    // Every field is recorded.
    let all = serde_json::to_value(FusionConfig::default()).unwrap();
    let mut want: Vec<&String> = all.as_object().unwrap().keys().collect();
    let mut got: Vec<&String> = recorded.as_object().unwrap().keys().collect();
    want.sort();
    got.sort();
    assert_eq!(got, want);
    let back: FusionConfig = serde_json::from_value(recorded.clone()).unwrap();
    assert_eq!(back.method, Method::Entropy);
    let report = &outcome.report;
    assert_eq!(report.inputs[2].role, "shared");
    assert_eq!(report.inputs[2].generation, Some(2));
    assert_eq!(report.inputs[0].sha256, tensor_sha256(&privates[0].model));
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let one = [input("a.st", model(&[16], 1))];
    assert!(matches!(fuse(&[], None, &small(), &mut NoObserver), Err(Error::NoPrivates)));
    for config in [
        FusionConfig { samples: 9, ..small() },
        FusionConfig { samples: 0, ..small() },
        FusionConfig { validation_fraction: 0.0, ..small() },
        FusionConfig { validation_fraction: -0.5, ..small() },
        FusionConfig { max_epochs: 0, ..small() },
        FusionConfig { learning_rate: f32::INFINITY, ..small() },
    ] {
        let err = fuse(&one, None, &config, &mut NoObserver).unwrap_err();
        assert!(matches!(err, Error::InvalidConfig { .. }), "{err}");
    }
    // The smallest fusion works.
    let tiny = FusionConfig { samples: 10, max_epochs: 2, ..small() };
    assert_eq!(fuse(&one, None, &tiny, &mut NoObserver).unwrap().report.held_out, 1);
    // A model with a NaN parameter is named; so is one whose finite parameters overflow.
    let mut broken = model(&[16], 2);
    broken.params.biases_mut(1)[3] = f32::NAN;
    let err = fuse(&[input("a.st", model(&[16], 1)), input("nan.st", broken)], None, &small(), &mut NoObserver)
        .unwrap_err()
        .to_string();
    assert!(err.starts_with("nan.st: layers.2.bias holds a non-finite value (NaN) at index 3"), "{err}");
    let mut huge = model(&[16], 2);
    huge.params.weights_mut(0).fill(3e38);
    let err = fuse(&[input("a.st", model(&[16], 1)), input("huge.st", huge)], None, &small(), &mut NoObserver)
        .unwrap_err()
        .to_string();
    assert!(err.starts_with("huge.st: gives non-finite Q-values"), "{err}");
    // A hand-built model whose parameters do not fit its metadata is named.
    let mut lying = model(&[16], 2);
    lying.meta.hidden = vec![17];
    let err = fuse(&[input("lie.st", lying)], None, &small(), &mut NoObserver).unwrap_err().to_string();
    assert!(err.starts_with("lie.st: parameters have layer sizes [28, 16, 5], metadata implies [28, 17, 5]"), "{err}");
    // An unknown layout is named.
    let mut odd = model(&[16], 1);
    odd.meta.obs.layout = "something,else".to_string();
    let err = fuse(&[input("odd.st", odd)], None, &small(), &mut NoObserver).unwrap_err().to_string();
    assert!(err.starts_with("cannot generate samples: the inputs are \"something,else\""), "{err}");
}

#[derive(Default)]
struct Recorder {
    stages: Vec<(String, u64)>,
    last_progress: u64,
    epochs: Vec<(usize, f64, f64)>,
}

impl FusionObserver for Recorder {
    fn on_stage(&mut self, stage: &str, total: u64) {
        self.stages.push((stage.to_string(), total));
    }
    fn on_progress(&mut self, done: u64) {
        self.last_progress = done;
    }
    fn on_epoch(&mut self, epoch: usize, train_mse: f64, val_mse: f64) {
        self.epochs.push((epoch, train_mse, val_mse));
    }
}

#[test]
fn the_observer_sees_every_stage_and_epoch() {
    let privates = [input("a.st", model(&[16], 1))];
    let mut recorder = Recorder::default();
    // From random parameters (the default; from the teacher, a lone private's labels fit from
    // the start).
    let config = FusionConfig { max_epochs: 6, init: StudentInit::Random, ..small() };
    let outcome = fuse(&privates, None, &config, &mut recorder).unwrap();
    let stages: Vec<&str> = recorder.stages.iter().map(|(s, _)| s.as_str()).collect();
    assert_eq!(stages, ["sampling", "scoring", "labelling", "distilling"]);
    assert_eq!(recorder.stages[0].1, 2000);
    assert_eq!(recorder.stages[3].1, 6);
    assert_eq!(recorder.last_progress, 6);
    assert_eq!(recorder.epochs.len(), 6);
    assert!(recorder.epochs.iter().all(|&(_, t, v)| t.is_finite() && v.is_finite()));
    let best = recorder.epochs.iter().map(|e| e.2).fold(f64::INFINITY, f64::min);
    assert_eq!(outcome.report.fit.mse, best, "the best epoch's parameters are kept");
    assert!(recorder.epochs.last().unwrap().2 < recorder.epochs[0].2, "the held-out MSE falls");
}

#[test]
fn early_stopping_keeps_the_best_epoch() {
    // A single private distilled into itself converges; with patience 2 the run stops before
    // max_epochs once the held-out MSE stops falling, and reports the best epoch.
    let privates = [input("a.st", model(&[8], 1))];
    let config = FusionConfig { samples: 300, max_epochs: 500, patience: 2, learning_rate: 0.05, ..small() };
    let report = fuse(&privates, None, &config, &mut NoObserver).unwrap().report;
    assert!(report.epochs < 500, "stopped early after {} epochs", report.epochs);
    assert!(report.best_epoch <= report.epochs && report.epochs - report.best_epoch == 2, "{report:?}");
}

/// `model(hidden, seed)` with `n` states: scans of a 3.7 m room drawn with `seed`.
fn with_states(hidden: &[usize], seed: u64, n: usize) -> ModelFile {
    let mut m = model(hidden, seed);
    m.states = lfrl_fusion::generate_samples(&m.meta.obs, Sampling::Scenes, n, 5.0, seed).unwrap();
    m
}

fn visited() -> FusionConfig {
    FusionConfig { sampling: Sampling::Visited, ..small() }
}

#[test]
fn visited_sampling_labels_the_inputs_states_and_carries_a_capped_reservoir() {
    let privates = [input("a.st", with_states(&[16], 1, 300)), input("b.st", model(&[16], 2))];
    // b.st has no states: the union is a.st's.
    let outcome = fuse(&privates, None, &visited(), &mut NoObserver).unwrap();
    let report = &outcome.report;
    assert_eq!((report.samples, report.visited_samples, report.states_kept), (300, 300, 300));
    assert_eq!((report.inputs[0].states, report.inputs[1].states), (300, 0));
    let mut carried: Vec<&[f32]> = outcome.model.state_rows().collect();
    let mut given: Vec<&[f32]> = privates[0].model.state_rows().collect();
    carried.sort_by(|a, b| a.partial_cmp(b).unwrap());
    given.sort_by(|a, b| a.partial_cmp(b).unwrap());
    assert_eq!(carried, given, "every state carried while under the cap");
    let config = metadata(&outcome.model, "fusion_config");
    assert_eq!((config["sampling"].as_str(), config["max_states"].as_u64()), (Some("visited"), Some(20_000)));
    assert_eq!(config["samples"], 300, "the samples the fusion took");

    // Capped: the reservoir of a 2-input fusion is at most max_states, and seeded.
    let privates = [input("a.st", with_states(&[16], 1, 300)), input("c.st", with_states(&[16], 3, 200))];
    let capped = FusionConfig { max_states: Some(120), ..visited() };
    let one = fuse(&privates, None, &capped, &mut NoObserver).unwrap();
    assert_eq!((one.report.samples, one.model.n_states()), (500, 120));
    let two = fuse(&privates, None, &capped, &mut NoObserver).unwrap();
    assert_eq!(one.model.to_bytes().unwrap(), two.model.to_bytes().unwrap(), "same seed, same bytes");
    let other = fuse(&privates, None, &FusionConfig { seed: 6, ..capped.clone() }, &mut NoObserver).unwrap();
    assert_ne!(one.model.states, other.model.states, "another seed, another reservoir");
    let union: Vec<&[f32]> = privates.iter().flat_map(|p| p.model.state_rows()).collect();
    assert!(one.model.state_rows().all(|row| union.contains(&row)), "only the inputs' states");

    // Fewer samples than states: K of them.
    let few = fuse(&privates, None, &FusionConfig { samples: 100, ..visited() }, &mut NoObserver).unwrap();
    assert_eq!((few.report.samples, few.model.n_states()), (100, 100));

    // The shared model's reservoir is an input's states in the next fusion: env1's states
    // still shape the 2G.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("shared-1G.st");
    one.model.save(&path).unwrap();
    let loaded = ModelFile::load(&path).unwrap();
    assert_eq!(loaded.states, one.model.states, "the reservoir survives save and load (and its hash check)");
    let next =
        fuse(&[input("d.st", model(&[16], 4))], Some(&input("shared-1G.st", loaded)), &visited(), &mut NoObserver)
            .unwrap();
    assert_eq!((next.report.generation, next.report.samples, next.model.n_states()), (2, 120, 120));
}

#[test]
fn mixed_sampling_adds_uniform_samples_in_the_chosen_share() {
    let privates = [input("a.st", with_states(&[16], 1, 300))];
    let config = FusionConfig { sampling: Sampling::Mixed, visited_fraction: Some(0.25), ..small() };
    let outcome = fuse(&privates, None, &config, &mut NoObserver).unwrap();
    // 0.25 of 2000 would be 500 visited; 300 are there, so 900 uniform keep the share.
    assert_eq!((outcome.report.visited_samples, outcome.report.samples), (300, 1200));
    assert_eq!(outcome.model.n_states(), 300, "the reservoir holds visited states only");
    assert_eq!(metadata(&outcome.model, "fusion_config")["visited_fraction"], 0.25);
}

#[test]
fn visited_sampling_without_states_is_a_clear_error() {
    let privates = [input("a.st", model(&[16], 1)), input("b.st", model(&[16], 2))];
    for sampling in [Sampling::Visited, Sampling::Mixed] {
        let config = FusionConfig { sampling, ..small() };
        let err = fuse(&privates, None, &config, &mut NoObserver).unwrap_err();
        assert!(matches!(err, Error::States(_)), "{err:?}");
        let text = err.to_string();
        assert!(text.contains("none of a.st, b.st has any") && text.contains("--keep-states"), "{text}");
    }
    // Uniform fusion of inputs with states carries none, and its fusion_config is as before.
    let privates = [input("a.st", with_states(&[16], 1, 50))];
    let outcome = fuse(&privates, None, &small(), &mut NoObserver).unwrap();
    assert!(outcome.model.states.is_empty());
    let config = metadata(&outcome.model, "fusion_config");
    assert!(config.get("max_states").is_none() && config.get("visited_fraction").is_none(), "{config}");
}

/// The data-parallel step: shards split every batch independently of the threads, so 1, 2 and
/// 8 threads give the same bytes; its model is the one-shard model's up to rounding.
#[test]
fn sharded_distillation_gives_the_same_bytes_for_any_thread_count() {
    let privates = [input("a.st", model(&[16], 1)), input("b.st", model(&[24], 2))];
    let shared = shared(1);
    let config = FusionConfig {
        samples: 1500,
        max_epochs: 6,
        batch_size: 100,
        gradient_shards: 4,
        warmup_epochs: 1,
        lr_schedule: LrSchedule::Cosine,
        ..small()
    };
    let run = |threads: usize, config: &FusionConfig| {
        fuse_with_threads(&privates, Some(&shared), config, threads, &mut NoObserver).unwrap()
    };
    let one = run(1, &config);
    let bytes = one.model.to_bytes().unwrap();
    for threads in [2, 8, 0] {
        assert_eq!(bytes, run(threads, &config).model.to_bytes().unwrap(), "1 vs {threads} threads");
    }
    let whole = run(2, &FusionConfig { gradient_shards: 1, ..config.clone() });
    assert_ne!(tensor_sha256(&whole.model), tensor_sha256(&one.model), "the shards sum in another order");
    let (a, b) = (one.report.fit.mse, whole.report.fit.mse);
    assert!((a - b).abs() <= 1e-3 * b, "the same training up to rounding: held-out MSE {a} vs {b}");
    let recorded = metadata(&one.model, "fusion_config");
    assert_eq!(recorded["gradient_shards"], 4);
    assert_eq!(recorded["warmup_epochs"], 1);
}

/// Every schedule option changes the model and is recorded; the defaults write the JSON they
/// wrote before the options existed.
#[test]
fn schedule_options_change_the_model_and_are_recorded() {
    let privates = [input("a.st", model(&[16], 1))];
    let base = FusionConfig { max_epochs: 8, ..small() };
    let run = |config: &FusionConfig| fuse(&privates, None, config, &mut NoObserver).unwrap();
    let plain = run(&base);
    let recorded = metadata(&plain.model, "fusion_config");
    for field in ["warmup_epochs", "min_improvement", "plateau_factor", "plateau_patience", "gradient_shards"] {
        assert!(recorded.get(field).is_none(), "{field} is left out at its default: {recorded}");
    }
    let options = [
        FusionConfig { warmup_epochs: 3, ..base.clone() },
        // Every epoch but the first a plateau: no fall of 90%.
        FusionConfig {
            lr_schedule: LrSchedule::Plateau,
            plateau_patience: 1,
            plateau_factor: 0.1,
            min_improvement: 0.9,
            ..base.clone()
        },
    ];
    for config in options {
        let outcome = run(&config);
        assert_ne!(tensor_sha256(&outcome.model), tensor_sha256(&plain.model), "{config:?}");
        let recorded: FusionConfig = serde_json::from_value(metadata(&outcome.model, "fusion_config")).unwrap();
        assert_eq!((recorded.warmup_epochs, recorded.lr_schedule), (config.warmup_epochs, config.lr_schedule));
        assert_eq!(
            (recorded.plateau_patience, recorded.plateau_factor),
            (config.plateau_patience, config.plateau_factor)
        );
    }
}

/// With `min_improvement` only a large enough fall of the held-out MSE resets the patience:
/// the run stops `patience` epochs after the last one, keeping the best epoch's parameters.
#[test]
fn min_improvement_ends_the_run_sooner() {
    let privates = [input("a.st", model(&[8], 1))];
    let config = FusionConfig { samples: 600, max_epochs: 60, patience: 3, learning_rate: 0.01, ..small() };
    let any = fuse(&privates, None, &config, &mut NoObserver).unwrap().report;
    let strict = FusionConfig { min_improvement: 0.2, ..config };
    let mut recorder = Recorder::default();
    let report = fuse(&privates, None, &strict, &mut recorder).unwrap().report;
    // The rule, replayed on the held-out MSEs the observer saw.
    let (mut reference, mut last, mut stop) = (f64::INFINITY, 0, 0);
    for &(epoch, _, val) in &recorder.epochs {
        if val < reference * 0.8 {
            (reference, last) = (val, epoch);
        }
        if epoch - last >= 3 {
            stop = epoch;
            break;
        }
    }
    assert_eq!(report.epochs, stop, "{:?}", recorder.epochs);
    assert!(any.epochs > report.epochs, "{} epochs without min_improvement, {} with", any.epochs, report.epochs);
    let best = recorder.epochs.iter().min_by(|a, b| a.2.total_cmp(&b.2)).unwrap().0;
    assert_eq!(report.best_epoch, best, "the best epoch is kept on any decrease");
}

#[test]
fn first_teacher_starts_a_first_generation_from_its_teacher_and_later_ones_at_random() {
    let privates = [input("a.st", model(&[64, 64], 1))];
    let config = FusionConfig { max_epochs: 3, init: StudentInit::FirstTeacher, ..small() };
    let first = fuse(&privates, None, &config, &mut NoObserver).unwrap();
    assert_eq!(first.report.init, "a.st", "a 1G starts from its private");
    assert!(first.report.fit.action_agreement > 0.99, "one private distilled from itself stays itself");
    let shared = input("shared-1G.st", first.model);
    let second = fuse(&[input("b.st", model(&[64, 64], 2))], Some(&shared), &config, &mut NoObserver).unwrap();
    assert_eq!(second.report.init, "random", "a generation with a shared input starts at random");
    let teacher = FusionConfig { init: StudentInit::Teacher, ..config };
    let second = fuse(&[input("b.st", model(&[64, 64], 2))], Some(&shared), &teacher, &mut NoObserver).unwrap();
    assert_ne!(second.report.init, "random", "teacher starts every generation from its heaviest input");
}

#[test]
fn lineage_starts_a_first_generation_from_its_teacher_and_later_ones_from_the_shared_model() {
    let config = FusionConfig { max_epochs: 3, init: StudentInit::Lineage, ..small() };
    let first = fuse(&[input("a.st", model(&[64, 64], 1))], None, &config, &mut NoObserver).unwrap();
    assert_eq!(first.report.init, "a.st", "a 1G starts from its private");
    let shared = input("shared-1G.st", first.model);
    let second = fuse(&[input("b.st", model(&[64, 64], 2))], Some(&shared), &config, &mut NoObserver).unwrap();
    assert_eq!(second.report.init, "shared-1G.st", "a later generation continues the shared model");
    // A shared model of other layer sizes cannot be continued: random.
    let other =
        input("shared-64.st", fuse(&[input("c.st", model(&[64], 3))], None, &config, &mut NoObserver).unwrap().model);
    let third = fuse(
        &[input("b.st", model(&[64, 64], 2))],
        Some(&other),
        &FusionConfig { hidden: Some(vec![64, 64]), ..config },
        &mut NoObserver,
    )
    .unwrap();
    assert_eq!(third.report.init, "random");
}
