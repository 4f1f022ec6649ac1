//! `lfrl transfer`: `lfrl train --init` / `--features` in the paper's words.

use std::path::PathBuf;

use anyhow::{Context, Result};
use lfrl_rl::EpsilonSchedule;

use crate::args::{Flags, JobFlags, SimFlags, TrainingFlags};
use crate::training::{Job, Plan};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// The shared model is the initial Q-network ("initial actor network"), trained as --recipe
    /// says (paper: exploration from 0.1 instead of 1.0, decaying over the first 10% of the
    /// budget).
    Params,
    /// The shared model is a frozen feature extractor: its 5 Q-values are appended to the 28
    /// inputs of a new network (the paper's Fig. 5), which the output file embeds.
    Features,
}

#[derive(clap::Args)]
#[command(mut_arg("hidden", |arg| arg.help("Hidden layer sizes of the new network (features mode; params mode uses the model's)")))]
#[command(mut_arg("start_e", |arg| arg.help("Exploration rate at step 0 (default: 0.1 in params mode, the paper's, with either recipe; 1.0 in features mode)")))]
#[command(mut_arg("exploration_fraction", |arg| arg.help("Fraction of the budget over which exploration decays (default: 0.1 params, 0.3 features)")))]
pub struct Args {
    /// The shared model to transfer: a file, e.g. shared-2G.st, or a store's: URL@latest or
    /// URL@N (downloaded and checked).
    #[arg(long, value_name = "FILE.st|URL@N")]
    from: PathBuf,
    /// How to transfer it.
    #[arg(long, value_enum, default_value_t = Mode::Params)]
    mode: Mode,
    #[command(flatten)]
    training: TrainingFlags,
    #[command(flatten)]
    sim: SimFlags,
    #[command(flatten)]
    job: JobFlags,
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// The train job of `--from` and `--mode`: `lfrl train --init` (params) or `--features`.
fn job(args: &Args) -> Result<Job> {
    let mut flags = Flags::default();
    let mut config = args.training.config(&mut flags)?;
    args.sim.apply(&mut config.sim, &mut flags);
    // Errors about the model name the flag of `train` it becomes; say which.
    let (init, features, from_as) = match args.mode {
        Mode::Params => (Some(args.from.as_path()), None, "--mode params trains with it as --init"),
        Mode::Features => (None, Some(args.from.as_path()), "--mode features trains with it as --features"),
    };
    let from_as = || format!("--from {} ({from_as})", args.from.display());
    let start = crate::training::resolve_start(init, features, &config.sim, false).with_context(from_as)?;
    let recipe = args.training.recipe();
    recipe.apply_to_transfer(&mut config.dqn, &start, args.training.config.as_deref())?;
    let (mut start_e, mut exploration_fraction) = (args.training.start_e, args.training.exploration_fraction);
    if args.mode == Mode::Params
        && let EpsilonSchedule::Linear { start_e: s, exploration_fraction: f, .. } = recipe.recipe.transfer_epsilon()
    {
        start_e = start_e.or(Some(s));
        exploration_fraction = exploration_fraction.or(Some(f));
    }
    crate::training::apply_exploration(&mut config.dqn, start_e, exploration_fraction, &mut flags)?;
    crate::training::apply_hidden(&mut config.dqn, args.training.hidden.as_deref(), &start, &mut flags)
        .with_context(from_as)?;
    Job::new(Plan {
        config,
        flags,
        start,
        inputs: vec![args.from.clone()],
        training: &args.training,
        job: args.job,
        mcap: None,
        live: None,
        checkpoint_every: None,
    })
}
