//! `lfrl reproduce transfer`: the paper's Fig. 8 (`lfrl_lab::transfer`), whole, as one shard
//! of a sharded run (`lfrl_lab::shards::TransferSplit`) or gathered from the shards' store.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use lfrl_lab::lifelong::{self, seed_store_url};
use lfrl_lab::manifest::{ArenaInfo, Budgets, Kind, LoopPart};
use lfrl_lab::rows::{CURVES_TRANSFER_CSV, CurveRow, TRANSFER_CSV, TransferRow};
use lfrl_lab::shards::{SeedState, Shard, TransferSplit};
use lfrl_lab::transfer::{self, Transfer};
use lfrl_lab::{Approach, Partial, Recipe, RunResult, Settings};
use lfrl_rl::ModelFile;
use lfrl_sim::ArenaSpec;

use super::{cell_met, seeds_note};
use crate::args::FusionFlags;
use crate::experiment::{self, Common, Mode, Progress, ShardFlags, StoreOption};
use crate::plot::experiments::transfer_picture;
use crate::plot::{self, Format};

/// What `--help` says of how Fig. 8 is sharded.
pub const SHARD_HELP: &str = "Fig. 8's work is the lifelong loop that makes the shared model (without --from: \
shard 1's), then its runs numbered by seed and approach (scratch, params, features): run j goes to shard (j + 1) mod \
N + 1, or j mod N + 1 with --from. Runs from scratch start at once; parameter transfer and the feature extractor \
wait (--wait) for the loop's record in the store. With --from every shard and --collect take the same file.";

#[derive(clap::Args)]
pub struct TransferArgs {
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
    #[arg(long, default_value_t = 100_000, value_name = "N", value_parser = crate::args::parse_steps)]
    steps: u64,
    /// Environment steps of each test-arena run.
    #[arg(long, default_value_t = 250_000, value_name = "N", value_parser = crate::args::parse_steps)]
    test_steps: u64,
    #[command(flatten)]
    fusion: FusionFlags,
    #[command(flatten)]
    store: StoreOption,
    #[command(flatten)]
    shards: ShardFlags,
}

/// `reproduce transfer` with its arenas and shared model loaded, its settings checked and its
/// folder made.
pub struct TransferJob {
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
    /// Whole, one shard or a collect.
    pub mode: Mode,
    /// The stores' base address (the loop's and the shards' records).
    store: String,
    /// The experiment's settings, as the shards' records carry them.
    fingerprint: String,
    /// `--shards`, to name missing shards.
    shards: Option<u32>,
    /// `--wait`.
    wait: std::time::Duration,
}

/// The shared model `reproduce transfer` transfers.
enum SharedSource {
    /// `--from`, read and checked.
    Given { model: ModelFile, path: String },
    /// The last of the lifelong loop over these arenas from `seed`, with these settings (`--steps`).
    Lifelong { envs: Vec<ArenaSpec>, seed: u64, settings: Settings },
}

/// The shared model of a [`SharedSource`] and what the lifelong loop that made it left.
struct SharedModel {
    /// `None` when a signal stopped the loop before its first generation, or the store has no
    /// record of it.
    model: Option<ModelFile>,
    /// Its file name, as the runs record where they started.
    name: String,
    /// What the report shows: its file, or `none ..`.
    shown: String,
    /// The loop that ran, with what a signal left out of it and what it kept (for the message).
    lifelong: Option<(lifelong::Plan, Option<Partial>, String)>,
}

/// The file name of `path`, as the runs record the model they start from.
fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned())
}

