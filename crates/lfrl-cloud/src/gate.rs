//! Publishing only what does no harm: before the evolver publishes a new generation, it drives
//! it greedily in every arena the lineage has been evaluated in, beside the previous generation
//! on the same seeded episodes, and in the arenas its privates bring, and publishes it only when
//! it falls by at most [`AdmissionConfig::gate_tolerance`] under the bar in each: the previous
//! generation's success rate in an arena seen before, the best rate a private fused reached in
//! its own new arena in admission (so a first generation is checked too). Otherwise it looks
//! for the privates responsible by leaving each one out in turn: the private whose absence does
//! least harm is refused (recorded with the figures), the bars of the privates left are taken
//! again, and the rest are fused and checked, until a fusion passes or no private is left (then
//! nothing is published).
//!
//! The arenas compared are those of the previous generation's stored evaluation
//! (`evals/<NNNNNN>.json`, which this check writes for every generation it publishes, and
//! which `cloud evolve --eval` and `lfrl lifelong`'s retention replace with theirs), else the
//! arenas of the privates the previous generation fused. An arena the cloud cannot build is
//! skipped, and listed. The new generation is driven in the arenas of its own privates too,
//! and its evaluation stored with it, so the next check compares those as well.

use std::time::Instant;

use lfrl_fusion::{FusionInput, FusionObserver, FusionOutcome, fuse_with_threads};
use lfrl_rl::{EvalJob, EvalReport, InputRole, ModelFile, evaluate_parallel};
use lfrl_sim::ArenaSpec;

use crate::admission::{AdmissionConfig, AdmissionResult, sim_of};
use crate::evaluations::GenerationEvaluation;
use crate::evolve::{EvolveConfig, Refused};
use crate::layout::parse_private_key;
use crate::store::Store;
use crate::{Error, Result};

/// What the publish check did in one evolution.
#[derive(Clone, Debug, PartialEq)]
pub struct GateReport {
    /// The arenas the new generation was compared in (those the lineage was evaluated in that
    /// the cloud can build), in order.
    pub arenas: Vec<String>,
    /// Arenas the lineage was evaluated in that the cloud cannot build: not compared.
    pub skipped: Vec<String>,
    /// The previous generation in [`GateReport::arenas`].
    pub previous: Vec<EvalReport>,
    /// In each new arena (one of the privates' that is not among [`GateReport::arenas`]), the
    /// admission figures of the best private fused that was trained there: its bar.
    pub privates: Vec<EvalReport>,
    /// The generation published (or the last one tried) in [`GateReport::arenas`], then in
    /// the arenas of its privates that are not among them.
    pub candidate: Vec<EvalReport>,
    /// Whether the previous generation's figures were read from its stored evaluation.
    pub previous_stored: bool,
    /// Fusions run to find the privates responsible (0 when the first fusion passed).
    pub fusions: usize,
    /// The privates refused as responsible, in the order they were found.
    pub refused: Vec<Refused>,
    /// Wall time of the check (evaluations and leave-one-out fusions), s.
    pub seconds: f64,
}

impl GateReport {
    /// Whether the generation checked can be published.
    pub fn passed(&self, tolerance: f64) -> bool {
        harms(&self.bars(), &self.candidate, tolerance).is_empty()
    }

    /// The bar in every arena compared: the previous generation's figures, then the privates'.
    fn bars(&self) -> Vec<EvalReport> {
        self.previous.iter().chain(&self.privates).cloned().collect()
    }
}

/// Where the check runs: the store, the settings, the previous generation.
pub(crate) struct Gate<'a> {
    pub store: &'a Store,
    pub config: &'a EvolveConfig,
    /// The previous generation's number and model (the input the fusion continues).
    pub previous: Option<(u32, &'a FusionInput)>,
    /// Admission's judgements of the privates (their figures in their own arenas).
    pub admission: &'a [AdmissionResult],
}

