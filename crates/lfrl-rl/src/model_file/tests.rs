use std::collections::BTreeMap;

use rand::SeedableRng;
use safetensors::{Dtype, SafeTensors};

use super::*;
use crate::provenance::Provenance;

fn obs_spec(n_inputs: usize) -> ObsSpec {
    ObsSpec {
        n_inputs,
        beams: 24,
        range_max: 3.5,
        layout: "ranges[24],heading,goal_distance,min_range,min_range_index".to_string(),
        input_scale: vec![1.0 / 3.5; n_inputs],
        history: 1,
    }
}

fn action_spec() -> ActionSpec {
    ActionSpec { linear_velocity: 0.15, angular_velocities: vec![1.5, 0.75, 0.0, -0.75, -1.5] }
}

fn model(n_inputs: usize, hidden: &[usize]) -> ModelFile {
    let provenance = Provenance::Shared(crate::SharedOrigin {
        generation: 2,
        tensor_sha256: None,
        inputs: vec![crate::FusedInput {
            file: "env1.st".to_string(),
            role: crate::InputRole::Private,
            arena: "env1".to_string(),
            seed: 3,
            generation: None,
            sha256: "0f".repeat(32),
        }],
        fusion_config: r#"{"samples":50000}"#.to_string(),
        fit: crate::FitReport { r2: 0.875, mse: 0.5, action_agreement: 0.9, mean_regret: 0.01 },
    });
    ModelFile::builder()
        .obs(obs_spec(n_inputs))
        .actions(action_spec())
        .hidden(hidden)
        .init_seed(11)
        .seed(u64::MAX)
        .env_steps(123_456)
        .provenance(provenance)
        .meta(|meta| meta.episodes = Some(17))
        .build()
}

/// A safetensors file with the given tensors (all F32) and metadata.
fn raw_file(tensors: &[(&str, Vec<usize>)], metadata: Option<BTreeMap<String, String>>) -> Vec<u8> {
    let buffers: Vec<Vec<u8>> = tensors.iter().map(|(_, s)| vec![0u8; 4 * s.iter().product::<usize>()]).collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
        .iter()
        .zip(&buffers)
        .map(|((name, shape), data)| {
            (name.to_string(), safetensors::tensor::TensorView::new(Dtype::F32, shape.clone(), data).unwrap())
        })
        .collect();
    safetensors::serialize(views, metadata.map(|m| m.into_iter().collect())).unwrap()
}

/// The metadata of `model` as written, for building variants.
fn metadata_of(model: &ModelFile) -> BTreeMap<String, String> {
    let bytes = model.to_bytes().unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    header.metadata().clone().unwrap().into_iter().collect()
}

fn error_of(bytes: &[u8]) -> String {
    ModelFile::from_bytes(bytes).unwrap_err().to_string()
}

#[test]
fn round_trip_is_bit_exact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.st");
    for hidden in [&[64, 64][..], &[32, 16, 8], &[]] {
        let original = model(28, hidden);
        original.save(&path).unwrap();
        let loaded = ModelFile::load(&path).unwrap();
        assert_eq!(loaded, original);
        let bits = |p: &MlpParams| p.tensors().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&loaded.params), bits(&original.params));
        assert_eq!(std::fs::read(&path).unwrap(), original.to_bytes().unwrap(), "same model, same bytes");
    }
}

/// A model with `n` states of distinct values, each an observation a robot can see (the
/// index of the min range, the last value, is the row's number).
fn with_states(n: usize) -> ModelFile {
    let mut m = model(28, &[8]);
    m.states = (0..n * 28).map(|i| if i % 28 == 27 { (i / 28) as f32 } else { i as f32 * 0.01 }).collect();
    m
}

#[test]
fn states_a_robot_cannot_see_are_refused() {
    let good = with_states(2);
    good.to_bytes().unwrap();
    for (index, value, want) in [
        (3, 3.6, "value 3 (range 3) is 3.6, outside [0, 3.5] (the laser range)"),
        (28, -0.5, "row 1 is not an observation: value 0 (range 0) is -0.5"),
        (24, -3.2, "value 24 (heading) is -3.2, outside [-pi, pi]"),
        (25, 200.0, "value 25 (goal distance) is 200.0, outside [0, 141.4"),
        (26, 3e38, "value 26 (min range) is 3e38"),
        (27, 24.0, "value 27 (index of the min range) is 24.0, outside the beams 0..=23"),
    ] {
        let mut m = good.clone();
        m.states[index] = value;
        let err = m.to_bytes().unwrap_err().to_string();
        assert!(err.contains(want), "{err}");
    }
}

