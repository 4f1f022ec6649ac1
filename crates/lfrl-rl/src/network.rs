//! The Q-network: a small MLP (`n_in -> hidden.. (ReLU) -> n_out`, linear output) behind the
//! [`QNetwork`] trait.
//!
//! - [`MlpParams`] holds the parameters in PyTorch layout and is what model files, target
//!   networks and fusion exchange; it alone names their tensors ([`MlpParams::tensor_specs`]).
//! - [`forward`] evaluates any [`MlpParams`] (target network, greedy policy) into preallocated
//!   [`ForwardScratch`] buffers, without allocating.
//! - [`FastMlp`] trains with hand-written kernels (AVX2+FMA when the CPU has them, portable loops
//!   otherwise), all buffers preallocated: the default.
//! - `CandleMlp` (cargo feature `candle` only) trains the same network with candle autograd: the
//!   reference the tests compare [`FastMlp`] against. candle spreads even tiny matmuls over all
//!   cores by default, which makes it about 16x slower at these sizes; set `RAYON_NUM_THREADS=1`
//!   before the first candle call to keep it on one thread (candle 0.11 reads that variable at
//!   every matmul).
//! - A training step minimizes an [`OutputLoss`]: a loss of the outputs that hands the network
//!   its gradient, dense or one output per row ([`GradientSupport`]). The TD loss lives with DQN
//!   ([`TdLoss`](crate::TdLoss)), the distillation loss with knowledge fusion.
//!
//! Numerics follow PyTorch: `nn.Linear` init, `torch.optim.Adam`
//! (bias-corrected, no weight decay), `torch.optim.RMSprop` (`eps` outside the square root) and
//! `torch.nn.utils.clip_grad_norm_`.
//!
//! ```
//! use lfrl_rl::TdLoss;
//! use lfrl_rl::network::{FastMlp, MlpParams, OptimizerConfig, QNetwork, greedy_action};
//! use rand::SeedableRng;
//!
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
//! let params = MlpParams::new_random(&[28, 64, 64, 5], &mut rng);
//! let mut q_network = FastMlp::new(params, OptimizerConfig::default(), 64);
//! let obs = [0.5f32; 28];
//! let mut q = [0.0f32; 5];
//! q_network.forward(&obs, 1, &mut q); // [1, 5]
//! let action = greedy_action(&q);
//! let (actions, targets) = ([action as u32], [1.0]); // [1], [1]
//! let td_loss = TdLoss::new(q_network.optimizer(), &actions, &targets);
//! let loss = q_network.train_step(&obs, 1, &td_loss);
//! assert!(loss.is_finite());
//! ```

use serde::{Deserialize, Serialize};

#[cfg(feature = "candle")]
mod candle_mlp;
mod fast;
mod gru;
mod kernels;
mod optim;
mod params;

#[cfg(feature = "candle")]
pub use candle_mlp::CandleMlp;
pub use fast::FastMlp;
pub(crate) use gru::GruUnroll;
pub use gru::{GRU_TENSORS, GruOptimizer, GruParams, GruState};
pub use params::{MlpParams, TensorSpec, hidden_string, parse_hidden};

use kernels::Isa;

/// The hand-written kernels on plain row-major slices, for `benches/network.rs` to compare with
/// other matrix libraries at the network's sizes. Not part of the API.
#[doc(hidden)]
pub mod kernel_bench {
    use super::kernels::{self, Epilogue, Isa, Mat, MatMut};

    /// `c = a bᵀ + bias` for `a` `[m, k]`, `b` `[n, k]`, `c` `[m, n]` (a layer's forward as dot
    /// products).
    pub fn nt(a: &[f32], b: &[f32], bias: &[f32], c: &mut [f32], (m, n, k): (usize, usize, usize)) {
        let (a, b) = (Mat::row_major(a, m, k), Mat::row_major(b, n, k));
        kernels::gemm_nt(Isa::detect(), a, b, bias, false, MatMut::row_major(c, m, n));
    }

