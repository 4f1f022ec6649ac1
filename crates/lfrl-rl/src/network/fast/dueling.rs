//! The output layer trained as a dueling head (Wang et al. 2016, "Dueling network architectures
//! for deep reinforcement learning"): `Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')`, with the
//! value `V` and the advantages `A` linear heads on the last hidden layer.
//!
//! Both heads are linear in that layer's output, so their `Q` is one linear layer: the model
//! the network holds (and a model file stores) is the plain output layer `W = A - mean_a A +
//! v`, and every reader of a model (evaluation, fusion, transfer) sees an ordinary Q-network.
//! What changes is how it learns: the optimizer steps on the heads' parameters, recovered from
//! `W` before each step (the advantages centred over the actions, the value their mean), so a
//! TD error on one action moves the value, and with it every action's Q, by the sum over
//! actions of the gradient. Only the heads' value parameters need moments of their own; the
//! advantages' are the output layer's.

/// The value head's parameters and Adam moments (or RMSprop's mean squares in `moment2`), and
/// the buffers of a step, allocated once.
#[derive(Clone, Debug)]
pub(super) struct Dueling {
    /// Inputs of the output layer.
    n_below: usize,
    /// The advantages' weights `[n_out, n_below]` and biases `[n_out]` (centred over the
    /// actions at the start of each step) and their gradients.
    advantage_w: Vec<f32>,
    advantage_b: Vec<f32>,
    grad_w: Vec<f32>,
    grad_b: Vec<f32>,
    /// The value head: `n_below` weights then the bias, and its gradient.
    value: Vec<f32>,
    value_grad: Vec<f32>,
    /// The value head's optimizer moments, shaped as `value`.
    pub(super) moment1: Vec<f32>,
    pub(super) moment2: Vec<f32>,
}

/// One optimizer step on a tensor: `(params, grads, moment1, moment2)`.
pub(super) type Apply<'a> = dyn FnMut(&mut [f32], &[f32], &mut [f32], &mut [f32]) + 'a;

impl Dueling {
    /// The head for an output layer of `n_out` actions on `n_below` inputs.
    pub(super) fn new(n_out: usize, n_below: usize) -> Dueling {
        Dueling {
            n_below,
            advantage_w: vec![0.0; n_out * n_below],
            advantage_b: vec![0.0; n_out],
            grad_w: vec![0.0; n_out * n_below],
            grad_b: vec![0.0; n_out],
            value: vec![0.0; n_below + 1],
            value_grad: vec![0.0; n_below + 1],
            moment1: vec![0.0; n_below + 1],
            moment2: vec![0.0; n_below + 1],
        }
    }

    /// Zero the value head's moments (new parameters).
    pub(super) fn reset(&mut self) {
        self.moment1.fill(0.0);
        self.moment2.fill(0.0);
    }

    /// One step of the heads on the output layer's weights `w` `[n_out, n_below]` and biases
    /// `b` `[n_out]`, from their gradients `gw`, `gb` (as the plain layer's): the advantages
    /// step on the layer's moments `(mw1, mw2)` and `(mb1, mb2)`, the value on its own; `w`
    /// and `b` become the heads' Q layer again. Never allocates.
    pub(super) fn step(
        &mut self,
        apply: &mut Apply<'_>,
        (w, b): (&mut [f32], &mut [f32]),
        (gw, gb): (&[f32], &[f32]),
        (mw1, mw2): (&mut [f32], &mut [f32]),
        (mb1, mb2): (&mut [f32], &mut [f32]),
    ) {
        let h = self.n_below;
        // The biases are the layer's last column: `[n_out, 1]` as the weights are `[n_out, h]`.
        let (value_w, value_b) = self.value.split_at_mut(h);
        let (value_grad_w, value_grad_b) = self.value_grad.split_at_mut(h);
        split(w, gw, h, (&mut self.advantage_w, &mut self.grad_w), (value_w, value_grad_w));
        split(b, gb, 1, (&mut self.advantage_b, &mut self.grad_b), (value_b, value_grad_b));
        apply(&mut self.advantage_w, &self.grad_w, mw1, mw2);
        apply(&mut self.advantage_b, &self.grad_b, mb1, mb2);
        apply(&mut self.value, &self.value_grad, &mut self.moment1, &mut self.moment2);
        join(w, h, &self.advantage_w, &self.value[..h]);
        join(b, 1, &self.advantage_b, &self.value[h..]);
    }
}

/// Split the columns of `p` `[n_out, cols]` (and its gradient `g`) into the centred advantages
/// and the value, each column's mean over the actions; the value's gradient is the column's
/// sum over the actions, the advantages' the gradient centred.
fn split(
    p: &[f32],
    g: &[f32],
    cols: usize,
    (advantage, advantage_grad): (&mut [f32], &mut [f32]),
    (value, value_grad): (&mut [f32], &mut [f32]),
) {
    let n_out = p.len() / cols;
    let inv_n = 1.0 / n_out as f32;
    for j in 0..cols {
        let (mut mean, mut grad_sum) = (0.0f32, 0.0f32);
        for a in 0..n_out {
            mean += p[a * cols + j];
            grad_sum += g[a * cols + j];
        }
        mean *= inv_n;
        value[j] = mean;
        value_grad[j] = grad_sum;
        let grad_mean = grad_sum * inv_n;
        for a in 0..n_out {
            advantage[a * cols + j] = p[a * cols + j] - mean;
            advantage_grad[a * cols + j] = g[a * cols + j] - grad_mean;
        }
    }
}

