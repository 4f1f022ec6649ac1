//! The rows of the CSV files the experiments write, one `Serialize + Deserialize` type per file,
//! used by the writer and by every reader (`lfrl plot`), with each file's header.
//!
//! | file | row | one per |
//! |---|---|---|
//! | `lifelong.csv` | [`LifelongRow`] | training run of the lifelong loop |
//! | `curves.csv`, `curves-tests.csv`, `curves-transfer.csv` | [`CurveRow`] | episode of a run |
//! | `fusion.csv` | [`FusionRow`] | generation of a seed |
//! | `retention.csv` | [`RetentionCsvRow`] | model of a seed in an arena |
//! | `cautious.csv` | [`CautiousCsvRow`] | generation against an input in an arena |
//! | `table1.csv` | [`Table1Row`] | test run of Table 1 |
//! | `transfer.csv` | [`TransferRow`] | run of Fig. 8 |
//!
//! Numbers of a fixed count of decimals are [`Decimals`]; an empty cell is `None`.

use std::path::Path;

use lfrl_fusion::FusionReport;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::approach::Approach;
use crate::retention::{CautiousRow, RetentionRow};
use crate::runs::RunResult;
use crate::{Error, Result};

/// `lifelong.csv`: a row per training run of the lifelong loop.
pub const LIFELONG_CSV: &str = "lifelong.csv";
/// `curves.csv`: a row per episode of the lifelong loop's runs.
pub const CURVES_CSV: &str = "curves.csv";
/// `curves-tests.csv`: a row per episode of Table 1's test runs.
pub const CURVES_TESTS_CSV: &str = "curves-tests.csv";
/// `curves-transfer.csv`: a row per episode of Fig. 8's runs.
pub const CURVES_TRANSFER_CSV: &str = "curves-transfer.csv";
/// `fusion.csv`: a row per generation of each seed.
pub const FUSION_CSV: &str = "fusion.csv";
/// `retention.csv`: a row per evaluation of the retention evaluation.
pub const RETENTION_CSV: &str = "retention.csv";
/// `cautious.csv`: a row per generation, arena and input.
pub const CAUTIOUS_CSV: &str = "cautious.csv";
/// `table1.csv`: a row per test run of Table 1.
pub const TABLE1_CSV: &str = "table1.csv";
/// `transfer.csv`: a row per run of Fig. 8.
pub const TRANSFER_CSV: &str = "transfer.csv";

/// A number written with `N` decimals, as `format!("{:.N}")` writes it: `Decimals::<2>(1.0)` is
/// `1.00`. An `f32` widened to `f64` is written the same (the widening is exact, and so is the
/// rounding of the formatting). Read back as the number written.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decimals<const N: usize>(pub f64);

impl<const N: usize> Serialize for Decimals<N> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(&format_args!("{:.*}", N, self.0))
    }
}

impl<'de, const N: usize> Deserialize<'de> for Decimals<N> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        f64::deserialize(deserializer).map(Decimals)
    }
}

/// A row of one CSV file: its fields are the file's columns, in the order of [`HEADER`](CsvRow::HEADER).
pub trait CsvRow: Serialize + DeserializeOwned {
    /// The file's columns, in order: its first line, there even when no row follows.
    const HEADER: &'static [&'static str];
}

/// A CSV writer into `sink` whose first line is `header`, there even when no row follows. The
/// rows are serialized structs whose fields are the header's columns, in its order.
pub fn writer_with_header<W: std::io::Write>(sink: W, header: &[&str]) -> csv::Result<csv::Writer<W>> {
    let mut writer = csv::WriterBuilder::new().has_headers(false).from_writer(sink);
    writer.write_record(header)?;
    Ok(writer)
}

