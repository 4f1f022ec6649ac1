//! The paper's formulas (1)-(5): confidence of a score vector, memory weights, labels; and the
//! variance / standard deviation / uniform alternatives. Pure functions on one sample, in f64.

use crate::config::{Method, Normalization};

/// The distribution formula (1) takes: `scores` (one model's Q-values, `[m]`) normalized into
/// `p` (`[m]`, non-negative, summing to 1 unless every entry is 0).
///
/// - [`Normalization::Shift`]: `s' = s - min(0, min s)`, `p = s' / sum s'`. Scores without a
///   negative entry are used as written; when `sum s' = 0` (all zero) `p` is all zero, which
///   [`normalized_entropy`] treats as uniform.
/// - [`Normalization::MinShift`]: `s' = s - min s`, `p = s' / sum s'`; all-equal scores give
///   an all-zero `p`, treated as uniform.
/// - [`Normalization::Softmax`]: `p = exp((s - max s) / T) / sum exp((s - max s) / T)`.
///
/// # Panics
/// If `p` and `scores` differ in length.
pub fn normalize_scores(scores: &[f32], normalization: Normalization, p: &mut [f64]) {
    assert_eq!(scores.len(), p.len(), "normalize_scores: {} scores into {} slots", scores.len(), p.len());
    match normalization {
        Normalization::Shift | Normalization::MinShift => {
            // Shift: subtract min(0, min s); MinShift: subtract min s.
            let start = if normalization == Normalization::Shift { 0.0 } else { f64::INFINITY };
            let min = scores.iter().map(|&s| f64::from(s)).fold(start, f64::min);
            for (p, &s) in p.iter_mut().zip(scores) {
                *p = f64::from(s) - min;
            }
        }
        Normalization::Softmax { temperature } => {
            let max = scores.iter().map(|&s| f64::from(s)).fold(f64::NEG_INFINITY, f64::max);
            let t = f64::from(temperature);
            for (p, &s) in p.iter_mut().zip(scores) {
                *p = ((f64::from(s) - max) / t).exp();
            }
        }
    }
    let sum: f64 = p.iter().sum();
    if sum > 0.0 {
        for p in p.iter_mut() {
            *p /= sum;
        }
    }
}

/// `-(1 / ln m) sum_i p_i ln p_i` with `0 ln 0 = 0`: 1 for a uniform distribution (unsure),
/// 0 when all mass is on one entry (sure).
///
/// Degenerate cases: an all-zero `p` (from all-zero shifted scores: no preference) and `m = 1`
/// (`ln m = 0`: one action carries no preference) both give 1. The result is clamped to
/// [0, 1] against rounding.
pub fn normalized_entropy(p: &[f64]) -> f64 {
    let m = p.len();
    let sum: f64 = p.iter().sum();
    if m <= 1 || sum <= 0.0 {
        return 1.0;
    }
    let entropy: f64 = p.iter().filter(|&&p| p > 0.0).map(|&p| -p * p.ln()).sum();
    (entropy / (m as f64).ln()).clamp(0.0, 1.0)
}

/// Formula (1): the paper's "confidence" `c_j` of one model's scores, the normalized entropy of
/// its normalized scores. Note the sense: `c_j = 1` means unsure, and the weight of formula (2)
/// grows with `1 - c_j`.
///
/// The paper's example: `(85, 85, 84, 83, 86)` gives `c = 0.99995`, `(20, 20, 100, 10, 10)`
/// gives `c = 0.72086`.
pub fn entropy_confidence(scores: &[f32], normalization: Normalization) -> f64 {
    let mut p = [0.0f64; 32];
    if scores.len() <= p.len() {
        let p = &mut p[..scores.len()];
        normalize_scores(scores, normalization, p);
        normalized_entropy(p)
    } else {
        let mut p = vec![0.0; scores.len()];
        normalize_scores(scores, normalization, &mut p);
        normalized_entropy(&p)
    }
}

/// Formulas (2)/(4): memory weights `w_j = (1 - c_j) / sum_j (1 - c_j)` from the confidences
/// `c` (`[n_models]`, formula (1)) into `w` (`[n_models]`). When every `1 - c_j` is 0 (every
/// model unsure) the weights are equal, `1 / n`.
///
/// # Panics
/// If the slices differ in length.
pub fn entropy_weights(confidences: &[f64], weights: &mut [f64]) {
    assert_eq!(confidences.len(), weights.len(), "entropy_weights: length mismatch");
    for (w, &c) in weights.iter_mut().zip(confidences) {
        *w = (1.0 - c).max(0.0);
    }
    normalize_or_uniform(weights);
}

