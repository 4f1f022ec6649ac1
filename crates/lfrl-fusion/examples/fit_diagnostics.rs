//! Why a fusion's fit stops where it does: regenerates a shared model's samples and labels from
//! its inputs (with the settings recorded in its `fusion_config`) and measures, on the held-out
//! samples, how rough the labels are against the input models, how the student's error compares
//! with the labels' differences between actions, whether the student underfits (the same
//! measures on its training samples), the fit on fresh samples (the held-out ones also pick the
//! best epoch), and where the error lies (by the smallest range).
//!
//! `cargo run --release -p lfrl-fusion --example fit_diagnostics -- SHARED.st INPUT.st..`
//! (the inputs as given to `lfrl fuse`, privates and `--shared`, in any order).

use std::path::{Path, PathBuf};

use lfrl_fusion::{FusionConfig, generate_samples, indirect_features, label_samples, measure_fit, score_samples};
use lfrl_rl::{ModelFile, ObsScaler};

/// Samples `[n, n_inputs]` -> labels `[n, n_actions]`, as `fuse` makes them.
fn labels(inputs: &[&ModelFile], x: &[f32], config: &FusionConfig, n_actions: usize) -> Vec<f32> {
    label_samples(&score_samples(inputs, x), inputs.len(), n_actions, config.method, config.normalization).labels
}

fn argmax(values: &[f32]) -> usize {
    (0..values.len()).max_by(|&a, &b| values[a].total_cmp(&values[b])).expect("actions")
}