/// `rows` as the bytes of their CSV file: [`CsvRow::HEADER`], then a line per row.
pub fn to_csv<R: CsvRow>(rows: impl IntoIterator<Item = R>) -> Result<Vec<u8>> {
    let csv_error = |e: csv::Error| Error::Csv(e.to_string());
    let mut writer = writer_with_header(Vec::new(), R::HEADER).map_err(csv_error)?;
    for row in rows {
        writer.serialize(row).map_err(csv_error)?;
    }
    writer.into_inner().map_err(|e| Error::Csv(e.to_string()))
}

/// A row of `lifelong.csv` (and of `lfrl lifelong --json`): one training run of the loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LifelongRow {
    /// The arena's name.
    pub arena: String,
    /// `generic` or `lfrl`.
    pub approach: Approach,
    /// The experiment seed.
    pub seed: u64,
    /// Steps to 5 consecutive episodes at or above the requirement; empty when not met.
    pub steps_to_requirement: Option<u64>,
    /// Mean return over every training episode.
    pub mean_return: Option<f64>,
    /// 0-based robot index.
    pub robot: usize,
    /// Wall seconds to the requirement (a wall time: differs between runs of the same seed).
    pub wall_s_to_requirement: Option<f64>,
    /// Mean return of the last five episodes.
    pub last5_return: Option<f64>,
    /// Environment steps taken.
    pub env_steps: u64,
    /// The model it started from; `None` (empty in the CSV, null in JSON) from scratch.
    pub init: Option<String>,
}

impl CsvRow for LifelongRow {
    const HEADER: &'static [&'static str] = &[
        "arena",
        "approach",
        "seed",
        "steps_to_requirement",
        "mean_return",
        "robot",
        "wall_s_to_requirement",
        "last5_return",
        "env_steps",
        "init",
    ];
}

impl LifelongRow {
    /// The row of a finished run.
    pub fn of(r: &RunResult) -> LifelongRow {
        LifelongRow {
            arena: r.arena.clone(),
            approach: r.approach,
            seed: r.seed,
            steps_to_requirement: r.steps_to_requirement(),
            mean_return: r.mean_return(),
            robot: r.robot,
            wall_s_to_requirement: r.outcome.requirement_wall_s,
            last5_return: r.last5_return(),
            env_steps: r.outcome.env_steps,
            init: r.outcome.model.meta.provenance.private().and_then(|p| p.init.clone()),
        }
    }
}

/// A row of `curves.csv` (and `curves-*.csv`): one episode of one run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurveRow {
    /// The run's approach.
    pub approach: Approach,
    /// The arena's name.
    pub arena: String,
    /// The experiment seed.
    pub seed: u64,
    /// 0-based robot index.
    pub robot: usize,
    /// 0-based episode of the run.
    pub episode: usize,
    /// The environment step the episode ended at.
    pub global_step: u64,
    /// Its return.
    pub episodic_return: Decimals<2>,
}

impl CsvRow for CurveRow {
    const HEADER: &'static [&'static str] =
        &["approach", "arena", "seed", "robot", "episode", "global_step", "episodic_return"];
}

impl CurveRow {
    /// A row per episode of `r`, in order.
    pub fn of(r: &RunResult) -> impl Iterator<Item = CurveRow> + '_ {
        r.curve.iter().enumerate().map(|(episode, &(global_step, episodic_return))| CurveRow {
            approach: r.approach,
            arena: r.arena.clone(),
            seed: r.seed,
            robot: r.robot,
            episode,
            global_step,
            episodic_return: Decimals(f64::from(episodic_return)),
        })
    }
}

/// A row of `fusion.csv`: one fusion of a chain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FusionRow {
    /// The experiment seed.
    pub seed: u64,
    /// The generation published.
    pub generation: u32,
    /// Its copy's path.
    pub file: String,
    /// R² of the student against the labels, held out.
    pub r2: Decimals<4>,
    /// Mean squared error, held out.
    pub mse: Decimals<6>,
    /// Agreement of the greedy actions, held out.
    pub action_agreement: Decimals<4>,
    /// Wall seconds of the fusion (a wall time).
    pub seconds: Decimals<2>,
    /// `a.st (entropy 0.123, weight 0.456); ..`
    pub inputs: String,
    /// The epoch after which a signal stopped the distillation (empty: it ran to its end).
    pub stopped_at_epoch: Option<usize>,
}

