//! Greedy evaluations of generations, kept beside them: `evals/<NNNNNN>.json` holds how
//! `shared/<NNNNNN>.st` did, without further training, in some arenas.

use std::time::Instant;

use lfrl_rl::{EvalConfig, EvalJob, EvalReport, ModelFile, evaluate_parallel};
use lfrl_sim::{ArenaSpec, SimConfig};
use serde::{Deserialize, Serialize};

use crate::layout::{Area, Key, parse_evaluation_key};
use crate::models::Damaged;
use crate::store::{PutOutcome, Store};
use crate::{Error, Result};

/// `format` of an evaluation record.
pub const EVALUATION_FORMAT: &str = "lfrl-eval";
/// Largest evaluation record read: 1 MiB (a record takes about 300 bytes per arena).
const MAX_EVALUATION_BYTES: u64 = 1024 * 1024;

/// A generation's greedy evaluation in some arenas: the JSON object of `evals/<NNNNNN>.json`,
/// `{"format": "lfrl-eval", "generation", "key", "sha256", "time", "seconds", "results": [..]}`
/// with one `lfrl eval --json` object per arena in `results`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenerationEvaluation {
    /// [`EVALUATION_FORMAT`].
    pub format: String,
    /// The generation evaluated (1 for 1G).
    pub generation: u32,
    /// Its key, `shared/<NNNNNN>.st`.
    pub key: String,
    /// SHA-256 of the evaluated model's tensor data.
    pub sha256: String,
    /// When the evaluation finished (RFC 3339, UTC, whole seconds).
    pub time: String,
    /// Wall time of the evaluation, s.
    pub seconds: f64,
    /// One report per arena, in the order they were asked for; each holds its episode counts
    /// and first seed.
    pub results: Vec<EvalReport>,
    /// Written by the evolver's publish check ([`crate::GateReport`]); any other evaluation of the
    /// same model replaces it. Left out of the JSON when `false`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub publish_check: bool,
}

impl GenerationEvaluation {
    /// A record of `results`, the evaluations of `model` (generation `generation`) that took
    /// `seconds`.
    pub fn new(generation: u32, model: &ModelFile, results: Vec<EvalReport>, seconds: f64) -> Result<Self> {
        Ok(GenerationEvaluation {
            format: EVALUATION_FORMAT.to_string(),
            generation,
            key: Key::shared(generation)?.to_string(),
            sha256: model.tensor_sha256(),
            time: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
            seconds,
            results,
            publish_check: false,
        })
    }

    /// The report of arena `name`, if it was evaluated there.
    pub fn result(&self, name: &str) -> Option<&EvalReport> {
        self.results.iter().find(|r| r.env == name)
    }
}

/// Evaluate `model`, the shared model of generation `generation`, greedily in every arena of
/// `arenas` (side by side on `threads` threads, 0: one per core; the numbers do not depend on it), each as
/// `config` says. Nothing is stored: see [`Store::put_evaluation`].
pub fn evaluate_generation(
    generation: u32,
    model: &ModelFile,
    arenas: &[ArenaSpec],
    sim: &SimConfig,
    config: &EvalConfig,
    threads: usize,
) -> Result<GenerationEvaluation> {
    let started = Instant::now();
    config.validate().map_err(|e| Error::Evaluate(e.to_string()))?;
    let jobs: Vec<EvalJob> = arenas.iter().map(|arena| EvalJob { model, arena, sim, config }).collect();
    let reports = evaluate_parallel(&jobs, threads).map_err(|e| Error::Evaluate(e.to_string()))?;
    let mut results = Vec::with_capacity(reports.len());
    for (arena, report) in arenas.iter().zip(reports) {
        results.push(report.map_err(|e| Error::Evaluate(format!("generation {generation} in {}: {e}", arena.name)))?);
    }
    GenerationEvaluation::new(generation, model, results, started.elapsed().as_secs_f64())
}

