//! `[dqn.recurrent]`: a GRU in front of the Q-network, which sees the scaled observation and
//! the GRU's state (`[x, h]`, `n_x + units` inputs), and the sequence TD update that trains
//! both (R2D2's recipe, Kapturowski et al. 2019: sequences from replay, each started from the
//! state stored with its first transition, a burn-in that only warms the state up, and
//! backpropagation through time over the rest).
//!
//! The state resets to zero when an episode starts, while acting and inside a sequence. A
//! transition's stored input is `[x_t, h_t]`, `h_t` the state after `x_t` under the
//! parameters of the moment it was acted on; the update recomputes the states with the current
//! parameters from the first transition's stored state.

use lfrl_sim::N_ACTIONS;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::config::DqnConfig;
use crate::network::{ForwardScratch, GruOptimizer, GruParams, GruUnroll, MlpParams, QNetwork, forward, greedy_action};
use crate::replay::ReplayBuffer;
use crate::td::{RecordedTdLoss, TdLoss, TdStats};
use crate::{Error, Result};

/// Most [`RecurrentConfig::units`].
pub const MAX_RECURRENT_UNITS: usize = 1024;
/// Most steps of a sequence, burn-in included.
pub const MAX_SEQUENCE: usize = 256;

/// `[dqn.recurrent]`: a recurrent layer (GRU) whose state the Q-network sees beside the
/// observation. Off with `units = 0` (the default, the bits of a run without it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecurrentConfig {
    /// Units of the GRU's state; 0: off.
    pub units: usize,
    /// Steps of each sampled sequence the loss is taken on; `batch_size` must be a multiple of
    /// it (`batch_size / sequence` sequences an update, `batch_size` TD errors).
    pub sequence: usize,
    /// Steps before those that only warm the state up (no loss, no gradient).
    pub burn_in: usize,
}

impl Default for RecurrentConfig {
    fn default() -> RecurrentConfig {
        RecurrentConfig { units: 0, sequence: 8, burn_in: 4 }
    }
}

impl RecurrentConfig {
    /// Whether the layer is on.
    pub fn is_active(&self) -> bool {
        self.units > 0
    }

    /// Whether it is the default (off, default lengths): left out of a written config.
    pub fn is_default(&self) -> bool {
        *self == RecurrentConfig::default()
    }

    /// Refuse sizes out of range and the settings it does not work with, naming the field.
    pub(crate) fn validate(&self, dqn: &DqnConfig) -> Result<()> {
        if !self.is_active() {
            return Ok(());
        }
        let invalid = |field: &'static str, reason: String| Err(Error::InvalidConfig { field, reason });
        if self.units > MAX_RECURRENT_UNITS {
            return invalid("recurrent.units", format!("must be at most {MAX_RECURRENT_UNITS}, got {}", self.units));
        }
        if self.sequence == 0 || self.sequence + self.burn_in > MAX_SEQUENCE {
            return invalid(
                "recurrent.sequence",
                format!(
                    "must be at least 1 and, with burn_in, at most {MAX_SEQUENCE}; got {} + {}",
                    self.sequence, self.burn_in
                ),
            );
        }
        if !dqn.batch_size.is_multiple_of(self.sequence) {
            return invalid(
                "batch_size",
                format!(
                    "must be a multiple of recurrent.sequence = {} with a recurrent layer, got {}",
                    self.sequence, dqn.batch_size
                ),
            );
        }
        let unsupported = [
            (dqn.hidden.is_empty(), "hidden", "a network with a hidden layer"),
            (dqn.prioritized.is_active(), "prioritized.alpha", "uniform replay (prioritized.alpha = 0)"),
            (dqn.optimizer.max_grad_norm.is_some(), "max_grad_norm", "no gradient clipping"),
            (dqn.transfer.is_active(), "transfer", "no prior driving or kickstarting ([dqn.transfer])"),
            (dqn.backend != crate::Backend::Fast, "backend", "the fast backend"),
        ];
        for (refused, field, needs) in unsupported {
            if refused {
                return invalid(field, format!("a recurrent layer ([dqn.recurrent] units > 0) needs {needs}"));
            }
        }
        Ok(())
    }
}