impl CsvRow for FusionRow {
    const HEADER: &'static [&'static str] =
        &["seed", "generation", "file", "r2", "mse", "action_agreement", "seconds", "inputs", "stopped_at_epoch"];
}

impl FusionRow {
    /// The row of seed `seed`'s fusion `r`, saved at `path`.
    pub fn of(seed: u64, r: &FusionReport, path: &Path, stopped_at_epoch: Option<usize>) -> FusionRow {
        let inputs: Vec<String> = r
            .inputs
            .iter()
            .map(|i| format!("{} (entropy {:.3}, weight {:.3})", i.file, i.mean_entropy, i.mean_weight))
            .collect();
        FusionRow {
            seed,
            generation: r.generation,
            file: path.display().to_string(),
            r2: Decimals(r.fit.r2),
            mse: Decimals(r.fit.mse),
            action_agreement: Decimals(r.fit.action_agreement),
            seconds: Decimals(r.seconds),
            inputs: inputs.join("; "),
            stopped_at_epoch,
        }
    }
}

/// A row of `retention.csv`: one model of one seed evaluated in one arena.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RetentionCsvRow {
    /// For a private model, the generation that fused it.
    pub generation: u32,
    /// The experiment seed.
    pub seed: u64,
    /// `2G` or `private-<arena>-r<robot>`.
    pub model: String,
    /// The arena evaluated in.
    pub arena: String,
    /// Share of navigation episodes that reached the goal.
    pub success_rate: Decimals<4>,
    /// Share that collided.
    pub collision_rate: Decimals<4>,
    /// Share that timed out.
    pub timeout_rate: Decimals<4>,
    /// Success weighted by path length.
    pub spl: Decimals<4>,
    /// Mean score of the training-style episodes.
    pub mean_score: Decimals<2>,
}

impl CsvRow for RetentionCsvRow {
    const HEADER: &'static [&'static str] = &[
        "generation",
        "seed",
        "model",
        "arena",
        "success_rate",
        "collision_rate",
        "timeout_rate",
        "spl",
        "mean_score",
    ];
}

impl RetentionCsvRow {
    /// The row of one evaluation.
    pub fn of(row: &RetentionRow) -> RetentionCsvRow {
        let r = &row.report;
        RetentionCsvRow {
            generation: row.generation,
            seed: row.seed,
            model: row.model.clone(),
            arena: r.env.clone(),
            success_rate: Decimals(r.success_rate),
            collision_rate: Decimals(r.collision_rate),
            timeout_rate: Decimals(r.timeout_rate),
            spl: Decimals(r.spl),
            mean_score: Decimals(r.mean_score),
        }
    }
}

/// A row of `cautious.csv`: a generation against the input that stands for one arena.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CautiousCsvRow {
    /// The generation.
    pub generation: u32,
    /// The experiment seed.
    pub seed: u64,
    /// The arena.
    pub arena: String,
    /// The input standing for the arena.
    pub input: String,
    /// The generation's success rate in the arena.
    pub success_rate: Decimals<4>,
    /// The input's.
    pub input_success_rate: Decimals<4>,
    /// The generation's collision rate.
    pub collision_rate: Decimals<4>,
    /// The input's.
    pub input_collision_rate: Decimals<4>,
    /// The generation's timeout rate.
    pub timeout_rate: Decimals<4>,
    /// The input's.
    pub input_timeout_rate: Decimals<4>,
}

