//! `lfrl train`

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use indicatif::{MultiProgress, ProgressBar};
use lfrl_rl::network::MlpParams;
use lfrl_rl::{DqnConfig, EvalConfig, TrainObserver, TrainRequest, evaluate, train_parallel};
use lfrl_sim::SimConfig;
use serde::{Deserialize, Serialize};

use crate::observer::{CliObserver, bar_style};

#[derive(clap::Args)]
pub struct Args {
    /// Arenas to train in, comma-separated built-in names (see `lfrl arenas`) or TOML files.
    /// Several arenas train several private models at once.
    #[arg(long, value_name = "ARENA[,ARENA..]", value_delimiter = ',', required = true)]
    pub env: Vec<String>,
    /// Environment steps per model [default: the config's total_timesteps, 250000].
    #[arg(long, value_name = "N")]
    pub steps: Option<u64>,
    /// Seed of everything random; the k-th repeat of the same arena uses seed + k.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output model file (one arena), or folder (several arenas, or a path ending in `/`) for
    /// `<arena>.st` files; default: inside the run folder.
    #[arg(long, value_name = "PATH")]
    pub out: Option<PathBuf>,
    /// Start from this model's parameters (parameter transfer): hidden sizes come from the file.
    /// Exploration still starts at --start-e (1.0 by default); `lfrl transfer --mode params`
    /// starts it at 0.1, as the paper reduces random actions after transfer.
    #[arg(long, value_name = "FILE.st")]
    pub init: Option<PathBuf>,
    /// Freeze this model as a feature extractor: its Q-values are appended to the inputs
    /// (28 + 5), as the paper's Fig. 5 (feature-extractor transfer). The trained file embeds it.
    #[arg(long, value_name = "FILE.st")]
    pub features: Option<PathBuf>,
    /// Hidden layer sizes (default 64,64, or the --init model's).
    #[arg(long, value_name = "H1,H2,..", value_parser = super::parse_hidden)]
    pub hidden: Option<super::LayerSizes>,
    /// TOML file with [dqn] and [sim] tables (as written to the run folder's config.toml).
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Folder for config.toml, episode CSVs and summary.json (default: runs/<time>-<arenas>-s<seed>).
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// Training threads (default: one per model, at most the number of cores).
    #[arg(long, value_name = "N", value_parser = super::parse_threads)]
    pub threads: Option<usize>,
    /// Gaussian laser noise standard deviation in metres (Gazebo uses 0.01).
    #[arg(long, value_name = "SIGMA", value_parser = super::parse_non_negative)]
    pub laser_noise: Option<f32>,
    /// Episode step limit (default: the arena's, 500 as ROBOTIS).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub step_limit: Option<u32>,
    /// Exploration rate at step 0 (default 1.0; parameter transfer usually wants less).
    #[arg(long, value_name = "EPS")]
    pub start_e: Option<f32>,
    /// Fraction of the budget over which exploration decays to its final rate (default 0.3).
    #[arg(long, value_name = "F")]
    pub exploration_fraction: Option<f32>,
    /// Stop each run as soon as its arena's score requirement is met.
    #[arg(long)]
    pub stop_at_requirement: bool,
    /// Evaluation episodes after training (0 skips evaluation).
    #[arg(long, default_value_t = 100, value_name = "N")]
    pub eval_episodes: usize,
    /// No progress bars.
    #[arg(long, short)]
    pub quiet: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// What a run starts from: initial parameters and/or a frozen feature extractor, with the
/// names recorded in the output's metadata.
#[derive(Default)]
pub struct Transfer {
    pub init: Option<MlpParams>,
    pub init_name: Option<String>,
    pub features: Option<MlpParams>,
    pub features_name: Option<String>,
}

impl Transfer {
    /// Load `--init` and `--features`. An `--init` model that carries its own extractor keeps
    /// it (continued training of a feature-extractor model) unless `--features` replaces it.
    pub fn resolve(init: Option<&Path>, features: Option<&Path>, sim: &SimConfig) -> Result<Transfer> {
        let mut transfer = Transfer::default();
        if let Some(path) = features {
            let model = super::load_model(path, sim)?;
            if model.extractor.is_some() {
                bail!(
                    "--features {}: this model has a feature extractor of its own; use a plain network such as a fused shared model",
                    path.display()
                );
            }
            transfer.features = Some(model.params);
            transfer.features_name = Some(path.display().to_string());
        }
        if let Some(path) = init {
            let model = super::load_model(path, sim)?;
            if transfer.features.is_none() {
                transfer.features = model.extractor.clone();
                transfer.features_name = model.meta.extra.get("features").cloned();
            }
            let n_inputs = lfrl_sim::OBS_DIM + transfer.features.as_ref().map_or(0, MlpParams::n_outputs);
            if model.params.n_inputs() != n_inputs {
                let what = if model.extractor.is_some() { "has a feature extractor" } else { "is a plain network" };
                let (want, hint) = if transfer.features.is_some() {
                    (
                        "with --features",
                        "; with --features, --init takes a model trained with --features (leave --init out to start a new network on the extractor)",
                    )
                } else {
                    ("without --features", "")
                };
                bail!(
                    "--init {}: the model {what} ({} inputs), but training {want} needs {n_inputs} inputs{hint}",
                    path.display(),
                    model.params.n_inputs()
                );
            }
            transfer.init = Some(model.params);
            transfer.init_name = Some(path.display().to_string());
        }
        Ok(transfer)
    }
}

/// The resolved configuration of a run, written to `config.toml` before step 0.
#[derive(Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// DQN hyperparameters.
    pub dqn: DqnConfig,
    /// Simulator settings.
    pub sim: SimConfig,
}

