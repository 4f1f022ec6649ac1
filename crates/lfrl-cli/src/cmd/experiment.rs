//! What `lfrl lifelong` and `lfrl reproduce` share: their flags, one progress bar over every
//! run and fusion (the observer of `lfrl_cloud::lifelong`), tables and output folders. The runs,
//! the lifelong loop and its store live in `lfrl_cloud::lifelong`.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use indicatif::{HumanCount, ProgressBar, ProgressDrawTarget, ProgressStyle};
use lfrl_cloud::Published;
pub use lfrl_cloud::lifelong::{Lifelong, ROBOT_SEED_STRIDE, Run, RunResult, Settings, mean, mean_std};
use lfrl_fusion::FusionConfig;
use lfrl_rl::{DqnConfig, EpisodeReport, MetricsReport, TrainObserver};
use lfrl_sim::ArenaSpec;
use serde::Serialize;

use crate::csv_rows::{Decimals, writer_with_header};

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
        crate::observer::short_duration(bar.elapsed()),
        crate::observer::short_duration(bar.eta()),
        bar.message()
    )
}

/// Counts a run's steps into the shared bar.
struct StepCounter {
    bar: ProgressBar,
    counts: Arc<Counts>,
    counted: u64,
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

impl TrainObserver for StepCounter {
    fn on_episode_end(&mut self, r: &EpisodeReport) {
        self.advance(r.global_step);
    }
    fn on_metrics(&mut self, m: &MetricsReport) {
        crate::observer::warn_once(&mut self.warned, &self.bar, &self.name, m);
        self.advance(m.global_step);
    }
}

impl lfrl_cloud::lifelong::Observer for Progress {
    fn run_observer(&self, run: &Run) -> Box<dyn TrainObserver + Send + '_> {
        Box::new(StepCounter {
            bar: self.bar.clone(),
            counts: self.counts.clone(),
            counted: 0,
            name: run.name(),
            warned: false,
        })
    }

    fn on_run_end(&self, result: &RunResult) {
        // A run that stopped early leaves steps the bar counted on.
        if result.outcome.env_steps < result.budget {
            self.drop_env_steps(result.budget - result.outcome.env_steps);
        }
        if !result.stopped {
            self.println(format!("finished {}", run_line(result)));
        }
    }

    fn stop_requested(&self) -> bool {
        crate::interrupt::requested()
    }

    fn on_round(&self, arena: &ArenaSpec, generic: usize, lfrl: usize) {
        self.stage(
            &arena.name,
            format!("training {} ({generic} generic, {lfrl} lfrl)", super::count(generic + lfrl, "run")),
        );
    }

    fn on_evolve(&self, generation: u32, stores: usize) {
        self.stage(&format!("{generation}G"), format!("fusing {}", super::count(stores, "shared model")));
    }

    fn on_fusion_epoch(&self, _seed: u64, _epoch: usize, _train_mse: f64, _val_mse: f64) {
        self.bar.inc(self.epoch_work);
    }

    fn on_published(&self, _seed: u64, published: &Published, saved: &Path) {
        let report = &published.report;
        self.fusion_done(report.epochs as u64);
        self.println(format!(
            "fused {} (generation {}): R2 {:.3}, action agreement {:.1}%, {:.1} s",
            saved.display(),
            report.generation,
            report.fit.r2,
            100.0 * report.fit.action_agreement,
            report.seconds
        ));
    }
}

/// `generic in env1 (seed 1, robot 0): 1,200 steps, requirement met at step 900, mean return 812`.
pub fn run_line(r: &RunResult) -> String {
    let requirement = match r.steps_to_requirement() {
        Some(step) => format!("requirement met at step {}", HumanCount(step)),
        None => "requirement not met".to_string(),
    };
    let mean = r.mean_return().map_or(String::new(), |m| format!(", mean return {m:.0}"));
    format!("{}: {} steps, {requirement}{mean}", r.name(), HumanCount(r.outcome.env_steps))
}

/// Train `runs` on `threads` cores under the bar; results in the order of `runs`.
pub fn run_batch(runs: Vec<Run>, threads: usize, progress: &Progress) -> Result<Vec<RunResult>> {
    Ok(lfrl_cloud::lifelong::run_batch(runs, threads, progress)?)
}