impl CsvRow for CautiousCsvRow {
    const HEADER: &'static [&'static str] = &[
        "generation",
        "seed",
        "arena",
        "input",
        "success_rate",
        "input_success_rate",
        "collision_rate",
        "input_collision_rate",
        "timeout_rate",
        "input_timeout_rate",
    ];
}

impl CautiousCsvRow {
    /// The row of one comparison.
    pub fn of(r: &CautiousRow) -> CautiousCsvRow {
        CautiousCsvRow {
            generation: r.generation,
            seed: r.seed,
            arena: r.arena.clone(),
            input: r.input.clone(),
            success_rate: Decimals(r.success_rate),
            input_success_rate: Decimals(r.input_success_rate),
            collision_rate: Decimals(r.collision_rate),
            input_collision_rate: Decimals(r.input_collision_rate),
            timeout_rate: Decimals(r.timeout_rate),
            input_timeout_rate: Decimals(r.input_timeout_rate),
        }
    }
}

/// A row of `table1.csv`: one test run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Table1Row {
    /// The model transferred (`generic1`.., `shared`) or `scratch`.
    pub model: Approach,
    /// The test arena.
    pub arena: String,
    /// The experiment seed.
    pub seed: u64,
    /// Steps to the requirement; empty when not met.
    pub steps_to_requirement: Option<u64>,
    /// Wall seconds to the requirement (empty when not met; a wall time).
    pub wall_s: Option<f64>,
    /// Mean return over every training episode.
    pub mean_score: Option<f64>,
    /// Mean return of the last five episodes.
    pub last5_score: Option<f64>,
    /// Simulated seconds to the requirement.
    pub sim_s_to_requirement: Option<f64>,
    /// Environment steps taken.
    pub env_steps: u64,
    /// Wall seconds of the whole run (a wall time).
    pub wall_s_total: f64,
}

impl CsvRow for Table1Row {
    const HEADER: &'static [&'static str] = &[
        "model",
        "arena",
        "seed",
        "steps_to_requirement",
        "wall_s",
        "mean_score",
        "last5_score",
        "sim_s_to_requirement",
        "env_steps",
        "wall_s_total",
    ];
}

impl Table1Row {
    /// The row of a finished test run.
    pub fn of(r: &RunResult) -> Table1Row {
        Table1Row {
            model: r.approach,
            arena: r.arena.clone(),
            seed: r.seed,
            steps_to_requirement: r.steps_to_requirement(),
            wall_s: r.outcome.requirement_wall_s,
            mean_score: r.mean_return(),
            last5_score: r.last5_return(),
            sim_s_to_requirement: r.sim_s_to_requirement(),
            env_steps: r.outcome.env_steps,
            wall_s_total: r.outcome.wall_s,
        }
    }
}

/// A row of `transfer.csv`: one run of Fig. 8.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransferRow {
    /// `scratch`, `params` or `features`.
    pub approach: Approach,
    /// The test arena.
    pub arena: String,
    /// The experiment seed.
    pub seed: u64,
    /// Steps to the requirement; empty when not met.
    pub steps_to_requirement: Option<u64>,
    /// Wall seconds to the requirement (a wall time).
    pub wall_s: Option<f64>,
    /// Mean return over every training episode.
    pub mean_return: Option<f64>,
    /// Mean return of the last five episodes.
    pub last5_return: Option<f64>,
}

impl CsvRow for TransferRow {
    const HEADER: &'static [&'static str] =
        &["approach", "arena", "seed", "steps_to_requirement", "wall_s", "mean_return", "last5_return"];
}

impl TransferRow {
    /// The row of a finished run.
    pub fn of(r: &RunResult) -> TransferRow {
        TransferRow {
            approach: r.approach,
            arena: r.arena.clone(),
            seed: r.seed,
            steps_to_requirement: r.steps_to_requirement(),
            wall_s: r.outcome.requirement_wall_s,
            mean_return: r.mean_return(),
            last5_return: r.last5_return(),
        }
    }
}

#[cfg(test)]
mod tests;
