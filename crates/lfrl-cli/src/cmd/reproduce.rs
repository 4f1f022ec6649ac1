//! `lfrl reproduce table1|transfer`: the paper's Table 1 and Fig. 8 (`lfrl_lab::table1`,
//! `lfrl_lab::transfer`), their tables, Markdown reports and pictures.

use std::path::PathBuf;

use anyhow::{Context, Result};
use lfrl_lab::lifelong::{self, Lifelong};
use lfrl_lab::manifest::{ArenaInfo, Budgets, Kind, LoopPart};
use lfrl_lab::rows::{CURVES_TESTS_CSV, CurveRow, TABLE1_CSV, Table1Row};
use lfrl_lab::table1::{self, Table1};
use lfrl_lab::{Approach, Partial, RunResult};

use crate::args::FusionFlags;
use crate::experiment::{self, Common, Mode, Progress, ShardFlags, StoreOption};
use crate::plot::experiments::table1_picture;
use crate::plot::{self, Format};

use self::fig8::{TransferArgs, TransferJob, transfer_job};

mod fig8;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    experiment: Experiment,
}

#[derive(clap::Subcommand)]
enum Experiment {
    /// Table 1: generic models 1-4 and the shared 4G model, each transferred into the test
    /// arenas, against training from scratch.
    #[command(after_help = format!(
        "{}\n\n{} Table 1's test runs are numbered by test arena, seed and model, and test run j goes to shard j mod \
         N + 1; a shard waits (--wait) for the lifelong loops of the seeds its test runs need.",
        crate::experiment::INTERRUPT_HELP,
        crate::experiment::SHARD_HELP
    ))]
    Table1(Table1Args),
    /// Fig. 8: training from scratch vs parameter transfer vs feature extractor, over seeds.
    #[command(after_help = format!(
        "{}\n\n{}\n\n{}",
        crate::experiment::INTERRUPT_HELP,
        crate::experiment::SHARD_HELP,
        fig8::SHARD_HELP
    ))]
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
    #[arg(long, default_value_t = 100_000, value_name = "N", value_parser = crate::args::parse_steps)]
    steps: u64,
    /// Environment steps of each test-arena run (the default training budget, at which the
    /// test arenas' requirements were set); "not met" means not within these.
    #[arg(long, default_value_t = 250_000, value_name = "N", value_parser = crate::args::parse_steps)]
    test_steps: u64,
    #[command(flatten)]
    fusion: FusionFlags,
    #[command(flatten)]
    store: StoreOption,
    #[command(flatten)]
    shards: ShardFlags,
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// An experiment with every input read and checked and its folder made (one per command, so
/// the variants' sizes do not matter).
#[allow(clippy::large_enum_variant)]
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
            Job::Table1(job) => match job.mode.clone() {
                Mode::Whole => job.run(),
                Mode::Shard(shard, from) => job.run_shard(shard, &from),
                Mode::Collect => job.collect(),
            },
            Job::Transfer(job) => match job.mode.clone() {
                Mode::Whole => job.run(),
                Mode::Shard(shard, from) => job.run_shard(shard, &from),
                Mode::Collect => job.collect(),
            },
        }
    }
}

/// `reproduce table1` with its arenas loaded, its settings checked and its folder made.
struct Table1Job {
    /// The experiment: its arenas, seeds, settings and stores.
    plan: table1::Plan,
    /// `--envs` as given, for the report.
    env_names: Vec<String>,
    dir: PathBuf,
    quiet: bool,
    /// Whole, one shard or a collect.
    mode: Mode,
    /// The experiment's settings, as the shards' records carry them.
    fingerprint: String,
    /// `--shards`, to name missing shards.
    shards: Option<u32>,
    /// `--wait`.
    wait: std::time::Duration,
}

