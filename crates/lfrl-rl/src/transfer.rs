//! What a run that starts from a trained model does to keep what that model knows
//! ([`TransferConfig`], `[dqn.transfer]` in a config file), and the machinery behind it: the
//! prior's frozen Q-values ([`Prior`]), the kickstarting loss ([`KickstartLoss`]) and the
//! jump-start curriculum ([`JumpStart`]).
//!
//! The prior is the model the run starts from: with parameter transfer ([`Start::Params`]) its
//! parameters, frozen at step 0 (the online network starts as a copy and moves away); with a
//! feature extractor ([`Start::Features`]) the extractor, whose Q-values are already the last
//! inputs of every network row. A run from scratch has no prior and ignores every setting here.
//!
//! Every setting's default turns it off, so a `[dqn]` without `[dqn.transfer]` trains as
//! before, bit for bit.

use lfrl_sim::{N_ACTIONS, OBS_DIM};
use serde::{Deserialize, Serialize};

use crate::dqn::Start;
use crate::network::{ForwardScratch, GradientSupport, MlpParams, OutputLoss, forward, greedy_action};
use crate::td::{TdLoss, TdStats};
use crate::{Error, Result};

/// How a run that starts from a trained model keeps what it knows (Schmitt et al. 2018,
/// Uchendu et al. 2022, Zhou et al. 2024). Every field's default is off.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransferConfig {
    /// Warm-up (WSRL, Zhou et al. 2024): the first `prefill_steps` environment steps are the
    /// prior's greedy actions (no exploration), and no TD update happens before them, so the
    /// replay buffer first holds what the prior does. Counted in the budget. 0: off.
    pub prefill_steps: u64,
    /// The learning rate rises linearly from `lr_warmup_start` x its value to its value over
    /// this many environment steps after the first update. 0: off.
    pub lr_warmup_steps: u64,
    /// The learning rate's share at the first update with `lr_warmup_steps`, in [0, 1].
    pub lr_warmup_start: f32,
    /// Linear probing, then fine-tuning (LP-FT, Kumar et al. 2022): for this many environment
    /// steps after the first update only the output layer learns, so the new arena's TD
    /// targets first refit the prior's values on its features before the features move (the
    /// hidden layers' Adam moments follow their gradients meanwhile). Parameter transfer only;
    /// the fast backend. 0: off.
    pub head_only_steps: u64,
    /// The target network stays the prior for this many environment steps (no sync before
    /// them): the first TD targets are the prior's values. 0: off.
    pub target_hold_steps: u64,
    /// Kickstarting (Schmitt et al. 2018): the weight of the auxiliary loss toward the prior's
    /// policy, the cross-entropy from `softmax(Q_prior / T)` to `softmax(Q / T)` of the batch,
    /// added to the TD loss. It falls linearly to 0 over `kickstart_steps`. 0: off.
    pub kickstart_weight: f32,
    /// Environment steps over which the kickstarting weight falls to 0 (at least 1 when the
    /// weight is set).
    pub kickstart_steps: u64,
    /// T of the kickstarting loss, in Q units (reward x reward_scale); > 0.
    pub kickstart_temperature: f32,
    /// Jump-start RL (Uchendu et al. 2022): the prior acts greedily in the first h steps of
    /// every episode, h starting here and falling by `jumpstart_steps / jumpstart_stages` each
    /// time the last [`JUMPSTART_WINDOW`] episodes' mean return reaches the prior's (the first
    /// window's, within 5%), or after [`JUMPSTART_MAX_STAGE_EPISODES`]. 0: off.
    pub jumpstart_steps: u32,
    /// Stages of the jump-start curriculum (at least 1).
    pub jumpstart_stages: u32,
    /// Shrink and perturb (Ash & Adams 2020; D'Oro et al. 2023 in RL): a parameter transfer
    /// starts from `(1 - p)` x the prior's parameters plus `p` x a fresh random initialization
    /// (He-uniform, from the run's RNG), keeping the prior's direction and giving back some of
    /// a fresh network's plasticity; the kickstarting and jump-start prior stays the model
    /// itself. In [0, 1); 0: off.
    pub shrink_perturb: f32,
}