/// An arena where a candidate falls too far: (arena, bar, candidate rate).
type Harm = (String, f64, f64);

impl Gate<'_> {
    /// Check `first`, the fusion of `inputs` onto the previous generation; on harm, leave
    /// privates out as the module says. Returns the fusion to publish (`None` when every
    /// private was refused) and the report; `inputs` keeps the privates of that fusion, and
    /// every refusal is recorded in the store and pushed to `refused`.
    pub fn check(
        &self,
        inputs: &mut Vec<FusionInput>,
        first: FusionOutcome,
        observer: &mut dyn FusionObserver,
        refused: &mut Vec<Refused>,
    ) -> Result<(Option<FusionOutcome>, GateReport)> {
        let started = Instant::now();
        let admission = &self.config.admission;
        let (arenas, skipped) = self.compared_arenas()?;
        let (previous, previous_stored) = self.previous_figures(&arenas)?;
        let mut report = GateReport {
            arenas: arenas.iter().map(|a| a.name.clone()).collect(),
            skipped,
            previous,
            privates: Vec::new(),
            candidate: Vec::new(),
            previous_stored,
            fusions: 0,
            refused: Vec::new(),
            seconds: 0.0,
        };
        let mut outcome = first;
        report.privates = self.private_bars(&report.arenas, inputs);
        report.candidate = self.drive(&outcome.model, &arenas, inputs)?;
        loop {
            let bars = report.bars();
            let harm = harms(&bars, &report.candidate, admission.gate_tolerance);
            if harm.is_empty() {
                break;
            }
            // Leave each private out in turn; the one whose absence harms least is refused.
            let mut best: Option<(usize, FusionOutcome, Vec<EvalReport>, f64)> = None;
            if inputs.len() > 1 {
                for left_out in 0..inputs.len() {
                    let rest: Vec<FusionInput> =
                        inputs.iter().enumerate().filter(|(i, _)| *i != left_out).map(|(_, x)| x.clone()).collect();
                    let shared = self.previous.map(|(_, input)| input);
                    let fused = fuse_with_threads(&rest, shared, &self.config.fusion, self.config.threads, observer)
                        .map_err(Error::Fusion)?;
                    report.fusions += 1;
                    let figures = self.drive(&fused.model, &arenas, &rest)?;
                    let worst = worst_fall(&bars, &figures);
                    if best.as_ref().is_none_or(|b| worst < b.3) {
                        best = Some((left_out, fused, figures, worst));
                    }
                }
            }
            let culprit = best.as_ref().map_or(0, |b| b.0);
            let without = best.as_ref().map(|b| b.2.as_slice());
            let reason = self.reason(&harm, &report.arenas, inputs.len(), without);
            let sha = parse_private_key(&inputs[culprit].name).unwrap_or(&inputs[culprit].name).to_string();
            self.store.put_refused(&sha, &reason)?;
            let refusal = Refused { sha256: sha, reason };
            report.refused.push(refusal.clone());
            refused.push(refusal);
            inputs.remove(culprit);
            // The bars of the privates left: the one refused sets none.
            report.privates = self.private_bars(&report.arenas, inputs);
            match best {
                Some((_, fused, figures, _)) => {
                    outcome = fused;
                    report.candidate = figures;
                }
                None => {
                    report.seconds = started.elapsed().as_secs_f64();
                    return Ok((None, report));
                }
            }
        }
        report.seconds = started.elapsed().as_secs_f64();
        Ok((Some(outcome), report))
    }

    /// The arenas to compare in, and the names of those the cloud cannot build.
    fn compared_arenas(&self) -> Result<(Vec<ArenaSpec>, Vec<String>)> {
        let Some((generation, input)) = self.previous else { return Ok((Vec::new(), Vec::new())) };
        let mut names: Vec<String> = match self.store.get_evaluation(generation) {
            Ok(evaluation) => evaluation.results.iter().map(|r| r.env.clone()).collect(),
            Err(Error::NotFound { .. } | Error::Corrupt { .. }) => Vec::new(),
            Err(other) => return Err(other),
        };
        if let Some(shared) = input.model.meta.provenance.shared() {
            for fused in shared.inputs.iter().filter(|i| i.role == InputRole::Private) {
                push_new(&mut names, &fused.arena);
            }
        }
        let mut arenas = Vec::new();
        let mut skipped = Vec::new();
        for name in names {
            match self.config.admission.arena(&name) {
                Some(arena) => arenas.push(arena),
                None => skipped.push(name),
            }
        }
        Ok((arenas, skipped))
    }

    /// The previous generation in `arenas`: from its stored evaluation when that holds every
    /// arena with the check's episodes and seed, else driven now.
    fn previous_figures(&self, arenas: &[ArenaSpec]) -> Result<(Vec<EvalReport>, bool)> {
        let Some((generation, input)) = self.previous else { return Ok((Vec::new(), false)) };
        let eval = self.config.admission.gate_eval_config();
        if let Ok(stored) = self.store.get_evaluation(generation)
            && stored.sha256 == input.model.tensor_sha256()
        {
            let reuse: Option<Vec<EvalReport>> = arenas
                .iter()
                .map(|a| stored.result(&a.name).filter(|r| r.episodes == eval.episodes && r.seed == eval.seed).cloned())
                .collect();
            if let Some(reports) = reuse {
                return Ok((reports, true));
            }
        }
        Ok((evaluate(&input.model, arenas, self.config)?, false))
    }

    /// In each arena of `privates` not among `seen`, admission's figures of the best of them
    /// trained there (none for a private admitted untested).
    fn private_bars(&self, seen: &[String], privates: &[FusionInput]) -> Vec<EvalReport> {
        let mut bars: Vec<EvalReport> = Vec::new();
        for input in privates {
            let Some(figures) = self.admission.iter().find(|r| r.name == input.name).and_then(|r| r.report.as_ref())
            else {
                continue;
            };
            if seen.contains(&figures.env) {
                continue;
            }
            match bars.iter_mut().find(|b| b.env == figures.env) {
                Some(bar) if bar.success_rate < figures.success_rate => *bar = figures.clone(),
                Some(_) => {}
                None => bars.push(figures.clone()),
            }
        }
        bars
    }

    /// `model` in `arenas`, then in the arenas of `privates` not among them (those it can build).
    fn drive(&self, model: &ModelFile, arenas: &[ArenaSpec], privates: &[FusionInput]) -> Result<Vec<EvalReport>> {
        let mut all = arenas.to_vec();
        for input in privates {
            if !all.iter().any(|a| a.name == input.model.meta.arena)
                && let Some(arena) = self.config.admission.arena(&input.model.meta.arena)
            {
                all.push(arena);
            }
        }
        evaluate(model, &all, self.config)
    }

    /// Why the private left out was refused, with the figures.
    fn reason(&self, harm: &[Harm], seen: &[String], fused: usize, without: Option<&[EvalReport]>) -> String {
        let previous = self.previous.map_or("nothing".to_string(), |(g, _)| format!("{g}G"));
        let percent = |rate: f64| format!("{:.0}%", rate * 100.0);
        let falls: Vec<String> = harm
            .iter()
            .map(|(arena, before, after)| {
                let kept = without.and_then(|w| w.iter().find(|r| &r.env == arena)).map(|r| r.success_rate);
                let whose =
                    if seen.contains(arena) { previous.clone() } else { "the best private trained there".into() };
                format!(
                    "in {arena} it reached the goal in {} where {whose} reaches {}{}",
                    percent(*after),
                    percent(*before),
                    kept.map_or(String::new(), |k| format!(" (without this private, {})", percent(k)))
                )
            })
            .collect();
        let admission: &AdmissionConfig = &self.config.admission;
        let onto =
            self.previous.map_or("the first generation's fusion".to_string(), |(g, _)| format!("the fusion onto {g}G"));
        let whom = if fused > 1 {
            format!("of the {fused} privates fused, leaving this one out harmed least")
        } else {
            "it was the only private fused".to_string()
        };
        format!(
            "publish check: {onto} fell more than {} points under the bar ({} episodes): {}; {whom}",
            (admission.gate_tolerance * 100.0).round(),
            admission.gate_episodes,
            falls.join("; ")
        )
    }
}