pub fn transfer_job(args: &TransferArgs) -> Result<TransferJob> {
    let c = &args.common;
    let test = crate::inputs::load_arena(&args.env)?;
    let fusion = args.fusion.config()?;
    let seeds = experiment::seeds(c.seed, c.seeds, 3, fusion.seed)?;
    let recipe = args.fusion.recipe().recipe;
    let settings = c.settings(recipe, args.test_steps, fusion, std::slice::from_ref(&test))?;
    let mode = args.shards.mode(&args.store)?;
    let mut warnings = Vec::new();
    // A given shared model is checked before the output folder is made.
    if args.from.is_some()
        && mode == Mode::Whole
        && let Some(store) = &args.store.store
    {
        bail!("--store {store} is where the lifelong loop keeps its models; with --from there is no loop");
    }
    let shared = match &args.from {
        Some(path) => {
            let (model, shown) = (crate::inputs::load_model(path, &settings.sim)?, path.display().to_string());
            lfrl_lab::transfer::check_plain(&model, &shown)?;
            if crate::inputs::kind(&model) != Some("shared") {
                warnings.push(format!(
                    "--from {shown} is not a fused model; it is transferred as the shared model all the same"
                ));
            }
            SharedSource::Given { model, path: shown }
        }
        None => {
            let envs = args.envs.iter().map(|n| crate::inputs::load_arena(n)).collect::<Result<Vec<_>>>()?;
            let settings = c.settings(recipe, args.steps, settings.fusion.clone(), &envs)?;
            SharedSource::Lifelong { envs, seed: c.seed, settings }
        }
    };
    // The records of every shard carry the loop's arenas and settings, the test arena, the
    // given model's hash and the loop's seed.
    let fingerprint = match &shared {
        SharedSource::Given { model, .. } => {
            let extra = (&test, Some(model.tensor_sha256()), None::<u64>);
            lfrl_lab::shards::fingerprint(&[], 1, &[&settings], &extra)
        }
        SharedSource::Lifelong { envs, seed, settings: loop_settings } => {
            let extra = (&test, None::<String>, Some(*seed));
            lfrl_lab::shards::fingerprint(envs, 1, &[loop_settings, &settings], &extra)
        }
    };
    if mode == Mode::Whole {
        args.store.check(&[c.seed])?;
    }
    let dir = experiment::out_dir(c.out.as_deref(), "transfer", c.force)?;
    let store = args.store.base(&dir, &[c.seed], c.force)?;
    Ok(TransferJob {
        test,
        seeds,
        settings,
        shared,
        dir,
        quiet: c.quiet,
        warnings,
        mode,
        store,
        fingerprint,
        shards: args.shards.shards,
        wait: args.shards.wait,
    })
}

impl TransferJob {
    fn plan(&self) -> transfer::Plan {
        transfer::Plan { test: self.test.clone(), seeds: self.seeds.clone(), settings: self.settings.clone() }
    }

    /// The lifelong loop that makes the shared model; `None` with `--from`.
    fn loop_plan(&self) -> Option<lifelong::Plan> {
        let SharedSource::Lifelong { envs, seed, settings } = &self.shared else {
            return None;
        };
        Some(lifelong::Plan {
            envs: envs.clone(),
            seeds: vec![*seed],
            robots: 1,
            settings: settings.clone(),
            store: self.store.clone(),
            models_dir: self.dir.join("models"),
        })
    }

    /// Environment steps and fusions of the lifelong loop (none with `--from`).
    fn loop_work(&self) -> (u64, u64) {
        match &self.shared {
            SharedSource::Given { .. } => (0, 0),
            SharedSource::Lifelong { envs, settings, .. } => {
                ((envs.len() * 2).saturating_sub(1) as u64 * settings.dqn.total_timesteps, envs.len() as u64)
            }
        }
    }

