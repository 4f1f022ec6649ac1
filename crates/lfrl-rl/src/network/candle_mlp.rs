//! [`CandleMlp`]: the same Q-network on candle Vars with autograd (the reference implementation).

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};

use super::{GradientSupport, MlpParams, OptimizerConfig, OptimizerKind, OutputLoss, QNetwork};
use crate::Error;

/// The Q-network on candle (CPU): forward with candle ops, gradients by backprop (of the
/// [`OutputLoss`]'s gradient on the outputs), Adam via `candle_nn::AdamW` with weight decay 0,
/// RMSprop and gradient clipping with candle tensor ops.
///
/// It exists as the reference [`FastMlp`](super::FastMlp) is tested against and is several times
/// slower. candle runs every matmul on `RAYON_NUM_THREADS` threads (all physical cores when
/// unset), which at these sizes costs far more than it gains; set `RAYON_NUM_THREADS=1` in the
/// environment to keep it on one thread.
pub struct CandleMlp {
    /// Parameters as of the last step (copied out of the Vars after every change).
    params: MlpParams,
    opt: OptimizerConfig,
    device: Device,
    /// `weights[l]`: `[out, in]`.
    weights: Vec<Var>,
    /// `biases[l]`: `[out]`.
    biases: Vec<Var>,
    optimizer: CandleOptimizer,
    /// The last step's gradient norm before clipping ([`QNetwork::grad_norm`]); NaN before the
    /// first step.
    grad_norm: f32,
}

enum CandleOptimizer {
    Adam(AdamW),
    /// Mean squares, in the order of [`CandleMlp::vars`].
    RmsProp(Vec<Var>),
}

impl CandleMlp {
    /// A candle network holding `params`.
    pub fn new(params: MlpParams, opt: OptimizerConfig) -> Result<CandleMlp, Error> {
        let device = Device::Cpu;
        let mut weights = Vec::with_capacity(params.n_layers());
        let mut biases = Vec::with_capacity(params.n_layers());
        for (l, pair) in params.sizes.windows(2).enumerate() {
            weights.push(Var::from_slice(&params.weights[l], (pair[1], pair[0]), &device)?);
            biases.push(Var::from_slice(&params.biases[l], pair[1], &device)?);
        }
        let optimizer = CandleOptimizer::RmsProp(Vec::new());
        let mut net = CandleMlp { params, opt, device, weights, biases, optimizer, grad_norm: f32::NAN };
        net.optimizer = net.new_optimizer()?;
        Ok(net)
    }

    /// Weights then biases, layer by layer.
    fn vars(&self) -> Vec<Var> {
        self.weights.iter().chain(&self.biases).cloned().collect()
    }

    fn new_optimizer(&self) -> candle_core::Result<CandleOptimizer> {
        Ok(match self.opt.kind {
            OptimizerKind::Adam => {
                let config = ParamsAdamW {
                    lr: f64::from(self.opt.learning_rate),
                    beta1: f64::from(self.opt.adam_beta1),
                    beta2: f64::from(self.opt.adam_beta2),
                    eps: f64::from(self.opt.adam_eps),
                    weight_decay: 0.0, // ParamsAdamW::default() has 0.01; PyTorch Adam has none.
                };
                CandleOptimizer::Adam(AdamW::new(self.vars(), config)?)
            }
            OptimizerKind::RmsProp => CandleOptimizer::RmsProp(
                self.vars()
                    .iter()
                    .map(|v| Var::zeros(v.shape(), DType::F32, &self.device))
                    .collect::<candle_core::Result<_>>()?,
            ),
        })
    }

    /// Q-values `[batch, n_out]` of `x` `[batch, n_in]`.
    fn forward_tensor(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        let n_layers = self.weights.len();
        for (l, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            h = h.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
            if l + 1 < n_layers {
                // PyTorch's ReLU: gradient 0 at 0 (candle's `relu` passes it through there).
                h = (&h * h.gt(0.0)?.to_dtype(DType::F32)?)?;
            }
        }
        Ok(h)
    }