/// `model` driven greedily in each of `arenas`, side by side.
fn evaluate(model: &ModelFile, arenas: &[ArenaSpec], config: &EvolveConfig) -> Result<Vec<EvalReport>> {
    let eval = config.admission.gate_eval_config();
    let sim = sim_of(model);
    let jobs: Vec<EvalJob> = arenas.iter().map(|arena| EvalJob { model, arena, sim: &sim, config: &eval }).collect();
    let reports = evaluate_parallel(&jobs, config.threads).map_err(|e| Error::Evaluate(e.to_string()))?;
    reports
        .into_iter()
        .zip(arenas)
        .map(|(report, arena)| report.map_err(|e| Error::Evaluate(format!("publish check in {}: {e}", arena.name))))
        .collect()
}

/// The arenas of `previous` where `candidate` falls more than `tolerance` under it.
fn harms(previous: &[EvalReport], candidate: &[EvalReport], tolerance: f64) -> Vec<Harm> {
    previous
        .iter()
        .filter_map(|before| {
            let after = candidate.iter().find(|r| r.env == before.env)?;
            (after.success_rate < before.success_rate - tolerance - 1e-9)
                .then(|| (before.env.clone(), before.success_rate, after.success_rate))
        })
        .collect()
}

/// The largest fall of `candidate` under `previous` over the arenas of `previous` (0 when it
/// falls nowhere).
fn worst_fall(previous: &[EvalReport], candidate: &[EvalReport]) -> f64 {
    previous
        .iter()
        .filter_map(|before| {
            candidate.iter().find(|r| r.env == before.env).map(|after| before.success_rate - after.success_rate)
        })
        .fold(0.0, f64::max)
}