    pub fn run(self) -> Result<()> {
        for warning in &self.warnings {
            eprintln!("warning: {warning}");
        }
        let started = std::time::Instant::now();
        let (loop_steps, fusions) = self.loop_work();
        let total = 3 * self.seeds.len() as u64 * self.settings.dqn.total_timesteps + loop_steps;
        crate::interrupt::install(experiment::INTERRUPT)?;
        let progress = Progress::new(total, fusions, &self.settings.fusion, self.quiet);
        let shared = self.shared_model(&progress)?;
        let loop_partial = shared.lifelong.as_ref().and_then(|(_, partial, _)| partial.as_ref());
        let model = shared.model.as_ref().map(|model| transfer::Shared { model, name: &shared.name });
        let result = transfer::run(&self.plan(), model, loop_partial, &progress)?;
        progress.finish();
        let md = self.write(&result, &shared)?;
        print!("{md}");
        println!("{:.0} s; outputs in {}", started.elapsed().as_secs_f64(), self.dir.display());
        if crate::interrupt::requested() {
            let looped = shared.lifelong.as_ref().map_or(String::new(), |(_, _, kept)| format!("{kept}; "));
            let label = result.partial.as_ref().map_or(String::new(), |p| format!(" (partial: {})", p.line()));
            return Err(crate::interrupt::Interrupted(format!(
                "kept {looped}{} of {} runs; transfer.csv, transfer.md, transfer.png and curves-transfer.csv in \
                 {}{label}",
                result.results.len(),
                result.planned,
                self.dir.display()
            ))
            .into());
        }
        Ok(())
    }

    /// The shared model: `--from`, or the last generation of the lifelong loop, run here (with
    /// its files written) under `progress`.
    fn shared_model(&self, progress: &Progress) -> Result<SharedModel> {
        let Some(plan) = self.loop_plan() else {
            return Ok(self.given());
        };
        let chain = lifelong::run(&plan, progress)?;
        let partial = chain.partial(&plan.envs);
        self.loop_outputs(plan, chain, partial, "the lifelong loop was stopped")
    }

    /// `--from` as the shared model.
    fn given(&self) -> SharedModel {
        let SharedSource::Given { model, path } = &self.shared else {
            unreachable!("given() is called with --from only");
        };
        let name = file_name(Path::new(path));
        SharedModel { model: Some(model.clone()), name, shown: path.clone(), lifelong: None }
    }

    /// Write the files of the lifelong loop `chain` of `plan` (`partial`: what it left out, the
    /// loop `missing` when it made no model) and take its last generation as the shared model.
    fn loop_outputs(
        &self,
        plan: lifelong::Plan,
        chain: lifelong::Lifelong,
        partial: Option<Partial>,
        missing: &str,
    ) -> Result<SharedModel> {
        experiment::write_lifelong_outputs(&self.dir, &chain, &plan, partial.as_ref())?;
        let budget = plan.settings.dqn.total_timesteps;
        let picture = self.dir.join("curves.png");
        experiment::write_curves_picture(&picture, &chain, &plan.envs, budget, partial.as_ref())?;
        let kept = experiment::loop_kept(&chain, &plan.envs, &plan.store, &plan.models_dir);
        let last = chain.chains.first().and_then(|c| c.generations.last());
        let (model, name, shown) = match last {
            // A loop a signal stopped made no shared model to transfer.
            Some(last) if partial.is_none() => {
                (Some(last.published.model.clone()), file_name(&last.saved), last.saved.display().to_string())
            }
            Some(last) => (Some(last.published.model.clone()), file_name(&last.saved), format!("none ({missing})")),
            None => (None, "none".to_string(), format!("none ({missing})")),
        };
        Ok(SharedModel { model, name, shown, lifelong: Some((plan, partial, kept)) })
    }

