//! The check of the states a model file carries ([`ObsSpec::check_observation`]): every
//! loaded model with its 10,000 states (the default of `--keep-states`) runs it on each.
//!
//! Run with `cargo bench -p lfrl-rl --bench obs`. Throughput is in states.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use lfrl_sim::{ArenaSpec, Env, SimConfig};

const STATES: usize = 10_000;

fn benches(c: &mut Criterion) {
    let sim = SimConfig::default();
    let spec = lfrl_rl::obs_spec(&sim);
    let mut env = Env::new(ArenaSpec::builtin("env2").expect("env2 is a built-in arena"), sim).expect("env2 builds");
    let mut states = Vec::with_capacity(STATES);
    states.push(*env.reset(Some(0)));
    for step in 1..STATES {
        let outcome = env.step(step % 5);
        let next =
            if outcome.terminated || outcome.truncated { *env.reset(Some(step as u64)) } else { *env.observation() };
        states.push(next);
    }
    let mut group = c.benchmark_group("obs");
    group.throughput(Throughput::Elements(STATES as u64));
    group.bench_function("check_10k_states", |b| {
        b.iter(|| {
            for state in &states {
                black_box(spec.check_observation(black_box(state))).expect("a simulator state is an observation");
            }
        })
    });
    group.finish();
}

criterion_group!(obs, benches);
criterion_main!(obs);
