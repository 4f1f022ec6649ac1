//! `lfrl reproduce table1|transfer`: the paper's Table 1 and Fig. 8.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use lfrl_rl::ModelFile;
use lfrl_sim::ArenaSpec;
use serde::Serialize;

use super::experiment::{self, Common, Partial, Progress, Run, RunResult, Settings, StoreOption};
use crate::args::FusionFlags;
use crate::csv_rows::writer_with_header;
use crate::plot::curves::{Approach, CurvesPicture, Panel, Run as CurveRun};
use crate::plot::table::Table1Picture;
use crate::plot::{self, Format};

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    experiment: Experiment,
}

#[derive(clap::Subcommand)]
enum Experiment {
    /// Table 1: generic models 1-4 and the shared 4G model, each transferred into the test
    /// arenas, against training from scratch.
    #[command(after_help = super::lifelong::INTERRUPT_HELP)]
    Table1(Table1Args),
    /// Fig. 8: training from scratch vs parameter transfer vs feature extractor, over seeds.
    #[command(after_help = super::lifelong::INTERRUPT_HELP)]
    Transfer(TransferArgs),
}

#[derive(clap::Args)]
struct Table1Args {
    #[command(flatten)]
    common: Common,
    /// Training arenas of the generic models and the lifelong loop that makes the shared model.
    #[arg(long, value_name = "ARENA,..", value_delimiter = ',', default_value = "env1,env2,env3,env4")]
    envs: Vec<String>,
    /// Test arenas the models are transferred into.
    #[arg(long, value_name = "ARENA,..", value_delimiter = ',', default_value = "test1,test2,test3")]
    tests: Vec<String>,
    /// Environment steps of each training-arena run (generic models, lifelong loop).
    #[arg(long, default_value_t = 100_000, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    steps: u64,
    /// Environment steps of each test-arena run (the default training budget, at which the
    /// test arenas' requirements were set); "not met" means not within these.
    #[arg(long, default_value_t = 250_000, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    test_steps: u64,
    #[command(flatten)]
    fusion: FusionFlags,
    #[command(flatten)]
    store: StoreOption,
}

