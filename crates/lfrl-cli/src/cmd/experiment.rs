//! What `lfrl lifelong` and `lfrl reproduce` share: batches of training runs spread over the
//! cores under one progress bar, fusion rounds, the lifelong chain, per-run metrics and tables.
//!
//! Every run is deterministic on its own (see `lfrl_rl::train`) and every fusion is
//! deterministic for any thread count, so an experiment gives the same numbers (except wall
//! times) whatever `--threads` is.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use indicatif::{HumanCount, ProgressBar, ProgressDrawTarget, ProgressStyle};
use lfrl_fusion::{FusionConfig, FusionInput, FusionOutcome};
use lfrl_rl::{
    DqnConfig, EpisodeReport, EpsilonSchedule, MetricsReport, ModelFile, Start, TrainObserver, TrainOutcome,
    TrainRequest,
};
use lfrl_sim::{ArenaSpec, DT, SimConfig};
use serde::Serialize;

use crate::csv_rows::{Decimals, writer_with_header};

/// Seed offset between robots of the same seed (`--robots 2`): robot r trains with seed + r * 1000.
pub const ROBOT_SEED_STRIDE: u64 = 1000;

/// The flags every experiment takes: seeds, output folder, threads, quiet.
#[derive(clap::Args)]
pub struct Common {
    /// Number of seeds (first, first + 1, ..).
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub seeds: usize,
    /// First seed.
    #[arg(long, default_value_t = 1, value_name = "S")]
    pub seed: u64,
    /// Output folder (default: runs/<time>-<experiment>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write into an --out folder that is not empty (a previous run's files there are overwritten).
    #[arg(long)]
    pub force: bool,
    /// Threads (default: all cores).
    #[arg(long, value_name = "N", value_parser = super::parse_threads)]
    pub threads: Option<usize>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

/// One training run of an experiment and what identifies it in tables.
pub struct Run {
    /// e.g. `generic`, `lfrl`, `shared`, `generic2`, `scratch`, `params`, `features`.
    pub approach: String,
    /// Experiment seed (the run's own seed adds the robot offset).
    pub seed: u64,
    /// 0-based robot index (multi-robot lifelong runs).
    pub robot: usize,
    pub request: TrainRequest,
}

/// A finished run.
pub struct RunResult {
    pub approach: String,
    pub arena: String,
    pub seed: u64,
    pub robot: usize,
    pub budget: u64,
    pub outcome: TrainOutcome,
    /// `(global_step, episodic_return)` of every episode.
    pub curve: Vec<(u64, f32)>,
}

impl RunResult {
    /// Environment steps to 5 consecutive episodes at or above the requirement.
    pub fn steps_to_requirement(&self) -> Option<u64> {
        self.outcome.requirement_step
    }

    /// Simulated seconds to the requirement (steps x 0.2 s).
    pub fn sim_s_to_requirement(&self) -> Option<f64> {
        self.outcome.requirement_step.map(|s| s as f64 * f64::from(DT))
    }

    /// Mean return over every training episode (the paper's "average score").
    pub fn mean_return(&self) -> Option<f64> {
        mean(self.outcome.returns.iter().map(|&r| f64::from(r)))
    }

    /// Mean return of the last five training episodes.
    pub fn last5_return(&self) -> Option<f64> {
        let r = &self.outcome.returns;
        mean(r[r.len().saturating_sub(5)..].iter().map(|&r| f64::from(r)))
    }