#[test]
fn states_survive_save_and_load_and_networks_ignore_them() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("states.st");
    let m = with_states(3);
    m.save(&path).unwrap();
    let loaded = ModelFile::load(&path).unwrap();
    assert_eq!(loaded, m);
    assert_eq!((loaded.n_states(), loaded.state_rows().nth(2).unwrap()[0]), (3, (2 * 28) as f32 * 0.01));
    let bytes = std::fs::read(&path).unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(file.tensor("states").unwrap().shape(), [3, 28]);
    // The network's tensors are those of the model without states, and the data section
    // is theirs followed by the states.
    let plain = ModelFile { states: Vec::new(), ..m.clone() };
    let plain_bytes = plain.to_bytes().unwrap();
    let plain_file = SafeTensors::deserialize(&plain_bytes).unwrap();
    for name in plain_file.names() {
        assert_eq!(file.tensor(name).unwrap().data(), plain_file.tensor(name).unwrap().data(), "{name}");
    }
    assert_eq!(file.names().len(), plain_file.names().len() + 1);
    let data_start = |b: &[u8]| 8 + u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let (data, plain_data) = (&bytes[data_start(&bytes)..], &plain_bytes[data_start(&plain_bytes)..]);
    assert_eq!(&data[..plain_data.len()], plain_data);
    assert_eq!(data.len() - plain_data.len(), 3 * 28 * 4);
    // The hash covers the states, and a model without them hashes as before.
    let hash = |d: &[u8]| Sha256::digest(d).iter().map(|b| format!("{b:02x}")).collect::<String>();
    assert_eq!(m.tensor_sha256(), hash(data));
    assert_eq!(plain.tensor_sha256(), hash(plain_data));
}

/// The arenas of a reservoir's states round-trip as the `state_arenas` entry, only when
/// recorded, and must add up to the states.
#[test]
fn state_arenas_round_trip_and_must_count_the_states() {
    let mut m = with_states(5);
    let plain_bytes = m.to_bytes().unwrap();
    assert!(!String::from_utf8_lossy(&plain_bytes).contains("state_arenas"), "not written unless recorded");
    let runs = |pairs: &[(&str, usize)]| -> Vec<StateArena> {
        pairs.iter().map(|&(arena, states)| StateArena { arena: arena.to_string(), states }).collect()
    };
    assert_eq!(m.state_arena_runs(), runs(&[("env1", 5)]), "unrecorded: the model's own arena");
    m.meta.state_arenas = runs(&[("env1", 2), ("env3", 3)]);
    let loaded = ModelFile::from_bytes(&m.to_bytes().unwrap()).unwrap();
    assert_eq!(loaded, m);
    assert_eq!(loaded.state_arena_runs(), runs(&[("env1", 2), ("env3", 3)]));
    assert_eq!(
        loaded.meta.recorded_entries()["state_arenas"],
        r#"[{"arena":"env1","states":2},{"arena":"env3","states":3}]"#
    );
    m.meta.state_arenas = runs(&[("env1", 2), ("env3", 4)]);
    let err = m.to_bytes().unwrap_err().to_string();
    assert!(err.ends_with("state_arenas counts 6 states, the states tensor holds 5"), "{err}");
}

#[test]
fn a_tampered_states_tensor_of_a_shared_model_is_caught() {
    let mut m = with_states(2);
    let hash = m.tensor_sha256();
    if let Provenance::Shared(shared) = &mut m.meta.provenance {
        shared.tensor_sha256 = Some(hash);
    }
    let mut bytes = m.to_bytes().unwrap();
    ModelFile::from_bytes(&bytes).unwrap();
    let last = bytes.len() - 4;
    bytes[last..].copy_from_slice(&7.0f32.to_le_bytes()); // the last state value (an index)
    let err = error_of(&bytes);
    assert!(err.contains("but its metadata records") && err.contains("altered file"), "{err}");
}

