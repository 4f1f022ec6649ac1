//! `lfrl lifelong`: the paper's Fig. 6, LFRL against the generic approach.

use std::path::Path;

use anyhow::{Context, Result};
use lfrl_fusion::FusionReport;
use serde::Serialize;

use super::experiment::{self, Common, Lifelong, Progress, RunResult, Settings, StoreOption};
use super::fuse_options::FuseOptions;
use crate::csv_rows::{Decimals, writer_with_header};
use crate::plot::curves::{CurvesPicture, Panel, Run, lifelong_approaches};
use crate::plot::{self, Format};

#[derive(clap::Args)]
pub struct Args {
    /// Arenas in the order the robot meets them (built-in names or TOML files).
    #[arg(long, value_name = "ARENA,..", value_delimiter = ',', default_value = "env1,env2,env3,env4")]
    envs: Vec<String>,
    #[command(flatten)]
    common: Common,
    /// Robots per generation: with 2, two robots train in parallel from the same shared model
    /// and both private models are fused into the next (the paper's multi-robot procedure).
    #[arg(long, default_value_t = 1, value_name = "N")]
    robots: usize,
    /// Environment steps of every training run.
    #[arg(long, default_value_t = 100_000, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    steps: u64,
    #[command(flatten)]
    fusion: FuseOptions,
    #[command(flatten)]
    store: StoreOption,
    /// Print the rows of lifelong.csv as JSON instead of the table.
    #[arg(long)]
    json: bool,
}

/// A row of `lifelong.csv`.
#[derive(Serialize)]
pub struct Row {
    pub arena: String,
    pub approach: String,
    pub seed: u64,
    pub steps_to_requirement: Option<u64>,
    pub mean_return: Option<f64>,
    pub robot: usize,
    pub wall_s_to_requirement: Option<f64>,
    pub last5_return: Option<f64>,
    pub env_steps: u64,
    /// The model it started from; `None` (empty in the CSV, null in JSON) from scratch.
    pub init: Option<String>,
}

