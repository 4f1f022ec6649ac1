//! The TD update of DQN: the TD loss of a batch ([`TdLoss`], Huber or MSE, with what the batch
//! shows besides, [`TdStats`]), one update on a sampled batch ([`TdUpdate`]) and the means of
//! the updates between two metrics reports ([`LossMean`]).

use std::cell::Cell;

use lfrl_sim::N_ACTIONS;

use crate::config::DqnConfig;
use crate::network::{
    ForwardScratch, GradientSupport, LossKind, MlpParams, OptimizerConfig, OutputLoss, QNetwork, forward, greedy_action,
};
use crate::transfer::{KickstartLoss, Prior};

/// The TD loss of one batch, `mean_b loss(Q(obs_b)[actions_b] - targets_b)`: only the taken
/// action's output has a gradient ([`GradientSupport::OnePerRow`]). [`LossKind::Mse`] is the
/// mean squared TD error (`nn.MSELoss`), [`LossKind::Huber`] PyTorch's `nn.HuberLoss` with
/// `huber_delta`.
#[derive(Clone, Copy, Debug)]
pub struct TdLoss<'a> {
    /// `[batch]`: the action taken in each row.
    pub actions: &'a [u32],
    /// `[batch]`: the TD target of each row.
    pub targets: &'a [f32],
    /// Which loss of the TD error.
    pub kind: LossKind,
    /// Huber: errors beyond this are penalized linearly.
    pub huber_delta: f32,
    /// `[batch]`: each row's weight in the mean (prioritized replay's importance weights);
    /// `None` weighs every row 1.
    pub weights: Option<&'a [f32]>,
    /// `[batch]`: where each row's TD error `Q(obs_b)[actions_b] - targets_b` is written (for
    /// prioritized replay's priorities); `None` keeps none.
    pub errors: Option<&'a [Cell<f32>]>,
}

impl<'a> TdLoss<'a> {
    /// The TD loss `opt` configures ([`OptimizerConfig::loss`], [`OptimizerConfig::huber_delta`]).
    pub fn new(opt: &OptimizerConfig, actions: &'a [u32], targets: &'a [f32]) -> TdLoss<'a> {
        TdLoss { actions, targets, kind: opt.loss, huber_delta: opt.huber_delta, weights: None, errors: None }
    }

    /// [`OutputLoss::loss_and_gradient`] with what the batch says besides the loss: the mean
    /// Q-value of the taken actions and the mean |TD error|. The loss and `grad` are the same
    /// bits either way.
    pub fn loss_gradient_and_stats(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> TdStats {
        assert!(self.targets.len() >= batch, "targets hold {} values for {batch} rows", self.targets.len());
        let scale = 1.0 / batch as f32;
        let (mut loss_sum, mut q_sum, mut abs_error_sum) = (0.0f32, 0.0f32, 0.0f32);
        for b in 0..batch {
            let q_taken = q[b * n_out + self.actions[b] as usize];
            let td_error = q_taken - self.targets[b];
            let (mut loss, mut d_loss) = match self.kind {
                LossKind::Mse => (td_error * td_error, 2.0 * td_error),
                LossKind::Huber => huber(td_error, self.huber_delta),
            };
            if let Some(weights) = self.weights {
                loss *= weights[b];
                d_loss *= weights[b];
            }
            if let Some(errors) = self.errors {
                errors[b].set(td_error);
            }
            loss_sum += loss;
            q_sum += q_taken;
            abs_error_sum += td_error.abs();
            grad[b] = d_loss * scale;
        }
        TdStats { loss: loss_sum * scale, mean_q: q_sum * scale, mean_abs_td_error: abs_error_sum * scale }
    }
}

/// One batch's TD loss and what else it shows ([`TdLoss::loss_gradient_and_stats`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TdStats {
    /// The loss, what [`OutputLoss::loss_and_gradient`] returns.
    pub loss: f32,
    /// Mean `Q(obs_b)[actions_b]`: the network's value of the taken actions before the step
    /// (cleanrl's `old_val.mean()`).
    pub mean_q: f32,
    /// Mean `|Q(obs_b)[actions_b] - targets_b|`.
    pub mean_abs_td_error: f32,
}

impl OutputLoss for TdLoss<'_> {
    fn support(&self) -> GradientSupport<'_> {
        GradientSupport::OnePerRow(self.actions)
    }

    /// `grad[b] = d loss / d Q(obs_b)[actions_b]`; returns the loss.
    fn loss_and_gradient(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> f32 {
        self.loss_gradient_and_stats(q, batch, n_out, grad).loss
    }
}

