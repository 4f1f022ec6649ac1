//! The CLI's training observer: a progress bar, a per-episode CSV and the metrics CSV (with
//! `--tensorboard`, its event file).

use std::collections::VecDeque;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use lfrl_rl::{EpisodeReport, MetricsReport, TrainObserver, TrainState};
use serde::Serialize;

use lfrl_sim::{Env, N_ACTIONS, Step};

use crate::checkpoints::CheckpointWriter;
use crate::csv_rows::{Decimals, writer_with_header};
use crate::live::LiveView;
use crate::mcap_log::{Decision, McapLog};
use crate::metrics_log::MetricsLog;

/// Columns of `episodes-*.csv`.
const CSV_HEADER: [&str; 11] = [
    "arena",
    "seed",
    "episode",
    "global_step",
    "episodic_return",
    "length",
    "goals",
    "terminated",
    "truncated",
    "epsilon",
    "wall_s",
];

/// A row of `episodes-*.csv`, with the columns of [`CSV_HEADER`].
#[derive(Serialize)]
struct EpisodeRow<'a> {
    arena: &'a str,
    seed: u64,
    episode: u64,
    global_step: u64,
    episodic_return: Decimals<2>,
    length: u32,
    goals: u32,
    terminated: bool,
    truncated: bool,
    epsilon: Decimals<4>,
    wall_s: Decimals<3>,
}

/// Draws one progress bar, writes one CSV row per episode and, with a [`MetricsLog`], one per
/// metrics report.
pub struct CliObserver {
    bar: ProgressBar,
    csv: csv::Writer<Box<dyn std::io::Write + Send>>,
    /// The CSV's path, for errors.
    csv_path: PathBuf,
    arena: String,
    seed: u64,
    recent: VecDeque<f32>,
    episodes: u64,
    epsilon: f32,
    started: Instant,
    csv_error: Option<String>,
    /// Whether the run's one divergence warning was printed.
    warned: bool,
    /// The run's `metrics.csv`.
    metrics: Option<MetricsLog>,
    /// `--mcap`: the run's recording.
    mcap: Option<TrainRecorder>,
    /// `--live`: the run's live view.
    live: Option<LiveView>,
    /// Without a terminal: when the last plain progress line was printed.
    plain: Option<Instant>,
    /// Checkpoints (`--checkpoint-every`, and the state at a stop).
    checkpoints: Option<CheckpointWriter>,
    /// Wall seconds of the run before it was resumed (0 for a new run).
    before_s: f64,
    /// The step it was resumed at (0 for a new run).
    start_step: u64,
}

/// How often `train` and `fuse` print a plain progress line when stderr is not a terminal.
pub const PLAIN_INTERVAL: std::time::Duration = std::time::Duration::from_secs(5);

/// Plain progress lines instead of a bar: stderr is not a terminal (a file, a pipe, a CI log)
/// and progress was not turned off.
pub fn plain_progress(quiet: bool) -> bool {
    use std::io::IsTerminal;
    !quiet && !std::io::stderr().is_terminal()
}

/// `12s`, `3m 05s`.
pub fn short_duration(d: std::time::Duration) -> String {
    let s = d.as_secs();
    if s >= 60 { format!("{}m {:02}s", s / 60, s % 60) } else { format!("{s}s") }
}

/// What a finished [`CliObserver`] hands back: the run's recordings, still open for the final
/// evaluation.
pub struct Recordings {
    /// `--mcap`.
    pub mcap: Option<TrainRecorder>,
    /// `--live`.
    pub live: Option<LiveView>,
    /// The run's checkpoints.
    pub checkpoints: Option<CheckpointWriter>,
}

/// A training run's MCAP file: every `every`th episode step by step, every episode's and every
/// metrics report's numbers.
pub struct TrainRecorder {
    log: McapLog,
    every: u64,
    /// The current episode is recorded step by step.
    recording: bool,
    /// The first write error.
    error: Option<anyhow::Error>,
}

