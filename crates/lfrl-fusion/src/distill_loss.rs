//! The loss the new shared model trains on: formula (6), the MSE to the fused labels, plus
//! optionally a policy-distillation term. An [`OutputLoss`] with a gradient on every output.

use lfrl_rl::network::{GradientSupport, OutputLoss};

/// Which loss the student trains on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum DistillLoss {
    /// Mean squared error over every output: formula (6) of the paper.
    Mse,
    /// The MSE plus `weight` times the KL divergence from the targets' softmax at
    /// `temperature` to the outputs' (policy distillation, Rusu et al. 2016): it keeps the
    /// order of near-tied Q-values, which the MSE alone blurs.
    MseKl { weight: f32, temperature: f32 },
}

impl DistillLoss {
    /// Values per row of [`Distillation::targets`] for `n_out` outputs: the labels, and for the
    /// KL term the labels' softmax after them.
    pub(crate) fn width(self, n_out: usize) -> usize {
        match self {
            DistillLoss::Mse => n_out,
            DistillLoss::MseKl { .. } => 2 * n_out,
        }
    }

    /// The rows [`Distillation::targets`] takes for `labels` `[rows, n_out]`: each row's labels,
    /// then for the KL term their softmax at its temperature, computed once here rather than
    /// at every step (the same values the step would compute).
    pub(crate) fn target_rows(self, labels: &[f32], n_out: usize) -> Vec<f32> {
        let DistillLoss::MseKl { temperature, .. } = self else {
            return labels.to_vec();
        };
        let mut rows = Vec::with_capacity(2 * labels.len());
        for t in labels.chunks_exact(n_out) {
            rows.extend_from_slice(t);
            let t_max = t.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
            let start = rows.len();
            let mut t_sum = 0.0f32;
            for &t in t {
                let e = ((t - t_max) / temperature).exp();
                t_sum += e;
                rows.push(e);
            }
            for p in &mut rows[start..] {
                *p /= t_sum;
            }
        }
        rows
    }
}

/// [`DistillLoss`] on one batch of labels.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Distillation<'a> {
    /// The loss.
    pub(crate) loss: DistillLoss,
    /// `[batch, loss.width(n_out)]`: [`DistillLoss::target_rows`] of the batch's labels.
    pub(crate) targets: &'a [f32],
    /// The rows the loss is the mean over: the batch, or for one shard of a data-parallel step
    /// the whole batch the shards split, so the shards' gradients sum to the batch's.
    pub(crate) rows: usize,
}

impl OutputLoss for Distillation<'_> {
    fn support(&self) -> GradientSupport<'_> {
        GradientSupport::Dense
    }

    /// `mean over batch and outputs of (q - targets)²` (`nn.MSELoss` on the whole output) and,
    /// for [`DistillLoss::MseKl`], the KL term's gradient added; returns the MSE part.
    #[inline]
    fn loss_and_gradient(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> f32 {
        let width = self.loss.width(n_out);
        let (q, targets, grad) = (&q[..batch * n_out], &self.targets[..batch * width], &mut grad[..batch * n_out]);
        let scale = 1.0 / (self.rows * n_out) as f32;
        let mut loss_sum = 0.0f32;
        for ((d, q), t) in grad.chunks_exact_mut(n_out).zip(q.chunks_exact(n_out)).zip(targets.chunks_exact(width)) {
            for ((d, q), t) in d.iter_mut().zip(q).zip(&t[..n_out]) {
                let error = q - t;
                loss_sum += error * error;
                *d = 2.0 * error * scale;
            }
        }
        if let DistillLoss::MseKl { weight, temperature } = self.loss {
            add_kl_gradient(q, targets, n_out, self.rows, [weight, temperature], grad);
        }
        loss_sum * scale
    }
}

