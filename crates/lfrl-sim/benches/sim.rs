//! Env steps per second per builtin arena: a fixed pseudo-random action sequence, reset on
//! episode end (`cargo bench -p lfrl-sim --bench sim`). Criterion reports time per step.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use lfrl_sim::{ArenaSpec, Env, N_ACTIONS, SimConfig};

/// xorshift64* actions, fixed seed, so every arena sees the same sequence.
fn action_sequence(len: usize) -> Vec<usize> {
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    (0..len)
        .map(|_| {
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            (state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 33) as usize % N_ACTIONS
        })
        .collect()
}

fn env_steps(c: &mut Criterion) {
    let actions = action_sequence(4096);
    let mut group = c.benchmark_group("env_step");
    group.throughput(Throughput::Elements(1));
    for name in ArenaSpec::builtin_names() {
        let arena = ArenaSpec::builtin(name).expect("builtin arena");
        let mut env = Env::new(arena, SimConfig::default()).expect("builtin arenas are valid");
        env.reset(Some(0));
        let mut index = 0;
        group.bench_function(*name, |b| {
            b.iter(|| {
                let step = env.step(actions[index % actions.len()]);
                index += 1;
                if step.terminated || step.truncated {
                    env.reset(None);
                }
                black_box(step)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, env_steps);
criterion_main!(benches);
