//! The models of the tests, built in one place: small networks of the simulator's spec.

use lfrl_rl::{ModelFile, PrivateOrigin, Provenance};

/// A model of the simulator's spec with `hidden` layers (28 -> hidden -> 5) of random weights
/// from `seed`, trained in env1 for 1000 steps, with `provenance`.
pub fn model(provenance: Provenance, hidden: &[usize], seed: u64) -> ModelFile {
    ModelFile::builder().hidden(hidden).env_steps(1000).seed(seed).provenance(provenance).build()
}

/// A private model (28 -> 8 -> 5).
pub fn private(seed: u64) -> ModelFile {
    model(Provenance::Private(PrivateOrigin::default()), &[8], seed)
}

/// Generation `generation`'s shared model (28 -> 8 -> 5), as a fusion records it.
pub fn shared(generation: u32, seed: u64) -> ModelFile {
    let origin = lfrl_rl::SharedOrigin {
        tensor_sha256: None,
        generation,
        inputs: Vec::new(),
        fusion_config: "{}".to_string(),
        fit: lfrl_rl::FitReport { r2: 1.0, mse: 0.0, action_agreement: 1.0, mean_regret: 0.0 },
    };
    model(Provenance::Shared(origin), &[8], seed)
}

/// A private model to fuse (28 -> 16 -> 5): Q-values of a few units, as trained models give,
/// `reward_scale` 0.01, from one of env1..env4.
pub fn trained_private(seed: u64) -> ModelFile {
    let mut model = model(Provenance::Private(PrivateOrigin::default()), &[16], seed);
    let last = model.params.n_layers() - 1;
    model.params.biases_mut(last).iter_mut().for_each(|b| *b = *b * 4.0 + 3.0);
    model.meta.reward_scale = Some(0.01);
    model.meta.arena = format!("env{}", seed % 4 + 1);
    model
}

/// `model`'s file with its last parameter replaced by NaN (the data section is at the end).
pub fn with_nan(model: &ModelFile) -> Vec<u8> {
    let mut bytes = model.to_bytes().unwrap();
    let n = bytes.len();
    bytes[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    bytes
}
