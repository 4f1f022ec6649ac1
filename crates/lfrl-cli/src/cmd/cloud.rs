//! `lfrl cloud evolve | run | status`: the cloud side of Algorithm 1 on a model store, with
//! `--eval` evaluating each new generation and storing the result beside it; `init`, `enroll`
//! and `readmit` (lift refusals) look after the store.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result};
use lfrl_cloud::{
    Books, Damaged, Evolution, EvolveConfig, Evolver, GenerationEvaluation, GenerationPage, PutOutcome, Store,
};
use lfrl_fusion::FusionConfig;
use lfrl_rl::EvalConfig;
use lfrl_sim::{ArenaSpec, SimConfig};

use crate::args::{Flags, FusionFlags, FusionSeed, Json, Quiet};
use crate::progress::BarObserver;

/// Help text of every `--store` flag.
const STORE_HELP: &str = "The model store: a folder, file:///path, s3://bucket/prefix (credentials from AWS_* variables) or memory://; every store operation gives up after 15 s";

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// One evolution: fuse every pending private with the latest generation into the next one.
    Evolve(EvolveArgs),
    /// Algorithm 1's loop: check the store every --every and evolve when enough privates wait.
    Run(RunArgs),
    /// Generations with their inputs and fits, their stored evaluations, pending privates,
    /// refused privates, damaged objects.
    Status(StatusArgs),
    /// Make a store and fix its observation and action spec (store.json, create-only): the
    /// default simulator's, or a model's. Without it the first upload fixes it.
    Init(InitArgs),
    /// Enroll a robot's public key (robots/NAME.json): a store that enrolls robots fuses only
    /// privates signed by their keys (`upload --key`, `train --upload URL --key`); a store that
    /// enrolls none is open and fuses every upload.
    Enroll(enroll::EnrollArgs),
    /// Lift the evolver's refusals of privates (refused/<sha256>.json): the next evolution judges
    /// them again as pending, e.g. with the --admit-arena FILE.toml or --trust they lacked.
    Readmit(readmit::ReadmitArgs),
}

#[derive(clap::Args)]
struct InitArgs {
    #[arg(long, value_name = "URL", help = STORE_HELP)]
    store: String,
    /// Take the spec of this model file instead of the default simulator's.
    #[arg(long, value_name = "MODEL.st")]
    like: Option<std::path::PathBuf>,
}

/// What `evolve` and `run` share.
#[derive(clap::Args)]
struct EvolveFlags {
    #[arg(long, value_name = "URL", help = STORE_HELP)]
    store: String,
    /// Evolve only when at least this many privates are pending.
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    min_privates: u64,
    #[command(flatten)]
    fusion: FusionFlags,
    #[command(flatten)]
    seed: FusionSeed,
    #[command(flatten)]
    admit: crate::args::AdmitFlags,
    /// Threads for sampling and scoring (default: all cores); the result does not depend on it.
    #[arg(long, value_name = "N", value_parser = crate::args::parse_threads)]
    threads: Option<usize>,
    /// Evaluate each new generation as it is published, greedily and without further training,
    /// in these arenas (built-in names or TOML files, e.g. env1,env2,test1; default simulator
    /// settings), and store the result with it as evals/<NNNNNN>.json (`cloud status` shows it).
    /// Costs --eval-episodes navigation and as many training-style episodes per arena.
    #[arg(long, value_name = "ARENA,..", value_delimiter = ',')]
    eval: Vec<String>,
    /// Navigation episodes per arena of --eval (each ends at the first goal); as many
    /// training-style episodes give the score.
    #[arg(long, value_name = "N", default_value_t = 100, requires = "eval")]
    eval_episodes: usize,
    /// Seed of the first --eval episode (episode i uses seed + i, as `lfrl eval --seed`).
    #[arg(long, value_name = "S", default_value_t = 0, requires = "eval")]
    eval_seed: u64,
}

/// What `--eval` asks: the arenas, loaded, and the episodes.
struct EvalPlan {
    arenas: Vec<ArenaSpec>,
    config: EvalConfig,
    threads: usize,
}

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print one JSON object: generation, key, sha256, fused privates, refused, \
    fit, seconds, and the evaluation (`null` without --eval)")))]
