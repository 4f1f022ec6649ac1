//! The optimizers' steps on one tensor, shared by the Q-network ([`FastMlp`](super::FastMlp))
//! and the recurrent layer ([`GruOptimizer`](super::GruOptimizer)).

use super::OptimizerConfig;

/// One step of `torch.optim.Adam` (weight decay 0), constants precomputed.
pub(crate) struct AdamStep {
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
    pub(crate) fn new(opt: &OptimizerConfig, t: u64) -> AdamStep {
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

    /// The step on `params`, or with `!update` on the moments alone (a frozen layer).
    #[inline(always)]
    pub(crate) fn apply(
        &self,
        params: &mut [f32],
        grads: &[f32],
        moment1: &mut [f32],
        moment2: &mut [f32],
        update: bool,
    ) {
        let n = params.len();
        let (grads, moment1, moment2) = (&grads[..n], &mut moment1[..n], &mut moment2[..n]);
        for i in 0..n {
            let g = grads[i];
            let m = self.beta1 * moment1[i] + self.one_minus_beta1 * g;
            let v = self.beta2 * moment2[i] + self.one_minus_beta2 * (g * g);
            moment1[i] = m;
            moment2[i] = v;
            if !update {
                continue;
            }
            // PyTorch divides by sqrt(1 - beta2^t); multiplying by the inverse saves a division.
            let denom = v.sqrt() * self.inv_bias_correction2_sqrt + self.eps;
            params[i] -= self.step_size * (m / denom);
        }
    }
}

/// One step of `torch.optim.RMSprop` (no momentum, not centered, weight decay 0).
pub(crate) struct RmsPropStep {
    alpha: f32,
    one_minus_alpha: f32,
    learning_rate: f32,
    eps: f32,
}

impl RmsPropStep {
    pub(crate) fn new(opt: &OptimizerConfig) -> RmsPropStep {
        RmsPropStep {
            alpha: opt.rmsprop_alpha,
            one_minus_alpha: (1.0 - f64::from(opt.rmsprop_alpha)) as f32,
            learning_rate: opt.learning_rate,
            eps: opt.rmsprop_eps,
        }
    }

    /// The step on `params`, or with `!update` on the mean squares alone (a frozen layer).
    #[inline(always)]
    pub(crate) fn apply(&self, params: &mut [f32], grads: &[f32], square_avg: &mut [f32], update: bool) {
        let n = params.len();
        let (grads, square_avg) = (&grads[..n], &mut square_avg[..n]);
        for i in 0..n {
            let g = grads[i];
            let v = self.alpha * square_avg[i] + self.one_minus_alpha * (g * g);
            square_avg[i] = v;
            if !update {
                continue;
            }
            params[i] -= self.learning_rate * (g / (v.sqrt() + self.eps));
        }
    }
}
