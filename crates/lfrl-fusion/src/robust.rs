//! Robust weights beside formula (1): a prior trust per input ([`FusionInput::trust`]), a cap on
//! any input's share of a sample's weight ([`FusionConfig::max_share`]) and per-action median
//! labels ([`Method::Median`]). Formula (1) trusts a model's own sharpness, so a model whose
//! Q-values are a constant one-hot vector takes nearly all the weight; each of these bounds what
//! such a confident liar can take. All are off by default, and then the labels are the bits
//! [`sample_weights`] and [`fused_label`] give.
//!
//! The functions of one sample are pure, in f64, and allocation-free for up to 32 models;
//! [`label_samples_with`] applies them to every sample.

use lfrl_rl::InputRole;
use rayon::prelude::*;

use crate::confidence::{entropy_confidence, fused_label, normalize_or_uniform, sample_weights};
use crate::config::{FusionConfig, Method, Normalization};
use crate::error::Error;
use crate::fusion::FusionInput;

#[cfg(doc)]
use crate::fusion::{fuse, score_samples};

/// Models a label takes without allocating ([`median_label`]).
const STACK_MODELS: usize = 32;

/// How one sample's label is made from the models' scores: the method and normalization of
/// formula (1), and the robust settings ([`label_samples_with`]).
#[derive(Clone, Copy, Debug)]
pub struct LabelRule<'a> {
    /// How the label weighs the models.
    pub method: Method,
    /// How scores become the distribution of formula (1).
    pub normalization: Normalization,
    /// The largest share of a sample's weight any model may take, in (0, 1]
    /// ([`FusionConfig::max_share`]); `None`: no cap.
    pub max_share: Option<f64>,
    /// Each model's trust in [0, 1], in the models' order ([`FusionInput::trust`]); empty: every
    /// model's trust is 1.
    pub trust: &'a [f64],
}

impl LabelRule<'static> {
    /// `method` and `normalization` without a cap, every model trusted: the labels of
    /// [`label_samples`].
    pub fn new(method: Method, normalization: Normalization) -> LabelRule<'static> {
        LabelRule { method, normalization, max_share: None, trust: &[] }
    }
}