impl TrainRecorder {
    /// Records every `every`th episode (the first, then every `every`th after it; `every` >= 1).
    pub fn new(log: McapLog, every: u64) -> TrainRecorder {
        TrainRecorder { log, every: every.max(1), recording: false, error: None }
    }

    /// The recording's file.
    pub fn log(&mut self) -> &mut McapLog {
        &mut self.log
    }

    /// Writes the file (unless a write failed) and returns its path and size in bytes.
    pub fn finish(self) -> Result<(PathBuf, u64)> {
        if let Some(error) = self.error {
            return Err(error);
        }
        let path = self.log.path().to_path_buf();
        let size = self.log.finish()?;
        Ok((path, size))
    }

    /// Keeps the first error of `result`.
    pub fn keep(&mut self, result: Result<()>) {
        if let Err(error) = result
            && self.error.is_none()
        {
            self.error = Some(error);
        }
    }
}

impl CliObserver {
    /// An observer that writes its CSV to `csv_path`.
    pub fn new(bar: ProgressBar, csv_path: &Path, arena: &str, seed: u64) -> Result<CliObserver> {
        // A FIFO or device there is refused (opening a FIFO would wait for a reader); a symlink
        // is written through.
        let target = crate::output::check_target("episode log", csv_path)?;
        let file = File::create(&target).with_context(|| format!("cannot create {}", csv_path.display()))?;
        CliObserver::with_writer(bar, Box::new(file), csv_path, arena, seed)
    }

    /// An observer that writes its CSV to `sink`; `csv_path` names it in errors.
    pub fn with_writer(
        bar: ProgressBar,
        sink: Box<dyn std::io::Write + Send>,
        csv_path: &Path,
        arena: &str,
        seed: u64,
    ) -> Result<CliObserver> {
        let csv = writer_with_header(sink, &CSV_HEADER)
            .with_context(|| format!("cannot write episode log {}", csv_path.display()))?;
        Ok(CliObserver::of_csv(bar, csv, csv_path, arena, seed))
    }

    /// An observer of a new run writing episode rows to `csv`.
    fn of_csv(
        bar: ProgressBar,
        csv: csv::Writer<Box<dyn std::io::Write + Send>>,
        csv_path: &Path,
        arena: &str,
        seed: u64,
    ) -> CliObserver {
        CliObserver {
            bar,
            csv,
            csv_path: csv_path.to_path_buf(),
            arena: arena.to_string(),
            seed,
            recent: VecDeque::with_capacity(21),
            episodes: 0,
            epsilon: 1.0,
            started: Instant::now(),
            csv_error: None,
            warned: false,
            metrics: None,
            mcap: None,
            live: None,
            plain: None,
            checkpoints: None,
            before_s: 0.0,
            start_step: 0,
        }
    }