/// Refuse a start that does not fit the run's recurrent layer: a model with another layer (or
/// none when the run has one, or one when it has none), or a feature extractor beside it.
pub(crate) fn check_start(start: &crate::Start, config: &RecurrentConfig) -> Result<()> {
    let units = |gru: Option<&GruParams>| gru.map_or(0, GruParams::units);
    let incompatible = |text: String| Err(Error::Incompatible(text));
    match start {
        crate::Start::Features { .. } if config.is_active() => {
            incompatible("a recurrent layer ([dqn.recurrent]) and a feature extractor do not combine".to_string())
        }
        crate::Start::Params { model, .. } if config.is_active() && model.extractor.is_some() => {
            incompatible("a recurrent layer ([dqn.recurrent]) and a feature extractor do not combine".to_string())
        }
        crate::Start::Params { model, name } if units(model.recurrent.as_ref()) != config.units => {
            let describe = |units: usize| match units {
                0 => "no recurrent layer".to_string(),
                n => format!("a recurrent layer of {n} units"),
            };
            incompatible(format!(
                "{name} has {}, this run {} ([dqn.recurrent] units): the parameters do not transfer",
                describe(units(model.recurrent.as_ref())),
                describe(config.units)
            ))
        }
        _ => Ok(()),
    }
}

/// The run's first recurrent layer and its zero state: the start model's (parameter
/// transfer), or PyTorch's random init on `n_x` inputs drawn from `rng`; `None` when off.
pub(crate) fn initial_layer(
    start: &crate::Start,
    config: &RecurrentConfig,
    n_x: usize,
    rng: &mut impl Rng,
) -> Option<(GruParams, crate::network::GruState)> {
    if !config.is_active() {
        return None;
    }
    let gru = match start {
        crate::Start::Params { model, .. } if model.recurrent.is_some() => model.recurrent.clone().expect("checked"),
        _ => GruParams::new_random(n_x, config.units, rng),
    };
    Some((gru, crate::network::GruState::new(config.units)))
}

/// The buffers and the target GRU of the sequence TD update, allocated once. The online GRU
/// lives with the inputs (it also acts); this holds its optimizer's moments.
pub(crate) struct SequenceUpdate {
    /// Values of the observation part of an input.
    n_x: usize,
    units: usize,
    sequences: usize,
    burn_in: usize,
    /// Steps unrolled: burn-in, trained, and the `n_step - 1` after them that n-step returns
    /// may bootstrap from.
    steps: usize,
    /// The trained steps: `burn_in..burn_in + sequence`.
    trained: usize,
    n_step: usize,
    pub(crate) target: GruParams,
    pub(crate) optimizer: GruOptimizer,
    starts: Vec<usize>,
    /// The sequences through the online and the target GRU.
    online: GruUnroll,
    target_unroll: GruUnroll,
    /// One step from each trained state on the next observation, online (Double DQN) and target.
    next_online: GruUnroll,
    next_target: GruUnroll,
    /// `[batch, n_x + units]`: the network inputs of the trained steps, of their next
    /// observations under the target GRU, and under the online GRU.
    inputs: Vec<f32>,
    next_inputs: Vec<f32>,
    next_inputs_online: Vec<f32>,
    d_inputs: Vec<f32>,
    /// `[steps * sequences]`, time-major: every unrolled step's reward, terminated flag and
    /// next observation (`[.., n_x]`).
    step_rewards: Vec<f32>,
    step_terminated: Vec<f32>,
    next_x: Vec<f32>,
    /// `[batch]`, row `(t - burn_in) * sequences + s`: the action, the n-step return, its
    /// bootstrap's discount (`gamma^k`, 0 when it terminated) and the step it bootstraps from.
    actions: Vec<u32>,
    returns: Vec<f32>,
    discount: Vec<f32>,
    bootstrap: Vec<usize>,
    td_target: Vec<f32>,
    /// `[batch, n_actions]`.
    q_next: Vec<f32>,
    q_next_online: Vec<f32>,
    scratch: ForwardScratch,
}