fn table1_job(args: &Table1Args) -> Result<Table1Job> {
    let c = &args.common;
    let envs = args.envs.iter().map(|n| crate::inputs::load_arena(n)).collect::<Result<Vec<_>>>()?;
    let tests = args.tests.iter().map(|n| crate::inputs::load_arena(n)).collect::<Result<Vec<_>>>()?;
    let fusion = args.fusion.config()?;
    let runs_per_seed = table1::Plan::runs_per_seed(envs.len(), tests.len());
    let seeds = experiment::seeds(c.seed, c.seeds, runs_per_seed, fusion.seed)?;
    let recipe = args.fusion.recipe().recipe;
    let settings = c.settings(recipe, args.steps, fusion, &envs)?;
    let test_settings = c.settings(recipe, args.test_steps, settings.fusion.clone(), &tests)?;
    let mode = args.shards.mode(&args.store)?;
    if mode == Mode::Whole {
        args.store.check(&seeds)?;
    }
    let fingerprint = lfrl_lab::shards::fingerprint(&envs, 1, &[&settings, &test_settings], &tests);
    let dir = experiment::out_dir(c.out.as_deref(), "table1", c.force)?;
    let store = args.store.base(&dir, &seeds, c.force)?;
    let models_dir = dir.join("models");
    Ok(Table1Job {
        plan: table1::Plan { envs, tests, seeds, settings, test_settings, store, models_dir },
        env_names: args.envs.clone(),
        dir,
        quiet: c.quiet,
        mode,
        fingerprint,
        shards: args.shards.shards,
        wait: args.shards.wait,
    })
}

impl Table1Job {
    /// Environment steps of each training-arena run.
    fn steps(&self) -> u64 {
        self.plan.settings.dqn.total_timesteps
    }

    /// Environment steps of each test-arena run.
    fn test_steps(&self) -> u64 {
        self.plan.test_settings.dqn.total_timesteps
    }

    fn run(self) -> Result<()> {
        let (plan, dir) = (&self.plan, &self.dir);
        let started = std::time::Instant::now();
        let fusions = (plan.envs.len() * plan.seeds.len()) as u64;
        let total = plan.lifelong_runs() as u64 * self.steps() + plan.test_runs() as u64 * self.test_steps();
        let progress = Progress::new(total, fusions, &plan.settings.fusion, self.quiet);
        let loop_plan = plan.lifelong();
        crate::interrupt::install(experiment::INTERRUPT)?;
        let lifelong = lifelong::run(&loop_plan, &progress)?;
        let loop_partial = lifelong.partial(&plan.envs);
        experiment::write_lifelong_outputs(dir, &lifelong, &loop_plan, loop_partial.as_ref())?;
        let curves = dir.join("curves.png");
        experiment::write_curves_picture(&curves, &lifelong, &plan.envs, self.steps(), loop_partial.as_ref())?;

        // Generic model k of seed s, the shared model of seed s, or nothing, into every test arena;
        // none once a signal came.
        let table = table1::run_tests(plan, &lifelong, &progress)?;
        progress.finish();
        let md = self.write(&table, &lifelong)?;
        self.write_manifest(&table, loop_partial)?;
        print!("{md}");
        println!("{:.0} s; outputs in {}", started.elapsed().as_secs_f64(), dir.display());
        if crate::interrupt::requested() {
            let kept = experiment::loop_kept(&lifelong, &plan.envs, &plan.store, &plan.models_dir);
            let written = "table1.csv, table1.md, table1.png, curves-tests.csv and the lifelong loop's files";
            let label = table.partial.as_ref().map_or(String::new(), |p| format!(" (partial: {})", p.line()));
            return Err(crate::interrupt::Interrupted(format!(
                "kept {kept}; {} of {} test runs; {written} in {}{label}",
                table.results.len(),
                table.planned,
                dir.display()
            ))
            .into());
        }
        Ok(())
    }

    /// Write `table1.csv`, `curves-tests.csv`, `table1.md` and `table1.png`; return the Markdown.
    fn write(&self, table: &Table1, lifelong: &Lifelong) -> Result<String> {
        let dir = &self.dir;
        experiment::write_rows(&dir.join(TABLE1_CSV), table.results.iter().map(Table1Row::of))?;
        experiment::write_rows(&dir.join(CURVES_TESTS_CSV), table.results.iter().flat_map(CurveRow::of))?;
        let models = self.plan.models();
        let test_names: Vec<String> = self.plan.tests.iter().map(|t| t.name.clone()).collect();
        let md = table1_markdown(table, &models, &test_names, self, lifelong);
        crate::output::write_atomic(&dir.join("table1.md"), md.as_bytes())?;
        let n_seeds = self.plan.seeds.len();
        let mut picture =
            table1_picture(n_seeds, self.test_steps(), test_names, models, |test, model| table.steps(model, test));
        if let Some(partial) = &table.partial {
            picture.title = partial.title(&picture.title);
        }
        let png = plot::render(&picture, Format::Png).context("cannot draw table1.png")?;
        crate::output::write_atomic(&dir.join("table1.png"), &png)?;
        Ok(md)
    }