    /// Steps to requirement, or the budget when not met (for ranking; a censored value).
    pub fn steps_or_budget(&self) -> u64 {
        self.outcome.requirement_step.unwrap_or(self.budget)
    }
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Mean and sample standard deviation (0 for one value), or `None` for none.
pub fn mean_std(values: &[f64]) -> Option<(f64, f64)> {
    let m = mean(values.iter().copied())?;
    let var = if values.len() > 1 {
        values.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (values.len() - 1) as f64
    } else {
        0.0
    };
    Some((m, var.sqrt()))
}

/// One progress bar over every environment step and fusion of an experiment, with an ETA.
///
/// The bar counts work in env steps: a run's steps as it takes them, and each fusion epoch as
/// [`fusion_epoch_work`] steps. So the bar moves and the ETA holds while the models distil
/// (it counted env steps alone, and showed ETAs of days while the generations fused).
pub struct Progress {
    bar: ProgressBar,
    /// Env steps and fusions done and planned, for the plain line.
    counts: Arc<Counts>,
    /// Env steps one fusion epoch counts for.
    epoch_work: u64,
    /// Epochs a fusion has at most (its share of the bar until it ends).
    max_epochs: u64,
    /// When stderr is not a terminal (nohup, CI logs), where the bar draws nothing: a thread
    /// that prints a plain progress line every [`PLAIN_INTERVAL`], stopped by `finish`.
    plain: Option<(Arc<AtomicBool>, std::thread::JoinHandle<()>)>,
}

/// What an experiment's work is made of.
#[derive(Default)]
struct Counts {
    env_done: AtomicU64,
    env_total: AtomicU64,
    fusions_done: AtomicU64,
    fusions_total: u64,
}

/// The env steps a fusion epoch counts for on the progress bar: its Adam steps over the
/// training samples, at the cost of DQN steps (one simulator step and one update of batch 64
/// each): 1/128 step per sample, the README's measured ratio, scaled by the student's
/// parameters against the default 64-64 network's.
pub fn fusion_epoch_work(config: &FusionConfig) -> u64 {
    use lfrl_rl::network::{layer_sizes, parameter_count};
    let dqn_hidden = DqnConfig::default().hidden;
    let hidden = config.hidden.as_deref().unwrap_or(&dqn_hidden);
    let (n_in, n_out) = (lfrl_sim::OBS_DIM, lfrl_sim::N_ACTIONS);
    let ratio = parameter_count(&layer_sizes(n_in, hidden, n_out)) as f64
        / parameter_count(&layer_sizes(n_in, &dqn_hidden, n_out)) as f64;
    let n_train = config.samples - config.held_out();
    (n_train as f64 / 128.0 * ratio).round().max(1.0) as u64
}

/// How often a plain progress line is printed when stderr is not a terminal.
const PLAIN_INTERVAL: Duration = Duration::from_secs(30);

impl Progress {
    /// A bar over `total_steps` env steps and `fusions` fusions with `fusion`'s settings.
    pub fn new(total_steps: u64, fusions: u64, fusion: &FusionConfig, quiet: bool) -> Progress {
        let (epoch_work, max_epochs) = (fusion_epoch_work(fusion), fusion.max_epochs as u64);
        let counts =
            Arc::new(Counts { env_total: AtomicU64::new(total_steps), fusions_total: fusions, ..Counts::default() });
        let bar = ProgressBar::new(total_steps + fusions * max_epochs * epoch_work);
        let plain_mode = !quiet && !std::io::stderr().is_terminal();
        if quiet || plain_mode {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>10} [{bar:28.cyan/blue}] {percent:>3}% {elapsed:>4} ETA {eta:>4}  {msg}",
            )
            .expect("valid progress template")
            .progress_chars("=> "),
        );
        bar.enable_steady_tick(Duration::from_millis(500));
        let plain = plain_mode.then(|| {
            let done = Arc::new(AtomicBool::new(false));
            let (bar, stop, counts) = (bar.clone(), done.clone(), counts.clone());
            let handle = std::thread::spawn(move || {
                let mut last = Instant::now();
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(200));
                    if last.elapsed() >= PLAIN_INTERVAL {
                        last = Instant::now();
                        eprintln!("{}", plain_line(&bar, &counts));
                    }
                }
            });
            (done, handle)
        });
        Progress { bar, counts, epoch_work, max_epochs, plain }
    }

    /// A run stopped `unused` steps before its budget.
    fn drop_env_steps(&self, unused: u64) {
        self.counts.env_total.fetch_sub(unused, Ordering::Relaxed);
        self.bar.set_length(self.bar.length().unwrap_or(0).saturating_sub(unused));
    }

    /// A fusion ended after `epochs` epochs: its unused epochs leave the bar.
    fn fusion_done(&self, epochs: u64) {
        self.counts.fusions_done.fetch_add(1, Ordering::Relaxed);
        let unused = self.max_epochs.saturating_sub(epochs) * self.epoch_work;
        self.bar.set_length(self.bar.length().unwrap_or(0).saturating_sub(unused));
    }

    pub fn stage(&self, prefix: &str, message: String) {
        self.bar.set_prefix(prefix.to_string());
        if self.plain.is_some() {
            eprintln!("{prefix}: {message}");
        }
        self.bar.set_message(message);
    }

    /// A line above the bar (on stderr when there is no bar to draw; dropped with `--quiet`).
    pub fn println(&self, line: String) {
        if self.plain.is_some() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
        if let Some((done, _)) = &self.plain {
            done.store(true, Ordering::Relaxed);
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some((done, handle)) = self.plain.take() {
            done.store(true, Ordering::Relaxed);
            let _ = handle.join();
        }
    }
}

