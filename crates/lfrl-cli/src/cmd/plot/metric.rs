//! `lfrl plot RUN_DIR --metric COLUMN`: columns of train runs' `metrics.csv` against
//! environment steps, drawn as the return curves are (a panel per column and arena, a line per
//! label).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};

use super::{Args, MAX_CSV_BYTES, TrainRun, TrainRuns, XChoice, csv_error, distinct, read_train_runs};
use crate::plot::curves::{Approach, CurvesPicture, Panel, Run, Style, XAxis};
use crate::plot::{self, Format, PALETTE};

/// A run's metrics log: `metrics.csv` when the folder trained one run, else
/// `metrics-<run>.csv` (as `lfrl train` names them).
fn metrics_path(run: &TrainRun) -> PathBuf {
    let dir = run.path.parent().unwrap_or(Path::new("."));
    let file = run.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let name = file.strip_prefix("episodes-").and_then(|f| f.strip_suffix(".csv")).unwrap_or(&file);
    let own = dir.join(format!("metrics-{name}.csv"));
    if own.is_file() { own } else { dir.join("metrics.csv") }
}

/// `(global_step, value)` of each of `metrics`' columns in the metrics log `path` (an empty
/// cell, no update yet, is left out). A column that is not there is refused, naming the ones
/// that are.
fn read_columns(path: &Path, metrics: &[String]) -> Result<Vec<Vec<(u64, f32)>>> {
    let text = lfrl_sim::read_capped_to_string(path, MAX_CSV_BYTES, "a CSV file")
        .with_context(|| format!("cannot read the metrics log {}", path.display()))?;
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header = reader.headers().map_err(|e| csv_error(path, &e, None))?.clone();
    let step_column = header
        .iter()
        .position(|h| h == "global_step")
        .ok_or_else(|| anyhow!("{}, line 1: no `global_step` column: not a metrics log", path.display()))?;
    let mut columns = Vec::new();
    for metric in metrics {
        let Some(k) = header.iter().position(|h| h == metric) else {
            let available: Vec<&str> = header.iter().filter(|h| *h != "global_step").collect();
            bail!(
                "--metric {metric}: {} has no such column; its columns are: {}",
                path.display(),
                available.join(", ")
            );
        };
        columns.push(k);
    }
    let mut values = vec![Vec::new(); metrics.len()];
    let mut last_step = 0;
    for record in reader.records() {
        let record = record.map_err(|e| csv_error(path, &e, Some(&header)))?;
        let line = record.position().map_or(0, |p| p.line());
        let cell = |k: usize| record.get(k).unwrap_or("");
        let step: u64 = cell(step_column).parse().map_err(|_| {
            anyhow!("{}, line {line}: global_step {:?} is not a step", path.display(), cell(step_column))
        })?;
        if step < last_step {
            bail!("{}, line {line}: global_step {step} comes before the previous row's {last_step}", path.display());
        }
        last_step = step;
        for (&k, (metric, points)) in columns.iter().zip(metrics.iter().zip(&mut values)) {
            match cell(k) {
                "" => {}
                text => match text.parse::<f32>() {
                    Ok(value) if value.is_finite() => points.push((step, value)),
                    // An infinite gradient norm (a diverged run) has no place on an axis.
                    Ok(_) => {}
                    Err(_) => bail!("{}, line {line}: {metric} {text:?} is not a number", path.display()),
                },
            }
        }
    }
    Ok(values)
}

/// `--metric`'s picture of the train run folders: its bytes, what it draws, and warnings.
pub(super) fn job(args: &Args, format: Format) -> Result<(Vec<u8>, String, Vec<String>)> {
    if args.x == XChoice::Time {
        bail!("--metric draws metrics.csv against environment steps; it has no wall time (drop --x time)");
    }
    let runs = read_train_runs(&args.runs, args.labels.as_deref())?;
    let (bytes, warnings) = picture(&runs, args, args.window.map_or(1, |w| w as usize), format)?;
    let what = format!("{} of {}", args.metric.join(", "), crate::inputs::count(runs.runs.len(), "run"));
    Ok((bytes, what, warnings))
}

/// Draw `--metric`'s columns of the train runs: a panel per column and arena, a line per label,
/// each run's rows smoothed by a rolling mean of `window` rows. Returns the bytes and warnings.
fn picture(train: &TrainRuns, args: &Args, window: usize, format: Format) -> Result<(Vec<u8>, Vec<String>)> {
    let metrics = distinct(args.metric.iter().cloned());
    // [run][metric] -> points.
    let mut points = Vec::new();
    for run in &train.runs {
        let path = metrics_path(run);
        if !path.is_file() {
            bail!("{} has no metrics log ({}), which --metric draws", run.path.display(), path.display());
        }
        points.push((path.clone(), read_columns(&path, &metrics)?));
    }
    let mut warnings = Vec::new();
    for (path, columns) in &points {
        for (metric, column) in metrics.iter().zip(columns) {
            if column.is_empty() {
                warnings.push(format!("{} has no {metric} value yet: nothing is drawn for it", path.display()));
            }
        }
    }
    if points.iter().all(|(_, columns)| columns.iter().all(Vec::is_empty)) {
        bail!("no run has a value of {} to draw", metrics.join(", "));
    }
    let arenas = distinct(train.runs.iter().map(|r| r.arena.clone()));
    let mut panels = Vec::new();
    let mut runs = Vec::new();
    for (m, metric) in metrics.iter().enumerate() {
        for arena in &arenas {
            let in_arena = || train.runs.iter().zip(&points).filter(|(r, _)| &r.arena == arena);
            let budget = in_arena().map(|(r, _)| r.budget).max().unwrap_or(0);
            for (run, (_, columns)) in in_arena() {
                runs.push(Run { approach: run.line, panel: panels.len(), episodes: columns[m].as_slice() });
            }
            panels.push(Panel { arena: arena.clone(), requirement: None, budget, metric: Some(metric.clone()) });
        }
    }
    let banded = {
        let mut counts = std::collections::HashMap::<(usize, usize), usize>::new();
        for run in runs.iter().filter(|r| !r.episodes.is_empty()) {
            *counts.entry((run.approach, run.panel)).or_default() += 1;
        }
        counts.values().any(|&n| n > 1)
    };
    let smoothing = if window > 1 { format!(", rolling mean of {window} rows") } else { String::new() };
    let note = format!(
        "lines: each run's metrics.csv (a row every metrics_interval env steps{smoothing}){}",
        if banded { "; a label's runs: their mean, band ± one standard deviation over them" } else { "" }
    );
    let title = match metrics.as_slice() {
        [one] => format!("{one} against environment steps"),
        _ => "Training metrics against environment steps".to_string(),
    };
    let approaches = train
        .labels
        .iter()
        .enumerate()
        .map(|(i, label)| Approach { label: label.clone(), colour: PALETTE[i % PALETTE.len()] })
        .collect();
    let picture = CurvesPicture {
        title: args.title.clone().unwrap_or(title),
        approaches,
        panels,
        runs,
        window,
        x_axis: XAxis::EnvSteps,
        note,
        style: Style::Runs,
        // A row per column: its arenas side by side.
        max_columns: arenas.len().clamp(1, 3),
    };
    Ok((plot::render(&picture, format)?, warnings))
}