    /// An observer that continues a resumed run's CSV at `csv_path`: its header and the rows
    /// of the episodes before the state was saved are kept (a run killed after its last
    /// checkpoint wrote rows the resumed run writes again), then rows are appended.
    pub fn resumed(
        bar: ProgressBar,
        csv_path: &Path,
        arena: &str,
        seed: u64,
        state: &TrainState,
    ) -> Result<CliObserver> {
        let kept = kept_rows(csv_path, state.episodes())?;
        crate::output::write_atomic(csv_path, kept.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(csv_path)
            .with_context(|| format!("cannot open episode log {}", csv_path.display()))?;
        let csv =
            csv::WriterBuilder::new().has_headers(false).from_writer(Box::new(file) as Box<dyn std::io::Write + Send>);
        let returns = state.returns();
        bar.set_position(state.steps_done());
        Ok(CliObserver {
            recent: returns[returns.len().saturating_sub(20)..].iter().copied().collect(),
            episodes: state.episodes(),
            before_s: state.wall_s(),
            start_step: state.steps_done(),
            ..CliObserver::of_csv(bar, csv, csv_path, arena, seed)
        })
    }

    /// Also write checkpoints with `writer`.
    pub fn with_checkpoints(mut self, writer: CheckpointWriter) -> CliObserver {
        self.checkpoints = Some(writer);
        self
    }

    /// Wall seconds since the run started, across a resume.
    fn wall_s(&self) -> f64 {
        self.before_s + self.started.elapsed().as_secs_f64()
    }

    /// Print `line` above the bar, or on stderr without one.
    fn println(&self, line: String) {
        if self.plain.is_some() || self.bar.is_hidden() { eprintln!("{line}") } else { self.bar.println(line) }
    }

    /// Print a plain progress line every [`PLAIN_INTERVAL`] (stderr is not a terminal).
    pub fn with_plain_progress(mut self) -> CliObserver {
        self.plain = Some(Instant::now());
        self
    }

    /// `env2 12% (30,000 of 250,000 env steps), 8s elapsed, ETA 58s: <the bar's message>`.
    fn plain_line(&self) -> String {
        let (done, total) = (self.bar.position(), self.bar.length().unwrap_or(0).max(1));
        format!(
            "{} {}% ({} of {} env steps), {} elapsed, ETA {}: {}",
            self.arena,
            (100 * done / total).min(100),
            indicatif::HumanCount(done),
            indicatif::HumanCount(total),
            short_duration(self.started.elapsed()),
            short_duration(self.bar.eta()),
            self.bar.message().split_whitespace().collect::<Vec<_>>().join(" "),
        )
    }

    /// Also show the run in `view`.
    pub fn with_live(mut self, view: LiveView) -> CliObserver {
        self.live = Some(view);
        self
    }

    /// Also write every metrics report to `log`.
    pub fn with_metrics(mut self, log: MetricsLog) -> CliObserver {
        self.metrics = Some(log);
        self
    }

    /// Also record the run in `recorder`'s MCAP file.
    pub fn with_mcap(mut self, recorder: TrainRecorder) -> CliObserver {
        self.mcap = Some(recorder);
        self
    }

    /// Flush the CSVs and hand back the recordings, with the first write error of each log.
    pub fn finish(mut self) -> (Vec<anyhow::Error>, Recordings) {
        self.bar.finish();
        let recordings =
            Recordings { mcap: self.mcap.take(), live: self.live.take(), checkpoints: self.checkpoints.take() };
        let path = self.csv_path.display();
        let mut errors = Vec::new();
        match (self.csv.flush(), &self.csv_error) {
            (Err(e), _) => errors.push(anyhow::Error::new(e).context(format!("cannot write episode log {path}"))),
            (Ok(()), Some(e)) => errors.push(anyhow::anyhow!("cannot write episode log {path}: {e}")),
            (Ok(()), None) => {}
        }
        errors.extend(self.metrics.take().and_then(|log| log.finish().err()));
        (errors, recordings)
    }

    fn refresh(&mut self) {
        let mean = if self.recent.is_empty() {
            "-".to_string()
        } else {
            format!("{:.1}", self.recent.iter().sum::<f32>() / self.recent.len() as f32)
        };
        let sps =
            self.bar.position().saturating_sub(self.start_step) as f64 / self.started.elapsed().as_secs_f64().max(1e-9);
        self.bar.set_message(format!(
            "{sps:>6.0} steps/s  ep {:>5}  return(20) {mean:>8}  eps {:.3}",
            self.episodes, self.epsilon
        ));
        if let Some(last) = self.plain
            && last.elapsed() >= PLAIN_INTERVAL
        {
            eprintln!("{}", self.plain_line());
            self.plain = Some(Instant::now());
        }
    }
}

/// The header and the first `rows` rows of the CSV at `path` (all it has when fewer), as text;
/// a missing file gives the episode log's header alone.
fn kept_rows(path: &Path, rows: u64) -> Result<String> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(format!("{}\n", CSV_HEADER.join(","))),
        Err(error) => return Err(error).with_context(|| format!("cannot read episode log {}", path.display())),
    };
    let mut kept = String::new();
    for line in text.split_inclusive('\n').take(1 + rows as usize) {
        if line.ends_with('\n') {
            kept.push_str(line);
        }
    }
    Ok(kept)
}

