//! `lfrl train`

use std::path::PathBuf;

use anyhow::Result;

use crate::args::{Flags, JobFlags, SimFlags, TrainingFlags};
use crate::training::{Job, LivePlan, McapPlan, Plan, Resume};

#[derive(clap::Args)]
#[command(mut_arg("env", |arg| arg.required(false).required_unless_present("resume")))]
pub struct Args {
    #[command(flatten)]
    pub training: TrainingFlags,
    #[command(flatten)]
    pub sim: SimFlags,
    #[command(flatten)]
    pub new_run: NewRunFlags,
    #[command(flatten)]
    pub job: JobFlags,
    /// Every N env steps, save the model (RUN_DIR/checkpoints/<run>-<step>.st) and the whole
    /// training state for --resume (RUN_DIR/checkpoints/<run>.state: replay buffer, optimizer
    /// moments, target network, RNG states, epsilon, counters; replaced each time). A Ctrl-C or
    /// SIGTERM saves the state too, with or without this flag; a run that finishes removes it.
    /// At least 100; 50k and 1.5M are read as steps.
    #[arg(long, value_name = "N", value_parser = crate::args::parse_steps)]
    pub checkpoint_every: Option<u64>,
    /// Watch the run in Foxglove while it trains: serve the --mcap topics over the Foxglove
    /// WebSocket protocol on ADDR (PORT or IP:PORT; default 127.0.0.1:8765, this machine only)
    /// and open ws://ADDR in Foxglove. Shown episodes play at the robot's speed, one after
    /// another while a client is connected; with none, nothing is recorded. The first run only.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::live::DEFAULT_ADDR,
          value_parser = crate::live::parse_addr)]
    pub live: Option<std::net::SocketAddr>,
    /// With --live: play shown episodes this many times faster than the robot drives.
    #[arg(long, value_name = "X", default_value_t = 1.0, requires = "live", value_parser = crate::live::parse_speed)]
    pub live_speed: f64,
    /// Continue the stopped runs of RUN_DIR from their training states
    /// (RUN_DIR/checkpoints/*.state): each ends with the model, bit for bit, of a run that never
    /// stopped, and the episode logs and summary.json are completed. The runs' settings come from their states;
    /// only --threads, --quiet, --json, --checkpoint-every and --live may be given with it.
    // [`resume_conflicts`] makes the flags of the groups [`RESUME_REFUSES`] conflict with it.
    #[arg(long, value_name = "RUN_DIR")]
    pub resume: Option<PathBuf>,
}

/// The flag groups of `lfrl train` that `--resume` refuses: the new runs' settings.
pub const RESUME_REFUSES: [&str; 3] = ["TrainingFlags", "SimFlags", "NewRunFlags"];

/// `train`'s command with every flag of [`RESUME_REFUSES`]' groups in conflict with `--resume`.
/// Flag by flag rather than `conflicts_with = "TrainingFlags"`, since clap's error then names
/// the flag given (`'--resume <RUN_DIR>' cannot be used with '--steps <N>'`) instead of listing
/// the whole group.
pub fn resume_conflicts(command: clap::Command) -> clap::Command {
    let refused: Vec<clap::Id> = RESUME_REFUSES
        .iter()
        .flat_map(|id| {
            let group = command.get_groups().find(|group| group.get_id() == id).expect("a flag group of train");
            group.get_args().cloned().collect::<Vec<_>>()
        })
        .collect();
    refused.iter().fold(command, |command, id| command.mut_arg(id, |arg| arg.conflicts_with("resume")))
}

/// The flags of a new run that only `train` has: what it starts from, what it keeps, what
/// it records. `--resume` refuses them.
#[derive(clap::Args)]
pub struct NewRunFlags {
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
    /// Keep N observations drawn uniformly from the replay buffer in the model file (its
    /// `states` tensor, 112 bytes each), for `lfrl fuse --sampling visited|mixed` (10000 fused
    /// best). They are robot data the cloud then sees, so none are kept unless asked. The
    /// weights do not depend on it. [default: 0, or the --config file's keep_states]
    #[arg(long, value_name = "N")]
    pub keep_states: Option<usize>,
    /// Record the run in an MCAP file for Foxglove (default RUN_DIR/run.mcap; several runs:
    /// FILE's name plus `-<run>`): every --mcap-every'th episode step by step, every episode's
    /// numbers (/episode), the training metrics (/train), then the final evaluation's
    /// navigation episodes step by step and its figures (/eval). An existing file needs --force.
    #[arg(long, value_name = "FILE.mcap", num_args = 0..=1)]
    pub mcap: Option<Option<PathBuf>>,
    /// With --mcap: record every N-th episode step by step (the first, then every N-th).
    #[arg(long, value_name = "N", default_value_t = 50, requires = "mcap")]
    pub mcap_every: u64,
}

pub fn run(args: Args) -> Result<()> {
    let live = args.live.map(|addr| LivePlan { addr, speed: args.live_speed });
    match &args.resume {
        Some(dir) => {
            let JobFlags { threads, quiet, json } = args.job;
            let resume =
                Resume { threads, quiet: quiet.quiet, json: json.json, checkpoint_every: args.checkpoint_every, live };
            Job::resume(dir, resume)?.run()
        }
        None => job(&args, live)?.run(),
    }
}

/// `lfrl train`'s flags as a [`Job`]: every input read and checked.
fn job(args: &Args, live: Option<LivePlan>) -> Result<Job> {
    let mut flags = Flags::default();
    let mut config = args.training.config(&mut flags)?;
    args.sim.apply(&mut config.sim, &mut flags);
    let new_run = &args.new_run;
    flags.set(new_run.keep_states.is_some(), "keep_states", "--keep-states");
    // Without the flag, a --config file's value repeats its run (one written before states
    // existed keeps none), and without either nothing of the robot's data is kept.
    if let Some(keep) = new_run.keep_states {
        config.dqn.keep_states = keep;
    }
    let training = &args.training;
    let start =
        crate::training::resolve_start(new_run.init.as_deref(), new_run.features.as_deref(), &config.sim, true)?;
    training.recipe().apply_to_transfer(&mut config.dqn, &start, training.config.as_deref())?;
    crate::training::apply_exploration(&mut config.dqn, training.start_e, training.exploration_fraction, &mut flags)?;
    crate::training::apply_hidden(&mut config.dqn, training.hidden.as_deref(), &start, &mut flags)?;
    let inputs = new_run.init.iter().chain(&new_run.features).cloned().collect();
    Job::new(Plan {
        config,
        flags,
        start,
        inputs,
        training,
        job: args.job,
        mcap: new_run.mcap.as_ref().map(|file| McapPlan { file: file.clone(), every: new_run.mcap_every }),
        live,
        checkpoint_every: args.checkpoint_every,
    })
}