/// The labels a fusion keeps with its states travel with them, in the hash, and a file whose
/// labels do not fit its states is refused.
#[test]
fn state_labels_survive_save_and_load_and_must_fit_the_states() {
    let mut m = with_states(3);
    let without = m.tensor_sha256();
    m.state_labels = (0..15).map(|i| i as f32 * 0.5).collect();
    let loaded = ModelFile::from_bytes(&m.to_bytes().unwrap()).unwrap();
    assert_eq!(loaded, m);
    assert_ne!(loaded.tensor_sha256(), without, "the labels are part of the tensor data");
    let file_bytes = m.to_bytes().unwrap();
    let file = SafeTensors::deserialize(&file_bytes).unwrap();
    assert_eq!(file.tensor("state_labels").unwrap().shape(), [3, 5]);

    let mut short = m.clone();
    short.state_labels.pop();
    let err = short.to_bytes().unwrap_err().to_string();
    assert!(
        err.ends_with("state_labels holds 14 values, not one label of 5 actions for each of the 3 states"),
        "{err}"
    );
    let mut nan = m.clone();
    nan.state_labels[4] = f32::NAN;
    assert!(nan.to_bytes().unwrap_err().to_string().contains("state_labels holds a non-finite value (NaN) at index 4"));
    let mut tensors: Vec<(&str, Vec<usize>)> = vec![
        ("layers.0.weight", vec![8, 28]),
        ("layers.0.bias", vec![8]),
        ("layers.2.weight", vec![5, 8]),
        ("layers.2.bias", vec![5]),
        ("states", vec![3, 28]),
        ("state_labels", vec![3, 4]),
    ];
    let meta = metadata_of(&model(28, &[8]));
    let err = error_of(&raw_file(&tensors, Some(meta.clone())));
    assert!(err.contains("state_labels has shape [3, 4], expected [3, 5]"), "{err}");
    tensors.remove(4); // labels without states
    let err = error_of(&raw_file(&tensors, Some(meta)));
    assert!(err.contains("state_labels has shape [3, 4], expected [0, 5]"), "{err}");
}

#[test]
fn misshapen_or_non_finite_states_are_refused() {
    let m = model(28, &[8]);
    let mut tensors: Vec<(&str, Vec<usize>)> = vec![
        ("layers.0.weight", vec![8, 28]),
        ("layers.0.bias", vec![8]),
        ("layers.2.weight", vec![5, 8]),
        ("layers.2.bias", vec![5]),
    ];
    let meta = metadata_of(&m);
    for (shape, needle) in [
        (vec![4, 27], "states has shape [4, 27], expected [N, 28] with N >= 1"),
        (vec![0, 28], "states has shape [0, 28]"),
        (vec![112], "states has shape [112]"),
    ] {
        tensors.push(("states", shape));
        let err = error_of(&raw_file(&tensors, Some(meta.clone())));
        assert!(err.contains(needle), "{err}");
        tensors.pop();
    }
    let mut nan = with_states(2);
    nan.states[30] = f32::NAN;
    assert!(nan.to_bytes().unwrap_err().to_string().ends_with("states holds a non-finite value (NaN) at index 30"));
    let mut ragged = with_states(2);
    ragged.states.pop();
    let err = ragged.to_bytes().unwrap_err().to_string();
    assert!(err.ends_with("states holds 55 values, not whole observations of 28 inputs"), "{err}");
}

#[test]
fn tensor_sha256_hashes_the_data_section_only() {
    let mut zeros = model(28, &[8]);
    for l in 0..zeros.params.n_layers() {
        zeros.params.weights_mut(l).fill(0.0);
        zeros.params.biases_mut(l).fill(0.0);
    }
    // 28*8 + 8 + 8*5 + 5 = 277 zero f32s: hashlib.sha256(b"\0" * 1108).hexdigest().
    assert_eq!(zeros.tensor_sha256(), "b61465acf0031e6a4cc34a66d568bd1735668abf591a6badb1f5f5bc20bf9919");
    let mut renamed = zeros.clone();
    renamed.meta.extra.insert("note".to_string(), "r2".to_string());
    assert_eq!(renamed.tensor_sha256(), zeros.tensor_sha256(), "metadata is not hashed");
    renamed.params.biases_mut(1)[4] = -0.0;
    assert_ne!(renamed.tensor_sha256(), zeros.tensor_sha256(), "bits are hashed");
}

#[test]
fn files_follow_the_pytorch_naming() {
    let m = model(28, &[64, 64]);
    let bytes = m.to_bytes().unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let mut names = file.names();
    names.sort_unstable();
    assert_eq!(
        names,
        ["layers.0.bias", "layers.0.weight", "layers.2.bias", "layers.2.weight", "layers.4.bias", "layers.4.weight"]
    );
    assert_eq!(file.tensor("layers.2.weight").unwrap().shape(), [64, 64]);
    assert_eq!(file.tensor("layers.4.weight").unwrap().shape(), [5, 64]);
    let meta = metadata_of(&m);
    assert_eq!(meta["format"], "lfrl-q-network");
    assert_eq!(meta["format_version"], "1");
    assert_eq!(meta["hidden"], "64,64");
    assert_eq!(meta["seed"], u64::MAX.to_string());
    assert_eq!(meta["generation"], "2");
    assert_eq!(serde_json::from_str::<ObsSpec>(&meta["obs_spec"]).unwrap(), m.meta.obs);
    let first = f32::from_le_bytes(file.tensor("layers.0.weight").unwrap().data()[..4].try_into().unwrap());
    assert_eq!(first, m.params.weights(0)[0], "[out, in] row-major, little-endian");
}