struct EvolveArgs {
    #[command(flatten)]
    evolve: EvolveFlags,
    /// First reconcile the store in full: find the privates no journal entry names (uploaded by
    /// a build before the journal, or by an upload stopped before its entry) and write their
    /// entries. Reads every generation, lineage record and key of privates/.
    #[arg(long)]
    reconcile: bool,
    /// Print the store requests made (objects read and their bytes, listings, keys listed,
    /// writes) on stderr.
    #[arg(long)]
    stats: bool,
    #[command(flatten)]
    json: Json,
    #[command(flatten)]
    quiet: Quiet,
}

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("One JSON object per check instead of a log line")))]
struct RunArgs {
    #[command(flatten)]
    evolve: EvolveFlags,
    /// Time between checks of the store, e.g. 60s, 5m, 1h30m.
    #[arg(long, value_name = "DURATION", default_value = "60s", value_parser = parse_duration)]
    every: Duration,
    /// Stop after publishing this many generations (default: run until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "N")]
    generations: Option<u64>,
    #[command(flatten)]
    json: Json,
}

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print one JSON object")))]
struct StatusArgs {
    #[arg(long, value_name = "URL", help = STORE_HELP)]
    store: String,
    /// List at most N generations: the latest N, or N from --since (0: all). Only the listed
    /// generations' models and evaluations are read.
    #[arg(long, value_name = "N", default_value_t = 10)]
    limit: usize,
    /// List the generations from this one on (1 for 1G).
    #[arg(long, value_name = "GENERATION", value_parser = clap::value_parser!(u32).range(1..))]
    since: Option<u32>,
    /// Print the store requests made (objects read, listings, keys listed, writes) on stderr.
    #[arg(long)]
    stats: bool,
    #[command(flatten)]
    json: Json,
}

pub fn run(args: Args) -> Result<()> {
    match args.command {
        Command::Evolve(args) => {
            let (store, config, eval) = evolve_job(&args.evolve, false)?;
            if args.reconcile {
                let adopted = lfrl_cloud::Books::reconcile(&store, RECONCILE_MIN_AGE)?;
                if !args.quiet.quiet && !args.json.json {
                    eprintln!("reconciled: {} privates without a journal entry found", adopted.len());
                }
            }
            run_evolve(&store, &config, eval.as_ref(), args.json.json, args.quiet.quiet)?;
            if args.stats {
                eprintln!("store requests: {}", store.requests());
            }
            Ok(())
        }
        Command::Run(args) => {
            let (store, config, eval) = evolve_job(&args.evolve, true)?;
            run_loop(&store, &config, eval.as_ref(), &args)
        }
        Command::Status(args) => {
            crate::store_input::check_lasting("--store", &args.store)?;
            let store = Store::open(&args.store)?;
            status(&store, &args)?;
            if args.stats {
                eprintln!("store requests: {}", store.requests());
            }
            Ok(())
        }
        Command::Init(args) => init(&args),
        Command::Enroll(args) => enroll::run(&args),
        Command::Readmit(args) => readmit::run(&args),
    }
}

/// Age a private must have for `--reconcile` to write its journal entry (a younger one's upload
/// may still be writing it).
const RECONCILE_MIN_AGE: Duration = Duration::from_secs(600);

/// `cloud init`: write store.json with the spec, create-only.
fn init(args: &InitArgs) -> Result<()> {
    let spec = match &args.like {
        Some(file) => {
            let bytes = lfrl_sim::read_capped(file, lfrl_rl::MAX_MODEL_FILE_BYTES, "a model file")
                .with_context(|| format!("--like {}", file.display()))?;
            let model = lfrl_rl::ModelFile::from_bytes(&bytes).with_context(|| format!("--like {}", file.display()))?;
            lfrl_cloud::StoreSpec::of(&model)
        }
        None => {
            let sim = SimConfig::default();
            lfrl_cloud::StoreSpec { obs: lfrl_rl::obs_spec(&sim), actions: lfrl_rl::action_spec() }
        }
    };
    crate::store_input::check_lasting("--store", &args.store)?;
    let store = Store::open_or_create(&args.store)?;
    let outcome = store.init(&spec)?;
    let described = lfrl_rl::describe_spec(&spec.obs, &spec.actions);
    match (outcome, store.spec()) {
        (PutOutcome::Created, _) => println!("store {}: made, for models of {described}", store.url()),
        (PutOutcome::AlreadyExists, Some(_)) => {
            println!("store {}: already a store for models of {described}", store.url());
        }
        (PutOutcome::AlreadyExists, None) => println!(
            "store {}: already a store, made before its spec was recorded: its models are checked against its latest generation",
            store.url()
        ),
    }
    Ok(())
}

