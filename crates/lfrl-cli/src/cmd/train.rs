//! `lfrl train`

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use indicatif::{MultiProgress, ProgressBar};
use lfrl_cloud::Store;
use lfrl_rl::network::MlpParams;
use lfrl_rl::{
    DqnConfig, EvalConfig, PrivateOrigin, Provenance, Start, TrainOutcome, TrainRequest, evaluate, evaluate_observed,
    train_parallel,
};
use lfrl_sim::SimConfig;
use serde::{Deserialize, Serialize};

use super::Flags;
use super::store::UploadRecord;
use crate::checkpoints::{CheckpointRecord, CheckpointWriter, ResumeEntries};
use crate::live::LiveView;
use crate::mcap_log::{EvalRecorder, McapLog, RunInfo};
use crate::metrics_log::MetricsLog;
use crate::observer::{CliObserver, Recordings, TrainRecorder, bar_style};

#[derive(clap::Args)]
pub struct Args {
    /// Arenas to train in, comma-separated built-in names (see `lfrl arenas`) or TOML files.
    /// Several arenas train several private models at once.
    #[arg(long, value_name = "ARENA[,ARENA..]", value_delimiter = ',', required_unless_present = "resume")]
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
    /// starts it at 0.1, as the paper reduces random actions after transfer. A file, or a
    /// store's shared model: URL@latest or URL@N (downloaded and checked).
    #[arg(long, value_name = "FILE.st|URL@N")]
    pub init: Option<PathBuf>,
    /// Freeze this model as a feature extractor: its Q-values are appended to the inputs
    /// (28 + 5), as the paper's Fig. 5 (feature-extractor transfer). The trained file embeds it.
    /// A file, or URL@latest / URL@N as for --init.
    #[arg(long, value_name = "FILE.st|URL@N")]
    pub features: Option<PathBuf>,
    /// Hidden layer sizes (default 64,64, or the --init model's).
    #[arg(long, value_name = "H1,H2,..", value_parser = super::parse_hidden)]
    pub hidden: Option<super::LayerSizes>,
    /// TOML file with [dqn] and [sim] tables (as written to the run folder's config.toml).
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Folder for config.toml, episode CSVs, metrics.csv and summary.json (default:
    /// runs/<time>-<arenas>-s<seed>).
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// Write into a --run-dir that is not empty (a previous run's files there are overwritten).
    #[arg(long)]
    pub force: bool,
    /// Training threads (default: one per model, at most the number of cores).
    #[arg(long, value_name = "N", value_parser = super::parse_threads)]
    pub threads: Option<usize>,
    /// Gaussian laser noise standard deviation in metres (Gazebo uses 0.01).
    #[arg(long, value_name = "SIGMA")]
    pub laser_noise: Option<f32>,
    /// Episode step limit (default: the arena's, 500 as ROBOTIS).
    #[arg(long, value_name = "N")]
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
    /// Keep N observations drawn uniformly from the replay buffer in the model file (its
    /// `states` tensor, 112 bytes each), for `lfrl fuse --sampling visited|mixed` (10000 fused
    /// best). They are robot data the cloud then sees, so none are kept unless asked. The
    /// weights do not depend on it. [default: 0, or the --config file's keep_states]
    #[arg(long, value_name = "N")]
    pub keep_states: Option<usize>,
    /// Evaluation episodes after training (0 skips evaluation).
    #[arg(long, default_value_t = 100, value_name = "N")]
    pub eval_episodes: usize,
    /// No progress bars.
    #[arg(long, short)]
    pub quiet: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// After training and saving, upload the models to this store: a folder (created if
    /// missing), file:///path or s3://bucket/prefix (AWS_* variables as for `lfrl upload`).
    /// Each store operation gives up after 15 s.
    #[arg(long, value_name = "URL")]
    pub upload: Option<String>,
    /// Record this robot in the trained models' lineage.
    #[arg(long, value_name = "NAME", value_parser = super::store::parse_robot)]
    pub robot: Option<String>,
    /// Record the run in an MCAP file for Foxglove (default RUN_DIR/run.mcap; several runs:
    /// FILE's name plus `-<run>`): every --mcap-every'th episode step by step, every episode's
    /// numbers (/episode), the training metrics (/train), then the final evaluation's
    /// navigation episodes step by step and its figures (/eval). An existing file needs --force.
    #[arg(long, value_name = "FILE.mcap", num_args = 0..=1)]
    pub mcap: Option<Option<PathBuf>>,
    /// With --mcap: record every N-th episode step by step (the first, then every N-th).
    #[arg(long, value_name = "N", default_value_t = 50, requires = "mcap")]
    pub mcap_every: u64,
    /// Watch the run in Foxglove while it trains: serve the --mcap topics over the Foxglove
    /// WebSocket protocol on ADDR (PORT or IP:PORT; default 127.0.0.1:8765, this machine only)
    /// and open ws://ADDR in Foxglove. Shown episodes play at the robot's speed, one after
    /// another while a client is connected; with none, nothing is recorded. The first run only.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::live::DEFAULT_ADDR,
          value_parser = crate::live::parse_addr)]
    pub live: Option<std::net::SocketAddr>,
    /// Every N env steps, save the model (RUN_DIR/checkpoints/<run>-<step>.st) and the whole
    /// training state for --resume (RUN_DIR/checkpoints/<run>.state: replay buffer, optimizer
    /// moments, target network, RNG states, epsilon, counters; replaced each time). A Ctrl-C or
    /// SIGTERM saves the state too, with or without this flag; a run that finishes removes it.
    #[arg(long, value_name = "N")]
    pub checkpoint_every: Option<u64>,
    /// Continue the stopped runs of RUN_DIR from their training states
    /// (RUN_DIR/checkpoints/*.state): each ends with the model, bit for bit, of a run that never
    /// stopped, and the episode logs and summary.json are completed. The runs' settings come from their states;
    /// only --threads, --quiet, --json, --checkpoint-every and --live may be given with it.
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = [
        "env", "steps", "seed", "out", "init", "features", "hidden", "config", "run_dir", "force",
        "laser_noise", "step_limit", "start_e", "exploration_fraction", "stop_at_requirement",
        "keep_states", "eval_episodes", "upload", "robot", "mcap",
    ])]
    pub resume: Option<PathBuf>,
    /// With --live: play shown episodes this many times faster than the robot drives.
    #[arg(long, value_name = "X", default_value_t = 1.0, requires = "live", value_parser = crate::live::parse_speed)]
    pub live_speed: f64,
}