    /// `c = a b` for `a` `[m, k]`, `b` `[k, n]`, `c` `[m, n]` (a layer's forward from transposed
    /// weights; the gradient w.r.t. a layer's input).
    pub fn nn(a: &[f32], b: &[f32], c: &mut [f32], (m, n, k): (usize, usize, usize)) {
        let (a, b) = (Mat::row_major(a, m, k), Mat::row_major(b, k, n));
        kernels::gemm_nn(Isa::detect(), a, b, Epilogue::Store, MatMut::row_major(c, m, n));
    }

    /// `c = aᵀ b` for `a` `[k, m]`, `b` `[k, n]`, `c` `[m, n]` (a layer's weight gradient).
    pub fn tn(a: &[f32], b: &[f32], c: &mut [f32], (m, n, k): (usize, usize, usize)) {
        let (a, b) = (Mat::row_major(a, k, m).t(), Mat::row_major(b, k, n));
        kernels::gemm_nn(Isa::detect(), a, b, Epilogue::Store, MatMut::row_major(c, m, n));
    }
}

/// Most scalar parameters (weights and biases) a network may have: 50 million, 200 MB of f32
/// per copy (training keeps about five: parameters, gradients, two optimizer moments, target).
/// Larger hidden sizes are refused by the configs' `validate` instead of aborting on allocation.
pub const MAX_PARAMETERS: u64 = 50_000_000;

/// Layer widths `[n_in, hidden.., n_out]` of a network.
pub fn layer_sizes(n_in: usize, hidden: &[usize], n_out: usize) -> Vec<usize> {
    let mut sizes = Vec::with_capacity(hidden.len() + 2);
    sizes.push(n_in);
    sizes.extend_from_slice(hidden);
    sizes.push(n_out);
    sizes
}

/// Number of scalar parameters of a network of layer widths `sizes` (`[n_in, h1, .., n_out]`),
/// without overflow for any sizes.
pub fn parameter_count(sizes: &[usize]) -> u128 {
    sizes.windows(2).map(|p| p[0] as u128 * p[1] as u128 + p[1] as u128).sum()
}

/// Refuse layer widths `sizes` (`[n_in, h1, .., n_out]`) above [`MAX_PARAMETERS`], e.g.
/// `hidden sizes [100000, 100000] make a network of 10,003,500,005 parameters (28 inputs, 5
/// outputs); the most is 50,000,000`: an [`Error::InvalidConfig`](crate::Error::InvalidConfig)
/// of the field `hidden`.
pub fn check_parameter_count(sizes: &[usize]) -> crate::Result<()> {
    let count = parameter_count(sizes);
    if count <= u128::from(MAX_PARAMETERS) {
        return Ok(());
    }
    let (n_in, n_out) = (sizes[0], sizes[sizes.len() - 1]);
    let hidden = &sizes[1..sizes.len() - 1];
    let reason = format!(
        "sizes {hidden:?} make a network of {} parameters ({n_in} inputs, {n_out} outputs); the most is {}",
        thousands(count),
        thousands(u128::from(MAX_PARAMETERS))
    );
    Err(crate::Error::InvalidConfig { field: "hidden", reason })
}

/// The most bytes a training step's per-sample buffers may take ([`batch_bytes`]): 4 GiB.
pub const MAX_BATCH_BYTES: u64 = 4 << 30;

/// An upper estimate of the bytes a training step of `batch` samples allocates for a network of
/// layer widths `sizes`: activations, deltas and the network's outputs (`3 x` the widths after
/// the input), the batch's inputs and next inputs (`2 x n_in`) and the targets, actions and
/// rewards (8), all 4-byte values. Saturates instead of overflowing.
pub fn batch_bytes(sizes: &[usize], batch: usize) -> u64 {
    let widths: u64 = sizes[1..].iter().map(|&w| w as u64).sum();
    let per_sample = 4 * (3 * widths + 2 * sizes[0] as u64 + 8);
    (batch as u64).saturating_mul(per_sample)
}

