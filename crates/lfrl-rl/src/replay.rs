//! A preallocated replay buffer, drawn uniformly or by priority ([`priority`]).

use rand::Rng;

use crate::{Error, Result};

pub(crate) mod priority;
mod sequence;

use priority::{Priorities, PrioritizedConfig};

/// Ring buffer of transitions `(obs, action, reward, next_obs, terminated)`, stored flat.
///
/// All memory is allocated in [`ReplayBuffer::new`]; `push` and `sample` never allocate.
pub struct ReplayBuffer {
    obs_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,      // [capacity, obs_dim]
    next_obs: Vec<f32>, // [capacity, obs_dim]
    actions: Vec<u32>,
    rewards: Vec<f32>,
    terminated: Vec<f32>, // 1.0 when the episode terminated (no bootstrap), else 0.0
    /// The slots' priorities with prioritized replay ([`ReplayBuffer::prioritize`]).
    priorities: Option<Priorities>,
}

/// A sampled minibatch, reused between calls.
pub struct Batch {
    /// Transitions in the batch.
    pub size: usize,
    /// Observations, `[size, obs_dim]`.
    pub obs: Vec<f32>,
    /// Next observations, `[size, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// Actions taken, `[size]`.
    pub actions: Vec<u32>,
    /// Rewards received, `[size]`.
    pub rewards: Vec<f32>,
    /// 1.0 where the episode terminated (no bootstrap), else 0.0, `[size]`.
    pub terminated: Vec<f32>,
    /// The bootstrap's discount, `gamma^k` for the k rewards `rewards` sums, `[size]`.
    pub discount: Vec<f32>,
    /// Each row's loss weight, `[size]`: 1 with uniform draws, the importance-sampling weight
    /// with prioritized ones (`[dqn.prioritized]`).
    pub weights: Vec<f32>,
    /// The slots drawn for this batch, `[size]`: drawn first, so that their rows are fetched
    /// from memory side by side ([`ReplayBuffer::sample`]).
    drawn: Vec<usize>,
    /// Prioritized draws' running sums, `[size]`.
    masses: Vec<f64>,
}

impl Batch {
    /// Buffers for `size` transitions of `obs_dim` values.
    pub fn new(size: usize, obs_dim: usize) -> Batch {
        Batch {
            size,
            obs: vec![0.0; size * obs_dim],
            next_obs: vec![0.0; size * obs_dim],
            actions: vec![0; size],
            rewards: vec![0.0; size],
            terminated: vec![0.0; size],
            discount: vec![0.0; size],
            weights: vec![1.0; size],
            drawn: vec![0; size],
            masses: vec![0.0; size],
        }
    }
}

impl ReplayBuffer {
    /// A buffer holding the latest `capacity` transitions of `obs_dim` values, its
    /// [`ReplayBuffer::bytes`] allocated up front. An allocation the system refuses is an
    /// [`Error::Allocation`] naming the bytes, not an abort.
    pub fn new(capacity: usize, obs_dim: usize) -> Result<ReplayBuffer> {
        assert!(capacity > 0, "replay capacity must be positive");
        let bytes = ReplayBuffer::bytes(capacity, obs_dim);
        let refused = |reason: String| Error::Allocation {
            what: format!("a replay buffer of {capacity} transitions of {obs_dim} inputs"),
            bytes,
            reason,
        };
        let rows = capacity.checked_mul(obs_dim).ok_or_else(|| refused("capacity overflow".to_string()))?;
        let zeros = |n: usize| -> Result<Vec<f32>> {
            let mut v = Vec::new();
            v.try_reserve_exact(n).map_err(|e| refused(e.to_string()))?;
            v.resize(n, 0.0);
            Ok(v)
        };
        let obs = zeros(rows)?;
        let next_obs = zeros(rows)?;
        let mut actions = Vec::new();
        actions.try_reserve_exact(capacity).map_err(|e| refused(e.to_string()))?;
        actions.resize(capacity, 0);
        Ok(ReplayBuffer {
            obs_dim,
            capacity,
            len: 0,
            next: 0,
            obs,
            next_obs,
            actions,
            rewards: zeros(capacity)?,
            terminated: zeros(capacity)?,
            priorities: None,
        })
    }