/// Population variance of the scores, `(1/m) sum_i (s_i - mean)^2`: larger spread = a more
/// decided model. Invariant to shifts, so it needs no normalization.
pub fn score_variance(scores: &[f32]) -> f64 {
    if scores.is_empty() {
        return 0.0;
    }
    let n = scores.len() as f64;
    let mean = scores.iter().map(|&s| f64::from(s)).sum::<f64>() / n;
    scores.iter().map(|&s| (f64::from(s) - mean).powi(2)).sum::<f64>() / n
}

/// Population standard deviation of the scores, `sqrt(score_variance)`.
pub fn score_std_dev(scores: &[f32]) -> f64 {
    score_variance(scores).sqrt()
}

/// Weights proportional to non-negative spreads (variances or standard deviations):
/// `w_j = v_j / sum_j v_j`; equal weights when every spread is 0.
///
/// # Panics
/// If the slices differ in length.
pub fn spread_weights(spreads: &[f64], weights: &mut [f64]) {
    assert_eq!(spreads.len(), weights.len(), "spread_weights: length mismatch");
    for (w, &v) in weights.iter_mut().zip(spreads) {
        *w = if v.is_finite() { v.max(0.0) } else { 0.0 };
    }
    normalize_or_uniform(weights);
}

/// Formulas (3)/(5): the label `y_a = sum_j w_j score_ja` of one sample, from `scores`
/// (`[n_models, n_actions]` row-major) and `weights` (`[n_models]`) into `label` (`[n_actions]`).
///
/// # Panics
/// If `scores` is not `weights.len() x label.len()` long.
pub fn fused_label(scores: &[f32], weights: &[f64], label: &mut [f32]) {
    let n_actions = label.len();
    assert_eq!(scores.len(), weights.len() * n_actions, "fused_label: scores are not [n_models, n_actions]");
    for (a, y) in label.iter_mut().enumerate() {
        let sum: f64 = weights.iter().enumerate().map(|(j, &w)| w * f64::from(scores[j * n_actions + a])).sum();
        *y = sum as f32;
    }
}

/// One sample's confidences and weights under `method`: `scores` `[n_models, n_actions]`,
/// `confidences` and `weights` `[n_models]`.
///
/// `confidences` holds the measure the weights come from: formula (1) for
/// [`Method::Entropy`] (and, for information, [`Method::Uniform`], [`Method::Fedavg`] and
/// [`Method::Median`], whose weights are `1 / n`), the variance or the standard deviation for
/// those methods.
///
/// # Panics
/// If the lengths do not fit.
pub fn sample_weights(
    scores: &[f32],
    method: Method,
    normalization: Normalization,
    confidences: &mut [f64],
    weights: &mut [f64],
) {
    let n_models = confidences.len();
    assert!(
        n_models > 0 && scores.len().is_multiple_of(n_models),
        "sample_weights: scores are not [n_models, n_actions]"
    );
    let n_actions = scores.len() / n_models;
    let rows = scores.chunks_exact(n_actions);
    match method {
        Method::Entropy | Method::Uniform | Method::Fedavg | Method::Median => {
            for (c, row) in confidences.iter_mut().zip(rows) {
                *c = entropy_confidence(row, normalization);
            }
            if method == Method::Entropy {
                entropy_weights(confidences, weights);
            } else {
                weights.fill(1.0 / n_models as f64);
            }
        }
        Method::Variance | Method::StdDev => {
            for (c, row) in confidences.iter_mut().zip(rows) {
                *c = if method == Method::Variance { score_variance(row) } else { score_std_dev(row) };
            }
            spread_weights(confidences, weights);
        }
    }
}