    /// Write `transfer.csv`, `curves-transfer.csv`, `transfer.md`, `transfer.png` and
    /// `manifest.json`; return the Markdown.
    fn write(&self, result: &Transfer, shared: &SharedModel) -> Result<String> {
        let (dir, test, test_steps) = (&self.dir, &self.test, self.settings.dqn.total_timesteps);
        experiment::write_rows(&dir.join(TRANSFER_CSV), result.results.iter().map(TransferRow::of))?;
        experiment::write_rows(&dir.join(CURVES_TRANSFER_CSV), result.results.iter().flat_map(CurveRow::of))?;
        let md = transfer_markdown(result, &test.name, &shared.shown, &self.seeds, test_steps, self.settings.recipe);
        crate::output::write_atomic(&dir.join("transfer.md"), md.as_bytes())?;
        let runs = result.results.iter().map(|r| (r.approach, r.curve.as_slice()));
        let mut picture = transfer_picture(&test.name, test.score_requirement, test_steps, self.seeds.len(), runs);
        if let Some(partial) = &result.partial {
            picture.title = partial.title(&picture.title);
        }
        let png = plot::render(&picture, Format::Png).context("cannot draw transfer.png")?;
        crate::output::write_atomic(&dir.join("transfer.png"), &png)?;

        let mut manifest = experiment::manifest(Kind::Transfer, &self.settings, &self.seeds);
        let steps = shared.lifelong.as_ref().map(|(plan, _, _)| plan.settings.dqn.total_timesteps);
        manifest.budgets = Budgets { steps, test_steps: Some(test_steps), retention_episodes: None };
        manifest.lifelong = shared.lifelong.as_ref().map(|(plan, partial, _)| LoopPart {
            envs: ArenaInfo::all(&plan.envs),
            seeds: plan.seeds.clone(),
            robots: 1,
            partial: partial.clone(),
        });
        manifest.tests = vec![ArenaInfo::of(test)];
        manifest.shared = shared.model.as_ref().map(|_| shared.shown.clone());
        manifest.partial = result.partial.clone();
        let own = [TRANSFER_CSV, CURVES_TRANSFER_CSV, "transfer.md", "transfer.png", "models/", "store/"];
        let files = [&experiment::LIFELONG_FILES[..], &own[..]].concat();
        experiment::write_manifest(dir, manifest, &files)?;
        Ok(md)
    }
}