/// `+ weight * KL(softmax(t / T) || softmax(q / T))` per row, averaged over `rows`:
/// `d/dq = weight * (softmax(q / T) - softmax(t / T)) / (T * rows)`; `targets` holds each row's
/// labels and then their softmax ([`DistillLoss::target_rows`]).
#[inline]
fn add_kl_gradient(
    q: &[f32],
    targets: &[f32],
    n_out: usize,
    rows: usize,
    [weight, temperature]: [f32; 2],
    grad: &mut [f32],
) {
    let factor = weight / (temperature * rows as f32);
    // Each exponential once, kept on the stack for the usual few actions (the same values,
    // so the same bits, as computing them twice).
    const STACK: usize = 16;
    let mut e_q = [0.0f32; STACK];
    for ((d, q), t) in grad.chunks_exact_mut(n_out).zip(q.chunks_exact(n_out)).zip(targets.chunks_exact(2 * n_out)) {
        let p_t = &t[n_out..];
        let q_max = q.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        let mut q_sum = 0.0f32;
        if n_out <= STACK {
            for (k, &q) in q.iter().enumerate() {
                e_q[k] = ((q - q_max) / temperature).exp();
                q_sum += e_q[k];
            }
            for ((d, &e_q), &p_t) in d.iter_mut().zip(&e_q[..n_out]).zip(p_t) {
                *d += factor * (e_q / q_sum - p_t);
            }
            continue;
        }
        for &q in q {
            q_sum += ((q - q_max) / temperature).exp();
        }
        for ((d, &q), &p_t) in d.iter_mut().zip(q).zip(p_t) {
            let p_q = ((q - q_max) / temperature).exp() / q_sum;
            *d += factor * (p_q - p_t);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The gradient is that of `mse + weight x mean_b KL(softmax(t/T) || softmax(q/T))`, by
    /// central differences in f64.
    #[test]
    fn distill_loss_gradient_matches_finite_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (batch, n_out) = (4, 5);
        let q: Vec<f32> = (0..batch * n_out).map(|_| rng.random_range(-1.0..1.0)).collect();
        let targets: Vec<f32> = (0..batch * n_out).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (weight, temperature) = (2.0f32, 0.3f32);
        let loss = DistillLoss::MseKl { weight, temperature };
        let rows = loss.target_rows(&targets, n_out);
        let distillation = Distillation { loss, targets: &rows, rows: batch };
        let mut grad = vec![0.0f32; batch * n_out];
        let mse = distillation.loss_and_gradient(&q, batch, n_out, &mut grad);
        let softmax = |v: &[f64]| -> Vec<f64> {
            let max = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = v.iter().map(|x| ((x - max) / f64::from(temperature)).exp()).collect();
            let sum: f64 = e.iter().sum();
            e.iter().map(|x| x / sum).collect()
        };
        let t: Vec<f64> = targets.iter().map(|&t| f64::from(t)).collect();
        let mse_of = |q: &[f64]| q.iter().zip(&t).map(|(q, t)| (q - t).powi(2)).sum::<f64>() / (batch * n_out) as f64;
        let loss = |q: &[f64]| -> f64 {
            let kl: f64 = q
                .chunks(n_out)
                .zip(t.chunks(n_out))
                .map(|(q, t)| {
                    let (p_q, p_t) = (softmax(q), softmax(t));
                    p_t.iter().zip(&p_q).map(|(a, b)| a * (a / b).ln()).sum::<f64>()
                })
                .sum::<f64>()
                / batch as f64;
            mse_of(q) + f64::from(weight) * kl
        };
        let q: Vec<f64> = q.iter().map(|&v| f64::from(v)).collect();
        assert!((f64::from(mse) - mse_of(&q)).abs() <= 1e-6, "reports the MSE part: {mse} vs {}", mse_of(&q));
        for i in 0..batch * n_out {
            let h = 1e-5;
            let (mut up, mut down) = (q.clone(), q.clone());
            up[i] += h;
            down[i] -= h;
            let numeric = (loss(&up) - loss(&down)) / (2.0 * h);
            let analytic = f64::from(grad[i]);
            assert!(
                (numeric - analytic).abs() <= 1e-4 * numeric.abs().max(1e-2),
                "output {i}: {analytic} vs {numeric}"
            );
        }
    }

    #[test]
    fn mse_matches_hand_computed_values() {
        // q = [1, 2], targets = [0, 4]: errors 1 and -2, MSE (1 + 4) / 2 = 2.5, grad 2 e / 2 = [1, -2].
        let distillation = Distillation { loss: DistillLoss::Mse, targets: &[0.0, 4.0], rows: 1 };
        let mut grad = [0.0; 2];
        assert_eq!(distillation.loss_and_gradient(&[1.0, 2.0], 1, 2, &mut grad), 2.5);
        assert_eq!(grad, [1.0, -2.0]);
    }
}