/// `table1 41% (1,230,000 of 3,000,000 env steps, 12 of 12 fusions), 3m 05s elapsed, ETA 4m 27s: ..`.
fn plain_line(bar: &ProgressBar, counts: &Counts) -> String {
    let (done, total) = (bar.position(), bar.length().unwrap_or(0).max(1));
    let time = |d: Duration| {
        let s = d.as_secs();
        if s >= 60 { format!("{}m {:02}s", s / 60, s % 60) } else { format!("{s}s") }
    };
    let fusions = match counts.fusions_total {
        0 => String::new(),
        n => format!(", {} of {n} fusions", counts.fusions_done.load(Ordering::Relaxed)),
    };
    format!(
        "{} {}% ({} of {} env steps{fusions}), {} elapsed, ETA {}: {}",
        bar.prefix(),
        (100 * done / total).min(100),
        HumanCount(counts.env_done.load(Ordering::Relaxed)),
        HumanCount(counts.env_total.load(Ordering::Relaxed)),
        time(bar.elapsed()),
        time(bar.eta()),
        bar.message()
    )
}

/// Counts a run's steps into the shared bar and keeps its curve.
struct StepCounter {
    bar: ProgressBar,
    counts: Arc<Counts>,
    counted: u64,
    /// `(global_step, episodic_return)` of every episode.
    curve: Vec<(u64, f32)>,
    /// `lfrl in env2 (seed 1, robot 0)`, for its warning.
    name: String,
    warned: bool,
}

impl StepCounter {
    fn advance(&mut self, global_step: u64) {
        if global_step > self.counted {
            let steps = global_step - self.counted;
            self.counts.env_done.fetch_add(steps, Ordering::Relaxed);
            self.bar.inc(steps);
            self.counted = global_step;
        }
    }
}

/// Counts a fusion's epochs into the shared bar.
struct EpochCounter {
    bar: ProgressBar,
    epoch_work: u64,
}

impl lfrl_fusion::FusionObserver for EpochCounter {
    fn on_epoch(&mut self, _epoch: usize, _train_mse: f64, _val_mse: f64) {
        self.bar.inc(self.epoch_work);
    }
}

impl TrainObserver for StepCounter {
    fn on_episode_end(&mut self, r: &EpisodeReport) {
        self.curve.push((r.global_step, r.episodic_return));
        self.advance(r.global_step);
    }
    fn on_metrics(&mut self, m: &MetricsReport) {
        crate::observer::warn_once(&mut self.warned, &self.bar, &self.name, m);
        self.advance(m.global_step);
    }
}

