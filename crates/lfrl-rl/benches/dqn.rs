//! DQN training speed: one whole `lfrl_rl::train` call on env2, 5,000 environment steps with one
//! TD update of batch 64 per step (the figure `lfrl bench` prints as "train env2"), fast backend.
//!
//! Run with `cargo bench -p lfrl-rl --bench dqn`. Throughput is in environment steps; each
//! iteration includes building the env and the replay buffer, as a real run does.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use lfrl_rl::{DqnConfig, NoObserver, Start, TrainRequest, train};
use lfrl_sim::{ArenaSpec, SimConfig};

const STEPS: u64 = 5_000;

fn benches(c: &mut Criterion) {
    let request = TrainRequest {
        arena: ArenaSpec::builtin("env2").expect("env2 is a built-in arena"),
        sim: SimConfig::default(),
        dqn: DqnConfig {
            total_timesteps: STEPS,
            learning_starts: 64,
            train_frequency: 1,
            batch_size: 64,
            metrics_interval: 0,
            ..DqnConfig::default()
        },
        seed: 0,
        start: Start::Scratch,
    };
    let mut group = c.benchmark_group("dqn");
    // About 0.25 s per iteration: few samples of one iteration each.
    group.sampling_mode(SamplingMode::Flat);
    group.sample_size(10);
    group.warm_up_time(Duration::from_secs(1));
    group.measurement_time(Duration::from_secs(5));
    group.throughput(Throughput::Elements(STEPS));
    group.bench_function("train_env2_5k_steps_b64", |b| {
        b.iter(|| black_box(train(black_box(&request), &mut NoObserver).expect("training runs")))
    });
    group.finish();
}

criterion_group!(dqn, benches);
criterion_main!(dqn);
