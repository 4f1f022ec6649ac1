//! [`FastMlp`]: forward, backward and optimizer by hand, every buffer allocated at construction.

use super::kernels::{self, Isa};
use super::{DistillLoss, LossKind, MlpParams, OptimizerConfig, OptimizerKind, QNetwork};

/// The hand-written Q-network trainer (the default backend).
///
/// Forward and backward use the register-blocked kernels of this module (AVX2+FMA when the CPU
/// has them); the output layer's backward is sparse (only the taken action has a gradient).
/// [`QNetwork::train_step`] and [`QNetwork::forward`] never allocate and use no threads; the same
/// inputs give bit-identical parameters on a machine.
#[derive(Clone, Debug)]
pub struct FastMlp {
    params: MlpParams,
    opt: OptimizerConfig,
    isa: Isa,
    max_batch: usize,
    /// Adam steps taken since construction or [`QNetwork::set_params`] (for bias correction).
    step: u64,
    /// `weights_t[l]`: layer `l`'s weights transposed to `[in, out]` for the batched forward,
    /// refreshed after every change of the parameters (empty for layers that never use it).
    weights_t: Vec<Vec<f32>>,
    /// `activations[l]`: output of layer `l` (after ReLU for hidden layers), `[max_batch, sizes[l + 1]]`.
    activations: Vec<Vec<f32>>,
    /// `deltas[l]`: gradient of the loss w.r.t. the pre-activation of hidden layer `l`, `[max_batch, sizes[l + 1]]`.
    deltas: Vec<Vec<f32>>,
    /// `[batch]`: `d loss / d Q(obs_b)[actions_b]`.
    d_q: Vec<f32>,
    /// `[batch, n_out]`: d loss / d Q(obs_b) of the dense (distillation) loss.
    d_out: Vec<f32>,
    grad_weights: Vec<Vec<f32>>,
    grad_biases: Vec<Vec<f32>>,
    /// Adam first moments (unused by RMSprop), shaped as the parameters.
    moment1_weights: Vec<Vec<f32>>,
    moment1_biases: Vec<Vec<f32>>,
    /// Adam second moments / RMSprop mean squares, shaped as the parameters.
    moment2_weights: Vec<Vec<f32>>,
    moment2_biases: Vec<Vec<f32>>,
}

impl FastMlp {
    /// A trainer for `params` that takes batches of up to `max_batch` rows.
    ///
    /// # Panics
    /// If `params` is inconsistent (vector lengths not matching `sizes`) or `max_batch` is 0.
    pub fn new(params: MlpParams, opt: OptimizerConfig, max_batch: usize) -> FastMlp {
        params.assert_consistent();
        assert!(max_batch > 0, "FastMlp needs max_batch > 0");
        let isa = Isa::detect();
        let zeros_like = |v: &[Vec<f32>]| v.iter().map(|x| vec![0.0; x.len()]).collect::<Vec<_>>();
        let per_layer = |n_layers: usize| {
            params.sizes[1..=n_layers].iter().map(|&width| vec![0.0; width * max_batch]).collect::<Vec<_>>()
        };
        let weights_t = params
            .sizes
            .windows(2)
            .map(|pair| if uses_transposed(pair[1]) { vec![0.0; pair[0] * pair[1]] } else { Vec::new() })
            .collect();
        let mut net = FastMlp {
            isa,
            max_batch,
            step: 0,
            weights_t,
            activations: per_layer(params.n_layers()),
            deltas: per_layer(params.n_layers() - 1),
            d_q: vec![0.0; max_batch],
            d_out: vec![0.0; max_batch * params.n_outputs()],
            grad_weights: zeros_like(&params.weights),
            grad_biases: zeros_like(&params.biases),
            moment1_weights: zeros_like(&params.weights),
            moment1_biases: zeros_like(&params.biases),
            moment2_weights: zeros_like(&params.weights),
            moment2_biases: zeros_like(&params.biases),
            params,
            opt,
        };
        net.refresh_transposed();
        net
    }

    /// Recompute `weights_t` from the parameters.
    #[inline(always)]
    fn refresh_transposed(&mut self) {
        for (l, wt) in self.weights_t.iter_mut().enumerate() {
            if !wt.is_empty() {
                let (n_in, n_out) = (self.params.sizes[l], self.params.sizes[l + 1]);
                kernels::transpose(self.isa, &self.params.weights[l], n_out, n_in, wt);
            }
        }
    }

