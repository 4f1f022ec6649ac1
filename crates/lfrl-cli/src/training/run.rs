//! [`Job::run`]: make the run folder, train with one observer per run, save the models, upload
//! them, evaluate, and write `summary.json`.

use std::path::Path;

use anyhow::{Context, Result, bail};
use indicatif::{MultiProgress, ProgressBar};
use lfrl_rl::{Start, TrainOutcome, TrainRequest, train_parallel};

use super::summary::{McapRecord, RunSummary, merged_summary, print_summaries};
use super::{EventsAt, Job, JobRun};
use crate::checkpoints::CheckpointWriter;
use crate::live::LiveView;
use crate::mcap_log::{McapLog, RunInfo};
use crate::metrics_log::MetricsLog;
use crate::observer::{CliObserver, Recordings, TrainRecorder, bar_style};
use crate::store_input::UploadRecord;
use crate::tensorboard::EventFile;

impl Job {
    /// Make the run folder, train, save, evaluate and print the summary.
    pub fn run(mut self) -> Result<()> {
        // The live view first: a port in use stops the job before the run folder is made.
        let live = self.start_live()?;
        crate::interrupt::install("stopping training at the end of the current step")?;
        let run_dir = &self.run_dir;
        std::fs::create_dir_all(run_dir).with_context(|| format!("cannot create run folder {}", run_dir.display()))?;
        let _lock = crate::run_dir::lock(run_dir)?;
        if let Some(dir) = &self.out_dir {
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create --out folder {}", dir.display()))?;
        }
        if !self.resumed {
            crate::output::write_atomic(
                &run_dir.join("config.toml"),
                toml::to_string_pretty(&self.config)?.as_bytes(),
            )?;
        }
        let mut observers = self.observers(live)?;
        let resumed_at: Vec<Option<u64>> =
            self.runs.iter().map(|run| run.state.as_ref().map(lfrl_rl::TrainState::steps_done)).collect();
        let mut results = if self.resumed {
            let states =
                self.runs.iter_mut().map(|run| run.state.take().expect("a resumed run has its state")).collect();
            lfrl_rl::resume_parallel(states, &mut observers, self.threads)?
        } else {
            let requests: Vec<TrainRequest> = self.runs.iter().map(|run| run.request.clone()).collect();
            train_parallel(&requests, &mut observers, self.threads)?
        };
        let interrupted = crate::interrupt::requested();
        // Marked in the model: a model cut short says where.
        for outcome in results.iter_mut().flatten().filter(|outcome| outcome.stopped) {
            outcome.model.meta.stopped_at_step = Some(outcome.env_steps);
        }
        if let Some(robot) = &self.robot {
            for (outcome, run) in results.iter_mut().zip(&self.runs) {
                if let Ok(outcome) = outcome {
                    crate::store_input::set_robot(&mut outcome.model, robot, &run.name)?;
                }
            }
        }
        let (saved, mut failures) = save_then_log(&self.runs, results, observers);
        let uploads = self.upload(&saved, &mut failures);
        let mut summaries = Vec::new();
        for ((run, outcome, recordings), upload) in saved.into_iter().zip(uploads) {
            let index = self.runs.iter().position(|r| r.name == run.name).expect("a run of the job");
            let summary = self.finish_run(run, &outcome, recordings, &mut failures)?;
            summaries.push(RunSummary { upload, resumed_at_step: resumed_at[index], ..summary });
        }
        // A signal during the final evaluation stops it too (the model is saved by then).
        self.report(&summaries, interrupted || crate::interrupt::requested(), &failures)
    }

    /// The live view of the first run (`--live`), serving.
    fn start_live(&self) -> Result<Option<LiveView>> {
        let (Some(plan), Some(run)) = (self.live, self.runs.first()) else {
            return Ok(None);
        };
        let info = run_info(run)?;
        let view = LiveView::start(plan.addr, &info, plan.speed)?;
        let shown =
            if self.runs.len() > 1 { format!(" (run {} of {})", run.name, self.runs.len()) } else { String::new() };
        eprintln!("live view{shown}: open {} in Foxglove (Open connection > Foxglove WebSocket)", view.url());
        if !plan.addr.ip().is_loopback() {
            eprintln!("warning: --live {}: the live view can be reached from other machines", plan.addr);
        }
        Ok(Some(view))
    }

