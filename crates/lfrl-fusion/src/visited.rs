//! The states robots visited as fusion samples ([`Sampling::Visited`], [`Sampling::Mixed`]):
//! the union of the inputs' `states` tensors, a seeded draw of them, and the reservoir the new
//! shared model carries forward; each visited sample remembers the input it came from, for
//! [`VisitedLabels::Owner`] ([`label_by_owner`]).
//!
//! ChaCha8 streams of the fusion seed: [`VISITED_STREAM`] picks the visited samples when the
//! union holds more than wanted, [`MIX_STREAM`] shuffles the samples (so the held-out share
//! mixes every input's states and the generated ones), [`RESERVOIR_STREAM`] fills the
//! reservoir. With [`Shares::PerArena`], arena `a` (in the order of [`states_by_arena`]) draws
//! its visited samples from [`ARENA_VISITED_STREAM`]` + a` and its share of the reservoir from
//! [`ARENA_RESERVOIR_STREAM`]` + a`.

use lfrl_rl::{ModelFile, StateArena};
use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::config::{FusionConfig, MIN_SAMPLES, Sampling, Shares, VisitedLabels};
use crate::error::Error;
use crate::fusion::Labelled;
use crate::samples::stream_rng;

/// RNG stream that picks the visited samples among the inputs' states.
pub const VISITED_STREAM: u64 = 3 << 40;
/// RNG stream that shuffles the samples before the split.
pub const MIX_STREAM: u64 = 4 << 40;
/// RNG stream of the new shared model's reservoir of states.
pub const RESERVOIR_STREAM: u64 = 5 << 40;
/// The owner of a generated sample (one no input carried), in [`draw_visited`]'s owners.
pub const NO_OWNER: u32 = u32::MAX;

/// RNG stream of arena `a`'s visited samples with [`Shares::PerArena`]: `ARENA_VISITED_STREAM + a`.
pub const ARENA_VISITED_STREAM: u64 = 6 << 40;
/// RNG stream of arena `a`'s share of the reservoir with [`Shares::PerArena`]:
/// `ARENA_RESERVOIR_STREAM + a`.
pub const ARENA_RESERVOIR_STREAM: u64 = 7 << 40;

/// How many visited and generated samples a fusion of `config` takes from `states` available
/// states: visited: `min(samples, states)` and none generated; mixed: `v = min(round(samples x
/// visited_fraction), states)` visited and `round(v x (1 - f) / f)` generated, so the shares
/// are kept when the states are fewer. Refuses fewer than [`MIN_SAMPLES`] in all, naming
/// `names` (the inputs) when none has states.
pub fn sample_counts(config: &FusionConfig, states: usize, names: &[&str]) -> Result<(usize, usize), Error> {
    let sampling = config.sampling.name();
    if states == 0 {
        return Err(Error::States(format!(
            "sampling {sampling} labels the inputs' states, and none of {} has any (a private model keeps them \
             when trained with keep_states > 0, `lfrl train --keep-states N`; a shared model when fused with \
             visited or mixed sampling)",
            names.join(", ")
        )));
    }
    let (visited, generated) = match config.sampling {
        Sampling::Mixed => {
            let fraction = f64::from(config.resolved_visited_fraction());
            let visited = ((config.samples as f64 * fraction).round() as usize).min(states);
            (visited, (visited as f64 * (1.0 - fraction) / fraction).round() as usize)
        }
        _ => (config.samples.min(states), 0),
    };
    if visited + generated < MIN_SAMPLES {
        return Err(Error::States(format!(
            "sampling {sampling} has {states} states in all ({}), {} samples with the generated ones; a fusion \
             takes at least {MIN_SAMPLES}",
            names.join(", "),
            visited + generated
        )));
    }
    Ok((visited, generated))
}

/// `n` of the inputs' states `[n, n_inputs]`, in the order of the union (the inputs in order,
/// each input's states in its file's order): all of them when they are `n`, else `n` drawn
/// without replacement from [`VISITED_STREAM`] of `seed`.
pub fn visited_samples(models: &[&ModelFile], n: usize, seed: u64) -> Vec<f32> {
    owned_visited_samples(models, n, seed).0
}