    /// The optimizer configuration.
    pub fn optimizer(&self) -> &OptimizerConfig {
        &self.opt
    }

    /// Change the learning rate of the following steps (for a schedule); the optimizer state is kept.
    pub fn set_learning_rate(&mut self, learning_rate: f32) {
        self.opt.learning_rate = learning_rate;
    }

    /// Largest batch [`QNetwork::train_step`] and [`QNetwork::forward`] accept.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// One optimizer step on the MSE over every output: `targets` is `[batch, n_out]` (the
    /// distillation loss of knowledge fusion, formula (6) of the paper). Returns the loss before
    /// the step. Never allocates; deterministic like [`QNetwork::train_step`].
    ///
    /// # Panics
    /// If `batch` is 0 or exceeds `max_batch`, or the slices are shorter than `batch` rows.
    pub fn train_step_dense(&mut self, obs: &[f32], targets: &[f32], batch: usize) -> f32 {
        self.train_step_distill(obs, targets, batch, DistillLoss::Mse)
    }

    /// [`FastMlp::train_step_dense`] with a choice of loss (see [`DistillLoss`]). Returns the
    /// MSE part of the loss before the step.
    ///
    /// # Panics
    /// As [`FastMlp::train_step_dense`].
    pub fn train_step_distill(&mut self, obs: &[f32], targets: &[f32], batch: usize, loss: DistillLoss) -> f32 {
        self.check_batch(obs, batch);
        assert!(batch > 0, "train_step_dense on an empty batch");
        let n_out = self.params.n_outputs();
        assert!(
            targets.len() >= batch * n_out,
            "targets hold {} values, {batch} rows of {n_out} need more",
            targets.len()
        );
        match self.isa {
            Isa::Portable => self.train_step_dense_impl(obs, targets, batch, loss),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 and FMA (detected at construction).
            Isa::Avx2Fma => unsafe { train_step_dense_avx2(self, obs, targets, batch, loss) },
        }
    }

    fn check_batch(&self, obs: &[f32], batch: usize) {
        assert!(batch <= self.max_batch, "batch of {batch} rows, FastMlp was built for at most {}", self.max_batch);
        let n_in = self.params.n_inputs();
        assert!(obs.len() >= batch * n_in, "obs holds {} values, {batch} rows of {n_in} need more", obs.len());
    }

    #[inline(always)]
    fn forward_impl(&mut self, obs: &[f32], batch: usize, q: &mut [f32]) {
        let n_layers = self.params.n_layers();
        for l in 0..n_layers - 1 {
            let (done, rest) = self.activations.split_at_mut(l);
            let input = if l == 0 { obs } else { &done[l - 1][..] };
            layer_forward(self.isa, &self.params, Some(&self.weights_t[l]), l, input, batch, &mut rest[0]);
        }
        let input = if n_layers == 1 { obs } else { &self.activations[n_layers - 2][..] };
        layer_forward(self.isa, &self.params, Some(&self.weights_t[n_layers - 1]), n_layers - 1, input, batch, q);
    }