impl SequenceUpdate {
    /// The update of `dqn` for networks of layer widths `sizes` (`sizes[0] = n_x + units`),
    /// its target GRU a copy of `online`.
    pub(crate) fn new(dqn: &DqnConfig, sizes: &[usize], online: &GruParams) -> SequenceUpdate {
        let config = &dqn.recurrent;
        let (units, n_x) = (online.units(), online.n_inputs());
        let (sequences, batch) = (dqn.batch_size / config.sequence, dqn.batch_size);
        let steps = config.burn_in + config.sequence + dqn.n_step - 1;
        let n_in = n_x + units;
        SequenceUpdate {
            n_x,
            units,
            sequences,
            burn_in: config.burn_in,
            steps,
            trained: config.sequence,
            n_step: dqn.n_step,
            target: online.clone(),
            optimizer: GruOptimizer::new(online),
            starts: vec![0; sequences],
            online: GruUnroll::new(n_x, units, steps, sequences),
            target_unroll: GruUnroll::new(n_x, units, steps, sequences),
            next_online: GruUnroll::new(n_x, units, 1, batch),
            next_target: GruUnroll::new(n_x, units, 1, batch),
            inputs: vec![0.0; batch * n_in],
            next_inputs: vec![0.0; batch * n_in],
            next_inputs_online: vec![0.0; batch * n_in],
            d_inputs: vec![0.0; batch * n_in],
            step_rewards: vec![0.0; steps * sequences],
            step_terminated: vec![0.0; steps * sequences],
            next_x: vec![0.0; steps * sequences * n_x],
            actions: vec![0; batch],
            returns: vec![0.0; batch],
            discount: vec![0.0; batch],
            bootstrap: vec![0; batch],
            td_target: vec![0.0; batch],
            q_next: vec![0.0; batch * N_ACTIONS],
            q_next_online: vec![0.0; batch * N_ACTIONS],
            scratch: ForwardScratch::new(sizes, batch),
        }
    }

    /// Transitions a sequence takes from replay: the first gives the stored state, the rest
    /// are unrolled.
    pub(crate) fn transitions(&self) -> usize {
        self.steps + 1
    }

    /// Mean |Q| of the target network on the last update's next inputs (the metrics').
    pub(crate) fn mean_abs_q_next(&self) -> f32 {
        (self.q_next.iter().map(|q| f64::from(q.abs())).sum::<f64>() / self.q_next.len() as f64) as f32
    }

    /// One update: sample the sequences, unroll both GRUs, take the TD step of the network
    /// and backpropagate its input gradient through the online GRU, which then steps.
    pub(crate) fn step(
        &mut self,
        dqn: &DqnConfig,
        rng: &mut impl Rng,
        replay: &ReplayBuffer,
        q_network: &mut dyn QNetwork,
        target_params: &MlpParams,
        online_gru: &mut GruParams,
    ) -> TdStats {
        self.gather(rng, replay, dqn.gamma);
        self.online.forward(online_gru);
        self.target_unroll.forward(&self.target);
        let (n_x, u, rows) = (self.n_x, self.units, self.sequences);
        let batch = dqn.batch_size;
        // The bootstrap: one step of each GRU on the next observation of the return's last
        // transition, from the state before it.
        for (row, &i) in self.bootstrap.iter().enumerate() {
            self.next_target.x[row * n_x..(row + 1) * n_x].copy_from_slice(&self.next_x[i * n_x..(i + 1) * n_x]);
            self.next_target.h0[row * u..(row + 1) * u].copy_from_slice(&self.target_unroll.h[i * u..(i + 1) * u]);
            self.next_online.h0[row * u..(row + 1) * u].copy_from_slice(&self.online.h[i * u..(i + 1) * u]);
        }
        self.next_target.forward(&self.target);
        let trained = self.burn_in * rows..(self.burn_in + self.trained) * rows;
        let x = &self.online.x[trained.start * n_x..trained.end * n_x];
        join_inputs(x, &self.online.h[trained.start * u..trained.end * u], (n_x, u), &mut self.inputs);
        join_inputs(&self.next_target.x, &self.next_target.h, (n_x, u), &mut self.next_inputs);
        forward(target_params, &self.next_inputs, batch, &mut self.scratch, &mut self.q_next);
        if dqn.double_dqn {
            self.next_online.x.copy_from_slice(&self.next_target.x);
            self.next_online.forward(online_gru);
            join_inputs(&self.next_online.x, &self.next_online.h, (n_x, u), &mut self.next_inputs_online);
            q_network.forward(&self.next_inputs_online, batch, &mut self.q_next_online);
        }
        for i in 0..batch {
            let row = &self.q_next[i * N_ACTIONS..(i + 1) * N_ACTIONS];
            let next_value = if dqn.double_dqn {
                row[greedy_action(&self.q_next_online[i * N_ACTIONS..(i + 1) * N_ACTIONS])]
            } else {
                row.iter().copied().fold(f32::NEG_INFINITY, f32::max)
            };
            self.td_target[i] = self.returns[i] + self.discount[i] * next_value;
        }
        let td_loss = RecordedTdLoss {
            loss: TdLoss::new(&dqn.optimizer, &self.actions, &self.td_target),
            stats: Default::default(),
        };
        q_network
            .train_step_with_input_gradient(&self.inputs, batch, &td_loss, &mut self.d_inputs)
            .expect("the recurrent layer is refused for backends without input gradients");
        let d_h = &mut self.online.d_h;
        d_h.fill(0.0);
        let trained_d_h = &mut d_h[trained.start * u..trained.end * u];
        for (dst, src) in trained_d_h.chunks_exact_mut(u).zip(self.d_inputs.chunks_exact(n_x + u)) {
            dst.copy_from_slice(&src[n_x..]);
        }
        self.online.backward(online_gru, self.burn_in);
        self.optimizer.apply(&dqn.optimizer, online_gru, &self.online.grads);
        td_loss.stats.get()
    }

