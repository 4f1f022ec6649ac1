//! `lfrl plot`: the learning curves of train runs side by side, as rl-zoo3's plot scripts draw
//! them, or an experiment folder's picture drawn again, as PNG or SVG; `--metric` draws columns
//! of the runs' `metrics.csv` instead (`plot/metric.rs`).

mod metric;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use lfrl_lab::manifest::{self, MANIFEST, Manifest};
use lfrl_lab::rows::{CURVES_CSV, CURVES_TRANSFER_CSV, CsvRow, CurveRow, TABLE1_CSV, Table1Row};
use lfrl_lab::{Approach as RunApproach, Partial};
use lfrl_sim::ArenaSpec;
use serde::Deserialize;
use serde::de::DeserializeOwned;

use crate::plot::curves::{Approach, CurvesPicture, Panel, ROLLING_EPISODES, Run, Style, XAxis};
use crate::plot::experiments::{curves_picture, table1_picture, transfer_picture};
use crate::plot::{self, Format, PALETTE};

#[derive(clap::Args)]
pub struct Args {
    /// Train run folders (`lfrl train` or `lfrl transfer` --run-dir: their episodes-*.csv),
    /// drawn together; or one experiment folder (`lfrl lifelong`, `lfrl reproduce table1` or
    /// `reproduce transfer` --out), whose picture (curves.png, table1.png or transfer.png) is
    /// drawn again.
    #[arg(value_name = "RUN_DIR", required = true)]
    runs: Vec<PathBuf>,
    /// The picture to write: FILE.png or FILE.svg.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Replace an existing --out file.
    #[arg(long)]
    force: bool,
    /// Episodes in the rolling mean of each run's returns [default: 20, as the experiments'
    /// curves; rl-zoo3's plot_train takes 100, for runs of many more episodes].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=MAX_WINDOW))]
    window: Option<u64>,
    /// Legend labels, one per RUN_DIR, in their order [default: the folders' names]. Runs with
    /// the same label are one line: their mean, with a band of ± one standard deviation over
    /// them (e.g. `--labels lfrl,lfrl,scratch,scratch` for two seeds of each).
    #[arg(long, value_name = "LABEL,..", value_delimiter = ',')]
    labels: Option<Vec<String>>,
    /// The title line [default: what the picture shows].
    #[arg(long, value_name = "TEXT")]
    title: Option<String>,
    /// Which of an experiment folder's pictures to draw: `curves` (Fig. 6, of the lifelong loop
    /// that `reproduce table1` and `reproduce transfer` run too), `table1` or `transfer`
    /// [default: the folder's own: table1.png, transfer.png, or lifelong's curves.png].
    #[arg(long, value_enum, value_name = "PICTURE")]
    picture: Option<PictureChoice>,
    /// The x axis of train runs' curves: environment steps, or wall time (the episode logs'
    /// `wall_s`, seconds since the run started).
    #[arg(long, value_enum, default_value_t = XChoice::EnvSteps, value_name = "AXIS")]
    x: XChoice,
    /// Draw this column of the train runs' metrics.csv (metrics-<run>.csv in a folder of several
    /// runs) against environment steps instead of the episode returns, e.g. losses/td_loss,
    /// losses/q_values, charts/epsilon: a panel per column and arena, each run's rows as they
    /// are (--window smooths them). Give it several times for several columns.
    #[arg(long, value_name = "COLUMN")]
    metric: Vec<String>,
}

/// `--x`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum XChoice {
    /// Environment steps (`global_step`).
    EnvSteps,
    /// Wall seconds since the run started (`wall_s`).
    Time,
}

/// `--picture`: an experiment folder's picture, by the name of the file the experiment wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum PictureChoice {
    /// curves.png: Fig. 6, the lifelong loop's curves.
    Curves,
    /// table1.png: Table 1's steps to the requirement.
    Table1,
    /// transfer.png: Fig. 8, the transfer approaches' curves.
    Transfer,
}

