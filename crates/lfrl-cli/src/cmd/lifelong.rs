//! `lfrl lifelong`: the paper's Fig. 6, LFRL against the generic approach, and the retention
//! evaluation of its generations (`lfrl_lab::lifelong`, `lfrl_lab::retention`).

use std::collections::BTreeSet;
use std::path::Path;

use anyhow::{Context, Result};
use lfrl_lab::lifelong::{self, Lifelong};
use lfrl_lab::manifest::{ArenaInfo, Budgets, Kind, LoopPart};
use lfrl_lab::retention::{CautiousSummary, Retention, RetentionRow};
use lfrl_lab::rows::{CAUTIOUS_CSV, CautiousCsvRow, LifelongRow, RETENTION_CSV, RetentionCsvRow};
use lfrl_lab::shards::seeds_text;
use lfrl_lab::{Partial, Settings};

use crate::args::FusionFlags;
use crate::experiment::{self, Common, Mode, Progress, ShardFlags, StoreOption};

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
    #[arg(long, default_value_t = 100_000, value_name = "N", value_parser = crate::args::parse_steps)]
    steps: u64,
    #[command(flatten)]
    fusion: FusionFlags,
    #[command(flatten)]
    store: StoreOption,
    #[command(flatten)]
    shards: ShardFlags,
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

pub fn run(args: Args) -> Result<()> {
    match job(&args)? {
        Some(job) if job.mode == Mode::Collect => job.collect(),
        Some(job) => job.run(),
        None => Ok(()),
    }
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
    /// Whole, one shard (`plan.seeds` are the shard's seeds still to run) or a collect.
    mode: Mode,
    /// The experiment's settings, as the shards' records carry them.
    fingerprint: String,
    /// `--shards`, to name missing shards.
    shards: Option<u32>,
    /// Every seed of the experiment (a shard's and a collect's plan may hold fewer).
    all_seeds: Vec<u64>,
}

/// `lfrl lifelong`'s flags as a [`Job`]; `None` when a shard finds all its seeds recorded.
fn job(args: &Args) -> Result<Option<Job>> {
    let fusion = args.fusion.config()?;
    experiment::check_robots(args.robots, &fusion)?;
    let envs = args.envs.iter().map(|name| crate::inputs::load_arena(name)).collect::<Result<Vec<_>>>()?;
    let runs_per_seed = (envs.len() * (1 + args.robots)).saturating_sub(1);
    let span = (lifelong::ROBOT_SEED_STRIDE * (args.robots as u64 - 1)).max(fusion.seed);
    let seeds = experiment::seeds(args.common.seed, args.common.seeds, runs_per_seed, span)?;
    let recipe = args.fusion.recipe().recipe;
    let settings = args.common.settings(recipe, args.steps, fusion, &envs)?;
    settings.dqn.validate()?;
    if args.retention_episodes > 0 {
        for &seed in &seeds {
            lfrl_lab::retention::retention_config(seed, args.retention_episodes)
                .validate()
                .with_context(|| format!("--retention-episodes {} with seed {seed}", args.retention_episodes))?;
        }
    }
    let test_arenas = TEST_ARENAS.iter().map(|name| crate::inputs::load_arena(name)).collect::<Result<Vec<_>>>()?;
    let mode = args.shards.mode(&args.store)?;
    let all_seeds = seeds.clone();
    let seeds = match &mode {
        Mode::Whole => {
            args.store.check(&seeds)?;
            seeds
        }
        Mode::Collect => seeds,
        Mode::Shard(shard, from) => {
            let url = args.store.store.as_deref().unwrap_or_default();
            let (todo, done) = experiment::shards::shard_seeds(*shard, &seeds, url)?;
            if !done.is_empty() && !args.common.quiet {
                eprintln!("shard {shard} ({from}): {} already recorded in {url}: not run again", seeds_text(&done));
            }
            if todo.is_empty() {
                println!("shard {shard}: nothing to run, every seed of it is recorded in {url}");
                return Ok(None);
            }
            todo
        }
    };
    let retention_arenas = lfrl_lab::retention::retention_arenas(&envs, &test_arenas);
    let extra = (args.retention_episodes, retention_arenas);
    let fingerprint = lfrl_lab::shards::fingerprint(&envs, args.robots, &[&settings], &extra);
    let dir = experiment::out_dir(args.common.out.as_deref(), "lifelong", args.common.force)?;
    let store = args.store.base(&dir, &seeds, args.common.force)?;
    Ok(Some(Job {
        mode,
        fingerprint,
        shards: args.shards.shards,
        all_seeds,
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
    }))
}

