//! [`FastMlp`]: forward, backward and optimizer by hand, every buffer allocated at construction.

mod dueling;
mod inputs;

use super::kernels::{self, Epilogue, Isa, Mat, MatMut};
use super::optim::{AdamStep, RmsPropStep};
use super::{GradientSupport, MlpParams, OptimizerConfig, OptimizerKind, OptimizerState, OutputLoss, QNetwork};

/// The hand-written Q-network trainer (the default backend).
///
/// Forward and backward use the register-blocked kernels of this module (AVX2+FMA when the CPU
/// has them); for a loss with [`GradientSupport::OnePerRow`] (the TD loss) the output layer's
/// backward is sparse (only the taken action has a gradient). [`FastMlp::train_step_with`] and
/// [`QNetwork::forward`] never allocate and use no threads; the same inputs give bit-identical
/// parameters on a machine.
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
    /// The loss's gradient w.r.t. the outputs: `[batch, n_out]` (dense) or `[batch]` (one per row).
    d_out: Vec<f32>,
    grad_weights: Vec<Vec<f32>>,
    grad_biases: Vec<Vec<f32>>,
    /// Whether a step ran, so the gradient buffers hold its gradients ([`QNetwork::grad_norm`]).
    stepped: bool,
    /// The last step's gradient norm before clipping, when clipping computed it.
    clipped_norm: Option<f32>,
    /// Adam first moments (unused by RMSprop), shaped as the parameters.
    moment1_weights: Vec<Vec<f32>>,
    moment1_biases: Vec<Vec<f32>>,
    /// Adam second moments / RMSprop mean squares, shaped as the parameters.
    moment2_weights: Vec<Vec<f32>>,
    moment2_biases: Vec<Vec<f32>>,
    /// Layers `0..frozen_layers` keep their parameters; their optimizer moments still track
    /// their gradients ([`QNetwork::set_frozen_layers`]).
    frozen_layers: usize,
    /// The output layer learns as a dueling head ([`QNetwork::set_dueling`]).
    dueling: Option<dueling::Dueling>,
}