    #[inline(always)]
    fn train_step_impl(&mut self, obs: &[f32], actions: &[u32], targets: &[f32], batch: usize) -> f32 {
        let n_layers = self.params.n_layers();
        let n_out = self.params.n_outputs();
        let last = n_layers - 1;

        // Forward, keeping every layer's output. activations[last]: [batch, n_out]
        let mut q = std::mem::take(&mut self.activations[last]);
        self.forward_impl(obs, batch, &mut q);

        // Loss and its gradient w.r.t. Q(obs_b)[actions_b]. d_q: [batch]
        let scale = 1.0 / batch as f32;
        let mut loss_sum = 0.0f32;
        for b in 0..batch {
            let td_error = q[b * n_out + actions[b] as usize] - targets[b];
            let (loss, grad) = match self.opt.loss {
                LossKind::Mse => (td_error * td_error, 2.0 * td_error),
                LossKind::Huber => huber(td_error, self.opt.huber_delta),
            };
            loss_sum += loss;
            self.d_q[b] = grad * scale;
        }
        self.activations[last] = q;

        // Backward through the output layer: one nonzero per row of dQ.
        let n_below = self.params.sizes[last];
        let grad_w = &mut self.grad_weights[last]; // [n_out, n_below]
        let grad_b = &mut self.grad_biases[last]; // [n_out]
        grad_w.fill(0.0);
        grad_b.fill(0.0);
        let below = if last == 0 { obs } else { &self.activations[last - 1][..] }; // [batch, n_below]
        for b in 0..batch {
            let (a, g) = (actions[b] as usize, self.d_q[b]);
            let x = &below[b * n_below..(b + 1) * n_below];
            for (gw, x) in grad_w[a * n_below..(a + 1) * n_below].iter_mut().zip(x) {
                *gw += g * x;
            }
            grad_b[a] += g;
        }
        if last > 0 {
            // deltas[last - 1] = (dQ W) * relu'(below): [batch, n_below]
            let w = &self.params.weights[last];
            let delta = &mut self.deltas[last - 1];
            for b in 0..batch {
                let (a, g) = (actions[b] as usize, self.d_q[b]);
                let w_row = &w[a * n_below..(a + 1) * n_below];
                let h = &below[b * n_below..(b + 1) * n_below];
                for ((d, w), h) in delta[b * n_below..(b + 1) * n_below].iter_mut().zip(w_row).zip(h) {
                    *d = if *h > 0.0 { g * w } else { 0.0 };
                }
            }
        }

        self.backward_hidden_and_step(obs, batch);
        loss_sum * scale
    }

    /// Regression on every output: one optimizer step on `mean over batch and outputs of
    /// (Q(obs_b)[a] - targets[b, a])^2` (`nn.MSELoss` on the whole output), as knowledge
    /// distillation trains a student. Returns the loss before the step.
    #[inline(always)]
    fn train_step_dense_impl(&mut self, obs: &[f32], targets: &[f32], batch: usize, loss: DistillLoss) -> f32 {
        let n_layers = self.params.n_layers();
        let n_out = self.params.n_outputs();
        let last = n_layers - 1;

        let mut q = std::mem::take(&mut self.activations[last]);
        self.forward_impl(obs, batch, &mut q);
        let scale = 1.0 / (batch * n_out) as f32;
        let mut loss_sum = 0.0f32;
        for ((d, q), t) in
            self.d_out[..batch * n_out].iter_mut().zip(&q[..batch * n_out]).zip(&targets[..batch * n_out])
        {
            let error = q - t;
            loss_sum += error * error;
            *d = 2.0 * error * scale;
        }
        if let DistillLoss::MseKl { weight, temperature } = loss {
            // + weight * KL(softmax(t / T) || softmax(q / T)) per row, averaged over the batch:
            // d/dq = weight * (softmax(q / T) - softmax(t / T)) / (T * batch).
            let factor = weight / (temperature * batch as f32);
            for ((d, q), t) in self.d_out[..batch * n_out]
                .chunks_exact_mut(n_out)
                .zip(q[..batch * n_out].chunks_exact(n_out))
                .zip(targets[..batch * n_out].chunks_exact(n_out))
            {
                let q_max = q.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
                let t_max = t.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
                let (mut q_sum, mut t_sum) = (0.0f32, 0.0f32);
                for (&q, &t) in q.iter().zip(t) {
                    q_sum += ((q - q_max) / temperature).exp();
                    t_sum += ((t - t_max) / temperature).exp();
                }
                for ((d, &q), &t) in d.iter_mut().zip(q).zip(t) {
                    let p_q = ((q - q_max) / temperature).exp() / q_sum;
                    let p_t = ((t - t_max) / temperature).exp() / t_sum;
                    *d += factor * (p_q - p_t);
                }
            }
        }
        self.activations[last] = q;

        // Output layer: grad_w = d_outᵀ below [n_out, n_below], grad_b = Σ_b d_out[b].
        let n_below = self.params.sizes[last];
        let below = if last == 0 { obs } else { &self.activations[last - 1][..] }; // [batch, n_below]
        let d_out = &self.d_out[..batch * n_out];
        kernels::gemm_nn(
            self.isa,
            (n_out, n_below, batch),
            d_out,
            (1, n_out),
            below,
            n_below,
            kernels::Epilogue::Store,
            &mut self.grad_weights[last],
            n_below,
        );
        let grad_b = &mut self.grad_biases[last];
        grad_b.fill(0.0);
        for row in d_out.chunks_exact(n_out) {
            for (g, d) in grad_b.iter_mut().zip(row) {
                *g += d;
            }
        }
        if last > 0 {
            // deltas[last - 1] = (d_out W) * relu'(below): [batch, n_below]
            kernels::gemm_nn(
                self.isa,
                (batch, n_below, n_out),
                d_out,
                (n_out, 1),
                &self.params.weights[last],
                n_below,
                kernels::Epilogue::ReluMask { h: below, ldh: n_below },
                &mut self.deltas[last - 1],
                n_below,
            );
        }
        self.backward_hidden_and_step(obs, batch);
        loss_sum * scale
    }

