//! `lfrl lifelong`: the paper's Fig. 6, LFRL against the generic approach.

use std::collections::BTreeSet;
use std::path::Path;

use anyhow::{Context, Result};
use lfrl_cloud::lifelong::{CautiousRow, CautiousSummary, Retention, RetentionRow};
use lfrl_fusion::FusionReport;
use serde::Serialize;

use super::experiment::{self, Common, Lifelong, Partial, Progress, RunResult, Settings, StoreOption};
use crate::args::FusionFlags;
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
    fusion: FusionFlags,
    #[command(flatten)]
    store: StoreOption,
    /// Print the rows of lifelong.csv as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// After training, evaluate every generation greedily, without further training, in every
    /// arena of --envs and in test1..test3, and each private model in its own arena: N navigation
    /// episodes (seeds from the experiment seed, as `lfrl eval --episodes N --seed <seed>`) and N
    /// training-style episodes for the score each. Writes retention.csv and cautious.csv, adds
    /// the table to lifelong.md and stores each generation's evaluation in its store
    /// (evals/<NNNNNN>.json). 0 turns it off. It costs (generations x arenas + privates)
    /// evaluations per seed: with the defaults 4 x 7 + 4 = 32 of 2 x 100 episodes, 4 s per
    /// seed on 2 free cores, 11 s on busy ones (training and fusing take about 100 s).
    #[arg(long, default_value_t = 100, value_name = "N")]
    retention_episodes: usize,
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
    /// Navigation (and score) episodes of the retention evaluation; 0: none.
    retention_episodes: usize,
    /// The arenas generations are evaluated in besides `envs`.
    test_arenas: Vec<lfrl_sim::ArenaSpec>,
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
    if args.retention_episodes > 0 {
        for &seed in &seeds {
            lfrl_cloud::lifelong::retention_config(seed, args.retention_episodes)
                .validate()
                .with_context(|| format!("--retention-episodes {} with seed {seed}", args.retention_episodes))?;
        }
    }
    let test_arenas = TEST_ARENAS.iter().map(|name| super::load_arena(name)).collect::<Result<Vec<_>>>()?;
    args.store.check(&seeds)?;
    let dir = experiment::out_dir(args.common.out.as_deref(), "lifelong", args.common.force)?;
    let store = args.store.base(&dir, &seeds, args.common.force)?;
    Ok(Job {
        envs,
        seeds,
        robots: args.robots,
        settings,
        dir,
        store,
        retention_episodes: args.retention_episodes,
        test_arenas,
        quiet: args.common.quiet,
        json: args.json,
    })
}

/// The built-in test arenas every generation is also evaluated in.
const TEST_ARENAS: [&str; 3] = ["test1", "test2", "test3"];

