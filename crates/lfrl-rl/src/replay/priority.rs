//! Prioritized experience replay (Schaul et al. 2016, the proportional variant): the settings
//! ([`PrioritizedConfig`], `[dqn.prioritized]`) and the sum tree that draws a slot with
//! probability `p_i / sum p` ([`Priorities`]).
//!
//! A transition's priority is `(|TD error| + epsilon)^alpha`, set after every update it takes
//! part in; a new one gets the largest priority given so far, so it is drawn at least once
//! soon. A batch is drawn stratified (one draw in each of `batch` equal parts of the total),
//! and each row's loss is weighted by `(n P(i))^-beta` over the batch's largest weight
//! (Dopamine's normalization), `beta` rising linearly from `beta_start` to 1 over the run.
//!
//! The tree's leaves are f32 priorities and its inner nodes f64 sums, each recomputed from its
//! two children on every change: the whole tree is a function of its leaves, which is all a
//! training state file saves ([`Priorities::leaves`]) for a resume with the same draws.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// `[dqn.prioritized]`: prioritized replay, off with the default `alpha = 0` (uniform draws,
/// the bits of a run without it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PrioritizedConfig {
    /// How much the priorities count: 0 is uniform replay (off), 1 fully proportional to
    /// `|TD error| + epsilon`. Schaul et al.'s proportional variant: 0.6.
    pub alpha: f32,
    /// The importance-sampling exponent at the first update; it rises linearly to 1 at the end
    /// of the run. Schaul et al.: 0.4.
    pub beta_start: f32,
    /// Added to `|TD error|`, so that no transition's priority is 0; > 0.
    pub epsilon: f32,
}

impl Default for PrioritizedConfig {
    fn default() -> PrioritizedConfig {
        PrioritizedConfig { alpha: 0.0, beta_start: 0.4, epsilon: 1e-3 }
    }
}

impl PrioritizedConfig {
    /// Whether prioritized replay is on (`alpha > 0`).
    pub fn is_active(&self) -> bool {
        self.alpha > 0.0
    }

    /// Refuse values outside their domains, naming the field (`prioritized.<field>`).
    pub fn validate(&self) -> Result<()> {
        let invalid = |field: &'static str, reason: String| Err(Error::InvalidConfig { field, reason });
        if !(0.0..=1.0).contains(&self.alpha) {
            return invalid("prioritized.alpha", format!("must be in [0, 1], got {}", self.alpha));
        }
        if !(0.0..=1.0).contains(&self.beta_start) {
            return invalid("prioritized.beta_start", format!("must be in [0, 1], got {}", self.beta_start));
        }
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            return invalid("prioritized.epsilon", format!("must be finite and > 0, got {}", self.epsilon));
        }
        Ok(())
    }

    /// The importance-sampling exponent after `step` of `total` environment steps.
    pub fn beta_at(&self, step: u64, total: u64) -> f32 {
        let progress = (step as f64 / total.max(1) as f64).min(1.0) as f32;
        self.beta_start + (1.0 - self.beta_start) * progress
    }
}

/// The priorities of a replay buffer's slots in a sum tree, allocated once.
pub(crate) struct Priorities {
    /// Leaves: the first power of two at least the capacity.
    width: usize,
    /// `[2 * width]`: node 1 is the root, node `k`'s children `2k` and `2k + 1`, leaf `i` is
    /// node `width + i`; the leaves hold their priority, inner nodes the sum below them.
    sums: Vec<f64>,
    /// The largest priority given so far: a new transition's.
    max_priority: f32,
    alpha: f32,
    epsilon: f32,
}

impl Priorities {
    /// Every slot of a `capacity`-transition buffer at priority 0 (not stored), and 1 for the
    /// first new transition.
    pub(crate) fn new(capacity: usize, config: &PrioritizedConfig) -> Result<Priorities> {
        let width = capacity.next_power_of_two();
        let mut sums = Vec::new();
        sums.try_reserve_exact(2 * width).map_err(|e| Error::Allocation {
            what: format!("the priorities of {capacity} transitions"),
            bytes: 16 * width as u64,
            reason: e.to_string(),
        })?;
        sums.resize(2 * width, 0.0);
        Ok(Priorities { width, sums, max_priority: 1.0, alpha: config.alpha, epsilon: config.epsilon })
    }

