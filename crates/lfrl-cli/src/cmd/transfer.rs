//! `lfrl transfer`: `lfrl train --init` / `--features` in the paper's words.

use std::path::PathBuf;

use anyhow::{Context, Result};
use lfrl_rl::EpsilonSchedule;

use super::Flags;
use super::train::{self, Job, Plan};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// The shared model is the initial Q-network ("initial actor network"); exploration starts
    /// at 0.1 instead of 1.0 and decays over the first 10% of the budget.
    Params,
    /// The shared model is a frozen feature extractor: its 5 Q-values are appended to the 28
    /// inputs of a new network (the paper's Fig. 5), which the output file embeds.
    Features,
}

#[derive(clap::Args)]
pub struct Args {
    /// The shared model to transfer: a file, e.g. shared-2G.st, or a store's: URL@latest or
    /// URL@N (downloaded and checked).
    #[arg(long, value_name = "FILE.st|URL@N")]
    from: PathBuf,
    /// How to transfer it.
    #[arg(long, value_enum, default_value_t = Mode::Params)]
    mode: Mode,
    /// Arenas to learn in, comma-separated (see `lfrl arenas`) or TOML files.
    #[arg(long, value_name = "ARENA[,ARENA..]", value_delimiter = ',', required = true)]
    env: Vec<String>,
    /// Environment steps per model [default: the config's total_timesteps, 250000].
    #[arg(long, value_name = "N")]
    steps: Option<u64>,
    /// Seed of everything random.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output model file (one arena), or folder (several arenas, or a path ending in `/`) for
    /// `<arena>.st` files; default: inside the run folder.
    #[arg(long, value_name = "PATH")]
    out: Option<PathBuf>,
    /// Hidden layer sizes of the new network (features mode; params mode uses the model's).
    #[arg(long, value_name = "H1,H2,..", value_parser = super::parse_hidden)]
    hidden: Option<super::LayerSizes>,
    /// TOML file with [dqn] and [sim] tables.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Folder for config.toml, episode CSVs, metrics.csv and summary.json.
    #[arg(long, value_name = "DIR")]
    run_dir: Option<PathBuf>,
    /// Write into a --run-dir that is not empty (a previous run's files there are overwritten).
    #[arg(long)]
    force: bool,
    /// Training threads (default: one per model, at most the number of cores).
    #[arg(long, value_name = "N", value_parser = super::parse_threads)]
    threads: Option<usize>,
    /// Exploration rate at step 0 (default: 0.1 in params mode, 1.0 in features mode).
    #[arg(long, value_name = "EPS")]
    start_e: Option<f32>,
    /// Fraction of the budget over which exploration decays (default: 0.1 params, 0.3 features).
    #[arg(long, value_name = "F")]
    exploration_fraction: Option<f32>,
    /// Stop each run as soon as its arena's score requirement is met.
    #[arg(long)]
    stop_at_requirement: bool,
    /// Evaluation episodes after training (0 skips evaluation).
    #[arg(long, default_value_t = 100, value_name = "N")]
    eval_episodes: usize,
    /// No progress bars.
    #[arg(long, short)]
    quiet: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// After training and saving, upload the models to this store (as `lfrl train --upload`).
    /// Each store operation gives up after 15 s.
    #[arg(long, value_name = "URL")]
    upload: Option<String>,
    /// Record this robot in the trained models' lineage.
    #[arg(long, value_name = "NAME", value_parser = super::store::parse_robot)]
    robot: Option<String>,
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// The train job of `--from` and `--mode`: `lfrl train --init` (params) or `--features`.
fn job(args: &Args) -> Result<Job> {
    let mut config = train::read_config(args.config.as_deref())?;
    let mut flags = Flags::default();
    flags.set(args.steps.is_some(), "total_timesteps", "--steps");
    if let Some(steps) = args.steps {
        config.dqn.total_timesteps = steps;
    }
    config.dqn.stop_at_requirement |= args.stop_at_requirement;
    let (mut start_e, mut exploration_fraction) = (args.start_e, args.exploration_fraction);
    if args.mode == Mode::Params
        && let EpsilonSchedule::Linear { start_e: s, exploration_fraction: f, .. } =
            EpsilonSchedule::parameter_transfer()
    {
        start_e = start_e.or(Some(s));
        exploration_fraction = exploration_fraction.or(Some(f));
    }
    train::apply_exploration(&mut config.dqn, start_e, exploration_fraction, &mut flags)?;
    // Errors about the model name the flag of `train` it becomes; say which.
    let (init, features, from_as) = match args.mode {
        Mode::Params => (Some(args.from.as_path()), None, "--mode params trains with it as --init"),
        Mode::Features => (None, Some(args.from.as_path()), "--mode features trains with it as --features"),
    };
    let from_as = || format!("--from {} ({from_as})", args.from.display());
    let start = train::resolve_start(init, features, &config.sim, false).with_context(from_as)?;
    train::apply_hidden(&mut config.dqn, args.hidden.as_deref(), &start, &mut flags).with_context(from_as)?;
    Job::new(Plan {
        config,
        flags,
        start,
        inputs: vec![args.from.clone()],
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
        mcap: None,
        live: None,
        checkpoint_every: None,
    })
}