    fn sync_params(&mut self) -> candle_core::Result<()> {
        for (l, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            self.params.weights[l] = w.as_tensor().flatten_all()?.to_vec1()?;
            self.params.biases[l] = b.as_tensor().to_vec1()?;
        }
        Ok(())
    }

    fn try_forward(&self, obs: &[f32], batch: usize, q: &mut [f32]) -> candle_core::Result<()> {
        let n_out = self.params.n_outputs();
        let x =
            Tensor::from_slice(&obs[..batch * self.params.n_inputs()], (batch, self.params.n_inputs()), &self.device)?;
        let values: Vec<f32> = self.forward_tensor(&x)?.flatten_all()?.to_vec1()?;
        q[..batch * n_out].copy_from_slice(&values);
        Ok(())
    }

    fn try_train_step(&mut self, obs: &[f32], batch: usize, loss: &dyn OutputLoss) -> candle_core::Result<f32> {
        let (n_in, n_out) = (self.params.n_inputs(), self.params.n_outputs());
        let x = Tensor::from_slice(&obs[..batch * n_in], (batch, n_in), &self.device)?;
        let q = self.forward_tensor(&x)?; // [batch, n_out]
        let q_values: Vec<f32> = q.flatten_all()?.to_vec1()?;
        let (loss_value, d_q) = dense_output_gradient(loss, &q_values, batch, n_out);
        // sum(q * d_q), d_q held constant, has the gradient d_q w.r.t. q: backprop from it gives
        // the loss's gradient w.r.t. the parameters.
        let d_q = Tensor::from_vec(d_q, (batch, n_out), &self.device)?;
        let mut grads = (q * d_q)?.sum_all()?.backward()?;

        let vars = self.vars();
        let sum_sq = grad_sum_of_squares(&grads, &vars)?;
        self.grad_norm = match &sum_sq {
            Some(sum_sq) => sum_sq.to_scalar::<f32>()?.sqrt(),
            None => 0.0,
        };
        if let (Some(max_norm), Some(sum_sq)) = (self.opt.max_grad_norm, &sum_sq) {
            clip_grad_norm(&mut grads, &vars, sum_sq, max_norm)?;
        }
        self.optimizer_step(&vars, &grads)?;
        self.sync_params()?;
        Ok(loss_value)
    }

    fn optimizer_step(&mut self, vars: &[Var], grads: &GradStore) -> candle_core::Result<()> {
        match &mut self.optimizer {
            CandleOptimizer::Adam(adam) => adam.step(grads)?,
            CandleOptimizer::RmsProp(square_avgs) => {
                let alpha = f64::from(self.opt.rmsprop_alpha);
                let lr = f64::from(self.opt.learning_rate);
                let eps = f64::from(self.opt.rmsprop_eps);
                for (var, square_avg) in vars.iter().zip(square_avgs.iter()) {
                    let Some(g) = grads.get(var) else { continue };
                    let v = ((square_avg.as_tensor() * alpha)? + (g.sqr()? * (1.0 - alpha))?)?;
                    let update = ((g / (v.sqrt()? + eps)?)? * lr)?;
                    square_avg.set(&v)?;
                    var.set(&(var.as_tensor() - update)?)?;
                }
            }
        }
        Ok(())
    }
}

/// The loss of `q` `[batch, n_out]` and its gradient w.r.t. every output, `[batch, n_out]`
/// (zeros where a [`GradientSupport::OnePerRow`] loss has none).
fn dense_output_gradient(loss: &dyn OutputLoss, q: &[f32], batch: usize, n_out: usize) -> (f32, Vec<f32>) {
    match loss.support() {
        GradientSupport::Dense => {
            let mut grad = vec![0.0; batch * n_out];
            (loss.loss_and_gradient(q, batch, n_out, &mut grad), grad)
        }
        GradientSupport::OnePerRow(columns) => {
            let mut per_row = vec![0.0; batch];
            let value = loss.loss_and_gradient(q, batch, n_out, &mut per_row);
            let mut grad = vec![0.0; batch * n_out];
            for (b, (&column, g)) in columns.iter().zip(per_row).enumerate() {
                grad[b * n_out + column as usize] = g;
            }
            (value, grad)
        }
    }
}