/// Train `runs` on `threads` cores; results in the order of `runs`.
pub fn run_batch(runs: Vec<Run>, threads: usize, progress: &Progress) -> Result<Vec<RunResult>> {
    let mut observers: Vec<StepCounter> = runs
        .iter()
        .map(|run| StepCounter {
            bar: progress.bar.clone(),
            counts: progress.counts.clone(),
            counted: 0,
            curve: Vec::new(),
            name: format!("{} in {} (seed {}, robot {})", run.approach, run.request.arena.name, run.seed, run.robot),
            warned: false,
        })
        .collect();
    let requests: Vec<TrainRequest> = runs.iter().map(|r| r.request.clone()).collect();
    let results = lfrl_rl::train_parallel(&requests, &mut observers, threads)?;
    let mut out = Vec::with_capacity(runs.len());
    for ((run, result), observer) in runs.into_iter().zip(results).zip(observers) {
        let outcome =
            result.with_context(|| format!("training {} in {} failed", run.approach, run.request.arena.name))?;
        let budget = run.request.dqn.total_timesteps;
        // A run that stopped early leaves steps the bar counted on.
        if outcome.env_steps < budget {
            progress.drop_env_steps(budget - outcome.env_steps);
        }
        out.push(RunResult {
            approach: run.approach,
            arena: run.request.arena.name.clone(),
            seed: run.seed,
            robot: run.robot,
            budget,
            outcome,
            curve: observer.curve,
        });
    }
    Ok(out)
}

/// A fusion job: private models (+ the current shared one) into the next generation.
pub struct FusionJob {
    pub seed: u64,
    pub privates: Vec<FusionInput>,
    pub shared: Option<FusionInput>,
    pub out: PathBuf,
}

/// Run fusion jobs side by side on `threads` cores, save every output model, and return the
/// outcomes in order. A job's fusion seed is its run's seed plus `config.seed` (0 by default, so
/// a `--fusion-config` seed shifts every fusion's samples). Fusion results do not depend on the
/// thread count.
pub fn fuse_batch(
    jobs: Vec<FusionJob>,
    config: &FusionConfig,
    threads: usize,
    progress: &Progress,
) -> Result<Vec<FusionOutcome>> {
    use rayon::prelude::*;
    // Jobs side by side, the cores shared out among them (the result does not depend on it).
    let side_by_side = threads.max(1).min(jobs.len().max(1));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(side_by_side).build()?;
    let threads_per_job = (threads / side_by_side).max(1);
    let results: Vec<Result<FusionOutcome>> = pool.install(|| {
        jobs.par_iter()
            .map(|job| {
                let outcome = lfrl_fusion::fuse_with_threads(
                    &job.privates,
                    job.shared.as_ref(),
                    &FusionConfig { seed: job.seed.wrapping_add(config.seed), ..config.clone() },
                    threads_per_job,
                    &mut EpochCounter { bar: progress.bar.clone(), epoch_work: progress.epoch_work },
                )
                .with_context(|| format!("fusing into {} failed", job.out.display()))?;
                progress.fusion_done(outcome.report.epochs as u64);
                outcome.model.save(&job.out)?;
                progress.println(format!(
                    "fused {} (generation {}): R2 {:.3}, action agreement {:.1}%, {:.1} s",
                    job.out.display(),
                    outcome.report.generation,
                    outcome.report.fit.r2,
                    100.0 * outcome.report.fit.action_agreement,
                    outcome.report.seconds
                ));
                Ok(outcome)
            })
            .collect()
    });
    results.into_iter().collect()
}

/// The experiments' settings shared by every run.
#[derive(Clone, Debug, Serialize)]
pub struct Settings {
    /// DQN of runs from scratch (the defaults with the budget applied).
    pub dqn: DqnConfig,
    /// DQN of parameter-transfer runs: the same with [`EpsilonSchedule::parameter_transfer`].
    pub dqn_transfer: DqnConfig,
    pub sim: SimConfig,
    pub fusion: FusionConfig,
    pub threads: usize,
}

impl Settings {
    pub fn new(steps: u64, fusion: FusionConfig, threads: Option<usize>) -> Settings {
        let dqn = DqnConfig { total_timesteps: steps, ..DqnConfig::default() };
        let dqn_transfer = DqnConfig { epsilon: EpsilonSchedule::parameter_transfer(), ..dqn.clone() };
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        Settings { dqn, dqn_transfer, sim: SimConfig::default(), fusion, threads: threads.unwrap_or(cores).max(1) }
    }