    /// Backward through the hidden layers from `deltas[last - 1]`, clip, take the optimizer step
    /// and refresh the transposed weights. The output layer's gradients must be in place.
    #[inline(always)]
    fn backward_hidden_and_step(&mut self, obs: &[f32], batch: usize) {
        let last = self.params.n_layers() - 1;
        // Backward through the hidden layers.
        for l in (0..last).rev() {
            let (n_in, n_out_l) = (self.params.sizes[l], self.params.sizes[l + 1]);
            let (deltas_below, deltas_here) = self.deltas.split_at_mut(l);
            let delta = &deltas_here[0][..batch * n_out_l]; // [batch, n_out_l]
            let x = if l == 0 { obs } else { &self.activations[l - 1][..] }; // [batch, n_in]
            // grad_w = deltaᵀ x: [n_out_l, n_in]
            kernels::gemm_nn(
                self.isa,
                (n_out_l, n_in, batch),
                delta,
                (1, n_out_l),
                x,
                n_in,
                kernels::Epilogue::Store,
                &mut self.grad_weights[l],
                n_in,
            );
            // grad_b = Σ_b delta[b]: [n_out_l]
            let grad_b = &mut self.grad_biases[l];
            grad_b.fill(0.0);
            for row in delta.chunks_exact(n_out_l) {
                for (g, d) in grad_b.iter_mut().zip(row) {
                    *g += d;
                }
            }
            if l > 0 {
                // deltas[l - 1] = (delta W) * relu'(x): [batch, n_in]
                kernels::gemm_nn(
                    self.isa,
                    (batch, n_in, n_out_l),
                    delta,
                    (n_out_l, 1),
                    &self.params.weights[l],
                    n_in,
                    kernels::Epilogue::ReluMask { h: x, ldh: n_in },
                    &mut deltas_below[l - 1],
                    n_in,
                );
            }
        }

        // Clip.
        if let Some(max_norm) = self.opt.max_grad_norm {
            let sum_sq: f32 = self.grad_weights.iter().chain(&self.grad_biases).map(|g| sum_of_squares(g)).sum();
            let clip_coef = max_norm / (sum_sq.sqrt() + 1e-6);
            if clip_coef < 1.0 {
                for g in self.grad_weights.iter_mut().chain(self.grad_biases.iter_mut()) {
                    for x in g.iter_mut() {
                        *x *= clip_coef;
                    }
                }
            }
        }

        // Optimizer step.
        let params = self.params.weights.iter_mut().chain(self.params.biases.iter_mut());
        let grads = self.grad_weights.iter().chain(&self.grad_biases);
        let moments = self.moment1_weights.iter_mut().chain(self.moment1_biases.iter_mut());
        let squares = self.moment2_weights.iter_mut().chain(self.moment2_biases.iter_mut());
        match self.opt.kind {
            OptimizerKind::Adam => {
                self.step += 1;
                let step = AdamStep::new(&self.opt, self.step);
                for (((p, g), m), v) in params.zip(grads).zip(moments).zip(squares) {
                    step.apply(p, g, m, v);
                }
            }
            OptimizerKind::RmsProp => {
                let step = RmsPropStep::new(&self.opt);
                for ((p, g), v) in params.zip(grads).zip(squares) {
                    step.apply(p, g, v);
                }
            }
        }
        self.refresh_transposed();
    }
}

impl QNetwork for FastMlp {
    fn params(&self) -> &MlpParams {
        &self.params
    }

