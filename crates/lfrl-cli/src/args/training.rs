//! The training flags `train` and `transfer` share.

use std::path::PathBuf;

use anyhow::Result;

use super::{Flags, Json, Quiet};
use crate::run_dir::RunConfig;

/// The flags of new training runs. `train --resume` refuses the whole group: a resumed run's
/// settings come from its training state.
#[derive(clap::Args, Clone, Debug)]
pub struct TrainingFlags {
    /// Arenas to train in, comma-separated built-in names (see `lfrl arenas`) or TOML files.
    /// Several arenas train several private models at once.
    #[arg(long, value_name = "ARENA[,ARENA..]", value_delimiter = ',', required = true)]
    pub env: Vec<String>,
    /// Environment steps per model [default: the config's total_timesteps, 250000].
    #[arg(long, value_name = "N", value_parser = super::parse_steps)]
    pub steps: Option<u64>,
    /// Seed of everything random; the k-th repeat of the same arena uses seed + k.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output model file (one arena), or folder (several arenas, or a path ending in `/`, made
    /// if missing) for `<arena>.st` files; default: inside the run folder. A file's folder must
    /// exist; an existing model is kept unless --force.
    #[arg(long, value_name = "PATH")]
    pub out: Option<PathBuf>,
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
    /// Also write TensorBoard event files: metrics.csv's scalars under the same names
    /// (losses/td_loss, charts/epsilon, ..) and each episode's charts/episodic_return and
    /// charts/episodic_length, against env steps, as the run trains. Each run writes
    /// DIR/<run>/events.out.tfevents.*; DIR defaults to RUN_DIR/tensorboard. Then:
    /// `tensorboard --logdir DIR`.
    #[arg(long, value_name = "DIR", num_args = 0..=1)]
    pub tensorboard: Option<Option<PathBuf>>,
    /// Write into a --run-dir that is not empty (a previous run's files there are overwritten)
    /// and replace existing --out and --mcap files and --tensorboard event files.
    #[arg(long)]
    pub force: bool,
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
    /// After training and saving, upload the models to this store: a folder (created if
    /// missing), file:///path or s3://bucket/prefix (AWS_* variables as for `lfrl upload`).
    /// Each store operation gives up after 15 s.
    #[arg(long, value_name = "URL")]
    pub upload: Option<String>,
    /// Record this robot in the trained models' lineage.
    #[arg(long, value_name = "NAME", value_parser = crate::store_input::RobotName)]
    pub robot: Option<String>,
    /// Sign --upload's uploads with this robot's secret key (the NAME.key of `lfrl robot
    /// keygen`), for the robot --robot names; checked against the store before step 0 (a store
    /// that enrolls robots takes only uploads signed by the robot's enrolled key).
    #[arg(long, value_name = "FILE", requires = "upload")]
    pub key: Option<PathBuf>,
    /// n-step TD targets: N rewards, then a bootstrap with gamma^N (`[dqn] n_step`) [default:
    /// the config's n_step, else the recipe's: 3 with lfrl, 1 with paper]
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=500))]
    pub n_step: Option<u16>,
    #[arg(long, value_name = "RECIPE", default_value = "lfrl", value_parser = super::recipe::parse_recipe, help = super::recipe::RECIPE_HELP)]
    recipe: lfrl_lab::Recipe,
}

/// The flags of a training job that `train --resume` takes too.
#[derive(clap::Args, Clone, Copy, Debug)]
#[command(mut_arg("json", |arg| arg.help("Print the summary as JSON")))]
pub struct JobFlags {
    /// Training threads (default: one per model, at most the number of cores).
    #[arg(long, value_name = "N", value_parser = super::parse_threads)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub quiet: Quiet,
    #[command(flatten)]
    pub json: Json,
}

impl TrainingFlags {
    /// `--recipe`.
    pub fn recipe(&self) -> super::RecipeFlag {
        super::RecipeFlag { recipe: self.recipe }
    }

    /// `--config` (or the defaults) with `--steps` and `--stop-at-requirement` in, recorded in
    /// `flags`; the caller applies the rest and checks it.
    pub fn config(&self, flags: &mut Flags) -> Result<RunConfig> {
        let mut config = crate::run_dir::read_config(self.config.as_deref())?;
        flags.set(self.steps.is_some(), "total_timesteps", "--steps");
        if let Some(steps) = self.steps {
            config.dqn.total_timesteps = steps;
        }
        flags.set(self.n_step.is_some(), "n_step", "--n-step");
        match self.n_step {
            Some(n_step) => config.dqn.n_step = n_step.into(),
            None if !super::recipe::config_sets(self.config.as_deref(), "n_step")? => {
                config.dqn.n_step = self.recipe.n_step();
            }
            None => {}
        }
        config.dqn.stop_at_requirement |= self.stop_at_requirement;
        Ok(config)
    }
}