/// The built-in test arenas every generation is also evaluated in.
const TEST_ARENAS: [&str; 3] = ["test1", "test2", "test3"];

impl Job {
    fn run(self) -> Result<()> {
        let Job { envs, seeds, robots, settings, dir, store, retention_episodes, test_arenas, quiet, json, .. } = self;
        let runs_total = envs.len() * seeds.len() * (1 + robots) - seeds.len();
        let fusions = (envs.len() * seeds.len()) as u64;
        let steps = settings.dqn.total_timesteps;
        crate::interrupt::install(experiment::INTERRUPT)?;
        let progress = Progress::new(runs_total as u64 * steps, fusions, &settings.fusion, quiet);
        let started = std::time::Instant::now();
        let plan = lifelong::Plan { envs, seeds, robots, settings, store, models_dir: dir.join("models") };
        let result = lifelong::run(&plan, &progress).map_err(|error| match &self.mode {
            Mode::Shard(shard, _) => experiment::shards::loop_failed(error, *shard, &plan.seeds, &plan.store),
            _ => error.into(),
        })?;
        progress.finish();
        // A signal after the loop's last fusion leaves it whole, without its retention.
        let retention_skipped = retention_episodes > 0 && crate::interrupt::requested();
        let partial = result.partial(&plan.envs).or_else(|| {
            retention_skipped.then(|| Partial::new("stopped by a signal before the retention evaluation".to_string()))
        });
        // A shard's own files hold its seeds only.
        let label = match &self.mode {
            Mode::Shard(shard, _) if partial.is_none() => Some(experiment::shards::shard_partial(*shard, &plan.seeds)),
            _ => partial.clone(),
        };
        let mut report = experiment::write_lifelong_outputs(&dir, &result, &plan, label.as_ref())?;
        experiment::write_curves_picture(&dir.join("curves.png"), &result, &plan.envs, steps, label.as_ref())?;
        let mut retention = None;
        if retention_episodes > 0 && !retention_skipped {
            if !quiet {
                let models: usize = result.chains.iter().map(|c| c.generations.len()).sum();
                eprintln!(
                    "retention: evaluating {} and their privates, {} episodes each",
                    crate::inputs::count(models, "generation"),
                    retention_episodes
                );
            }
            let evaluated = lfrl_lab::retention::retention(&plan, &result, &test_arenas, retention_episodes)?;
            report.push_str(&write_retention(&dir, &evaluated)?);
            crate::output::write_atomic(&dir.join("lifelong.md"), report.as_bytes())?;
            retention = Some(evaluated);
        }
        let retained = retention.is_some();
        write_manifest(&dir, &plan, &result, label.clone(), retained.then_some(retention_episodes))?;
        if let Mode::Shard(shard, _) = &self.mode
            && partial.is_none()
        {
            let kept = lfrl_lab::shards::put_loops(&plan, &result, retention.as_ref(), &self.fingerprint)?;
            if !kept.is_empty() {
                eprintln!(
                    "shard {shard}: {} recorded by another run already; the first record is kept",
                    seeds_text(&kept)
                );
            }
            eprintln!(
                "shard {shard}: recorded {} in {}",
                seeds_text(&plan.seeds),
                experiment::seed_stores(&plan.store)
            );
        }
        if json {
            let rows: Vec<LifelongRow> = result.runs().map(LifelongRow::of).collect();
            println!("{}", serde_json::to_string_pretty(&rows)?);
        } else {
            print!("{report}");
            println!("{:.0} s; outputs in {}", started.elapsed().as_secs_f64(), dir.display());
        }
        if crate::interrupt::requested() {
            let mut kept = experiment::loop_kept(&result, &plan.envs, &plan.store, &plan.models_dir);
            let written = "lifelong.csv, curves.csv, fusion.csv, lifelong.md and curves.png";
            kept.push_str(&match (&partial, retained) {
                (Some(partial), _) => format!("; {written} in {} (partial: {})", dir.display(), partial.line()),
                (None, true) => format!("; {written}, retention.csv and cautious.csv in {}", dir.display()),
                (None, false) => format!("; {written} in {}", dir.display()),
            });
            if retention_skipped {
                kept.push_str("; no retention evaluation");
            }
            if matches!(self.mode, Mode::Shard(..)) {
                kept.push_str("; nothing recorded in the store for --collect");
            }
            return Err(crate::interrupt::Interrupted(format!("kept {kept}")).into());
        }
        Ok(())
    }