#[test]
fn save_leaves_no_temporary_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.st");
    model(28, &[8]).save(&path).unwrap();
    model(28, &[8]).save(&path).unwrap(); // over an existing file
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, ["m.st"]);
}

#[test]
fn save_into_a_missing_folder_fails_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let err = model(28, &[8]).save(&dir.path().join("nope/m.st")).unwrap_err().to_string();
    assert!(err.contains("nope/m.st"), "{err}");
}

#[test]
fn truncated_and_random_bytes_are_refused() {
    let bytes = model(28, &[16]).to_bytes().unwrap();
    for cut in [0, 7, 8, 100, bytes.len() - 1] {
        let err = error_of(&bytes[..cut]);
        assert!(
            err.contains("is not a valid safetensors file") || err.contains("not a valid safetensors file"),
            "{err}"
        );
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let noise: Vec<u8> = (0..4096).map(|_| rand::Rng::random(&mut rng)).collect();
    assert!(error_of(&noise).contains("not a valid safetensors file"));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.st");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = ModelFile::load(&path).unwrap_err().to_string();
    assert!(err.starts_with(&format!("model file {}: not a valid safetensors file: ", path.display())), "{err}");
}

#[test]
fn wrong_files_are_named_for_what_they_are() {
    let bytes = model(28, &[16]).to_bytes().unwrap();
    assert!(error_of(&[]).ends_with("not a valid safetensors file: the file is empty"));
    assert!(error_of(&bytes[..5]).contains("the file has 5 bytes"), "{}", error_of(&bytes[..5]));
    let err = error_of(&bytes[..100]);
    assert!(err.contains("the header length says") && err.contains("only 92 follow"), "{err}");
    let err = error_of(&bytes[..bytes.len() - 4]);
    assert!(err.contains("tensor data does not match the sizes in the header"), "{err}");
    let err = error_of(b"{\"episodes\": 10, \"seed\": 1}\n");
    assert!(err.contains("it is text starting with \"{\\\"episodes\\\""), "{err}");
    let err = error_of(b"name = \"env1\"\n");
    assert!(err.contains("it is text"), "{err}");
}

/// Regression: `Io` printed its cause and returned it as `source()`, so anyhow's `{:#}`
/// showed "No such file or directory" twice.
#[test]
fn io_errors_print_their_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("missing.st");
    let err = ModelFile::load(&path).unwrap_err();
    assert!(std::error::Error::source(&err).is_none());
    assert!(err.to_string().starts_with(&format!("cannot read model file {}: ", path.display())), "{err}");
}

#[test]
fn foreign_safetensors_file_is_refused() {
    let err = error_of(&raw_file(&[("weight", vec![4, 3])], None));
    assert!(err.contains("not an lfrl model") && err.contains("\"weight\""), "{err}");
    let mut meta = BTreeMap::new();
    meta.insert("format".to_string(), "pt".to_string());
    let err = error_of(&raw_file(&[("weight", vec![4, 3])], Some(meta)));
    assert!(err.contains("format is \"pt\", expected \"lfrl-q-network\""), "{err}");
}

#[test]
fn unsupported_version_is_refused() {
    let m = model(28, &[8]);
    let mut meta = metadata_of(&m);
    meta.insert("format_version".to_string(), "2".to_string());
    let tensors = [
        ("layers.0.weight", vec![8, 28]),
        ("layers.0.bias", vec![8]),
        ("layers.2.weight", vec![5, 8]),
        ("layers.2.bias", vec![5]),
    ];
    let err = error_of(&raw_file(&tensors, Some(meta)));
    assert!(err.contains("format_version 2 is not supported"), "{err}");
}