impl Row {
    pub fn of(r: &RunResult) -> Row {
        Row {
            arena: r.arena.clone(),
            approach: r.approach.clone(),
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

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// A lifelong experiment with every input read and checked and its folder made.
struct Job {
    envs: Vec<lfrl_sim::ArenaSpec>,
    seeds: Vec<u64>,
    robots: usize,
    settings: Settings,
    dir: std::path::PathBuf,
    /// The stores' base address (seed n's store is `<store>/seed-<n>`).
    store: String,
    quiet: bool,
    json: bool,
}

/// `lfrl lifelong`'s flags as a [`Job`].
fn job(args: &Args) -> Result<Job> {
    let fusion = args.fusion.config()?;
    experiment::check_robots(args.robots, &fusion)?;
    let envs = args.envs.iter().map(|name| super::load_arena(name)).collect::<Result<Vec<_>>>()?;
    let runs_per_seed = (envs.len() * (1 + args.robots)).saturating_sub(1);
    let span = (experiment::ROBOT_SEED_STRIDE * (args.robots as u64 - 1)).max(fusion.seed);
    let seeds = experiment::seeds(args.common.seed, args.common.seeds, runs_per_seed, span)?;
    let settings = Settings::new(args.steps, fusion, args.common.threads);
    settings.dqn.validate()?;
    args.store.check(&seeds)?;
    let dir = experiment::out_dir(args.common.out.as_deref(), "lifelong", args.common.force)?;
    let store = args.store.base(&dir, &seeds, args.common.force)?;
    Ok(Job { envs, seeds, robots: args.robots, settings, dir, store, quiet: args.common.quiet, json: args.json })
}

impl Job {
    fn run(self) -> Result<()> {
        let Job { envs, seeds, robots, settings, dir, store, quiet, json } = self;
        let runs_total = envs.len() * seeds.len() * (1 + robots) - seeds.len();
        let fusions = (envs.len() * seeds.len()) as u64;
        let steps = settings.dqn.total_timesteps;
        let progress = Progress::new(runs_total as u64 * steps, fusions, &settings.fusion, quiet);
        let started = std::time::Instant::now();
        let plan = lfrl_cloud::lifelong::Plan { envs, seeds, robots, settings, store, models_dir: dir.join("models") };
        let result = experiment::lifelong(&plan, &progress)?;
        progress.finish();
        let report = write_outputs(&dir, &result, &plan.settings)?;
        write_curves_picture(&dir.join("curves.png"), &result, &plan.envs, steps)?;
        if json {
            let rows: Vec<Row> = result.lfrl.iter().chain(&result.generic).map(Row::of).collect();
            println!("{}", serde_json::to_string_pretty(&rows)?);
        } else {
            print!("{report}");
            println!("{:.0} s; outputs in {}", started.elapsed().as_secs_f64(), dir.display());
        }
        Ok(())
    }
}

/// Draw `curves.csv` as the paper's Fig. 6 into `path` (PNG): a panel per arena of `envs`, in
/// their order, generic in blue and LFRL in red.
pub fn write_curves_picture(path: &Path, result: &Lifelong, envs: &[lfrl_sim::ArenaSpec], budget: u64) -> Result<()> {
    let arenas: Vec<(String, Option<f32>)> = envs.iter().map(|a| (a.name.clone(), a.score_requirement)).collect();
    let runs = result
        .generic
        .iter()
        .map(|r| (GENERIC, r))
        .chain(result.lfrl.iter().map(|r| (LFRL, r)))
        .map(|(approach, r)| (approach, r.arena.as_str(), r.curve.as_slice()));
    let picture = curves_picture(&arenas, budget, result.chains.len(), runs);
    let bytes = plot::render(&picture, Format::Png).context("cannot draw curves.png")?;
    super::write_atomic(path, &bytes)
}

/// The line of the generic runs in [`curves_picture`] (approach `generic` in `curves.csv`).
pub const GENERIC: usize = 0;
/// The line of the LFRL runs in [`curves_picture`] (approach `lfrl` in `curves.csv`).
pub const LFRL: usize = 1;

/// The paper's Fig. 6: a panel per arena of `arenas` (name and score requirement), in their
/// order, over `budget` steps; `runs` are `(line, arena, episodes)`, the line [`GENERIC`] or
/// [`LFRL`], a run in no arena of `arenas` left out. `lfrl lifelong` draws it from its results,
/// `lfrl plot` from `curves.csv`.
pub fn curves_picture<'a>(
    arenas: &[(String, Option<f32>)],
    budget: u64,
    n_seeds: usize,
    runs: impl IntoIterator<Item = (usize, &'a str, &'a [(u64, f32)])>,
) -> CurvesPicture<'a> {
    let panels: Vec<Panel> = arenas
        .iter()
        .map(|(arena, requirement)| Panel { arena: arena.clone(), requirement: *requirement, budget })
        .collect();
    let runs = runs
        .into_iter()
        .filter_map(|(approach, arena, episodes)| {
            let panel = arenas.iter().position(|a| a.0 == arena)?;
            Some(Run { approach, panel, episodes })
        })
        .collect();
    CurvesPicture::experiment(
        format!(
            "Lifelong learning (Fig. 6): episode return against environment steps, {n_seeds} seed{}",
            if n_seeds == 1 { "" } else { "s" }
        ),
        lifelong_approaches(),
        panels,
        runs,
    )
}

/// Columns of `fusion.csv`.
const FUSION_HEADER: [&str; 8] = ["seed", "generation", "file", "r2", "mse", "action_agreement", "seconds", "inputs"];

/// A row of `fusion.csv`: one fusion of a chain.
#[derive(Serialize)]
struct FusionRow {
    seed: u64,
    generation: u32,
    file: String,
    r2: Decimals<4>,
    mse: Decimals<6>,
    action_agreement: Decimals<4>,
    seconds: Decimals<2>,
    /// `a.st (confidence 0.123, weight 0.456); ..`
    inputs: String,
}

impl FusionRow {
    fn of(seed: u64, r: &FusionReport, path: &Path) -> FusionRow {
        let inputs: Vec<String> = r
            .inputs
            .iter()
            .map(|i| format!("{} (confidence {:.3}, weight {:.3})", i.file, i.mean_confidence, i.mean_weight))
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
        }
    }
}