/// Sharded Fig. 8: a shard runs the lifelong loop when it is shard 1 (without `--from`), then
/// its transfer runs, those from scratch first; `--collect` writes the files of a whole run.
impl TransferJob {
    pub fn run_shard(self, shard: Shard, from: &str) -> Result<()> {
        let plan = self.plan();
        let loop_plan = self.loop_plan();
        let split = TransferSplit { plan: &plan, base: &self.store, looped: loop_plan.is_some() };
        let todo = split.to_do(shard)?;
        let mut run_loop = false;
        if let Some(loop_plan) = loop_plan.as_ref().filter(|_| split.runs_loop(shard)) {
            let seed = loop_plan.seeds[0];
            match lfrl_lab::shards::seed_state(&seed_store_url(&self.store, seed))? {
                SeedState::Fresh => run_loop = true,
                SeedState::Done => {}
                SeedState::Started(message) => {
                    return Err(crate::experiment::shards::seed_started(shard, seed, &message));
                }
            }
        }
        if !self.quiet {
            for warning in &self.warnings {
                eprintln!("warning: {warning}");
            }
            let waiting = todo.iter().filter(|&&j| split.needs_shared(j)).count();
            eprintln!(
                "shard {shard} ({from}): {}{} transfer runs ({waiting} from the shared model){}",
                if run_loop { "the lifelong loop, then " } else { "" },
                todo.len(),
                if todo.is_empty() { ", every one of it recorded" } else { "" }
            );
        }
        let (loop_steps, fusions) = if run_loop { self.loop_work() } else { (0, 0) };
        let total = loop_steps + todo.len() as u64 * self.settings.dqn.total_timesteps;
        let progress = Progress::new(total, fusions, &self.settings.fusion, self.quiet);
        crate::interrupt::install(experiment::INTERRUPT)?;
        if let Some(loop_plan) = loop_plan.as_ref().filter(|_| run_loop) {
            let result = lifelong::run(loop_plan, &progress)
                .map_err(|e| experiment::shards::loop_failed(e, shard, &loop_plan.seeds, &self.store))?;
            if result.partial(&loop_plan.envs).is_some() || crate::interrupt::requested() {
                progress.finish();
                let kept = experiment::loop_kept(&result, &loop_plan.envs, &loop_plan.store, &loop_plan.models_dir);
                let message = format!("kept {kept}; nothing recorded for --collect");
                return Err(crate::interrupt::Interrupted(message).into());
            }
            lfrl_lab::shards::put_loops(loop_plan, &result, None, &self.fingerprint)?;
        }
        let mut outcome = lfrl_lab::shards::TestShard::default();
        // The shared model is there: given, made here, or recorded by shard 1 before.
        let ready = match &loop_plan {
            None => true,
            Some(p) => run_loop || lfrl_lab::shards::loop_done(&self.store, p.seeds[0])?,
        };
        let (first, then): (Vec<u32>, Vec<u32>) =
            if ready { (Vec::new(), todo.clone()) } else { todo.iter().partition(|&&j| !split.needs_shared(j)) };
        // Runs from scratch need nothing: they run while the loop's shard works.
        add(&mut outcome, split.run(&first, None, &self.fingerprint, &progress)?);
        let mut shared = None;
        if !then.is_empty() && !crate::interrupt::requested() {
            shared = Some(self.shard_shared(shard)?);
            let model = shared
                .as_ref()
                .and_then(|s: &SharedModel| s.model.as_ref().map(|model| transfer::Shared { model, name: &s.name }));
            add(&mut outcome, split.run(&then, model, &self.fingerprint, &progress)?);
        }
        progress.finish();
        self.write_shard(shard, &split, run_loop, shared)?;
        println!(
            "shard {shard}: recorded {}{} transfer runs in {} ({} recorded before)",
            if run_loop { "the lifelong loop and " } else { "" },
            outcome.ran,
            experiment::seed_stores(&self.store),
            split.gather(&self.fingerprint, Some(shard))?.results.len() - outcome.ran
        );
        if crate::interrupt::requested() {
            let message = format!("{} transfer runs cut short and not recorded", outcome.stopped);
            return Err(crate::interrupt::Interrupted(message).into());
        }
        Ok(())
    }

    /// The shared model of a shard: `--from`, or the loop's last generation from the store,
    /// waited for (`--wait`) when the loop's shard has not recorded it yet.
    fn shard_shared(&self, shard: Shard) -> Result<SharedModel> {
        let Some(plan) = self.loop_plan() else {
            return Ok(self.given());
        };
        let say = |seeds: &[u64]| {
            eprintln!(
                "shard {shard}: waiting up to {} for the lifelong loop of {} (shard 1's) in {}",
                humantime::format_duration(self.wait),
                lfrl_lab::shards::seeds_text(seeds),
                experiment::seed_stores(&self.store)
            );
        };
        lfrl_lab::shards::wait_for_loops(&self.store, &plan.seeds, self.wait, &say, &crate::interrupt::requested)?;
        let gathered = lfrl_lab::shards::gather_loops(&plan, &self.fingerprint)?;
        self.loop_outputs(plan, gathered.lifelong, None, "the lifelong loop is missing in the store")
    }

    /// A shard's own `--out`: its transfer runs as the store holds them (and the loop's files
    /// when it ran the loop), labelled as the shard's.
    fn write_shard(
        &self,
        shard: Shard,
        split: &TransferSplit,
        ran_loop: bool,
        shared: Option<SharedModel>,
    ) -> Result<()> {
        let shared = match (shared, self.loop_plan()) {
            (Some(shared), _) => shared,
            (None, None) => self.given(),
            (None, Some(plan)) if ran_loop || lfrl_lab::shards::loop_done(&self.store, plan.seeds[0])? => {
                let gathered = lfrl_lab::shards::gather_loops(&plan, &self.fingerprint)?;
                self.loop_outputs(plan, gathered.lifelong, None, "the lifelong loop is missing in the store")?
            }
            (None, Some(_)) => SharedModel {
                model: None,
                name: "none".to_string(),
                shown: "none (not waited for: this shard has no run from it)".to_string(),
                lifelong: None,
            },
        };
        let gathered = split.gather(&self.fingerprint, Some(shard))?;
        let planned = gathered.results.len() + gathered.missing.len();
        let partial = Partial::new(format!(
            "shard {shard} of the experiment, {planned} of {} transfer runs{}; `--collect` gathers every shard's \
             from the store",
            split.plan.planned(),
            if split.runs_loop(shard) { " and the lifelong loop" } else { "" }
        ));
        let result = Transfer { results: gathered.results, planned, partial: Some(partial) };
        self.write(&result, &shared)?;
        Ok(())
    }