    /// One observer per run: its progress bar, episode log, metrics log, checkpoints, MCAP
    /// recording and (the first run's) live view.
    fn observers(&self, mut live: Option<LiveView>) -> Result<Vec<CliObserver>> {
        let run_dir = &self.run_dir;
        let multi = MultiProgress::new();
        if self.quiet {
            multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        let mut observers = Vec::new();
        for run in &self.runs {
            let bar = multi.add(ProgressBar::new(run.request.dqn.total_timesteps));
            bar.set_style(bar_style());
            bar.set_prefix(run.name.clone());
            let csv = run_dir.join(format!("episodes-{}.csv", run.name));
            let mut observer = match &run.state {
                Some(state) => CliObserver::resumed(bar, &csv, &run.name, run.request.seed, state)?,
                None => CliObserver::new(bar, &csv, &run.name, run.request.seed)?,
            };
            let mut metrics = match &run.state {
                Some(state) => MetricsLog::resumed(&run.metrics, state.steps_done())?,
                None => MetricsLog::create(&run.metrics)?,
            };
            metrics = match (&run.events, &run.state) {
                (Some(EventsAt::File(file)), Some(state)) => {
                    metrics.with_events(EventFile::resumed(file, state.steps_done())?)
                }
                (Some(EventsAt::Folder(folder)), _) => metrics.with_events(EventFile::create(folder)?),
                _ => metrics,
            };
            let events = metrics.events().map(|file| file.path().to_path_buf());
            observer = observer.with_metrics(metrics);
            // The candle backend cannot save its optimizer state (`--checkpoint-every` refuses it).
            if run.request.dqn.backend == lfrl_rl::Backend::Fast {
                let entries = self.state_entries(run, events.as_deref());
                observer = observer.with_checkpoints(CheckpointWriter::new(
                    run_dir,
                    &run.name,
                    self.checkpoint_every,
                    entries,
                ));
            }
            if crate::observer::plain_progress(self.quiet) {
                observer = observer.with_plain_progress();
            }
            if let Some(path) = &run.mcap {
                let info = run_info(run)?;
                observer = observer.with_mcap(TrainRecorder::new(McapLog::new(path, &info)?, self.mcap_every));
            }
            if let Some(view) = live.take() {
                observer = observer.with_live(view);
            }
            observers.push(observer);
        }
        Ok(observers)
    }

    /// Upload the saved models to `--upload`'s store, if any; a failed upload is a failure of
    /// its run, not of the others.
    fn upload(
        &self,
        saved: &[(&JobRun, TrainOutcome, Recordings)],
        failures: &mut Vec<anyhow::Error>,
    ) -> Vec<Option<UploadRecord>> {
        let mut uploads = Vec::new();
        for (run, outcome, _) in saved {
            let key = self.key.as_ref().map(|(_, key)| key);
            let upload =
                self.upload.as_ref().and_then(|store| match store.upload_private_model_signed(&outcome.model, key) {
                    Ok(done) => Some(UploadRecord::new(&run.out, &outcome.model, done)),
                    Err(error) => {
                        failures
                            .push(anyhow::anyhow!("{} is saved, but its upload failed: {error}", run.out.display()));
                        None
                    }
                });
            uploads.push(upload);
        }
        uploads
    }

    /// A saved run's summary, with its evaluation; its checkpoints, training state, MCAP
    /// recording and live view finished.
    fn finish_run(
        &self,
        run: &JobRun,
        outcome: &TrainOutcome,
        mut recordings: Recordings,
        failures: &mut Vec<anyhow::Error>,
    ) -> Result<RunSummary> {
        let mut summary = self.summary(run, outcome, &mut recordings, outcome.stopped)?;
        if outcome.stopped {
            summary.stopped_at_step = Some(outcome.env_steps);
        }
        if let Some(writer) = recordings.checkpoints.take() {
            let (record, error) = writer.finish();
            summary.checkpoints = record;
            failures.extend(error);
        }
        if !outcome.stopped {
            // Finished: its state is of no more use (the checkpoints' models stay).
            let state = crate::checkpoints::state_path(&self.run_dir, &run.name);
            if let Err(error) = std::fs::remove_file(&state)
                && error.kind() != std::io::ErrorKind::NotFound
            {
                failures.push(anyhow::Error::new(error).context(format!("cannot remove {}", state.display())));
            }
        }
        if let Some(recorder) = recordings.mcap {
            match recorder.finish() {
                Ok((path, bytes)) => summary.mcap = Some(McapRecord { path: path.display().to_string(), bytes }),
                Err(error) => failures.push(error.context(format!("the MCAP recording of {} failed", run.name))),
            }
        }
        if let Some(view) = recordings.live {
            summary.live = Some(view.url().to_string());
            view.finish();
        }
        Ok(summary)
    }

    /// Write `summary.json`, print the summaries, and end as the runs did: interrupted (naming
    /// what was kept), failed, or done.
    fn report(&self, summaries: &[RunSummary], interrupted: bool, failures: &[anyhow::Error]) -> Result<()> {
        let run_dir = &self.run_dir;
        let written = if self.resumed { merged_summary(run_dir, summaries)? } else { serde_json::to_value(summaries)? };
        crate::output::write_atomic(&run_dir.join("summary.json"), serde_json::to_string_pretty(&written)?.as_bytes())?;
        if self.json {
            println!("{}", serde_json::to_string_pretty(summaries)?);
        } else {
            print_summaries(summaries, run_dir);
            for upload in summaries.iter().filter_map(|s| s.upload.as_ref()) {
                println!("uploaded {}", upload.line());
            }
        }
        if interrupted && failures.is_empty() {
            return Err(interrupted_error(summaries, run_dir));
        }
        match failures {
            [] => Ok(()),
            [only] => bail!("{only:#}"),
            all => bail!("{}", all.iter().map(|e| format!("{e:#}")).collect::<Vec<_>>().join("; ")),
        }
    }
}

/// What a Ctrl-C or SIGTERM left: the stopped models, `summary.json`, and the training states
/// with the command that continues them.
fn interrupted_error(summaries: &[RunSummary], run_dir: &Path) -> anyhow::Error {
    let stopped = summaries.iter().filter(|s| s.stopped_at_step.is_some());
    let trained = summaries.iter().filter(|s| s.stopped_at_step.is_none());
    let mut kept: Vec<String> = stopped
        .clone()
        .map(|s| format!("{} (stopped at step {})", s.model, s.env_steps))
        .chain(trained.map(|s| format!("{} (trained; not evaluated)", s.model)))
        .chain([run_dir.join("summary.json").display().to_string()])
        .collect();
    let states: Vec<String> = stopped.filter_map(|s| s.checkpoints.as_ref().map(|c| c.state.clone())).collect();
    if !states.is_empty() {
        kept.push(format!(
            "the training state ({}); continue with: lfrl train --resume {}",
            states.join(", "),
            run_dir.display()
        ));
    }
    crate::interrupt::Interrupted(format!("kept {}", kept.join(", "))).into()
}

/// What a run's recordings say about it.
fn run_info(run: &JobRun) -> Result<RunInfo<'_>> {
    let (model_kind, generation) = match &run.request.start {
        Start::Params { model, .. } => {
            (model.meta.provenance.kind().unwrap_or("unrecorded"), model.meta.provenance.generation())
        }
        _ => ("scratch", None),
    };
    Ok(RunInfo {
        command: "train",
        arena: &run.request.arena,
        seed: run.request.seed,
        model_kind,
        generation,
        sim_toml: toml::to_string(&run.request.sim)?,
    })
}