fn median(mut values: Vec<f32>) -> f32 {
    values.sort_by(f32::total_cmp);
    values[values.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let paths: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [shared_path, input_paths @ ..] = paths.as_slice() else {
        return Err("usage: fit_diagnostics SHARED.st INPUT.st..".into());
    };
    if input_paths.is_empty() {
        return Err("usage: fit_diagnostics SHARED.st INPUT.st..".into());
    }
    let student = ModelFile::load(shared_path)?;
    let shared = student
        .meta
        .provenance
        .shared()
        .ok_or_else(|| format!("{}: no fusion_config (not a fused model)", shared_path.display()))?;
    let config: FusionConfig = serde_json::from_str(&shared.fusion_config)?;
    let inputs = input_paths.iter().map(|p| ModelFile::load(Path::new(p))).collect::<Result<Vec<_>, _>>()?;
    let inputs: Vec<&ModelFile> = inputs.iter().collect();
    let obs = &student.meta.obs;
    let (n_inputs, n_actions) = (obs.n_inputs, student.params.n_outputs());
    let beams = lfrl_fusion::check_layout(obs)?;

    // The held-out samples are the last ones, as in `fuse`.
    let x_all =
        generate_samples(obs, config.sampling, config.samples, config.resolved_max_goal_distance(), config.seed)?;
    let held_out = config.held_out();
    let x = &x_all[(config.samples - held_out) * n_inputs..];
    let y = labels(&inputs, x, &config, n_actions);
    let q = score_samples(&inputs, x);
    let out = score_samples(&[&student], x);

    let rows = || y.chunks_exact(n_actions).zip(out.chunks_exact(n_actions));
    let agree = |(label, prediction): (&[f32], &[f32])| argmax(label) == argmax(prediction);
    let gap = |label: &[f32]| {
        let mut sorted = label.to_vec();
        sorted.sort_by(|a, b| b.total_cmp(a));
        sorted[0] - sorted[1]
    };
    let mse = rows().map(|(l, p)| l.iter().zip(p).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>()).sum::<f64>()
        / y.len() as f64;
    let spread = median(
        y.chunks_exact(n_actions)
            .map(|l| l.iter().copied().fold(f32::MIN, f32::max) - l.iter().copied().fold(f32::MAX, f32::min))
            .collect(),
    );
    let clear: Vec<_> = rows().filter(|(l, _)| gap(l) >= 0.2).collect();
    println!("{} held-out samples, {} inputs", held_out, inputs.len());
    println!(
        "action agreement {:.3}; student RMSE {:.3} against a median label spread across actions of {:.3}",
        rows().filter(|r| agree(*r)).count() as f64 / held_out as f64,
        mse.sqrt(),
        spread
    );
    println!(
        "where the best action leads by >= 0.2 ({:.0}% of samples): agreement {:.3}",
        100.0 * clear.len() as f64 / held_out as f64,
        clear.iter().filter(|r| agree(**r)).count() as f64 / clear.len().max(1) as f64
    );

    // Underfit or overfit: the same measures on the training samples; and which part of the
    // error the greedy actions see (the centred part) and which they do not (the common offset).
    println!(
        "MSE per action = common offset (the same error on every action) + centred (only this part moves greedy actions)"
    );
    let x_train = &x_all[..(config.samples - held_out) * n_inputs];
    let (y_train, out_train) = (labels(&inputs, x_train, &config, n_actions), score_samples(&[&student], x_train));
    for (name, y, out) in [("training", &y_train, &out_train), ("held-out", &y, &out)] {
        let (mut offset, mut centred) = (0.0f64, 0.0f64);
        let mut agreeing = 0;
        for (l, p) in y.chunks_exact(n_actions).zip(out.chunks_exact(n_actions)) {
            let d: Vec<f64> = l.iter().zip(p).map(|(a, b)| f64::from(a - b)).collect();
            let mean = d.iter().sum::<f64>() / n_actions as f64;
            offset += n_actions as f64 * mean * mean;
            centred += d.iter().map(|d| (d - mean).powi(2)).sum::<f64>();
            agreeing += usize::from(agree((l, p)));
        }
        let n = y.len() as f64;
        println!(
            "{name} samples: MSE {:.3} = common offset {:.3} + centred {:.3}; agreement {:.3}",
            (offset + centred) / n,
            offset / n,
            centred / n,
            agreeing as f64 / (n / n_actions as f64)
        );
    }
    // The held-out samples also pick the best epoch: the fit on samples the fusion never saw.
    let fresh_seed = config.seed.wrapping_add(1_000_003);
    let fresh = generate_samples(obs, config.sampling, 20_000, config.resolved_max_goal_distance(), fresh_seed)?;
    let scaler = ObsScaler::new(obs);
    let mut scaled = vec![0.0f32; fresh.len()];
    for (raw, out) in fresh.chunks_exact(n_inputs).zip(scaled.chunks_exact_mut(n_inputs)) {
        scaler.scale(raw, out);
    }
    let fit = measure_fit(&student.params, &scaled, &labels(&inputs, &fresh, &config, n_actions));
    println!(
        "20,000 fresh samples (seed {fresh_seed}): R^2 {:.4}, agreement {:.3}, mean regret {:.4}",
        fit.r2, fit.action_agreement, fit.mean_regret
    );

    // Where the error is: by the smallest range (uniform samples put most below 0.26 m).
    let min_range = beams + 2;
    for (lo, hi) in [(0.0, 0.26), (0.26, 0.5), (0.5, f32::INFINITY)] {
        let rows: Vec<_> = x
            .chunks_exact(n_inputs)
            .zip(rows())
            .filter(|(row, _)| (lo..hi).contains(&row[min_range]))
            .map(|(_, r)| r)
            .collect();
        let mse =
            rows.iter().map(|(l, p)| l.iter().zip(*p).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>()).sum::<f64>()
                / (rows.len() * n_actions).max(1) as f64;
        println!(
            "min range in [{lo}, {hi}) m: {:.0}% of held-out samples, MSE {mse:.3}, agreement {:.3}",
            100.0 * rows.len() as f64 / held_out as f64,
            rows.iter().filter(|r| agree(**r)).count() as f64 / rows.len().max(1) as f64
        );
    }

    // Roughness: how far a small input change moves the labels and the input models' Q-values.
    for (column, delta, name) in
        [(beams, 0.02, "heading +0.02 rad"), (beams + 1, 0.02, "goal distance +0.02 m"), (0, 0.05, "range 0 +0.05 m")]
    {
        let mut moved = x.to_vec();
        for row in moved.chunks_exact_mut(n_inputs) {
            row[column] += delta;
            indirect_features(beams, row);
        }
        let y_moved = labels(&inputs, &moved, &config, n_actions);
        let q_moved = score_samples(&inputs, &moved);
        let mean_abs =
            |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(a, b)| f64::from((a - b).abs())).sum::<f64>() / a.len() as f64;
        let (d_label, d_q) = (mean_abs(&y, &y_moved), mean_abs(&q, &q_moved));
        println!("{name}: labels move {d_label:.4}, the models' Q-values {d_q:.4} on average ({:.1}x)", d_label / d_q);
    }
    Ok(())
}
