//! A training job's `summary.json` and printed table: one [`RunSummary`] per run, with its
//! final evaluation.

use std::path::Path;

use anyhow::{Context, Result};
use lfrl_rl::{EvalConfig, TrainOutcome, evaluate_observed};
use serde::Serialize;

use super::{Job, JobRun};
use crate::checkpoints::CheckpointRecord;
use crate::mcap_log::EvalRecorder;
use crate::observer::Recordings;
use crate::store_input::UploadRecord;

/// One run's entry of `summary.json` (and of `--json`).
#[derive(Serialize)]
pub(super) struct RunSummary {
    pub(super) arena: String,
    pub(super) seed: u64,
    pub(super) model: String,
    /// The `--init` model (parameter transfer), if any.
    pub(super) init: Option<String>,
    /// The `--features` model (frozen feature extractor), if any.
    pub(super) features: Option<String>,
    pub(super) env_steps: u64,
    pub(super) episodes: u64,
    pub(super) wall_s: f64,
    pub(super) steps_per_s: f64,
    pub(super) requirement: Option<f32>,
    pub(super) steps_to_requirement: Option<u64>,
    pub(super) wall_s_to_requirement: Option<f64>,
    /// Mean return of the last (up to) 20 episodes; `None` when no episode finished.
    pub(super) last20_return: Option<f64>,
    pub(super) eval: Option<lfrl_rl::EvalReport>,
    /// The upload of `--upload`, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) upload: Option<UploadRecord>,
    /// The `--mcap` recording, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) mcap: Option<McapRecord>,
    /// The `--live` view's address, if this run was shown.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) live: Option<String>,
    /// Where a Ctrl-C or SIGTERM stopped the run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) stopped_at_step: Option<u64>,
    /// The step this process resumed the run at (`--resume`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) resumed_at_step: Option<u64>,
    /// The checkpoints this process wrote: how many, their size and time.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) checkpoints: Option<CheckpointRecord>,
}

/// Where a run's `--mcap` recording went.
#[derive(Serialize)]
pub(super) struct McapRecord {
    pub(super) path: String,
    pub(super) bytes: u64,
}

impl Job {
    /// A run's summary, with its evaluation (unless `eval_episodes` is 0), which is recorded
    /// in `recordings`: the navigation episodes step by step in the MCAP file, the figures on
    /// `/eval`.
    pub(super) fn summary(
        &self,
        run: &JobRun,
        outcome: &TrainOutcome,
        recordings: &mut Recordings,
        interrupted: bool,
    ) -> Result<RunSummary> {
        let request = &run.request;
        // A stopped run is not evaluated: the user asked to stop.
        let eval = if self.eval_episodes > 0 && !interrupted {
            let cfg = EvalConfig { episodes: self.eval_episodes, score_episodes: self.eval_episodes, seed: 0 };
            let report = match &mut recordings.mcap {
                Some(recording) => {
                    recording.log().begin_evaluation(outcome.env_steps);
                    let mut recorder = EvalRecorder::new(recording.log(), false);
                    let report = evaluate_observed(&outcome.model, &request.arena, &request.sim, &cfg, &mut recorder);
                    let error = recorder.error.take();
                    recording.keep(error.map_or(Ok(()), Err));
                    report
                }
                None => evaluate_observed(&outcome.model, &request.arena, &request.sim, &cfg, &mut StopOnSignal),
            };
            // A Ctrl-C during the evaluation ends it: the run reports no figures.
            let report = match report {
                Err(lfrl_rl::Error::EvaluationStopped { .. }) => return Ok(self.run_summary(run, outcome, None)),
                other => other?,
            };
            let value = serde_json::json!({
                "episodes": report.episodes, "success_rate": report.success_rate,
                "collision_rate": report.collision_rate, "timeout_rate": report.timeout_rate, "spl": report.spl,
                "mean_score": report.mean_score, "env_steps": outcome.env_steps,
            });
            if let Some(recording) = &mut recordings.mcap {
                let result = recording.log().eval_report(&value);
                recording.keep(result);
            }
            if let Some(view) = &mut recordings.live {
                view.eval_report(&value);
            }
            Some(report)
        } else {
            None
        };
        Ok(self.run_summary(run, outcome, eval))
    }