    /// Write `manifest.json`.
    fn write_manifest(&self, table: &Table1, loop_partial: Option<Partial>) -> Result<()> {
        let plan = &self.plan;
        let mut manifest = experiment::manifest(Kind::Table1, &plan.settings, &plan.seeds);
        manifest.budgets =
            Budgets { steps: Some(self.steps()), test_steps: Some(self.test_steps()), retention_episodes: None };
        manifest.lifelong = Some(LoopPart {
            envs: ArenaInfo::all(&plan.envs),
            seeds: plan.seeds.clone(),
            robots: 1,
            partial: loop_partial,
        });
        manifest.tests = ArenaInfo::all(&plan.tests);
        manifest.partial = table.partial.clone();
        let files = [&experiment::LIFELONG_FILES[..], &[TABLE1_CSV, CURVES_TESTS_CSV, "table1.md", "table1.png"]];
        let files = [files.concat(), vec!["models/", "store/"]].concat();
        experiment::write_manifest(&self.dir, manifest, &files)
    }
}

/// Sharded Table 1 (`lfrl_lab::shards`): a shard runs its seeds' lifelong loops, then its test
/// runs from every seed's loop; `--collect` writes the files of a whole run from the records.
impl Table1Job {
    fn run_shard(self, shard: lfrl_lab::shards::Shard, from: &str) -> Result<()> {
        use lfrl_lab::shards::{self, seeds_text};
        let plan = &self.plan;
        let (todo, done) = experiment::shards::shard_seeds(shard, &plan.seeds, &plan.store)?;
        let tests = shards::test_runs_to_do(plan, shard)?;
        if !self.quiet {
            eprintln!(
                "shard {shard} ({from}): the lifelong loop of {}{}, {} test runs{}",
                if todo.is_empty() { "no seed".to_string() } else { seeds_text(&todo) },
                if done.is_empty() { String::new() } else { format!(" ({} recorded before)", seeds_text(&done)) },
                tests.len(),
                if tests.is_empty() { " (every one of it recorded)" } else { "" }
            );
        }
        let fusions = (plan.envs.len() * todo.len()) as u64;
        let loop_runs = (plan.envs.len() * 2 * todo.len()).saturating_sub(todo.len()) as u64;
        let total = loop_runs * self.steps() + tests.len() as u64 * self.test_steps();
        let progress = Progress::new(total, fusions, &plan.settings.fusion, self.quiet);
        crate::interrupt::install(experiment::INTERRUPT)?;
        let loop_plan = lifelong::Plan { seeds: todo.clone(), ..plan.lifelong() };
        if !todo.is_empty() {
            let result = lifelong::run(&loop_plan, &progress)
                .map_err(|e| experiment::shards::loop_failed(e, shard, &todo, &plan.store))?;
            if result.partial(&plan.envs).is_some() || crate::interrupt::requested() {
                progress.finish();
                let kept = experiment::loop_kept(&result, &plan.envs, &plan.store, &plan.models_dir);
                return Err(
                    crate::interrupt::Interrupted(format!("kept {kept}; nothing recorded for --collect")).into()
                );
            }
            shards::put_loops(&loop_plan, &result, None, &self.fingerprint)?;
        }
        let mut outcome = shards::TestShard::default();
        if !tests.is_empty() {
            let say = |seeds: &[u64]| {
                eprintln!(
                    "shard {shard}: waiting up to {} for the lifelong loop of {} in {}",
                    humantime::format_duration(self.wait),
                    seeds_text(seeds),
                    experiment::seed_stores(&plan.store)
                );
            };
            shards::wait_for_loops(&plan.store, &plan.seeds, self.wait, &say, &crate::interrupt::requested)?;
            let every_seed = shards::gather_loops(&plan.lifelong(), &self.fingerprint)?;
            outcome = shards::run_test_shard(plan, &every_seed.lifelong, shard, &self.fingerprint, &progress)?;
        }
        progress.finish();
        self.write_shard(shard)?;
        println!(
            "shard {shard}: recorded the lifelong loop of {} and {} test runs in {} ({} recorded before)",
            crate::inputs::count(todo.len(), "seed"),
            outcome.ran,
            experiment::seed_stores(&plan.store),
            outcome.done + done.len()
        );
        if crate::interrupt::requested() {
            return Err(crate::interrupt::Interrupted(format!(
                "{} test runs cut short and not recorded",
                outcome.stopped
            ))
            .into());
        }
        Ok(())
    }