/// Divide by the sum, or make every entry `1 / n` when the sum is not positive.
pub(crate) fn normalize_or_uniform(weights: &mut [f64]) {
    let sum: f64 = weights.iter().sum();
    if sum > 0.0 && sum.is_finite() {
        for w in weights.iter_mut() {
            *w /= sum;
        }
    } else {
        let n = weights.len() as f64;
        weights.fill(1.0 / n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    /// The paper's example, by hand (NumPy gives the same digits):
    /// private (85, 85, 84, 83, 86): p = s / 423, H = -sum p ln p = 1.6093652, / ln 5
    /// (1.6094379) = 0.99995481; shared (20, 20, 100, 10, 10): p = (0.125, 0.125, 0.625,
    /// 0.0625, 0.0625), H = 2·0.125·2.0794415 + 0.625·0.4700036 + 2·0.0625·2.7725887 = 1.1601860,
    /// / ln 5 = 0.72086424. Weights: 1 - c = (0.00004519, 0.27913576) -> (0.00016188, 0.99983812);
    /// label of action 2: 0.00016188·84 + 0.99983812·100 = 99.997410.
    #[test]
    fn paper_example_gives_the_shared_model_the_larger_weight() {
        let private = [85.0, 85.0, 84.0, 83.0, 86.0];
        let shared = [20.0, 20.0, 100.0, 10.0, 10.0];
        let c_private = entropy_confidence(&private, Normalization::Shift);
        let c_shared = entropy_confidence(&shared, Normalization::Shift);
        assert!(close(c_private, 0.999_954_81, 1e-7), "{c_private}");
        assert!(close(c_shared, 0.720_864_24, 1e-7), "{c_shared}");
        let mut w = [0.0; 2];
        entropy_weights(&[c_private, c_shared], &mut w);
        assert!(w[1] > w[0]);
        assert!(close(w[0], 0.000_161_88, 1e-7) && close(w[1], 0.999_838_12, 1e-7), "{w:?}");
        // Label (3)/(5): w0 * private + w1 * shared.
        let scores: Vec<f32> = private.iter().chain(&shared).copied().collect();
        let mut label = [0.0f32; 5];
        fused_label(&scores, &w, &mut label);
        for (a, y) in label.iter().enumerate() {
            let want = w[0] * f64::from(private[a]) + w[1] * f64::from(shared[a]);
            assert!(close(f64::from(*y), want, 1e-4), "{label:?}");
        }
        assert!(close(f64::from(label[2]), 99.997_41, 1e-4), "{label:?}");
    }

    /// The paper's example with min-shift, by hand: private (85, 85, 84, 83, 86) - 83
    /// = (2, 2, 1, 0, 3), p = (0.25, 0.25, 0.125, 0, 0.375), H = 1.3208881, c = 0.8207141;
    /// shared (20, 20, 100, 10, 10) - 10 = (10, 10, 90, 0, 0), p = (1, 1, 9, 0, 0) / 11,
    /// H = 0.6001661, c = 0.3729041. Weights: 1 - c = (0.1792859, 0.6270959) -> (0.2223, 0.7777).
    #[test]
    fn paper_example_under_min_shift_still_favours_the_shared_model() {
        let private = [85.0, 85.0, 84.0, 83.0, 86.0];
        let shared = [20.0, 20.0, 100.0, 10.0, 10.0];
        let c_private = entropy_confidence(&private, Normalization::MinShift);
        let c_shared = entropy_confidence(&shared, Normalization::MinShift);
        assert!(close(c_private, 0.820_714_1, 1e-6), "{c_private}");
        assert!(close(c_shared, 0.372_904_1, 1e-6), "{c_shared}");
        let mut w = [0.0; 2];
        entropy_weights(&[c_private, c_shared], &mut w);
        assert!(close(w[0], 0.222_334, 1e-5) && close(w[1], 0.777_666, 1e-5), "{w:?}");
        // Invariant to an offset and a positive scale of the scores.
        let moved: Vec<f32> = private.iter().map(|s| 0.5 * s - 60.0).collect();
        assert!(close(entropy_confidence(&moved, Normalization::MinShift), c_private, 1e-6));
        assert_eq!(entropy_confidence(&[-2.0; 5], Normalization::MinShift), 1.0, "all equal: unsure");
    }

    #[test]
    fn entropy_of_hand_computed_distributions() {
        // Uniform -> 1; one-hot -> 0 (0 ln 0 = 0); (0.5, 0.5, 0, 0) -> ln 2 / ln 4 = 0.5.
        assert!(close(normalized_entropy(&[0.25; 4]), 1.0, 1e-12));
        assert_eq!(normalized_entropy(&[0.0, 1.0, 0.0]), 0.0);
        assert!(close(normalized_entropy(&[0.5, 0.5, 0.0, 0.0]), 0.5, 1e-12));
        // Degenerate: all zero and a single action are "unsure".
        assert_eq!(normalized_entropy(&[0.0; 5]), 1.0);
        assert_eq!(normalized_entropy(&[1.0]), 1.0);
    }

    #[test]
    fn shift_uses_non_negative_scores_as_written_and_shifts_negative_ones() {
        let mut p = [0.0; 3];
        normalize_scores(&[1.0, 1.0, 2.0], Normalization::Shift, &mut p);
        assert_eq!(p, [0.25, 0.25, 0.5]);
        // (-1, 0, 2) - (-1) = (0, 1, 3) -> (0, 0.25, 0.75); H = -(0.25 ln 0.25 + 0.75 ln 0.75)
        // = 0.5623351, / ln 3 = 0.5118595.
        normalize_scores(&[-1.0, 0.0, 2.0], Normalization::Shift, &mut p);
        assert_eq!(p, [0.0, 0.25, 0.75]);
        assert!(close(entropy_confidence(&[-1.0, 0.0, 2.0], Normalization::Shift), 0.511_859_5, 1e-7));
        // All negative: (-3, -2, -1) -> (0, 1, 2) -> (0, 1/3, 2/3).
        normalize_scores(&[-3.0, -2.0, -1.0], Normalization::Shift, &mut p);
        assert!(close(p[1], 1.0 / 3.0, 1e-12) && close(p[2], 2.0 / 3.0, 1e-12), "{p:?}");
    }

    #[test]
    fn softmax_handles_negative_scores_and_is_shift_invariant() {
        // softmax(-1, 0, 1) = (0.0900306, 0.2447285, 0.6652410); H = 0.8323956, / ln 3 = 0.7576791.
        let t1 = Normalization::Softmax { temperature: 1.0 };
        let mut p = [0.0; 3];
        normalize_scores(&[-1.0, 0.0, 1.0], t1, &mut p);
        assert!(close(p[0], 0.090_030_6, 1e-7) && close(p[2], 0.665_241_0, 1e-7), "{p:?}");
        let c = entropy_confidence(&[-1.0, 0.0, 1.0], t1);
        assert!(close(c, 0.757_679_1, 1e-7), "{c}");
        assert!(close(entropy_confidence(&[-101.0, -100.0, -99.0], t1), c, 1e-9));
        // A higher temperature flattens: confidence nearer 1.
        let hot = entropy_confidence(&[-1.0, 0.0, 1.0], Normalization::Softmax { temperature: 10.0 });
        assert!(hot > c && hot < 1.0);
        // Huge scores do not overflow.
        assert!(entropy_confidence(&[1e30, 0.0, -1e30], t1).is_finite());
    }

    #[test]
    fn degenerate_score_vectors() {
        // All equal (also all zero, also all negative): uniform -> confidence 1 under both.
        for scores in [[3.0f32; 5], [0.0; 5], [-2.0; 5]] {
            assert_eq!(entropy_confidence(&scores, Normalization::Shift), 1.0, "{scores:?}");
            let soft = entropy_confidence(&scores, Normalization::Softmax { temperature: 1.0 });
            assert!(close(soft, 1.0, 1e-12), "{scores:?}");
        }
        // Every model unsure: equal weights instead of 0 / 0.
        let mut w = [0.0; 3];
        entropy_weights(&[1.0, 1.0, 1.0], &mut w);
        assert_eq!(w, [1.0 / 3.0; 3]);
        spread_weights(&[0.0, 0.0], &mut w[..2]);
        assert_eq!(&w[..2], [0.5, 0.5]);
        // One sure model takes all the weight.
        entropy_weights(&[1.0, 0.0], &mut w[..2]);
        assert_eq!(&w[..2], [0.0, 1.0]);
    }

    #[test]
    fn variance_and_std_dev_by_hand() {
        // (2, 4, 4, 4, 5, 5, 7, 9): mean 5, variance 4, std 2.
        let s = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0];
        assert_eq!(score_variance(&s), 4.0);
        assert_eq!(score_std_dev(&s), 2.0);
        assert_eq!(score_variance(&[-3.0; 4]), 0.0);
        // The paper's example: private variance 1.04, shared 1176 (mean 32; deviations -12, -12,
        // 68, -22, -22) -> weights 1.04 / 1177.04 = 0.00088357; std 1.0198039, 34.292856 ->
        // 0.0288793, 0.9711207.
        let scores = [85.0, 85.0, 84.0, 83.0, 86.0, 20.0, 20.0, 100.0, 10.0, 10.0];
        let (mut c, mut w) = ([0.0; 2], [0.0; 2]);
        sample_weights(&scores, Method::Variance, Normalization::Shift, &mut c, &mut w);
        assert!(close(c[0], 1.04, 1e-9) && close(c[1], 1176.0, 1e-9), "{c:?}");
        assert!(close(w[0], 1.04 / 1177.04, 1e-12), "{w:?}");
        sample_weights(&scores, Method::StdDev, Normalization::Shift, &mut c, &mut w);
        assert!(close(c[0], 1.04f64.sqrt(), 1e-12) && close(c[1], 1176f64.sqrt(), 1e-9), "{c:?}");
        assert!(close(w[0], 0.028_879_3, 1e-7) && close(w[1], 0.971_120_7, 1e-7), "{w:?}");
        sample_weights(&scores, Method::Uniform, Normalization::Shift, &mut c, &mut w);
        assert_eq!(w, [0.5, 0.5]);
        assert!(close(c[1], 0.720_864_24, 1e-7), "uniform still reports the entropy confidence");
    }
}
