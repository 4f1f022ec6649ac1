//! `lfrl transfer`: `lfrl train --init` / `--features` in the paper's words.

use std::path::PathBuf;

use anyhow::Result;
use lfrl_rl::EpsilonSchedule;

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
    /// The shared model to transfer, e.g. shared-2G.st.
    #[arg(long, value_name = "FILE.st")]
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
    /// Folder for config.toml, episode CSVs and summary.json.
    #[arg(long, value_name = "DIR")]
    run_dir: Option<PathBuf>,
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
}

pub fn run(args: Args) -> Result<()> {
    // Errors about the model name the flag of `train` it becomes; say which.
    let (flag, mode) = match args.mode {
        Mode::Params => ("--init", "params"),
        Mode::Features => ("--features", "features"),
    };
    let from_as = format!("--from {} (--mode {mode} trains with it as {flag})", args.from.display());
    let (init, features) = match args.mode {
        Mode::Params => (Some(args.from), None),
        Mode::Features => (None, Some(args.from)),
    };
    let (mut start_e, mut exploration_fraction) = (args.start_e, args.exploration_fraction);
    if args.mode == Mode::Params
        && let EpsilonSchedule::Linear { start_e: s, exploration_fraction: f, .. } =
            EpsilonSchedule::parameter_transfer()
    {
        start_e = start_e.or(Some(s));
        exploration_fraction = exploration_fraction.or(Some(f));
    }
    super::train::run(super::train::Args {
        env: args.env,
        steps: args.steps,
        seed: args.seed,
        out: args.out,
        init,
        features,
        hidden: args.hidden,
        config: args.config,
        run_dir: args.run_dir,
        threads: args.threads,
        laser_noise: None,
        step_limit: None,
        start_e,
        exploration_fraction,
        stop_at_requirement: args.stop_at_requirement,
        eval_episodes: args.eval_episodes,
        quiet: args.quiet,
        json: args.json,
    })
    .map_err(|error| {
        let message = format!("{error:#}");
        if message.contains(flag) { error.context(from_as) } else { error }
    })
}