/// The sum of the squares of all of `vars`' gradients (a scalar tensor), `None` when none has one.
fn grad_sum_of_squares(grads: &GradStore, vars: &[Var]) -> candle_core::Result<Option<Tensor>> {
    let mut sum_sq: Option<Tensor> = None;
    for var in vars {
        if let Some(g) = grads.get(var) {
            let s = g.sqr()?.sum_all()?;
            sum_sq = Some(match sum_sq {
                Some(total) => (total + s)?,
                None => s,
            });
        }
    }
    Ok(sum_sq)
}

/// `torch.nn.utils.clip_grad_norm_`: scale every gradient by `min(1, max_norm / (norm + 1e-6))`,
/// where `norm` is the L2 norm of all gradients together (`sum_sq` its square,
/// [`grad_sum_of_squares`]).
fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], sum_sq: &Tensor, max_norm: f32) -> candle_core::Result<()> {
    let coef = ((sum_sq.sqrt()? + 1e-6)?.recip()? * f64::from(max_norm))?.clamp(0.0, 1.0)?;
    for var in vars {
        if let Some(g) = grads.remove(var) {
            grads.insert(var, g.broadcast_mul(&coef)?);
        }
    }
    Ok(())
}

impl QNetwork for CandleMlp {
    fn params(&self) -> &MlpParams {
        &self.params
    }

    fn set_learning_rate(&mut self, learning_rate: f32) {
        self.opt.learning_rate = learning_rate;
        if let CandleOptimizer::Adam(adam) = &mut self.optimizer {
            adam.set_learning_rate(f64::from(learning_rate));
        }
    }

    fn set_params(&mut self, params: &MlpParams) {
        self.params.assert_replaceable_by(params);
        let result = (|| -> candle_core::Result<()> {
            for (l, pair) in params.sizes.windows(2).enumerate() {
                self.weights[l].set(&Tensor::from_slice(&params.weights[l], (pair[1], pair[0]), &self.device)?)?;
                self.biases[l].set(&Tensor::from_slice(&params.biases[l], pair[1], &self.device)?)?;
            }
            self.optimizer = self.new_optimizer()?;
            Ok(())
        })();
        result.expect("candle CPU ops on checked shapes cannot fail");
        self.params = params.clone();
    }

    fn forward(&mut self, obs: &[f32], batch: usize, q: &mut [f32]) {
        assert!(obs.len() >= batch * self.params.n_inputs(), "obs holds too few values for {batch} rows");
        assert!(q.len() >= batch * self.params.n_outputs(), "q holds too few values for {batch} rows");
        if batch == 0 {
            return;
        }
        self.try_forward(obs, batch, q).expect("candle CPU ops on checked shapes cannot fail");
    }

    fn train_step(&mut self, obs: &[f32], batch: usize, loss: &dyn OutputLoss) -> f32 {
        assert!(batch > 0, "train_step on an empty batch");
        assert!(obs.len() >= batch * self.params.n_inputs(), "obs holds too few values for {batch} rows");
        if let GradientSupport::OnePerRow(columns) = loss.support() {
            assert!(columns.len() >= batch, "the loss names {} columns for {batch} rows", columns.len());
            let n_out = self.params.n_outputs();
            if let Some(a) = columns[..batch].iter().find(|&&a| a as usize >= n_out) {
                panic!("action {a} out of range for {n_out} outputs");
            }
        }
        self.try_train_step(obs, batch, loss).expect("candle CPU ops on checked shapes cannot fail")
    }

    fn grad_norm(&self) -> f32 {
        self.grad_norm
    }
}