/// Refuse a `batch` whose training buffers ([`batch_bytes`]) would pass [`MAX_BATCH_BYTES`] for
/// layer widths `sizes`: an [`Error::InvalidConfig`](crate::Error::InvalidConfig) of the field
/// `batch_size`.
pub fn check_batch_bytes(sizes: &[usize], batch: usize) -> crate::Result<()> {
    let bytes = batch_bytes(sizes, batch);
    if bytes <= MAX_BATCH_BYTES {
        return Ok(());
    }
    let reason = format!(
        "{batch} with layer sizes {sizes:?} would take {} for one training step; the most is 4 GiB",
        crate::human_bytes(bytes)
    );
    Err(crate::Error::InvalidConfig { field: "batch_size", reason })
}

/// `10003500005` -> `10,003,500,005`.
fn thousands(n: u128) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// Preallocated buffers for [`forward`], so inference never allocates.
#[derive(Clone, Debug)]
pub struct ForwardScratch {
    max_batch: usize,
    width: usize,
    ping: Vec<f32>,
    pong: Vec<f32>,
    /// Room for one layer's weights transposed (batched forward).
    weights_t: Vec<f32>,
}

impl ForwardScratch {
    /// Buffers for networks whose hidden layers are at most as wide as those of `sizes`
    /// (`[n_in, h1, .., n_out]`), evaluated on at most `max_batch` rows at once.
    pub fn new(sizes: &[usize], max_batch: usize) -> ForwardScratch {
        let width = sizes.get(1..sizes.len().saturating_sub(1)).unwrap_or(&[]).iter().copied().max().unwrap_or(0);
        let len = width * max_batch;
        let weights_t = vec![0.0; fast::transposed_scratch_len(sizes)];
        ForwardScratch { max_batch, width, ping: vec![0.0; len], pong: vec![0.0; len], weights_t }
    }

    /// Largest batch these buffers hold.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }
}

/// Q-values of any parameters: `obs` `[batch, n_in]` row-major -> `q` `[batch, n_out]`.
///
/// Does not allocate. Deterministic: the same inputs give bit-identical outputs on a machine.
///
/// # Panics
/// If the slices are shorter than `batch` rows, `batch` exceeds the scratch's `max_batch`, or a
/// hidden layer is wider than the scratch was made for.
pub fn forward(params: &MlpParams, obs: &[f32], batch: usize, scratch: &mut ForwardScratch, q: &mut [f32]) {
    assert!(batch <= scratch.max_batch, "forward on {batch} rows, scratch holds {}", scratch.max_batch);
    assert!(
        params.hidden().iter().all(|&h| h <= scratch.width),
        "hidden sizes {:?} wider than the scratch ({})",
        params.hidden(),
        scratch.width
    );
    assert!(obs.len() >= batch * params.n_inputs(), "obs holds {} values, {batch} rows need more", obs.len());
    assert!(q.len() >= batch * params.n_outputs(), "q holds {} values, {batch} rows need more", q.len());
    let isa = Isa::detect();
    let ForwardScratch { ping, pong, weights_t, .. } = scratch;
    fast::forward_layers(isa, params, obs, batch, [ping, pong], weights_t, q);
}

/// Index of the largest value, the first one on ties (NaNs are never preferred over a number).
///
/// # Panics
/// If `q` is empty.
pub fn greedy_action(q: &[f32]) -> usize {
    assert!(!q.is_empty(), "greedy_action of no Q-values");
    let mut best = 0;
    for (a, &value) in q.iter().enumerate().skip(1) {
        if value > q[best] || (q[best].is_nan() && !value.is_nan()) {
            best = a;
        }
    }
    best
}

/// Which optimizer updates the online network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerKind {
    /// `torch.optim.Adam` (bias-corrected moments, no weight decay).
    Adam,
    /// `torch.optim.RMSprop` without momentum or centering (serialized as `rmsprop`).
    #[serde(rename = "rmsprop")]
    RmsProp,
}

