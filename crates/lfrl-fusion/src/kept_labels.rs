//! [`VisitedLabels::Kept`](crate::VisitedLabels::Kept): every state keeps the label its owner
//! gave it. A private's states are labelled by the private's own Q-values; a shared input's by
//! the labels it carries (`state_labels`), or by its own Q-values when it carries none. The
//! new model carries, beside each state of its reservoir, that label.
//!
//! Labels are found by the state's values (the bits of its `n_inputs` floats) among its
//! owner's states, so the sampling and reservoir draws need not track row numbers; identical
//! states of one input take the label of the first.

use std::collections::HashMap;

use lfrl_rl::ModelFile;

use crate::fusion::Labelled;
use crate::visited::NO_OWNER;

/// Every input's label of each of its states, and where each state is.
pub(crate) struct KeptLabels {
    /// Per input: its states' labels `[n_states, n_actions]`.
    labels: Vec<Vec<f32>>,
    /// Per input: a state's bits -> its row.
    rows: Vec<HashMap<Vec<u32>, usize>>,
    n_actions: usize,
}

fn key(row: &[f32]) -> Vec<u32> {
    row.iter().map(|v| v.to_bits()).collect()
}

impl KeptLabels {
    /// The labels of the `models`' states: their kept labels, else `score(j)`, model `j`'s
    /// Q-values of its own states `[n_states, n_actions]`.
    pub(crate) fn new(models: &[&ModelFile], n_actions: usize, score: &mut dyn FnMut(usize) -> Vec<f32>) -> KeptLabels {
        let mut labels = Vec::with_capacity(models.len());
        let mut rows = Vec::with_capacity(models.len());
        for (j, model) in models.iter().enumerate() {
            let mut index = HashMap::with_capacity(model.n_states());
            for (r, row) in model.state_rows().enumerate() {
                index.entry(key(row)).or_insert(r);
            }
            rows.push(index);
            labels.push(match model.n_states() {
                0 => Vec::new(),
                _ if !model.state_labels.is_empty() => model.state_labels.clone(),
                _ => score(j),
            });
        }
        KeptLabels { labels, rows, n_actions }
    }

    /// The label input `owner` keeps for `row`, if `row` is one of its states.
    fn label(&self, owner: usize, row: &[f32]) -> Option<&[f32]> {
        let r = *self.rows.get(owner)?.get(&key(row))?;
        Some(&self.labels[owner][r * self.n_actions..][..self.n_actions])
    }

    /// Give every sample of `x` (`[K, n_inputs]`) an input carried (`owners[i]` not
    /// [`NO_OWNER`]) the label that input keeps for it, that input's weight 1 and the others' 0.
    pub(crate) fn relabel(&self, labelled: &mut Labelled, x: &[f32], owners: &[u32], n_inputs: usize) {
        let k = owners.len();
        if k == 0 {
            return;
        }
        let n_models = labelled.weights.len() / k;
        for (i, &owner) in owners.iter().enumerate().filter(|&(_, &owner)| owner != NO_OWNER) {
            let owner = owner as usize;
            let row = &x[i * n_inputs..][..n_inputs];
            let label = self.label(owner, row).expect("a visited sample is one of its owner's states");
            labelled.labels[i * self.n_actions..][..self.n_actions].copy_from_slice(label);
            let weights = &mut labelled.weights[i * n_models..][..n_models];
            weights.iter_mut().enumerate().for_each(|(j, w)| *w = if j == owner { 1.0 } else { 0.0 });
        }
    }

    /// The labels of the new model's reservoir `states` (`[n, n_inputs]`): each state's label in
    /// the first input that has it.
    pub(crate) fn of_reservoir(&self, states: &[f32], n_inputs: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(states.len() / n_inputs * self.n_actions);
        for row in states.chunks_exact(n_inputs) {
            let label = (0..self.rows.len())
                .find_map(|j| self.label(j, row))
                .expect("a reservoir state is one of the inputs' states");
            out.extend_from_slice(label);
        }
        out
    }
}