fn parse_duration(text: &str) -> Result<Duration, String> {
    let duration = humantime::parse_duration(text).map_err(|e| format!("{e} (e.g. 30s, 5m, 1h30m)"))?;
    if duration < Duration::from_millis(10) {
        return Err("must be at least 10ms".to_string());
    }
    Ok(duration)
}

/// The store, the evolution settings and the evaluation of the flags, checked before any work.
/// `create`: a local store folder that does not exist is made (`cloud run` may start before any
/// robot).
fn evolve_job(flags: &EvolveFlags, create: bool) -> Result<(Store, EvolveConfig, Option<EvalPlan>)> {
    let fusion: FusionConfig = flags.fusion.resolve(Some(flags.seed))?.0;
    let eval = if flags.eval.is_empty() {
        None
    } else {
        let config =
            EvalConfig { episodes: flags.eval_episodes, score_episodes: flags.eval_episodes, seed: flags.eval_seed };
        let mut names = Flags::default();
        names.set(true, "episodes", "--eval-episodes");
        names.set(true, "score_episodes", "--eval-episodes");
        names.set(true, "seed", "--eval-seed");
        config.validate().map_err(|e| names.rl(e))?;
        let mut arenas: Vec<ArenaSpec> = Vec::new();
        for name in &flags.eval {
            let arena = crate::inputs::load_arena(name).with_context(|| format!("--eval {name}"))?;
            if !arenas.iter().any(|a| a.name == arena.name) {
                arenas.push(arena);
            }
        }
        Some(EvalPlan { arenas, config, threads: flags.threads.unwrap_or(0) })
    };
    crate::store_input::check_lasting("--store", &flags.store)?;
    let store = if create { Store::open_or_create(&flags.store)? } else { Store::open(&flags.store)? };
    let min_privates = usize::try_from(flags.min_privates).expect("at most 100,000");
    let admission = flags.admit.resolve(&[])?;
    Ok((store, EvolveConfig { min_privates, fusion, threads: flags.threads.unwrap_or(0), admission }, eval))
}

/// Evaluate the generation `evolution` published, if any and if `--eval` asks, and store the
/// result with it. `None` when there is nothing to evaluate.
fn evaluate_published(
    store: &Store,
    evolution: &Evolution,
    eval: Option<&EvalPlan>,
) -> Result<Option<(GenerationEvaluation, PutOutcome)>> {
    let (Some(published), Some(plan)) = (&evolution.published, eval) else { return Ok(None) };
    let evaluation = lfrl_cloud::evaluate_generation(
        published.generation,
        &published.model,
        &plan.arenas,
        &SimConfig::default(),
        &plan.config,
        plan.threads,
    )?;
    let outcome = store.put_evaluation(&evaluation)?;
    Ok(Some((evaluation, outcome)))
}

/// One line about a stored evaluation: `evaluated 2G (evals/000002.json, 100 episodes from seed
/// 0, 3.1 s): env1 success 0.930 collision 0.020 timeout 0.050 SPL 0.812 score 2301.2; ..`.
fn evaluation_line(evaluation: &GenerationEvaluation, outcome: PutOutcome) -> String {
    let results: Vec<String> = evaluation
        .results
        .iter()
        .map(|r| {
            format!(
                "{} success {:.3} collision {:.3} timeout {:.3} SPL {:.3} score {:.1}",
                r.env, r.success_rate, r.collision_rate, r.timeout_rate, r.spl, r.mean_score
            )
        })
        .collect();
    let first = evaluation.results.first();
    format!(
        "evaluated {}G ({}{}, {} episodes from seed {}, {:.1} s): {}",
        evaluation.generation,
        lfrl_cloud::Key::evaluation(evaluation.generation).map_or_else(|_| "-".to_string(), |k| k.to_string()),
        if outcome == PutOutcome::AlreadyExists { ", already stored: kept the first" } else { "" },
        first.map_or(0, |r| r.episodes),
        first.map_or(0, |r| r.seed),
        evaluation.seconds,
        results.join("; ")
    )
}