impl FastMlp {
    /// A trainer for `params` that takes batches of up to `max_batch` rows.
    ///
    /// # Panics
    /// If `max_batch` is 0.
    pub fn new(params: MlpParams, opt: OptimizerConfig, max_batch: usize) -> FastMlp {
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
            d_out: vec![0.0; max_batch * params.n_outputs()],
            grad_weights: zeros_like(&params.weights),
            grad_biases: zeros_like(&params.biases),
            stepped: false,
            clipped_norm: None,
            moment1_weights: zeros_like(&params.weights),
            moment1_biases: zeros_like(&params.biases),
            moment2_weights: zeros_like(&params.weights),
            moment2_biases: zeros_like(&params.biases),
            frozen_layers: 0,
            dueling: None,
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

    /// Largest batch [`FastMlp::train_step_with`] and [`QNetwork::forward`] accept.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// One optimizer step on `loss` of the outputs for `obs` `[batch, n_in]`; returns what the
    /// loss reports, before the step. [`QNetwork::train_step`] with the loss's type known, so
    /// its gradient is compiled into (and inlined in) the AVX2 path. Never allocates.
    ///
    /// # Panics
    /// If `batch` is 0 or exceeds `max_batch`, `obs` holds fewer rows, or a
    /// [`GradientSupport::OnePerRow`] loss names fewer than `batch` columns or one out of range.
    pub fn train_step_with<L: OutputLoss + ?Sized>(&mut self, obs: &[f32], batch: usize, loss: &L) -> f32 {
        self.check_batch(obs, batch);
        assert!(batch > 0, "train_step on an empty batch");
        if let GradientSupport::OnePerRow(columns) = loss.support() {
            check_columns(columns, batch, self.params.n_outputs());
        }
        match self.isa {
            Isa::Portable => self.train_step_and_update(obs, batch, loss),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 and FMA (detected at construction).
            Isa::Avx2Fma => unsafe { train_step_avx2(self, obs, batch, loss) },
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

    /// Forward, the loss's gradient and backward into the gradient buffers (no step).
    #[inline(always)]
    fn gradient_impl<L: OutputLoss + ?Sized>(&mut self, obs: &[f32], batch: usize, loss: &L) -> f32 {
        let n_out = self.params.n_outputs();
        let last = self.params.n_layers() - 1;

        // Forward, keeping every layer's output. activations[last]: [batch, n_out]
        let mut q = std::mem::take(&mut self.activations[last]);
        self.forward_impl(obs, batch, &mut q);

        // The loss and its gradient w.r.t. the outputs. d_out: [batch, n_out] or [batch]
        let support = loss.support();
        let grad_len = match support {
            GradientSupport::Dense => batch * n_out,
            GradientSupport::OnePerRow(_) => batch,
        };
        let value = loss.loss_and_gradient(&q[..batch * n_out], batch, n_out, &mut self.d_out[..grad_len]);
        self.activations[last] = q;

        // Backward.
        match support {
            GradientSupport::OnePerRow(columns) => self.backward_output_one_per_row(obs, &columns[..batch], batch),
            GradientSupport::Dense => self.backward_output_dense(obs, batch),
        }
        self.backward_hidden(obs, batch);
        value
    }

    #[inline(always)]
    fn train_step_and_update<L: OutputLoss + ?Sized>(&mut self, obs: &[f32], batch: usize, loss: &L) -> f32 {
        let value = self.gradient_impl(obs, batch, loss);
        self.step_on_gradients_impl();
        value
    }

    /// Forward and backward of `loss` on `obs` `[batch, n_in]`, the gradients left in this
    /// network's buffers and no optimizer step: one shard of a data-parallel step, whose
    /// gradients [`FastMlp::add_gradients`] sums and [`FastMlp::step_on_gradients`] applies.
    /// Returns what the loss reports. Never allocates.
    ///
    /// # Panics
    /// As [`FastMlp::train_step_with`].
    pub fn gradient_with<L: OutputLoss + ?Sized>(&mut self, obs: &[f32], batch: usize, loss: &L) -> f32 {
        self.check_batch(obs, batch);
        assert!(batch > 0, "gradient on an empty batch");
        if let GradientSupport::OnePerRow(columns) = loss.support() {
            check_columns(columns, batch, self.params.n_outputs());
        }
        match self.isa {
            Isa::Portable => self.gradient_impl(obs, batch, loss),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 and FMA (detected at construction).
            Isa::Avx2Fma => unsafe { gradient_avx2(self, obs, batch, loss) },
        }
    }

    /// Replace this network's gradients by `other`'s (`add: false`) or add `other`'s to them
    /// elementwise (`add: true`), in the parameters' order. Summing shards one after the other
    /// in a fixed order gives the same bits whatever thread computed each.
    ///
    /// # Panics
    /// If the networks' layer sizes differ.
    pub fn add_gradients(&mut self, other: &FastMlp, add: bool) {
        assert_eq!(self.params.sizes, other.params.sizes, "add_gradients of networks of different sizes");
        let targets = self.grad_weights.iter_mut().chain(self.grad_biases.iter_mut());
        for (dst, src) in targets.zip(other.grad_weights.iter().chain(&other.grad_biases)) {
            if add {
                dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
            } else {
                dst.copy_from_slice(src);
            }
        }
    }

    /// Clip (if configured) and take one optimizer step on the gradients in the buffers (left
    /// by [`FastMlp::gradient_with`] and [`FastMlp::add_gradients`]).
    pub fn step_on_gradients(&mut self) {
        match self.isa {
            Isa::Portable => self.step_on_gradients_impl(),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 and FMA (detected at construction).
            Isa::Avx2Fma => unsafe { step_avx2(self) },
        }
    }

    /// Take `other`'s parameters (and transposed weights), keeping this network's optimizer
    /// state: how a shard's worker follows the network that steps.
    ///
    /// # Panics
    /// If the networks' layer sizes differ.
    pub fn copy_params_from(&mut self, other: &FastMlp) {
        assert_eq!(self.params.sizes, other.params.sizes, "copy_params_from a network of different sizes");
        for (dst, src) in self.params.tensors_mut().zip(other.params.tensors()) {
            dst.copy_from_slice(src);
        }
        for (dst, src) in self.weights_t.iter_mut().zip(&other.weights_t) {
            dst.copy_from_slice(src);
        }
    }

    /// The output layer's gradients and `deltas[last - 1]` from `d_out` `[batch]`, the gradient
    /// of output `columns[b]` of each row: one nonzero per row.
    #[inline(always)]
    fn backward_output_one_per_row(&mut self, obs: &[f32], columns: &[u32], batch: usize) {
        let last = self.params.n_layers() - 1;
        let n_below = self.params.sizes[last];
        let grad_w = &mut self.grad_weights[last]; // [n_out, n_below]
        let grad_b = &mut self.grad_biases[last]; // [n_out]
        grad_w.fill(0.0);
        grad_b.fill(0.0);
        let below = if last == 0 { obs } else { &self.activations[last - 1][..] }; // [batch, n_below]
        for b in 0..batch {
            let (a, g) = (columns[b] as usize, self.d_out[b]);
            let x = &below[b * n_below..(b + 1) * n_below];
            for (gw, x) in grad_w[a * n_below..(a + 1) * n_below].iter_mut().zip(x) {
                *gw += g * x;
            }
            grad_b[a] += g;
        }
        if last > 0 {
            // deltas[last - 1] = (d_out W) * relu'(below): [batch, n_below]
            let w = &self.params.weights[last];
            let delta = &mut self.deltas[last - 1];
            for b in 0..batch {
                let (a, g) = (columns[b] as usize, self.d_out[b]);
                let w_row = &w[a * n_below..(a + 1) * n_below];
                let h = &below[b * n_below..(b + 1) * n_below];
                for ((d, w), h) in delta[b * n_below..(b + 1) * n_below].iter_mut().zip(w_row).zip(h) {
                    *d = if *h > 0.0 { g * w } else { 0.0 };
                }
            }
        }
    }

    /// The output layer's gradients and `deltas[last - 1]` from `d_out` `[batch, n_out]`.
    #[inline(always)]
    fn backward_output_dense(&mut self, obs: &[f32], batch: usize) {
        let last = self.params.n_layers() - 1;
        let (n_below, n_out) = (self.params.sizes[last], self.params.sizes[last + 1]);
        let below = if last == 0 { obs } else { &self.activations[last - 1][..] }; // [batch, n_below]
        let d_out = Mat::row_major(&self.d_out, batch, n_out);
        let (grad_w, grad_b) = (&mut self.grad_weights[last], &mut self.grad_biases[last]);
        layer_gradients(self.isa, d_out, Mat::row_major(below, batch, n_below), grad_w, grad_b);
        if last > 0 {
            // deltas[last - 1] = (d_out W) * relu'(below): [batch, n_below]
            let w = Mat::row_major(&self.params.weights[last], n_out, n_below);
            let mask = Epilogue::ReluMask { h: below, ldh: n_below };
            kernels::gemm_nn(self.isa, d_out, w, mask, MatMut::row_major(&mut self.deltas[last - 1], batch, n_below));
        }
    }

    /// Backward through the hidden layers from `deltas[last - 1]`. The output layer's gradients
    /// must be in place.
    #[inline(always)]
    fn backward_hidden(&mut self, obs: &[f32], batch: usize) {
        let last = self.params.n_layers() - 1;
        for l in (0..last).rev() {
            let (n_in, n_out_l) = (self.params.sizes[l], self.params.sizes[l + 1]);
            let (deltas_below, deltas_here) = self.deltas.split_at_mut(l);
            let delta = Mat::row_major(&deltas_here[0], batch, n_out_l); // [batch, n_out_l]
            let x = if l == 0 { obs } else { &self.activations[l - 1][..] }; // [batch, n_in]
            let (grad_w, grad_b) = (&mut self.grad_weights[l], &mut self.grad_biases[l]);
            layer_gradients(self.isa, delta, Mat::row_major(x, batch, n_in), grad_w, grad_b);
            if l > 0 {
                // deltas[l - 1] = (delta W) * relu'(x): [batch, n_in]
                let w = Mat::row_major(&self.params.weights[l], n_out_l, n_in);
                let mask = Epilogue::ReluMask { h: x, ldh: n_in };
                kernels::gemm_nn(self.isa, delta, w, mask, MatMut::row_major(&mut deltas_below[l - 1], batch, n_in));
            }
        }
    }

    /// Clip, take the optimizer step and refresh the transposed weights.
    #[inline(always)]
    fn step_on_gradients_impl(&mut self) {
        self.clip_gradients();
        self.optimizer_step();
        self.refresh_transposed();
    }

    /// `Σ g²` over every gradient.
    #[inline(always)]
    fn gradient_sum_of_squares(&self) -> f32 {
        self.grad_weights.iter().chain(&self.grad_biases).map(|g| sum_of_squares(g)).sum()
    }

    /// `torch.nn.utils.clip_grad_norm_` over all gradients, if configured, keeping the norm it
    /// computes for [`QNetwork::grad_norm`]. Without clipping the norm is not computed here: the
    /// pass over the gradients costs 3-4% of an update, so `grad_norm` computes it when asked.
    #[inline(always)]
    fn clip_gradients(&mut self) {
        self.stepped = true;
        if let Some(max_norm) = self.opt.max_grad_norm {
            let norm = self.gradient_sum_of_squares().sqrt();
            self.clipped_norm = Some(norm);
            let clip_coef = max_norm / (norm + 1e-6);
            if clip_coef < 1.0 {
                for g in self.grad_weights.iter_mut().chain(self.grad_biases.iter_mut()) {
                    for x in g.iter_mut() {
                        *x *= clip_coef;
                    }
                }
            }
        }
    }

    /// One step of the configured optimizer on every parameter, but for the frozen layers'
    /// parameters, whose moments alone take the step.
    #[inline(always)]
    fn optimizer_step(&mut self) {
        let frozen = self.frozen_layers;
        let n_layers = self.params.n_layers();
        let params = self.params.weights.iter_mut().chain(self.params.biases.iter_mut());
        let grads = self.grad_weights.iter().chain(&self.grad_biases);
        let moments = self.moment1_weights.iter_mut().chain(self.moment1_biases.iter_mut());
        let squares = self.moment2_weights.iter_mut().chain(self.moment2_biases.iter_mut());
        // Tensor `i` is layer `i % n_layers`'s weights, then its biases; a dueling head steps
        // on the output layer's below.
        let last = n_layers - 1;
        let plain = |i: &usize| !(self.dueling.is_some() && i % n_layers == last);
        let tensors = params.zip(grads).zip(moments).zip(squares).enumerate().filter(|(i, _)| plain(i));
        match self.opt.kind {
            OptimizerKind::Adam => {
                self.step += 1;
                let step = AdamStep::new(&self.opt, self.step);
                for (i, (((p, g), m), v)) in tensors {
                    step.apply(p, g, m, v, i % n_layers >= frozen);
                }
                self.dueling_step(&mut |p, g, m, v| step.apply(p, g, m, v, true));
            }
            OptimizerKind::RmsProp => {
                let step = RmsPropStep::new(&self.opt);
                for (i, (((p, g), _), v)) in tensors {
                    step.apply(p, g, v, i % n_layers >= frozen);
                }
                self.dueling_step(&mut |p, g, _, v| step.apply(p, g, v, true));
            }
        }
    }

    /// The dueling head's step on the output layer, when it is on.
    #[inline(always)]
    fn dueling_step(&mut self, apply: &mut dueling::Apply<'_>) {
        let Some(head) = self.dueling.as_mut() else { return };
        let last = self.params.n_layers() - 1;
        head.step(
            apply,
            (&mut self.params.weights[last], &mut self.params.biases[last]),
            (&self.grad_weights[last], &self.grad_biases[last]),
            (&mut self.moment1_weights[last], &mut self.moment2_weights[last]),
            (&mut self.moment1_biases[last], &mut self.moment2_biases[last]),
        );
    }
}

/// Layer gradients from `delta` `[batch, out]` (the loss's gradient w.r.t. the layer's
/// pre-activations) and the layer's input `x` `[batch, in]`: `grad_w = deltaᵀ x` `[out, in]`,
/// `grad_b = Σ_b delta[b]` `[out]`.
#[inline(always)]
fn layer_gradients(isa: Isa, delta: Mat<'_>, x: Mat<'_>, grad_w: &mut [f32], grad_b: &mut [f32]) {
    let (n_in, n_out) = (x.cols, delta.cols);
    kernels::gemm_nn(isa, delta.t(), x, Epilogue::Store, MatMut::row_major(grad_w, n_out, n_in));
    grad_b.fill(0.0);
    for row in delta.data[..delta.rows * n_out].chunks_exact(n_out) {
        for (g, d) in grad_b.iter_mut().zip(row) {
            *g += d;
        }
    }
}

/// Panics unless `columns` names an output below `n_out` for each of the `batch` rows.
fn check_columns(columns: &[u32], batch: usize, n_out: usize) {
    assert!(columns.len() >= batch, "the loss names {} columns for {batch} rows", columns.len());
    if let Some(a) = columns[..batch].iter().find(|&&a| a as usize >= n_out) {
        panic!("action {a} out of range for {n_out} outputs");
    }
}

impl QNetwork for FastMlp {
    fn params(&self) -> &MlpParams {
        &self.params
    }

    fn set_learning_rate(&mut self, learning_rate: f32) {
        FastMlp::set_learning_rate(self, learning_rate);
    }

    fn set_frozen_layers(&mut self, layers: usize) -> bool {
        self.frozen_layers = layers.min(self.params.n_layers());
        true
    }

    fn set_params(&mut self, params: &MlpParams) {
        self.params.assert_replaceable_by(params);
        for (dst, src) in self.params.tensors_mut().zip(params.tensors()) {
            dst.copy_from_slice(src);
        }
        for state in
            [&mut self.moment1_weights, &mut self.moment1_biases, &mut self.moment2_weights, &mut self.moment2_biases]
        {
            for x in state.iter_mut() {
                x.fill(0.0);
            }
        }
        if let Some(head) = self.dueling.as_mut() {
            head.reset();
        }
        self.step = 0;
        self.refresh_transposed();
    }

    fn set_dueling(&mut self, on: bool) -> bool {
        let (n_out, n_below) = (self.params.n_outputs(), self.params.sizes[self.params.n_layers() - 1]);
        self.dueling = on.then(|| dueling::Dueling::new(n_out, n_below));
        true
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

    fn train_step(&mut self, obs: &[f32], batch: usize, loss: &dyn OutputLoss) -> f32 {
        self.train_step_with(obs, batch, loss)
    }

    fn train_step_with_input_gradient(
        &mut self,
        x: &[f32],
        b: usize,
        l: &dyn OutputLoss,
        d: &mut [f32],
    ) -> Option<f32> {
        Some(self.step_with_input_gradient(x, b, l, d))
    }

    fn optimizer_state(&self) -> Option<OptimizerState> {
        let sizes = self.params.sizes().to_vec();
        let moments = |weights: &[Vec<f32>], biases: &[Vec<f32>]| {
            MlpParams::new(sizes.clone(), weights.to_vec(), biases.to_vec())
                .expect("moments are shaped as the parameters")
        };
        Some(OptimizerState {
            step: self.step,
            moment1: moments(&self.moment1_weights, &self.moment1_biases),
            moment2: moments(&self.moment2_weights, &self.moment2_biases),
            value_moments: self.dueling.as_ref().map(|head| [head.moment1.clone(), head.moment2.clone()]),
        })
    }

    fn set_optimizer_state(&mut self, state: &OptimizerState) -> bool {
        if !(state.moment1.same_shape(&self.params) && state.moment2.same_shape(&self.params)) {
            return false;
        }
        match (self.dueling.as_mut(), &state.value_moments) {
            (Some(head), Some([m1, m2])) if m1.len() == head.moment1.len() && m2.len() == head.moment2.len() => {
                head.moment1.copy_from_slice(m1);
                head.moment2.copy_from_slice(m2);
            }
            (None, None) => {}
            _ => return false,
        }
        let targets = self.moment1_weights.iter_mut().chain(self.moment1_biases.iter_mut());
        for (dst, src) in targets.zip(state.moment1.tensors()) {
            dst.copy_from_slice(src);
        }
        let targets = self.moment2_weights.iter_mut().chain(self.moment2_biases.iter_mut());
        for (dst, src) in targets.zip(state.moment2.tensors()) {
            dst.copy_from_slice(src);
        }
        self.step = state.step;
        true
    }

    /// The buffers keep the last step's gradients: clipped ones when clipping is on, whose norm
    /// before clipping was kept; otherwise their norm is computed now, a pass over them.
    fn grad_norm(&self) -> f32 {
        match (self.stepped, self.clipped_norm) {
            (false, _) => f32::NAN,
            (true, Some(norm)) => norm,
            (true, None) => self.gradient_sum_of_squares().sqrt(),
        }
    }
}

/// The same code as the portable path, compiled with AVX2 so the elementwise loops (optimizer,
/// gradients of the output layer, a loss whose type is known here) use 8 lanes. No FMA
/// contraction happens outside the kernels, so these loops give the same bits as the portable ones.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn train_step_avx2<L: OutputLoss + ?Sized>(net: &mut FastMlp, obs: &[f32], batch: usize, loss: &L) -> f32 {
    net.train_step_and_update(obs, batch, loss)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gradient_avx2<L: OutputLoss + ?Sized>(net: &mut FastMlp, obs: &[f32], batch: usize, loss: &L) -> f32 {
    net.gradient_impl(obs, batch, loss)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn step_avx2(net: &mut FastMlp) {
    net.step_on_gradients_impl()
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
    let (x, y) = (Mat::row_major(input, batch, n_in), MatMut::row_major(output, batch, n_out));
    match weights_t {
        Some(wt) if batch >= TRANSPOSED_MIN_BATCH && uses_transposed(n_out) && !wt.is_empty() => {
            kernels::gemm_nn(isa, x, Mat::row_major(wt, n_in, n_out), Epilogue::Bias { bias, relu }, y);
        }
        _ => kernels::gemm_nt(isa, x, Mat::row_major(&params.weights[l], n_out, n_in), bias, relu, y),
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// `mean_b (q[b, columns[b]] - targets[b])²`, a gradient on one output per row (DQN's MSE
    /// TD loss, which lives in `dqn.rs`).
    struct OneOutputMse<'a> {
        columns: &'a [u32],
        targets: &'a [f32],
    }

    impl OutputLoss for OneOutputMse<'_> {
        fn support(&self) -> GradientSupport<'_> {
            GradientSupport::OnePerRow(self.columns)
        }

        fn loss_and_gradient(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> f32 {
            let mut sum = 0.0;
            for b in 0..batch {
                let error = q[b * n_out + self.columns[b] as usize] - self.targets[b];
                sum += error * error;
                grad[b] = 2.0 * error / batch as f32;
            }
            sum / batch as f32
        }
    }

    /// `mean over rows and outputs of (q - targets)²`, a gradient on every output.
    struct EveryOutputMse<'a> {
        targets: &'a [f32],
    }

    impl OutputLoss for EveryOutputMse<'_> {
        fn support(&self) -> GradientSupport<'_> {
            GradientSupport::Dense
        }

        fn loss_and_gradient(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> f32 {
            let scale = 1.0 / (batch * n_out) as f32;
            let mut sum = 0.0;
            for ((g, q), t) in grad.iter_mut().zip(q).zip(self.targets) {
                sum += (q - t) * (q - t);
                *g = 2.0 * (q - t) * scale;
            }
            sum * scale
        }
    }

    fn sizes(hidden: &[usize]) -> Vec<usize> {
        let mut sizes = vec![28];
        sizes.extend_from_slice(hidden);
        sizes.push(5);
        sizes
    }

    fn assert_params_close(a: &FastMlp, b: &FastMlp, tolerance: f32, floor: f32, what: &str) {
        for (x, y) in a.params.tensors().flatten().zip(b.params.tensors().flatten()) {
            assert!((x - y).abs() <= tolerance * y.abs().max(floor), "{what}: {x} vs {y}");
        }
    }

    #[test]
    fn portable_and_simd_paths_agree() {
        if Isa::detect() == Isa::Portable {
            return;
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for hidden in [&[64, 64][..], &[20, 7], &[]] {
            let params = MlpParams::new_random(&sizes(hidden), &mut rng);
            let opt = OptimizerConfig { max_grad_norm: Some(1.0), ..OptimizerConfig::default() };
            let mut simd = FastMlp::new(params.clone(), opt.clone(), 33);
            let mut portable = FastMlp::new(params, opt, 33);
            portable.isa = Isa::Portable;
            for _ in 0..10 {
                let obs: Vec<f32> = (0..33 * 28).map(|_| rng.random_range(-1.0..1.0)).collect();
                let columns: Vec<u32> = (0..33).map(|_| rng.random_range(0..5)).collect();
                let targets: Vec<f32> = (0..33).map(|_| rng.random_range(-2.0..2.0)).collect();
                let loss = OneOutputMse { columns: &columns, targets: &targets };
                let a = simd.train_step_with(&obs, 33, &loss);
                let b = portable.train_step_with(&obs, 33, &loss);
                assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{hidden:?}: loss {a} vs {b}");
                let dense_targets: Vec<f32> = (0..33 * 5).map(|_| rng.random_range(-2.0..2.0)).collect();
                let dense = EveryOutputMse { targets: &dense_targets };
                let a = simd.train_step_with(&obs, 33, &dense);
                let b = portable.train_step_with(&obs, 33, &dense);
                assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{hidden:?}: dense loss {a} vs {b}");
            }
            assert_params_close(&simd, &portable, 1e-4, 1.0, &format!("{hidden:?}"));
        }
    }

    /// The generic step with a gradient on every output equals the step with a gradient on one
    /// output per row when every (row, output) pair is a row of its own: same loss, same step.
    #[test]
    fn dense_gradient_equals_one_per_row_gradient_on_every_output() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for hidden in [&[64, 64][..], &[12], &[]] {
            let params = MlpParams::new_random(&sizes(hidden), &mut rng);
            let opt = OptimizerConfig::default();
            let (batch, n_out) = (16, 5);
            let mut dense = FastMlp::new(params.clone(), opt.clone(), batch);
            let mut sparse = FastMlp::new(params, opt, batch * n_out);
            for _ in 0..5 {
                let obs: Vec<f32> = (0..batch * 28).map(|_| rng.random_range(-1.0..1.0)).collect();
                let targets: Vec<f32> = (0..batch * n_out).map(|_| rng.random_range(-2.0..2.0)).collect();
                let repeated: Vec<f32> =
                    obs.chunks(28).flat_map(|row| (0..n_out).flat_map(move |_| row.to_vec())).collect();
                let columns: Vec<u32> = (0..batch * n_out).map(|i| (i % n_out) as u32).collect();
                let a = dense.train_step_with(&obs, batch, &EveryOutputMse { targets: &targets });
                let one_per_row = OneOutputMse { columns: &columns, targets: &targets };
                let b = sparse.train_step_with(&repeated, batch * n_out, &one_per_row);
                assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{hidden:?}: loss {a} vs {b}");
            }
            assert_params_close(&dense, &sparse, 1e-4, 1e-2, &format!("{hidden:?}"));
        }
    }

    #[test]
    #[should_panic(expected = "action 5 out of range for 5 outputs")]
    fn a_column_out_of_range_is_refused() {
        let params = MlpParams::zeros(&sizes(&[8]));
        let mut net = FastMlp::new(params, OptimizerConfig::default(), 2);
        net.train_step_with(&[0.0; 56], 2, &OneOutputMse { columns: &[0, 5], targets: &[0.0, 0.0] });
    }

    #[test]
    fn sum_of_squares_sums() {
        let x: Vec<f32> = (0..37).map(|i| i as f32).collect();
        assert_eq!(sum_of_squares(&x), (0..37).map(|i| (i * i) as f32).sum::<f32>());
    }
}
