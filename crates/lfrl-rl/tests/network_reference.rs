//! `FastMlp` (hand-written) against `CandleMlp` (candle autograd, the reference): same forward,
//! same parameters after training, for every optimizer, loss and clipping setting; plus learning,
//! determinism and no-allocation checks of `FastMlp`. The comparisons need the cargo feature
//! `candle` (`cargo test --release -p lfrl-rl --features candle`); the `FastMlp` checks run
//! without it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use lfrl_rl::TdLoss;
#[cfg(feature = "candle")]
use lfrl_rl::network::CandleMlp;
use lfrl_rl::network::{
    FastMlp, ForwardScratch, LossKind, MlpParams, OptimizerConfig, OptimizerKind, QNetwork, forward,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Counts allocations made by the current thread (tests run on several threads at once).
struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards every call to the system allocator unchanged.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

/// One random training batch: observations in [0, 1), any action, targets in [-3, 3) (so Huber
/// sees errors on both sides of delta = 1).
struct Batch {
    obs: Vec<f32>,
    actions: Vec<u32>,
    targets: Vec<f32>,
}

fn random_batch(rng: &mut impl Rng, batch: usize, n_in: usize, n_out: usize) -> Batch {
    Batch {
        obs: (0..batch * n_in).map(|_| rng.random_range(0.0..1.0)).collect(),
        actions: (0..batch).map(|_| rng.random_range(0..n_out as u32)).collect(),
        targets: (0..batch).map(|_| rng.random_range(-3.0..3.0)).collect(),
    }
}

impl Batch {
    /// The TD loss `opt` configures on this batch.
    fn td_loss(&self, opt: &OptimizerConfig) -> TdLoss<'_> {
        TdLoss::new(opt, &self.actions, &self.targets)
    }
}

fn sizes(hidden: &[usize]) -> Vec<usize> {
    let mut sizes = vec![28];
    sizes.extend_from_slice(hidden);
    sizes.push(5);
    sizes
}

/// Largest `|a - b| / (1 + |b|)` over all parameters.
fn max_param_difference(a: &MlpParams, b: &MlpParams) -> f32 {
    assert!(a.same_shape(b));
    let a = a.tensors().flatten();
    let b = b.tensors().flatten();
    a.zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0, f32::max)
}

#[cfg(feature = "candle")]
fn assert_forward_agrees(fast: &mut FastMlp, candle: &mut CandleMlp, obs: &[f32], batch: usize, what: &str) {
    let n_out = fast.params().n_outputs();
    let mut q_fast = vec![0.0; batch * n_out];
    let mut q_candle = vec![0.0; batch * n_out];
    fast.forward(obs, batch, &mut q_fast);
    candle.forward(obs, batch, &mut q_candle);
    for (i, (f, c)) in q_fast.iter().zip(&q_candle).enumerate() {
        assert!((f - c).abs() <= 1e-5 * c.abs().max(1.0), "{what}: q[{i}] fast {f} vs candle {c}");
    }
}