/// Write `lifelong.csv`, `curves.csv`, `fusion.csv`, `settings.json` and `lifelong.md`; return the Markdown
/// (`curves.png` is drawn by [`write_curves_picture`]).
pub fn write_outputs(dir: &Path, result: &Lifelong, settings: &Settings) -> Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in result.lfrl.iter().chain(&result.generic) {
        w.serialize(Row::of(r))?;
    }
    super::write_atomic(&dir.join("lifelong.csv"), &w.into_inner()?)?;
    let all: Vec<&RunResult> = result.lfrl.iter().chain(&result.generic).collect();
    experiment::write_curves(&dir.join("curves.csv"), &all)?;

    let mut w = writer_with_header(Vec::new(), &FUSION_HEADER)?;
    for chain in &result.chains {
        for generation in &chain.generations {
            w.serialize(FusionRow::of(chain.seed, &generation.published.report, &generation.saved))?;
        }
    }
    super::write_atomic(&dir.join("fusion.csv"), &w.into_inner()?)?;
    super::write_atomic(&dir.join("settings.json"), serde_json::to_string_pretty(settings)?.as_bytes())?;

    let md = markdown(result, settings);
    super::write_atomic(&dir.join("lifelong.md"), md.as_bytes())?;
    Ok(md)
}

fn markdown(result: &Lifelong, settings: &Settings) -> String {
    let mut arenas: Vec<&str> = Vec::new();
    for r in &result.generic {
        if !arenas.contains(&r.arena.as_str()) {
            arenas.push(&r.arena);
        }
    }
    let n_seeds = result.chains.len();
    let mut md = format!(
        "# Lifelong learning (the paper's Fig. 6)\n\n{}, {} environment steps per run; mean ± std over seeds \
         (and robots). LFRL trains each arena from the previous generation's shared model (parameter transfer, \
         exploration from 0.1); generic trains each from scratch.\n\n\
         | arena | start | steps to requirement, LFRL | generic | wall s, LFRL | generic | mean return, LFRL | generic |\n\
         |---|---|---|---|---|---|---|---|\n",
        super::count(n_seeds, "seed"),
        settings.dqn.total_timesteps
    );
    for (k, arena) in arenas.iter().enumerate() {
        let lfrl: Vec<&RunResult> = result.lfrl.iter().filter(|r| r.arena == *arena).collect();
        let generic: Vec<&RunResult> = result.generic.iter().filter(|r| r.arena == *arena).collect();
        let start = if k == 0 { "scratch".to_string() } else { format!("{k}G") };
        let wall = |runs: &[&RunResult]| {
            let v: Vec<f64> = runs.iter().filter_map(|r| r.outcome.requirement_wall_s).collect();
            experiment::mean_std(&v)
                .map_or("-".into(), |(m, s)| format!("{m:.1}{}", experiment::plus_minus(v.len(), format!("{s:.1}"))))
        };
        md.push_str(&format!(
            "| {arena} | {start} | {} | {} | {} | {} | {} | {} |\n",
            experiment::steps_cell(&lfrl),
            experiment::steps_cell(&generic),
            wall(&lfrl),
            wall(&generic),
            experiment::value_cell(&lfrl, RunResult::mean_return),
            experiment::value_cell(&generic, RunResult::mean_return),
        ));
    }
    md.push_str("\nFusion (per seed): ");
    let fits: Vec<String> = result
        .chains
        .iter()
        .flat_map(|c| c.generations.iter().map(move |g| (c.seed, &g.published)))
        .map(|(seed, f)| {
            format!(
                "s{seed} {}G R2 {:.3} agreement {:.0}% {:.1} s",
                f.report.generation,
                f.report.fit.r2,
                100.0 * f.report.fit.action_agreement,
                f.report.seconds
            )
        })
        .collect();
    md.push_str(&fits.join("; "));
    md.push('\n');
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fusion_header_names_the_row_s_fields() {
        let row = FusionRow {
            seed: 1,
            generation: 1,
            file: "shared-1G.st".into(),
            r2: Decimals(0.9),
            mse: Decimals(0.1),
            action_agreement: Decimals(0.8),
            seconds: Decimals(1.0),
            inputs: String::new(),
        };
        assert_eq!(crate::csv_rows::header_of(&row), FUSION_HEADER.join(","));
    }
}