    fn set_params(&mut self, params: &MlpParams) {
        self.params.assert_replaceable_by(params);
        for (dst, src) in self
            .params
            .weights
            .iter_mut()
            .chain(self.params.biases.iter_mut())
            .zip(params.weights.iter().chain(&params.biases))
        {
            dst.copy_from_slice(src);
        }
        for state in
            [&mut self.moment1_weights, &mut self.moment1_biases, &mut self.moment2_weights, &mut self.moment2_biases]
        {
            for x in state.iter_mut() {
                x.fill(0.0);
            }
        }
        self.step = 0;
        self.refresh_transposed();
    }

    fn forward(&mut self, obs: &[f32], batch: usize, q: &mut [f32]) {
        self.check_batch(obs, batch);
        let n_out = self.params.n_outputs();
        assert!(q.len() >= batch * n_out, "q holds {} values, {batch} rows of {n_out} need more", q.len());
        match self.isa {
            Isa::Portable => self.forward_impl(obs, batch, q),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 and FMA (detected at construction).
            Isa::Avx2Fma => unsafe { forward_avx2(self, obs, batch, q) },
        }
    }

    fn train_step(&mut self, obs: &[f32], actions: &[u32], targets: &[f32], batch: usize) -> f32 {
        self.check_batch(obs, batch);
        assert!(batch > 0, "train_step on an empty batch");
        assert!(actions.len() >= batch && targets.len() >= batch, "actions and targets need {batch} values");
        let n_out = self.params.n_outputs();
        if let Some(a) = actions[..batch].iter().find(|&&a| a as usize >= n_out) {
            panic!("action {a} out of range for {n_out} outputs");
        }
        match self.isa {
            Isa::Portable => self.train_step_impl(obs, actions, targets, batch),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 and FMA (detected at construction).
            Isa::Avx2Fma => unsafe { train_step_avx2(self, obs, actions, targets, batch) },
        }
    }
}