/// The TD loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Mean squared TD error (`nn.MSELoss`).
    Mse,
    /// Huber loss with [`OptimizerConfig::huber_delta`] (`nn.HuberLoss`; equal to
    /// `smooth_l1_loss` for `delta = 1`).
    Huber,
}

/// Optimizer, loss and gradient clipping of a [`QNetwork`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimizerConfig {
    /// Which optimizer.
    pub kind: OptimizerKind,
    /// Step size (both optimizers).
    pub learning_rate: f32,
    /// Adam: decay rate of the first moment (PyTorch `betas[0]`).
    pub adam_beta1: f32,
    /// Adam: decay rate of the second moment (PyTorch `betas[1]`).
    pub adam_beta2: f32,
    /// Adam: added to the bias-corrected root of the second moment.
    pub adam_eps: f32,
    /// RMSprop: decay rate of the mean square (PyTorch `alpha`, Keras `rho`).
    pub rmsprop_alpha: f32,
    /// RMSprop: PyTorch-style, outside the root: `w -= lr * g / (sqrt(v) + eps)`. (Keras adds it
    /// inside: `sqrt(v + eps)`; `1e-6` outside is close to Keras' `1e-7` inside for typical `v`.)
    pub rmsprop_eps: f32,
    /// If set, gradients are scaled so their global L2 norm over all parameters is at most this
    /// (`torch.nn.utils.clip_grad_norm_`, including its `1e-6` in the denominator).
    pub max_grad_norm: Option<f32>,
    /// The TD loss, averaged over the batch (read by [`TdLoss::new`](crate::TdLoss::new); the
    /// networks train on whatever [`OutputLoss`] they are given).
    pub loss: LossKind,
    /// Huber: errors beyond this are penalized linearly.
    pub huber_delta: f32,
}

impl Default for OptimizerConfig {
    fn default() -> OptimizerConfig {
        OptimizerConfig {
            kind: OptimizerKind::Adam,
            learning_rate: 1e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            rmsprop_alpha: 0.9,
            rmsprop_eps: 1e-6,
            max_grad_norm: None,
            loss: LossKind::Mse,
            huber_delta: 1.0,
        }
    }
}

/// A trainable Q-network. Implementations: [`FastMlp`] (hand-written, the default) and
/// `CandleMlp` (candle, cargo feature `candle`; the reference in tests).
pub trait QNetwork: Send {
    /// Current parameters.
    fn params(&self) -> &MlpParams;

    /// Replace the parameters (e.g. `--init`) and reset the optimizer state.
    ///
    /// # Panics
    /// If `params` has other layer sizes than the network.
    fn set_params(&mut self, params: &MlpParams);

    /// Set the optimizer's step size (a learning-rate schedule); the optimizer's moments stay.
    fn set_learning_rate(&mut self, learning_rate: f32);

    /// Keep the parameters of layers `0..layers` (the first hidden layers) out of the
    /// following steps, whose optimizer moments still follow their gradients, so that a layer
    /// thawed later steps on warm moments (linear probing then fine-tuning, Kumar et al. 2022);
    /// 0 trains every layer. `false` when the backend cannot.
    fn set_frozen_layers(&mut self, _layers: usize) -> bool {
        false
    }

    /// Train the output layer as a dueling head (Wang et al. 2016): `Q = V + A - mean A`, the
    /// value and the advantages linear heads on the last hidden layer, so the parameters stay
    /// one plain output layer and only the steps change (`[dqn] dueling`); `false` turns it
    /// off. Resets nothing but the value head's moments. `false` when the backend cannot.
    fn set_dueling(&mut self, _on: bool) -> bool {
        false
    }

    /// Q-values of `obs` `[batch, n_in]` into `q` `[batch, n_out]`.
    fn forward(&mut self, obs: &[f32], batch: usize, q: &mut [f32]);