    /// Draw by priority from now on (`config` active; the buffer still empty): see
    /// [`priority`]. Allocates [`Priorities::bytes`] more.
    pub(crate) fn prioritize(&mut self, config: &PrioritizedConfig) -> Result<()> {
        assert!(self.is_empty() && config.is_active(), "prioritize an empty buffer with alpha > 0");
        self.priorities = Some(Priorities::new(self.capacity, config)?);
        Ok(())
    }

    /// Whether draws go by priority.
    pub(crate) fn is_prioritized(&self) -> bool {
        self.priorities.is_some()
    }

    /// Bytes a buffer of `capacity` transitions of `obs_dim` values allocates: two observations
    /// (f32) and an action (u32), a reward and a terminated flag (f32) per transition, 236 for
    /// the 28-value observation. Saturates instead of overflowing.
    pub fn bytes(capacity: usize, obs_dim: usize) -> u64 {
        (capacity as u64).saturating_mul(4 * (2 * obs_dim as u64 + 3))
    }

    /// Number of stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Values of one observation.
    pub(crate) fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Store one transition, overwriting the oldest when full.
    pub fn push(&mut self, obs: &[f32], action: usize, reward: f32, next_obs: &[f32], terminated: bool) {
        let d = self.obs_dim;
        let i = self.next;
        self.obs[i * d..(i + 1) * d].copy_from_slice(obs);
        self.next_obs[i * d..(i + 1) * d].copy_from_slice(next_obs);
        self.actions[i] = action as u32;
        self.rewards[i] = reward;
        self.terminated[i] = if terminated { 1.0 } else { 0.0 };
        if let Some(priorities) = &mut self.priorities {
            priorities.set_new(i);
        }
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// The stored transitions as flat arrays of their first `len` slots (a buffer not yet full
    /// fills its slots in order), and the slot written next: what a checkpoint saves.
    pub(crate) fn filled(&self) -> ReplayParts<'_> {
        let (n, d) = (self.len, self.obs_dim);
        ReplayParts {
            next: self.next,
            obs: &self.obs[..n * d],
            next_obs: &self.next_obs[..n * d],
            actions: &self.actions[..n],
            rewards: &self.rewards[..n],
            terminated: &self.terminated[..n],
        }
    }

    /// The stored slots' priorities and the largest given, with prioritized replay: what a
    /// checkpoint saves beside [`ReplayBuffer::filled`].
    pub(crate) fn priority_leaves(&self) -> Option<(Vec<f32>, f32)> {
        self.priorities.as_ref().map(|p| p.leaves(self.len))
    }

    /// Puts back what [`ReplayBuffer::priority_leaves`] gave, after [`ReplayBuffer::refill`]
    /// into a [`ReplayBuffer::prioritize`]d buffer: one priority per stored transition.
    pub(crate) fn refill_priorities(&mut self, leaves: &[f32], max_priority: f32) -> std::result::Result<(), String> {
        if leaves.len() != self.len {
            return Err(format!("{} priorities for {} stored transitions", leaves.len(), self.len));
        }
        self.priorities.as_mut().expect("a prioritized buffer").refill(leaves, max_priority)
    }