    /// A run from scratch.
    pub fn scratch(&self, arena: &ArenaSpec, seed: u64) -> TrainRequest {
        TrainRequest::new(arena.clone(), self.sim.clone(), self.dqn.clone(), seed)
    }

    /// A parameter-transfer run from `model` (with the extractor it was trained on, if any).
    pub fn transfer_params(&self, arena: &ArenaSpec, seed: u64, model: &ModelFile, name: &str) -> TrainRequest {
        TrainRequest {
            dqn: DqnConfig { hidden: model.params.hidden().to_vec(), ..self.dqn_transfer.clone() },
            start: Start::Params { model: Box::new(model.clone()), name: name.to_string() },
            ..self.scratch(arena, seed)
        }
    }

    /// A feature-extractor run on top of `model` (a plain network).
    pub fn transfer_features(&self, arena: &ArenaSpec, seed: u64, model: &ModelFile, name: &str) -> TrainRequest {
        TrainRequest {
            start: Start::Features { extractor: model.params.clone(), name: name.to_string() },
            ..self.scratch(arena, seed)
        }
    }
}

/// What the lifelong loop of one seed produced.
pub struct Chain {
    pub seed: u64,
    /// `shared[k]`: the (k+1)G model and where it was saved.
    pub shared: Vec<(ModelFile, PathBuf)>,
    pub fusions: Vec<FusionOutcome>,
}

/// Everything `lfrl lifelong` computes.
pub struct Lifelong {
    /// Generic (from scratch) runs, per env and seed.
    pub generic: Vec<RunResult>,
    /// LFRL runs: env1 from scratch (robot 0 is the generic run itself), env k from (k-1)G.
    pub lfrl: Vec<RunResult>,
    pub chains: Vec<Chain>,
}

/// The paper's Fig. 6 for every seed: generic runs from scratch in each env; the LFRL robot(s)
/// train env1 from scratch, fused into 1G; env k from (k-1)G, fused with it into kG.
///
/// Round k trains generic env k and LFRL env k of every seed and robot in one batch (so both
/// cores stay busy), then fuses every seed's kG side by side. Models go to `models_dir`.
pub fn lifelong(
    envs: &[ArenaSpec],
    seeds: &[u64],
    robots: usize,
    settings: &Settings,
    models_dir: &Path,
    progress: &Progress,
) -> Result<Lifelong> {
    if envs.is_empty() {
        bail!("--envs needs at least one arena");
    }
    std::fs::create_dir_all(models_dir).with_context(|| format!("cannot create folder {}", models_dir.display()))?;
    let mut generic = Vec::new();
    let mut lfrl = Vec::new();
    let mut chains: Vec<Chain> =
        seeds.iter().map(|&seed| Chain { seed, shared: Vec::new(), fusions: Vec::new() }).collect();
    for (k, arena) in envs.iter().enumerate() {
        let generation = k; // the shared model the robots start from: kG (0 = none)
        let mut runs = Vec::new();
        for &seed in seeds {
            runs.push(Run { approach: "generic".into(), seed, robot: 0, request: settings.scratch(arena, seed) });
        }
        for (chain, &seed) in chains.iter().zip(seeds) {
            for robot in 0..robots {
                let run_seed = seed + ROBOT_SEED_STRIDE * robot as u64;
                if generation == 0 && robot == 0 {
                    continue; // the generic run is this run
                }
                let request = match chain.shared.last() {
                    None => settings.scratch(arena, run_seed),
                    Some((model, path)) => settings.transfer_params(arena, run_seed, model, &file_name(path)),
                };
                runs.push(Run { approach: "lfrl".into(), seed, robot, request });
            }
        }
        progress.stage(
            &arena.name,
            format!(
                "training {} ({} generic, {} lfrl)",
                super::count(runs.len(), "run"),
                seeds.len(),
                runs.len() - seeds.len()
            ),
        );
        let mut results = run_batch(runs, settings.threads, progress)?.into_iter();
        let generic_here: Vec<RunResult> = results.by_ref().take(seeds.len()).collect();
        let mut lfrl_here: Vec<RunResult> = results.collect();
        if generation == 0 {
            for g in &generic_here {
                lfrl_here.push(RunResult {
                    approach: "lfrl".into(),
                    arena: g.arena.clone(),
                    seed: g.seed,
                    robot: 0,
                    budget: g.budget,
                    outcome: g.outcome.clone(),
                    curve: g.curve.clone(),
                });
            }
            lfrl_here.sort_by_key(|r| (r.seed, r.robot));
        }

        // Save every private model, then fuse each seed's into the next generation.
        let mut jobs = Vec::new();
        for g in &generic_here {
            g.outcome.model.save(&models_dir.join(format!("generic-{}-s{}.st", g.arena, g.seed)))?;
        }
        for chain in &chains {
            let mut privates = Vec::new();
            for r in lfrl_here.iter().filter(|r| r.seed == chain.seed) {
                let path = models_dir.join(format!("private-{}-s{}-r{}.st", r.arena, r.seed, r.robot));
                r.outcome.model.save(&path)?;
                privates.push(FusionInput { name: file_name(&path), model: r.outcome.model.clone() });
            }
            let shared = chain.shared.last().map(|(m, p)| FusionInput { name: file_name(p), model: m.clone() });
            let out = models_dir.join(format!("shared-{}G-s{}.st", generation + 1, chain.seed));
            jobs.push(FusionJob { seed: chain.seed, privates, shared, out });
        }
        progress.stage(&format!("{}G", generation + 1), format!("fusing {}", super::count(jobs.len(), "shared model")));
        let outs: Vec<PathBuf> = jobs.iter().map(|j| j.out.clone()).collect();
        let fused = fuse_batch(jobs, &settings.fusion, settings.threads, progress)?;
        for ((chain, outcome), out) in chains.iter_mut().zip(fused).zip(outs) {
            chain.shared.push((outcome.model.clone(), out));
            chain.fusions.push(outcome);
        }
        generic.extend(generic_here);
        lfrl.extend(lfrl_here);
    }
    Ok(Lifelong { generic, lfrl, chains })
}