/// What the runs start from, from `--init` and `--features`. An `--init` model that carries
/// its own extractor keeps it (continued training of a feature-extractor model) unless
/// `--features` replaces it. `empty_is_scratch`: `URL@latest` of a store without a
/// generation yet is left out (with a warning) instead of refused.
pub fn resolve_start(
    init: Option<&Path>,
    features: Option<&Path>,
    sim: &SimConfig,
    empty_is_scratch: bool,
) -> Result<Start> {
    let load = |path: &Path| super::store::load_model_input(path, sim, empty_is_scratch);
    let features = match features {
        Some(path) => load(path)?.map(|model| (path, model)),
        None => None,
    };
    let extractor = match features {
        Some((path, (model, name))) => {
            if model.extractor.is_some() {
                bail!(
                    "--features {}: this model has a feature extractor of its own; use a plain network such as a fused shared model",
                    path.display()
                );
            }
            Some((model.params, name))
        }
        None => None,
    };
    let init = match init {
        Some(path) => load(path)?.map(|model| (path, model)),
        None => None,
    };
    let Some((path, (mut model, init_name))) = init else {
        return Ok(match extractor {
            Some((extractor, name)) => Start::Features { extractor, name },
            None => Start::Scratch,
        });
    };
    let had_extractor = model.extractor.is_some();
    if let Some((extractor, name)) = extractor {
        model.extractor = Some(extractor);
        // The extractor's name, for the trained model's `features` entry.
        match &mut model.meta.provenance {
            Provenance::Private(private) => private.features = Some(name),
            other => *other = Provenance::Private(PrivateOrigin { features: Some(name), ..PrivateOrigin::default() }),
        }
    }
    let n_inputs = lfrl_sim::OBS_DIM + model.extractor.as_ref().map_or(0, MlpParams::n_outputs);
    if model.params.n_inputs() != n_inputs {
        let what = if had_extractor { "has a feature extractor" } else { "is a plain network" };
        let (want, hint) = if model.extractor.is_some() {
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
    Ok(Start::Params { model: Box::new(model), name: init_name })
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
    /// The upload of `--upload`, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    upload: Option<UploadRecord>,
    /// The `--mcap` recording, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    mcap: Option<McapRecord>,
    /// The `--live` view's address, if this run was shown.
    #[serde(skip_serializing_if = "Option::is_none")]
    live: Option<String>,
    /// Where a Ctrl-C or SIGTERM stopped the run.
    #[serde(skip_serializing_if = "Option::is_none")]
    stopped_at_step: Option<u64>,
    /// The step this process resumed the run at (`--resume`).
    #[serde(skip_serializing_if = "Option::is_none")]
    resumed_at_step: Option<u64>,
    /// The checkpoints this process wrote: how many, their size and time.
    #[serde(skip_serializing_if = "Option::is_none")]
    checkpoints: Option<CheckpointRecord>,
}

/// Where a run's `--mcap` recording went.
#[derive(Serialize)]
struct McapRecord {
    path: String,
    bytes: u64,
}

pub fn run(args: Args) -> Result<()> {
    match &args.resume {
        Some(dir) => resume_job(&args, dir)?.run(),
        None => job(&args)?.run(),
    }
}

/// `lfrl train --resume RUN_DIR`: the runs of RUN_DIR's training states, with the settings they
/// carry.
fn resume_job(args: &Args, dir: &Path) -> Result<Job> {
    if !dir.is_dir() {
        bail!("--resume {}: no such run folder", dir.display());
    }
    let folder = dir.join(crate::checkpoints::FOLDER);
    let mut paths: Vec<PathBuf> = match std::fs::read_dir(&folder) {
        Ok(entries) => entries
            .filter_map(|entry| entry.ok().map(|e| e.path()))
            .filter(|path| path.extension().is_some_and(|e| e == "state") && path.is_file())
            .collect(),
        Err(_) => Vec::new(),
    };
    paths.sort();
    if paths.is_empty() {
        bail!(
            "--resume {}: nothing to resume, {} holds no training state (a run saves its state every \
             --checkpoint-every steps and when Ctrl-C or SIGTERM stops it, and removes it when it finishes)",
            dir.display(),
            folder.display()
        );
    }
    let mut runs = Vec::new();
    let mut settings = None;
    for path in paths {
        let state = lfrl_rl::TrainState::load(&path)?;
        let entries: ResumeEntries =
            state.extra().with_context(|| format!("{}: the state's entries are not lfrl train's", path.display()))?;
        let (name, out) = (entries.name.clone(), entries.out());
        settings.get_or_insert((entries.eval_episodes, entries.upload, entries.robot, entries.checkpoint_every));
        let metrics = dir.join(&entries.metrics);
        runs.push(JobRun { name, request: state.request().clone(), out, mcap: None, metrics, state: Some(state) });
    }
    let (eval_episodes, upload, robot, every) = settings.expect("at least one state");
    let checkpoint_every = args.checkpoint_every.or(every);
    if checkpoint_every == Some(0) {
        bail!("--checkpoint-every must be at least 1, got 0");
    }
    let config = RunConfig { dqn: runs[0].request.dqn.clone(), sim: runs[0].request.sim.clone() };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = args.threads.unwrap_or(runs.len().min(cores)).max(1);
    Ok(Job {
        config,
        runs,
        run_dir: dir.to_path_buf(),
        threads,
        eval_episodes,
        quiet: args.quiet,
        json: args.json,
        upload_url: upload.clone(),
        upload: upload.as_deref().map(Store::open_or_create).transpose()?,
        robot,
        mcap_every: 1,
        live: args.live.map(|addr| LivePlan { addr, speed: args.live_speed }),
        checkpoint_every,
        resumed: true,
    })
}

/// `lfrl train`'s flags as a [`Job`]: every input read and checked.
fn job(args: &Args) -> Result<Job> {
    let mut config = read_config(args.config.as_deref())?;
    let mut flags = Flags::default();
    flags.set(args.steps.is_some(), "total_timesteps", "--steps");
    flags.set(args.laser_noise.is_some(), "laser_noise_std", "--laser-noise");
    flags.set(args.step_limit.is_some(), "step_limit", "--step-limit");
    if let Some(steps) = args.steps {
        config.dqn.total_timesteps = steps;
    }
    if let Some(sigma) = args.laser_noise {
        config.sim.laser_noise_std = sigma;
    }
    if args.step_limit.is_some() {
        config.sim.step_limit = args.step_limit;
    }
    config.dqn.stop_at_requirement |= args.stop_at_requirement;
    flags.set(args.keep_states.is_some(), "keep_states", "--keep-states");
    // Without the flag, a --config file's value repeats its run (one written before states
    // existed keeps none), and without either nothing of the robot's data is kept.
    if let Some(keep) = args.keep_states {
        config.dqn.keep_states = keep;
    }
    apply_exploration(&mut config.dqn, args.start_e, args.exploration_fraction, &mut flags)?;
    let start = resolve_start(args.init.as_deref(), args.features.as_deref(), &config.sim, true)?;
    apply_hidden(&mut config.dqn, args.hidden.as_deref(), &start, &mut flags)?;
    let inputs = args.init.iter().chain(&args.features).cloned().collect();
    Job::new(Plan {
        config,
        flags,
        start,
        inputs,
        env: &args.env,
        seed: args.seed,
        out: args.out.as_deref(),
        run_dir: args.run_dir.as_deref(),
        force: args.force,
        threads: args.threads,
        eval_episodes: args.eval_episodes,
        quiet: args.quiet,
        json: args.json,
        upload: args.upload.clone(),
        robot: args.robot.clone(),
        mcap: args.mcap.as_ref().map(|file| McapPlan { file: file.clone(), every: args.mcap_every }),
        live: args.live.map(|addr| LivePlan { addr, speed: args.live_speed }),
        checkpoint_every: args.checkpoint_every,
    })
}

/// `--live [ADDR]` and `--live-speed X` of `lfrl train`.
#[derive(Clone, Copy)]
pub struct LivePlan {
    /// Where the server listens.
    pub addr: std::net::SocketAddr,
    /// How many times faster than the robot shown episodes play.
    pub speed: f64,
}

/// `--mcap [FILE]` and `--mcap-every N` of `lfrl train`.
pub struct McapPlan {
    /// The file; `None`: `RUN_DIR/run.mcap`.
    pub file: Option<PathBuf>,
    /// Every this many episodes one is recorded step by step.
    pub every: u64,
}

/// `--config`'s [dqn] and [sim] tables, or the defaults.
pub fn read_config(path: Option<&Path>) -> Result<RunConfig> {
    match path {
        Some(path) => super::read_toml::<RunConfig>("config", path),
        None => Ok(RunConfig::default()),
    }
}

/// Set the hidden sizes: `--hidden`, else the `--init` model's, else the config's. An `--init`
/// model must have the sizes training asks for.
pub fn apply_hidden(dqn: &mut DqnConfig, hidden: Option<&[usize]>, start: &Start, flags: &mut Flags) -> Result<()> {
    let init = start.initial_params();
    flags.set(hidden.is_some(), "hidden", "--hidden");
    if let Some(hidden) = hidden {
        dqn.hidden = hidden.to_vec();
    } else if let Some(init) = init {
        dqn.hidden = init.hidden().to_vec();
    }
    if let Some(init) = init
        && init.hidden() != dqn.hidden.as_slice()
    {
        bail!(
            "--init model has hidden layers {:?}, training asks for {:?} (leave out --hidden to use the model's)",
            init.hidden(),
            dqn.hidden
        );
    }
    Ok(())
}

/// A `lfrl train` or `lfrl transfer` job as its flags give it, before any check: the config
/// with the flags applied, what the runs start from, where they go.
pub struct Plan<'a> {
    /// `--config` (or the defaults) with the flags' values in.
    pub config: RunConfig,
    /// Which flags set which fields, for errors.
    pub flags: Flags,
    /// What every run starts from.
    pub start: Start,
    /// The model files `start` was read from: no output may overwrite them.
    pub inputs: Vec<PathBuf>,
    /// Arenas, as given (built-in names or TOML files); one run each.
    pub env: &'a [String],
    /// Seed of the first run of each arena; repeats of an arena add 1, 2, ...
    pub seed: u64,
    /// `--out`: a model file (one run) or a folder.
    pub out: Option<&'a Path>,
    /// `--run-dir`.
    pub run_dir: Option<&'a Path>,
    /// `--force`: write into a `--run-dir` that is not empty.
    pub force: bool,
    /// `--threads`; default: one per run, at most the number of cores.
    pub threads: Option<usize>,
    /// Evaluation episodes after training (0: none).
    pub eval_episodes: usize,
    /// No progress bars.
    pub quiet: bool,
    /// The summary as JSON.
    pub json: bool,
    /// `--upload`: the store the trained models go to.
    pub upload: Option<String>,
    /// `--robot`: recorded in the trained models' lineage.
    pub robot: Option<String>,
    /// `--mcap`.
    pub mcap: Option<McapPlan>,
    /// `--live`.
    pub live: Option<LivePlan>,
    /// `--checkpoint-every`.
    pub checkpoint_every: Option<u64>,
}

/// One run of a [`Job`].
struct JobRun {
    /// `env1`, or `env1-1` for the second run in env1.
    name: String,
    request: TrainRequest,
    /// Where the model goes.
    out: PathBuf,
    /// Where its MCAP recording goes (`--mcap`).
    mcap: Option<PathBuf>,
    /// `--resume`: the state it continues from.
    state: Option<lfrl_rl::TrainState>,
    /// Its metrics log: `RUN_DIR/metrics.csv`, or `metrics-<name>.csv` beside the others'.
    metrics: PathBuf,
}

/// Training runs with every input read and checked: what `lfrl train` and `lfrl transfer` run.
pub struct Job {
    /// Written to the run folder's `config.toml`.
    config: RunConfig,
    runs: Vec<JobRun>,
    run_dir: PathBuf,
    threads: usize,
    eval_episodes: usize,
    quiet: bool,
    json: bool,
    /// Where the trained models are uploaded.
    upload: Option<Store>,
    /// `--upload`'s text, for the training states.
    upload_url: Option<String>,
    robot: Option<String>,
    /// `--mcap-every`.
    mcap_every: u64,
    /// `--live`.
    live: Option<LivePlan>,
    /// `--checkpoint-every`.
    checkpoint_every: Option<u64>,
    /// `--resume`: the runs continue from their states.
    resumed: bool,
}

impl Job {
    /// Check the plan's config (errors name the flags), load the arenas, name the runs and
    /// check their outputs; nothing is written but probe files.
    pub fn new(plan: Plan) -> Result<Job> {
        let Plan {
            config,
            flags,
            start,
            inputs,
            env,
            seed,
            out,
            run_dir,
            force,
            threads,
            eval_episodes,
            quiet,
            json,
            upload,
            robot,
            mcap,
            live,
            checkpoint_every,
        } = plan;
        config.dqn.validate().map_err(|e| flags.rl(e))?;
        config.sim.validate().map_err(|e| flags.sim(e))?;
        if config.dqn.total_timesteps == 0 {
            // One rule with `lifelong` and `reproduce`: a run of no steps is refused, not saved as
            // an untrained model.
            bail!(
                "{} must be at least 1: 0 steps train nothing",
                flags.flag_of("total_timesteps").unwrap_or("total_timesteps in --config")
            );
        }
        if checkpoint_every == Some(0) {
            bail!("--checkpoint-every must be at least 1, got 0");
        }
        if checkpoint_every.is_some() && config.dqn.backend != lfrl_rl::Backend::Fast {
            bail!("--checkpoint-every needs the fast backend: the candle backend cannot save its optimizer state");
        }
        let arenas = env.iter().map(|name| super::load_arena(name)).collect::<Result<Vec<_>>>()?;
        let mut seen = std::collections::BTreeMap::<String, usize>::new();
        let mut names = Vec::new();
        let mut requests = Vec::new();
        for arena in arenas {
            let count = seen.entry(arena.name.clone()).or_default();
            let repeat = *count;
            *count += 1;
            names.push(if repeat == 0 { arena.name.clone() } else { format!("{}-{}", arena.name, repeat) });
            let Some(run_seed) = seed.checked_add(repeat as u64) else {
                bail!(
                    "--seed {seed} is too large: repeat {repeat} of {} trains with seed + {repeat}, past {}",
                    arena.name,
                    u64::MAX
                );
            };
            requests.push(TrainRequest {
                start: start.clone(),
                ..TrainRequest::new(arena, config.sim.clone(), config.dqn.clone(), run_seed)
            });
        }
        // Every input is checked before the run folder is made and before training starts.
        let run_dir = run_dir.map_or_else(|| default_run_dir(&names, seed), Path::to_path_buf);
        super::check_fresh_folder("--run-dir", &run_dir, force)?;
        let outputs = output_paths(out, &run_dir, &names)?;
        if out.is_some() {
            let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
            for out in &outputs {
                super::check_not_an_input("--out", out, &inputs)?;
                super::check_writable("--out", out)?;
            }
        }
        let metrics = per_run_paths(&run_dir.join("metrics.csv"), &names, "csv");
        check_run_files(&run_dir, &names, &outputs, &metrics)?;
        let mcap_paths = match &mcap {
            Some(plan) => {
                if plan.every == 0 {
                    bail!("--mcap-every must be at least 1, got 0");
                }
                let paths = mcap_paths(plan.file.as_deref(), &run_dir, &names);
                for path in &paths {
                    crate::mcap_log::check_target(path, force)?;
                }
                paths.into_iter().map(Some).collect()
            }
            None => vec![None; names.len()],
        };
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let threads = threads.unwrap_or(requests.len().min(cores)).max(1);
        let runs = names
            .into_iter()
            .zip(requests)
            .zip(outputs)
            .zip(mcap_paths)
            .zip(metrics)
            .map(|((((name, request), out), mcap), metrics)| JobRun { name, request, out, mcap, metrics, state: None })
            .collect();
        // Last of the checks: a local store's folder is made here.
        let upload_url = upload.clone();
        let upload = upload.as_deref().map(Store::open_or_create).transpose()?;
        let mcap_every = mcap.map_or(1, |plan| plan.every);
        Ok(Job {
            config,
            runs,
            run_dir,
            threads,
            eval_episodes,
            quiet,
            json,
            upload,
            upload_url,
            robot,
            mcap_every,
            live,
            checkpoint_every,
            resumed: false,
        })
    }

    /// The entries a run's training state carries for `--resume`.
    fn state_entries(&self, run: &JobRun) -> ResumeEntries {
        ResumeEntries {
            name: run.name.clone(),
            out: run.out.clone(),
            out_absolute: std::path::absolute(&run.out).unwrap_or_else(|_| run.out.clone()),
            eval_episodes: self.eval_episodes,
            upload: self.upload_url.clone(),
            robot: self.robot.clone(),
            checkpoint_every: self.checkpoint_every,
            metrics: crate::experiment::file_name(&run.metrics),
            lfrl_version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }

    /// Make the run folder, train, save, evaluate and print the summary.
    pub fn run(mut self) -> Result<()> {
        // The live view first: a port in use stops the job before the run folder is made.
        let mut live = match (self.live, self.runs.first()) {
            (Some(plan), Some(run)) => {
                let info = run_info(run)?;
                let view = LiveView::start(plan.addr, &info, plan.speed)?;
                let shown = if self.runs.len() > 1 {
                    format!(" (run {} of {})", run.name, self.runs.len())
                } else {
                    String::new()
                };
                eprintln!("live view{shown}: open {} in Foxglove (Open connection > Foxglove WebSocket)", view.url());
                if !plan.addr.ip().is_loopback() {
                    eprintln!("warning: --live {}: the live view can be reached from other machines", plan.addr);
                }
                Some(view)
            }
            _ => None,
        };
        crate::interrupt::install("stopping training at the end of the current step")?;
        let run_dir = &self.run_dir;
        std::fs::create_dir_all(run_dir).with_context(|| format!("cannot create run folder {}", run_dir.display()))?;
        if !self.resumed {
            super::write_atomic(&run_dir.join("config.toml"), toml::to_string_pretty(&self.config)?.as_bytes())?;
        }

        let multi = MultiProgress::new();
        if self.quiet {
            multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        let mut observers = Vec::new();
        for run in &self.runs {
            let bar = multi.add(ProgressBar::new(run.request.dqn.total_timesteps));
            bar.set_style(bar_style());
            bar.set_prefix(run.name.clone());
            let csv = run_dir.join(format!("episodes-{}.csv", run.name));
            let mut observer = match &run.state {
                Some(state) => CliObserver::resumed(bar, &csv, &run.name, run.request.seed, state)?,
                None => CliObserver::new(bar, &csv, &run.name, run.request.seed)?,
            };
            let metrics = match &run.state {
                Some(state) => MetricsLog::resumed(&run.metrics, state.steps_done())?,
                None => MetricsLog::create(&run.metrics)?,
            };
            observer = observer.with_metrics(metrics);
            // The candle backend cannot save its optimizer state (`--checkpoint-every` refuses it).
            if run.request.dqn.backend == lfrl_rl::Backend::Fast {
                let entries = self.state_entries(run);
                observer = observer.with_checkpoints(CheckpointWriter::new(
                    run_dir,
                    &run.name,
                    self.checkpoint_every,
                    entries,
                ));
            }
            if crate::observer::plain_progress(self.quiet) {
                observer = observer.with_plain_progress();
            }
            if let Some(path) = &run.mcap {
                let info = run_info(run)?;
                observer = observer.with_mcap(TrainRecorder::new(McapLog::new(path, &info)?, self.mcap_every));
            }
            if let Some(view) = live.take() {
                observer = observer.with_live(view);
            }
            observers.push(observer);
        }
        let resumed_at: Vec<Option<u64>> =
            self.runs.iter().map(|run| run.state.as_ref().map(lfrl_rl::TrainState::steps_done)).collect();
        let mut results = if self.resumed {
            let states =
                self.runs.iter_mut().map(|run| run.state.take().expect("a resumed run has its state")).collect();
            lfrl_rl::resume_parallel(states, &mut observers, self.threads)?
        } else {
            let requests: Vec<TrainRequest> = self.runs.iter().map(|run| run.request.clone()).collect();
            train_parallel(&requests, &mut observers, self.threads)?
        };
        let interrupted = crate::interrupt::requested();
        // Marked in the model: a model cut short says where.
        for outcome in results.iter_mut().flatten().filter(|outcome| outcome.stopped) {
            outcome.model.meta.stopped_at_step = Some(outcome.env_steps);
        }
        let run_dir = &self.run_dir;
        if let Some(robot) = &self.robot {
            for (outcome, run) in results.iter_mut().zip(&self.runs) {
                if let Ok(outcome) = outcome {
                    super::store::set_robot(&mut outcome.model, robot, &run.name)?;
                }
            }
        }
        let (saved, mut failures) = save_then_log(&self.runs, results, observers);
        let mut uploads = Vec::new();
        for (run, outcome, _) in &saved {
            let upload = self.upload.as_ref().and_then(|store| match store.upload_private_model(&outcome.model) {
                Ok(done) => Some(UploadRecord::new(&run.out, &outcome.model, done)),
                Err(error) => {
                    failures.push(anyhow::anyhow!("{} is saved, but its upload failed: {error}", run.out.display()));
                    None
                }
            });
            uploads.push(upload);
        }

        let mut summaries = Vec::new();
        for ((run, outcome, mut recordings), upload) in saved.into_iter().zip(uploads) {
            let mut summary = RunSummary { upload, ..self.summary(run, &outcome, &mut recordings, outcome.stopped)? };
            if outcome.stopped {
                summary.stopped_at_step = Some(outcome.env_steps);
            }
            let index = self.runs.iter().position(|r| r.name == run.name).expect("a run of the job");
            summary.resumed_at_step = resumed_at[index];
            if let Some(writer) = recordings.checkpoints.take() {
                let (record, error) = writer.finish();
                summary.checkpoints = record;
                failures.extend(error);
            }
            if !outcome.stopped {
                // Finished: its state is of no more use (the checkpoints' models stay).
                let state = crate::checkpoints::state_path(run_dir, &run.name);
                if let Err(error) = std::fs::remove_file(&state)
                    && error.kind() != std::io::ErrorKind::NotFound
                {
                    failures.push(anyhow::Error::new(error).context(format!("cannot remove {}", state.display())));
                }
            }
            if let Some(recorder) = recordings.mcap {
                match recorder.finish() {
                    Ok((path, bytes)) => summary.mcap = Some(McapRecord { path: path.display().to_string(), bytes }),
                    Err(error) => failures.push(error.context(format!("the MCAP recording of {} failed", run.name))),
                }
            }
            if let Some(view) = recordings.live {
                summary.live = Some(view.url().to_string());
                view.finish();
            }
            summaries.push(summary);
        }
        let written =
            if self.resumed { merged_summary(run_dir, &summaries)? } else { serde_json::to_value(&summaries)? };
        super::write_atomic(&run_dir.join("summary.json"), serde_json::to_string_pretty(&written)?.as_bytes())?;
        if self.json {
            println!("{}", serde_json::to_string_pretty(&summaries)?);
        } else {
            print_summaries(&summaries, run_dir);
            for upload in summaries.iter().filter_map(|s| s.upload.as_ref()) {
                println!("uploaded {}", upload.line());
            }
        }
        if interrupted && failures.is_empty() {
            let stopped = summaries.iter().filter(|s| s.stopped_at_step.is_some());
            let mut kept: Vec<String> = stopped
                .clone()
                .map(|s| format!("{} (stopped at step {})", s.model, s.env_steps))
                .chain([run_dir.join("summary.json").display().to_string()])
                .collect();
            let states: Vec<String> = stopped.filter_map(|s| s.checkpoints.as_ref().map(|c| c.state.clone())).collect();
            if !states.is_empty() {
                kept.push(format!(
                    "the training state ({}); continue with: lfrl train --resume {}",
                    states.join(", "),
                    run_dir.display()
                ));
            }
            return Err(crate::interrupt::Interrupted(format!("kept {}", kept.join(", "))).into());
        }
        match failures.as_slice() {
            [] => Ok(()),
            [only] => bail!("{only:#}"),
            all => bail!("{}", all.iter().map(|e| format!("{e:#}")).collect::<Vec<_>>().join("; ")),
        }
    }

    /// A run's summary, with its evaluation (unless `eval_episodes` is 0), which is recorded
    /// in `recordings`: the navigation episodes step by step in the MCAP file, the figures on
    /// `/eval`.
    fn summary(
        &self,
        run: &JobRun,
        outcome: &TrainOutcome,
        recordings: &mut Recordings,
        interrupted: bool,
    ) -> Result<RunSummary> {
        let request = &run.request;
        // A stopped run is not evaluated: the user asked to stop.
        let eval = if self.eval_episodes > 0 && !interrupted {
            let cfg = EvalConfig { episodes: self.eval_episodes, score_episodes: self.eval_episodes, seed: 0 };
            let report = match &mut recordings.mcap {
                Some(recording) => {
                    recording.log().begin_evaluation();
                    let mut recorder = EvalRecorder::new(recording.log(), false);
                    let report = evaluate_observed(&outcome.model, &request.arena, &request.sim, &cfg, &mut recorder);
                    let error = recorder.error.take();
                    recording.keep(error.map_or(Ok(()), Err));
                    report?
                }
                None => evaluate(&outcome.model, &request.arena, &request.sim, &cfg)?,
            };
            let value = serde_json::json!({
                "episodes": report.episodes, "success_rate": report.success_rate,
                "collision_rate": report.collision_rate, "timeout_rate": report.timeout_rate, "spl": report.spl,
                "mean_score": report.mean_score, "env_steps": outcome.env_steps,
            });
            if let Some(recording) = &mut recordings.mcap {
                let result = recording.log().eval_report(&value);
                recording.keep(result);
            }
            if let Some(view) = &mut recordings.live {
                view.eval_report(&value);
            }
            Some(report)
        } else {
            None
        };
        let recent = &outcome.returns[outcome.returns.len().saturating_sub(20)..];
        Ok(RunSummary {
            arena: run.name.clone(),
            seed: request.seed,
            model: run.out.display().to_string(),
            init: request.start.init_name().map(str::to_string),
            features: request.start.extractor_name().map(str::to_string),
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
            upload: None,
            mcap: None,
            live: None,
            stopped_at_step: None,
            resumed_at_step: None,
            checkpoints: None,
        })
    }
}

/// summary.json of a resumed job: the folder's earlier entries with the resumed runs' replaced
/// (matched by run name), new ones appended.
fn merged_summary(run_dir: &Path, summaries: &[RunSummary]) -> Result<serde_json::Value> {
    let path = run_dir.join("summary.json");
    let mut entries: Vec<serde_json::Value> = match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text).with_context(|| format!("{} is not a list of runs", path.display()))?,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(error) => return Err(error).with_context(|| format!("cannot read {}", path.display())),
    };
    for summary in summaries {
        let value = serde_json::to_value(summary)?;
        match entries.iter_mut().find(|entry| entry["arena"] == value["arena"]) {
            Some(entry) => *entry = value,
            None => entries.push(value),
        }
    }
    Ok(serde_json::Value::Array(entries))
}

fn print_summaries(summaries: &[RunSummary], run_dir: &Path) {
    println!(
        "{:<8} {:>9} {:>7} {:>8} {:>16} {:>9} {:>8} {:>6} {:>8}  model",
        "arena", "steps", "wall_s", "steps/s", "to_requirement", "ret(20)", "success", "spl", "score"
    );
    for s in summaries {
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
    for s in summaries {
        if let Some(mcap) = &s.mcap {
            println!("mcap ({}): {} ({})", s.arena, mcap.path, lfrl_rl::human_bytes(mcap.bytes));
        }
        if let Some(url) = &s.live {
            println!("live view ({}) at {url} has stopped", s.arena);
        }
        if let Some(c) = &s.checkpoints {
            let kept = if s.stopped_at_step.is_some() { c.state.clone() } else { "removed: the run finished".into() };
            println!(
                "checkpoints ({}): {} saved, the last at step {}; state {} ({kept}), {:.2} s each ({:.2} s at most)",
                s.arena,
                c.saved,
                c.last_step,
                lfrl_rl::human_bytes(c.state_bytes),
                c.mean_s,
                c.max_s
            );
        }
        if let Some(step) = s.resumed_at_step {
            println!("resumed ({}) at step {step}", s.arena);
        }
    }
    println!("run folder: {}", run_dir.display());
}

/// What a run's recordings say about it.
fn run_info(run: &JobRun) -> Result<RunInfo<'_>> {
    let (model_kind, generation) = match &run.request.start {
        Start::Params { model, .. } => {
            (model.meta.provenance.kind().unwrap_or("unrecorded"), model.meta.provenance.generation())
        }
        _ => ("scratch", None),
    };
    Ok(RunInfo {
        command: "train",
        arena: &run.request.arena,
        seed: run.request.seed,
        model_kind,
        generation,
        sim_toml: toml::to_string(&run.request.sim)?,
    })
}

/// Override the exploration schedule's start rate and decay fraction (the values are checked
/// with the rest of the config).
pub fn apply_exploration(
    dqn: &mut DqnConfig,
    start: Option<f32>,
    fraction: Option<f32>,
    flags: &mut Flags,
) -> Result<()> {
    flags.set(start.is_some(), "start_e", "--start-e");
    flags.set(fraction.is_some(), "exploration_fraction", "--exploration-fraction");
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

/// Save each run's model to its `--out`, then flush the episode logs: the models first, as they
/// are what the training bought and a log that cannot be written (a full run folder) must not
/// cost them; a failed run, save or log does not stop the others. The saved runs with their
/// outcomes and recordings (still open for the evaluation), and the failures (each naming its
/// run or file). A failed run's recordings are finished as they are.
fn save_then_log(
    runs: &[JobRun],
    results: Vec<lfrl_rl::Result<TrainOutcome>>,
    observers: Vec<CliObserver>,
) -> (Vec<(&JobRun, TrainOutcome, Recordings)>, Vec<anyhow::Error>) {
    let mut saved = Vec::new();
    let mut failures = Vec::new();
    for (result, run) in results.into_iter().zip(runs) {
        match result {
            Ok(outcome) => match outcome.model.save(&run.out) {
                Ok(()) => saved.push(Some(outcome)),
                Err(error) => {
                    failures.push(error.into());
                    saved.push(None);
                }
            },
            Err(error) => {
                failures.push(anyhow::Error::new(error).context(format!("training in {} failed", run.name)));
                saved.push(None);
            }
        }
    }
    let mut kept = Vec::new();
    for ((outcome, observer), run) in saved.into_iter().zip(observers).zip(runs) {
        let (flushed, recordings) = observer.finish();
        failures.extend(flushed);
        match outcome {
            Some(outcome) => kept.push((run, outcome, recordings)),
            None => {
                if let Some(recorder) = recordings.mcap
                    && let Err(error) = recorder.finish()
                {
                    failures.push(error);
                }
                if let Some(view) = recordings.live {
                    view.finish();
                }
            }
        }
    }
    (kept, failures)
}

/// Where `--mcap [FILE]` puts each run's recording: FILE (default `RUN_DIR/run.mcap`) for one
/// run; for several, FILE's stem plus `-<run>` beside it.
fn mcap_paths(file: Option<&Path>, run_dir: &Path, names: &[String]) -> Vec<PathBuf> {
    per_run_paths(&file.map_or_else(|| run_dir.join("run.mcap"), Path::to_path_buf), names, "mcap")
}

/// A file of each run named `names`: `file` itself for one run; for several, `file`'s stem plus
/// `-<run>.<extension>` beside it (`metrics.csv` -> `metrics-env1.csv`, `metrics-env2.csv`).
fn per_run_paths(file: &Path, names: &[String], extension: &str) -> Vec<PathBuf> {
    if names.len() == 1 {
        return vec![file.to_path_buf()];
    }
    let stem = file.file_stem().map_or_else(|| "run".into(), |s| s.to_string_lossy().into_owned());
    names.iter().map(|name| file.with_file_name(format!("{stem}-{name}.{extension}"))).collect()
}

/// Refuse a folder, FIFO, device or socket where the run folder's files go (a `--force`d
/// `--run-dir` may hold anything), before any training.
fn check_run_files(run_dir: &Path, names: &[String], outputs: &[PathBuf], metrics: &[PathBuf]) -> Result<()> {
    let logs = names.iter().map(|name| run_dir.join(format!("episodes-{name}.csv")));
    let files = ["config.toml", "summary.json"].map(|file| run_dir.join(file));
    for file in files.into_iter().chain(logs).chain(metrics.iter().cloned()) {
        super::check_target("run folder file", &file)?;
    }
    for out in outputs {
        super::check_target("model file", out)?;
    }
    Ok(())
}

fn default_run_dir(names: &[String], seed: u64) -> PathBuf {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let mut label = names.join("+");
    if label.len() > 40 {
        label = format!("{}-models", names.len());
    }
    super::fresh_run_dir(&format!("{secs}-{label}-s{seed}"))
}

fn output_paths(out: Option<&Path>, run_dir: &Path, names: &[String]) -> Result<Vec<PathBuf>> {
    // A folder (an existing one, or a path ending in `/`) takes `<arena>.st` files.
    let is_folder = |path: &Path| path.is_dir() || path.as_os_str().to_string_lossy().ends_with(['/', '\\']);
    match (out, names.len()) {
        (Some(path), 1) if !is_folder(path) => Ok(vec![path.to_path_buf()]),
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
    use std::path::{Path, PathBuf};

    use indicatif::ProgressBar;
    use lfrl_rl::{DqnConfig, EpsilonSchedule, TrainRequest};

    use super::{JobRun, apply_exploration, save_then_log};
    use crate::cmd::Flags;
    use crate::observer::CliObserver;

    /// A sink that fails as a full disk does.
    struct FullDisk;

    impl std::io::Write for FullDisk {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            Err(std::io::Error::from_raw_os_error(28)) // ENOSPC: No space left on device
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn job_run(arena: &str, out: PathBuf) -> JobRun {
        let dqn = DqnConfig { total_timesteps: 50, learning_starts: 10, ..DqnConfig::default() };
        let arena = lfrl_sim::ArenaSpec::builtin(arena).unwrap();
        JobRun {
            name: arena.name.clone(),
            request: TrainRequest::new(arena, Default::default(), dqn, 1),
            out,
            mcap: None,
            metrics: PathBuf::from("run/metrics.csv"),
            state: None,
        }
    }

    /// Regression: a failed write of the episode log (a full run folder) came before `model.save`
    /// and lost every model; with several arenas, one failed save dropped the others.
    #[test]
    fn a_log_write_failure_throws_away_the_trained_models() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("file"), b"").unwrap();
        let good = dir.path().join("env1.st");
        let bad = dir.path().join("file/env2.st"); // its folder is a file: the save fails
        let runs = [job_run("env1", good.clone()), job_run("env2", bad.clone())];
        let log = Path::new("run/episodes-env1.csv");
        let mut observers: Vec<CliObserver> = ["env1", "env2"]
            .map(|name| CliObserver::with_writer(ProgressBar::hidden(), Box::new(FullDisk), log, name, 1).unwrap())
            .into();
        let requests: Vec<TrainRequest> = runs.iter().map(|run| run.request.clone()).collect();
        let results = lfrl_rl::train_parallel(&requests, &mut observers, 1).unwrap();
        let (saved, failures) = save_then_log(&runs, results, observers);
        assert!(good.is_file(), "the model is saved though its log failed");
        assert_eq!(saved.len(), 1);
        let failures: Vec<String> = failures.iter().map(|e| format!("{e:#}")).collect();
        assert_eq!(failures.len(), 3, "{failures:?}");
        assert!(failures[0].starts_with(&format!("cannot write model file {}: ", bad.display())), "{failures:?}");
        let want = "cannot write episode log run/episodes-env1.csv: No space left on device (os error 28)";
        assert!(failures[1..].iter().all(|f| f == want), "{failures:?}");
    }

    #[test]
    fn a_lower_start_lowers_the_floor_in_both_schedules() {
        let mut dqn = DqnConfig::default();
        let flags = &mut Flags::default();
        apply_exploration(&mut dqn, Some(0.01), None, flags).unwrap();
        assert!(matches!(dqn.epsilon, EpsilonSchedule::Linear { start_e: 0.01, end_e: 0.01, .. }), "{:?}", dqn.epsilon);
        let mut dqn = DqnConfig {
            epsilon: EpsilonSchedule::PerEpisode { start_e: 1.0, decay: 0.99, end_e: 0.05 },
            ..DqnConfig::default()
        };
        apply_exploration(&mut dqn, Some(0.01), None, flags).unwrap();
        assert_eq!(dqn.epsilon, EpsilonSchedule::PerEpisode { start_e: 0.01, decay: 0.99, end_e: 0.01 });
        dqn.validate().unwrap();
        let err = apply_exploration(&mut dqn, None, Some(0.5), flags).unwrap_err();
        assert!(err.to_string().contains("linear schedule"));
    }

    #[test]
    fn config_errors_name_the_flag_that_set_the_field() {
        let mut dqn = DqnConfig::default();
        let mut flags = Flags::default();
        apply_exploration(&mut dqn, Some(2.0), None, &mut flags).unwrap();
        let err = flags.rl(dqn.validate().unwrap_err());
        assert_eq!(err.to_string(), "--start-e must be in [0, 1], got 2");
        // A field no flag set keeps the library's message.
        let dqn = DqnConfig { gamma: 2.0, ..DqnConfig::default() };
        let err = flags.rl(dqn.validate().unwrap_err());
        assert_eq!(err.to_string(), "invalid config: gamma must be in [0, 1], got 2");
    }
}