/// The largest `--window`.
const MAX_WINDOW: u64 = 100_000;
/// The most lines a picture draws: one colour each.
const MAX_LINES: usize = PALETTE.len();
/// Largest CSV file read: 256 MiB (a million episodes' rows).
const MAX_CSV_BYTES: u64 = 256 << 20;
/// Largest `summary.json` or `manifest.json` read.
const MAX_JSON_BYTES: u64 = 16 << 20;

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// The picture, drawn in memory, and where it goes.
struct Job {
    bytes: Vec<u8>,
    out: PathBuf,
    /// Printed on stderr before the picture is written.
    warnings: Vec<String>,
    /// What was drawn, for the line that says the file was written.
    what: String,
}

/// What a RUN_DIR is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// `lfrl train` or `lfrl transfer`: `episodes-*.csv`.
    Train,
    /// `lfrl lifelong`: `manifest.json` and `curves.csv`.
    Lifelong,
    /// `lfrl reproduce table1`: `manifest.json` and `table1.csv`.
    Table1,
    /// `lfrl reproduce transfer`: `manifest.json` and `curves-transfer.csv`.
    Transfer,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Train => "a train run folder",
            Kind::Lifelong => "an `lfrl lifelong` folder",
            Kind::Table1 => "a `reproduce table1` folder",
            Kind::Transfer => "a `reproduce transfer` folder",
        }
    }
}

/// `lfrl plot`'s flags as a [`Job`]: the output checked first, then every folder read and the
/// picture drawn.
fn job(args: &Args) -> Result<Job> {
    let format = Format::from_path("--out", &args.out)?;
    crate::output::check_replaceable("--out", &args.out, args.force, &[])?;
    let folders = args.runs.iter().map(|dir| kind_of(dir)).collect::<Result<Vec<(Kind, Option<Manifest>)>>>()?;
    let kinds: Vec<Kind> = folders.iter().map(|f| f.0).collect();
    check_distinct(&args.runs)?;
    let kind = kinds[0];
    if let Some(k) = kinds.iter().position(|&other| other != kind) {
        bail!(
            "{} is {} and {} is {}: plot one kind at a time (train run folders together, or one experiment folder)",
            args.runs[0].display(),
            kind.name(),
            args.runs[k].display(),
            kinds[k].name()
        );
    }
    if kind != Kind::Train {
        let dir = &args.runs[0];
        if !args.metric.is_empty() {
            bail!("--metric draws columns of train runs' metrics.csv; {} is {}", dir.display(), kind.name());
        }
        if args.runs.len() > 1 {
            bail!("{} and {} are experiment folders: plot one at a time", dir.display(), args.runs[1].display());
        }
        if args.labels.is_some() {
            bail!(
                "--labels names the lines of train runs; {} is {}, whose lines are fixed",
                dir.display(),
                kind.name()
            );
        }
        if args.x == XChoice::Time {
            bail!(
                "--x time needs the episode logs' wall time; {} is {}, whose curves have none",
                dir.display(),
                kind.name()
            );
        }
    }
    let dir = &args.runs[0];
    let picture = match (kind, args.picture) {
        (Kind::Train, None) => Kind::Train,
        (Kind::Train, Some(_)) => {
            bail!("--picture picks one of an experiment folder's pictures; {} is {}", dir.display(), kind.name())
        }
        (_, None) => kind,
        (Kind::Table1 | Kind::Transfer, Some(PictureChoice::Curves)) => {
            if folders[0].1.as_ref().is_none_or(|m| m.lifelong.is_none()) || !dir.join(CURVES_CSV).is_file() {
                bail!(
                    "--picture curves: {} has no lifelong loop's curves.csv (it transferred a given --from model?)",
                    dir.display()
                );
            }
            Kind::Lifelong
        }
        (Kind::Lifelong, Some(PictureChoice::Curves))
        | (Kind::Table1, Some(PictureChoice::Table1))
        | (Kind::Transfer, Some(PictureChoice::Transfer)) => kind,
        (_, Some(other)) => bail!(
            "--picture {}: {} is {}, which has no {}.png",
            choice_name(other),
            dir.display(),
            kind.name(),
            choice_name(other)
        ),
    };
    if picture == Kind::Table1 && args.window.is_some() {
        bail!("--window smooths curves; Table 1's picture is bars");
    }
    let window = args.window.map_or(ROLLING_EPISODES, |w| w as usize);
    let manifest = folders[0].1.as_ref();
    let (bytes, what, warnings) = match (picture, manifest) {
        (Kind::Train, _) | (_, None) if !args.metric.is_empty() => metric::job(args, format)?,
        (Kind::Train, _) | (_, None) => {
            let runs = read_train_runs(&args.runs, args.labels.as_deref())?;
            let (bytes, warnings) = train_picture(&runs, args, window, format)?;
            let what = format!(
                "{} of {}",
                crate::inputs::count(runs.runs.len(), "run"),
                crate::inputs::count(args.runs.len(), "folder")
            );
            (bytes, what, warnings)
        }
        (Kind::Lifelong, Some(m)) => {
            (lifelong_folder(dir, m, args, window, format)?, "the lifelong curves (Fig. 6)".into(), vec![])
        }
        (Kind::Transfer, Some(m)) => {
            (transfer_folder(dir, m, args, window, format)?, "the transfer curves (Fig. 8)".into(), vec![])
        }
        (Kind::Table1, Some(m)) => (table1_folder(dir, m, args, format)?, "Table 1".into(), vec![]),
    };
    Ok(Job { bytes, out: args.out.clone(), warnings, what })
}