/// [`visited_samples`] and the index of the input each came from.
fn owned_visited_samples(models: &[&ModelFile], n: usize, seed: u64) -> (Vec<f32>, Vec<u32>) {
    let rows: Vec<(u32, &[f32])> =
        models.iter().enumerate().flat_map(|(j, m)| m.state_rows().map(move |row| (j as u32, row))).collect();
    let mut chosen: Vec<u32> = (0..rows.len() as u32).collect();
    if n < rows.len() {
        let mut rng = stream_rng(seed, VISITED_STREAM);
        let (picked, _) = chosen.partial_shuffle(&mut rng, n);
        let mut picked = picked.to_vec();
        picked.sort_unstable();
        chosen = picked;
    }
    let x = chosen.iter().flat_map(|&i| rows[i as usize].1.iter().copied()).collect();
    (x, chosen.iter().map(|&i| rows[i as usize].0).collect())
}

/// The visited samples of a fusion of `config`: `n` of the inputs' states, drawn as
/// [`FusionConfig::visited_shares`] says ([`visited_samples`], or every arena of [`states_by_arena`] an equal share
/// ([`equal_shares`]), arena `a`'s drawn from [`ARENA_VISITED_STREAM`]` + a`), and
/// the index (in `models`) of the input each came from.
pub fn draw_visited(models: &[&ModelFile], n: usize, config: &FusionConfig) -> (Vec<f32>, Vec<u32>) {
    match config.visited_shares {
        Shares::ByArrival => owned_visited_samples(models, n, config.seed),
        Shares::PerArena => {
            let (x, _, owners) = per_arena_draw(models, n, config.seed, ARENA_VISITED_STREAM);
            (x, owners)
        }
    }
}

/// [`VisitedLabels::Owner`] and [`VisitedLabels::Kept`] (whose kept labels then replace these): the label of every sample an input carried (`owners[i]` not
/// [`NO_OWNER`]) becomes that input's scores, its weight 1 and the others' 0; the generated
/// samples keep theirs. [`VisitedLabels::Method`]: nothing changes. `scores` is `[K, n_models,
/// n_actions]`, `owners` `[K]`.
pub fn label_by_owner(config: &FusionConfig, labelled: &mut Labelled, scores: &[f32], owners: &[u32]) {
    if config.visited_labels == VisitedLabels::Method || owners.is_empty() {
        return;
    }
    let k = owners.len();
    let n_models = labelled.weights.len() / k;
    let n_actions = labelled.labels.len() / k;
    for (i, &owner) in owners.iter().enumerate().filter(|&(_, &owner)| owner != NO_OWNER) {
        let owner = owner as usize;
        let weights = &mut labelled.weights[i * n_models..][..n_models];
        weights.iter_mut().enumerate().for_each(|(j, w)| *w = if j == owner { 1.0 } else { 0.0 });
        let own = &scores[(i * n_models + owner) * n_actions..][..n_actions];
        labelled.labels[i * n_actions..][..n_actions].copy_from_slice(own);
    }
}

/// A reservoir of states `[n, n_inputs]` and the runs recording their arenas (empty when
/// unrecorded).
pub type KeptStates = (Vec<f32>, Vec<StateArena>);

/// The reservoir of states the new shared model carries, and the arenas of its states (empty
/// when unrecorded; both empty unless the sampling uses states), as [`FusionConfig::reservoir`] says: [`Shares::ByArrival`], a
/// [`reservoir`] of the `visited` samples; [`Shares::PerArena`], an [`arena_reservoir`] of all
/// the inputs' states.
pub fn kept_states(models: &[&ModelFile], visited: &[f32], n_inputs: usize, config: &FusionConfig) -> KeptStates {
    let cap = config.resolved_max_states();
    if !config.sampling.uses_states() {
        return (Vec::new(), Vec::new());
    }
    match config.reservoir {
        Shares::ByArrival => (reservoir(visited, n_inputs, cap, config.seed), Vec::new()),
        Shares::PerArena => arena_reservoir(models, cap, config.seed),
    }
}

/// An arena's name and its states, each with the index of the input it came from.
pub type ArenaStates<'a> = (String, Vec<(u32, &'a [f32])>);

/// The inputs' states by the arena they came from ([`ModelFile::state_arena_runs`]: a
/// private's own arena, a shared model's recorded `state_arenas`): every arena once, in the
/// order it first appears in the union (the inputs in order, each input's states in its file's
/// order), with its states in the union's order, each with the index of the input it came from.
pub fn states_by_arena<'a>(models: &[&'a ModelFile]) -> Vec<ArenaStates<'a>> {
    let mut groups: Vec<ArenaStates<'a>> = Vec::new();
    for (j, model) in models.iter().enumerate() {
        let mut rows = model.state_rows().map(|row| (j as u32, row));
        for run in model.state_arena_runs() {
            let index = match groups.iter().position(|(arena, _)| *arena == run.arena) {
                Some(index) => index,
                None => {
                    groups.push((run.arena.clone(), Vec::new()));
                    groups.len() - 1
                }
            };
            groups[index].1.extend(rows.by_ref().take(run.states));
        }
    }
    groups
}