fn run_evolve(store: &Store, config: &EvolveConfig, eval: Option<&EvalPlan>, json: bool, quiet: bool) -> Result<()> {
    let mut progress = BarObserver::new(quiet || json);
    let evolution = Evolver::new(store, config.clone()).evolve(&mut progress);
    progress.finish();
    let evolution = evolution?;
    if !json {
        for damaged in &evolution.damaged {
            eprintln!("warning: damaged {}: {}", damaged.key, damaged.reason);
        }
        for refused in &evolution.refused {
            eprintln!("warning: refused privates/{}.st: {}", refused.sha256, refused.reason);
        }
        println!("{}", evolution_line(&evolution, config.min_privates));
    }
    if let (Some(published), Some(plan)) = (&evolution.published, eval)
        && !quiet
        && !json
    {
        eprintln!(
            "evaluating {}G in {} ({} episodes each)",
            published.generation,
            plan.arenas.iter().map(|a| a.name.as_str()).collect::<Vec<_>>().join(", "),
            plan.config.episodes
        );
    }
    let evaluation =
        evaluate_published(store, &evolution, eval).context("the generation was published; its evaluation failed")?;
    if json {
        let mut value = evolution_json(store, &evolution);
        value["evaluation"] = serde_json::to_value(evaluation.as_ref().map(|(e, _)| e))?;
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else if let Some((evaluation, outcome)) = &evaluation {
        println!("{}", evaluation_line(evaluation, *outcome));
    }
    Ok(())
}

/// How admission judged each private it drove: `{private, arena, admitted, success_rate,
/// collision_rate, previous_success_rate, episodes, reason}`.
fn admission_json(results: &[lfrl_cloud::AdmissionResult]) -> serde_json::Value {
    let rows: Vec<serde_json::Value> = results
        .iter()
        .map(|r| {
            serde_json::json!({
                "private": r.name,
                "arena": r.arena,
                "admitted": r.refusal.is_none(),
                "tested": r.report.is_some(),
                "success_rate": r.report.as_ref().map(|e| e.success_rate),
                "collision_rate": r.report.as_ref().map(|e| e.collision_rate),
                "previous_success_rate": r.previous_success,
                "episodes": r.report.as_ref().map(|e| e.episodes),
                "reason": r.refusal,
            })
        })
        .collect();
    serde_json::Value::Array(rows)
}

/// What the publish check did: `{arenas, skipped, previous: [{arena, success_rate, ..}],
/// privates: [..], candidate: [..], previous_stored, fusions, refused: [{sha256, reason}],
/// seconds}`.
fn gate_json(gate: &lfrl_cloud::GateReport) -> serde_json::Value {
    let rates = |reports: &[lfrl_rl::EvalReport]| -> Vec<serde_json::Value> {
        reports
            .iter()
            .map(|r| {
                serde_json::json!({
                    "arena": r.env, "success_rate": r.success_rate, "collision_rate": r.collision_rate,
                    "episodes": r.episodes,
                })
            })
            .collect()
    };
    let refused: Vec<serde_json::Value> =
        gate.refused.iter().map(|r| serde_json::json!({ "sha256": r.sha256, "reason": r.reason })).collect();
    serde_json::json!({
        "arenas": gate.arenas,
        "skipped": gate.skipped,
        "previous": rates(&gate.previous),
        "privates": rates(&gate.privates),
        "candidate": rates(&gate.candidate),
        "previous_stored": gate.previous_stored,
        "fusions": gate.fusions,
        "refused": refused,
        "seconds": gate.seconds,
    })
}

/// One line about an evolution, as `cloud run` logs each check.
fn evolution_line(evolution: &Evolution, min_privates: usize) -> String {
    let latest = evolution.latest.map_or("none".to_string(), |g| format!("{g}G"));
    match &evolution.published {
        Some(p) => {
            let fit = &p.report.fit;
            let from = p.previous.map_or("as the first generation".to_string(), |g| format!("onto {g}G"));
            let retried =
                if p.retried { " (the fusion of an earlier check, whose publish failed, written again)" } else { "" };
            format!(
                "published {}G ({}){retried}: fused {} of {} pending {from}, fit r2 {:.3} agreement {:.1}%, {} refused, {:.1} s{}",
                p.generation,
                p.key,
                p.fused.len(),
                evolution.pending,
                fit.r2,
                100.0 * fit.action_agreement,
                evolution.refused.len(),
                evolution.seconds,
                admission_note(evolution)
            )
        }
        None if evolution.lost_races > 0 => format!(
            "latest {latest}: lost {}: another evolver published it first{}, nothing written by this one; {} pending, {:.1} s",
            evolution.lost_to.map_or("the generation".to_string(), |g| format!("{g}G")),
            if evolution.lost_races > 1 {
                format!(" ({} generations lost in a row)", evolution.lost_races)
            } else {
                String::new()
            },
            evolution.pending,
            evolution.seconds
        ),
        None if !evolution.refused.is_empty() && evolution.pending >= min_privates => format!(
            "latest {latest}: nothing evolved: {} pending, {} refused (see the warnings), none left to fuse, {:.1} s",
            evolution.pending,
            evolution.refused.len(),
            evolution.seconds
        ),
        None => format!(
            "latest {latest}: {} pending (evolving needs {min_privates}), {} refused, {:.1} s",
            evolution.pending,
            evolution.refused.len(),
            evolution.seconds
        ),
    }
}

/// `(admission: 2 privates driven, 0.4 s; publish check in 3 arenas, 0.2 s)`, when either ran.
fn admission_note(evolution: &Evolution) -> String {
    let mut notes = Vec::new();
    if !evolution.admission.is_empty() {
        let driven = evolution.admission.iter().filter(|r| r.report.is_some()).count();
        notes.push(format!("admission: {driven} driven, {:.1} s", evolution.admission_seconds));
    }
    if let Some(gate) = &evolution.gate {
        let fusions =
            if gate.fusions > 0 { format!(", {} leave-one-out fusions", gate.fusions) } else { String::new() };
        let arenas = match gate.arenas.len() {
            0 => "nothing to compare with, evaluation stored".to_string(),
            1 => format!("compared in {}", gate.arenas[0]),
            n => format!("compared in {n} arenas"),
        };
        notes.push(format!("publish check: {arenas}{fusions}, {:.1} s", gate.seconds));
    }
    if notes.is_empty() { String::new() } else { format!(" ({})", notes.join("; ")) }
}

fn evolution_json(store: &Store, evolution: &Evolution) -> serde_json::Value {
    let published = evolution.published.as_ref().map(|p| {
        serde_json::json!({
            "generation": p.generation,
            "key": p.key.as_str(),
            "sha256": p.sha256,
            "previous": p.previous,
            "fused": p.fused,
            "created": p.created,
            "retried": p.retried,
            "fit": p.report.fit,
            "inputs": p.report.inputs,
            "fusion_seconds": p.report.seconds,
        })
    });
    let refused: Vec<serde_json::Value> =
        evolution.refused.iter().map(|r| serde_json::json!({ "sha256": r.sha256, "reason": r.reason })).collect();
    serde_json::json!({
        "store": store.url(),
        "time": humantime::format_rfc3339_seconds(SystemTime::now()).to_string(),
        "published": published,
        "latest": evolution.latest,
        "pending": evolution.pending,
        "refused": refused,
        "admission": admission_json(&evolution.admission),
        "admission_seconds": evolution.admission_seconds,
        "gate": evolution.gate.as_ref().map(gate_json),
        "gate_seconds": evolution.gate.as_ref().map_or(0.0, |g| g.seconds),
        "lost_races": evolution.lost_races,
        "lost_to": evolution.lost_to,
        "damaged": damaged_json(&evolution.damaged),
        "seconds": evolution.seconds,
        "requests": store.requests(),
    })
}

/// Algorithm 1's loop. The first Ctrl-C or SIGTERM stops it after the current check (a fusion
/// in progress finishes and is published); a second one exits at once (nothing half-written:
/// every store write is whole or absent).
fn run_loop(store: &Store, config: &EvolveConfig, eval: Option<&EvalPlan>, args: &RunArgs) -> Result<()> {
    let signals = Arc::new(AtomicUsize::new(0));
    let handler_signals = Arc::clone(&signals);
    ctrlc::set_handler(move || {
        if handler_signals.fetch_add(1, Ordering::SeqCst) >= 1 {
            eprintln!("second interrupt: exiting now");
            std::process::exit(130);
        }
        eprintln!("interrupt: stopping after the current check (again to exit now)");
    })
    .context("cannot install the Ctrl-C handler")?;
    let stopped = || signals.load(Ordering::SeqCst) > 0;
    eprintln!(
        "lfrl cloud run: store {}, a check every {}, evolving at {} pending",
        store.url(),
        humantime::format_duration(args.every),
        config.min_privates
    );
    let mut published = 0u64;
    let mut check = 0u64;
    // Keeps a fusion whose publish failed, to write it again at the next check.
    let mut evolver = Evolver::new(store, config.clone());
    while !stopped() {
        check += 1;
        let started = Instant::now();
        // A failed check (the store unreachable for a moment) is logged; the loop goes on.
        // A fusion's stages, as `cloud evolve` shows them (a fusion can take many seconds).
        let mut progress = BarObserver::new(args.json.json);
        let evolution = evolver.evolve(&mut progress);
        progress.finish();
        match evolution {
            Ok(evolution) => {
                published += u64::from(evolution.published.is_some());
                // A failed evaluation is logged too; the generation stays published.
                let evaluation = evaluate_published(store, &evolution, eval);
                let time = humantime::format_rfc3339_seconds(SystemTime::now());
                if args.json.json {
                    let mut value = evolution_json(store, &evolution);
                    value["check"] = check.into();
                    if eval.is_some() {
                        value["evaluation"] = match &evaluation {
                            Ok(evaluation) => serde_json::to_value(evaluation.as_ref().map(|(e, _)| e))?,
                            Err(error) => serde_json::json!({ "error": format!("{error:#}") }),
                        };
                    }
                    println!("{}", serde_json::to_string(&value)?);
                } else {
                    for damaged in &evolution.damaged {
                        println!("{time} check {check}: damaged {}: {}", damaged.key, damaged.reason);
                    }
                    for refused in &evolution.refused {
                        println!("{time} check {check}: refused privates/{}.st: {}", refused.sha256, refused.reason);
                    }
                    println!("{time} check {check}: {}", evolution_line(&evolution, config.min_privates));
                    match &evaluation {
                        Ok(Some((evaluation, outcome))) => {
                            println!("{time} check {check}: {}", evaluation_line(evaluation, *outcome));
                        }
                        Ok(None) => {}
                        Err(error) => eprintln!("{time} check {check}: evaluation error: {error:#}"),
                    }
                }
            }
            Err(error) => {
                let time = humantime::format_rfc3339_seconds(SystemTime::now());
                let kept = evolver
                    .unpublished()
                    .map_or(String::new(), |g| format!(" (the fused {g}G is kept: the next check writes it again)"));
                eprintln!("{time} check {check}: error: {error}{kept}");
            }
        }
        if args.generations.is_some_and(|n| published >= n) {
            break;
        }
        // Sleep until the next check, waking for a signal.
        while !stopped() && started.elapsed() < args.every {
            std::thread::sleep((args.every - started.elapsed().min(args.every)).min(Duration::from_millis(100)));
        }
    }
    eprintln!("lfrl cloud run: stopped after {check} checks, {published} generations published");
    if stopped() {
        std::process::exit(130);
    }
    Ok(())
}

/// What `cloud status` shows: the books, the page of generations listed, and every generation
/// known to be damaged.
struct StatusView {
    books: Books,
    page: GenerationPage,
    unreadable: Vec<(u32, String)>,
    limit: Option<usize>,
    /// The robots the store enrolls (none: an open store).
    enrollments: lfrl_cloud::Enrollments,
}

fn status(store: &Store, args: &StatusArgs) -> Result<()> {
    let mut books = Books::read(store, false)?;
    // Every generation after the index read, so that a damaged one is listed.
    books.read_models(store)?;
    let limit = (args.limit > 0).then_some(args.limit);
    let page = books.page(store, args.since, limit)?;
    let mut unreadable = books.unreadable.clone();
    for (generation, reason) in &page.unreadable {
        if !unreadable.iter().any(|(g, _)| g == generation) {
            unreadable.push((*generation, reason.clone()));
        }
    }
    unreadable.sort_by_key(|(g, _)| *g);
    let enrollments = store.enrollments()?;
    let view = StatusView { books, page, unreadable, limit, enrollments };
    // A damaged evaluation record is listed, and the rest of the status still is.
    let evaluations =
        view.page.evaluations(store).map(|(evaluations, damaged)| (held(&view.page, evaluations), damaged));
    if args.json.json {
        println!("{}", serde_json::to_string_pretty(&status_json(store, &view, &evaluations))?);
        return Ok(());
    }
    let state = &view.books;
    let time = |t: SystemTime| humantime::format_rfc3339_seconds(t).to_string();
    let pending: Vec<_> = state.pending().collect();
    let damaged_generations = match view.unreadable.as_slice() {
        [] => String::new(),
        unreadable => {
            let names: Vec<String> = unreadable.iter().map(|(g, _)| format!("{g}G")).collect();
            format!(", {} damaged: {}", unreadable.len(), names.join(", "))
        }
    };
    println!(
        "store {}: {} generations (latest {}{damaged_generations}), {} privates, {} pending, {} refused",
        store.url(),
        state.generations,
        state.latest.map_or("none".to_string(), |g| format!("{g}G")),
        state.privates_count,
        pending.len(),
        state.refused.len()
    );
    println!("{}", robots_line(&view.enrollments));
    if !view.page.generations.is_empty() {
        println!();
        println!(
            "{:>4}  {:<20}  {:>8}  {:>7}  {:>9}  {:>11}  inputs",
            "gen", "published", "privates", "r2", "agreement", "env steps"
        );
        for g in &view.page.generations {
            let arenas = inputs_summary(&g.inputs);
            println!(
                "{:>3}G  {:<20}  {:>8}  {:>7.3}  {:>8.1}%  {:>11}  {}",
                g.generation,
                time(g.published),
                g.private_hashes().count(),
                g.fit.r2,
                100.0 * g.fit.action_agreement,
                g.env_steps,
                arenas
            );
        }
    }
    for (generation, reason) in &view.unreadable {
        let lineage = if state.unknown_lineage.contains(generation) {
            "what it fused is unknown (no lineage record)"
        } else {
            "its privates are known from lineage/"
        };
        println!("{generation:>3}G  damaged: {reason}; {lineage}");
    }
    let shown = view.page.generations.len() + view.page.unreadable.len();
    if u32::try_from(shown).is_ok_and(|shown| shown < state.generations) {
        println!(
            "(listed {shown} of {} generations, from {}G: --since GENERATION and --limit N list others, --limit 0 all)",
            state.generations, view.page.since
        );
    }
    print_evaluations(&evaluations);
    print_privates(state, &pending);
    let mut damaged = state.damaged.clone();
    if let Ok((_, evals)) = &evaluations {
        damaged.extend(evals.iter().cloned());
    }
    damaged.extend(view.enrollments.damaged.iter().cloned());
    if !damaged.is_empty() {
        println!();
        println!("damaged (listed, not used; a good write replaces them):");
        for d in &damaged {
            println!("  {}  {}", d.key, d.reason);
        }
    }
    Ok(())
}

/// The evaluations of the generations the store holds (an evaluation of another model under a
/// generation's number, left before it was published, is not this generation's).
fn held(page: &GenerationPage, evaluations: Vec<GenerationEvaluation>) -> Vec<GenerationEvaluation> {
    evaluations
        .into_iter()
        .filter(|e| page.generations.iter().any(|g| g.generation == e.generation && g.sha256 == e.sha256))
        .collect()
}

type Evaluations = lfrl_cloud::Result<(Vec<GenerationEvaluation>, Vec<Damaged>)>;

fn print_evaluations(evaluations: &Evaluations) {
    match evaluations {
        Ok((evaluations, _)) if !evaluations.is_empty() => {
            println!();
            println!("evaluations (greedy, without further training; evals/):");
            println!(
                "{:>4}  {:<10}  {:>8}  {:>6}  {:>7}  {:>9}  {:>7}  {:>5}  {:>8}",
                "gen", "arena", "episodes", "seed", "success", "collision", "timeout", "SPL", "score"
            );
            for evaluation in evaluations {
                for r in &evaluation.results {
                    println!(
                        "{:>3}G  {:<10}  {:>8}  {:>6}  {:>7.3}  {:>9.3}  {:>7.3}  {:>5.3}  {:>8.1}",
                        evaluation.generation,
                        r.env,
                        r.episodes,
                        r.seed,
                        r.success_rate,
                        r.collision_rate,
                        r.timeout_rate,
                        r.spl,
                        r.mean_score
                    );
                }
            }
        }
        Ok(_) => {}
        Err(error) => {
            println!();
            println!("evaluations unreadable: {error}");
        }
    }
}

fn print_privates(state: &Books, pending: &[&lfrl_cloud::PrivateInfo]) {
    let time = |t: SystemTime| humantime::format_rfc3339_seconds(t).to_string();
    if !pending.is_empty() {
        println!();
        println!("pending (fused by the next evolution):");
        for p in pending {
            println!("  {}  uploaded {}  {} bytes", p.key, time(p.uploaded), p.size);
        }
    }
    if !state.refused.is_empty() {
        println!();
        println!("refused by the evolver:");
        for r in &state.refused {
            println!("  {}  {}  {}", r.key, time(r.time), r.reason);
        }
        println!("(lift a refusal with `lfrl cloud readmit --store URL SHA256`)");
    }
}

/// `robots: open (no robot enrolled: every upload is fused)`, or `robots: 2 enrolled (tb3-a,
/// tb3-b): only their signed privates are fused`.
fn robots_line(enrollments: &lfrl_cloud::Enrollments) -> String {
    if !enrollments.is_enrolled() {
        return "robots: open (no robot enrolled: every upload is fused)".to_string();
    }
    let damaged = match enrollments.damaged.len() {
        0 => String::new(),
        n => format!(", {n} enrollment(s) damaged (listed below)"),
    };
    format!(
        "robots: {} enrolled ({}){damaged}: only their signed privates are fused",
        enrollments.robots.len(),
        enrollments.names().join(", ")
    )
}

fn damaged_json(damaged: &[Damaged]) -> Vec<serde_json::Value> {
    damaged.iter().map(|d| serde_json::json!({ "key": d.key, "reason": d.reason })).collect()
}

/// A generation's inputs in a few words: `env1:1fd04f7c env2:6255e6f8 onto 1G`, or counts per
/// arena when there are many (`20 privates (env1 5, env2 5, env3 5, env4 5) onto 49G`).
fn inputs_summary(inputs: &[lfrl_rl::FusedInput]) -> String {
    let shared: Vec<String> = inputs.iter().filter_map(|i| i.generation.map(|g| format!("{g}G"))).collect();
    let privates: Vec<&lfrl_rl::FusedInput> = inputs.iter().filter(|i| i.role == lfrl_rl::InputRole::Private).collect();
    let mut words: Vec<String> = if privates.len() <= 6 {
        privates.iter().map(|i| format!("{}:{}", i.arena, &i.sha256[..8])).collect()
    } else {
        let mut counts = std::collections::BTreeMap::new();
        for input in &privates {
            *counts.entry(input.arena.as_str()).or_insert(0usize) += 1;
        }
        let counts: Vec<String> = counts.iter().map(|(arena, n)| format!("{arena} {n}")).collect();
        vec![format!("{} privates ({})", privates.len(), counts.join(", "))]
    };
    words.extend(shared.into_iter().map(|g| format!("onto {g}")));
    words.join(" ")
}

fn status_json(store: &Store, view: &StatusView, evaluations: &Evaluations) -> serde_json::Value {
    let state = &view.books;
    let time = |t: SystemTime| humantime::format_rfc3339_seconds(t).to_string();
    let generations: Vec<serde_json::Value> = view
        .page
        .generations
        .iter()
        .map(|g| {
            serde_json::json!({
                "generation": g.generation,
                "key": g.key,
                "sha256": g.sha256,
                "published": time(g.published),
                "inputs": g.inputs,
                "fit": g.fit,
                "env_steps": g.env_steps,
                "fusion_config": serde_json::from_str::<serde_json::Value>(&g.fusion_config).ok(),
                "size": g.size,
            })
        })
        .collect();
    let unreadable: Vec<serde_json::Value> = view
        .unreadable
        .iter()
        .map(|(generation, reason)| {
            serde_json::json!({
                "generation": generation, "reason": reason, "lineage_known": !state.unknown_lineage.contains(generation),
            })
        })
        .collect();
    let privates = |filter: &dyn Fn(&lfrl_cloud::PrivateInfo) -> bool| -> Vec<serde_json::Value> {
        state
            .privates
            .iter()
            .filter(|p| filter(p))
            .map(|p| {
                serde_json::json!({
                    "sha256": p.sha256, "key": p.key, "uploaded": time(p.uploaded), "size": p.size, "fused_in": p.fused_in,
                })
            })
            .collect()
    };
    let refused: Vec<serde_json::Value> = state
        .refused
        .iter()
        .map(|r| serde_json::json!({ "sha256": r.sha256, "key": r.key, "reason": r.reason, "time": time(r.time) }))
        .collect();
    let mut damaged = state.damaged.clone();
    if let Ok((_, evals)) = evaluations {
        damaged.extend(evals.iter().cloned());
    }
    damaged.extend(view.enrollments.damaged.iter().cloned());
    let (evaluations, evaluations_error) = match evaluations {
        Ok((evaluations, _)) => (serde_json::to_value(evaluations).expect("evaluations serialize"), None),
        Err(error) => (serde_json::Value::Array(Vec::new()), Some(error.to_string())),
    };
    serde_json::json!({
        "store": store.url(),
        "latest": state.latest,
        "generations": generations,
        "generations_count": state.generations,
        "listing": { "since": view.page.since, "limit": view.limit, "shown": view.page.generations.len() + view.page.unreadable.len() },
        "index": state.index,
        "unreadable": unreadable,
        "privates": state.privates_count,
        "pending": privates(&|p| p.fused_in.is_none() && !p.refused),
        "fused": privates(&|p| p.fused_in.is_some()),
        "fused_count": state.fused_count,
        "journal": state.journal,
        "refused": refused,
        "evaluations": evaluations,
        "evaluations_error": evaluations_error,
        "damaged": damaged_json(&damaged),
        "enrolled_robots": view.enrollments.names(),
        "requests": store.requests(),
    })
}

mod enroll;
mod readmit;