/// An experiment folder's Fig. 6 (curves.png: `lfrl lifelong`'s, or the loop a `reproduce`
/// ran first), drawn again from its manifest and curves.csv.
fn lifelong_folder(dir: &Path, manifest: &Manifest, args: &Args, window: usize, format: Format) -> Result<Vec<u8>> {
    let path = dir.join(MANIFEST);
    let part = manifest.lifelong.as_ref().ok_or_else(|| anyhow!("{}: no lifelong loop", path.display()))?;
    let budget =
        manifest.budgets.steps.ok_or_else(|| anyhow!("{}: no budgets.steps (the runs' budget)", path.display()))?;
    let data = ExperimentCurves::read(dir, CURVES_CSV)?;
    let arenas: Vec<(String, Option<f32>)> = part.envs.iter().map(|a| (a.name.clone(), a.score_requirement)).collect();
    let runs = data
        .runs
        .iter()
        .map(|r| Ok((lifelong_line(&data.path, r)?, r.arena.as_str(), r.episodes.as_slice())))
        .collect::<Result<Vec<_>>>()?;
    let mut picture = curves_picture(&arenas, budget, part.seeds.len(), runs);
    // `lfrl lifelong`'s picture says what the experiment left out; a `reproduce`'s, the loop.
    let partial = if manifest.kind == manifest::Kind::Lifelong { &manifest.partial } else { &part.partial };
    label(&mut picture.title, partial.as_ref(), args.title.as_deref());
    smooth(&mut picture, window);
    plot::render(&picture, format)
}

/// A `reproduce transfer` folder's Fig. 8 (transfer.png), drawn again from its manifest and
/// curves-transfer.csv.
fn transfer_folder(dir: &Path, manifest: &Manifest, args: &Args, window: usize, format: Format) -> Result<Vec<u8>> {
    let path = dir.join(MANIFEST);
    let test = manifest.tests.first().ok_or_else(|| anyhow!("{}: no test arena", path.display()))?;
    let budget = manifest
        .budgets
        .test_steps
        .ok_or_else(|| anyhow!("{}: no budgets.test_steps (the runs' budget)", path.display()))?;
    let data = ExperimentCurves::read(dir, CURVES_TRANSFER_CSV)?;
    let runs = data.runs.iter().map(|r| (r.approach, r.episodes.as_slice()));
    let mut picture = transfer_picture(&test.name, test.score_requirement, budget, manifest.seeds.len(), runs);
    label(&mut picture.title, manifest.partial.as_ref(), args.title.as_deref());
    smooth(&mut picture, window);
    plot::render(&picture, format)
}