    /// Puts back what [`ReplayBuffer::filled`] gave, into this (empty, same-shaped) buffer.
    pub(crate) fn refill(&mut self, parts: &ReplayParts<'_>) -> std::result::Result<(), String> {
        let (n, d) = (parts.actions.len(), self.obs_dim);
        let consistent = parts.obs.len() == n * d
            && parts.next_obs.len() == n * d
            && parts.rewards.len() == n
            && parts.terminated.len() == n
            && n <= self.capacity
            && (if n < self.capacity { parts.next == n } else { parts.next < self.capacity });
        if !consistent {
            return Err(format!(
                "the replay buffer of {n} transitions (next slot {}) does not fit a buffer of {} transitions of {d} inputs",
                parts.next, self.capacity
            ));
        }
        if let Some(i) = parts.actions.iter().position(|&a| a as usize >= lfrl_sim::N_ACTIONS) {
            return Err(format!(
                "replay.actions[{i}] is {}, out of range for {} actions",
                parts.actions[i],
                lfrl_sim::N_ACTIONS
            ));
        }
        if let Some(i) = parts.terminated.iter().position(|&t| t != 0.0 && t != 1.0) {
            return Err(format!("replay.terminated[{i}] is {}, not 0 or 1", parts.terminated[i]));
        }
        for (name, values) in [("obs", parts.obs), ("next_obs", parts.next_obs), ("rewards", parts.rewards)] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(format!("replay.{name}[{i}] is {}, not a finite number", values[i]));
            }
        }
        self.obs[..n * d].copy_from_slice(parts.obs);
        self.next_obs[..n * d].copy_from_slice(parts.next_obs);
        self.actions[..n].copy_from_slice(parts.actions);
        self.rewards[..n].copy_from_slice(parts.rewards);
        self.terminated[..n].copy_from_slice(parts.terminated);
        self.len = n;
        self.next = parts.next;
        Ok(())
    }

    /// Fill `batch` with `batch.size` transitions drawn uniformly with replacement, each with
    /// the n-step return of up to `n_step` rewards discounted by `gamma` (1: the transition's
    /// own). A return runs on through the transitions stored after the drawn one while each
    /// continues the last (its observation is the last's next observation, which a reset
    /// breaks) and none terminated, up to the newest; `next_obs`, `terminated` and `discount`
    /// are those of its last transition.
    pub fn sample(&self, rng: &mut impl Rng, batch: &mut Batch, n_step: usize, gamma: f32) {
        assert!(!self.is_empty(), "sample from an empty replay buffer");
        // The slots first (the same draws, in the same order, as one at a time), the rows of
        // each asked of memory at once: a buffer of 100,000 transitions is larger than the
        // caches, and the rows of every sample are then fetched side by side, not in turn.
        for b in 0..batch.size {
            let i = rng.random_range(0..self.len);
            batch.drawn[b] = i;
            self.prefetch_rows(i, n_step);
        }
        self.fill(batch, n_step, gamma);
    }

    /// [`ReplayBuffer::sample`] by priority (a [`ReplayBuffer::prioritize`]d buffer): row `b`
    /// drawn in the `b`-th of `batch.size` equal parts of the priorities' sum, with
    /// probability `P(i) = p_i / sum p`, its `weights` entry `(len P(i))^-beta` over the
    /// batch's largest.
    pub(crate) fn sample_prioritized(
        &self,
        rng: &mut impl Rng,
        batch: &mut Batch,
        n_step: usize,
        gamma: f32,
        beta: f32,
    ) {
        assert!(!self.is_empty(), "sample from an empty replay buffer");
        let priorities = self.priorities.as_ref().expect("a prioritized buffer");
        let total = priorities.total();
        let part = total / batch.size as f64;
        for (b, mass) in batch.masses.iter_mut().enumerate() {
            *mass = (b as f64 + rng.random::<f64>()) * part;
        }
        priorities.find_all(&mut batch.masses, &mut batch.drawn, self.len);
        let mut largest = 0.0f32;
        for b in 0..batch.size {
            let i = batch.drawn[b];
            self.prefetch_rows(i, n_step);
            let probability = f64::from(priorities.get(i)) / total;
            let weight = (self.len as f64 * probability).powf(-f64::from(beta)) as f32;
            batch.weights[b] = weight;
            largest = largest.max(weight);
        }
        for weight in &mut batch.weights[..batch.size] {
            *weight /= largest;
        }
        self.fill(batch, n_step, gamma);
    }

    /// After an update on `batch` (drawn by [`ReplayBuffer::sample_prioritized`]): each drawn
    /// slot's priority from its row's TD error, in the order drawn (a slot drawn twice keeps
    /// its last row's).
    pub(crate) fn set_priorities(&mut self, batch: &Batch, td_errors: &[f32]) {
        let priorities = self.priorities.as_mut().expect("a prioritized buffer");
        for (&i, &error) in batch.drawn[..batch.size].iter().zip(td_errors) {
            priorities.set_error(i, error);
        }
    }

    fn prefetch_rows(&self, i: usize, n_step: usize) {
        let d = self.obs_dim;
        let rows = n_step.min(self.capacity - i);
        prefetch(&self.obs[i * d..(i + rows) * d]);
        prefetch(&self.next_obs[i * d..(i + rows) * d]);
    }

    /// The rows of the slots in `batch.drawn`, with their n-step returns.
    fn fill(&self, batch: &mut Batch, n_step: usize, gamma: f32) {
        let d = self.obs_dim;
        for b in 0..batch.size {
            let i = batch.drawn[b];
            let (mut last, mut reward, mut discount) = (i, self.rewards[i], gamma);
            for _ in 1..n_step {
                let k = (last + 1) % self.capacity;
                let continues = self.terminated[last] == 0.0
                    && k != self.next
                    && self.obs[k * d..(k + 1) * d] == self.next_obs[last * d..(last + 1) * d];
                if !continues {
                    break;
                }
                reward += discount * self.rewards[k];
                discount *= gamma;
                last = k;
            }
            batch.obs[b * d..(b + 1) * d].copy_from_slice(&self.obs[i * d..(i + 1) * d]);
            batch.next_obs[b * d..(b + 1) * d].copy_from_slice(&self.next_obs[last * d..(last + 1) * d]);
            batch.actions[b] = self.actions[i];
            batch.rewards[b] = reward;
            batch.terminated[b] = self.terminated[last];
            batch.discount[b] = discount;
        }
    }
}

