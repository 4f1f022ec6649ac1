//! A training run's `metrics.csv`: a row per [`MetricsReport`] (every `metrics_interval` env
//! steps), its columns named as cleanrl names its scalars, each row flushed whole; with
//! `--tensorboard`, the same cells as TensorBoard scalars, and each episode's return and length.

use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use lfrl_rl::{EpisodeReport, MetricsReport};
use serde::Serialize;

use crate::csv_rows::writer_with_header;
use crate::tensorboard::EventFile;

/// The TensorBoard tags of each episode's return and length (cleanrl's).
pub const EPISODE_TAGS: [&str; 2] = ["charts/episodic_return", "charts/episodic_length"];

/// Columns of `metrics.csv` (`metrics-<run>.csv` for several runs).
pub const METRICS_HEADER: [&str; 10] = [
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

/// A row of `metrics.csv`, with the columns of [`METRICS_HEADER`]. `None` (no update since the
/// last row, no episode yet) is an empty cell, which pandas reads as NaN; numbers are the
/// shortest decimals that read back to the same `f32`.
#[derive(Serialize)]
struct MetricsRow {
    global_step: u64,
    #[serde(rename = "losses/td_loss")]
    td_loss: Option<f32>,
    #[serde(rename = "losses/q_values")]
    q_values: Option<f32>,
    #[serde(rename = "losses/td_error_abs")]
    td_error_abs: Option<f32>,
    #[serde(rename = "losses/grad_norm")]
    grad_norm: Option<f32>,
    #[serde(rename = "losses/target_abs_q")]
    target_abs_q: Option<f32>,
    #[serde(rename = "charts/epsilon")]
    epsilon: f32,
    /// Rounded to a whole number, as cleanrl logs it.
    #[serde(rename = "charts/SPS")]
    sps: u64,
    #[serde(rename = "charts/mean_return")]
    mean_return: Option<f32>,
    #[serde(rename = "charts/episodes")]
    episodes: u64,
}

impl MetricsRow {
    fn of(m: &MetricsReport) -> MetricsRow {
        let cell = |x: f32| (!x.is_nan()).then_some(x);
        MetricsRow {
            global_step: m.global_step,
            td_loss: cell(m.td_loss),
            q_values: cell(m.q_values),
            td_error_abs: cell(m.td_error_abs),
            grad_norm: cell(m.grad_norm),
            target_abs_q: cell(m.mean_abs_q),
            epsilon: m.epsilon,
            sps: m.sps.round() as u64,
            mean_return: cell(m.mean_return),
            episodes: m.episodes,
        }
    }
}

/// Writes `metrics.csv` as training goes: the header at once, then one row per report, flushed
/// (one write of whole lines), so the file can be read while the run trains and a run that is
/// stopped or killed leaves no half row.
pub struct MetricsLog {
    csv: csv::Writer<Box<dyn std::io::Write + Send>>,
    /// The file, for errors.
    path: PathBuf,
    /// The first write error.
    error: Option<String>,
    /// `--tensorboard`: the run's event file.
    events: Option<EventFile>,
}

impl MetricsLog {
    /// A log written to `path` (a FIFO or device there is refused; a symlink is written through).
    pub fn create(path: &Path) -> Result<MetricsLog> {
        let target = crate::output::check_target("metrics log", path)?;
        let file = File::create(&target).with_context(|| format!("cannot create {}", path.display()))?;
        MetricsLog::with_writer(Box::new(file), path)
    }

    /// The log of a resumed run at `path`, `steps_done` steps in: its header and the rows up to
    /// that step are kept (a run killed after its last checkpoint wrote rows the resumed run
    /// writes again), then rows are appended. A missing file, or one with other columns, starts
    /// over with the header.
    pub fn resumed(path: &Path, steps_done: u64) -> Result<MetricsLog> {
        let header = format!("{}\n", METRICS_HEADER.join(","));
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(error) => return Err(error).with_context(|| format!("cannot read metrics log {}", path.display())),
        };
        let mut kept = header.clone();
        if text.starts_with(&header) {
            let rows = text[header.len()..].split_inclusive('\n').filter(|line| line.ends_with('\n'));
            let step = |line: &str| line.split(',').next().and_then(|cell| cell.parse::<u64>().ok());
            kept.extend(rows.take_while(|line| step(line).is_some_and(|s| s <= steps_done)));
        }
        crate::output::write_atomic(path, kept.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open metrics log {}", path.display()))?;
        let sink: Box<dyn std::io::Write + Send> = Box::new(file);
        let csv = csv::WriterBuilder::new().has_headers(false).from_writer(sink);
        Ok(MetricsLog { csv, path: path.to_path_buf(), error: None, events: None })
    }

    /// A log written to `sink`; `path` names it in errors.
    pub fn with_writer(sink: Box<dyn std::io::Write + Send>, path: &Path) -> Result<MetricsLog> {
        let mut csv = writer_with_header(sink, &METRICS_HEADER)
            .with_context(|| format!("cannot write metrics log {}", path.display()))?;
        csv.flush().with_context(|| format!("cannot write metrics log {}", path.display()))?;
        Ok(MetricsLog { csv, path: path.to_path_buf(), error: None, events: None })
    }

    /// Also write every row's cells, and every episode's return and length, to `events`.
    pub fn with_events(mut self, events: EventFile) -> MetricsLog {
        self.events = Some(events);
        self
    }

    /// The event file, if any.
    pub fn events(&self) -> Option<&EventFile> {
        self.events.as_ref()
    }

    /// Append `m`'s row and flush it, and write its cells to the event file as scalars at its
    /// `global_step`; the first error is kept for [`MetricsLog::finish`].
    pub fn write(&mut self, m: &MetricsReport) {
        let row = MetricsRow::of(m);
        if let Some(events) = &mut self.events {
            events.scalars(m.global_step, &scalars(&row));
        }
        let written = self.csv.serialize(row).map_err(|e| e.to_string());
        let flushed = written.and_then(|()| self.csv.flush().map_err(|e| e.to_string()));
        if let Err(e) = flushed
            && self.error.is_none()
        {
            self.error = Some(e);
        }
    }

    /// Write an episode's return and length to the event file, at the step it ended.
    pub fn episode(&mut self, r: &EpisodeReport) {
        if let Some(events) = &mut self.events {
            let [episodic_return, episodic_length] = EPISODE_TAGS;
            events.scalars(r.global_step, &[(episodic_return, r.episodic_return), (episodic_length, r.length as f32)]);
        }
    }

    /// Flush the files, reporting the first write error, if any (the CSV's first).
    pub fn finish(mut self) -> Result<()> {
        let path = self.path.display();
        let events = self.events.take().map_or(Ok(()), EventFile::finish);
        match (self.csv.flush(), self.error) {
            (Err(e), _) => Err(anyhow::Error::new(e).context(format!("cannot write metrics log {path}"))),
            (Ok(()), Some(e)) => Err(anyhow::anyhow!("cannot write metrics log {path}: {e}")),
            (Ok(()), None) => events,
        }
    }
}

/// `row`'s cells as TensorBoard scalars: the very text `metrics.csv` gets, read back as `f32`
/// (so both say the same), under the column names; an empty cell is left out.
fn scalars(row: &MetricsRow) -> Vec<(&'static str, f32)> {
    let mut cells = csv::WriterBuilder::new().has_headers(false).from_writer(Vec::new());
    let line = match cells
        .serialize(row)
        .map_err(|e| e.to_string())
        .and_then(|()| cells.into_inner().map_err(|e| e.to_string()))
    {
        Ok(bytes) => String::from_utf8(bytes).expect("csv writes UTF-8"),
        Err(_) => return Vec::new(),
    };
    let cells = line.trim_end().split(',');
    METRICS_HEADER.iter().zip(cells).skip(1).filter_map(|(&tag, cell)| Some((tag, cell.parse::<f32>().ok()?))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(td_loss: f32, mean_return: f32) -> MetricsReport {
        MetricsReport {
            global_step: 5000,
            td_loss,
            q_values: 0.25,
            td_error_abs: 0.125,
            grad_norm: 1.5,
            sps: 20_123.6,
            epsilon: 0.02,
            mean_return,
            episodes: 12,
            mean_abs_q: 0.3,
        }
    }

    #[test]
    fn a_resumed_log_keeps_the_rows_up_to_its_state_and_appends() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        let mut log = MetricsLog::create(&path).unwrap();
        for step in [1000, 2000, 3000] {
            log.write(&MetricsReport { global_step: step, ..report(0.5, 1.0) });
        }
        log.finish().unwrap();
        // Killed mid-row after its checkpoint at 2500.
        let mut text = std::fs::read_to_string(&path).unwrap();
        text.push_str("4000,0.1");
        std::fs::write(&path, &text).unwrap();
        let mut log = MetricsLog::resumed(&path, 2500).unwrap();
        log.write(&MetricsReport { global_step: 3000, ..report(0.25, 1.0) });
        log.finish().unwrap();
        let steps: Vec<String> = std::fs::read_to_string(&path)
            .unwrap()
            .lines()
            .map(|l| l.split(',').take(2).collect::<Vec<_>>().join(","))
            .collect();
        assert_eq!(steps, ["global_step,losses/td_loss", "1000,0.5", "2000,0.5", "3000,0.25"]);
        // No file yet: the header, then the rows.
        let fresh = dir.path().join("metrics-env2.csv");
        MetricsLog::resumed(&fresh, 2500).unwrap().finish().unwrap();
        assert_eq!(std::fs::read_to_string(&fresh).unwrap(), format!("{}\n", METRICS_HEADER.join(",")));
    }

    #[test]
    fn the_scalars_are_the_csv_s_cells() {
        let row = MetricsRow::of(&MetricsReport { grad_norm: f32::INFINITY, ..report(f32::NAN, -12.5) });
        let scalars = scalars(&row);
        let tags: Vec<&str> = scalars.iter().map(|s| s.0).collect();
        // No td_loss (an empty cell); SPS as the CSV rounds it.
        assert_eq!(
            tags,
            [
                "losses/q_values",
                "losses/td_error_abs",
                "losses/grad_norm",
                "losses/target_abs_q",
                "charts/epsilon",
                "charts/SPS",
                "charts/mean_return",
                "charts/episodes"
            ]
        );
        let values: Vec<f32> = scalars.iter().map(|s| s.1).collect();
        assert_eq!(values, [0.25, 0.125, f32::INFINITY, 0.3, 0.02, 20124.0, -12.5, 12.0]);
    }

    #[test]
    fn the_header_names_the_row_s_fields() {
        let row = MetricsRow::of(&report(0.5, 1.0));
        assert_eq!(crate::csv_rows::header_of(&row), METRICS_HEADER.join(","));
    }

    /// A shared in-memory sink, to read what the log wrote.
    #[derive(Clone, Default)]
    struct Shared(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

    impl std::io::Write for Shared {
        fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(bytes);
            Ok(bytes.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn rows_are_flushed_whole_and_nan_is_an_empty_cell() {
        let sink = Shared::default();
        let mut log = MetricsLog::with_writer(Box::new(sink.clone()), Path::new("metrics.csv")).unwrap();
        let text = || String::from_utf8(sink.0.lock().unwrap().clone()).unwrap();
        assert_eq!(text(), format!("{}\n", METRICS_HEADER.join(",")), "the header is there at once");
        log.write(&report(f32::NAN, f32::NAN));
        log.write(&report(1e-7, -12.5));
        log.write(&MetricsReport { grad_norm: f32::INFINITY, ..report(3.0, 1.0) });
        let lines: Vec<String> = text().lines().skip(1).map(str::to_string).collect();
        assert_eq!(
            lines,
            [
                "5000,,0.25,0.125,1.5,0.3,0.02,20124,,12",
                "5000,1e-7,0.25,0.125,1.5,0.3,0.02,20124,-12.5,12",
                "5000,3.0,0.25,0.125,inf,0.3,0.02,20124,1.0,12",
            ],
            "written before finish"
        );
        log.finish().unwrap();
    }
}