/// `--store`: where the lifelong loop keeps its models, a store per seed.
#[derive(clap::Args)]
pub struct StoreOption {
    /// Model store the lifelong loop runs through: a folder, file:///path or s3://bucket/prefix,
    /// with a store per seed in it (`<store>/seed-<n>`), each empty or absent; kept after the
    /// run (`lfrl cloud status --store <store>/seed-1`) [default: <out>/store].
    #[arg(long, value_name = "URL")]
    pub store: Option<String>,
}

impl StoreOption {
    /// Refuse a `--store` whose seed stores cannot be opened or are not empty, before the
    /// experiment's folder is made (the default, in a new folder, is empty).
    pub fn check(&self, seeds: &[u64]) -> Result<()> {
        if let Some(url) = &self.store {
            for &seed in seeds {
                lfrl_cloud::lifelong::check_store(&lfrl_cloud::lifelong::seed_store_url(url, seed))
                    .with_context(|| format!("--store {url}"))?;
            }
        }
        Ok(())
    }

    /// The stores' base address: `--store`, or `<dir>/store`. With `--force`, the default's seed
    /// stores of a previous run in `dir` are removed first (an explicit `--store` never is).
    pub fn base(&self, dir: &Path, seeds: &[u64], force: bool) -> Result<String> {
        if let Some(url) = &self.store {
            return Ok(url.clone());
        }
        let base = dir.join("store");
        if force {
            for &seed in seeds {
                let folder = PathBuf::from(lfrl_cloud::lifelong::seed_store_url(&base.display().to_string(), seed));
                if folder.join(lfrl_cloud::MARKER_KEY).is_file() {
                    std::fs::remove_dir_all(&folder)
                        .with_context(|| format!("cannot remove the previous run's store {}", folder.display()))?;
                }
            }
        }
        Ok(base.display().to_string())
    }
}

/// The lifelong loop of `plan` under the bar (stopped early by a signal: see
/// [`lfrl_cloud::lifelong::Observer::stop_requested`]).
pub fn lifelong(plan: &lfrl_cloud::lifelong::Plan, progress: &Progress) -> Result<Lifelong> {
    Ok(lfrl_cloud::lifelong::run(plan, progress)?)
}

/// What a signal left out of an experiment's output, for the labels of its tables and pictures.
#[derive(Clone, Debug, PartialEq)]
pub struct Partial {
    /// `stopped by a signal after 2 of 4 rounds`: a picture's title says it.
    pub what: String,
    /// `env3's training was cut short and its runs dropped`, ..: the Markdown and the message
    /// say them too.
    pub details: Vec<String>,
}

impl Partial {
    pub fn new(what: String) -> Partial {
        Partial { what, details: Vec::new() }
    }

    /// The line at the top of a Markdown report: `**Partial: stopped .. rounds**: env3's .. .`
    pub fn markdown(&self) -> String {
        let details = if self.details.is_empty() { String::new() } else { format!(": {}", self.details.join("; ")) };
        format!("**Partial: {}**{details}.\n\n", self.what)
    }

    /// `stopped .. rounds: env3's ..; env4 not run`, for the message.
    pub fn line(&self) -> String {
        if self.details.is_empty() { self.what.clone() } else { format!("{}: {}", self.what, self.details.join("; ")) }
    }

    /// A picture's title with the label: `Fig. 6 .. (partial: stopped .. rounds)`.
    pub fn title(&self, title: &str) -> String {
        format!("{title} (partial: {})", self.what)
    }
}