pub fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// Columns of `curves.csv` (and `curves-*.csv`).
const CURVES_HEADER: [&str; 7] = ["approach", "arena", "seed", "robot", "episode", "global_step", "episodic_return"];

/// A row of `curves.csv`: one episode of one run.
#[derive(Serialize)]
struct CurveRow<'a> {
    approach: &'a str,
    arena: &'a str,
    seed: u64,
    robot: usize,
    episode: usize,
    global_step: u64,
    episodic_return: Decimals<2>,
}

/// Write every run's episodes as `curves.csv`, with the columns of [`CURVES_HEADER`].
pub fn write_curves(path: &Path, runs: &[&RunResult]) -> Result<()> {
    let mut w = writer_with_header(Vec::new(), &CURVES_HEADER)?;
    for r in runs {
        for (episode, &(global_step, episodic_return)) in r.curve.iter().enumerate() {
            w.serialize(CurveRow {
                approach: &r.approach,
                arena: &r.arena,
                seed: r.seed,
                robot: r.robot,
                episode,
                global_step,
                episodic_return: Decimals(f64::from(episodic_return)),
            })?;
        }
    }
    super::write_atomic(path, &w.into_inner()?)
}

/// ` ± {spread}` after a mean over `n` values; nothing for one value, whose spread is unknown.
pub fn plus_minus(n: usize, spread: impl std::fmt::Display) -> String {
    if n < 2 { String::new() } else { format!(" ± {spread}") }
}

/// `12,345 ± 1,234 (2/3 met)`-style cell for steps to requirement over seeds.
pub fn steps_cell(runs: &[&RunResult]) -> String {
    let met: Vec<f64> = runs.iter().filter_map(|r| r.steps_to_requirement()).map(|s| s as f64).collect();
    let budget = runs.first().map_or(0, |r| r.budget);
    match mean_std(&met) {
        None => format!("not met (> {})", HumanCount(budget)),
        Some((m, s)) => {
            let cell = format!("{}{}", rounded(m), plus_minus(met.len(), rounded(s)));
            if met.len() == runs.len() { cell } else { format!("{cell} ({}/{} met)", met.len(), runs.len()) }
        }
    }
}