/// A [`TdLoss`] that keeps its batch's [`TdStats`] for the metrics (a network hands the loss
/// only `&self`).
pub(crate) struct RecordedTdLoss<'a> {
    pub(crate) loss: TdLoss<'a>,
    pub(crate) stats: std::cell::Cell<TdStats>,
}

impl OutputLoss for RecordedTdLoss<'_> {
    fn support(&self) -> GradientSupport<'_> {
        self.loss.support()
    }

    fn loss_and_gradient(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> f32 {
        let stats = self.loss.loss_gradient_and_stats(q, batch, n_out, grad);
        self.stats.set(stats);
        stats.loss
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

/// The TD update's buffers, allocated once: a sampled minibatch, the target network's (and for
/// Double DQN the online network's) Q-values of the next observations, and the TD targets.
pub(crate) struct TdUpdate {
    pub(crate) batch: crate::replay::Batch,
    scratch: ForwardScratch,
    /// `[batch, n_actions]`
    q_next: Vec<f32>,
    /// `[batch, n_actions]`
    q_next_online: Vec<f32>,
    /// `[batch]`
    td_target: Vec<f32>,
    /// `[batch]`: the last update's TD errors, with prioritized replay.
    pub(crate) td_errors: Vec<f32>,
}

impl TdUpdate {
    pub(crate) fn new(dqn: &DqnConfig, sizes: &[usize]) -> TdUpdate {
        let n_in = sizes[0];
        TdUpdate {
            batch: crate::replay::Batch::new(dqn.batch_size, n_in),
            scratch: ForwardScratch::new(sizes, dqn.batch_size),
            q_next: vec![0.0; dqn.batch_size * N_ACTIONS],
            q_next_online: vec![0.0; dqn.batch_size * N_ACTIONS],
            td_target: vec![0.0; dqn.batch_size],
            td_errors: vec![0.0; dqn.batch_size],
        }
    }

    /// One TD step on the sampled `batch`: `target = r + discount * (1 - terminated) * Q'(s',
    /// a*)` (`r` an n-step return and `discount` its `gamma^n`, [`ReplayBuffer::sample`](crate::ReplayBuffer::sample)), with `a*` the online network's greedy action (Double DQN) or the target's; returns
    /// the loss and the batch's statistics, before the step. With `[dqn.prioritized]` each
    /// row's loss has the batch's importance weight and its TD error lands in `td_errors`.
    /// With `kickstart` (the prior and the loss's weight), the loss adds `[dqn.transfer]`'s
    /// kickstarting term ([`KickstartLoss`]); the statistics are the TD loss's either way.
    pub(crate) fn step(
        &mut self,
        dqn: &DqnConfig,
        q_network: &mut dyn QNetwork,
        target_params: &MlpParams,
        kickstart: Option<(&mut Prior, f32)>,
    ) -> TdStats {
        let (batch, b) = (&self.batch, dqn.batch_size);
        forward(target_params, &batch.next_obs, b, &mut self.scratch, &mut self.q_next);
        if dqn.double_dqn {
            q_network.forward(&batch.next_obs, b, &mut self.q_next_online);
        }
        for i in 0..b {
            let row = &self.q_next[i * N_ACTIONS..(i + 1) * N_ACTIONS];
            let next_value = if dqn.double_dqn {
                row[greedy_action(&self.q_next_online[i * N_ACTIONS..(i + 1) * N_ACTIONS])]
            } else {
                row.iter().copied().fold(f32::NEG_INFINITY, f32::max)
            };
            self.td_target[i] = batch.rewards[i] + batch.discount[i] * (1.0 - batch.terminated[i]) * next_value;
        }
        let mut loss = TdLoss::new(&dqn.optimizer, &batch.actions, &self.td_target);
        if dqn.prioritized.is_active() {
            loss.weights = Some(&batch.weights);
            loss.errors = Some(Cell::from_mut(&mut self.td_errors[..]).as_slice_of_cells());
        }
        if let Some((prior, weight)) = kickstart {
            prior.values(&batch.obs, b);
            let kickstart = KickstartLoss {
                td: loss,
                prior: &prior.q_batch,
                weight,
                temperature: dqn.transfer.kickstart_temperature,
                stats: Default::default(),
            };
            q_network.train_step(&batch.obs, b, &kickstart);
            return kickstart.stats.get();
        }
        let td_loss = RecordedTdLoss { loss, stats: Default::default() };
        q_network.train_step(&batch.obs, b, &td_loss);
        td_loss.stats.get()
    }
}

impl TdUpdate {
    /// Mean |Q| of the target network's values of the last update's next observations.
    pub(crate) fn mean_abs_q_next(&self) -> f32 {
        (self.q_next.iter().map(|q| f64::from(q.abs())).sum::<f64>() / self.q_next.len() as f64) as f32
    }
}

/// The means of the TD updates' [`TdStats`] since they were last taken: the TD loss, the mean
/// Q-value and the mean |TD error|.
#[derive(Default)]
pub(crate) struct LossMean {
    /// Sums of loss, mean Q, mean |TD error|.
    pub(crate) sums: [f64; 3],
    pub(crate) count: u64,
}

impl LossMean {
    pub(crate) fn add(&mut self, stats: TdStats) {
        let TdStats { loss, mean_q, mean_abs_td_error } = stats;
        for (sum, value) in self.sums.iter_mut().zip([loss, mean_q, mean_abs_td_error]) {
            *sum += f64::from(value);
        }
        self.count += 1;
    }

    /// The means of every field (NaN without updates), then start over.
    pub(crate) fn take(&mut self) -> TdStats {
        let [loss, mean_q, mean_abs_td_error] =
            self.sums.map(|sum| if self.count > 0 { (sum / self.count as f64) as f32 } else { f32::NAN });
        *self = LossMean::default();
        TdStats { loss, mean_q, mean_abs_td_error }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huber_matches_pytorch() {
        // torch.nn.HuberLoss(delta=1.0): 0.5 x^2 inside, |x| - 0.5 outside.
        assert_eq!(huber(0.5, 1.0), (0.125, 0.5));
        assert_eq!(huber(-3.0, 1.0), (2.5, -1.0));
        assert_eq!(huber(3.0, 2.0), (4.0, 2.0));
    }

    #[test]
    fn td_loss_matches_hand_computed_values() {
        // q = [[1, 2], [3, 4]], actions [1, 0], targets [0, 5]: errors 2 and -2.
        // MSE: (4 + 4) / 2 = 4, grad = 2 * error / 2 = [2, -2].
        // Huber (delta 1): (1.5 + 1.5) / 2 = 1.5, grad = sign(error) / 2 = [0.5, -0.5].
        let q = [1.0, 2.0, 3.0, 4.0];
        let (actions, targets) = ([1, 0], [0.0, 5.0]);
        let mut grad = [0.0; 2];
        // Either way the taken actions' Q-values are 2 and 3 (mean 2.5), the mean |error| 2.
        let mse = TdLoss {
            actions: &actions,
            targets: &targets,
            kind: LossKind::Mse,
            huber_delta: 1.0,
            weights: None,
            errors: None,
        };
        assert_eq!(mse.loss_and_gradient(&q, 2, 2, &mut grad), 4.0);
        assert_eq!(grad, [2.0, -2.0]);
        let stats = TdStats { loss: 4.0, mean_q: 2.5, mean_abs_td_error: 2.0 };
        assert_eq!(mse.loss_gradient_and_stats(&q, 2, 2, &mut grad), stats);
        let huber = TdLoss { kind: LossKind::Huber, ..mse };
        assert_eq!(huber.loss_and_gradient(&q, 2, 2, &mut grad), 1.5);
        assert_eq!(grad, [0.5, -0.5]);
        assert_eq!(huber.loss_gradient_and_stats(&q, 2, 2, &mut grad), TdStats { loss: 1.5, ..stats });
        assert!(matches!(huber.support(), GradientSupport::OnePerRow(a) if a == [1, 0]));
    }

    /// Prioritized replay's weights scale each row's loss and gradient, and the TD errors land
    /// where the replay buffer reads them.
    #[test]
    fn weighted_td_loss_scales_rows_and_hands_back_the_errors() {
        let q = [1.0, 2.0, 3.0, 4.0];
        let (actions, targets, weights) = ([1, 0], [0.0, 5.0], [0.5, 1.0]);
        let mut errors = [0.0f32; 2];
        let cells = Cell::from_mut(&mut errors[..]).as_slice_of_cells();
        let mut loss = TdLoss::new(&OptimizerConfig::default(), &actions, &targets);
        loss.weights = Some(&weights);
        loss.errors = Some(cells);
        let mut grad = [0.0; 2];
        // (0.5 * 4 + 1 * 4) / 2 = 3; grad = w * 2 * error / 2 = [1, -2].
        assert_eq!(loss.loss_and_gradient(&q, 2, 2, &mut grad), 3.0);
        assert_eq!(grad, [1.0, -2.0]);
        assert_eq!(errors, [2.0, -2.0]);
    }
}