    /// Bytes [`Priorities::new`] allocates for `capacity` slots.
    pub(crate) fn bytes(capacity: usize) -> u64 {
        16 * capacity.next_power_of_two() as u64
    }

    /// The sum of every priority.
    pub(crate) fn total(&self) -> f64 {
        self.sums[1]
    }

    /// Slot `i`'s priority.
    pub(crate) fn get(&self, i: usize) -> f32 {
        self.sums[self.width + i] as f32
    }

    /// A new transition in slot `i`: the largest priority so far.
    pub(crate) fn set_new(&mut self, i: usize) {
        self.set(i, self.max_priority);
    }

    /// Slot `i` after an update whose TD error there was `td_error`.
    pub(crate) fn set_error(&mut self, i: usize, td_error: f32) {
        let priority = (td_error.abs() + self.epsilon).powf(self.alpha);
        // A NaN error (a diverged network) must not poison the sums: the slot keeps its value.
        if priority.is_finite() {
            self.max_priority = self.max_priority.max(priority);
            self.set(i, priority);
        }
    }

    fn set(&mut self, i: usize, priority: f32) {
        let mut node = self.width + i;
        self.sums[node] = f64::from(priority);
        while node > 1 {
            node /= 2;
            self.sums[node] = self.sums[2 * node] + self.sums[2 * node + 1];
        }
    }

    /// The slot where the running sum of priorities passes `mass` (in `[0, total)`), among the
    /// first `len`: the slot a proportional draw of `mass` picks, one descent at a time (what
    /// [`Priorities::find_all`] does side by side).
    #[cfg(test)]
    fn find(&self, mut mass: f64, len: usize) -> usize {
        let mut node = 1;
        while node < self.width {
            let left = self.sums[2 * node];
            if mass < left {
                node *= 2;
            } else {
                mass -= left;
                node = 2 * node + 1;
            }
        }
        // Rounding can carry a draw at the very top past the last stored slot, into the zeros.
        let slot = node - self.width;
        if slot < len && self.sums[node] > 0.0 { slot } else { self.last_positive(len) }
    }

    /// [`Priorities::find`] of every `masses[b]` into `slots[b]`, the descents side by side:
    /// one level of every descent, then the next, each next node's line asked of memory ahead
    /// ([`super::prefetch`]), so the cache misses of a tree larger than the caches overlap
    /// instead of following one another. `masses` is used up.
    pub(crate) fn find_all(&self, masses: &mut [f64], slots: &mut [usize], len: usize) {
        slots.fill(1);
        while slots[0] < self.width {
            for (node, mass) in slots.iter_mut().zip(masses.iter_mut()) {
                let left = self.sums[2 * *node];
                if *mass < left {
                    *node *= 2;
                } else {
                    *mass -= left;
                    *node = 2 * *node + 1;
                }
                if *node < self.width {
                    super::prefetch(&self.sums[2 * *node..2 * *node + 2]);
                }
            }
        }
        for node in slots.iter_mut() {
            let slot = *node - self.width;
            *node = if slot < len && self.sums[*node] > 0.0 { slot } else { self.last_positive(len) };
        }
    }

    fn last_positive(&self, len: usize) -> usize {
        (0..len).rev().find(|&i| self.sums[self.width + i] > 0.0).unwrap_or(0)
    }

    /// The first `len` leaves and the largest priority: what a training state saves.
    pub(crate) fn leaves(&self, len: usize) -> (Vec<f32>, f32) {
        ((0..len).map(|i| self.get(i)).collect(), self.max_priority)
    }