    /// `--collect`: the files of a whole run, from the records the shards left in the store.
    fn collect(self) -> Result<()> {
        let Job { envs, robots, settings, dir, store, retention_episodes, test_arenas, json, .. } = self;
        let seeds = self.all_seeds.clone();
        let steps = settings.dqn.total_timesteps;
        let plan = lifelong::Plan { envs, seeds, robots, settings, store, models_dir: dir.join("models") };
        let gathered = lfrl_lab::shards::gather_loops(&plan, &self.fingerprint)?;
        experiment::shards::refuse_nothing_found(&gathered.missing, &plan.seeds, &plan.store)?;
        let result = gathered.lifelong;
        let partial = experiment::shards::missing_partial(&gathered.missing, &plan.seeds, self.shards, "results");
        if let Some(partial) = &partial {
            eprintln!("collect: {} in {}", partial.line(), experiment::seed_stores(&plan.store));
        }
        let mut report = experiment::write_lifelong_outputs(&dir, &result, &plan, partial.as_ref())?;
        experiment::write_curves_picture(&dir.join("curves.png"), &result, &plan.envs, steps, partial.as_ref())?;
        let retained = retention_episodes > 0 && gathered.retention.is_some();
        if let Some((rows, seconds)) = gathered.retention.filter(|_| retention_episodes > 0) {
            let arenas = lfrl_lab::retention::retention_arenas(&plan.envs, &test_arenas);
            let arenas = arenas.iter().map(|a| a.name.clone()).collect();
            let retention = Retention { rows, arenas, episodes: retention_episodes, seconds };
            report.push_str(&write_retention(&dir, &retention)?);
            crate::output::write_atomic(&dir.join("lifelong.md"), report.as_bytes())?;
        }
        write_manifest(&dir, &plan, &result, partial, retained.then_some(retention_episodes))?;
        if json {
            let rows: Vec<LifelongRow> = result.runs().map(LifelongRow::of).collect();
            println!("{}", serde_json::to_string_pretty(&rows)?);
        } else {
            print!("{report}");
            println!(
                "collected {} of {}; outputs in {}",
                result.chains.len(),
                crate::inputs::count(plan.seeds.len(), "seed"),
                dir.display()
            );
        }
        Ok(())
    }
}

/// Write `retention.csv` and `cautious.csv`; return the Markdown section of `lifelong.md`.
fn write_retention(dir: &Path, retention: &Retention) -> Result<String> {
    experiment::write_rows(&dir.join(RETENTION_CSV), retention.rows.iter().map(RetentionCsvRow::of))?;
    let cautious = lfrl_lab::retention::cautious(&retention.rows);
    experiment::write_rows(&dir.join(CAUTIOUS_CSV), cautious.iter().map(CautiousCsvRow::of))?;
    Ok(retention_markdown(retention, &lfrl_lab::retention::cautious_summary(&cautious)))
}

/// `manifest.json` of the experiment `plan` that gave `result`, `partial` what a signal left
/// out of it, with a retention evaluation of `retention_episodes` when one ran.
fn write_manifest(
    dir: &Path,
    plan: &lifelong::Plan,
    result: &Lifelong,
    partial: Option<Partial>,
    retention_episodes: Option<usize>,
) -> Result<()> {
    let mut manifest = experiment::manifest(Kind::Lifelong, &plan.settings, &plan.seeds);
    manifest.budgets = Budgets { steps: Some(plan.settings.dqn.total_timesteps), test_steps: None, retention_episodes };
    manifest.lifelong = Some(LoopPart {
        envs: ArenaInfo::all(&plan.envs),
        seeds: plan.seeds.clone(),
        robots: plan.robots,
        partial: result.partial(&plan.envs),
    });
    manifest.partial = partial;
    let files = [&experiment::LIFELONG_FILES[..], &[RETENTION_CSV, CAUTIOUS_CSV, "models/", "store/"]].concat();
    experiment::write_manifest(dir, manifest, &files)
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
        crate::inputs::count(seeds.len(), "seed"),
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
                let collision = lfrl_lab::mean_std(&here.iter().map(|r| r.report.collision_rate).collect::<Vec<_>>());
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
        crate::inputs::count(retention.rows.len(), "evaluation"),
        retention.episodes,
        retention.episodes,
        retention.seconds
    ));
    md
}