impl<'a> LabelRule<'a> {
    /// The rule of `config` with the models' `trust` (empty: every trust 1).
    pub fn of(config: &FusionConfig, trust: &'a [f64]) -> LabelRule<'a> {
        LabelRule { method: config.method, normalization: config.normalization, max_share: config.max_share, trust }
    }

    /// Whether some model's trust is not 1 (else trust changes nothing, not even a bit).
    fn weighs_trust(&self) -> bool {
        self.trust.iter().any(|&t| t != 1.0)
    }
}

/// Whether model `j` takes part when some of `trust` are positive (`any`): trust > 0, or every
/// model when none is (or `trust` is empty).
fn takes_part(trust: &[f64], any: bool, j: usize) -> bool {
    !any || trust.get(j).is_none_or(|&t| t > 0.0)
}

/// Whether any of `trust` is positive; `true` for an empty `trust` (every trust 1).
fn any_trusted(trust: &[f64]) -> bool {
    trust.is_empty() || trust.iter().any(|&t| t > 0.0)
}

/// Weigh `weights` (`[n_models]`, summing to 1) by `trust` (`[n_models]`): `w_j = trust_j x w_j`,
/// normalized to sum 1. When every product is 0, weights proportional to `trust`; when every
/// trust is 0 too, equal weights.
///
/// # Panics
/// If the slices differ in length.
pub fn apply_trust(weights: &mut [f64], trust: &[f64]) {
    assert_eq!(weights.len(), trust.len(), "apply_trust: {} weights, {} trusts", weights.len(), trust.len());
    for (w, &t) in weights.iter_mut().zip(trust) {
        *w *= t;
    }
    let sum: f64 = weights.iter().sum();
    if sum > 0.0 && sum.is_finite() {
        weights.iter_mut().for_each(|w| *w /= sum);
    } else {
        weights.copy_from_slice(trust);
        normalize_or_uniform(weights);
    }
}

/// Cap every weight of `weights` (`[n_models]`, summing to 1) at `max_share`, by water-filling:
/// the weights above the cap are set to it and their excess shared among the others under it,
/// in proportion to their weights (equally when those are all 0), until none is above. The
/// weights still sum to 1. Models whose `trust` is 0 take no share (all models when every trust
/// is 0; `trust` empty: every trust 1). When `max_share x` the models taking part is at most 1,
/// every one of them weighs equally.
///
/// `(0.97, 0.02, 0.01)` capped at 0.5 is `(0.5, 1/3, 1/6)`.
///
/// # Panics
/// If `trust` is neither empty nor as long as `weights`.
pub fn cap_shares(weights: &mut [f64], max_share: f64, trust: &[f64]) {
    assert!(trust.is_empty() || trust.len() == weights.len(), "cap_shares: trust is not one per weight");
    let any = any_trusted(trust);
    let part = |j: usize| takes_part(trust, any, j);
    let m = (0..weights.len()).filter(|&j| part(j)).count();
    if m == 0 {
        return;
    }
    if max_share * m as f64 <= 1.0 {
        for (j, w) in weights.iter_mut().enumerate() {
            *w = if part(j) { 1.0 / m as f64 } else { 0.0 };
        }
        return;
    }
    // Every round caps at least one more weight, which stays at the cap after.
    for _ in 0..=weights.len() {
        let (mut excess, mut free_sum, mut free_n) = (0.0, 0.0, 0usize);
        for (j, w) in weights.iter_mut().enumerate() {
            if *w > max_share {
                excess += *w - max_share;
                *w = max_share;
            } else if *w < max_share && part(j) {
                free_sum += *w;
                free_n += 1;
            }
        }
        if excess <= 0.0 || free_n == 0 {
            return;
        }
        for (j, w) in weights.iter_mut().enumerate() {
            if *w < max_share && part(j) {
                *w += if free_sum > 0.0 { excess * *w / free_sum } else { excess / free_n as f64 };
            }
        }
    }
}

/// The label of [`Method::Median`]: `label[a]` is the median over the models of their score for
/// action a (the mean of the two middle ones for an even count), from `scores`
/// (`[n_models, n_actions]` row-major) into `label` (`[n_actions]`). Models whose `trust` is 0
/// are left out (all are taken when every trust is 0; `trust` empty: every trust 1).
///
/// # Panics
/// If `scores` is not whole rows of `label.len()`, or `trust` is neither empty nor one per model.
pub fn median_label(scores: &[f32], trust: &[f64], label: &mut [f32]) {
    let n_actions = label.len();
    assert!(
        n_actions > 0 && scores.len().is_multiple_of(n_actions),
        "median_label: scores are not [n_models, n_actions]"
    );
    let n_models = scores.len() / n_actions;
    assert!(trust.is_empty() || trust.len() == n_models, "median_label: trust is not one per model");
    let any = any_trusted(trust);
    let mut stack = [0.0f32; STACK_MODELS];
    let mut heap = Vec::new();
    let column: &mut [f32] = if n_models <= STACK_MODELS {
        &mut stack[..n_models]
    } else {
        heap.resize(n_models, 0.0);
        &mut heap
    };
    for (a, y) in label.iter_mut().enumerate() {
        let mut m = 0;
        for j in (0..n_models).filter(|&j| takes_part(trust, any, j)) {
            column[m] = scores[j * n_actions + a];
            m += 1;
        }
        let values = &mut column[..m];
        values.sort_unstable_by(f32::total_cmp);
        *y = match m {
            0 => 0.0,
            _ if m % 2 == 1 => values[m / 2],
            _ => ((f64::from(values[m / 2 - 1]) + f64::from(values[m / 2])) / 2.0) as f32,
        };
    }
}

/// One sample's confidences, weights and label under `rule`: `scores` `[n_models, n_actions]`,
/// `confidences` and `weights` `[n_models]`, `label` `[n_actions]`.
///
/// The weights of [`sample_weights`], then, for the methods that weigh (entropy, variance,
/// std_dev, uniform), [`apply_trust`] when some trust is not 1 and [`cap_shares`] with a
/// `max_share`; the label `sum_j w_j score_j` ([`fused_label`]). [`Method::Median`]: the
/// [`median_label`], and weights `1 / n` over the models of positive trust. [`Method::Fedavg`]:
/// equal weights (its fit is measured against uniform labels).
///
/// # Panics
/// If the lengths do not fit.
pub fn sample_label(scores: &[f32], rule: &LabelRule, confidences: &mut [f64], weights: &mut [f64], label: &mut [f32]) {
    sample_weights(scores, rule.method, rule.normalization, confidences, weights);
    match rule.method {
        Method::Median => {
            if rule.weighs_trust() {
                let any = any_trusted(rule.trust);
                for (j, w) in weights.iter_mut().enumerate() {
                    *w = if takes_part(rule.trust, any, j) { 1.0 } else { 0.0 };
                }
                normalize_or_uniform(weights);
            }
            median_label(scores, rule.trust, label);
        }
        Method::Fedavg => fused_label(scores, weights, label),
        Method::Entropy | Method::Uniform | Method::Variance | Method::StdDev => {
            if rule.weighs_trust() {
                apply_trust(weights, rule.trust);
            }
            if let Some(max_share) = rule.max_share {
                cap_shares(weights, max_share, rule.trust);
            }
            fused_label(scores, weights, label);
        }
    }
}

/// Labels and the weights behind them.
#[derive(Clone, Debug)]
pub struct Labelled {
    /// `[K, n_actions]`.
    pub labels: Vec<f32>,
    /// `[K, n_models]`: what the method weighs by.
    pub confidences: Vec<f64>,
    /// `[K, n_models]`.
    pub weights: Vec<f64>,
    /// `[K, n_models]`: formula (1).
    pub entropies: Vec<f64>,
}

/// Formulas (1)-(5) for every sample of `scores` `[K, n_models, n_actions]` (as
/// [`score_samples`] returns them), on the current rayon pool, as [`fuse`] labels its samples
/// with every input of trust 1 and no `max_share`.
pub fn label_samples(
    scores: &[f32],
    n_models: usize,
    n_actions: usize,
    method: Method,
    normalization: Normalization,
) -> Labelled {
    label_samples_with(scores, n_models, n_actions, &LabelRule::new(method, normalization))
}

/// [`label_samples`] under `rule` (trust, `max_share`, median labels: [`sample_label`]), as
/// [`fuse`] labels its samples.
pub fn label_samples_with(scores: &[f32], n_models: usize, n_actions: usize, rule: &LabelRule) -> Labelled {
    let k = scores.len() / (n_models * n_actions);
    let mut out = Labelled {
        labels: vec![0.0; k * n_actions],
        confidences: vec![0.0; k * n_models],
        weights: vec![0.0; k * n_models],
        entropies: vec![0.0; k * n_models],
    };
    scores
        .par_chunks(n_models * n_actions)
        .zip(out.labels.par_chunks_mut(n_actions))
        .zip(out.confidences.par_chunks_mut(n_models))
        .zip(out.weights.par_chunks_mut(n_models))
        .zip(out.entropies.par_chunks_mut(n_models))
        .for_each(|((((s, y), c), w), e)| {
            sample_label(s, rule, c, w, y);
            for (e, row) in e.iter_mut().zip(s.chunks_exact(n_actions)) {
                *e = entropy_confidence(row, rule.normalization);
            }
        });
    out
}

/// [`FusionInput::trust`] by default, and of older reports.
pub(crate) fn default_trust() -> f64 {
    1.0
}

/// Refuse an input whose trust is not finite or outside [0, 1], and, with [`Method::Fedavg`],
/// one whose trust is not 1 (the average takes every input's parameters with equal weights).
pub(crate) fn check_trust(inputs: &[(&FusionInput, InputRole)], method: Method) -> Result<(), Error> {
    for (input, _) in inputs {
        let trust = input.trust;
        let reason = if !(trust.is_finite() && (0.0..=1.0).contains(&trust)) {
            format!("trust must be finite and in [0, 1], got {trust}")
        } else if method == Method::Fedavg && trust != 1.0 {
            format!(
                "trust {trust}: fedavg averages every input's parameters with equal weights, so it takes trust 1 \
                 only; give a method that labels (entropy, uniform, variance, std_dev, median)"
            )
        } else {
            continue;
        };
        return Err(Error::Input { file: input.name.clone(), reason });
    }
    Ok(())
}

/// `owners` (the input each sample came from) with the inputs of trust 0 left out
/// ([`NO_OWNER`](crate::visited::NO_OWNER)): their states are labelled by the method, as the
/// generated samples are. `None` when every trust is positive, or none is (then every input
/// counts alike).
pub(crate) fn trusted_owners(owners: &[u32], trust: &[f64]) -> Option<Vec<u32>> {
    if !trust.iter().any(|&t| t > 0.0) {
        return None;
    }
    let untrusted = |o: u32| trust.get(o as usize).is_some_and(|&t| t == 0.0);
    owners
        .iter()
        .any(|&o| untrusted(o))
        .then(|| owners.iter().map(|&o| if untrusted(o) { crate::visited::NO_OWNER } else { o }).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-12)
    }