    /// One optimizer step on `loss` of the outputs for `obs` `[batch, n_in]` (the TD loss of DQN
    /// is [`TdLoss`](crate::TdLoss)). Returns what the loss reports, before the step.
    ///
    /// # Panics
    /// If `batch` is 0 or `obs` holds fewer rows, or a [`GradientSupport::OnePerRow`] loss names
    /// fewer than `batch` columns or one out of range.
    fn train_step(&mut self, obs: &[f32], batch: usize, loss: &dyn OutputLoss) -> f32;

    /// [`QNetwork::train_step`] that also writes the loss's gradient with respect to the
    /// inputs, before the step, into `d_inputs` `[batch, n_in]` (how `[dqn.recurrent]`'s GRU
    /// learns through the network); `None` when the backend cannot (nothing is stepped then).
    /// The network must have a hidden layer.
    fn train_step_with_input_gradient(
        &mut self,
        _obs: &[f32],
        _batch: usize,
        _loss: &dyn OutputLoss,
        _d_inputs: &mut [f32],
    ) -> Option<f32> {
        None
    }

    /// The optimizer's state, for a checkpoint; `None` when the backend cannot give it (the
    /// candle backend: its optimizers keep their moments to themselves).
    fn optimizer_state(&self) -> Option<OptimizerState> {
        None
    }

    /// Put back what [`QNetwork::optimizer_state`] gave (for a network of the same sizes and
    /// optimizer); `false` when the backend cannot, or the state's shapes differ.
    fn set_optimizer_state(&mut self, _state: &OptimizerState) -> bool {
        false
    }

    /// The global L2 norm of the last [`QNetwork::train_step`]'s gradients over all parameters,
    /// before clipping: what `torch.nn.utils.clip_grad_norm_` returns, whether or not
    /// [`OptimizerConfig::max_grad_norm`] is set. NaN before the first step.
    fn grad_norm(&self) -> f32;
}

/// An optimizer's state beside the parameters: Adam's step count and moments (RMSprop keeps
/// its mean squares in `moment2`; `moment1` is then zeros), shaped as the parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizerState {
    /// Adam steps taken (for bias correction).
    pub step: u64,
    /// Adam's first moments.
    pub moment1: MlpParams,
    /// Adam's second moments, or RMSprop's mean squares.
    pub moment2: MlpParams,
    /// A dueling head's value-head moments (`moment1`, `moment2`; its weights then its bias),
    /// `None` without one.
    pub value_moments: Option<[Vec<f32>; 2]>,
}

/// Which outputs of a batch an [`OutputLoss`] gives a gradient.
#[derive(Clone, Copy, Debug)]
pub enum GradientSupport<'a> {
    /// Every output: the gradient is `[batch, n_out]`.
    Dense,
    /// Output `columns[b]` of row `b` only (the taken action of a TD loss): the gradient is
    /// `[batch]`, and [`FastMlp`]'s output layer backward touches one row of weights per sample.
    OnePerRow(&'a [u32]),
}

/// What a training step minimizes: a loss of the network's outputs. The network computes the
/// outputs, the loss gives its value and its gradient with respect to them, the network
/// backpropagates that gradient and takes the optimizer step.
///
/// The TD loss of DQN ([`TdLoss`](crate::TdLoss)) and the distillation loss of knowledge fusion
/// implement it.
pub trait OutputLoss {
    /// Which outputs get a gradient.
    fn support(&self) -> GradientSupport<'_>;