impl Job {
    fn run(self) -> Result<()> {
        let Job { envs, seeds, robots, settings, dir, store, retention_episodes, test_arenas, quiet, json } = self;
        let runs_total = envs.len() * seeds.len() * (1 + robots) - seeds.len();
        let fusions = (envs.len() * seeds.len()) as u64;
        let steps = settings.dqn.total_timesteps;
        crate::interrupt::install(INTERRUPT)?;
        let progress = Progress::new(runs_total as u64 * steps, fusions, &settings.fusion, quiet);
        let started = std::time::Instant::now();
        let plan = lfrl_cloud::lifelong::Plan { envs, seeds, robots, settings, store, models_dir: dir.join("models") };
        let result = experiment::lifelong(&plan, &progress)?;
        progress.finish();
        // A signal after the loop's last fusion leaves it whole, without its retention.
        let retention_skipped = retention_episodes > 0 && crate::interrupt::requested();
        let partial = experiment::loop_partial(&result, &plan.envs).or_else(|| {
            retention_skipped.then(|| Partial::new("stopped by a signal before the retention evaluation".to_string()))
        });
        let mut report = write_outputs(&dir, &result, &plan, partial.as_ref())?;
        write_curves_picture(&dir.join("curves.png"), &result, &plan.envs, steps, partial.as_ref())?;
        if retention_episodes > 0 && !retention_skipped {
            if !quiet {
                let models: usize = result.chains.iter().map(|c| c.generations.len()).sum();
                eprintln!(
                    "retention: evaluating {} and their privates, {} episodes each",
                    super::count(models, "generation"),
                    retention_episodes
                );
            }
            let retention = lfrl_cloud::lifelong::retention(&plan, &result, &test_arenas, retention_episodes)?;
            report.push_str(&write_retention(&dir, &retention)?);
            super::write_atomic(&dir.join("lifelong.md"), report.as_bytes())?;
        }
        if json {
            let rows: Vec<Row> = result.lfrl.iter().chain(&result.generic).map(Row::of).collect();
            println!("{}", serde_json::to_string_pretty(&rows)?);
        } else {
            print!("{report}");
            println!("{:.0} s; outputs in {}", started.elapsed().as_secs_f64(), dir.display());
        }
        if crate::interrupt::requested() {
            let mut kept = experiment::loop_kept(&result, &plan.envs, &plan.store, &plan.models_dir);
            let written = "lifelong.csv, curves.csv, fusion.csv, lifelong.md and curves.png";
            kept.push_str(&match (&partial, retention_episodes > 0 && !retention_skipped) {
                (Some(partial), _) => format!("; {written} in {} (partial: {})", dir.display(), partial.line()),
                (None, true) => format!("; {written}, retention.csv and cautious.csv in {}", dir.display()),
                (None, false) => format!("; {written} in {}", dir.display()),
            });
            if retention_skipped {
                kept.push_str("; no retention evaluation");
            }
            return Err(crate::interrupt::Interrupted(format!("kept {kept}")).into());
        }
        Ok(())
    }
}

/// What `--help` of `lfrl lifelong` and `lfrl reproduce` says of Ctrl-C.
pub const INTERRUPT_HELP: &str = "Ctrl-C or SIGTERM stops the experiment and keeps what finished: the training runs in \
progress end at their current step and are dropped (in the lifelong loop with their round), a fusion ends after its \
current epoch and publishes the best student so far; no run starts after it. The stored generations, the models and \
the finished runs are kept, and the tables, Markdown and pictures are written for them, labelled \"partial\". Exit \
code 130. A second Ctrl-C exits at once.";

/// What the first Ctrl-C or SIGTERM does to `lfrl lifelong` and `lfrl reproduce`.
pub const INTERRUPT: &str = "stopping the experiment: the training runs in progress end at their current step and \
                             are dropped, a fusion after its current epoch";

/// Draw `curves.csv` as the paper's Fig. 6 into `path` (PNG): a panel per arena of `envs`, in
/// their order, generic in blue and LFRL in red; the title says what `partial` left out.
pub fn write_curves_picture(
    path: &Path,
    result: &Lifelong,
    envs: &[lfrl_sim::ArenaSpec],
    budget: u64,
    partial: Option<&Partial>,
) -> Result<()> {
    let arenas: Vec<(String, Option<f32>)> = envs.iter().map(|a| (a.name.clone(), a.score_requirement)).collect();
    let runs = result
        .generic
        .iter()
        .map(|r| (GENERIC, r))
        .chain(result.lfrl.iter().map(|r| (LFRL, r)))
        .map(|(approach, r)| (approach, r.arena.as_str(), r.curve.as_slice()));
    let mut picture = curves_picture(&arenas, budget, result.chains.len(), runs);
    if let Some(partial) = partial {
        picture.title = partial.title(&picture.title);
    }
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
const FUSION_HEADER: [&str; 9] =
    ["seed", "generation", "file", "r2", "mse", "action_agreement", "seconds", "inputs", "stopped_at_epoch"];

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
    /// The epoch after which a signal stopped the distillation (empty: it ran to its end).
    stopped_at_epoch: Option<usize>,
}