impl Default for TransferConfig {
    fn default() -> TransferConfig {
        TransferConfig {
            prefill_steps: 0,
            lr_warmup_steps: 0,
            lr_warmup_start: 0.1,
            head_only_steps: 0,
            target_hold_steps: 0,
            kickstart_weight: 0.0,
            kickstart_steps: 0,
            kickstart_temperature: 0.1,
            jumpstart_steps: 0,
            jumpstart_stages: 4,
            shrink_perturb: 0.0,
        }
    }
}

/// Episodes whose mean return the jump-start curriculum compares (its moving window).
pub const JUMPSTART_WINDOW: usize = 10;
/// The most episodes a jump-start stage lasts: the prior's greedy actions from ROBOTIS's fixed
/// restart pose can repeat one episode forever (the same collision at the same step), and a
/// window that never improves would then hold the horizon for the whole run.
pub const JUMPSTART_MAX_STAGE_EPISODES: usize = 100;

impl TransferConfig {
    /// Whether any setting is on (a run then needs its prior's Q-values).
    pub fn is_active(&self) -> bool {
        self.prefill_steps > 0 || self.kickstart_weight > 0.0 || self.jumpstart_steps > 0
    }

    /// Refuse values outside their domains, naming the field (`transfer.<field>`).
    pub fn validate(&self) -> Result<()> {
        let invalid = |field: &'static str, reason: String| Err(Error::InvalidConfig { field, reason });
        if !(0.0..=1.0).contains(&self.lr_warmup_start) {
            return invalid("transfer.lr_warmup_start", format!("must be in [0, 1], got {}", self.lr_warmup_start));
        }
        if !(self.kickstart_weight.is_finite() && self.kickstart_weight >= 0.0) {
            return invalid(
                "transfer.kickstart_weight",
                format!("must be finite and >= 0, got {}", self.kickstart_weight),
            );
        }
        if self.kickstart_weight > 0.0 && self.kickstart_steps == 0 {
            return invalid("transfer.kickstart_steps", "must be at least 1 when kickstart_weight is set".into());
        }
        if !(self.kickstart_temperature.is_finite() && self.kickstart_temperature > 0.0) {
            return invalid(
                "transfer.kickstart_temperature",
                format!("must be finite and > 0, got {}", self.kickstart_temperature),
            );
        }
        if !(0.0..1.0).contains(&self.shrink_perturb) {
            return invalid("transfer.shrink_perturb", format!("must be in [0, 1), got {}", self.shrink_perturb));
        }
        if self.jumpstart_stages == 0 {
            return invalid("transfer.jumpstart_stages", "must be at least 1".into());
        }
        Ok(())
    }

    /// The kickstarting weight at `global_step`: `kickstart_weight` falling linearly to 0 at
    /// `kickstart_steps`.
    pub fn kickstart_weight_at(&self, global_step: u64) -> f32 {
        if self.kickstart_weight <= 0.0 || global_step >= self.kickstart_steps {
            return 0.0;
        }
        self.kickstart_weight * (1.0 - global_step as f32 / self.kickstart_steps as f32)
    }

    /// Whether only the output layer learns at `global_step`, the first update being at
    /// `first_update` (`head_only_steps`).
    pub fn head_only_at(&self, global_step: u64, first_update: u64) -> bool {
        global_step < first_update.saturating_add(self.head_only_steps)
    }

    /// The learning rate's share at `global_step`, the first update being at `first_update`.
    pub fn lr_share_at(&self, global_step: u64, first_update: u64) -> f32 {
        if self.lr_warmup_steps == 0 {
            return 1.0;
        }
        let done = global_step.saturating_sub(first_update) as f32 / self.lr_warmup_steps as f32;
        self.lr_warmup_start + (1.0 - self.lr_warmup_start) * done.min(1.0)
    }
}

/// The prior's Q-values of network input rows: its frozen parameters' forward pass, or the
/// extractor's outputs the rows already hold.
pub(crate) struct Prior {
    /// `None`: the rows' last [`N_ACTIONS`] inputs are the prior's Q-values (a feature extractor).
    params: Option<MlpParams>,
    one: ForwardScratch,
    batch: ForwardScratch,
    /// `[batch, N_ACTIONS]`: the last batch's prior Q-values.
    pub(crate) q_batch: Vec<f32>,
    q_one: [f32; N_ACTIONS],
}