/// `1234 ± 56` over seeds of a per-run value.
pub fn value_cell(runs: &[&RunResult], value: impl Fn(&RunResult) -> Option<f64>) -> String {
    let values: Vec<f64> = runs.iter().filter_map(|r| value(r)).collect();
    match mean_std(&values) {
        Some((m, s)) => format!("{m:.0}{}", plus_minus(values.len(), format!("{s:.0}"))),
        None => "-".into(),
    }
}

/// A mean or spread of step counts, rounded, with its digits grouped: `12345.6` -> `12,346`.
/// Step counts are never negative.
pub fn rounded(x: f64) -> HumanCount {
    HumanCount(x.round() as u64)
}

/// The experiment's output folder: `--out`, or `runs/<time>-<name>`; refuses a file, and a
/// folder that is not empty unless `force` (`--force`).
pub fn out_dir(out: Option<&Path>, name: &str, force: bool) -> Result<PathBuf> {
    let dir = match out {
        Some(d) => d.to_path_buf(),
        None => {
            let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
            super::fresh_run_dir(&format!("{secs}-{name}"))
        }
    };
    if dir.is_file() {
        bail!("--out {} is a file, not a folder", dir.display());
    }
    super::check_fresh_folder("--out", &dir, force)?;
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create folder {}", dir.display()))?;
    super::check_writable("--out", &dir.join("probe"))?;
    Ok(dir)
}

/// The most `--seeds` an experiment takes: every run's model and curve stay in memory until
/// the tables are written.
pub const MAX_SEEDS: usize = 1000;
/// The most `--robots` of `lfrl lifelong`: each generation fuses this many private models.
pub const MAX_ROBOTS: usize = 64;

/// Seeds `first, first + 1, ..` (`count` of them), for an experiment of `runs_per_seed`
/// training runs per seed whose runs and fusions add up to `span` to a seed. Refuses 0, more than
/// [`MAX_SEEDS`], and a `first` whose seeds would pass `u64::MAX` (they wrapped to 0).
pub fn seeds(first: u64, count: usize, runs_per_seed: usize, span: u64) -> Result<Vec<u64>> {
    if count == 0 {
        bail!("--seeds must be at least 1");
    }
    if count > MAX_SEEDS {
        let runs = (count as u64).saturating_mul(runs_per_seed as u64);
        bail!(
            "--seeds {count} is more than the most, {MAX_SEEDS}: it would make {} training runs ({runs_per_seed} per \
             seed), each kept in memory with its model and curve",
            HumanCount(runs)
        );
    }
    let reach = (count as u64 - 1).saturating_add(span);
    if first.checked_add(reach).is_none() {
        let offsets =
            if span > 0 { format!(" (plus up to {span} for robots and the fusion seed)") } else { String::new() };
        bail!(
            "--seed {first} is too large: {} from it{offsets} pass {}; the largest first seed is {}",
            super::count(count, "seed"),
            u64::MAX,
            u64::MAX.saturating_sub(reach)
        );
    }
    Ok((0..count as u64).map(|i| first + i).collect())
}