/// What a signal left out of the lifelong loop over `envs` that gave `result`; `None` for a
/// whole loop (one stopped after its last fusion ended is whole).
pub fn loop_partial(result: &Lifelong, envs: &[ArenaSpec]) -> Option<Partial> {
    if !result.is_partial(envs.len()) {
        return None;
    }
    let stopped = result.stopped.clone().unwrap_or(lfrl_cloud::lifelong::Stopped { rounds: envs.len(), dropped: None });
    let mut partial = Partial::new(format!("stopped by a signal after {} of {} rounds", stopped.rounds, envs.len()));
    // Fusions cut short, by generation: `2G's distillation was stopped after epoch 3 (seed 1), ..`.
    let mut cut: Vec<(u32, u64, usize)> = Vec::new();
    for chain in &result.chains {
        for g in &chain.generations {
            if let Some(epoch) = g.stopped_at_epoch {
                cut.push((g.published.generation, chain.seed, epoch));
            }
        }
    }
    cut.sort();
    let mut generations: Vec<u32> = cut.iter().map(|c| c.0).collect();
    generations.dedup();
    for generation in generations {
        let epochs: Vec<String> = cut
            .iter()
            .filter(|c| c.0 == generation)
            .map(|&(_, seed, epoch)| format!("{epoch} (seed {seed})"))
            .collect();
        partial.details.push(format!(
            "{generation}G's distillation was stopped after epoch {}: it is the best student so far",
            epochs.join(", ")
        ));
    }
    let mut next = stopped.rounds;
    if let Some(arena) = &stopped.dropped {
        partial.details.push(format!("{arena}'s training was cut short and its runs dropped"));
        next += 1;
    }
    if let Some(rest) = envs.get(next..).filter(|rest| !rest.is_empty()) {
        let names: Vec<&str> = rest.iter().map(|a| a.name.as_str()).collect();
        partial.details.push(format!("{} not run", names.join(", ")));
    }
    Some(partial)
}

/// `<store>/seed-<n>`: the stores of every seed under `store`, in a message.
pub fn seed_stores(store: &str) -> String {
    if store.starts_with("memory:") {
        return store.to_string();
    }
    format!("{}/seed-<n>", store.trim_end_matches('/'))
}

/// `2 of 4 rounds of the lifelong loop (env1, env2): generations 1G-2G of 3 seeds in
/// <store>/seed-<n> and <dir>/models`: what a stopped loop kept, for the message.
pub fn loop_kept(result: &Lifelong, envs: &[ArenaSpec], store: &str, models: &Path) -> String {
    let rounds = result.chains.iter().map(|c| c.generations.len()).max().unwrap_or(0);
    let seeds = super::count(result.chains.len(), "seed");
    if rounds == 0 {
        return format!("no round of the lifelong loop (of {})", envs.len());
    }
    let names: Vec<&str> = envs[..rounds.min(envs.len())].iter().map(|a| a.name.as_str()).collect();
    let generations = if rounds == 1 { "generation 1G".to_string() } else { format!("generations 1G-{rounds}G") };
    format!(
        "{rounds} of {} rounds of the lifelong loop ({}): {generations} of {seeds} in {} and {}",
        envs.len(),
        names.join(", "),
        seed_stores(store),
        models.display()
    )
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

/// What a table's cell of no runs says: only a run stopped by a signal leaves one.
pub const NOT_RUN: &str = "not run";

/// `12,345 ± 1,234 (2/3 met)`-style cell for steps to requirement over seeds; [`NOT_RUN`] for no
/// runs.
pub fn steps_cell(runs: &[&RunResult]) -> String {
    if runs.is_empty() {
        return NOT_RUN.to_string();
    }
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

/// `1234 ± 56` over seeds of a per-run value; [`NOT_RUN`] for no runs.
pub fn value_cell(runs: &[&RunResult], value: impl Fn(&RunResult) -> Option<f64>) -> String {
    if runs.is_empty() {
        return NOT_RUN.to_string();
    }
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
    fn a_partial_label_says_what_is_missing_in_each_place() {
        let mut partial = Partial::new("stopped by a signal after 1 of 3 rounds".into());
        assert_eq!(partial.markdown(), "**Partial: stopped by a signal after 1 of 3 rounds**.\n\n");
        assert_eq!(partial.line(), "stopped by a signal after 1 of 3 rounds");
        partial.details = vec!["env2's training was cut short and its runs dropped".into(), "env3 not run".into()];
        assert_eq!(
            partial.markdown(),
            "**Partial: stopped by a signal after 1 of 3 rounds**: env2's training was cut short and its runs \
             dropped; env3 not run.\n\n"
        );
        assert_eq!(
            partial.line(),
            "stopped by a signal after 1 of 3 rounds: env2's training was cut short and its runs dropped; env3 not run"
        );
        assert_eq!(partial.title("Fig. 6"), "Fig. 6 (partial: stopped by a signal after 1 of 3 rounds)");
        assert_eq!(seed_stores("runs/x/store/"), "runs/x/store/seed-<n>");
        assert_eq!(seed_stores("memory://"), "memory://");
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
        for epoch in 1..=300 {
            lfrl_cloud::lifelong::Observer::on_fusion_epoch(&progress, 1, epoch, 0.0, 0.0);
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
