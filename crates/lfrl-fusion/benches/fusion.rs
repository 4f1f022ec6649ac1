//! Fusion speed by stage: generating samples (uniform and scenes), scoring them with four
//! 28-64-64-5 models, and one distillation epoch over 45,000 samples.
//!
//! Run with `cargo bench -p lfrl-fusion --bench fusion`. Whole fusions are timed by
//! `lfrl fuse --json` (`seconds`).

use std::hint::black_box;

use criterion::{Criterion, criterion_group};
use lfrl_fusion::{
    FusionConfig, FusionInput, NoObserver, Sampling, fuse_with_threads, generate_samples, score_samples,
};
use lfrl_rl::{ModelFile, obs_spec};
use lfrl_sim::SimConfig;

fn model(seed: u64) -> ModelFile {
    ModelFile::builder().hidden(&[64, 64]).arena(&format!("env{seed}")).seed(seed).build()
}

fn benches(c: &mut Criterion) {
    let spec = obs_spec(&SimConfig::default());
    let models: Vec<ModelFile> = (1..=4).map(model).collect();
    let mut group = c.benchmark_group("fusion");
    group.sample_size(10);
    group.bench_function("generate 50k uniform samples", |b| {
        b.iter(|| generate_samples(&spec, Sampling::Uniform, 50_000, 7.07, 0).unwrap())
    });
    group.bench_function("generate 5k scene samples", |b| {
        b.iter(|| generate_samples(&spec, Sampling::Scenes, 5_000, 7.07, 0).unwrap())
    });
    let samples = generate_samples(&spec, Sampling::Uniform, 50_000, 7.07, 0).unwrap();
    let refs: Vec<&ModelFile> = models.iter().collect();
    group.bench_function("score 50k samples x 4 models", |b| b.iter(|| score_samples(&refs, black_box(&samples))));
    let inputs: Vec<FusionInput> = models.iter().map(|m| FusionInput::new(m.meta.arena.clone(), m.clone())).collect();
    let one_epoch = FusionConfig { max_epochs: 1, ..FusionConfig::default() };
    group.bench_function("fuse 4 models, 50k samples, 1 epoch, 1 thread", |b| {
        b.iter(|| fuse_with_threads(&inputs, None, &one_epoch, 1, &mut NoObserver).unwrap())
    });
    group.finish();
}

criterion_group!(fusion, benches);

fn main() {
    lfrl_rl::network::set_flush_to_zero();
    fusion();
    Criterion::default().configure_from_args().final_summary();
}