/// A `reproduce table1` folder's Table 1 (table1.png), drawn again from its manifest and
/// table1.csv.
fn table1_folder(dir: &Path, manifest: &Manifest, args: &Args, format: Format) -> Result<Vec<u8>> {
    let path = dir.join(MANIFEST);
    let part = manifest.lifelong.as_ref().ok_or_else(|| anyhow!("{}: no lifelong loop", path.display()))?;
    let budget = manifest
        .budgets
        .test_steps
        .ok_or_else(|| anyhow!("{}: no budgets.test_steps (the runs' budget)", path.display()))?;
    let rows: Vec<(u64, Table1Row)> = read_csv(&dir.join(TABLE1_CSV), Table1Row::HEADER)?;
    let tests: Vec<String> = manifest.tests.iter().map(|t| t.name.clone()).collect();
    let models = RunApproach::table1(part.envs.len());
    let mut picture = table1_picture(manifest.seeds.len(), budget, tests, models, |test, model| {
        rows.iter().filter(|(_, r)| r.arena == test && r.model == model).map(|(_, r)| r.steps_to_requirement).collect()
    });
    label(&mut picture.title, manifest.partial.as_ref(), args.title.as_deref());
    plot::render(&picture, format)
}

impl Job {
    fn run(self) -> Result<()> {
        for warning in &self.warnings {
            eprintln!("warning: {warning}");
        }
        crate::output::write_atomic(&self.out, &self.bytes)?;
        println!("wrote {} ({} bytes): {}", self.out.display(), self.bytes.len(), self.what);
        Ok(())
    }
}

/// `curves`, `table1`, `transfer`.
fn choice_name(choice: PictureChoice) -> &'static str {
    match choice {
        PictureChoice::Curves => "curves",
        PictureChoice::Table1 => "table1",
        PictureChoice::Transfer => "transfer",
    }
}

/// What `dir` is, from the files in it, and an experiment folder's manifest.
fn kind_of(dir: &Path) -> Result<(Kind, Option<Manifest>)> {
    let metadata = std::fs::metadata(dir).map_err(|e| anyhow!("RUN_DIR {}: {}", dir.display(), not_found_or(&e)))?;
    if !metadata.is_dir() {
        bail!("RUN_DIR {} is a file, not a folder", dir.display());
    }
    let path = dir.join(MANIFEST);
    if path.exists() {
        let text = lfrl_sim::read_capped_to_string(&path, MAX_JSON_BYTES, "a manifest")
            .with_context(|| format!("cannot read {}", path.display()))?;
        let manifest = Manifest::parse(&text).with_context(|| format!("{}", path.display()))?;
        let kind = match manifest.kind {
            manifest::Kind::Lifelong => Kind::Lifelong,
            manifest::Kind::Table1 => Kind::Table1,
            manifest::Kind::Transfer => Kind::Transfer,
        };
        return Ok((kind, Some(manifest)));
    }
    // An experiment folder of an lfrl before manifests: its tables, no manifest.
    if let Some(table) = ["table1.csv", "transfer.csv", "lifelong.csv"].iter().find(|t| dir.join(t).is_file()) {
        bail!(
            "{} has {table} but no {MANIFEST}: an experiment folder written before lfrl recorded its experiments; \
             run the experiment again to draw it",
            dir.display()
        );
    }
    if !episode_logs(dir)?.is_empty() {
        return Ok((Kind::Train, None));
    }
    bail!("{} is not a train run folder: no episodes-*.csv (nor an experiment folder: no {MANIFEST})", dir.display())
}

/// `does not exist`, or the error itself.
fn not_found_or(error: &std::io::Error) -> String {
    if error.kind() == std::io::ErrorKind::NotFound { "does not exist".to_string() } else { error.to_string() }
}

/// Refuse a folder given twice (by any path to it): its runs would count twice.
fn check_distinct(dirs: &[PathBuf]) -> Result<()> {
    let mut seen: Vec<(PathBuf, &Path)> = Vec::new();
    for dir in dirs {
        let canonical = std::fs::canonicalize(dir).with_context(|| format!("RUN_DIR {}", dir.display()))?;
        if let Some((_, first)) = seen.iter().find(|(c, _)| *c == canonical) {
            bail!("RUN_DIR {} is given twice (also as {})", dir.display(), first.display());
        }
        seen.push((canonical, dir));
    }
    Ok(())
}

/// `dir`'s episode logs: `(run name, path)` of every `episodes-<run>.csv`, sorted by name.
fn episode_logs(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut logs = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read folder {}", dir.display()))? {
        let entry = entry.with_context(|| format!("cannot read folder {}", dir.display()))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(run) = name.strip_prefix("episodes-").and_then(|rest| rest.strip_suffix(".csv"))
            && !run.is_empty()
            && entry.path().is_file()
        {
            logs.push((run.to_string(), entry.path()));
        }
    }
    logs.sort();
    Ok(logs)
}