impl Store {
    /// Store the evaluation of a generation as `evals/<NNNNNN>.json`, create-only (a second
    /// evaluation of the same generation is [`PutOutcome::AlreadyExists`] and leaves the first,
    /// unless the first is the publish check's and the second is not: it replaces it).
    /// Refused with [`Error::Refused`], before anything is written, unless the record is of
    /// format [`EVALUATION_FORMAT`], names its generation's key, and that generation is in the
    /// store with the tensor hash the record names.
    pub fn put_evaluation(&self, evaluation: &GenerationEvaluation) -> Result<PutOutcome> {
        let key = Key::evaluation(evaluation.generation)?;
        let shared = Key::shared(evaluation.generation)?;
        if evaluation.format != EVALUATION_FORMAT || evaluation.key != shared.as_str() {
            return Err(Error::Refused(format!(
                "an evaluation of format {:?} naming {}, expected format {EVALUATION_FORMAT:?} naming {shared}",
                evaluation.format, evaluation.key
            )));
        }
        let model = match self.get_generation(evaluation.generation) {
            Ok((model, _)) => model,
            Err(Error::NotFound { .. }) => {
                return Err(Error::Refused(format!("an evaluation of {shared}, which the store does not hold")));
            }
            Err(other) => return Err(other),
        };
        let actual = model.tensor_sha256();
        if actual != evaluation.sha256 {
            return Err(Error::Refused(format!(
                "an evaluation of a model with sha256 {}, but {shared} has {actual}",
                evaluation.sha256
            )));
        }
        let bytes = serde_json::to_vec_pretty(evaluation).expect("an evaluation serializes");
        let outcome = self.put_create(&key, bytes.clone())?;
        if outcome == PutOutcome::AlreadyExists {
            // Keep the first evaluation of this model; replace a damaged record, or one of
            // another model numbered so (left before this generation was published).
            let stale = match self.get_evaluation(evaluation.generation) {
                Ok(stored) => stored.sha256 != evaluation.sha256 || (stored.publish_check && !evaluation.publish_check),
                Err(error) => {
                    crate::models::damage_reason(&error).ok_or(error)?;
                    true
                }
            };
            if stale {
                self.delete(&key)?;
                return self.put_create(&key, bytes);
            }
        }
        Ok(outcome)
    }

    /// The evaluation of a generation, checked: it parses and names that generation; otherwise
    /// [`Error::Corrupt`]. [`Error::NotFound`] when the generation was not evaluated.
    pub fn get_evaluation(&self, generation: u32) -> Result<GenerationEvaluation> {
        let key = Key::evaluation(generation)?;
        let bytes = self.get(&key, MAX_EVALUATION_BYTES)?;
        let corrupt = |reason: String| Error::Corrupt { url: self.url().to_string(), key: key.to_string(), reason };
        let evaluation: GenerationEvaluation =
            serde_json::from_slice(&bytes).map_err(|e| corrupt(format!("not an evaluation record: {e}")))?;
        if evaluation.format != EVALUATION_FORMAT
            || evaluation.generation != generation
            || evaluation.key != Key::shared(generation)?.as_str()
        {
            return Err(corrupt(format!(
                "it records {} (format {:?}), not the generation its key names",
                evaluation.key, evaluation.format
            )));
        }
        Ok(evaluation)
    }

    /// Every stored evaluation, by generation (keys of `evals/` that are not `<NNNNNN>.json`
    /// are left out; a record that does not parse is [`Error::Corrupt`]).
    pub fn evaluations(&self) -> Result<Vec<GenerationEvaluation>> {
        let mut generations: Vec<u32> =
            self.list(Area::Evals)?.iter().filter_map(|object| parse_evaluation_key(&object.key)).collect();
        generations.sort_unstable();
        generations.into_iter().map(|generation| self.get_evaluation(generation)).collect()
    }

    /// The stored evaluations that read, by generation, and those that do not (each read with
    /// a bound of 1 MiB), listed as [`Damaged`]; only a failing store is an error. An
    /// evaluation of a model other than the generation the store holds is not shown for it:
    /// see [`Store::put_evaluation`], which replaces it.
    pub fn read_evaluations(&self) -> Result<(Vec<GenerationEvaluation>, Vec<Damaged>)> {
        self.read_records(Area::Evals, parse_evaluation_key, |generation| self.get_evaluation(generation))
    }
}