    /// The loss of the outputs `q` `[batch, n_out]`, with its gradient with respect to them
    /// written into `grad`: `[batch, n_out]` for [`GradientSupport::Dense`], `[batch]`
    /// (`d loss / d q[b, columns[b]]`) for [`GradientSupport::OnePerRow`]. Returns the value
    /// to report.
    fn loss_and_gradient(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> f32;
}

/// Set flush-to-zero and denormals-are-zero for SSE/AVX arithmetic on the calling thread.
///
/// Adam's moments of dead ReLU units decay into subnormal floats, which x86 CPUs process slowly
/// (updates 1.1-1.8x slower). Call at the start of every training thread; results stay
/// deterministic (the same flags give the same bits). A no-op on other architectures.
pub fn set_flush_to_zero() {
    #[cfg(target_arch = "x86_64")]
    {
        const FLUSH_TO_ZERO: u32 = 1 << 15;
        const DENORMALS_ARE_ZERO: u32 = 1 << 6;
        let mut mxcsr: u32 = 0;
        // SAFETY: `stmxcsr`/`ldmxcsr` read and write the calling thread's SSE control register
        // from/to a valid local; setting FTZ and DAZ only changes how subnormals are rounded.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut mxcsr, options(nostack, preserves_flags));
            mxcsr |= FLUSH_TO_ZERO | DENORMALS_ARE_ZERO;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &mxcsr, options(nostack, preserves_flags));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn greedy_action_takes_first_max() {
        assert_eq!(greedy_action(&[1.0, 3.0, 3.0, 2.0]), 1);
        assert_eq!(greedy_action(&[5.0]), 0);
        assert_eq!(greedy_action(&[f32::NAN, 1.0, 0.5]), 1);
        assert_eq!(greedy_action(&[-1.0, f32::NAN, -0.5]), 2);
    }

    #[test]
    fn new_random_follows_pytorch_bounds() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let p = MlpParams::new_random(&[28, 64, 5], &mut rng);
        assert_eq!((p.n_inputs(), p.hidden(), p.n_outputs(), p.n_layers()), (28, &[64][..], 5, 2));
        assert_eq!(p.n_parameters(), 28 * 64 + 64 + 64 * 5 + 5);
        let b0 = 1.0 / 28f32.sqrt();
        assert!(p.weights(0).iter().chain(p.biases(0)).all(|w| w.abs() <= b0));
        assert!(p.weights(0).iter().any(|w| w.abs() > 0.9 * b0), "uses the whole range");
        assert!(p.weights(1).iter().all(|w| w.abs() <= 0.125));
        assert!(p.same_shape(&MlpParams::zeros(&[28, 64, 5])));
        assert!(!p.same_shape(&MlpParams::zeros(&[28, 32, 5])));
    }

    #[test]
    fn forward_matches_hand_computed_values() {
        // 2 -> 2 (ReLU) -> 1 by hand: h = relu([1*1 + 2*-1 + 0.5, 1*2 + 2*1 - 1]) = [0, 3],
        // q = 0*1 + 3*0.5 + 0.25 = 1.75.
        let p = MlpParams::new(
            vec![2, 2, 1],
            vec![vec![1.0, -1.0, 2.0, 1.0], vec![1.0, 0.5]],
            vec![vec![0.5, -1.0], vec![0.25]],
        )
        .unwrap();
        let mut scratch = ForwardScratch::new(p.sizes(), 1);
        let mut q = [0.0];
        forward(&p, &[1.0, 2.0], 1, &mut scratch, &mut q);
        assert_eq!(q, [1.75]);
    }

    #[test]
    fn optimizer_config_reads_partial_json() {
        let opt: OptimizerConfig =
            serde_json::from_str(r#"{"kind": "rmsprop", "loss": "huber", "max_grad_norm": 10.0}"#).unwrap();
        assert_eq!(opt.kind, OptimizerKind::RmsProp);
        assert_eq!(opt.loss, LossKind::Huber);
        assert_eq!(opt.max_grad_norm, Some(10.0));
        assert_eq!(opt.learning_rate, OptimizerConfig::default().learning_rate);
        assert!(serde_json::from_str::<OptimizerConfig>(r#"{"lr": 1.0}"#).is_err(), "unknown fields are refused");
    }

    #[test]
    fn flush_to_zero_flushes_subnormals() {
        let handle = std::thread::spawn(|| {
            set_flush_to_zero();
            let tiny = std::hint::black_box(f32::MIN_POSITIVE);
            std::hint::black_box(tiny) * std::hint::black_box(0.5f32)
        });
        let product = handle.join().expect("thread");
        if cfg!(target_arch = "x86_64") {
            assert_eq!(product, 0.0);
        }
    }
}