/// Every row of the CSV file `path` with its line number; `columns` must be in its header.
/// Errors name the file and line, e.g. `r/episodes-env1.csv, line 4: global_step: invalid digit
/// found in string`.
fn read_csv<T: DeserializeOwned>(path: &Path, columns: &[&str]) -> Result<Vec<(u64, T)>> {
    let text = lfrl_sim::read_capped_to_string(path, MAX_CSV_BYTES, "a CSV file")
        .with_context(|| format!("cannot read {}", path.display()))?;
    if text.trim().is_empty() {
        bail!("{} is empty: no header line", path.display());
    }
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header = reader.headers().map_err(|e| csv_error(path, &e, None))?.clone();
    if let Some(missing) = columns.iter().find(|c| !header.iter().any(|h| h == **c)) {
        bail!(
            "{}, line 1: no `{missing}` column (the header is {:?})",
            path.display(),
            header.iter().collect::<Vec<_>>().join(",")
        );
    }
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| csv_error(path, &e, Some(&header)))?;
        let line = record.position().map_or(0, |p| p.line());
        let row = record.deserialize(Some(&header)).map_err(|e| csv_error(path, &e, Some(&header)))?;
        rows.push((line, row));
    }
    Ok(rows)
}

/// A CSV error as `FILE, line N: what`, naming the column of a value that does not parse.
fn csv_error(path: &Path, error: &csv::Error, header: Option<&csv::StringRecord>) -> anyhow::Error {
    let line = error.position().map_or(String::new(), |p| format!(", line {}", p.line()));
    let what = match error.kind() {
        csv::ErrorKind::Deserialize { err, .. } => {
            let column = err.field().and_then(|f| header?.get(f as usize)).map_or(String::new(), |c| format!("{c}: "));
            format!("{column}{}", err.kind())
        }
        csv::ErrorKind::UnequalLengths { expected_len, len, .. } => {
            format!("{len} fields where the header has {expected_len}")
        }
        csv::ErrorKind::Utf8 { .. } => "not UTF-8 text".to_string(),
        _ => error.to_string(),
    };
    anyhow!("{}{line}: {what}", path.display())
}

/// The distinct values of `values`, in the order they first come.
fn distinct<T: PartialEq>(values: impl IntoIterator<Item = T>) -> Vec<T> {
    let mut out = Vec::new();
    for v in values {
        if !out.contains(&v) {
            out.push(v);
        }
    }
    out
}

/// A built-in arena's score requirement (an arena from a TOML file is not in the folders).
fn requirement_of(arena: &str) -> Option<f32> {
    ArenaSpec::builtin(arena).and_then(|a| a.score_requirement)
}

/// An experiment picture's title: `given` (`--title`), or its own labelled with what `partial`
/// (the manifest's) left out.
fn label(title: &mut String, partial: Option<&Partial>, given: Option<&str>) {
    if let Some(given) = given {
        *title = given.to_string();
    } else if let Some(partial) = partial {
        *title = partial.title(title);
    }
}

/// `--window` on an experiment's curves.
fn smooth(picture: &mut CurvesPicture, window: usize) {
    picture.window = window;
    picture.note = crate::plot::curves::experiment_note(window);
}

// Train runs.

/// A row of `episodes-*.csv` (`lfrl train`'s episode log): the columns drawn.
#[derive(Deserialize)]
struct EpisodeRow {
    global_step: u64,
    episodic_return: f32,
    #[serde(default)]
    wall_s: Option<f64>,
}

/// An entry of a train run's `summary.json`: what the episode log does not say.
#[derive(Deserialize)]
struct SummaryEntry {
    /// The run's name, as in `episodes-<arena>.csv`.
    arena: String,
    env_steps: u64,
    requirement: Option<f32>,
}