impl FusionRow {
    fn of(seed: u64, r: &FusionReport, path: &Path, stopped_at_epoch: Option<usize>) -> FusionRow {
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

/// Write `lifelong.csv`, `curves.csv`, `fusion.csv`, `settings.json` and `lifelong.md` of `plan`'s
/// `result`, the Markdown labelled with what `partial` left out; return the Markdown
/// (`curves.png` is drawn by [`write_curves_picture`]).
pub fn write_outputs(
    dir: &Path,
    result: &Lifelong,
    plan: &lfrl_cloud::lifelong::Plan,
    partial: Option<&Partial>,
) -> Result<String> {
    let settings = &plan.settings;
    let mut w = writer_with_header(Vec::new(), &LIFELONG_HEADER)?;
    for r in result.lfrl.iter().chain(&result.generic) {
        w.serialize(Row::of(r))?;
    }
    super::write_atomic(&dir.join("lifelong.csv"), &w.into_inner()?)?;
    let all: Vec<&RunResult> = result.lfrl.iter().chain(&result.generic).collect();
    experiment::write_curves(&dir.join("curves.csv"), &all)?;

    let mut w = writer_with_header(Vec::new(), &FUSION_HEADER)?;
    for chain in &result.chains {
        for generation in &chain.generations {
            let report = &generation.published.report;
            w.serialize(FusionRow::of(chain.seed, report, &generation.saved, generation.stopped_at_epoch))?;
        }
    }
    super::write_atomic(&dir.join("fusion.csv"), &w.into_inner()?)?;
    super::write_atomic(&dir.join("settings.json"), serde_json::to_string_pretty(settings)?.as_bytes())?;

    let md = markdown(result, &plan.envs, settings, partial);
    super::write_atomic(&dir.join("lifelong.md"), md.as_bytes())?;
    Ok(md)
}

/// Columns of `lifelong.csv`.
const LIFELONG_HEADER: [&str; 10] = [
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

/// `lifelong.md`: a row per arena of `envs` (those a signal left out say "not run").
fn markdown(result: &Lifelong, envs: &[lfrl_sim::ArenaSpec], settings: &Settings, partial: Option<&Partial>) -> String {
    let mut arenas: Vec<&str> = Vec::new();
    for arena in envs {
        if !arenas.contains(&arena.name.as_str()) {
            arenas.push(&arena.name);
        }
    }
    let n_seeds = result.chains.len();
    let mut md = format!(
        "# Lifelong learning (the paper's Fig. 6)\n\n{}{}, {} environment steps per run; mean ± std over seeds \
         (and robots). LFRL trains each arena from the previous generation's shared model (parameter transfer, \
         exploration from 0.1); generic trains each from scratch.\n\n\
         | arena | start | steps to requirement, LFRL | generic | wall s, LFRL | generic | mean return, LFRL | generic |\n\
         |---|---|---|---|---|---|---|---|\n",
        partial.map_or(String::new(), Partial::markdown),
        super::count(n_seeds, "seed"),
        settings.dqn.total_timesteps
    );
    for (k, arena) in arenas.iter().enumerate() {
        let lfrl: Vec<&RunResult> = result.lfrl.iter().filter(|r| r.arena == *arena).collect();
        let generic: Vec<&RunResult> = result.generic.iter().filter(|r| r.arena == *arena).collect();
        let start = if k == 0 { "scratch".to_string() } else { format!("{k}G") };
        let wall = |runs: &[&RunResult]| {
            if runs.is_empty() {
                return experiment::NOT_RUN.to_string();
            }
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
        .flat_map(|c| c.generations.iter().map(move |g| (c.seed, g)))
        .map(|(seed, g)| {
            let f = &g.published;
            let stopped = g
                .stopped_at_epoch
                .map_or(String::new(), |e| format!(" (stopped by a signal after epoch {e}: the best student so far)"));
            format!(
                "s{seed} {}G R2 {:.3} agreement {:.0}% {:.1} s{stopped}",
                f.report.generation,
                f.report.fit.r2,
                100.0 * f.report.fit.action_agreement,
                f.report.seconds
            )
        })
        .collect();
    md.push_str(if fits.is_empty() { "none" } else { "" });
    md.push_str(&fits.join("; "));
    md.push('\n');
    md
}

/// Columns of `retention.csv`.
const RETENTION_HEADER: [&str; 9] =
    ["generation", "seed", "model", "arena", "success_rate", "collision_rate", "timeout_rate", "spl", "mean_score"];

/// A row of `retention.csv`: one model of one seed evaluated in one arena.
#[derive(Serialize)]
struct RetentionCsvRow<'a> {
    /// For a private model, the generation that fused it.
    generation: u32,
    seed: u64,
    /// `2G` or `private-<arena>-r<robot>`.
    model: &'a str,
    arena: &'a str,
    success_rate: Decimals<4>,
    collision_rate: Decimals<4>,
    timeout_rate: Decimals<4>,
    spl: Decimals<4>,
    mean_score: Decimals<2>,
}

impl<'a> RetentionCsvRow<'a> {
    fn of(row: &'a RetentionRow) -> Self {
        let r = &row.report;
        RetentionCsvRow {
            generation: row.generation,
            seed: row.seed,
            model: &row.model,
            arena: &r.env,
            success_rate: Decimals(r.success_rate),
            collision_rate: Decimals(r.collision_rate),
            timeout_rate: Decimals(r.timeout_rate),
            spl: Decimals(r.spl),
            mean_score: Decimals(r.mean_score),
        }
    }
}

/// Columns of `cautious.csv`.
const CAUTIOUS_HEADER: [&str; 10] = [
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

/// A row of `cautious.csv`: a generation against the input that stands for one arena.
#[derive(Serialize)]
struct CautiousCsvRow<'a> {
    generation: u32,
    seed: u64,
    arena: &'a str,
    input: &'a str,
    success_rate: Decimals<4>,
    input_success_rate: Decimals<4>,
    collision_rate: Decimals<4>,
    input_collision_rate: Decimals<4>,
    timeout_rate: Decimals<4>,
    input_timeout_rate: Decimals<4>,
}

impl<'a> CautiousCsvRow<'a> {
    fn of(r: &'a CautiousRow) -> Self {
        CautiousCsvRow {
            generation: r.generation,
            seed: r.seed,
            arena: &r.arena,
            input: &r.input,
            success_rate: Decimals(r.success_rate),
            input_success_rate: Decimals(r.input_success_rate),
            collision_rate: Decimals(r.collision_rate),
            input_collision_rate: Decimals(r.input_collision_rate),
            timeout_rate: Decimals(r.timeout_rate),
            input_timeout_rate: Decimals(r.input_timeout_rate),
        }
    }
}

/// Write `retention.csv` and `cautious.csv`; return the Markdown section of `lifelong.md`.
fn write_retention(dir: &Path, retention: &Retention) -> Result<String> {
    let mut w = writer_with_header(Vec::new(), &RETENTION_HEADER)?;
    for row in &retention.rows {
        w.serialize(RetentionCsvRow::of(row))?;
    }
    super::write_atomic(&dir.join("retention.csv"), &w.into_inner()?)?;
    let cautious = lfrl_cloud::lifelong::cautious(&retention.rows);
    let mut w = writer_with_header(Vec::new(), &CAUTIOUS_HEADER)?;
    for row in &cautious {
        w.serialize(CautiousCsvRow::of(row))?;
    }
    super::write_atomic(&dir.join("cautious.csv"), &w.into_inner()?)?;
    Ok(retention_markdown(retention, &lfrl_cloud::lifelong::cautious_summary(&cautious)))
}

/// The retention table (rows: generations, then privates; columns: arenas; cells success /
/// collision % averaged over seeds), the cautious lines and the evaluation's time.
fn retention_markdown(retention: &Retention, cautious: &[CautiousSummary]) -> String {
    let seeds: BTreeSet<u64> = retention.rows.iter().map(|r| r.seed).collect();
    let mut md = format!(
        "\n## Retention\n\nEvery generation evaluated greedily, without further training, in every arena, and each \
         private model in its own arena (what the generations were to retain): success / collision rate, % of {} \
         navigation episodes per model and arena (seeds from the experiment seed), mean over {}. Every figure, with \
         timeouts, SPL and score, is in retention.csv.\n\n| model | {} |\n|---|{}\n",
        retention.episodes,
        super::count(seeds.len(), "seed"),
        retention.arenas.join(" | "),
        "---|".repeat(retention.arenas.len())
    );
    let mut models: Vec<(bool, u32, &str)> = Vec::new();
    for row in &retention.rows {
        let key = (row.is_private(), row.generation, row.model.as_str());
        if !models.contains(&key) {
            models.push(key);
        }
    }
    models.sort();
    for (private, generation, model) in models {
        let cells: Vec<String> = retention
            .arenas
            .iter()
            .map(|arena| {
                let here: Vec<&RetentionRow> = retention
                    .rows
                    .iter()
                    .filter(|r| {
                        r.is_private() == private
                            && r.generation == generation
                            && r.model == model
                            && r.report.env == *arena
                    })
                    .collect();
                let success = experiment::mean_std(&here.iter().map(|r| r.report.success_rate).collect::<Vec<_>>());
                let collision = experiment::mean_std(&here.iter().map(|r| r.report.collision_rate).collect::<Vec<_>>());
                match (success, collision) {
                    (Some((s, _)), Some((c, _))) => format!("{:.0} / {:.0}", 100.0 * s, 100.0 * c),
                    _ => "-".to_string(),
                }
            })
            .collect();
        md.push_str(&format!("| {model} | {} |\n", cells.join(" | ")));
    }
    md.push_str(
        "\nCautious (the paper: the shared model \"will not make serious mistakes\" but is not the best): each \
         generation's collision rate in the arenas of its inputs against the input that stands for each (a private \
         fused into it in its own arena, the previous generation in the arenas before), mean over arenas and seeds; \
         per arena in cautious.csv.\n\n",
    );
    let percent = |(own, inputs): (f64, f64)| format!("{:.1}% vs {:.1}%", 100.0 * own, 100.0 * inputs);
    for summary in cautious {
        md.push_str(&format!(
            "- {}G: collisions {} ({}): {}; timeouts {}; success {}\n",
            summary.generation,
            percent(summary.collision_rate),
            summary.inputs.join(", "),
            if summary.is_cautious() { "cautious" } else { "not cautious" },
            percent(summary.timeout_rate),
            percent(summary.success_rate),
        ));
    }
    md.push_str(&format!(
        "\nRetention evaluation: {} ({} navigation + {} score episodes each) in {:.1} s.\n",
        super::count(retention.rows.len(), "evaluation"),
        retention.episodes,
        retention.episodes,
        retention.seconds
    ));
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_retention_headers_name_the_rows_fields() {
        let row = RetentionRow {
            generation: 1,
            seed: 1,
            model: "1G".into(),
            report: lfrl_rl::EvalReport {
                env: "env1".into(),
                episodes: 1,
                success_rate: 1.0,
                collision_rate: 0.0,
                timeout_rate: 0.0,
                mean_steps_to_goal: Some(10.0),
                spl: 0.9,
                mean_score: 100.0,
                score_episodes: 1,
                seed: 1,
            },
        };
        assert_eq!(crate::csv_rows::header_of(&RetentionCsvRow::of(&row)), RETENTION_HEADER.join(","));
        let cautious = lfrl_cloud::lifelong::cautious(&[row]);
        assert!(cautious.is_empty(), "1G without its private has no input to meet");
        let cautious = CautiousRow {
            generation: 1,
            seed: 1,
            arena: "env1".into(),
            input: "private-env1-r0".into(),
            success_rate: 1.0,
            input_success_rate: 1.0,
            collision_rate: 0.0,
            input_collision_rate: 0.0,
            timeout_rate: 0.0,
            input_timeout_rate: 0.0,
        };
        assert_eq!(crate::csv_rows::header_of(&CautiousCsvRow::of(&cautious)), CAUTIOUS_HEADER.join(","));
    }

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
            stopped_at_epoch: Some(3),
        };
        assert_eq!(crate::csv_rows::header_of(&row), FUSION_HEADER.join(","));
    }

    #[test]
    fn the_lifelong_header_names_the_row_s_fields() {
        let row = Row {
            arena: "env1".into(),
            approach: "lfrl".into(),
            seed: 1,
            steps_to_requirement: None,
            mean_return: Some(1.0),
            robot: 0,
            wall_s_to_requirement: None,
            last5_return: None,
            env_steps: 10,
            init: None,
        };
        assert_eq!(crate::csv_rows::header_of(&row), LIFELONG_HEADER.join(","));
    }
}