#[cfg(feature = "candle")]
#[test]
fn fast_and_candle_agree_for_every_setting() {
    let mut worst = 0.0f32;
    for hidden in [&[64, 64][..], &[32, 16, 8]] {
        for kind in [OptimizerKind::Adam, OptimizerKind::RmsProp] {
            for loss in [LossKind::Mse, LossKind::Huber] {
                for max_grad_norm in [None, Some(0.05)] {
                    let what = format!("{hidden:?} {kind:?} {loss:?} clip {max_grad_norm:?}");
                    let opt = OptimizerConfig { kind, loss, max_grad_norm, ..OptimizerConfig::default() };
                    let mut rng = ChaCha8Rng::seed_from_u64(42);
                    let params = MlpParams::new_random(&sizes(hidden), &mut rng);
                    let mut fast = FastMlp::new(params.clone(), opt.clone(), 64);
                    let mut candle = CandleMlp::new(params, opt.clone()).unwrap();

                    let probe = random_batch(&mut rng, 64, 28, 5);
                    assert_forward_agrees(&mut fast, &mut candle, &probe.obs, 64, &what);
                    assert_forward_agrees(&mut fast, &mut candle, &probe.obs, 1, &what);
                    for step in 0..20 {
                        let b = random_batch(&mut rng, 64, 28, 5);
                        let loss_fast = fast.train_step(&b.obs, 64, &b.td_loss(&opt));
                        let loss_candle = candle.train_step(&b.obs, 64, &b.td_loss(&opt));
                        assert!(
                            (loss_fast - loss_candle).abs() <= 1e-4 * loss_candle.abs().max(1.0),
                            "{what} step {step}: loss fast {loss_fast} vs candle {loss_candle}"
                        );
                        let (norm_fast, norm_candle) = (fast.grad_norm(), candle.grad_norm());
                        assert!(
                            norm_fast > 0.0 && (norm_fast - norm_candle).abs() <= 1e-4 * norm_candle,
                            "{what} step {step}: gradient norm fast {norm_fast} vs candle {norm_candle}"
                        );
                    }
                    let difference = max_param_difference(fast.params(), candle.params());
                    assert!(difference < 1e-4, "{what}: parameters differ by {difference} after 20 steps");
                    worst = worst.max(difference);
                    assert_forward_agrees(&mut fast, &mut candle, &probe.obs, 64, &what);
                }
            }
        }
    }
    assert!(worst > 0.0, "the two implementations should not be bit-identical (is the test comparing anything?)");
}

#[test]
fn training_actually_changes_parameters_and_clipping_bites() {
    // Guards the agreement test against comparing two no-ops.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let params = MlpParams::new_random(&sizes(&[64, 64]), &mut rng);
    let b = random_batch(&mut rng, 64, 28, 5);
    let mut plain = FastMlp::new(params.clone(), OptimizerConfig::default(), 64);
    let mut clipped = FastMlp::new(
        params.clone(),
        OptimizerConfig { kind: OptimizerKind::RmsProp, max_grad_norm: Some(0.5), ..OptimizerConfig::default() },
        64,
    );
    let mut unclipped = FastMlp::new(
        params.clone(),
        OptimizerConfig { kind: OptimizerKind::RmsProp, ..OptimizerConfig::default() },
        64,
    );
    plain.train_step(&b.obs, 64, &b.td_loss(&OptimizerConfig::default()));
    clipped.train_step(&b.obs, 64, &b.td_loss(&OptimizerConfig::default()));
    unclipped.train_step(&b.obs, 64, &b.td_loss(&OptimizerConfig::default()));
    assert!(max_param_difference(plain.params(), &params) > 1e-4);
    assert!(max_param_difference(clipped.params(), unclipped.params()) > 1e-5, "RMSprop's first step sees the clip");
}

/// `grad_norm` is the global norm before clipping, as `clip_grad_norm_` returns it. By hand, for
/// 2 -> 1 with w = [1, 2], b = 0.5 on x = [1, 3], target 5.5: q = 7.5, error 2, MSE gradient
/// d_out = 4, so grad_w = [4, 12], grad_b = 4 and the norm is sqrt(16 + 144 + 16) = sqrt(176).
#[test]
fn grad_norm_is_the_norm_before_clipping() {
    let params = MlpParams::new(vec![2, 1], vec![vec![1.0, 2.0]], vec![vec![0.5]]).unwrap();
    let (obs, actions, targets) = ([1.0, 3.0], [0], [5.5]);
    for max_grad_norm in [None, Some(1.0)] {
        let opt = OptimizerConfig { max_grad_norm, ..OptimizerConfig::default() };
        let mut q_network = FastMlp::new(params.clone(), opt.clone(), 1);
        assert!(q_network.grad_norm().is_nan(), "no step yet");
        let loss = q_network.train_step(&obs, 1, &TdLoss::new(&opt, &actions, &targets));
        assert_eq!(loss, 4.0);
        assert!((q_network.grad_norm() - 176f32.sqrt()).abs() < 1e-5, "{max_grad_norm:?}: {}", q_network.grad_norm());
    }
}