#[test]
fn wrong_shapes_missing_and_extra_tensors_are_refused() {
    let m = model(28, &[64, 64]);
    let meta = metadata_of(&m);
    let good = vec![
        ("layers.0.weight", vec![64, 28]),
        ("layers.0.bias", vec![64]),
        ("layers.2.weight", vec![64, 64]),
        ("layers.2.bias", vec![64]),
        ("layers.4.weight", vec![5, 64]),
        ("layers.4.bias", vec![5]),
    ];
    assert!(ModelFile::from_bytes(&raw_file(&good, Some(meta.clone()))).is_ok());

    let mut bad = good.clone();
    bad[2].1 = vec![64, 32];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.st");
    std::fs::write(&path, raw_file(&bad, Some(meta.clone()))).unwrap();
    let err = ModelFile::load(&path).unwrap_err().to_string();
    let want = format!("model file {}: layers.2.weight has shape [64, 32], expected [64, 64]", path.display());
    assert!(err.starts_with(&want), "{err}");

    let err = error_of(&raw_file(&good[..5], Some(meta.clone())));
    assert!(err.contains("missing tensor layers.4.bias"), "{err}");

    let mut extra = good.clone();
    extra.push(("layers.6.weight", vec![5, 5]));
    let err = error_of(&raw_file(&extra, Some(meta.clone())));
    assert!(err.contains("unexpected tensors [\"layers.6.weight\"]"), "{err}");

    let mut hidden_lies = meta.clone();
    hidden_lies.insert("hidden".to_string(), "64,32".to_string());
    let err = error_of(&raw_file(&good, Some(hidden_lies)));
    assert!(err.contains("layers.2.weight has shape [64, 64], expected [32, 64]"), "{err}");

    let mut bad_scale = meta.clone();
    let mut obs = m.meta.obs.clone();
    obs.input_scale.pop();
    bad_scale.insert("obs_spec".to_string(), serde_json::to_string(&obs).unwrap());
    let err = error_of(&raw_file(&good, Some(bad_scale)));
    assert!(err.contains("input_scale has 27 values, obs_spec has 28 inputs"), "{err}");

    let mut no_arena = meta;
    no_arena.remove("arena");
    assert!(error_of(&raw_file(&good, Some(no_arena))).contains("no `arena` entry"));
}

#[test]
fn other_input_count_loads_but_is_incompatible() {
    let bytes = model(26, &[64, 64]).to_bytes().unwrap();
    let loaded = ModelFile::from_bytes(&bytes).unwrap();
    assert_eq!(loaded.params.n_inputs(), 26);
    let err = loaded.check_compatible(&obs_spec(28), &action_spec()).unwrap_err().to_string();
    assert!(err.contains("model expects 26 inputs, environment gives 28"), "{err}");
    let ok = model(28, &[64, 64]);
    ok.check_compatible(&obs_spec(28), &action_spec()).unwrap();
    let three = ActionSpec { linear_velocity: 0.15, angular_velocities: vec![1.0, 0.0, -1.0] };
    let err = ok.check_compatible(&obs_spec(28), &three).unwrap_err().to_string();
    assert!(err.contains("model has 5 actions, environment has 3"), "{err}");
}