/// One episode log of a train run folder.
struct TrainRun {
    /// Its line: an index into [`TrainRuns::labels`].
    line: usize,
    /// The arena's name (a repeat `env1-1` is drawn in `env1`'s panel).
    arena: String,
    /// The episode log.
    path: PathBuf,
    /// The arena's score requirement (from `summary.json`, or a built-in's).
    requirement: Option<f32>,
    /// Its budget of environment steps (from `summary.json`; without one, its last episode's step).
    budget: u64,
    /// `(global_step, episodic_return)` of every episode.
    episodes: Vec<(u64, f32)>,
    /// `(wall milliseconds, episodic_return)` of every episode (empty without a `wall_s` column).
    wall: Vec<(u64, f32)>,
}

/// Every run of the train run folders, and the lines' labels.
struct TrainRuns {
    labels: Vec<String>,
    runs: Vec<TrainRun>,
}

/// Read every episode log of `dirs`, labelled by `labels` (one per folder) or the folders' names.
fn read_train_runs(dirs: &[PathBuf], labels: Option<&[String]>) -> Result<TrainRuns> {
    let folder_labels = match labels {
        Some(labels) => {
            if labels.len() != dirs.len() {
                bail!(
                    "--labels gives {} for {}: one label per RUN_DIR",
                    crate::inputs::count(labels.len(), "label"),
                    crate::inputs::count(dirs.len(), "folder")
                );
            }
            if let Some(k) = labels.iter().position(|l| l.trim().is_empty()) {
                bail!("--labels: label {} (for {}) is empty", k + 1, dirs[k].display());
            }
            labels.iter().map(|l| l.trim().to_string()).collect()
        }
        None => default_labels(dirs),
    };
    let lines = distinct(folder_labels.iter().cloned());
    if lines.len() > MAX_LINES {
        bail!(
            "{} lines are more than the {MAX_LINES} colours a picture tells apart; give --labels, with the same \
             label for runs to draw as one line",
            lines.len()
        );
    }
    let mut runs = Vec::new();
    for (dir, label) in dirs.iter().zip(&folder_labels) {
        let line = lines.iter().position(|l| l == label).expect("every label is a line");
        let summary = read_summary(dir)?;
        let mut logs = episode_logs(dir)?;
        // The order the runs were given in (`--env`), as summary.json lists them; others after.
        let order = |name: &str| summary.iter().position(|s| s.arena == name).unwrap_or(usize::MAX);
        logs.sort_by_key(|(name, _)| order(name));
        let names: Vec<String> = logs.iter().map(|(name, _)| name.clone()).collect();
        for (name, path) in logs {
            let rows: Vec<(u64, EpisodeRow)> = read_csv(&path, &["global_step", "episodic_return"])?;
            let mut episodes = Vec::with_capacity(rows.len());
            let mut wall = Vec::with_capacity(rows.len());
            let (mut last_step, mut last_wall) = (0, 0.0);
            for (line_number, row) in &rows {
                if !row.episodic_return.is_finite() {
                    bail!(
                        "{}, line {line_number}: episodic_return {} is not a number",
                        path.display(),
                        row.episodic_return
                    );
                }
                if row.global_step < last_step {
                    bail!(
                        "{}, line {line_number}: global_step {} comes before the previous episode's {last_step}",
                        path.display(),
                        row.global_step
                    );
                }
                last_step = row.global_step;
                episodes.push((row.global_step, row.episodic_return));
                if let Some(seconds) = row.wall_s {
                    if !seconds.is_finite() || seconds < last_wall {
                        bail!(
                            "{}, line {line_number}: wall_s {seconds} is not a time after the previous episode's",
                            path.display()
                        );
                    }
                    last_wall = seconds;
                    wall.push(((seconds * 1000.0).round() as u64, row.episodic_return));
                }
            }
            if wall.len() != episodes.len() {
                wall.clear();
            }
            let entry = summary.iter().find(|s| s.arena == name);
            let arena = arena_of(&name, &names);
            runs.push(TrainRun {
                line,
                requirement: entry.map_or_else(|| requirement_of(&arena), |e| e.requirement),
                budget: entry.map_or(last_step, |e| e.env_steps.max(last_step)),
                arena,
                path,
                episodes,
                wall,
            });
        }
    }
    Ok(TrainRuns { labels: lines, runs })
}