    /// Put back what [`Priorities::leaves`] gave (into a tree of every slot 0).
    pub(crate) fn refill(&mut self, leaves: &[f32], max_priority: f32) -> std::result::Result<(), String> {
        if leaves.len() > self.width {
            return Err(format!("{} priorities do not fit {} slots", leaves.len(), self.width));
        }
        if let Some(i) = leaves.iter().position(|p| !(p.is_finite() && *p > 0.0)) {
            return Err(format!("replay.priorities[{i}] is {}, not a positive number", leaves[i]));
        }
        if !(max_priority.is_finite() && max_priority > 0.0) {
            return Err(format!("replay.max_priority is {max_priority}, not a positive number"));
        }
        for (i, &p) in leaves.iter().enumerate() {
            self.sums[self.width + i] = f64::from(p);
        }
        for node in (1..self.width).rev() {
            self.sums[node] = self.sums[2 * node] + self.sums[2 * node + 1];
        }
        self.max_priority = max_priority;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tree(priorities: &[f32]) -> Priorities {
        let config = PrioritizedConfig { alpha: 1.0, ..PrioritizedConfig::default() };
        let mut tree = Priorities::new(priorities.len(), &config).unwrap();
        for (i, &p) in priorities.iter().enumerate() {
            tree.set(i, p);
        }
        tree
    }

    #[test]
    fn a_draw_lands_where_the_running_sum_passes_it() {
        let tree = tree(&[1.0, 0.0, 3.0, 2.0, 4.0]);
        assert_eq!(tree.total(), 10.0);
        let slots: Vec<usize> = [0.0, 0.99, 1.0, 3.99, 4.0, 5.99, 6.0, 9.99].iter().map(|&m| tree.find(m, 5)).collect();
        assert_eq!(slots, [0, 0, 2, 2, 3, 3, 4, 4], "slot 1 (priority 0) is never drawn");
        assert_eq!(tree.find(10.0, 5), 4, "past the top: the last stored slot");
        assert_eq!(tree.find(10.0, 3), 2, "past the stored slots: the last stored one with a priority");
    }

    #[test]
    fn side_by_side_descents_find_what_one_at_a_time_finds() {
        let priorities: Vec<f32> = (0..37).map(|i| ((i * 7) % 5) as f32 * 0.5).collect();
        let tree = tree(&priorities);
        let mut masses: Vec<f64> = (0..200).map(|k| k as f64 * tree.total() / 199.0).collect();
        let one_at_a_time: Vec<usize> = masses.iter().map(|&m| tree.find(m, 37)).collect();
        let mut slots = vec![0; 200];
        tree.find_all(&mut masses, &mut slots, 37);
        assert_eq!(slots, one_at_a_time);
    }

    #[test]
    fn errors_set_priorities_and_new_slots_take_the_largest() {
        let config = PrioritizedConfig { alpha: 0.5, epsilon: 0.25, ..PrioritizedConfig::default() };
        let mut tree = Priorities::new(4, &config).unwrap();
        tree.set_new(0);
        assert_eq!(tree.get(0), 1.0, "the first transition: priority 1");
        tree.set_error(0, -3.75);
        assert_eq!(tree.get(0), 2.0, "(|-3.75| + 0.25)^0.5");
        tree.set_new(1);
        assert_eq!(tree.get(1), 2.0, "a new transition gets the largest so far");
        tree.set_error(1, f32::NAN);
        assert_eq!(tree.get(1), 2.0, "a NaN error leaves the slot as it was");
        tree.set_error(1, 0.0);
        assert_eq!(tree.total(), 2.0 + 0.5, "slot 1 at 0.25^0.5, no longer the largest");
    }

    #[test]
    fn leaves_rebuild_the_same_tree() {
        let original = tree(&[0.5, 1.5, 2.5]);
        let (leaves, max) = original.leaves(3);
        let mut copy = Priorities::new(3, &PrioritizedConfig { alpha: 1.0, ..Default::default() }).unwrap();
        copy.refill(&leaves, max).unwrap();
        assert_eq!(copy.sums, original.sums);
        assert!(copy.refill(&[1.0, 0.0], 1.0).unwrap_err().contains("priorities[1] is 0"));
    }

    #[test]
    fn beta_rises_to_one_and_bad_settings_are_refused() {
        let config = PrioritizedConfig { alpha: 0.6, beta_start: 0.5, epsilon: 1e-3 };
        assert_eq!((config.beta_at(0, 100), config.beta_at(50, 100), config.beta_at(200, 100)), (0.5, 0.75, 1.0));
        config.validate().unwrap();
        assert!(!PrioritizedConfig::default().is_active() && config.is_active());
        let bad = PrioritizedConfig { alpha: 1.5, ..config.clone() };
        assert!(bad.validate().unwrap_err().to_string().contains("prioritized.alpha"));
        let bad = PrioritizedConfig { epsilon: 0.0, ..config };
        assert!(bad.validate().unwrap_err().to_string().contains("prioritized.epsilon"));
    }
}