    /// A shard's own `--out`: the lifelong loops of its seeds and its test runs as the store
    /// holds them, labelled as the shard's.
    fn write_shard(&self, shard: lfrl_lab::shards::Shard) -> Result<()> {
        use lfrl_lab::shards;
        let plan = &self.plan;
        let seeds = shard.pick(&plan.seeds);
        let loop_plan = lifelong::Plan { seeds: seeds.clone(), ..plan.lifelong() };
        let lifelong = shards::gather_loops(&loop_plan, &self.fingerprint)?.lifelong;
        let label = experiment::shards::shard_partial(shard, &seeds);
        experiment::write_lifelong_outputs(&self.dir, &lifelong, &loop_plan, Some(&label))?;
        let curves = self.dir.join("curves.png");
        experiment::write_curves_picture(&curves, &lifelong, &plan.envs, self.steps(), Some(&label))?;
        let tests = shards::gather_tests(plan, &self.fingerprint, Some(shard))?;
        let planned = tests.results.len() + tests.missing.len();
        let partial = Partial::new(format!(
            "shard {shard} of the experiment, {planned} of {} test runs and the lifelong loop of {}; `--collect` \
             gathers every shard's from the store",
            plan.test_runs(),
            if seeds.is_empty() { "no seed".to_string() } else { shards::seeds_text(&seeds) }
        ));
        let table = Table1 { results: tests.results, planned, partial: Some(partial) };
        self.write(&table, &lifelong)?;
        self.write_manifest(&table, Some(label))
    }

    fn collect(self) -> Result<()> {
        use lfrl_lab::shards;
        let plan = &self.plan;
        let loop_plan = plan.lifelong();
        let gathered = shards::gather_loops(&loop_plan, &self.fingerprint)?;
        experiment::shards::refuse_nothing_found(&gathered.missing, &plan.seeds, &loop_plan.store)?;
        let lifelong = gathered.lifelong;
        let loop_partial =
            experiment::shards::missing_partial(&gathered.missing, &plan.seeds, self.shards, "lifelong loop");
        experiment::write_lifelong_outputs(&self.dir, &lifelong, &loop_plan, loop_partial.as_ref())?;
        let curves = self.dir.join("curves.png");
        experiment::write_curves_picture(&curves, &lifelong, &plan.envs, self.steps(), loop_partial.as_ref())?;
        let tests = shards::gather_tests(plan, &self.fingerprint, None)?;
        let planned = plan.test_runs();
        let partial = experiment::shards::missing_runs_partial(
            "test runs",
            &tests.missing,
            planned,
            self.shards,
            lfrl_lab::shards::Shard::of,
            loop_partial.as_ref(),
        );
        if let Some(partial) = &partial {
            eprintln!("collect: {} in {}", partial.line(), experiment::seed_stores(&plan.store));
        }
        let table = Table1 { results: tests.results, planned, partial };
        let md = self.write(&table, &lifelong)?;
        self.write_manifest(&table, loop_partial)?;
        print!("{md}");
        println!("collected {} of {planned} test runs; outputs in {}", table.results.len(), self.dir.display());
        Ok(())
    }
}