#[derive(clap::Args)]
struct TransferArgs {
    #[command(flatten)]
    common: Common,
    /// The test arena.
    #[arg(long, default_value = "test3", value_name = "ARENA")]
    env: String,
    /// Shared model to transfer; default: run the lifelong loop over --envs (first seed) for 4G.
    #[arg(long, value_name = "FILE.st")]
    from: Option<PathBuf>,
    /// Training arenas of the lifelong loop (without --from).
    #[arg(long, value_name = "ARENA,..", value_delimiter = ',', default_value = "env1,env2,env3,env4")]
    envs: Vec<String>,
    /// Environment steps of each lifelong run (without --from).
    #[arg(long, default_value_t = 100_000, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    steps: u64,
    /// Environment steps of each test-arena run.
    #[arg(long, default_value_t = 250_000, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    test_steps: u64,
    #[command(flatten)]
    fusion: FusionFlags,
    #[command(flatten)]
    store: StoreOption,
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// An experiment with every input read and checked and its folder made.
enum Job {
    Table1(Table1Job),
    Transfer(TransferJob),
}

/// `lfrl reproduce`'s flags as a [`Job`].
fn job(args: &Args) -> Result<Job> {
    Ok(match &args.experiment {
        Experiment::Table1(a) => Job::Table1(table1_job(a)?),
        Experiment::Transfer(a) => Job::Transfer(transfer_job(a)?),
    })
}

impl Job {
    fn run(self) -> Result<()> {
        match self {
            Job::Table1(job) => job.run(),
            Job::Transfer(job) => job.run(),
        }
    }
}

/// A row of `table1.csv`.
#[derive(Serialize)]
struct Table1Row {
    model: String,
    arena: String,
    seed: u64,
    steps_to_requirement: Option<u64>,
    /// Wall seconds to the requirement (empty when not met).
    wall_s: Option<f64>,
    mean_score: Option<f64>,
    last5_score: Option<f64>,
    sim_s_to_requirement: Option<f64>,
    env_steps: u64,
    wall_s_total: f64,
}

impl Table1Row {
    fn of(r: &RunResult) -> Table1Row {
        Table1Row {
            model: r.approach.clone(),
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

/// `reproduce table1` with its arenas loaded, its settings checked and its folder made.
struct Table1Job {
    /// Training arenas (generic models, lifelong loop).
    envs: Vec<ArenaSpec>,
    /// Test arenas.
    tests: Vec<ArenaSpec>,
    /// `--envs` and `--tests` as given, for the report.
    env_names: Vec<String>,
    test_names: Vec<String>,
    seeds: Vec<u64>,
    /// Runs in the training arenas (`--steps`).
    settings: Settings,
    /// Runs in the test arenas (`--test-steps`).
    test_settings: Settings,
    dir: PathBuf,
    /// The lifelong loop's stores' base address (seed n's store is `<store>/seed-<n>`).
    store: String,
    quiet: bool,
}

fn table1_job(args: &Table1Args) -> Result<Table1Job> {
    let c = &args.common;
    let envs = args.envs.iter().map(|n| super::load_arena(n)).collect::<Result<Vec<_>>>()?;
    let tests = args.tests.iter().map(|n| super::load_arena(n)).collect::<Result<Vec<_>>>()?;
    let fusion = args.fusion.config()?;
    let runs_per_seed = (envs.len() * 2).saturating_sub(1) + tests.len() * (envs.len() + 2);
    let seeds = experiment::seeds(c.seed, c.seeds, runs_per_seed, fusion.seed)?;
    let settings = Settings::new(args.steps, fusion, c.threads);
    let test_settings = Settings::new(args.test_steps, settings.fusion.clone(), c.threads);
    args.store.check(&seeds)?;
    let dir = experiment::out_dir(c.out.as_deref(), "table1", c.force)?;
    let store = args.store.base(&dir, &seeds, c.force)?;
    Ok(Table1Job {
        envs,
        tests,
        env_names: args.envs.clone(),
        test_names: args.tests.clone(),
        seeds,
        settings,
        test_settings,
        dir,
        store,
        quiet: c.quiet,
    })
}

impl Table1Job {
    /// Environment steps of each training-arena run.
    fn steps(&self) -> u64 {
        self.settings.dqn.total_timesteps
    }

    /// Environment steps of each test-arena run.
    fn test_steps(&self) -> u64 {
        self.test_settings.dqn.total_timesteps
    }

    fn run(self) -> Result<()> {
        let Table1Job { envs, tests, seeds, settings, test_settings, dir, store, .. } = &self;
        let started = std::time::Instant::now();

        let lifelong_runs = (envs.len() * seeds.len() * 2 - seeds.len()) as u64;
        let test_runs = (tests.len() * seeds.len() * (envs.len() + 2)) as u64;
        let fusions = (envs.len() * seeds.len()) as u64;
        let progress = Progress::new(
            lifelong_runs * self.steps() + test_runs * self.test_steps(),
            fusions,
            &settings.fusion,
            self.quiet,
        );
        let plan = lfrl_cloud::lifelong::Plan {
            envs: envs.clone(),
            seeds: seeds.clone(),
            robots: 1,
            settings: settings.clone(),
            store: store.clone(),
            models_dir: dir.join("models"),
        };
        crate::interrupt::install(super::lifelong::INTERRUPT)?;
        let lifelong = experiment::lifelong(&plan, &progress)?;
        let loop_partial = experiment::loop_partial(&lifelong, envs);
        super::lifelong::write_outputs(dir, &lifelong, &plan, loop_partial.as_ref())?;
        super::lifelong::write_curves_picture(
            &dir.join("curves.png"),
            &lifelong,
            envs,
            self.steps(),
            loop_partial.as_ref(),
        )?;

        // Generic model k of seed s, the shared model of seed s, or nothing, into every test arena;
        // none once a signal came.
        let mut runs = Vec::new();
        for test in tests.iter().filter(|_| !crate::interrupt::requested()) {
            for &seed in seeds {
                for (k, env) in envs.iter().enumerate() {
                    let generic = lifelong
                        .generic
                        .iter()
                        .find(|r| r.seed == seed && r.arena == env.name)
                        .expect("a generic run per env and seed");
                    let name = format!("generic-{}-s{seed}.st", env.name);
                    let request = test_settings.transfer_params(test, seed, &generic.outcome.model, &name);
                    runs.push(Run { approach: format!("generic{}", k + 1), seed, robot: 0, request });
                }
                let chain = lifelong.chains.iter().find(|ch| ch.seed == seed).expect("a chain per seed");
                let shared = chain.generations.last().expect("at least one generation");
                let name = experiment::file_name(&shared.saved);
                let request = test_settings.transfer_params(test, seed, &shared.published.model, &name);
                runs.push(Run { approach: "shared".into(), seed, robot: 0, request });
                runs.push(Run {
                    approach: "scratch".into(),
                    seed,
                    robot: 0,
                    request: test_settings.scratch(test, seed),
                });
            }
        }
        let planned = tests.len() * seeds.len() * (envs.len() + 2);
        let mut results = Vec::new();
        if !runs.is_empty() {
            progress.stage("tests", format!("{} transfer runs in {}", runs.len(), self.test_names.join(", ")));
            results = experiment::run_batch(runs, test_settings.threads, &progress)?;
        }
        progress.finish();
        // A run a signal cut short is dropped: the table holds whole runs only.
        results.retain(|r| !r.stopped);
        let partial = match &loop_partial {
            Some(partial) => Some(Partial {
                what: format!("{} in the lifelong loop", partial.what),
                details: [partial.details.clone(), vec!["no test run".to_string()]].concat(),
            }),
            None if results.len() < planned => {
                let what = format!("stopped by a signal after {} of {planned} test runs", results.len());
                let dropped = planned - results.len();
                Some(Partial {
                    what,
                    details: vec![format!(
                        "{} cut short or not started {} dropped; a cell without runs says \"{}\"",
                        super::count(dropped, "run"),
                        if dropped == 1 { "is" } else { "are" },
                        experiment::NOT_RUN
                    )],
                })
            }
            None => None,
        };

        let mut w = writer_with_header(Vec::new(), &TABLE1_HEADER)?;
        for r in &results {
            w.serialize(Table1Row::of(r))?;
        }
        super::write_atomic(&dir.join("table1.csv"), &w.into_inner()?)?;
        let refs: Vec<&RunResult> = results.iter().collect();
        experiment::write_curves(&dir.join("curves-tests.csv"), &refs)?;
        let mut models: Vec<String> = (1..=envs.len()).map(|k| format!("generic{k}")).collect();
        models.extend(["shared".to_string(), "scratch".to_string()]);
        let test_names: Vec<String> = tests.iter().map(|t| t.name.clone()).collect();
        let md = table1_markdown(&results, &models, &test_names, &self, &lifelong, partial.as_ref());
        super::write_atomic(&dir.join("table1.md"), md.as_bytes())?;
        let mut picture = table1_picture(seeds.len(), self.test_steps(), test_names, models, |test, model| {
            results
                .iter()
                .filter(|r| r.approach == model && r.arena == test)
                .map(RunResult::steps_to_requirement)
                .collect()
        });
        if let Some(partial) = &partial {
            picture.title = partial.title(&picture.title);
        }
        let png = plot::render(&picture, Format::Png).context("cannot draw table1.png")?;
        super::write_atomic(&dir.join("table1.png"), &png)?;
        print!("{md}");
        println!("{:.0} s; outputs in {}", started.elapsed().as_secs_f64(), dir.display());
        if crate::interrupt::requested() {
            let kept = experiment::loop_kept(&lifelong, envs, store, &plan.models_dir);
            let written = "table1.csv, table1.md, table1.png, curves-tests.csv and the lifelong loop's files";
            let label = partial.as_ref().map_or(String::new(), |p| format!(" (partial: {})", p.line()));
            return Err(crate::interrupt::Interrupted(format!(
                "kept {kept}; {} of {planned} test runs; {written} in {}{label}",
                results.len(),
                dir.display()
            ))
            .into());
        }
        Ok(())
    }
}

/// Columns of `table1.csv`.
const TABLE1_HEADER: [&str; 10] = [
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

fn table1_markdown(
    results: &[RunResult],
    models: &[String],
    tests: &[String],
    job: &Table1Job,
    lifelong: &experiment::Lifelong,
    partial: Option<&Partial>,
) -> String {
    let runs = |model: &str, test: &str| -> Vec<&RunResult> {
        results.iter().filter(|r| r.approach == model && r.arena == test).collect()
    };
    let mut md = format!(
        "# Table 1: transfer into the test arenas\n\n{}\
         Generic model k: trained from scratch in {} ({} steps). Shared: the {}G model of the lifelong loop \
         over the same arenas. Each is transferred by parameters (exploration from 0.1) into every test arena for \
         {} steps; scratch trains from random parameters (exploration from 1.0). Mean ± std over {} ({}). \
         Requirement: 5 consecutive episodes at or above the arena's score requirement; \"not met\" = not \
         within the budget (the paper's \"> 3h\").\n\n",
        partial.map_or(String::new(), Partial::markdown),
        job.env_names.join(", "),
        job.steps(),
        job.env_names.len(),
        job.test_steps(),
        super::count(job.seeds.len(), "seed"),
        job.seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
    );
    let header = |title: &str| {
        let mut h = format!("| {title} |");
        let mut sep = "|---|".to_string();
        for t in tests {
            h.push_str(&format!(" {t} |"));
            sep.push_str("---|");
        }
        format!("{h}\n{sep}\n")
    };
    type Cell<'a> = &'a dyn Fn(&[&RunResult]) -> String;
    let sections: [(&str, Cell); 5] = [
        ("Steps to meet the requirement", &|r| experiment::steps_cell(r)),
        ("Simulated time to requirement (min)", &|r| {
            let v: Vec<f64> = r.iter().filter_map(|r| r.sim_s_to_requirement()).map(|s| s / 60.0).collect();
            cell_met(&v, r.len(), 1)
        }),
        ("Wall time to requirement (s)", &|r| {
            let v: Vec<f64> = r.iter().filter_map(|r| r.outcome.requirement_wall_s).collect();
            cell_met(&v, r.len(), 1)
        }),
        ("Average score", &|r| experiment::value_cell(r, RunResult::mean_return)),
        ("Average of the last five scores", &|r| experiment::value_cell(r, RunResult::last5_return)),
    ];
    for (title, cell) in sections {
        md.push_str(&format!("## {title}\n\n"));
        md.push_str(&header("model"));
        for model in models {
            md.push_str(&format!("| {model} |"));
            for t in tests {
                let here = runs(model, t);
                md.push_str(&format!(" {}{} |", cell(&here), seeds_note(here.len(), job.seeds.len())));
            }
            md.push('\n');
        }
        md.push('\n');
    }

    md.push_str("## Ranking of the transferred models\n\nBy mean steps to requirement, a run that did not meet it counted as the budget (lower is better):\n\n");
    // The mean of a model's runs in a test arena, `None` for no runs (a run a signal left out).
    let mean_steps = |model: &str, test: &str| {
        let r = runs(model, test);
        experiment::mean(r.iter().map(|r| r.steps_or_budget() as f64))
    };
    for t in tests {
        let mut ranked: Vec<(f64, &str)> =
            models.iter().filter(|m| *m != "scratch").filter_map(|m| Some((mean_steps(m, t)?, m.as_str()))).collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
        let scratch =
            mean_steps("scratch", t).map_or(experiment::NOT_RUN.to_string(), |m| experiment::rounded(m).to_string());
        if ranked.is_empty() {
            md.push_str(&format!("- {t}: no transferred model's run finished; scratch {scratch}\n"));
            continue;
        }
        md.push_str(&format!(
            "- {t}: shared ranks {} of {}; {}; scratch {scratch}\n",
            rank_of(&ranked, "shared"),
            ranked.len(),
            ranking_text(&ranked),
        ));
    }
    md.push_str("\n## Fusion of the shared models\n\n| seed | generation | R2 | action agreement | seconds |\n|---|---|---|---|---|\n");
    for chain in &lifelong.chains {
        for f in chain.generations.iter().map(|g| &g.published) {
            md.push_str(&format!(
                "| {} | {}G | {:.3} | {:.1}% | {:.1} |\n",
                chain.seed,
                f.report.generation,
                f.report.fit.r2,
                100.0 * f.report.fit.action_agreement,
                f.report.seconds
            ));
        }
    }
    md
}

/// ` (2 of 3 seeds)` after a cell of a run a signal stopped, whose cells have runs of fewer
/// seeds than planned; nothing when they are all there, or none is.
fn seeds_note(runs: usize, seeds: usize) -> String {
    if runs == 0 || runs >= seeds { String::new() } else { format!(" ({runs} of {seeds} seeds)") }
}

/// `12.3 ± 4.5` over the runs that met the requirement, with `(k/n met)` or `not met`;
/// [`experiment::NOT_RUN`] for no runs.
fn cell_met(values: &[f64], n: usize, decimals: usize) -> String {
    if n == 0 {
        return experiment::NOT_RUN.to_string();
    }
    match experiment::mean_std(values) {
        None => "not met".into(),
        Some((m, s)) if values.len() == n => {
            format!("{m:.decimals$}{}", experiment::plus_minus(values.len(), format!("{s:.decimals$}")))
        }
        Some((m, s)) => format!(
            "{m:.decimals$}{} ({}/{n} met)",
            experiment::plus_minus(values.len(), format!("{s:.decimals$}")),
            values.len()
        ),
    }
}

/// A row of `transfer.csv`.
#[derive(Serialize)]
struct TransferRow {
    approach: String,
    arena: String,
    seed: u64,
    steps_to_requirement: Option<u64>,
    wall_s: Option<f64>,
    mean_return: Option<f64>,
    last5_return: Option<f64>,
}

/// `reproduce transfer` with its arenas and shared model loaded, its settings checked and its
/// folder made.
struct TransferJob {
    /// The test arena.
    test: ArenaSpec,
    seeds: Vec<u64>,
    /// Runs in the test arena (`--test-steps`).
    settings: Settings,
    shared: SharedSource,
    dir: PathBuf,
    quiet: bool,
    /// Printed before the work starts.
    warnings: Vec<String>,
}

/// The shared model `reproduce transfer` transfers.
enum SharedSource {
    /// `--from`, read and checked.
    Given { model: ModelFile, name: String },
    /// The last of the lifelong loop over these arenas from `seed`, with these settings (`--steps`).
    Lifelong { envs: Vec<ArenaSpec>, seed: u64, settings: Settings, store: String },
}

fn transfer_job(args: &TransferArgs) -> Result<TransferJob> {
    let c = &args.common;
    let test = super::load_arena(&args.env)?;
    let fusion = args.fusion.config()?;
    let seeds = experiment::seeds(c.seed, c.seeds, 3, fusion.seed)?;
    let settings = Settings::new(args.test_steps, fusion, c.threads);
    let mut warnings = Vec::new();
    // A given shared model is checked before the output folder is made.
    if args.from.is_some()
        && let Some(store) = &args.store.store
    {
        bail!("--store {store} is where the lifelong loop keeps its models; with --from there is no loop");
    }
    let mut shared = match &args.from {
        Some(path) => {
            let (model, name) = (super::load_model(path, &settings.sim)?, path.display().to_string());
            check_plain(&model, &name)?;
            if super::kind(&model) != Some("shared") {
                warnings.push(format!(
                    "--from {name} is not a fused model; it is transferred as the shared model all the same"
                ));
            }
            SharedSource::Given { model, name }
        }
        None => SharedSource::Lifelong {
            envs: args.envs.iter().map(|n| super::load_arena(n)).collect::<Result<Vec<_>>>()?,
            seed: c.seed,
            settings: Settings::new(args.steps, settings.fusion.clone(), c.threads),
            store: String::new(), // in the output folder by default, set once it is made
        },
    };
    args.store.check(&[c.seed])?;
    let dir = experiment::out_dir(c.out.as_deref(), "transfer", c.force)?;
    if let SharedSource::Lifelong { store, .. } = &mut shared {
        *store = args.store.base(&dir, &[c.seed], c.force)?;
    }
    Ok(TransferJob { test, seeds, settings, shared, dir, quiet: c.quiet, warnings })
}

impl TransferJob {
    fn run(self) -> Result<()> {
        let TransferJob { test, seeds, settings, shared, dir, quiet, warnings } = self;
        for warning in &warnings {
            eprintln!("warning: {warning}");
        }
        let started = std::time::Instant::now();
        let test_steps = settings.dqn.total_timesteps;
        let mut total = 3 * seeds.len() as u64 * test_steps;
        let fusions = match &shared {
            SharedSource::Given { .. } => 0,
            SharedSource::Lifelong { envs, settings, .. } => {
                total += (envs.len() * 2).saturating_sub(1) as u64 * settings.dqn.total_timesteps;
                envs.len() as u64
            }
        };
        crate::interrupt::install(super::lifelong::INTERRUPT)?;
        let progress = Progress::new(total, fusions, &settings.fusion, quiet);

        // The shared model (none when a signal stopped the loop before 1G), and what a signal
        // left of the loop.
        let (shared, shared_name, loop_partial, loop_kept) = match shared {
            SharedSource::Given { model, name } => (Some(model), name, None, None),
            SharedSource::Lifelong { envs, seed, settings: lifelong_settings, store } => {
                let plan = lfrl_cloud::lifelong::Plan {
                    envs,
                    seeds: vec![seed],
                    robots: 1,
                    settings: lifelong_settings,
                    store,
                    models_dir: dir.join("models"),
                };
                let chain = experiment::lifelong(&plan, &progress)?;
                let partial = experiment::loop_partial(&chain, &plan.envs);
                super::lifelong::write_outputs(&dir, &chain, &plan, partial.as_ref())?;
                let budget = plan.settings.dqn.total_timesteps;
                let picture = dir.join("curves.png");
                super::lifelong::write_curves_picture(&picture, &chain, &plan.envs, budget, partial.as_ref())?;
                let kept = experiment::loop_kept(&chain, &plan.envs, &plan.store, &plan.models_dir);
                match chain.chains[0].generations.last() {
                    Some(last) => {
                        let name = last.saved.display().to_string();
                        (Some(last.published.model.clone()), name, partial, Some(kept))
                    }
                    None => (None, "none".to_string(), partial, Some(kept)),
                }
            }
        };
        if let Some(shared) = &shared {
            check_plain(shared, &shared_name)?;
        }

        // No run starts once a signal came.
        let mut runs = Vec::new();
        if let Some(shared) = shared.filter(|_| !crate::interrupt::requested()) {
            for &seed in &seeds {
                runs.push(Run { approach: "scratch".into(), seed, robot: 0, request: settings.scratch(&test, seed) });
                let request = settings.transfer_params(&test, seed, &shared, &shared_name);
                runs.push(Run { approach: "params".into(), seed, robot: 0, request });
                let request = settings.transfer_features(&test, seed, &shared, &shared_name);
                runs.push(Run { approach: "features".into(), seed, robot: 0, request });
            }
        }
        let planned = 3 * seeds.len();
        let mut results = Vec::new();
        if !runs.is_empty() {
            progress.stage(
                &test.name,
                format!("{} runs: scratch, params, features x {}", runs.len(), super::count(seeds.len(), "seed")),
            );
            results = experiment::run_batch(runs, settings.threads, &progress)?;
        }
        progress.finish();
        // A run a signal cut short is dropped: the table holds whole runs only.
        results.retain(|r| !r.stopped);
        let partial = match &loop_partial {
            Some(partial) => Some(Partial {
                what: format!("{} in the lifelong loop", partial.what),
                details: [partial.details.clone(), vec!["no transfer run".to_string()]].concat(),
            }),
            None if results.len() < planned => Some(Partial {
                what: format!("stopped by a signal after {} of {planned} runs", results.len()),
                details: vec![format!(
                    "{} cut short or not started {} dropped; an approach without runs says \"{}\"",
                    super::count(planned - results.len(), "run"),
                    if planned - results.len() == 1 { "is" } else { "are" },
                    experiment::NOT_RUN
                )],
            }),
            None => None,
        };

        let mut w = writer_with_header(Vec::new(), &TRANSFER_HEADER)?;
        for r in &results {
            w.serialize(TransferRow {
                approach: r.approach.clone(),
                arena: r.arena.clone(),
                seed: r.seed,
                steps_to_requirement: r.steps_to_requirement(),
                wall_s: r.outcome.requirement_wall_s,
                mean_return: r.mean_return(),
                last5_return: r.last5_return(),
            })?;
        }
        super::write_atomic(&dir.join("transfer.csv"), &w.into_inner()?)?;
        let refs: Vec<&RunResult> = results.iter().collect();
        experiment::write_curves(&dir.join("curves-transfer.csv"), &refs)?;
        // A loop a signal stopped made no shared model to transfer.
        let shared_name =
            if loop_partial.is_some() { "none (the lifelong loop was stopped)".to_string() } else { shared_name };
        let md = transfer_markdown(&results, &test.name, &shared_name, &seeds, test_steps, partial.as_ref());
        super::write_atomic(&dir.join("transfer.md"), md.as_bytes())?;
        let runs = results.iter().map(|r| (r.approach.as_str(), r.curve.as_slice()));
        let mut picture = transfer_picture(&test.name, test.score_requirement, test_steps, seeds.len(), runs);
        if let Some(partial) = &partial {
            picture.title = partial.title(&picture.title);
        }
        let png = plot::render(&picture, Format::Png).context("cannot draw transfer.png")?;
        super::write_atomic(&dir.join("transfer.png"), &png)?;
        print!("{md}");
        println!("{:.0} s; outputs in {}", started.elapsed().as_secs_f64(), dir.display());
        if crate::interrupt::requested() {
            let looped = loop_kept.map_or(String::new(), |kept| format!("{kept}; "));
            let label = partial.as_ref().map_or(String::new(), |p| format!(" (partial: {})", p.line()));
            return Err(crate::interrupt::Interrupted(format!(
                "kept {looped}{} of {planned} runs; transfer.csv, transfer.md, transfer.png and curves-transfer.csv in \
                 {}{label}",
                results.len(),
                dir.display()
            ))
            .into());
        }
        Ok(())
    }
}

/// Columns of `transfer.csv`.
const TRANSFER_HEADER: [&str; 7] =
    ["approach", "arena", "seed", "steps_to_requirement", "wall_s", "mean_return", "last5_return"];

/// Table 1 as a picture: per test arena of `tests` a bar per model of `models`, from each run's
/// steps to the requirement (`steps(test, model)`, `None` when not met within `budget`).
/// `reproduce table1` draws it from its results, `lfrl plot` from `table1.csv`.
pub fn table1_picture(
    n_seeds: usize,
    budget: u64,
    tests: Vec<String>,
    models: Vec<String>,
    steps: impl Fn(&str, &str) -> Vec<Option<u64>>,
) -> Table1Picture {
    Table1Picture {
        title: format!(
            "Table 1: environment steps to the requirement in the test arenas, {}",
            super::count(n_seeds, "seed")
        ),
        steps: tests.iter().map(|test| models.iter().map(|model| steps(test, model)).collect()).collect(),
        tests,
        models,
        budget,
    }
}

/// The approaches of Fig. 8: `(approach in transfer.csv, legend label, colour)`.
pub const TRANSFER_APPROACHES: [(&str, &str, plotters::style::RGBColor); 3] = [
    ("scratch", "from scratch", plot::GREY),
    ("params", "parameter transfer", plot::RED),
    ("features", "feature extractor", plot::BLUE),
];

/// Fig. 8 as a picture: one panel, the test arena `test` over `budget` steps, a line per
/// approach of [`TRANSFER_APPROACHES`]; `runs` are `(approach, episodes)`, other approaches
/// left out. `reproduce transfer` draws it from its results, `lfrl plot` from
/// `curves-transfer.csv`.
pub fn transfer_picture<'a>(
    test: &str,
    requirement: Option<f32>,
    budget: u64,
    n_seeds: usize,
    runs: impl IntoIterator<Item = (&'a str, &'a [(u64, f32)])>,
) -> CurvesPicture<'a> {
    CurvesPicture::experiment(
        format!(
            "Transfer into {test} (Fig. 8): episode return against environment steps, {}",
            super::count(n_seeds, "seed")
        ),
        TRANSFER_APPROACHES
            .iter()
            .map(|(_, label, colour)| Approach { label: label.to_string(), colour: *colour })
            .collect(),
        vec![Panel { arena: test.to_string(), requirement, budget }],
        runs.into_iter()
            .filter_map(|(approach, episodes)| {
                let approach = TRANSFER_APPROACHES.iter().position(|a| a.0 == approach)?;
                Some(CurveRun { approach, panel: 0, episodes })
            })
            .collect(),
    )
}

/// The rank of `who` in `ranked` (sorted by mean, lower first): equal means share a rank, so
/// `"2"` alone or `"1-5 (tied)"` when tied with the others; `"-"` when absent.
fn rank_of(ranked: &[(f64, &str)], who: &str) -> String {
    match ranked.iter().find(|(_, m)| *m == who) {
        Some(&(mean, _)) => {
            let first = 1 + ranked.iter().filter(|(s, _)| *s < mean).count();
            let last = ranked.iter().filter(|(s, _)| *s <= mean).count();
            if first == last { first.to_string() } else { format!("{first}-{last} (tied)") }
        }
        None => "-".to_string(),
    }
}

/// `generic3 20,000 < shared 21,500 = generic1 21,500`: `ranked` (sorted by mean) with `<`
/// between different means and `=` between equal ones.
fn ranking_text(ranked: &[(f64, &str)]) -> String {
    let mut text = String::new();
    for (i, (mean, model)) in ranked.iter().enumerate() {
        if i > 0 {
            text.push_str(if ranked[i - 1].0 < *mean { " < " } else { " = " });
        }
        text.push_str(&format!("{model} {}", experiment::rounded(*mean)));
    }
    text
}

fn check_plain(model: &ModelFile, name: &str) -> Result<()> {
    if model.extractor.is_some() {
        anyhow::bail!("{name} embeds a feature extractor; transfer a plain network such as a fused shared model");
    }
    Ok(())
}

/// Spread between seeds of the return curves: the mean over evaluation points (every 5% of
/// the budget) of the standard deviation across seeds of the mean return of the episodes
/// ending in that window.
fn curve_spread(runs: &[&RunResult], budget: u64) -> Option<f64> {
    let windows = 20u64;
    let width = (budget / windows).max(1);
    let mut spreads = Vec::new();
    for w in 0..windows {
        let (lo, hi) = (w * width, (w + 1) * width);
        let means: Vec<f64> = runs
            .iter()
            .filter_map(|r| {
                let v: Vec<f64> =
                    r.curve.iter().filter(|(s, _)| *s > lo && *s <= hi).map(|(_, ret)| f64::from(*ret)).collect();
                experiment::mean_std(&v).map(|(m, _)| m)
            })
            .collect();
        if means.len() == runs.len() && means.len() > 1 {
            spreads.push(experiment::mean_std(&means)?.1);
        }
    }
    experiment::mean_std(&spreads).map(|(m, _)| m)
}

fn transfer_markdown(
    results: &[RunResult],
    arena: &str,
    shared: &str,
    seeds: &[u64],
    budget: u64,
    partial: Option<&Partial>,
) -> String {
    let mut md = format!(
        "# Fig. 8: transfer approaches in {arena}\n\n{}Shared model: {shared}. {}, {budget} steps per run. \
         params: the shared model's parameters as the initial Q-network (exploration from 0.1); features: the shared \
         model frozen, its Q-values appended to the inputs (28 + 5) of a new network (exploration from 1.0); scratch: \
         a new network (exploration from 1.0).\n\n\
         | approach | steps to requirement | wall s to requirement | mean return | last five | spread between seeds |\n\
         |---|---|---|---|---|---|\n",
        partial.map_or(String::new(), Partial::markdown),
        super::count(seeds.len(), "seed")
    );
    for approach in ["scratch", "params", "features"] {
        let runs: Vec<&RunResult> = results.iter().filter(|r| r.approach == approach).collect();
        let wall: Vec<f64> = runs.iter().filter_map(|r| r.outcome.requirement_wall_s).collect();
        md.push_str(&format!(
            "| {approach}{} | {} | {} | {} | {} | {} |\n",
            seeds_note(runs.len(), seeds.len()),
            experiment::steps_cell(&runs),
            cell_met(&wall, runs.len(), 1),
            experiment::value_cell(&runs, RunResult::mean_return),
            experiment::value_cell(&runs, RunResult::last5_return),
            if runs.is_empty() {
                experiment::NOT_RUN.to_string()
            } else {
                curve_spread(&runs, budget).map_or("-".into(), |s| format!("{s:.0}"))
            },
        ));
    }
    md.push_str(
        "\nSpread between seeds: the standard deviation across seeds of the mean return in each 5% window of the \
         budget, averaged over the windows (lower is more stable).\n",
    );
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_headers_name_the_rows_fields() {
        let row = Table1Row {
            model: "shared".into(),
            arena: "test1".into(),
            seed: 1,
            steps_to_requirement: Some(5),
            wall_s: None,
            mean_score: None,
            last5_score: None,
            sim_s_to_requirement: None,
            env_steps: 10,
            wall_s_total: 1.0,
        };
        assert_eq!(crate::csv_rows::header_of(&row), TABLE1_HEADER.join(","));
        let row = TransferRow {
            approach: "params".into(),
            arena: "test1".into(),
            seed: 1,
            steps_to_requirement: None,
            wall_s: None,
            mean_return: None,
            last5_return: None,
        };
        assert_eq!(crate::csv_rows::header_of(&row), TRANSFER_HEADER.join(","));
    }

    #[test]
    fn a_cell_of_fewer_seeds_says_how_many() {
        assert_eq!(seeds_note(1, 3), " (1 of 3 seeds)");
        assert_eq!(seeds_note(3, 3), "");
        assert_eq!(seeds_note(0, 3), "", "a cell of no runs says \"not run\" itself");
        assert_eq!(cell_met(&[], 0, 1), "not run");
        assert_eq!(cell_met(&[], 2, 1), "not met");
    }

    #[test]
    fn equal_means_share_a_rank() {
        let tied = [(20_000.0, "generic1"), (20_000.0, "generic2"), (20_000.0, "shared")];
        assert_eq!(rank_of(&tied, "shared"), "1-3 (tied)");
        assert_eq!(ranking_text(&tied), "generic1 20,000 = generic2 20,000 = shared 20,000");
        let mixed = [(10_000.0, "generic3"), (21_500.0, "shared"), (21_500.0, "generic1"), (30_000.0, "generic2")];
        assert_eq!(rank_of(&mixed, "shared"), "2-3 (tied)");
        assert_eq!(ranking_text(&mixed), "generic3 10,000 < shared 21,500 = generic1 21,500 < generic2 30,000");
        let alone = [(10_000.0, "shared"), (12_000.0, "generic1")];
        assert_eq!(rank_of(&alone, "shared"), "1");
        assert_eq!(rank_of(&alone, "scratch"), "-");
    }
}