    /// The summary of `run` with its evaluation `eval` (none when it was not run).
    fn run_summary(&self, run: &JobRun, outcome: &TrainOutcome, eval: Option<lfrl_rl::EvalReport>) -> RunSummary {
        let request = &run.request;
        let recent = &outcome.returns[outcome.returns.len().saturating_sub(20)..];
        RunSummary {
            arena: run.name.clone(),
            seed: request.seed,
            model: run.out.display().to_string(),
            init: request.start.init_name().map(str::to_string),
            features: request.start.extractor_name().map(str::to_string),
            env_steps: outcome.env_steps,
            episodes: outcome.episodes,
            wall_s: outcome.wall_s,
            steps_per_s: outcome.env_steps as f64 / outcome.wall_s.max(1e-9),
            requirement: request.arena.score_requirement,
            steps_to_requirement: outcome.requirement_step,
            wall_s_to_requirement: outcome.requirement_wall_s,
            last20_return: (!recent.is_empty())
                .then(|| recent.iter().map(|&r| f64::from(r)).sum::<f64>() / recent.len() as f64),
            eval,
            upload: None,
            mcap: None,
            live: None,
            stopped_at_step: None,
            resumed_at_step: None,
            checkpoints: None,
        }
    }
}

/// summary.json of a resumed job: the folder's earlier entries with the resumed runs' replaced
/// (matched by run name), new ones appended.
pub(super) fn merged_summary(run_dir: &Path, summaries: &[RunSummary]) -> Result<serde_json::Value> {
    let path = run_dir.join("summary.json");
    let mut entries: Vec<serde_json::Value> = match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text).with_context(|| format!("{} is not a list of runs", path.display()))?,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(error) => return Err(error).with_context(|| format!("cannot read {}", path.display())),
    };
    for summary in summaries {
        let value = serde_json::to_value(summary)?;
        match entries.iter_mut().find(|entry| entry["arena"] == value["arena"]) {
            Some(entry) => *entry = value,
            None => entries.push(value),
        }
    }
    Ok(serde_json::Value::Array(entries))
}

pub(super) fn print_summaries(summaries: &[RunSummary], run_dir: &Path) {
    println!(
        "{:<8} {:>9} {:>7} {:>8} {:>16} {:>9} {:>8} {:>6} {:>8}  model",
        "arena", "steps", "wall_s", "steps/s", "to_requirement", "ret(20)", "success", "spl", "score"
    );
    for s in summaries {
        let req = match (s.steps_to_requirement, s.wall_s_to_requirement) {
            (Some(step), Some(w)) => format!("{step} ({w:.1}s)"),
            _ if s.requirement.is_none() => "no requirement".into(),
            _ => "not met".into(),
        };
        let (success, spl, score) = match &s.eval {
            Some(e) => (format!("{:.2}", e.success_rate), format!("{:.2}", e.spl), format!("{:.0}", e.mean_score)),
            None => ("-".into(), "-".into(), "-".into()),
        };
        let last20 = s.last20_return.map_or("-".into(), |r| format!("{r:.1}"));
        println!(
            "{:<8} {:>9} {:>7.1} {:>8.0} {:>16} {:>9} {:>8} {:>6} {:>8}  {}",
            s.arena, s.env_steps, s.wall_s, s.steps_per_s, req, last20, success, spl, score, s.model
        );
    }
    for s in summaries {
        if let Some(mcap) = &s.mcap {
            println!("mcap ({}): {} ({})", s.arena, mcap.path, lfrl_rl::human_bytes(mcap.bytes));
        }
        if let Some(url) = &s.live {
            println!("live view ({}) at {url} has stopped", s.arena);
        }
        if let Some(c) = &s.checkpoints {
            let kept = if s.stopped_at_step.is_some() { c.state.clone() } else { "removed: the run finished".into() };
            println!(
                "checkpoints ({}): {} saved, the last at step {}; state {} ({kept}), {:.2} s each ({:.2} s at most)",
                s.arena,
                c.saved,
                c.last_step,
                lfrl_rl::human_bytes(c.state_bytes),
                c.mean_s,
                c.max_s
            );
        }
        if let Some(step) = s.resumed_at_step {
            println!("resumed ({}) at step {step}", s.arena);
        }
    }
    println!("run folder: {}", run_dir.display());
}

/// Stops an evaluation at the first Ctrl-C.
struct StopOnSignal;

impl lfrl_rl::EvalObserver for StopOnSignal {
    fn stop_requested(&mut self) -> bool {
        crate::interrupt::requested()
    }
}