    pub fn collect(self) -> Result<()> {
        let plan = self.plan();
        let shared = match self.loop_plan() {
            None => self.given(),
            Some(loop_plan) => {
                let gathered = lfrl_lab::shards::gather_loops(&loop_plan, &self.fingerprint)?;
                let missing = gathered.missing.clone();
                let partial = experiment::shards::missing_partial(&missing, &missing, self.shards, "lifelong loop");
                let partial = partial.map(|mut p| {
                    p.what =
                        format!("the lifelong loop of {} missing in the store", lfrl_lab::shards::seeds_text(&missing));
                    p
                });
                self.loop_outputs(loop_plan, gathered.lifelong, partial, "the lifelong loop is missing in the store")?
            }
        };
        let split = TransferSplit { plan: &plan, base: &self.store, looped: shared.lifelong.is_some() };
        let gathered = split.gather(&self.fingerprint, None)?;
        let planned = plan.planned();
        let loop_partial = shared.lifelong.as_ref().and_then(|(_, partial, _)| partial.clone());
        let partial = experiment::shards::missing_runs_partial(
            "transfer runs",
            &gathered.missing,
            planned,
            self.shards,
            |run, n| split.shard_of(run, n),
            loop_partial.as_ref(),
        );
        if let Some(partial) = &partial {
            eprintln!("collect: {} in {}", partial.line(), experiment::seed_stores(&self.store));
        }
        let result = Transfer { results: gathered.results, planned, partial };
        let md = self.write(&result, &shared)?;
        print!("{md}");
        println!("collected {} of {planned} transfer runs; outputs in {}", result.results.len(), self.dir.display());
        Ok(())
    }
}

fn add(total: &mut lfrl_lab::shards::TestShard, more: lfrl_lab::shards::TestShard) {
    total.ran += more.ran;
    total.done += more.done;
    total.stopped += more.stopped;
}

fn transfer_markdown(
    result: &Transfer,
    arena: &str,
    shared: &str,
    seeds: &[u64],
    budget: u64,
    recipe: Recipe,
) -> String {
    let mut md = format!(
        "# Fig. 8: transfer approaches in {arena}\n\n{}Shared model: {shared}. {}, {budget} steps per run. \
         params: the shared model's parameters as the initial Q-network ({}); features: the shared \
         model frozen, its Q-values appended to the inputs (28 + 5) of a new network (exploration from 1.0); scratch: \
         a new network (exploration from 1.0).\n\n\
         | approach | steps to requirement | wall s to requirement | mean return | last five | spread between seeds |\n\
         |---|---|---|---|---|---|\n",
        result.partial.as_ref().map_or(String::new(), Partial::markdown),
        crate::inputs::count(seeds.len(), "seed"),
        recipe.describe_transfer()
    );
    for approach in Approach::TRANSFER {
        let runs = result.runs(approach);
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
                transfer::curve_spread(&runs, budget).map_or("-".into(), |s| format!("{s:.0}"))
            },
        ));
    }
    md.push_str(
        "\nSpread between seeds: the standard deviation across seeds of the mean return in each 5% window of the \
         budget, averaged over the windows (lower is more stable).\n",
    );
    md
}