/// The same code as the portable path, compiled with AVX2 so the elementwise loops (optimizer,
/// gradients of the output layer) use 8 lanes. No FMA contraction happens outside the kernels,
/// so these loops give the same bits as the portable ones.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn train_step_avx2(net: &mut FastMlp, obs: &[f32], actions: &[u32], targets: &[f32], batch: usize) -> f32 {
    net.train_step_impl(obs, actions, targets, batch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn train_step_dense_avx2(net: &mut FastMlp, obs: &[f32], targets: &[f32], batch: usize, loss: DistillLoss) -> f32 {
    net.train_step_dense_impl(obs, targets, batch, loss)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn forward_avx2(net: &mut FastMlp, obs: &[f32], batch: usize, q: &mut [f32]) {
    net.forward_impl(obs, batch, q)
}

/// Batches from this size on run a layer as `X Wᵀ` from `[in, out]` weights (axpy form, no
/// horizontal sums) when those are at hand; smaller ones use dot products on `[out, in]` weights.
const TRANSPOSED_MIN_BATCH: usize = 4;

/// [`super::forward`] transposes weights itself from this batch size on (the transpose then
/// costs less than it saves).
const FREE_TRANSPOSED_MIN_BATCH: usize = 16;

/// Whether a layer with `n_out` outputs runs in axpy form for large batches (narrower layers,
/// such as the 5 Q-values, are faster as dot products).
fn uses_transposed(n_out: usize) -> bool {
    n_out >= 8
}

/// Layer `l` of `params` on `input` `[batch, sizes[l]]` into `output` `[batch, sizes[l + 1]]`,
/// with ReLU unless it is the last layer. `weights_t`: the layer's weights as `[in, out]`, if
/// available.
fn layer_forward(
    isa: Isa,
    params: &MlpParams,
    weights_t: Option<&[f32]>,
    l: usize,
    input: &[f32],
    batch: usize,
    output: &mut [f32],
) {
    let (n_in, n_out) = (params.sizes[l], params.sizes[l + 1]);
    let (bias, relu) = (&params.biases[l][..], l + 1 < params.n_layers());
    match weights_t {
        Some(wt) if batch >= TRANSPOSED_MIN_BATCH && uses_transposed(n_out) && !wt.is_empty() => {
            let epilogue = kernels::Epilogue::Bias { bias, relu };
            kernels::gemm_nn(isa, (batch, n_out, n_in), input, (n_in, 1), wt, n_out, epilogue, output, n_out);
        }
        _ => kernels::gemm_nt(
            isa,
            (batch, n_out, n_in),
            input,
            n_in,
            &params.weights[l],
            n_in,
            bias,
            relu,
            output,
            n_out,
        ),
    }
}

/// Room [`forward_layers`] needs to transpose the weights of the widest layer of `sizes`.
pub(super) fn transposed_scratch_len(sizes: &[usize]) -> usize {
    sizes.windows(2).filter(|p| uses_transposed(p[1])).map(|p| p[0] * p[1]).max().unwrap_or(0)
}

/// The forward of [`super::forward`]: hidden layer `l` writes `scratch[l % 2]`, the last layer
/// `q`. From [`FREE_TRANSPOSED_MIN_BATCH`] rows on, each wide layer's weights are first
/// transposed into `weights_t` (if it is large enough).
pub(super) fn forward_layers(
    isa: Isa,
    params: &MlpParams,
    obs: &[f32],
    batch: usize,
    scratch: [&mut [f32]; 2],
    weights_t: &mut [f32],
    q: &mut [f32],
) {
    let n_layers = params.n_layers();
    let [even, odd] = scratch;
    for l in 0..n_layers {
        let (n_in, n_out) = (params.sizes[l], params.sizes[l + 1]);
        let transposed =
            batch >= FREE_TRANSPOSED_MIN_BATCH && uses_transposed(n_out) && weights_t.len() >= n_in * n_out;
        let wt = if transposed {
            kernels::transpose(isa, &params.weights[l], n_out, n_in, weights_t);
            Some(&weights_t[..n_in * n_out])
        } else {
            None
        };
        let (previous, output): (&[f32], &mut [f32]) = if l % 2 == 0 { (odd, even) } else { (even, odd) };
        let input = if l == 0 { obs } else { previous };
        if l + 1 == n_layers {
            layer_forward(isa, params, wt, l, input, batch, q);
        } else {
            layer_forward(isa, params, wt, l, input, batch, output);
        }
    }
}

/// Huber loss (PyTorch `nn.HuberLoss`) of one error and its derivative.
fn huber(error: f32, delta: f32) -> (f32, f32) {
    if error.abs() < delta {
        (0.5 * error * error, error)
    } else {
        (delta * (error.abs() - 0.5 * delta), delta * error.signum())
    }
}

/// `Σ x²` with 32 independent partial sums (so it vectorizes and hides the add latency), in a
/// fixed order.
#[inline(always)]
fn sum_of_squares(x: &[f32]) -> f32 {
    const LANES: usize = 32;
    let mut acc = [0.0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (a, v) in acc.iter_mut().zip(chunk) {
            *a += v * v;
        }
    }
    for (a, v) in acc.iter_mut().zip(rest) {
        *a += v * v;
    }
    let mut width = LANES;
    while width > 1 {
        width /= 2;
        for i in 0..width {
            acc[i] += acc[i + width];
        }
    }
    acc[0]
}

/// One step of `torch.optim.Adam` (weight decay 0), constants precomputed.
struct AdamStep {
    beta1: f32,
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    /// `lr / (1 - beta1^t)`.
    step_size: f32,
    /// `1 / sqrt(1 - beta2^t)`.
    inv_bias_correction2_sqrt: f32,
    eps: f32,
}

impl AdamStep {
    fn new(opt: &OptimizerConfig, t: u64) -> AdamStep {
        let t = t.min(i32::MAX as u64) as i32;
        let bias_correction1 = 1.0 - f64::from(opt.adam_beta1).powi(t);
        let bias_correction2 = 1.0 - f64::from(opt.adam_beta2).powi(t);
        AdamStep {
            beta1: opt.adam_beta1,
            one_minus_beta1: (1.0 - f64::from(opt.adam_beta1)) as f32,
            beta2: opt.adam_beta2,
            one_minus_beta2: (1.0 - f64::from(opt.adam_beta2)) as f32,
            step_size: (f64::from(opt.learning_rate) / bias_correction1) as f32,
            inv_bias_correction2_sqrt: (1.0 / bias_correction2.sqrt()) as f32,
            eps: opt.adam_eps,
        }
    }

    #[inline(always)]
    fn apply(&self, params: &mut [f32], grads: &[f32], moment1: &mut [f32], moment2: &mut [f32]) {
        let n = params.len();
        let (grads, moment1, moment2) = (&grads[..n], &mut moment1[..n], &mut moment2[..n]);
        for i in 0..n {
            let g = grads[i];
            let m = self.beta1 * moment1[i] + self.one_minus_beta1 * g;
            let v = self.beta2 * moment2[i] + self.one_minus_beta2 * (g * g);
            moment1[i] = m;
            moment2[i] = v;
            // PyTorch divides by sqrt(1 - beta2^t); multiplying by the inverse saves a division.
            let denom = v.sqrt() * self.inv_bias_correction2_sqrt + self.eps;
            params[i] -= self.step_size * (m / denom);
        }
    }
}

/// One step of `torch.optim.RMSprop` (no momentum, not centered, weight decay 0).
struct RmsPropStep {
    alpha: f32,
    one_minus_alpha: f32,
    learning_rate: f32,
    eps: f32,
}

impl RmsPropStep {
    fn new(opt: &OptimizerConfig) -> RmsPropStep {
        RmsPropStep {
            alpha: opt.rmsprop_alpha,
            one_minus_alpha: (1.0 - f64::from(opt.rmsprop_alpha)) as f32,
            learning_rate: opt.learning_rate,
            eps: opt.rmsprop_eps,
        }
    }

    #[inline(always)]
    fn apply(&self, params: &mut [f32], grads: &[f32], square_avg: &mut [f32]) {
        let n = params.len();
        let (grads, square_avg) = (&grads[..n], &mut square_avg[..n]);
        for i in 0..n {
            let g = grads[i];
            let v = self.alpha * square_avg[i] + self.one_minus_alpha * (g * g);
            square_avg[i] = v;
            params[i] -= self.learning_rate * (g / (v.sqrt() + self.eps));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn portable_and_simd_paths_agree() {
        if Isa::detect() == Isa::Portable {
            return;
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for hidden in [&[64, 64][..], &[20, 7], &[]] {
            let mut sizes = vec![28];
            sizes.extend_from_slice(hidden);
            sizes.push(5);
            let params = MlpParams::new_random(&sizes, &mut rng);
            let opt = OptimizerConfig { max_grad_norm: Some(1.0), ..OptimizerConfig::default() };
            let mut simd = FastMlp::new(params.clone(), opt.clone(), 33);
            let mut portable = FastMlp::new(params, opt, 33);
            portable.isa = Isa::Portable;
            for _ in 0..10 {
                let obs: Vec<f32> = (0..33 * 28).map(|_| rng.random_range(-1.0..1.0)).collect();
                let actions: Vec<u32> = (0..33).map(|_| rng.random_range(0..5)).collect();
                let targets: Vec<f32> = (0..33).map(|_| rng.random_range(-2.0..2.0)).collect();
                let a = simd.train_step(&obs, &actions, &targets, 33);
                let b = portable.train_step(&obs, &actions, &targets, 33);
                assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{hidden:?}: loss {a} vs {b}");
            }
            let pairs = simd
                .params
                .weights
                .iter()
                .chain(&simd.params.biases)
                .flatten()
                .zip(portable.params.weights.iter().chain(&portable.params.biases).flatten());
            for (a, b) in pairs {
                assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "{hidden:?}: {a} vs {b}");
            }
        }
    }

    /// The dense MSE over all outputs equals the TD-style MSE with every (row, action) pair as a
    /// row of its own: same loss, same step.
    #[test]
    fn dense_step_equals_sparse_step_on_every_action() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for hidden in [&[64, 64][..], &[12], &[]] {
            let mut sizes = vec![28];
            sizes.extend_from_slice(hidden);
            sizes.push(5);
            let params = MlpParams::new_random(&sizes, &mut rng);
            let opt = OptimizerConfig { loss: LossKind::Mse, ..OptimizerConfig::default() };
            let (batch, n_out) = (16, 5);
            let mut dense = FastMlp::new(params.clone(), opt.clone(), batch);
            let mut sparse = FastMlp::new(params, opt, batch * n_out);
            for _ in 0..5 {
                let obs: Vec<f32> = (0..batch * 28).map(|_| rng.random_range(-1.0..1.0)).collect();
                let targets: Vec<f32> = (0..batch * n_out).map(|_| rng.random_range(-2.0..2.0)).collect();
                let repeated: Vec<f32> =
                    obs.chunks(28).flat_map(|row| (0..n_out).flat_map(move |_| row.to_vec())).collect();
                let actions: Vec<u32> = (0..batch * n_out).map(|i| (i % n_out) as u32).collect();
                let a = dense.train_step_dense(&obs, &targets, batch);
                let b = sparse.train_step(&repeated, &actions, &targets, batch * n_out);
                assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{hidden:?}: loss {a} vs {b}");
            }
            let pairs = dense
                .params
                .weights
                .iter()
                .chain(&dense.params.biases)
                .flatten()
                .zip(sparse.params.weights.iter().chain(&sparse.params.biases).flatten());
            for (a, b) in pairs {
                assert!((a - b).abs() <= 1e-4 * b.abs().max(1e-2), "{hidden:?}: {a} vs {b}");
            }
        }
    }

    /// The gradient the KL term adds is that of `weight x mean_b KL(softmax(t/T) || softmax(q/T))`
    /// (plus the MSE's), by central differences in f64.
    #[test]
    fn distill_loss_gradient_matches_finite_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let params = MlpParams::new_random(&[28, 12, 5], &mut rng);
        let (batch, n_out) = (4, 5);
        let obs: Vec<f32> = (0..batch * 28).map(|_| rng.random_range(-1.0..1.0)).collect();
        let targets: Vec<f32> = (0..batch * n_out).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (weight, temperature) = (2.0f32, 0.3f32);
        let mut net = FastMlp::new(params, OptimizerConfig::default(), batch);
        let mut q = vec![0.0f32; batch * n_out];
        net.forward(&obs, batch, &mut q);
        net.train_step_distill(&obs, &targets, batch, DistillLoss::MseKl { weight, temperature });
        let softmax = |v: &[f64]| -> Vec<f64> {
            let max = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = v.iter().map(|x| ((x - max) / f64::from(temperature)).exp()).collect();
            let sum: f64 = e.iter().sum();
            e.iter().map(|x| x / sum).collect()
        };
        let loss = |q: &[f64]| -> f64 {
            let t: Vec<f64> = targets.iter().map(|&t| f64::from(t)).collect();
            let mse = q.iter().zip(&t).map(|(q, t)| (q - t).powi(2)).sum::<f64>() / (batch * n_out) as f64;
            let kl: f64 = q
                .chunks(n_out)
                .zip(t.chunks(n_out))
                .map(|(q, t)| {
                    let (p_q, p_t) = (softmax(q), softmax(t));
                    p_t.iter().zip(&p_q).map(|(a, b)| a * (a / b).ln()).sum::<f64>()
                })
                .sum::<f64>()
                / batch as f64;
            mse + f64::from(weight) * kl
        };
        let q: Vec<f64> = q.iter().map(|&v| f64::from(v)).collect();
        for i in 0..batch * n_out {
            let h = 1e-5;
            let (mut up, mut down) = (q.clone(), q.clone());
            up[i] += h;
            down[i] -= h;
            let numeric = (loss(&up) - loss(&down)) / (2.0 * h);
            let analytic = f64::from(net.d_out[i]);
            assert!(
                (numeric - analytic).abs() <= 1e-4 * numeric.abs().max(1e-2),
                "output {i}: {analytic} vs {numeric}"
            );
        }
    }

    #[test]
    fn huber_matches_pytorch() {
        // torch.nn.HuberLoss(delta=1.0): 0.5 x^2 inside, |x| - 0.5 outside.
        assert_eq!(huber(0.5, 1.0), (0.125, 0.5));
        assert_eq!(huber(-3.0, 1.0), (2.5, -1.0));
        assert_eq!(huber(3.0, 2.0), (4.0, 2.0));
    }

    #[test]
    fn sum_of_squares_sums() {
        let x: Vec<f32> = (0..37).map(|i| i as f32).collect();
        assert_eq!(sum_of_squares(&x), (0..37).map(|i| (i * i) as f32).sum::<f32>());
    }
}