    #[test]
    fn water_filling_caps_and_shares_the_excess_in_proportion() {
        let mut w = [0.97, 0.02, 0.01];
        cap_shares(&mut w, 0.5, &[]);
        assert!(close(&w, &[0.5, 1.0 / 3.0, 1.0 / 6.0]), "{w:?}");
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // The excess may lift another over the cap: it is capped in the next round.
        let mut w = [0.6, 0.3, 0.1, 0.0];
        cap_shares(&mut w, 0.35, &[]);
        assert!(w.iter().all(|&w| w <= 0.35) && (w.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{w:?}");
        assert!(close(&w, &[0.35, 0.35, 0.3, 0.0]), "{w:?}");
        // Zero weights take the excess equally when the others are full.
        let mut w = [0.9, 0.1, 0.0, 0.0];
        cap_shares(&mut w, 0.3, &[]);
        assert!(close(&w, &[0.3, 0.3, 0.2, 0.2]), "{w:?}");
        // A cap below 1 / n: every weight 1 / n.
        let mut w = [0.97, 0.02, 0.01];
        cap_shares(&mut w, 0.2, &[]);
        assert_eq!(w, [1.0 / 3.0; 3]);
        // A cap of 1 changes nothing, not a bit.
        let before = [0.97, 0.02, 0.01];
        let mut w = before;
        cap_shares(&mut w, 1.0, &[]);
        assert_eq!(w, before);
        // Trust 0 takes no share, even of the excess.
        let mut w = [0.8, 0.2, 0.0];
        cap_shares(&mut w, 0.5, &[1.0, 1.0, 0.0]);
        assert!(close(&w, &[0.5, 0.5, 0.0]), "{w:?}");
    }

    #[test]
    fn trust_multiplies_and_falls_back_to_trust_then_uniform() {
        let mut w = [0.5, 0.25, 0.25];
        apply_trust(&mut w, &[0.0, 1.0, 0.5]);
        assert!(close(&w, &[0.0, 2.0 / 3.0, 1.0 / 3.0]), "{w:?}");
        // Every product 0: proportional to trust.
        let mut w = [1.0, 0.0, 0.0];
        apply_trust(&mut w, &[0.0, 0.2, 0.6]);
        assert!(close(&w, &[0.0, 0.25, 0.75]), "{w:?}");
        // Every trust 0: equal.
        let mut w = [1.0, 0.0];
        apply_trust(&mut w, &[0.0, 0.0]);
        assert_eq!(w, [0.5, 0.5]);
    }

    #[test]
    fn median_of_three_and_of_four_per_action() {
        // Rows are models: (1, 9), (3, 2), (100, 5).
        let scores = [1.0, 9.0, 3.0, 2.0, 100.0, 5.0];
        let mut y = [0.0f32; 2];
        median_label(&scores, &[], &mut y);
        assert_eq!(y, [3.0, 5.0]);
        // Four models: the mean of the two middle ones.
        let scores = [1.0, 9.0, 3.0, 2.0, 100.0, 5.0, 4.0, -1.0];
        median_label(&scores, &[], &mut y);
        assert_eq!(y, [3.5, 3.5]);
        // Trust 0 is left out: (1, 9), (3, 2), (4, -1).
        median_label(&scores, &[1.0, 1.0, 0.0, 0.5], &mut y);
        assert_eq!(y, [3.0, 2.0]);
        // Every trust 0: all four.
        median_label(&scores, &[0.0; 4], &mut y);
        assert_eq!(y, [3.5, 3.5]);
        // More models than the stack buffer holds.
        let many: Vec<f32> = (0..40).map(|j| j as f32).collect();
        let mut one = [0.0f32; 1];
        median_label(&many, &[], &mut one);
        assert_eq!(one, [19.5]);
    }

    /// The liar (10, 0, 0, 0, 0) against an honest, less sharp model.
    const LIAR_AND_HONEST: [f32; 10] = [10.0, 0.0, 0.0, 0.0, 0.0, 2.0, 3.0, 2.5, 1.0, 0.5];

    #[test]
    fn trust_zero_weighs_nothing_and_trust_one_changes_no_bit() {
        let (mut c, mut w, mut y) = ([0.0; 2], [0.0; 2], [0.0f32; 5]);
        for method in [Method::Entropy, Method::Uniform, Method::Variance, Method::StdDev, Method::Median] {
            let rule = LabelRule { trust: &[0.0, 1.0], ..LabelRule::new(method, Normalization::Shift) };
            sample_label(&LIAR_AND_HONEST, &rule, &mut c, &mut w, &mut y);
            assert_eq!(w, [0.0, 1.0], "{method:?}");
            assert_eq!(y, [2.0, 3.0, 2.5, 1.0, 0.5], "{method:?}");
        }
        // All-1 trust: the bits of the labels without trust.
        for method in [Method::Entropy, Method::Uniform, Method::Variance, Method::StdDev, Method::Fedavg] {
            let (mut c0, mut w0, mut y0) = ([0.0; 2], [0.0; 2], [0.0f32; 5]);
            sample_weights(&LIAR_AND_HONEST, method, Normalization::Shift, &mut c0, &mut w0);
            fused_label(&LIAR_AND_HONEST, &w0, &mut y0);
            let rule = LabelRule { trust: &[1.0, 1.0], ..LabelRule::new(method, Normalization::Shift) };
            sample_label(&LIAR_AND_HONEST, &rule, &mut c, &mut w, &mut y);
            assert_eq!((c, w, y), (c0, w0, y0), "{method:?}");
        }
    }

    #[test]
    fn the_cap_bounds_the_liar() {
        let (mut c, mut w, mut y) = ([0.0; 2], [0.0; 2], [0.0f32; 5]);
        let entropy = LabelRule::new(Method::Entropy, Normalization::Shift);
        sample_label(&LIAR_AND_HONEST, &entropy, &mut c, &mut w, &mut y);
        assert!(w[0] > 0.9, "formula (1) trusts the liar: {w:?}");
        let capped = LabelRule { max_share: Some(0.5), ..entropy };
        sample_label(&LIAR_AND_HONEST, &capped, &mut c, &mut w, &mut y);
        assert_eq!(w, [0.5, 0.5]);
        assert_eq!(y, [6.0, 1.5, 1.25, 0.5, 0.25]);
    }

    #[test]
    fn untrusted_owners_give_up_their_states() {
        let owners = [0, 1, crate::visited::NO_OWNER, 1];
        assert_eq!(trusted_owners(&owners, &[1.0, 0.5]), None);
        assert_eq!(trusted_owners(&owners, &[0.0, 0.0]), None, "none trusted: all alike");
        assert_eq!(
            trusted_owners(&owners, &[1.0, 0.0]),
            Some(vec![0, crate::visited::NO_OWNER, crate::visited::NO_OWNER, crate::visited::NO_OWNER])
        );
    }
}