#[test]
fn an_embedded_feature_extractor_round_trips() {
    let mut m = model(28, &[64, 64]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    m.params = MlpParams::new_random(&[33, 64, 64, 5], &mut rng);
    m.extractor = Some(MlpParams::new_random(&[28, 32, 5], &mut rng));
    let bytes = m.to_bytes().unwrap();
    assert_eq!(ModelFile::from_bytes(&bytes).unwrap(), m);
    let file = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(file.tensor("layers.0.weight").unwrap().shape(), [64, 33], "28 inputs + 5 features");
    assert_eq!(file.tensor("extractor.layers.0.weight").unwrap().shape(), [32, 28]);
    assert_eq!(file.tensor("extractor.layers.2.weight").unwrap().shape(), [5, 32]);
    assert_eq!(metadata_of(&m)["extractor_hidden"], "32");

    // Without the extractor_hidden entry the extractor's tensors are unexpected.
    let mut meta = metadata_of(&m);
    meta.remove("extractor_hidden");
    let tensors: Vec<(String, Vec<usize>)> =
        file.tensors().into_iter().map(|(name, view)| (name, view.shape().to_vec())).collect();
    let tensors: Vec<(&str, Vec<usize>)> = tensors.iter().map(|(n, s)| (n.as_str(), s.clone())).collect();
    let err = error_of(&raw_file(&tensors, Some(meta.clone())));
    assert!(err.contains("unexpected tensors [\"extractor.layers.0.bias\""), "{err}");
    meta.insert("extractor_hidden".to_string(), "16".to_string());
    let err = error_of(&raw_file(&tensors, Some(meta)));
    assert!(err.contains("extractor.layers.0.weight has shape [32, 28], expected [16, 28]"), "{err}");

    let mut wrong = m.clone();
    wrong.extractor = Some(MlpParams::new_random(&[28, 32, 4], &mut rng));
    assert!(wrong.to_bytes().unwrap_err().to_string().contains("feature extractor has layer sizes [28, 32, 4]"));
}

/// Regression: a model whose parameters had diverged to NaN or infinity loaded, and every
/// evaluation, fusion or transfer from it silently computed garbage.
#[test]
fn non_finite_parameters_are_refused_naming_the_tensor() {
    /// `m`'s bytes with the parameter that holds `marker` (a value no random init gives)
    /// replaced by `value`: a file from elsewhere, since `to_bytes` refuses non-finite values.
    fn bytes_with(m: &ModelFile, marker: f32, value: f32) -> Vec<u8> {
        let mut bytes = m.to_bytes().unwrap();
        let at = bytes.windows(4).position(|w| w == marker.to_le_bytes()).expect("marker in the data");
        bytes[at..at + 4].copy_from_slice(&value.to_le_bytes());
        bytes
    }
    const MARKER: f32 = 1234.5678;

    let mut m = model(28, &[64, 64]);
    m.params.biases_mut(2)[3] = MARKER;
    let err = error_of(&bytes_with(&m, MARKER, f32::NAN));
    assert!(err.ends_with("layers.4.bias holds a non-finite value (NaN) at index 3"), "{err}");
    m.params.biases_mut(2)[3] = f32::NAN;
    let err = m.to_bytes().unwrap_err().to_string();
    assert!(err.ends_with("layers.4.bias holds a non-finite value (NaN) at index 3 (diverged training?)"), "{err}");

    let mut m = model(28, &[16]);
    m.params.weights_mut(0)[100] = MARKER;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("inf.st");
    std::fs::write(&path, bytes_with(&m, MARKER, f32::NEG_INFINITY)).unwrap();
    let err = ModelFile::load(&path).unwrap_err().to_string();
    let want = format!("model file {}: layers.0.weight holds a non-finite value (-inf) at index 100", path.display());
    assert_eq!(err, want);
    m.params.weights_mut(0)[100] = f32::NEG_INFINITY;
    let out = dir.path().join("diverged.st");
    assert!(m.save(&out).unwrap_err().to_string().contains("layers.0.weight holds a non-finite value (-inf)"));
    assert!(!out.exists(), "nothing written");

    let mut m = model(28, &[64, 64]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    m.params = MlpParams::new_random(&[33, 64, 64, 5], &mut rng);
    let mut extractor = MlpParams::new_random(&[28, 32, 5], &mut rng);
    extractor.weights_mut(1)[7] = MARKER;
    m.extractor = Some(extractor);
    let err = error_of(&bytes_with(&m, MARKER, f32::INFINITY));
    assert!(err.ends_with("extractor.layers.2.weight holds a non-finite value (inf) at index 7"), "{err}");
}

/// Regression: a file was read whole before any check, so a 2 GB file whose header length
/// claims 2^60 bytes took 2.1 GB of memory before it was refused.
#[test]
fn huge_header_length_is_refused_without_reading_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("huge.st");
    let mut bytes = (1u64 << 60).to_le_bytes().to_vec();
    bytes.resize(1024, 0);
    std::fs::write(&path, &bytes).unwrap();
    let err = ModelFile::load(&path).unwrap_err().to_string();
    let want = format!(
        "model file {}: not a valid safetensors file: the header length says 1152921504606846976 bytes, more than the 1048576 a model file may have",
        path.display()
    );
    assert_eq!(err, want);

    bytes[..8].copy_from_slice(&2000u64.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let err = ModelFile::load(&path).unwrap_err().to_string();
    assert!(err.ends_with("the header length says 2000 bytes but only 1016 follow (truncated or not safetensors)"));

    // A sparse 2 GB file is refused by its size alone.
    std::fs::File::create(&path).unwrap().set_len(2 << 30).unwrap();
    let err = ModelFile::load(&path).unwrap_err().to_string();
    assert!(err.contains("the file has 2147483648 bytes, more than the 625048584 of the largest model"), "{err}");
}

#[test]
fn tensor_data_of_the_wrong_size_is_refused_before_it_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.st");
    let mut bytes = model(28, &[16]).to_bytes().unwrap();
    bytes.extend_from_slice(&[0; 4]);
    std::fs::write(&path, &bytes).unwrap();
    let err = ModelFile::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("the tensor data does not match the sizes in the header: they need 2196 bytes, 2200 follow"),
        "{err}"
    );
}