fn push_new(names: &mut Vec<String>, name: &str) {
    if !names.iter().any(|n| n == name) {
        names.push(name.to_string());
    }
}

/// The record of `report`'s figures for generation `generation` (the model published), kept
/// as its evaluation: marked as the check's, so any other evaluation replaces it.
pub(crate) fn evaluation_of(generation: u32, model: &ModelFile, report: &GateReport) -> Result<GenerationEvaluation> {
    let mut evaluation = GenerationEvaluation::new(generation, model, report.candidate.clone(), report.seconds)?;
    evaluation.publish_check = true;
    Ok(evaluation)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(env: &str, success_rate: f64) -> EvalReport {
        EvalReport {
            env: env.to_string(),
            episodes: 20,
            success_rate,
            collision_rate: 1.0 - success_rate,
            timeout_rate: 0.0,
            mean_steps_to_goal: None,
            spl: 0.0,
            mean_score: 0.0,
            score_episodes: 1,
            seed: 0,
        }
    }

    #[test]
    fn a_fall_within_the_tolerance_is_no_harm_and_one_beyond_it_is() {
        let previous = [report("env1", 1.0), report("env2", 0.9)];
        let fine = [report("env1", 0.75), report("env2", 0.9), report("env3", 0.0)];
        assert!(harms(&previous, &fine, 0.25).is_empty(), "a fall of exactly the tolerance passes");
        let bad = [report("env1", 1.0), report("env2", 0.6)];
        let harm = harms(&previous, &bad, 0.25);
        assert_eq!(harm, vec![("env2".to_string(), 0.9, 0.6)]);
        assert!((worst_fall(&previous, &bad) - 0.3).abs() < 1e-12);
        assert_eq!(worst_fall(&previous, &[report("env1", 1.0), report("env2", 1.0)]), 0.0);
    }
}