/// Print one `warning: ..` line per run the first time its metrics look diverged
/// ([`MetricsReport::divergence`]): above the bar, or on stderr when the bar is hidden.
pub fn warn_once(warned: &mut bool, bar: &ProgressBar, run: &str, m: &MetricsReport) {
    if *warned {
        return;
    }
    if let Some(reason) = m.divergence() {
        *warned = true;
        let line = format!("warning: {run}: {reason}; training diverges (try a smaller learning rate)");
        if bar.is_hidden() { eprintln!("{line}") } else { bar.println(line) }
    }
}

pub fn bar_style() -> ProgressStyle {
    ProgressStyle::with_template("{prefix:>8} [{bar:28.cyan/blue}] {human_pos:>9}/{human_len} ETA {eta:>4}  {msg}")
        .expect("valid progress template")
        .progress_chars("=> ")
}

impl TrainObserver for CliObserver {
    fn on_start(&mut self) {
        // Runs queued behind others start later than their bars were made.
        self.started = Instant::now();
        self.bar.reset_elapsed();
        self.bar.reset_eta();
        if self.plain.is_some() {
            let total = indicatif::HumanCount(self.bar.length().unwrap_or(0));
            if self.start_step > 0 {
                let at = indicatif::HumanCount(self.start_step);
                eprintln!("{}: resuming at step {at} of {total} env steps (seed {})", self.arena, self.seed);
            } else {
                eprintln!("{}: training {total} env steps (seed {})", self.arena, self.seed);
            }
            self.plain = Some(Instant::now());
        }
    }

    fn on_episode_end(&mut self, r: &EpisodeReport) {
        self.episodes = r.episode + 1;
        self.epsilon = r.epsilon;
        if self.recent.len() == 20 {
            self.recent.pop_front();
        }
        self.recent.push_back(r.episodic_return);
        let row = EpisodeRow {
            arena: &self.arena,
            seed: self.seed,
            episode: r.episode,
            global_step: r.global_step,
            episodic_return: Decimals(f64::from(r.episodic_return)),
            length: r.length,
            goals: r.goals,
            terminated: r.terminated,
            truncated: r.truncated,
            epsilon: Decimals(f64::from(r.epsilon)),
            wall_s: Decimals(self.wall_s()),
        };
        // Each row goes out whole (one write), so a second Ctrl-C, which exits at once, leaves no
        // row cut in half.
        let written = self.csv.serialize(&row).and_then(|()| self.csv.flush().map_err(csv::Error::from));
        if let Err(e) = written
            && self.csv_error.is_none()
        {
            self.csv_error = Some(e.to_string());
        }
        if let Some(log) = &mut self.metrics {
            log.episode(r);
        }
        if self.mcap.is_some() || self.live.is_some() {
            let outcome = match (r.terminated, r.truncated) {
                (true, _) => ("collision", 1),
                (false, true) => ("truncated", 2),
                (false, false) => ("stopped", 0),
            };
            let value = serde_json::json!({
                "episode": r.episode, "return": r.episodic_return, "length": r.length, "goals": r.goals,
                "outcome": outcome.0, "outcome_code": outcome.1, "epsilon": r.epsilon, "env_steps": r.global_step,
            });
            if let Some(recorder) = &mut self.mcap {
                let result = recorder.log.episode_report(&value, r.global_step);
                recorder.keep(result);
            }
            if let Some(view) = &mut self.live {
                view.episode_report(&value, r.global_step);
            }
        }
        self.bar.set_position(r.global_step);
        if r.requirement_met {
            let line =
                format!("{}: score requirement met at step {} ({:.1} s)", self.arena, r.global_step, self.wall_s());
            match self.plain {
                Some(_) => eprintln!("{line}"),
                None => self.bar.println(line),
            }
        }
        self.refresh();
    }