/// Ask the memory for the cache lines of `values` ahead of their use: a hint, which changes no
/// value (and does nothing off x86-64).
#[inline]
fn prefetch<T>(values: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let line = (64 / std::mem::size_of::<T>()).max(1);
        let mut at = 0;
        while at < values.len() {
            // SAFETY: SSE is part of x86-64, and a prefetch reads nothing the program sees
            // (the address is inside a live slice anyway).
            unsafe { _mm_prefetch::<_MM_HINT_T0>(values[at..].as_ptr().cast()) };
            at += line;
        }
        // The last line, which the steps above miss when the slice starts inside a line.
        if let Some(last) = values.last() {
            // SAFETY: as above.
            unsafe { _mm_prefetch::<_MM_HINT_T0>((last as *const T).cast()) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = values;
}

/// A [`ReplayBuffer`]'s stored transitions, borrowed ([`ReplayBuffer::filled`]).
pub(crate) struct ReplayParts<'a> {
    /// The slot the next transition goes to.
    pub next: usize,
    pub obs: &'a [f32],
    pub next_obs: &'a [f32],
    pub actions: &'a [u32],
    pub rewards: &'a [f32],
    pub terminated: &'a [f32],
}

/// The raw observations (as the environment gives them, before input scaling) of the
/// transitions a [`ReplayBuffer`] of the same capacity holds: pushed once per environment step
/// beside the transition, overwritten oldest first. `lfrl train --keep-states` samples the
/// model file's `states` from it.
pub struct StateLog {
    obs_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>, // [capacity, obs_dim]
}

impl StateLog {
    /// A log of the latest `capacity` observations of `obs_dim` values, allocated up front (an
    /// allocation the system refuses is an [`Error::Allocation`]).
    pub fn new(capacity: usize, obs_dim: usize) -> Result<StateLog> {
        assert!(capacity > 0, "state log capacity must be positive");
        let refused = |reason: String| Error::Allocation {
            what: format!("a log of {capacity} observations of {obs_dim} values"),
            bytes: (capacity as u64).saturating_mul(4 * obs_dim as u64),
            reason,
        };
        let n = capacity.checked_mul(obs_dim).ok_or_else(|| refused("capacity overflow".to_string()))?;
        let mut obs = Vec::new();
        obs.try_reserve_exact(n).map_err(|e| refused(e.to_string()))?;
        obs.resize(n, 0.0);
        Ok(StateLog { obs_dim, capacity, len: 0, next: 0, obs })
    }

    /// Observations stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Store one observation, overwriting the oldest when full.
    pub fn push(&mut self, obs: &[f32]) {
        let d = self.obs_dim;
        self.obs[self.next * d..][..d].copy_from_slice(obs);
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// The stored observations (the first `len` slots) and the slot written next.
    /// Values of one state.
    pub(crate) fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub(crate) fn filled(&self) -> (&[f32], usize) {
        (&self.obs[..self.len * self.obs_dim], self.next)
    }

    /// Puts back what [`StateLog::filled`] gave, into this (empty, same-shaped) log.
    pub(crate) fn refill(&mut self, obs: &[f32], next: usize) -> std::result::Result<(), String> {
        let d = self.obs_dim;
        let n = obs.len() / d;
        let consistent = obs.len().is_multiple_of(d)
            && n <= self.capacity
            && (if n < self.capacity { next == n } else { next < self.capacity });
        if !consistent {
            return Err(format!(
                "the state log of {} values (next slot {next}) does not fit a log of {} observations of {d} values",
                obs.len(),
                self.capacity
            ));
        }
        self.obs[..obs.len()].copy_from_slice(obs);
        self.len = n;
        self.next = next;
        Ok(())
    }

    /// `min(n, len)` stored observations drawn uniformly without replacement (a partial
    /// Fisher-Yates shuffle of the slots), `[min(n, len), obs_dim]` in the order drawn.
    pub fn sample(&self, n: usize, rng: &mut impl Rng) -> Vec<f32> {
        let d = self.obs_dim;
        let n = n.min(self.len);
        let mut slots: Vec<u32> = (0..self.len as u32).collect();
        let mut out = Vec::with_capacity(n * d);
        for i in 0..n {
            let j = rng.random_range(i..self.len);
            slots.swap(i, j);
            let slot = slots[i] as usize;
            out.extend_from_slice(&self.obs[slot * d..][..d]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ring_overwrites_oldest_and_samples_stored_values() {
        let mut buffer = ReplayBuffer::new(3, 2).unwrap();
        for k in 0..5 {
            let v = k as f32;
            buffer.push(&[v, v], k, v, &[v + 1.0, v + 1.0], k == 4);
        }
        assert_eq!(buffer.len(), 3);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut batch = Batch::new(64, 2);
        buffer.sample(&mut rng, &mut batch, 1, 0.5);
        for b in 0..64 {
            let v = batch.obs[2 * b];
            assert!((2.0..=4.0).contains(&v), "sampled an overwritten transition {v}");
            assert_eq!(batch.next_obs[2 * b], v + 1.0);
            assert_eq!(batch.actions[b] as f32, v);
            assert_eq!(batch.terminated[b], if v == 4.0 { 1.0 } else { 0.0 });
            assert_eq!((batch.rewards[b], batch.discount[b]), (v, 0.5));
        }
    }

    /// Two episodes in a buffer of 8: steps 0-3 end in a collision, steps 4-6 are a new
    /// episode after a reset (step 4's observation is not step 3's next), step 6 is the newest.
    #[test]
    fn n_step_returns_stop_at_an_episode_end_and_at_the_newest_transition() {
        let mut buffer = ReplayBuffer::new(8, 1).unwrap();
        for k in 0..7 {
            let obs = if k == 4 { 100.0 } else { k as f32 };
            let next = if k == 3 { 99.0 } else { k as f32 + 1.0 };
            buffer.push(&[obs], 0, 1.0 + k as f32, &[next], k == 3);
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut batch = Batch::new(200, 1);
        buffer.sample(&mut rng, &mut batch, 3, 0.5);
        let mut seen = [false; 7];
        for b in 0..200 {
            let first = match batch.obs[b] {
                100.0 => 4,
                v => v as usize,
            };
            seen[first] = true;
            // (return, next observation, terminated, discount) from each first transition:
            // rewards 1 + k, three at most, none past step 3's collision or step 6.
            let expected = match first {
                0 => (1.0 + 0.5 * 2.0 + 0.25 * 3.0, 3.0, 0.0, 0.125),
                1 => (2.0 + 0.5 * 3.0 + 0.25 * 4.0, 99.0, 1.0, 0.125),
                2 => (3.0 + 0.5 * 4.0, 99.0, 1.0, 0.25),
                3 => (4.0, 99.0, 1.0, 0.5),
                4 => (5.0 + 0.5 * 6.0 + 0.25 * 7.0, 7.0, 0.0, 0.125),
                5 => (6.0 + 0.5 * 7.0, 7.0, 0.0, 0.25),
                _ => (7.0, 7.0, 0.0, 0.5),
            };
            let got = (batch.rewards[b], batch.next_obs[b], batch.terminated[b], batch.discount[b]);
            assert_eq!(got, expected, "from step {first}");
        }
        assert!(seen.iter().all(|&s| s), "every transition drawn: {seen:?}");
    }

    /// The ring: once full, the slot after the newest holds the oldest, which no return reaches.
    #[test]
    fn n_step_returns_do_not_wrap_past_the_newest_transition() {
        let mut buffer = ReplayBuffer::new(3, 1).unwrap();
        for k in 0..5 {
            buffer.push(&[k as f32], 0, 1.0, &[k as f32 + 1.0], false);
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut batch = Batch::new(64, 1);
        buffer.sample(&mut rng, &mut batch, 5, 1.0);
        for b in 0..64 {
            // Steps 2, 3, 4 are stored; a return from step k sums steps k..=4.
            let first = batch.obs[b];
            assert_eq!((batch.rewards[b], batch.next_obs[b]), (5.0 - first, 5.0), "from step {first}");
        }
    }

    /// Prioritized replay: equal priorities draw each stored slot once per batch of their number
    /// (stratified), a slot with a large TD error is then drawn in proportion to its priority,
    /// and its rows weigh least (the batch's largest weight is 1).
    #[test]
    fn prioritized_draws_follow_the_td_errors_and_weigh_them_back() {
        let config = PrioritizedConfig { alpha: 1.0, beta_start: 1.0, epsilon: 1.0 };
        let mut buffer = ReplayBuffer::new(4, 1).unwrap();
        buffer.prioritize(&config).unwrap();
        for k in 0..4 {
            buffer.push(&[k as f32], 0, 0.0, &[k as f32 + 0.5], true);
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut batch = Batch::new(4, 1);
        buffer.sample_prioritized(&mut rng, &mut batch, 1, 0.9, 1.0);
        assert_eq!(batch.obs, [0.0, 1.0, 2.0, 3.0], "one draw in each quarter of equal priorities");
        assert_eq!(batch.weights, [1.0; 4]);
        // TD errors 5 at slot 2, 0 elsewhere: priorities 1, 1, 6, 1 (epsilon 1, alpha 1).
        buffer.set_priorities(&batch, &[0.0, 0.0, -5.0, 0.0]);
        let mut batch = Batch::new(900, 1);
        buffer.sample_prioritized(&mut rng, &mut batch, 1, 0.9, 1.0);
        let drawn = batch.obs.iter().filter(|&&o| o == 2.0).count();
        assert_eq!(drawn, 600, "6/9 of the mass, stratified: exactly its share");
        for (o, w) in batch.obs.iter().zip(&batch.weights) {
            // (n P)^-1 over the largest: 1/6 for slot 2's rows against 1 for the others.
            let expected = if *o == 2.0 { 1.0 / 6.0 } else { 1.0 };
            assert!((w - expected).abs() < 1e-6, "row of slot {o}: weight {w}");
        }
    }

    #[test]
    fn state_log_samples_distinct_stored_observations() {
        let mut log = StateLog::new(4, 2).unwrap();
        for k in 0..6 {
            log.push(&[k as f32, -(k as f32)]);
        }
        assert_eq!(log.len(), 4);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let drawn = log.sample(3, &mut rng);
        assert_eq!(drawn.len(), 6);
        let mut firsts: Vec<f32> = drawn.chunks_exact(2).map(|row| row[0]).collect();
        for row in drawn.chunks_exact(2) {
            assert!((2.0..=5.0).contains(&row[0]) && row[1] == -row[0], "{row:?}: only the latest 4, whole rows");
        }
        firsts.sort_by(f32::total_cmp);
        firsts.dedup();
        assert_eq!(firsts.len(), 3, "without replacement");
        let mut all: Vec<f32> = log.sample(10, &mut rng).chunks_exact(2).map(|row| row[0]).collect();
        all.sort_by(f32::total_cmp);
        assert_eq!(all, [2.0, 3.0, 4.0, 5.0], "more than stored: each once");
        let again = log.sample(3, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        assert_eq!(again, drawn, "seeded");
    }

    /// Regression: a replay buffer the system cannot allocate aborted the process with a
    /// backtrace ("memory allocation of .. bytes failed").
    #[test]
    fn an_allocation_the_system_refuses_is_an_error() {
        assert_eq!(ReplayBuffer::bytes(100_000, 28), 23_600_000);
        // 2^44 transitions: 4.1 PB, more than any address space.
        let err = ReplayBuffer::new(1 << 44, 28).err().expect("refused").to_string();
        assert!(
            err.starts_with(
                "cannot allocate a replay buffer of 17592186044416 transitions of 28 inputs: 4151755906482176 bytes"
            ),
            "{err}"
        );
        let err = ReplayBuffer::new(usize::MAX, 28).err().expect("refused").to_string();
        assert!(err.ends_with("capacity overflow"), "{err}");
    }
}
