//! `RUN_DIR/metrics.csv`: `lfrl train`'s training metrics every `metrics_interval` steps, in
//! cleanrl's names.

use std::path::Path;

use crate::util::ok;

/// The columns docs/formats.md documents, in order.
const COLUMNS: [&str; 10] = [
    "global_step",
    "losses/td_loss",
    "losses/q_values",
    "losses/td_error_abs",
    "losses/grad_norm",
    "losses/target_abs_q",
    "charts/epsilon",
    "charts/SPS",
    "charts/mean_return",
    "charts/episodes",
];

/// A parsed metrics.csv: its header and its rows, an empty cell as `None`.
fn read_metrics(path: &Path) -> (Vec<String>, Vec<Vec<Option<f64>>>) {
    let mut reader = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header = reader.headers().unwrap().iter().map(str::to_string).collect();
    let rows = reader
        .records()
        .map(|record| {
            let record = record.unwrap();
            record.iter().map(|cell| (!cell.is_empty()).then(|| cell.parse::<f64>().unwrap())).collect()
        })
        .collect();
    (header, rows)
}

fn column(header: &[String], name: &str) -> usize {
    header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

#[test]
fn train_writes_metrics_csv_every_metrics_interval_steps() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("c.toml"), "[dqn]\nmetrics_interval = 500\nlearning_starts = 1000\n").unwrap();
    let args = ["train", "--env", "env1", "--steps", "4000", "--config", "c.toml", "--run-dir", "r"];
    ok(&[&args[..], &["--eval-episodes", "0", "--quiet"]].concat(), d);
    let (header, rows) = read_metrics(&d.join("r/metrics.csv"));
    assert_eq!(header, COLUMNS);
    let get = |row: &[Option<f64>], name: &str| row[column(&header, name)];

    let steps: Vec<f64> = rows.iter().map(|r| get(r, "global_step").unwrap()).collect();
    assert_eq!(steps, (1..=8).map(|k| f64::from(500 * k)).collect::<Vec<_>>(), "a row every 500 steps");
    let losses =
        ["losses/td_loss", "losses/q_values", "losses/td_error_abs", "losses/grad_norm", "losses/target_abs_q"];
    for row in &rows {
        let step = get(row, "global_step").unwrap();
        if step <= 1000.0 {
            // The first update is at step 1000, in the row of step 1500.
            assert!(losses.iter().all(|name| get(row, name).is_none()), "no update before learning_starts: {row:?}");
            continue;
        }
        let value = |name| get(row, name).unwrap_or_else(|| panic!("{name} empty at step {step}: {row:?}"));
        for name in losses {
            assert!(value(name).is_finite(), "{name} at step {step}: {row:?}");
        }
        let (td_loss, td_error_abs) = (value("losses/td_loss"), value("losses/td_error_abs"));
        // MSE: the mean squared error is at least the squared mean |error| (per batch, and so
        // over the row's batches).
        assert!(td_loss >= 0.0 && td_error_abs > 0.0 && td_loss >= td_error_abs * td_error_abs * 0.999, "{row:?}");
        assert!(value("losses/grad_norm") > 0.0 && value("losses/target_abs_q") >= 0.0, "{row:?}");
        assert!(value("charts/SPS") >= 1.0, "{row:?}");
    }
    // Linear from 1.0 to 0.02 over the first 30% (1200 steps), then flat.
    let epsilon: Vec<f64> = rows.iter().map(|r| get(r, "charts/epsilon").unwrap()).collect();
    assert!(epsilon.windows(2).all(|w| w[1] <= w[0]), "epsilon never rises: {epsilon:?}");
    assert!(epsilon[0] < 1.0 && epsilon[0] > 0.5, "{epsilon:?}");
    assert!(epsilon[2..].iter().all(|&e| (e - 0.02).abs() < 1e-6), "{epsilon:?}");
    let episodes: Vec<f64> = rows.iter().map(|r| get(r, "charts/episodes").unwrap()).collect();
    assert!(episodes.windows(2).all(|w| w[1] >= w[0]) && episodes[7] > 0.0, "{episodes:?}");
    let last_return = get(&rows[7], "charts/mean_return").expect("episodes finished");
    assert!(last_return.is_finite());

    // Several runs: a file each, named as the episode logs.
    let args = ["train", "--env", "env1,env2", "--steps", "1000", "--config", "c.toml", "--run-dir", "two"];
    ok(&[&args[..], &["--eval-episodes", "0", "--quiet"]].concat(), d);
    assert!(!d.join("two/metrics.csv").exists());
    for name in ["env1", "env2"] {
        let (header, rows) = read_metrics(&d.join(format!("two/metrics-{name}.csv")));
        assert_eq!(header, COLUMNS);
        assert_eq!(rows.len(), 2, "{name}: rows at steps 500 and 1000");
    }
}

#[test]
fn the_docs_document_every_column() {
    let formats = include_str!("../docs/formats.md");
    for name in COLUMNS {
        assert!(formats.contains(&format!("`{name}`")), "docs/formats.md does not name the column `{name}`");
    }
    assert!(
        formats.contains("`metrics.csv`") && formats.contains("`metrics-<run>.csv`"),
        "docs/formats.md names the file"
    );
}