/// `p` `[n_out, cols]` = V + A - mean A, column by column.
fn join(p: &mut [f32], cols: usize, advantage: &[f32], value: &[f32]) {
    let n_out = p.len() / cols;
    let inv_n = 1.0 / n_out as f32;
    for j in 0..cols {
        let mean = (0..n_out).map(|a| advantage[a * cols + j]).sum::<f32>() * inv_n;
        for a in 0..n_out {
            p[a * cols + j] = advantage[a * cols + j] - mean + value[j];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::FastMlp;
    use crate::network::{GradientSupport, MlpParams, OptimizerConfig, OutputLoss, QNetwork};
    use rand::SeedableRng;

    /// `(q[0, column] - target)²` of a one-row batch: a TD error on one action.
    struct OneAction {
        column: [u32; 1],
        target: f32,
    }

    impl OutputLoss for OneAction {
        fn support(&self) -> GradientSupport<'_> {
            GradientSupport::OnePerRow(&self.column)
        }

        fn loss_and_gradient(&self, q: &[f32], _batch: usize, n_out: usize, grad: &mut [f32]) -> f32 {
            let error = q[self.column[0] as usize % n_out] - self.target;
            grad[0] = 2.0 * error;
            error * error
        }
    }

    fn q_of(net: &mut FastMlp, obs: &[f32]) -> Vec<f32> {
        let mut q = vec![0.0; 5];
        net.forward(obs, 1, &mut q);
        q
    }

    /// A TD error on one action moves that action's Q alone with a plain head, every action's
    /// with a dueling head; Q's change is the heads' Adam step (the first step moves every
    /// parameter by the learning rate, against its gradient's sign) on V and the centred A.
    #[test]
    fn an_error_on_one_action_moves_every_action_through_the_value() {
        let params = MlpParams::new_random(&[3, 4, 5], &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        let obs = [0.5f32, -0.25, 1.0];
        let loss = OneAction { column: [2], target: 10.0 };
        let opt = OptimizerConfig { learning_rate: 1e-3, ..OptimizerConfig::default() };
        let mut plain = FastMlp::new(params.clone(), opt.clone(), 1);
        let mut dueling = FastMlp::new(params.clone(), opt, 1);
        assert!(dueling.set_dueling(true));
        // The hidden layer frozen, so that only the output layer's step moves Q.
        assert!(plain.set_frozen_layers(1) && dueling.set_frozen_layers(1));
        let before = q_of(&mut plain, &obs);
        plain.train_step_with(&obs, 1, &loss);
        dueling.train_step_with(&obs, 1, &loss);
        let (after_plain, after_dueling) = (q_of(&mut plain, &obs), q_of(&mut dueling, &obs));
        for a in 0..5 {
            assert_eq!(after_plain[a] != before[a], a == 2, "plain head: only the action taken moves");
            assert!(after_dueling[a] > before[a], "dueling head: the value lifts action {a}: {after_dueling:?}");
        }
        // The output layer by hand. Q[2] is under its target, so the gradient on output 2 is
        // negative and on W[2, j] negative where the hidden unit j is active (h[j] > 0); the
        // first Adam step moves a parameter by the learning rate against its gradient's sign:
        // A[2] up and the other centred advantages down (their gradients are 0.8 g and -0.2 g),
        // V (the gradient's sum, g) up.
        assert!(before[2] < 10.0);
        let (w0, b0) = (&params.weights[0], &params.biases[0]);
        let h: Vec<f32> =
            (0..4).map(|j| (b0[j] + (0..3).map(|i| w0[j * 3 + i] * obs[i]).sum::<f32>()).max(0.0)).collect();
        let lr = 1e-3f32;
        let expected = |old: &[f32], active: bool| -> Vec<f32> {
            let value = old.iter().sum::<f32>() / 5.0;
            let step = if active { lr } else { 0.0 };
            let stepped: Vec<f32> = (0..5).map(|a| old[a] - value + if a == 2 { step } else { -step }).collect();
            let mean = stepped.iter().sum::<f32>() / 5.0;
            stepped.iter().map(|s| s - mean + value + step).collect()
        };
        let (w_out, b_out) = (&params.weights[1], &params.biases[1]);
        let (w_new, b_new) = (&dueling.params.weights[1], &dueling.params.biases[1]);
        for j in 0..4 {
            let column: Vec<f32> = (0..5).map(|a| w_out[a * 4 + j]).collect();
            for (a, want) in expected(&column, h[j] > 0.0).into_iter().enumerate() {
                assert!((w_new[a * 4 + j] - want).abs() < 1e-6, "W[{a}, {j}]: {} against {want}", w_new[a * 4 + j]);
            }
        }
        for (a, want) in expected(b_out, true).into_iter().enumerate() {
            assert!((b_new[a] - want).abs() < 1e-6, "b[{a}]: {} against {want}", b_new[a]);
        }
        assert!(h.iter().any(|&x| x > 0.0), "some hidden unit is active");
    }
}