/// Equal shares of `n` among groups of `counts` items: each group `n / groups`, a group with
/// fewer gives all it has and the rest is shared among the others (water-filling); what does not
/// divide evenly goes one each to the first groups with room. All of every group when they
/// hold `n` or fewer.
pub fn equal_shares(counts: &[usize], n: usize) -> Vec<usize> {
    if counts.iter().sum::<usize>() <= n {
        return counts.to_vec();
    }
    let mut shares = vec![0usize; counts.len()];
    let mut open: Vec<usize> = (0..counts.len()).collect();
    let mut left = n;
    loop {
        let each = left / open.len();
        let (full, rest): (Vec<usize>, Vec<usize>) = open.iter().partition(|&&g| counts[g] <= each);
        if full.is_empty() {
            for (rank, &g) in open.iter().enumerate() {
                shares[g] = each + usize::from(rank < left % open.len());
            }
            return shares;
        }
        for g in full {
            shares[g] = counts[g];
            left -= counts[g];
        }
        open = rest;
    }
}

/// At most `cap` of the inputs' states, every arena of [`states_by_arena`] an equal share
/// ([`equal_shares`]), arena `a`'s drawn from [`ARENA_RESERVOIR_STREAM`]` + a` of `seed`; the
/// states grouped by arena, with the runs that record their arenas (the new model's
/// `state_arenas`).
pub fn arena_reservoir(models: &[&ModelFile], cap: usize, seed: u64) -> KeptStates {
    let (x, runs, _) = per_arena_draw(models, cap, seed, ARENA_RESERVOIR_STREAM);
    (x, runs)
}

/// `n` states in equal shares per arena, from `stream + a` for arena `a`, their runs and the
/// input each came from.
fn per_arena_draw(models: &[&ModelFile], n: usize, seed: u64, stream: u64) -> (Vec<f32>, Vec<StateArena>, Vec<u32>) {
    let groups = states_by_arena(models);
    let counts: Vec<usize> = groups.iter().map(|(_, rows)| rows.len()).collect();
    let shares = equal_shares(&counts, n);
    let mut out = Vec::new();
    let mut owners = Vec::new();
    let mut runs = Vec::new();
    for (a, ((arena, rows), &share)) in groups.iter().zip(&shares).enumerate() {
        if share == 0 {
            continue;
        }
        let mut rng = stream_rng(seed, stream + a as u64);
        for i in pick(rows.len(), share, &mut rng) {
            let (owner, row) = rows[i as usize];
            out.extend_from_slice(row);
            owners.push(owner);
        }
        runs.push(StateArena { arena: arena.clone(), states: share });
    }
    (out, runs, owners)
}

/// `k` of the indices `0..n` without replacement, in increasing order (all when `k >= n`).
fn pick(n: usize, k: usize, rng: &mut ChaCha8Rng) -> Vec<u32> {
    let mut chosen: Vec<u32> = (0..n as u32).collect();
    if k < n {
        let (picked, _) = chosen.partial_shuffle(rng, k);
        let mut picked = picked.to_vec();
        picked.sort_unstable();
        chosen = picked;
    }
    chosen
}

/// Shuffle the rows of `x` (`n_inputs` values each) with [`MIX_STREAM`] of `seed`, and `owners`
/// (one per row, or empty) in the same order.
pub fn shuffle_rows_and_owners(x: &mut [f32], owners: &mut [u32], n_inputs: usize, seed: u64) {
    let n = x.len() / n_inputs;
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.shuffle(&mut stream_rng(seed, MIX_STREAM));
    let original = x.to_vec();
    for (row, &from) in x.chunks_exact_mut(n_inputs).zip(&order) {
        row.copy_from_slice(&original[from as usize * n_inputs..][..n_inputs]);
    }
    if !owners.is_empty() {
        let original = owners.to_vec();
        for (owner, &from) in owners.iter_mut().zip(&order) {
            *owner = original[from as usize];
        }
    }
}

