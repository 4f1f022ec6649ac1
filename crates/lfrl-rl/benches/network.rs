//! Q-network speed: one TD update (batch 64) and forward (batch 1 and 64) on the default
//! 28-64-64-5 network, hand-written (`FastMlp`) against candle (`CandleMlp`, with the cargo
//! feature `candle` only).
//!
//! Run with `cargo bench -p lfrl-rl --bench network` (add `--features candle` for the candle
//! group). candle runs on one thread here: unless `RAYON_NUM_THREADS` is already set, this bench
//! sets it to 1 before the first candle call (candle 0.11 reads it at every matmul; set it in the
//! environment to do the same elsewhere, or to another value to see candle multi-threaded).
//! Flush-to-zero is on, as in training.

use criterion::{Criterion, criterion_group};
#[cfg(feature = "candle")]
use lfrl_rl::network::CandleMlp;
use lfrl_rl::network::{FastMlp, ForwardScratch, MlpParams, OptimizerConfig, QNetwork, forward, set_flush_to_zero};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

const SIZES: [usize; 4] = [28, 64, 64, 5];
const BATCH: usize = 64;

struct Data {
    params: MlpParams,
    obs: Vec<f32>,
    actions: Vec<u32>,
    targets: Vec<f32>,
}

fn data() -> Data {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    Data {
        params: MlpParams::new_random(&SIZES, &mut rng),
        obs: (0..BATCH * SIZES[0]).map(|_| rng.random_range(0.0..1.0)).collect(),
        actions: (0..BATCH).map(|_| rng.random_range(0..SIZES[3] as u32)).collect(),
        targets: (0..BATCH).map(|_| rng.random_range(-1.0..1.0)).collect(),
    }
}

fn bench_network(c: &mut Criterion, name: &str, mut q_network: Box<dyn QNetwork>, d: &Data) {
    let mut q = vec![0.0f32; BATCH * SIZES[3]];
    c.bench_function(&format!("{name}/train_step_b64"), |b| {
        b.iter(|| black_box(q_network.train_step(black_box(&d.obs), &d.actions, &d.targets, BATCH)))
    });
    c.bench_function(&format!("{name}/forward_b1"), |b| {
        b.iter(|| q_network.forward(black_box(&d.obs[..SIZES[0]]), 1, black_box(&mut q)))
    });
    c.bench_function(&format!("{name}/forward_b64"), |b| {
        b.iter(|| q_network.forward(black_box(&d.obs), BATCH, black_box(&mut q)))
    });
}

fn benches(c: &mut Criterion) {
    set_flush_to_zero();
    let d = data();
    let opt = OptimizerConfig::default(); // Adam, MSE
    bench_network(c, "fast", Box::new(FastMlp::new(d.params.clone(), opt.clone(), BATCH)), &d);

    let mut scratch = ForwardScratch::new(&SIZES, BATCH);
    let mut q = vec![0.0f32; BATCH * SIZES[3]];
    c.bench_function("fast/free_forward_b1", |b| {
        b.iter(|| forward(&d.params, black_box(&d.obs[..SIZES[0]]), 1, &mut scratch, black_box(&mut q)))
    });
    c.bench_function("fast/free_forward_b64", |b| {
        b.iter(|| forward(&d.params, black_box(&d.obs), BATCH, &mut scratch, black_box(&mut q)))
    });

    #[cfg(feature = "candle")]
    {
        let candle = CandleMlp::new(d.params.clone(), opt).expect("candle network");
        bench_network(c, "candle", Box::new(candle), &d);
    }
}

criterion_group!(network, benches);

fn main() {
    #[cfg(feature = "candle")]
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: no other thread exists yet, so nothing reads the environment concurrently.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    network();
    Criterion::default().configure_from_args().final_summary();
}