/// Regression: `lfrl inspect /dev/zero` grew to 15.6 GB; a FIFO blocked forever.
#[test]
fn files_that_are_not_regular_are_refused_before_they_are_opened() {
    let err = ModelFile::load(Path::new("/dev/zero")).unwrap_err().to_string();
    assert_eq!(err, "model file /dev/zero: is a character device, not a regular file");
    let dir = tempfile::tempdir().unwrap();
    let err = ModelFile::load(dir.path()).unwrap_err().to_string();
    assert!(err.ends_with(": is a directory, not a regular file"), "{err}");
    let fifo = dir.path().join("fifo.st");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success());
    let err = ModelFile::load(&fifo).unwrap_err().to_string();
    assert!(err.ends_with(": is a FIFO, not a regular file"), "{err}");
}

/// Regression: the safetensors parser silently kept the last of two entries with one name.
#[test]
fn duplicate_header_keys_are_refused() {
    let bytes = model(28, &[16]).to_bytes().unwrap();
    // `bytes` with one key of the header renamed to another of the same length.
    let same_length = |from: &str, to: &str| {
        let end = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&bytes[8..end]).unwrap().replacen(from, to, 1);
        assert_eq!(header.len(), end - 8);
        [&bytes[..8], header.as_bytes(), &bytes[end..]].concat()
    };
    let err = error_of(&same_length("\"layers.2.bias\"", "\"layers.0.bias\""));
    assert!(err.ends_with("tensor key \"layers.0.bias\" appears twice in the header"), "{err}");
    let err = error_of(&same_length("\"hidden\":", "\"format\":"));
    assert!(err.ends_with("metadata entry \"format\" appears twice in the header"), "{err}");
}

/// Regression: a non-finite `input_scale` loaded, and the policy output constants.
#[test]
fn non_finite_metadata_values_are_refused() {
    let m = model(28, &[8]);
    let tensors = [
        ("layers.0.weight", vec![8, 28]),
        ("layers.0.bias", vec![8]),
        ("layers.2.weight", vec![5, 8]),
        ("layers.2.bias", vec![5]),
    ];
    let with_obs = |obs: String| {
        let mut meta = metadata_of(&m);
        meta.insert("obs_spec".to_string(), obs);
        raw_file(&tensors, Some(meta))
    };
    let obs = serde_json::to_string(&m.meta.obs).unwrap();
    let scale = serde_json::to_string(&m.meta.obs.input_scale[3]).unwrap();
    let at = obs.find(&format!(",{scale}")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scale.st");
    std::fs::write(&path, with_obs(format!("{}1e300{}", &obs[..at + 1], &obs[at + 1 + scale.len()..]))).unwrap();
    // An f32 beyond f32::MAX is refused as it is parsed (serde_json's exact float parsing).
    let err = ModelFile::load(&path).unwrap_err().to_string();
    let want = format!("model file {}: obs_spec is not valid: number out of range at line 1", path.display());
    assert!(err.starts_with(&want), "{err}");
    let err = error_of(&with_obs(obs.replace("\"range_max\":3.5", "\"range_max\":-1e39")));
    assert!(err.contains("obs_spec is not valid: number out of range"), "{err}");

    let mut nan = m.clone();
    nan.meta.obs.input_scale[5] = f32::NAN;
    let err = nan.to_bytes().unwrap_err().to_string();
    assert!(err.ends_with("obs_spec.input_scale holds a non-finite value (NaN) at index 5"), "{err}");
}

#[test]
fn inconsistent_models_are_not_saved() {
    let mut m = model(28, &[8]);
    m.meta.hidden = vec![9];
    assert!(m.to_bytes().unwrap_err().to_string().contains("metadata implies [28, 9, 5]"));
    let mut m = model(28, &[8]);
    m.meta.extra.insert("seed".to_string(), "1".to_string());
    assert!(m.to_bytes().is_err());
}

/// A FIFO made in `dir` (never a system file).
#[cfg(unix)]
fn fifo_in(dir: &Path) -> std::path::PathBuf {
    let fifo = dir.join("pipe.st");
    let status = std::process::Command::new("mkfifo").arg(&fifo).status().expect("run mkfifo");
    assert!(status.success());
    fifo
}

/// Regression: `--out` naming a FIFO (or a device) was replaced by a regular file.
#[cfg(unix)]
#[test]
fn out_replaces_whatever_is_at_the_path_a_fifo_is_refused_and_kept() {
    use std::os::unix::fs::FileTypeExt;
    let dir = tempfile::tempdir().unwrap();
    let fifo = fifo_in(dir.path());
    let err = model(28, &[8]).save(&fifo).unwrap_err().to_string();
    let want = format!(
        "cannot write model file {}: is a FIFO (named pipe), not a regular file; lfrl only replaces regular files",
        fifo.display()
    );
    assert_eq!(err, want);
    assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "the FIFO is still there");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file left");
    let err = lfrl_sim::write_atomic(dir.path(), b"x").unwrap_err().to_string();
    assert!(err.starts_with("is a folder, not a regular file"), "{err}");
}