/// At most `cap` of `rows` (`n_inputs` values each), each with the same chance: reservoir
/// sampling (Algorithm R) over the rows in order, from [`RESERVOIR_STREAM`] of `seed`. All of
/// them, in order, when they are `cap` or fewer.
pub fn reservoir(rows: &[f32], n_inputs: usize, cap: usize, seed: u64) -> Vec<f32> {
    let n = rows.len() / n_inputs;
    if n <= cap {
        return rows.to_vec();
    }
    let mut kept = rows[..cap * n_inputs].to_vec();
    let mut rng = stream_rng(seed, RESERVOIR_STREAM);
    for i in cap..n {
        let slot = rng.random_range(0..=i);
        if slot < cap {
            kept[slot * n_inputs..][..n_inputs].copy_from_slice(&rows[i * n_inputs..][..n_inputs]);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(n: usize) -> Vec<f32> {
        (0..n).flat_map(|i| [i as f32, -(i as f32)]).collect()
    }

    #[test]
    fn the_reservoir_is_seeded_and_capped() {
        let all = rows(1000);
        let kept = reservoir(&all, 2, 100, 7);
        assert_eq!(kept.len(), 200, "capped at 100 rows");
        assert_eq!(kept, reservoir(&all, 2, 100, 7), "seeded");
        assert_ne!(kept, reservoir(&all, 2, 100, 8), "another seed, another reservoir");
        let mut firsts: Vec<f32> = kept.chunks_exact(2).map(|r| r[0]).collect();
        assert!(kept.chunks_exact(2).all(|r| r[1] == -r[0]), "whole rows");
        firsts.sort_by(f32::total_cmp);
        firsts.dedup();
        assert_eq!(firsts.len(), 100, "no row twice");
        // Every row has the same chance: the late half holds about half the reservoir.
        let late = firsts.iter().filter(|&&v| v >= 500.0).count();
        assert!((35..=65).contains(&late), "{late} of 100 from the second half");
        assert_eq!(reservoir(&all[..20], 2, 100, 7), all[..20], "fewer than the cap: all, in order");
    }

    #[test]
    fn equal_shares_fill_the_small_arenas_first() {
        assert_eq!(equal_shares(&[100, 100, 100], 90), [30, 30, 30]);
        assert_eq!(equal_shares(&[100, 10, 100], 90), [40, 10, 40], "a small arena gives all, the rest share");
        assert_eq!(equal_shares(&[100, 100, 100], 100), [34, 33, 33], "the remainder to the first");
        assert_eq!(equal_shares(&[5, 10], 100), [5, 10], "fewer than wanted: all");
        assert_eq!(equal_shares(&[3, 50, 7, 50], 40), [3, 15, 7, 15]);
        assert_eq!(equal_shares(&[], 10), Vec::<usize>::new());
        for (counts, n) in [(vec![1, 2, 3, 1000], 500), (vec![7, 7, 7], 20), (vec![40_000, 10_000], 20_000)] {
            let shares = equal_shares(&counts, n);
            assert_eq!(shares.iter().sum::<usize>(), n.min(counts.iter().sum()), "{counts:?}");
            assert!(shares.iter().zip(&counts).all(|(s, c)| s <= c), "{counts:?}: {shares:?}");
        }
    }

    #[test]
    fn counts_keep_the_mixed_share() {
        let config = |sampling, samples, fraction| FusionConfig {
            sampling,
            samples,
            visited_fraction: fraction,
            ..FusionConfig::default()
        };
        assert_eq!(sample_counts(&config(Sampling::Visited, 50_000, None), 8_000, &["a"]).unwrap(), (8_000, 0));
        assert_eq!(sample_counts(&config(Sampling::Visited, 5_000, None), 8_000, &["a"]).unwrap(), (5_000, 0));
        assert_eq!(sample_counts(&config(Sampling::Mixed, 50_000, None), 8_000, &["a"]).unwrap(), (8_000, 8_000));
        assert_eq!(
            sample_counts(&config(Sampling::Mixed, 50_000, Some(0.8)), 100_000, &["a"]).unwrap(),
            (40_000, 10_000)
        );
        let err = sample_counts(&config(Sampling::Visited, 50_000, None), 0, &["a.st", "b.st"]).unwrap_err();
        assert!(err.to_string().contains("none of a.st, b.st has any"), "{err}");
        let err = sample_counts(&config(Sampling::Visited, 50_000, None), 9, &["a.st"]).unwrap_err();
        assert!(err.to_string().contains("9 samples with the generated ones; a fusion takes at least 10"), "{err}");
    }
}