/// Save each run's model to its `--out`, then flush the episode logs: the models first, as they
/// are what the training bought and a log that cannot be written (a full run folder) must not
/// cost them; a failed run, save or log does not stop the others. The saved runs with their
/// outcomes and recordings (still open for the evaluation), and the failures (each naming its
/// run or file). A failed run's recordings are finished as they are.
fn save_then_log(
    runs: &[JobRun],
    results: Vec<lfrl_rl::Result<TrainOutcome>>,
    observers: Vec<CliObserver>,
) -> (Vec<(&JobRun, TrainOutcome, Recordings)>, Vec<anyhow::Error>) {
    let mut saved = Vec::new();
    let mut failures = Vec::new();
    for (result, run) in results.into_iter().zip(runs) {
        match result {
            Ok(outcome) => match outcome.model.save(&run.out) {
                Ok(()) => saved.push(Some(outcome)),
                Err(error) => {
                    failures.push(error.into());
                    saved.push(None);
                }
            },
            Err(error) => {
                failures.push(anyhow::Error::new(error).context(format!("training in {} failed", run.name)));
                saved.push(None);
            }
        }
    }
    let mut kept = Vec::new();
    for ((outcome, observer), run) in saved.into_iter().zip(observers).zip(runs) {
        let (flushed, recordings) = observer.finish();
        failures.extend(flushed);
        match outcome {
            Some(outcome) => kept.push((run, outcome, recordings)),
            None => {
                if let Some(recorder) = recordings.mcap
                    && let Err(error) = recorder.finish()
                {
                    failures.push(error);
                }
                if let Some(view) = recordings.live {
                    view.finish();
                }
            }
        }
    }
    (kept, failures)
}

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};

    use indicatif::ProgressBar;
    use lfrl_rl::{DqnConfig, TrainRequest};

    use super::save_then_log;
    use crate::observer::CliObserver;
    use crate::training::JobRun;

    /// A sink that fails as a full disk does.
    struct FullDisk;

    impl std::io::Write for FullDisk {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            Err(std::io::Error::from_raw_os_error(28)) // ENOSPC: No space left on device
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn job_run(arena: &str, out: PathBuf) -> JobRun {
        let dqn = DqnConfig { total_timesteps: 50, learning_starts: 10, ..DqnConfig::default() };
        let arena = lfrl_sim::ArenaSpec::builtin(arena).unwrap();
        JobRun {
            name: arena.name.clone(),
            request: TrainRequest::new(arena, Default::default(), dqn, 1),
            out,
            mcap: None,
            metrics: PathBuf::from("run/metrics.csv"),
            events: None,
            state: None,
        }
    }

    /// Regression: a failed write of the episode log (a full run folder) came before `model.save`
    /// and lost every model; with several arenas, one failed save dropped the others.
    #[test]
    fn a_log_write_failure_throws_away_the_trained_models() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("file"), b"").unwrap();
        let good = dir.path().join("env1.st");
        let bad = dir.path().join("file/env2.st"); // its folder is a file: the save fails
        let runs = [job_run("env1", good.clone()), job_run("env2", bad.clone())];
        let log = Path::new("run/episodes-env1.csv");
        let mut observers: Vec<CliObserver> = ["env1", "env2"]
            .map(|name| CliObserver::with_writer(ProgressBar::hidden(), Box::new(FullDisk), log, name, 1).unwrap())
            .into();
        let requests: Vec<TrainRequest> = runs.iter().map(|run| run.request.clone()).collect();
        let results = lfrl_rl::train_parallel(&requests, &mut observers, 1).unwrap();
        let (saved, failures) = save_then_log(&runs, results, observers);
        assert!(good.is_file(), "the model is saved though its log failed");
        assert_eq!(saved.len(), 1);
        let failures: Vec<String> = failures.iter().map(|e| format!("{e:#}")).collect();
        assert_eq!(failures.len(), 3, "{failures:?}");
        assert!(failures[0].starts_with(&format!("cannot write model file {}: ", bad.display())), "{failures:?}");
        let want = "cannot write episode log run/episodes-env1.csv: No space left on device (os error 28)";
        assert!(failures[1..].iter().all(|f| f == want), "{failures:?}");
    }
}
