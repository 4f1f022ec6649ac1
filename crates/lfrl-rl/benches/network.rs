//! Q-network speed: one TD update (batch 64) and forward (batch 1 and 64) on the default
//! 28-64-64-5 network, hand-written (`FastMlp`) against candle (`CandleMlp`, with the cargo
//! feature `candle` only); and the matrix products of one update and of the forwards, the
//! hand-written kernels against the `gemm` crate (single-threaded), at 28-64-64-5 and
//! 28-128-128-5.
//!
//! Run with `cargo bench -p lfrl-rl --bench network` (add `--features candle` for the candle
//! group). candle runs on one thread here: unless `RAYON_NUM_THREADS` is already set, this bench
//! sets it to 1 before the first candle call (candle 0.11 reads it at every matmul; set it in the
//! environment to do the same elsewhere, or to another value to see candle multi-threaded).
//! Flush-to-zero is on, as in training.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group};
use lfrl_rl::TdLoss;
#[cfg(feature = "candle")]
use lfrl_rl::network::CandleMlp;
use lfrl_rl::network::{
    FastMlp, ForwardScratch, MlpParams, OptimizerConfig, QNetwork, forward, kernel_bench, set_flush_to_zero,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
    let td_loss = TdLoss::new(&OptimizerConfig::default(), &d.actions, &d.targets);
    c.bench_function(&format!("{name}/train_step_b64"), |b| {
        b.iter(|| black_box(q_network.train_step(black_box(&d.obs), BATCH, &td_loss)))
    });
    c.bench_function(&format!("{name}/forward_b1"), |b| {
        b.iter(|| q_network.forward(black_box(&d.obs[..SIZES[0]]), 1, black_box(&mut q)))
    });
    c.bench_function(&format!("{name}/forward_b64"), |b| {
        b.iter(|| q_network.forward(black_box(&d.obs), BATCH, black_box(&mut q)))
    });
}

/// How a product reads its operands (all row-major).
#[derive(Clone, Copy, Debug)]
enum Product {
    /// `c[m, n] = a[m, k] b[n, k]ᵀ`: a layer's forward as dot products (batch 1, narrow layers).
    Nt,
    /// `c[m, n] = a[m, k] b[k, n]`: a layer's forward from transposed weights, input gradients.
    Nn,
    /// `c[m, n] = a[k, m]ᵀ b[k, n]`: weight gradients.
    Tn,
}

/// One matrix product of the network, `(what it computes, product, m, n, k)`.
type Shape = (&'static str, Product, usize, usize, usize);

/// The products `FastMlp` runs for a `[n_in, h1, h2, n_out]` network: a forward of `batch` rows
/// (wide layers from transposed weights from 4 rows on), and a TD step's backward (the output
/// layer's is sparse, so only the hidden layers' products remain).
fn forward_products(sizes: [usize; 4], batch: usize) -> Vec<Shape> {
    let [n_in, h1, h2, n_out] = sizes;
    let wide = if batch >= 4 { Product::Nn } else { Product::Nt };
    vec![("out0", wide, batch, h1, n_in), ("out1", wide, batch, h2, h1), ("q", Product::Nt, batch, n_out, h2)]
}

fn train_step_products(sizes: [usize; 4], batch: usize) -> Vec<Shape> {
    let [n_in, h1, h2, _] = sizes;
    let mut products = forward_products(sizes, batch);
    products.extend([
        ("grad_w1", Product::Tn, h2, h1, batch),
        ("grad_in1", Product::Nn, batch, h1, h2),
        ("grad_w0", Product::Tn, h1, n_in, batch),
    ]);
    products
}

/// Operands of one product, filled with random values.
struct Operands {
    shape: Shape,
    a: Vec<f32>,
    b: Vec<f32>,
    bias: Vec<f32>,
    c: Vec<f32>,
}

impl Operands {
    fn new(shape: Shape, rng: &mut impl Rng) -> Operands {
        let (_, _, m, n, k) = shape;
        let mut random = |len: usize| (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<_>>();
        Operands { shape, a: random(m * k), b: random(k * n), bias: vec![0.0; n], c: vec![0.0; m * n] }
    }

    /// With the hand-written kernels.
    fn kernels(&mut self) {
        let (_, product, m, n, k) = self.shape;
        match product {
            Product::Nt => kernel_bench::nt(&self.a, &self.b, &self.bias, &mut self.c, (m, n, k)),
            Product::Nn => kernel_bench::nn(&self.a, &self.b, &mut self.c, (m, n, k)),
            Product::Tn => kernel_bench::tn(&self.a, &self.b, &mut self.c, (m, n, k)),
        }
    }

    /// With `gemm::gemm`, single-threaded.
    fn gemm(&mut self) {
        let (_, product, m, n, k) = self.shape;
        // (column stride, row stride) of each operand as the product reads it.
        let (lhs, rhs) = match product {
            Product::Nt => ((1, k), (k, 1)),
            Product::Nn => ((1, k), (1, n)),
            Product::Tn => ((m, 1), (1, n)),
        };
        // SAFETY: every operand holds the elements its strides and the shape reach.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                self.c.as_mut_ptr(),
                1,
                n as isize,
                false,
                self.a.as_ptr(),
                lhs.0 as isize,
                lhs.1 as isize,
                self.b.as_ptr(),
                rhs.0 as isize,
                rhs.1 as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            )
        }
    }
}

/// Each product alone, then all of them in a row (`{what}/all`), with both libraries.
fn bench_products(c: &mut Criterion, what: &str, shapes: &[Shape], each: bool) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut operands: Vec<Operands> = shapes.iter().map(|&shape| Operands::new(shape, &mut rng)).collect();
    let mut group = c.benchmark_group(what);
    group.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2));
    if each {
        for o in operands.iter_mut() {
            let (what, product, m, n, k) = o.shape;
            let name = format!("{what}_{product:?}_{m}x{n}x{k}");
            group.bench_function(format!("kernels/{name}"), |b| b.iter(|| black_box(&mut *o).kernels()));
            group.bench_function(format!("gemm/{name}"), |b| b.iter(|| black_box(&mut *o).gemm()));
        }
    }
    group.bench_function("kernels/all", |b| b.iter(|| operands.iter_mut().for_each(|o| black_box(o).kernels())));
    group.bench_function("gemm/all", |b| b.iter(|| operands.iter_mut().for_each(|o| black_box(o).gemm())));
    group.finish();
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

    for (sizes, each) in [(SIZES, true), ([28, 128, 128, 5], false)] {
        let net = format!("{}-{}-{}-{}", sizes[0], sizes[1], sizes[2], sizes[3]);
        bench_products(c, &format!("matmul_{net}/train_step_b64"), &train_step_products(sizes, BATCH), each);
        bench_products(c, &format!("matmul_{net}/forward_b1"), &forward_products(sizes, 1), each);
        bench_products(c, &format!("matmul_{net}/forward_b64"), &forward_products(sizes, BATCH), false);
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