#[test]
fn fitting_a_tiny_regression_drives_the_loss_down() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let data = random_batch(&mut rng, 32, 28, 5);
    for kind in [OptimizerKind::Adam, OptimizerKind::RmsProp] {
        let opt = OptimizerConfig { kind, ..OptimizerConfig::default() };
        let params = MlpParams::new_random(&sizes(&[64, 64]), &mut rng);
        let networks: Vec<Box<dyn QNetwork>> = vec![
            Box::new(FastMlp::new(params.clone(), opt.clone(), 32)),
            #[cfg(feature = "candle")]
            Box::new(CandleMlp::new(params, opt.clone()).unwrap()),
        ];
        for mut q_network in networks {
            let first = q_network.train_step(&data.obs, 32, &data.td_loss(&opt));
            let mut last = first;
            for _ in 0..400 {
                last = q_network.train_step(&data.obs, 32, &data.td_loss(&opt));
            }
            assert!(last.is_finite() && last * 10.0 < first, "{kind:?}: loss {first} -> {last}");
        }
    }
}

#[test]
fn fast_mlp_is_deterministic_and_set_params_resets_the_optimizer() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let params = MlpParams::new_random(&sizes(&[64, 64]), &mut rng);
    let batches: Vec<Batch> = (0..10).map(|_| random_batch(&mut rng, 64, 28, 5)).collect();
    let run = |net: &mut FastMlp| {
        for b in &batches {
            net.train_step(&b.obs, 64, &b.td_loss(&OptimizerConfig::default()));
        }
    };
    let mut a = FastMlp::new(params.clone(), OptimizerConfig::default(), 64);
    let mut b = FastMlp::new(params.clone(), OptimizerConfig::default(), 64);
    run(&mut a);
    run(&mut b);
    assert_eq!(a.params(), b.params(), "same inputs, same bits");
    let trained = a.params().clone();
    a.set_params(&params);
    assert_eq!(a.params(), &params);
    run(&mut a);
    assert_eq!(a.params(), &trained, "set_params resets Adam's moments and step count");
}

#[test]
fn batch_one_and_free_forward_match_the_batched_forward() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let params = MlpParams::new_random(&sizes(&[64, 64]), &mut rng);
    let obs = random_batch(&mut rng, 64, 28, 5).obs;
    let mut net = FastMlp::new(params.clone(), OptimizerConfig::default(), 64);
    let mut batched = vec![0.0; 64 * 5];
    net.forward(&obs, 64, &mut batched);
    let mut scratch = ForwardScratch::new(params.sizes(), 64);
    let mut free = vec![0.0; 64 * 5];
    forward(&params, &obs, 64, &mut scratch, &mut free);
    assert_eq!(batched, free);
    for row in 0..64 {
        let mut one = [0.0; 5];
        net.forward(&obs[row * 28..(row + 1) * 28], 1, &mut one);
        for (a, b) in one.iter().zip(&batched[row * 5..(row + 1) * 5]) {
            assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "row {row}: {a} vs {b}");
        }
    }
}

#[test]
fn train_step_and_forward_do_not_allocate() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let params = MlpParams::new_random(&sizes(&[64, 64]), &mut rng);
    let b = random_batch(&mut rng, 64, 28, 5);
    for kind in [OptimizerKind::Adam, OptimizerKind::RmsProp] {
        for loss in [LossKind::Mse, LossKind::Huber] {
            let opt = OptimizerConfig { kind, loss, max_grad_norm: Some(1.0), ..OptimizerConfig::default() };
            let mut net = FastMlp::new(params.clone(), opt.clone(), 64);
            let mut scratch = ForwardScratch::new(params.sizes(), 64);
            let mut q = vec![0.0; 64 * 5];
            let before = allocations();
            for _ in 0..5 {
                net.train_step(&b.obs, 64, &b.td_loss(&opt));
                net.train_step(&b.obs[..28 * 7], 7, &TdLoss::new(&opt, &b.actions[..7], &b.targets[..7]));
                net.forward(&b.obs, 64, &mut q);
                net.forward(&b.obs, 1, &mut q);
                forward(net.params(), &b.obs, 64, &mut scratch, &mut q);
                forward(net.params(), &b.obs, 1, &mut scratch, &mut q);
            }
            assert_eq!(allocations() - before, 0, "{kind:?} {loss:?}");
        }
    }
    let before = allocations();
    let counted = std::hint::black_box(vec![1u8; 10]);
    assert!(allocations() > before && counted.len() == 10, "the counting allocator counts");
}