impl Prior {
    /// The prior of `start` for batches of `batch_size` rows; `None` from scratch.
    pub(crate) fn of(start: &Start, batch_size: usize) -> Option<Prior> {
        let params = match start {
            Start::Scratch => return None,
            Start::Params { model, .. } => Some(model.params.clone()),
            Start::Features { .. } => None,
        };
        let sizes = params.as_ref().map_or_else(|| vec![OBS_DIM, N_ACTIONS], |p| p.sizes().to_vec());
        Some(Prior {
            one: ForwardScratch::new(&sizes, 1),
            batch: ForwardScratch::new(&sizes, batch_size),
            params,
            q_batch: vec![0.0; batch_size * N_ACTIONS],
            q_one: [0.0; N_ACTIONS],
        })
    }

    /// The prior's greedy action for one network input row.
    pub(crate) fn act(&mut self, row: &[f32]) -> usize {
        match &self.params {
            Some(params) => {
                forward(params, row, 1, &mut self.one, &mut self.q_one);
                greedy_action(&self.q_one)
            }
            None => greedy_action(&row[row.len() - N_ACTIONS..]),
        }
    }

    /// The prior's Q-values of `rows` (`[batch, n_in]`) into [`Prior::q_batch`].
    pub(crate) fn values(&mut self, rows: &[f32], batch: usize) {
        match &self.params {
            Some(params) => forward(params, rows, batch, &mut self.batch, &mut self.q_batch),
            None => {
                let n_in = rows.len() / batch;
                for b in 0..batch {
                    let row = &rows[b * n_in..(b + 1) * n_in];
                    self.q_batch[b * N_ACTIONS..(b + 1) * N_ACTIONS].copy_from_slice(&row[n_in - N_ACTIONS..]);
                }
            }
        }
    }
}

/// The TD loss plus `weight` x the cross-entropy from the prior's `softmax(prior / T)` to the
/// network's `softmax(q / T)`, averaged over the batch: a gradient on every output.
pub(crate) struct KickstartLoss<'a> {
    pub(crate) td: TdLoss<'a>,
    /// `[batch, N_ACTIONS]`: the prior's Q-values of the batch.
    pub(crate) prior: &'a [f32],
    pub(crate) weight: f32,
    pub(crate) temperature: f32,
    pub(crate) stats: std::cell::Cell<TdStats>,
}

impl OutputLoss for KickstartLoss<'_> {
    fn support(&self) -> GradientSupport<'_> {
        GradientSupport::Dense
    }

    fn loss_and_gradient(&self, q: &[f32], batch: usize, n_out: usize, grad: &mut [f32]) -> f32 {
        let mut td_grad = [0.0f32; 1];
        let scale = 1.0 / batch as f32;
        let (mut cross_entropy, mut td_sum) = (0.0f32, TdStats::default());
        for b in 0..batch {
            let row = &q[b * n_out..(b + 1) * n_out];
            let actions = std::slice::from_ref(&self.td.actions[b]);
            let targets = std::slice::from_ref(&self.td.targets[b]);
            let weights = self.td.weights.map(|w| &w[b..b + 1]);
            let errors = self.td.errors.map(|e| &e[b..b + 1]);
            let one = TdLoss { actions, targets, weights, errors, ..self.td };
            let stats = one.loss_gradient_and_stats(row, 1, n_out, &mut td_grad);
            td_sum.loss += stats.loss;
            td_sum.mean_q += stats.mean_q;
            td_sum.mean_abs_td_error += stats.mean_abs_td_error;
            let p = softmax(&self.prior[b * n_out..(b + 1) * n_out], self.temperature);
            let s = softmax(row, self.temperature);
            let g = &mut grad[b * n_out..(b + 1) * n_out];
            for a in 0..n_out {
                cross_entropy -= p[a] * s[a].max(1e-30).ln();
                // d CE / d q_a = (s_a - p_a) / T.
                g[a] = self.weight * (s[a] - p[a]) / self.temperature * scale;
            }
            g[self.td.actions[b] as usize] += td_grad[0] * scale;
        }
        let td = TdStats {
            loss: td_sum.loss * scale,
            mean_q: td_sum.mean_q * scale,
            mean_abs_td_error: td_sum.mean_abs_td_error * scale,
        };
        self.stats.set(td);
        td.loss + self.weight * cross_entropy * scale
    }
}

/// `softmax(x / t)` of one row of [`N_ACTIONS`] values.
fn softmax(x: &[f32], t: f32) -> [f32; N_ACTIONS] {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut out = [0.0f32; N_ACTIONS];
    let mut sum = 0.0;
    for (o, &v) in out.iter_mut().zip(x) {
        *o = ((v - max) / t).exp();
        sum += *o;
    }
    out.iter_mut().for_each(|o| *o /= sum);
    out
}