/// A history that does not divide the inputs into equal observations, or is out of range, is
/// refused on load, naming the history.
#[test]
fn a_history_that_does_not_split_the_inputs_is_refused() {
    for history in [0, 3, 9] {
        let mut bad = model(28, &[16]);
        bad.meta.obs.history = history;
        let err = ModelFile::from_bytes(&bad.to_bytes().unwrap()).unwrap_err().to_string();
        assert!(err.contains(&format!("a history of {history} observations over 28 inputs")), "{err}");
    }
    let mut good = model(56, &[16]);
    good.meta.obs.history = 2;
    assert_eq!(ModelFile::from_bytes(&good.to_bytes().unwrap()).unwrap().meta.obs.history, 2);
}

/// A model with a recurrent layer of 4 units on the 28 inputs: its network takes 32.
fn recurrent_model() -> ModelFile {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut m = model(28, &[16]);
    m.params = MlpParams::new_random(&[32, 16, 5], &mut rng);
    m.recurrent = Some(GruParams::new_random(28, 4, &mut rng));
    m.meta.provenance = Provenance::Unrecorded;
    m
}

#[test]
fn a_recurrent_layer_round_trips_under_pytorch_names() {
    let m = recurrent_model();
    let bytes = m.to_bytes().unwrap();
    assert_eq!(ModelFile::from_bytes(&bytes).unwrap(), m);
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let shape = |name: &str| file.tensor(name).unwrap().shape().to_vec();
    assert_eq!(shape("recurrent.weight_ih"), [12, 28]);
    assert_eq!(shape("recurrent.weight_hh"), [12, 4]);
    assert_eq!(shape("recurrent.bias_hh"), [12]);
    assert_eq!(shape("layers.0.weight"), [16, 32]);
    assert_eq!(metadata_of(&m)["recurrent_units"], "4");
    assert_ne!(m.tensor_sha256(), ModelFile { recurrent: None, ..model(32, &[16]) }.tensor_sha256());
}

#[test]
fn a_broken_recurrent_layer_is_refused() {
    let m = recurrent_model();
    // Without the layer the network's 32 inputs do not fit the 28 of the spec.
    let plain = ModelFile { recurrent: None, ..m.clone() };
    assert!(plain.to_bytes().unwrap_err().to_string().contains("metadata implies [28, 16, 5]"));
    // A layer on other inputs, and one beside an extractor.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let other = ModelFile { recurrent: Some(GruParams::new_random(27, 4, &mut rng)), ..m.clone() };
    assert!(other.to_bytes().unwrap_err().to_string().contains("the recurrent layer takes 27 inputs"));
    let both = ModelFile { extractor: Some(MlpParams::new_random(&[28, 8, 5], &mut rng)), ..m.clone() };
    assert!(both.to_bytes().unwrap_err().to_string().contains("not both"));
    // A file that says 4 units and lacks a tensor, or says nonsense.
    let mut meta = metadata_of(&m);
    let good: Vec<(&str, Vec<usize>)> = vec![
        ("layers.0.weight", vec![16, 32]),
        ("layers.0.bias", vec![16]),
        ("layers.2.weight", vec![5, 16]),
        ("layers.2.bias", vec![5]),
        ("recurrent.weight_ih", vec![12, 28]),
        ("recurrent.weight_hh", vec![12, 4]),
        ("recurrent.bias_ih", vec![12]),
    ];
    let error = error_of(&raw_file(&good, Some(meta.clone())));
    assert!(error.contains("missing tensor recurrent.bias_hh"), "{error}");
    meta.insert("recurrent_units".into(), "0".into());
    let error = error_of(&raw_file(&good, Some(meta)));
    assert!(error.contains("recurrent_units \"0\" is not a count"), "{error}");
}
