//! Sequences of consecutive transitions, for `[dqn.recurrent]`'s learner.

use rand::Rng;

use super::ReplayBuffer;

impl ReplayBuffer {
    /// Draw `starts.len()` runs of `length` consecutive transitions uniformly, as the slots of
    /// their first transitions: none runs past the newest transition into the oldest. Needs at
    /// least `length` stored.
    pub(crate) fn sample_sequences(&self, rng: &mut impl Rng, length: usize, starts: &mut [usize]) {
        assert!(self.len >= length, "sequences of {length} from {} transitions", self.len);
        for start in starts.iter_mut() {
            *start = self.slot(rng.random_range(0..=self.len - length));
        }
    }

    /// The slot `ahead` transitions after `slot` (ring order).
    pub(crate) fn slot_after(&self, slot: usize, ahead: usize) -> usize {
        (slot + ahead) % self.capacity
    }

    /// The slot of the `position`-th oldest transition.
    fn slot(&self, position: usize) -> usize {
        let oldest = if self.len < self.capacity { 0 } else { self.next };
        (oldest + position) % self.capacity
    }

    /// The observation of the transition in `slot`.
    pub(crate) fn obs_at(&self, slot: usize) -> &[f32] {
        &self.obs[slot * self.obs_dim..(slot + 1) * self.obs_dim]
    }

    /// The next observation of the transition in `slot`.
    pub(crate) fn next_obs_at(&self, slot: usize) -> &[f32] {
        &self.next_obs[slot * self.obs_dim..(slot + 1) * self.obs_dim]
    }

    /// The action, reward and terminated flag (1.0 or 0.0) of the transition in `slot`.
    pub(crate) fn step_at(&self, slot: usize) -> (u32, f32, f32) {
        (self.actions[slot], self.rewards[slot], self.terminated[slot])
    }
}