/// Refuse `--robots` outside 1..=[`MAX_ROBOTS`], and fusions of `robots` private models and
/// the shared one whose samples would not fit [`lfrl_fusion::MAX_FUSION_BYTES`].
pub fn check_robots(robots: usize, fusion: &FusionConfig) -> Result<()> {
    if robots == 0 {
        bail!("--robots must be at least 1");
    }
    if robots > MAX_ROBOTS {
        bail!(
            "--robots {robots} is more than the most, {MAX_ROBOTS}: every generation would train {robots} runs per \
             seed and fuse {} models",
            robots + 1
        );
    }
    let mut flags = super::Flags::default();
    flags.set(true, "samples", "--samples");
    fusion.check_memory(robots + 1, lfrl_sim::OBS_DIM, lfrl_sim::N_ACTIONS).map_err(|e| flags.fusion(e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_curves_header_names_the_row_s_fields() {
        let row = CurveRow {
            approach: "scratch",
            arena: "env1",
            seed: 1,
            robot: 0,
            episode: 0,
            global_step: 7,
            episodic_return: Decimals(-1.5),
        };
        assert_eq!(crate::csv_rows::header_of(&row), CURVES_HEADER.join(","));
    }

    /// Regression: `--seeds 18446744073709551615` panicked, `--seeds 10000000` was accepted and
    /// exhausted memory, and `--seed 18446744073709551615 --seeds 2` wrapped to seed 0.
    #[test]
    fn seed_counts_and_ranges_are_bounded() {
        assert_eq!(seeds(5, 3, 7, 0).unwrap(), [5, 6, 7]);
        let err = seeds(1, usize::MAX, 7, 0).unwrap_err().to_string();
        assert!(err.starts_with("--seeds 18446744073709551615 is more than the most, 1000"), "{err}");
        let err = seeds(1, 10_000_000, 7, 0).unwrap_err().to_string();
        assert!(err.contains("it would make 70,000,000 training runs (7 per seed)"), "{err}");
        assert_eq!(seeds(u64::MAX - 1001, 2, 7, 1000).unwrap(), [u64::MAX - 1001, u64::MAX - 1000]);
        let err = seeds(u64::MAX, 2, 7, 0).unwrap_err().to_string();
        assert_eq!(
            err,
            "--seed 18446744073709551615 is too large: 2 seeds from it pass 18446744073709551615; the largest first \
             seed is 18446744073709551614"
        );
        let err = seeds(u64::MAX - 1001, 2, 7, 1001).unwrap_err().to_string();
        assert!(err.contains("(plus up to 1001 for robots and the fusion seed)"), "{err}");
    }

    /// Regression: `--robots 100000` was accepted and exhausted memory.
    #[test]
    fn robot_counts_are_bounded_with_the_fusion_memory() {
        let fusion = FusionConfig::default();
        check_robots(MAX_ROBOTS, &fusion).unwrap();
        let err = check_robots(100_000, &fusion).unwrap_err().to_string();
        assert!(err.starts_with("--robots 100000 is more than the most, 64"), "{err}");
        let big = FusionConfig { samples: 10_000_000, ..FusionConfig::default() };
        let err = check_robots(13, &big).unwrap_err().to_string();
        assert!(err.starts_with("--samples 10000000 with 14 models would take 8.8 GB"), "{err}");
    }

    #[test]
    fn fusion_epochs_count_on_the_bar_and_unused_ones_leave_it() {
        let fusion = FusionConfig::default();
        // 45,000 training samples at 1/128 step each, for the default 64-64 student.
        assert_eq!(fusion_epoch_work(&fusion), 352);
        let wide = FusionConfig { hidden: Some(vec![128, 128]), ..FusionConfig::default() };
        assert!(fusion_epoch_work(&wide) > 3 * 352, "a wider student counts for more");

        let progress = Progress::new(1000, 2, &fusion, true);
        assert_eq!(progress.bar.length(), Some(1000 + 2 * 500 * 352));
        let mut epochs = EpochCounter { bar: progress.bar.clone(), epoch_work: progress.epoch_work };
        for epoch in 1..=300 {
            lfrl_fusion::FusionObserver::on_epoch(&mut epochs, epoch, 0.0, 0.0);
        }
        progress.fusion_done(300);
        assert_eq!(progress.bar.position(), 300 * 352);
        assert_eq!(progress.bar.length(), Some(1000 + 500 * 352 + 300 * 352), "200 unused epochs leave the bar");
        progress.drop_env_steps(400);
        assert_eq!(progress.bar.length(), Some(600 + 800 * 352));
        let line = plain_line(&progress.bar, &progress.counts);
        assert!(line.contains("(0 of 600 env steps, 1 of 2 fusions)"), "{line}");
        let no_fusions = Progress::new(1000, 0, &fusion, true);
        let line = plain_line(&no_fusions.bar, &no_fusions.counts);
        assert!(line.contains("(0 of 1,000 env steps)"), "{line}");
    }
}