#[derive(Serialize)]
struct RunSummary {
    arena: String,
    seed: u64,
    model: String,
    /// The `--init` model (parameter transfer), if any.
    init: Option<String>,
    /// The `--features` model (frozen feature extractor), if any.
    features: Option<String>,
    env_steps: u64,
    episodes: u64,
    wall_s: f64,
    steps_per_s: f64,
    requirement: Option<f32>,
    steps_to_requirement: Option<u64>,
    wall_s_to_requirement: Option<f64>,
    /// Mean return of the last (up to) 20 episodes; `None` when no episode finished.
    last20_return: Option<f64>,
    eval: Option<lfrl_rl::EvalReport>,
}

pub fn run(args: Args) -> Result<()> {
    let mut config = match &args.config {
        Some(path) => super::read_toml::<RunConfig>("config", path)?,
        None => RunConfig::default(),
    };
    if let Some(steps) = args.steps {
        config.dqn.total_timesteps = steps;
    }
    if let Some(sigma) = args.laser_noise {
        config.sim.laser_noise_std = sigma;
    }
    if args.step_limit.is_some() {
        config.sim.step_limit = args.step_limit;
    }
    if args.stop_at_requirement {
        config.dqn.stop_at_requirement = true;
    }
    apply_exploration(&mut config.dqn, args.start_e, args.exploration_fraction)?;

    let transfer = Transfer::resolve(args.init.as_deref(), args.features.as_deref(), &config.sim)?;
    if let Some(hidden) = &args.hidden {
        config.dqn.hidden = hidden.clone();
    } else if let Some(init) = &transfer.init {
        config.dqn.hidden = init.hidden().to_vec();
    }
    if let Some(init) = &transfer.init
        && init.hidden() != config.dqn.hidden.as_slice()
    {
        bail!(
            "--init model has hidden layers {:?}, training asks for {:?} (leave out --hidden to use the model's)",
            init.hidden(),
            config.dqn.hidden
        );
    }
    config.dqn.validate()?;
    config.sim.validate()?;

    let arenas = args.env.iter().map(|name| super::load_arena(name)).collect::<Result<Vec<_>>>()?;
    let mut requests = Vec::new();
    let mut names = Vec::new();
    let mut seen = std::collections::BTreeMap::<String, usize>::new();
    for arena in &arenas {
        let count = seen.entry(arena.name.clone()).or_default();
        let repeat = *count;
        *count += 1;
        names.push(if repeat == 0 { arena.name.clone() } else { format!("{}-{}", arena.name, repeat) });
        requests.push(TrainRequest {
            arena: arena.clone(),
            sim: config.sim.clone(),
            dqn: config.dqn.clone(),
            seed: args.seed.wrapping_add(repeat as u64),
            init: transfer.init.clone(),
            init_name: transfer.init_name.clone(),
            features: transfer.features.clone(),
            features_name: transfer.features_name.clone(),
        });
    }

    // Every input is checked before the run folder is made and before training starts.
    let run_dir = args.run_dir.clone().unwrap_or_else(|| default_run_dir(&names, args.seed));
    let outputs = output_paths(&args.out, &run_dir, &names)?;
    if args.out.is_some() {
        let inputs: Vec<&Path> = args.init.iter().chain(&args.features).map(PathBuf::as_path).collect();
        for out in &outputs {
            super::check_not_an_input("--out", out, &inputs)?;
            super::check_writable("--out", out)?;
        }
    }
    std::fs::create_dir_all(&run_dir).with_context(|| format!("cannot create run folder {}", run_dir.display()))?;
    super::write_atomic(&run_dir.join("config.toml"), toml::to_string_pretty(&config)?.as_bytes())?;

    let multi = MultiProgress::new();
    if args.quiet {
        multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut observers = Vec::new();
    let mut boxed: Vec<Box<dyn TrainObserver + Send>> = Vec::new();
    for (request, name) in requests.iter().zip(&names) {
        let bar = multi.add(ProgressBar::new(request.dqn.total_timesteps));
        bar.set_style(bar_style());
        bar.set_prefix(name.clone());
        let csv = run_dir.join(format!("episodes-{name}.csv"));
        observers.push(CliObserver::new(bar, &csv, name, request.seed)?);
    }
    // Observers move into the training threads and come back through the channel of results.
    let (tx, rx) = std::sync::mpsc::channel();
    for (index, observer) in observers.into_iter().enumerate() {
        boxed.push(Box::new(ReturnOnDrop { index, inner: Some(observer), tx: tx.clone() }));
    }
    drop(tx);

    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = args.threads.unwrap_or(requests.len().min(cores)).max(1);
    let results = train_parallel(&requests, boxed, threads)?;
    let mut returned: Vec<(usize, CliObserver)> = rx.iter().collect();
    returned.sort_by_key(|(i, _)| *i);
    for (_, observer) in returned {
        observer.finish()?;
    }

    let mut summaries = Vec::new();
    for ((result, request), (name, out)) in results.into_iter().zip(&requests).zip(names.iter().zip(&outputs)) {
        let outcome = result.with_context(|| format!("training in {name} failed"))?;
        outcome.model.save(out)?;
        let eval = if args.eval_episodes > 0 {
            let cfg = EvalConfig { episodes: args.eval_episodes, score_episodes: args.eval_episodes, seed: 0 };
            Some(evaluate(&outcome.model, &request.arena, &request.sim, &cfg)?)
        } else {
            None
        };
        let recent = &outcome.returns[outcome.returns.len().saturating_sub(20)..];
        summaries.push(RunSummary {
            arena: name.clone(),
            seed: request.seed,
            model: out.display().to_string(),
            init: request.init_name.clone(),
            features: request.features_name.clone(),
            env_steps: outcome.env_steps,
            episodes: outcome.episodes,
            wall_s: outcome.wall_s,
            steps_per_s: outcome.env_steps as f64 / outcome.wall_s.max(1e-9),
            requirement: request.arena.score_requirement,
            steps_to_requirement: outcome.requirement_step,
            wall_s_to_requirement: outcome.requirement_wall_s,
            last20_return: (!recent.is_empty())
                .then(|| recent.iter().map(|&r| f64::from(r)).sum::<f64>() / recent.len() as f64),
            eval,
        });
    }
    super::write_atomic(&run_dir.join("summary.json"), serde_json::to_string_pretty(&summaries)?.as_bytes())?;

    if args.json {
        println!("{}", serde_json::to_string_pretty(&summaries)?);
        return Ok(());
    }
    println!(
        "{:<8} {:>9} {:>7} {:>8} {:>16} {:>9} {:>8} {:>6} {:>8}  model",
        "arena", "steps", "wall_s", "steps/s", "to_requirement", "ret(20)", "success", "spl", "score"
    );
    for s in &summaries {
        let req = match (s.steps_to_requirement, s.wall_s_to_requirement) {
            (Some(step), Some(w)) => format!("{step} ({w:.1}s)"),
            _ if s.requirement.is_none() => "no requirement".into(),
            _ => "not met".into(),
        };
        let (success, spl, score) = match &s.eval {
            Some(e) => (format!("{:.2}", e.success_rate), format!("{:.2}", e.spl), format!("{:.0}", e.mean_score)),
            None => ("-".into(), "-".into(), "-".into()),
        };
        let last20 = s.last20_return.map_or("-".into(), |r| format!("{r:.1}"));
        println!(
            "{:<8} {:>9} {:>7.1} {:>8.0} {:>16} {:>9} {:>8} {:>6} {:>8}  {}",
            s.arena, s.env_steps, s.wall_s, s.steps_per_s, req, last20, success, spl, score, s.model
        );
    }
    println!("run folder: {}", run_dir.display());
    Ok(())
}

/// Override the exploration schedule's start rate and decay fraction.
pub fn apply_exploration(dqn: &mut DqnConfig, start: Option<f32>, fraction: Option<f32>) -> Result<()> {
    if let Some(e) = start
        && !(0.0..=1.0).contains(&e)
    {
        bail!("--start-e must be in [0, 1], got {e}");
    }
    if let Some(f) = fraction
        && !(f > 0.0 && f <= 1.0)
    {
        bail!("--exploration-fraction must be in (0, 1], got {f}");
    }
    match &mut dqn.epsilon {
        lfrl_rl::EpsilonSchedule::Linear { start_e, end_e, exploration_fraction } => {
            if let Some(e) = start {
                *start_e = e;
                *end_e = end_e.min(e);
            }
            if let Some(f) = fraction {
                *exploration_fraction = f;
            }
        }
        lfrl_rl::EpsilonSchedule::PerEpisode { start_e, end_e, .. } => {
            if fraction.is_some() {
                bail!("--exploration-fraction needs the linear schedule; the config has the per-episode one");
            }
            if let Some(e) = start {
                // As for the linear schedule: the floor never lifts exploration above the start.
                *start_e = e;
                *end_e = end_e.min(e);
            }
        }
    }
    Ok(())
}

/// Sends the observer back to the CLI when the training task drops it.
struct ReturnOnDrop {
    index: usize,
    inner: Option<CliObserver>,
    tx: std::sync::mpsc::Sender<(usize, CliObserver)>,
}

impl TrainObserver for ReturnOnDrop {
    fn on_start(&mut self) {
        self.inner.as_mut().expect("observer present until drop").on_start();
    }
    fn on_episode_end(&mut self, report: &lfrl_rl::EpisodeReport) {
        self.inner.as_mut().expect("observer present until drop").on_episode_end(report);
    }
    fn on_metrics(&mut self, report: &lfrl_rl::MetricsReport) {
        self.inner.as_mut().expect("observer present until drop").on_metrics(report);
    }
}

impl Drop for ReturnOnDrop {
    fn drop(&mut self) {
        if let Some(inner) = self.inner.take() {
            let _ = self.tx.send((self.index, inner));
        }
    }
}

fn default_run_dir(names: &[String], seed: u64) -> PathBuf {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let mut label = names.join("+");
    if label.len() > 40 {
        label = format!("{}-models", names.len());
    }
    super::fresh_run_dir(&format!("{secs}-{label}-s{seed}"))
}

fn output_paths(out: &Option<PathBuf>, run_dir: &Path, names: &[String]) -> Result<Vec<PathBuf>> {
    // A folder (an existing one, or a path ending in `/`) takes `<arena>.st` files.
    let is_folder = |path: &Path| path.is_dir() || path.as_os_str().to_string_lossy().ends_with(['/', '\\']);
    match (out, names.len()) {
        (Some(path), 1) if !is_folder(path) => Ok(vec![path.clone()]),
        (Some(dir), n) => {
            // `x.st/`: the path names a folder; refuse it when a file is there already.
            let bare = PathBuf::from(dir.as_os_str().to_string_lossy().trim_end_matches(['/', '\\']));
            if bare.is_file() {
                bail!("--out {} names a folder, but {} is a file", dir.display(), bare.display());
            }
            if n > 1 && dir.extension().is_some_and(|e| e == "st") {
                bail!("several arenas train several models: --out must be a folder, got {}", dir.display());
            }
            Ok(names.iter().map(|n| dir.join(format!("{n}.st"))).collect())
        }
        (None, _) => Ok(names.iter().map(|n| run_dir.join(format!("{n}.st"))).collect()),
    }
}

#[cfg(test)]
mod tests {
    use lfrl_rl::{DqnConfig, EpsilonSchedule};

    use super::apply_exploration;

    #[test]
    fn a_lower_start_lowers_the_floor_in_both_schedules() {
        let mut dqn = DqnConfig::default();
        apply_exploration(&mut dqn, Some(0.01), None).unwrap();
        assert!(matches!(dqn.epsilon, EpsilonSchedule::Linear { start_e: 0.01, end_e: 0.01, .. }), "{:?}", dqn.epsilon);
        let mut dqn = DqnConfig {
            epsilon: EpsilonSchedule::PerEpisode { start_e: 1.0, decay: 0.99, end_e: 0.05 },
            ..DqnConfig::default()
        };
        apply_exploration(&mut dqn, Some(0.01), None).unwrap();
        assert_eq!(dqn.epsilon, EpsilonSchedule::PerEpisode { start_e: 0.01, decay: 0.99, end_e: 0.01 });
        dqn.validate().unwrap();
        assert!(apply_exploration(&mut dqn, None, Some(0.5)).unwrap_err().to_string().contains("linear schedule"));
    }
}