/// The jump-start curriculum: how many first steps of an episode the prior drives.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct JumpStart {
    steps: u32,
    stages: u32,
    stage: u32,
    /// The prior's mean return: the first window's, with the prior driving `steps` steps.
    reference: Option<f32>,
    /// The episode the current stage began at.
    stage_start: usize,
}

impl JumpStart {
    pub(crate) fn new(config: &TransferConfig) -> Option<JumpStart> {
        (config.jumpstart_steps > 0).then_some(JumpStart {
            steps: config.jumpstart_steps,
            stages: config.jumpstart_stages,
            stage: 0,
            reference: None,
            stage_start: 0,
        })
    }

    /// The curriculum after the episodes of `returns` (every return so far, in order): what a
    /// resumed run rebuilds.
    pub(crate) fn replayed(config: &TransferConfig, returns: &[f32]) -> Option<JumpStart> {
        let mut jump = JumpStart::new(config)?;
        for end in 1..=returns.len() {
            jump.on_episode(&returns[..end]);
        }
        Some(jump)
    }

    /// Steps at the start of an episode the prior drives now.
    pub(crate) fn horizon(&self) -> u32 {
        (u64::from(self.steps) * u64::from(self.stages - self.stage) / u64::from(self.stages)) as u32
    }

    /// After an episode (`returns`: every return so far): set the reference from the first
    /// window, then shorten the horizon each time a stage's window reaches it.
    pub(crate) fn on_episode(&mut self, returns: &[f32]) {
        if self.stage == self.stages {
            return;
        }
        let in_stage = &returns[self.stage_start.min(returns.len())..];
        if in_stage.len() < JUMPSTART_WINDOW {
            return;
        }
        let window = &in_stage[in_stage.len() - JUMPSTART_WINDOW..];
        let mean = window.iter().sum::<f32>() / JUMPSTART_WINDOW as f32;
        let reference = *self.reference.get_or_insert(mean);
        if mean >= reference - 0.05 * reference.abs() || in_stage.len() >= JUMPSTART_MAX_STAGE_EPISODES {
            self.stage += 1;
            self.stage_start = returns.len();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_off_and_bad_values_are_refused() {
        let config = TransferConfig::default();
        assert!(!config.is_active());
        config.validate().unwrap();
        assert_eq!(config.kickstart_weight_at(0), 0.0);
        assert_eq!(config.lr_share_at(5, 0), 1.0);
        let bad = TransferConfig { kickstart_weight: 1.0, ..TransferConfig::default() };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "invalid config: transfer.kickstart_steps must be at least 1 when kickstart_weight is set"
        );
        let bad = TransferConfig { lr_warmup_start: 2.0, ..TransferConfig::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("transfer.lr_warmup_start must be in [0, 1]"));
        let bad = TransferConfig { jumpstart_stages: 0, ..TransferConfig::default() };
        assert!(bad.validate().is_err());
        let bad = TransferConfig { shrink_perturb: 1.0, ..TransferConfig::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("transfer.shrink_perturb must be in [0, 1)"));
    }

    /// Shrink and perturb: the run starts at `(1 - p) prior + p fresh`, the fresh network the
    /// same draw for every p (so p = 0.25 lands halfway to where p = 0.5 does), and p = 0 at the
    /// prior itself. No update happens in these runs (learning starts after their budget).
    #[test]
    fn shrink_and_perturb_starts_between_the_prior_and_a_fresh_network() {
        let arena = lfrl_sim::ArenaSpec::builtin("env2").unwrap();
        let dqn = crate::DqnConfig { total_timesteps: 20, learning_starts: 100, ..crate::DqnConfig::default() };
        let scratch = crate::TrainRequest::new(arena, lfrl_sim::SimConfig::default(), dqn, 3);
        // Another seed than the transfers': a prior drawn from theirs would be their fresh draw.
        let other = crate::TrainRequest { seed: 4, ..scratch.clone() };
        let prior = crate::train(&other, &mut crate::NoObserver).unwrap().model;
        let start_with = |p: f32| {
            let mut request = scratch.clone();
            request.dqn.transfer.shrink_perturb = p;
            request.start = Start::Params { model: Box::new(prior.clone()), name: "prior.st".into() };
            crate::train(&request, &mut crate::NoObserver).unwrap().model.params
        };
        assert_eq!(start_with(0.0), prior.params);
        let (half, quarter) = (start_with(0.5), start_with(0.25));
        let mut moved = 0.0f32;
        for ((h, q), w) in half.tensors().zip(quarter.tensors()).zip(prior.params.tensors()) {
            for ((&h, &q), &w) in h.iter().zip(q).zip(w) {
                assert!(((q - w) - 0.5 * (h - w)).abs() < 1e-5, "{q} is not halfway from {w} to {h}");
                moved = moved.max((h - w).abs());
            }
        }
        assert!(moved > 0.01, "the blend moves the parameters ({moved})");
    }

    #[test]
    fn kickstart_weight_falls_to_zero_and_warm_up_rises_to_one() {
        let config = TransferConfig { kickstart_weight: 2.0, kickstart_steps: 100, ..TransferConfig::default() };
        assert_eq!(config.kickstart_weight_at(0), 2.0);
        assert_eq!(config.kickstart_weight_at(50), 1.0);
        assert_eq!(config.kickstart_weight_at(100), 0.0);
        assert_eq!(config.kickstart_weight_at(10_000), 0.0);
        let config = TransferConfig { lr_warmup_steps: 100, lr_warmup_start: 0.2, ..TransferConfig::default() };
        assert_eq!(config.lr_share_at(1000, 1000), 0.2);
        assert!((config.lr_share_at(1050, 1000) - 0.6).abs() < 1e-6);
        assert_eq!(config.lr_share_at(5000, 1000), 1.0);
    }

    #[test]
    fn jump_start_shortens_its_horizon_as_returns_reach_the_priors() {
        let config = TransferConfig { jumpstart_steps: 200, jumpstart_stages: 4, ..TransferConfig::default() };
        let mut jump = JumpStart::new(&config).unwrap();
        assert_eq!(jump.horizon(), 200);
        let mut returns = vec![100.0; JUMPSTART_WINDOW];
        jump.on_episode(&returns);
        assert_eq!(jump.horizon(), 150, "the first window sets the reference and passes it");
        // Worse returns keep the stage; returns back at the reference pass it.
        returns.extend([10.0; JUMPSTART_WINDOW]);
        for end in JUMPSTART_WINDOW + 1..=returns.len() {
            jump.on_episode(&returns[..end]);
        }
        assert_eq!(jump.horizon(), 150);
        returns.extend([99.0; JUMPSTART_WINDOW]);
        for end in 2 * JUMPSTART_WINDOW + 1..=returns.len() {
            jump.on_episode(&returns[..end]);
        }
        assert_eq!(jump.horizon(), 100);
        assert_eq!(JumpStart::replayed(&config, &returns), Some(jump.clone()));
        // A stage that never reaches the reference ends after its most episodes.
        let start = returns.len();
        returns.extend(vec![0.0; JUMPSTART_MAX_STAGE_EPISODES]);
        for end in start + 1..=returns.len() {
            jump.on_episode(&returns[..end]);
        }
        assert_eq!(jump.horizon(), 50);
    }

    #[test]
    fn kickstart_gradient_is_the_cross_entropy_gradient_plus_the_td_gradient() {
        let q = [0.1f32, 0.2, 0.3, 0.4, 0.5];
        let prior = [0.5f32, 0.4, 0.3, 0.2, 0.1];
        let (actions, targets) = ([2u32], [1.0f32]);
        let td = TdLoss::new(&crate::network::OptimizerConfig::default(), &actions, &targets);
        let loss = KickstartLoss { td, prior: &prior, weight: 0.5, temperature: 0.1, stats: Default::default() };
        let mut grad = [0.0f32; 5];
        let value = loss.loss_and_gradient(&q, 1, 5, &mut grad);
        // Numerical gradient of the loss.
        for a in 0..5 {
            let mut up = q;
            up[a] += 1e-3;
            let mut down = q;
            down[a] -= 1e-3;
            let mut scratch = [0.0f32; 5];
            let numeric = (loss.loss_and_gradient(&up, 1, 5, &mut scratch)
                - loss.loss_and_gradient(&down, 1, 5, &mut scratch))
                / 2e-3;
            assert!((numeric - grad[a]).abs() < 2e-2, "action {a}: {numeric} vs {}", grad[a]);
        }
        assert!(value > (0.3f32 - 1.0).powi(2), "the cross-entropy adds to the TD loss");
    }
}