/// The folders' names; where two are the same (`a/run`, `b/run`), the paths as given.
fn default_labels(dirs: &[PathBuf]) -> Vec<String> {
    let name = |dir: &PathBuf| {
        let named = dir.file_name().map(|n| n.to_string_lossy().into_owned());
        named
            .or_else(|| std::fs::canonicalize(dir).ok()?.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| dir.display().to_string())
    };
    let names: Vec<String> = dirs.iter().map(name).collect();
    names
        .iter()
        .zip(dirs)
        .map(
            |(n, dir)| {
                if names.iter().filter(|m| *m == n).count() > 1 { dir.display().to_string() } else { n.clone() }
            },
        )
        .collect()
}

/// The arena of run `name` among a folder's runs `names`: `lfrl train --env env1,env1` names the
/// repeat `env1-1`, drawn with `env1`.
fn arena_of(name: &str, names: &[String]) -> String {
    if let Some((base, repeat)) = name.rsplit_once('-')
        && !repeat.is_empty()
        && repeat.bytes().all(|b| b.is_ascii_digit())
        && names.iter().any(|n| n == base)
    {
        return base.to_string();
    }
    name.to_string()
}

/// A train run folder's `summary.json` (empty when there is none: a run that was stopped).
fn read_summary(dir: &Path) -> Result<Vec<SummaryEntry>> {
    let path = dir.join("summary.json");
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = lfrl_sim::read_capped_to_string(&path, MAX_JSON_BYTES, "a summary file")
        .with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| anyhow!("{}: not a train run's summary: {e}", path.display()))
}

/// Draw the train runs: a panel per arena, a line per label. Returns the bytes and warnings.
fn train_picture(train: &TrainRuns, args: &Args, window: usize, format: Format) -> Result<(Vec<u8>, Vec<String>)> {
    let mut warnings = Vec::new();
    let time = args.x == XChoice::Time;
    for run in &train.runs {
        if run.episodes.is_empty() {
            warnings.push(format!("{} has no finished episode: nothing is drawn for it", run.path.display()));
        } else if time && run.wall.is_empty() {
            bail!("{} has no wall_s column: draw it with --x env-steps", run.path.display());
        }
    }
    if train.runs.iter().all(|r| r.episodes.is_empty()) {
        bail!("no run has a finished episode to draw (every episodes-*.csv has no rows)");
    }
    fn points(run: &TrainRun, time: bool) -> &[(u64, f32)] {
        if time { &run.wall } else { &run.episodes }
    }
    let arenas = distinct(train.runs.iter().map(|r| r.arena.clone()));
    let panels: Vec<Panel> = arenas
        .iter()
        .map(|arena| {
            let runs: Vec<&TrainRun> = train.runs.iter().filter(|r| &r.arena == arena).collect();
            let budget = if time {
                runs.iter().filter_map(|r| r.wall.last().map(|p| p.0)).max().unwrap_or(0)
            } else {
                runs.iter().map(|r| r.budget).max().unwrap_or(0)
            };
            Panel { arena: arena.clone(), requirement: runs.iter().find_map(|r| r.requirement), budget, metric: None }
        })
        .collect();
    let runs: Vec<Run> = train
        .runs
        .iter()
        .map(|r| Run {
            approach: r.line,
            panel: arenas.iter().position(|a| *a == r.arena).expect("every run's arena is a panel"),
            episodes: points(r, time),
        })
        .collect();
    // A line of several runs in a panel is their mean, with a band.
    let mut per_line: HashMap<(usize, usize), usize> = HashMap::new();
    for run in runs.iter().filter(|r| !r.episodes.is_empty()) {
        *per_line.entry((run.approach, run.panel)).or_default() += 1;
    }
    let banded = per_line.values().any(|&n| n > 1);
    let axis = if time { "wall time" } else { "environment steps" };
    let note = format!(
        "lines: rolling mean of {window} episodes' returns, each to its run's last episode{}",
        if banded { "; a label's runs: their mean, band ± one standard deviation over them" } else { "" }
    );
    let n_panels = panels.len();
    let picture = CurvesPicture {
        title: args.title.clone().unwrap_or_else(|| format!("Learning curves: episode return against {axis}")),
        approaches: train
            .labels
            .iter()
            .enumerate()
            .map(|(i, label)| {
                let drawn = train.runs.iter().any(|r| r.line == i && !r.episodes.is_empty());
                let label = if drawn { label.clone() } else { format!("{label} (no finished episode)") };
                Approach { label, colour: PALETTE[i % PALETTE.len()] }
            })
            .collect(),
        panels,
        runs,
        window,
        x_axis: if time { XAxis::WallMillis } else { XAxis::EnvSteps },
        note,
        style: Style::Runs,
        // Side by side; four as two rows of two, more in rows of three.
        max_columns: if n_panels == 4 { 2 } else { 3 },
    };
    Ok((plot::render(&picture, format)?, warnings))
}