    fn on_metrics(&mut self, m: &MetricsReport) {
        warn_once(&mut self.warned, &self.bar, &format!("{} (seed {})", self.arena, self.seed), m);
        self.epsilon = m.epsilon;
        if let Some(log) = &mut self.metrics {
            log.write(m);
        }
        if self.mcap.is_some() || self.live.is_some() {
            let value = serde_json::json!({
                "td_loss": m.td_loss, "q_values": m.q_values, "td_error_abs": m.td_error_abs,
                "grad_norm": m.grad_norm, "mean_abs_q": m.mean_abs_q, "sps": m.sps, "epsilon": m.epsilon,
                "mean_return": m.mean_return, "env_steps": m.global_step, "episodes": m.episodes,
            });
            if let Some(recorder) = &mut self.mcap {
                let result = recorder.log.train_metrics(&value);
                recorder.keep(result);
            }
            if let Some(view) = &mut self.live {
                view.train_metrics(&value);
            }
        }
        self.bar.set_position(m.global_step);
        self.refresh();
    }

    fn stop_requested(&mut self) -> bool {
        crate::interrupt::requested()
    }

    fn checkpoint_due(&mut self, steps_done: u64) -> bool {
        self.checkpoints.as_mut().is_some_and(|writer| writer.due(steps_done))
    }

    fn on_checkpoint(&mut self, checkpoint: &lfrl_rl::Checkpoint<'_>) {
        let Some(writer) = &mut self.checkpoints else { return };
        let periodic = !crate::interrupt::requested();
        match writer.save(checkpoint) {
            // A stop's state is named in the closing message.
            Ok(line) if periodic && self.plain.is_some() => self.println(line),
            Ok(_) => {}
            Err(warning) => self.println(warning),
        }
    }

    fn records_episode(&mut self, episode: u64) -> bool {
        let mut records = false;
        if let Some(recorder) = &mut self.mcap {
            recorder.recording = episode.is_multiple_of(recorder.every);
            if recorder.recording {
                recorder.log.number_next_episode(episode + 1);
            }
            records |= recorder.recording;
        }
        if let Some(view) = &mut self.live {
            records |= view.wants_episode(episode);
        }
        records
    }

    fn on_reset(&mut self, env: &Env) {
        if let Some(recorder) = &mut self.mcap
            && recorder.recording
        {
            let result = recorder.log.begin_episode(env, None);
            recorder.keep(result);
        }
        if let Some(view) = &mut self.live
            && view.showing()
        {
            view.begin(env);
        }
    }

    fn on_step(&mut self, env: &Env, action: usize, q_values: Option<&[f32; N_ACTIONS]>, epsilon: f32, step: &Step) {
        let decision = Decision { q_values: q_values.map(|q| &q[..]), epsilon, greedy: q_values.is_some() };
        if let Some(recorder) = &mut self.mcap
            && recorder.recording
        {
            let result = recorder.log.step(env, action, &decision, step);
            recorder.keep(result);
        }
        if let Some(view) = &mut self.live
            && view.showing()
        {
            view.step(env, action, &decision, step);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_names_the_row_s_fields() {
        let row = EpisodeRow {
            arena: "env1",
            seed: 1,
            episode: 0,
            global_step: 7,
            episodic_return: Decimals(-1.5),
            length: 7,
            goals: 0,
            terminated: true,
            truncated: false,
            epsilon: Decimals(1.0),
            wall_s: Decimals(0.01),
        };
        assert_eq!(crate::csv_rows::header_of(&row), CSV_HEADER.join(","));
    }
}