fn table1_markdown(
    table: &Table1,
    models: &[Approach],
    tests: &[String],
    job: &Table1Job,
    lifelong: &Lifelong,
) -> String {
    let seeds = &job.plan.seeds;
    let mut md = format!(
        "# Table 1: transfer into the test arenas\n\n{}\
         Generic model k: trained from scratch in {} ({} steps). Shared: the {}G model of the lifelong loop \
         over the same arenas. Each is transferred by parameters ({}) into every test arena for \
         {} steps; scratch trains from random parameters (exploration from 1.0). Mean ± std over {} ({}). \
         Requirement: 5 consecutive episodes at or above the arena's score requirement; \"not met\" = not \
         within the budget (the paper's \"> 3h\").\n\n",
        table.partial.as_ref().map_or(String::new(), Partial::markdown),
        job.env_names.join(", "),
        job.steps(),
        job.env_names.len(),
        job.plan.settings.recipe.describe_transfer(),
        job.test_steps(),
        crate::inputs::count(seeds.len(), "seed"),
        seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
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
        for &model in models {
            md.push_str(&format!("| {model} |"));
            for t in tests {
                let here = table.runs(model, t);
                md.push_str(&format!(" {}{} |", cell(&here), seeds_note(here.len(), seeds.len())));
            }
            md.push('\n');
        }
        md.push('\n');
    }

    md.push_str("## Ranking of the transferred models\n\nBy mean steps to requirement, a run that did not meet it counted as the budget (lower is better):\n\n");
    for t in tests {
        let ranked = table.ranking(models, t);
        let scratch = table
            .mean_steps(Approach::Scratch, t)
            .map_or(experiment::NOT_RUN.to_string(), |m| experiment::rounded(m).to_string());
        if ranked.is_empty() {
            md.push_str(&format!("- {t}: no transferred model's run finished; scratch {scratch}\n"));
            continue;
        }
        md.push_str(&format!(
            "- {t}: shared ranks {} of {}; {}; scratch {scratch}\n",
            rank_text(&ranked, Approach::Shared),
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
pub(super) fn seeds_note(runs: usize, seeds: usize) -> String {
    if runs == 0 || runs >= seeds { String::new() } else { format!(" ({runs} of {seeds} seeds)") }
}

/// `12.3 ± 4.5` over the runs that met the requirement, with `(k/n met)` or `not met`;
/// [`experiment::NOT_RUN`] for no runs.
pub(super) fn cell_met(values: &[f64], n: usize, decimals: usize) -> String {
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

/// `2`, or `1-5 (tied)` when `who` shares its mean with others in `ranked`; `-` when absent.
fn rank_text(ranked: &[(f64, Approach)], who: Approach) -> String {
    match table1::rank_of(ranked, who) {
        Some((first, last)) if first == last => first.to_string(),
        Some((first, last)) => format!("{first}-{last} (tied)"),
        None => "-".to_string(),
    }
}

/// `generic3 20,000 < shared 21,500 = generic1 21,500`: `ranked` (sorted by mean) with `<`
/// between different means and `=` between equal ones.
fn ranking_text(ranked: &[(f64, Approach)]) -> String {
    let mut text = String::new();
    for (i, (mean, model)) in ranked.iter().enumerate() {
        if i > 0 {
            text.push_str(if ranked[i - 1].0 < *mean { " < " } else { " = " });
        }
        text.push_str(&format!("{model} {}", experiment::rounded(*mean)));
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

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
        use Approach::{GenericModel as G, Scratch, Shared};
        let tied = [(20_000.0, G(1)), (20_000.0, G(2)), (20_000.0, Shared)];
        assert_eq!(rank_text(&tied, Shared), "1-3 (tied)");
        assert_eq!(ranking_text(&tied), "generic1 20,000 = generic2 20,000 = shared 20,000");
        let mixed = [(10_000.0, G(3)), (21_500.0, Shared), (21_500.0, G(1)), (30_000.0, G(2))];
        assert_eq!(rank_text(&mixed, Shared), "2-3 (tied)");
        assert_eq!(ranking_text(&mixed), "generic3 10,000 < shared 21,500 = generic1 21,500 < generic2 30,000");
        let alone = [(10_000.0, Shared), (12_000.0, G(1))];
        assert_eq!(rank_text(&alone, Shared), "1");
        assert_eq!(rank_text(&alone, Scratch), "-");
    }
}