// Experiment folders.

/// One run of an experiment's curves file.
struct CurveRun {
    approach: RunApproach,
    arena: String,
    /// Line of its first episode in the file.
    line: u64,
    episodes: Vec<(u64, f32)>,
}

/// An experiment's curves file, as runs in the order they come.
struct ExperimentCurves {
    path: PathBuf,
    runs: Vec<CurveRun>,
}

impl ExperimentCurves {
    fn read(dir: &Path, file: &str) -> Result<ExperimentCurves> {
        let path = dir.join(file);
        let rows: Vec<(u64, CurveRow)> = read_csv(&path, CurveRow::HEADER)?;
        let mut runs: Vec<CurveRun> = Vec::new();
        let mut index: HashMap<(RunApproach, String, u64, usize), usize> = HashMap::new();
        for (line, row) in rows {
            let episodic_return = row.episodic_return.0 as f32;
            if !episodic_return.is_finite() {
                bail!("{}, line {line}: episodic_return {} is not a number", path.display(), row.episodic_return.0);
            }
            let key = (row.approach, row.arena.clone(), row.seed, row.robot);
            let k = *index.entry(key).or_insert_with(|| {
                runs.push(CurveRun { approach: row.approach, arena: row.arena.clone(), line, episodes: Vec::new() });
                runs.len() - 1
            });
            runs[k].episodes.push((row.global_step, episodic_return));
        }
        Ok(ExperimentCurves { path, runs })
    }
}

/// A lifelong curves run's approach: `generic` or `lfrl`.
fn lifelong_line(path: &Path, run: &CurveRun) -> Result<RunApproach> {
    match run.approach {
        RunApproach::Generic | RunApproach::Lfrl => Ok(run.approach),
        other => bail!("{}, line {}: approach `{other}` is neither generic nor lfrl", path.display(), run.line),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_repeat_is_drawn_in_its_arena_s_panel() {
        let names: Vec<String> = ["env1", "env1-1", "env1-2", "my-arena-3", "env2"].map(String::from).to_vec();
        assert_eq!(arena_of("env1-1", &names), "env1");
        assert_eq!(arena_of("env1-2", &names), "env1");
        assert_eq!(arena_of("env1", &names), "env1");
        // No `my-arena` among the runs: its own name.
        assert_eq!(arena_of("my-arena-3", &names), "my-arena-3");
    }

    #[test]
    fn an_experiment_title_says_what_its_manifest_left_out() {
        let mut title = "Fig. 6".to_string();
        label(&mut title, None, None);
        assert_eq!(title, "Fig. 6", "a whole experiment: no label");
        let partial = Partial::new("stopped by a signal after 1 of 3 rounds".into());
        label(&mut title, Some(&partial), None);
        assert_eq!(title, "Fig. 6 (partial: stopped by a signal after 1 of 3 rounds)");
        label(&mut title, Some(&partial), Some("Mine"));
        assert_eq!(title, "Mine", "--title replaces the whole title");
    }

    #[test]
    fn an_experiment_folder_without_a_manifest_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("transfer.csv"), "approach,arena\n").unwrap();
        let err = kind_of(dir.path()).unwrap_err().to_string();
        assert!(
            err.ends_with(
                "has transfer.csv but no manifest.json: an experiment folder written before lfrl \
                               recorded its experiments; run the experiment again to draw it"
            ),
            "{err}"
        );
    }

    #[test]
    fn same_folder_names_are_told_apart_by_their_paths() {
        let dirs: Vec<PathBuf> = ["a/run", "b/run", "c/other/"].map(PathBuf::from).to_vec();
        assert_eq!(default_labels(&dirs), ["a/run", "b/run", "other"]);
    }
}