    /// Draw the sequences and lay them out time-major: the GRUs' inputs, first states and
    /// resets, every step's reward, flag and next observation, and the trained steps' actions
    /// and n-step returns (Sutton & Barto 2018, ch. 7: up to `n_step` rewards while the
    /// episode runs on, discounted by `gamma`).
    fn gather(&mut self, rng: &mut impl Rng, replay: &ReplayBuffer, gamma: f32) {
        let (n_x, u, rows) = (self.n_x, self.units, self.sequences);
        replay.sample_sequences(rng, self.transitions(), &mut self.starts);
        for (s, &start) in self.starts.iter().enumerate() {
            self.online.h0[s * u..(s + 1) * u].copy_from_slice(&replay.obs_at(start)[n_x..]);
            let mut previous = start;
            for t in 0..self.steps {
                let slot = replay.slot_after(start, t + 1);
                let obs = replay.obs_at(slot);
                let i = t * rows + s;
                // A transition that does not continue the one before (its input is not the
                // other's next input) starts an episode: the state resets.
                let continues = obs == replay.next_obs_at(previous);
                self.online.carry[i] = if continues { 1.0 } else { 0.0 };
                self.online.x[i * n_x..(i + 1) * n_x].copy_from_slice(&obs[..n_x]);
                self.next_x[i * n_x..(i + 1) * n_x].copy_from_slice(&replay.next_obs_at(slot)[..n_x]);
                let (action, reward, terminated) = replay.step_at(slot);
                (self.step_rewards[i], self.step_terminated[i]) = (reward, terminated);
                if (self.burn_in..self.burn_in + self.trained).contains(&t) {
                    self.actions[(t - self.burn_in) * rows + s] = action;
                }
                previous = slot;
            }
            for t in self.burn_in..self.burn_in + self.trained {
                let row = (t - self.burn_in) * rows + s;
                let (mut last, mut total, mut discount) = (t, self.step_rewards[t * rows + s], gamma);
                for _ in 1..self.n_step {
                    let next = last + 1;
                    if self.step_terminated[last * rows + s] != 0.0 || self.online.carry[next * rows + s] == 0.0 {
                        break;
                    }
                    total += discount * self.step_rewards[next * rows + s];
                    discount *= gamma;
                    last = next;
                }
                let terminated = self.step_terminated[last * rows + s];
                (self.returns[row], self.discount[row]) = (total, discount * (1.0 - terminated));
                self.bootstrap[row] = last * rows + s;
            }
        }
        self.target_unroll.x.copy_from_slice(&self.online.x);
        self.target_unroll.h0.copy_from_slice(&self.online.h0);
        self.target_unroll.carry.copy_from_slice(&self.online.carry);
    }
}

/// `out[r] = [x[r], h[r]]` for every row of `out`.
fn join_inputs(x: &[f32], h: &[f32], (n_x, units): (usize, usize), out: &mut [f32]) {
    let rows = out.chunks_exact_mut(n_x + units).zip(x.chunks_exact(n_x)).zip(h.chunks_exact(units));
    for ((row, x), h) in rows {
        row[..n_x].copy_from_slice(x);
        row[n_x..].copy_from_slice(h);
    }
}
