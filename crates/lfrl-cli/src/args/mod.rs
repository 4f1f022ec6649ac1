//! The flags, declared once: groups of flags as `clap::Args` structs, flattened
//! (`#[command(flatten)]`) into the subcommands that take them, and the parsers of flag
//! values. [`Flags`] maps the config fields they set back to their names for errors.
//!
//! - `training.rs`: [`TrainingFlags`] (`train`, `transfer`; `--resume` refuses the group) and
//!   [`JobFlags`].
//! - `sim.rs`: [`SimFlags`] (`train`, `eval`, `rollout`).
//! - `fusion.rs`: [`FusionFlags`] (`fuse`, `cloud evolve|run`, `lifelong`, `reproduce`).
//! - `output.rs`: [`Json`], [`Quiet`], [`ModelOut`], [`McapOut`].
//! - `recipe.rs`: [`RecipeFlag`] (in [`TrainingFlags`] and [`FusionFlags`]).
//! - `names.rs`: [`Flags`].

mod fusion;
mod names;
mod output;
mod recipe;
mod sim;
mod training;

pub use fusion::{FusionFlags, FusionSeed};
pub use names::Flags;
pub use output::{Json, McapOut, ModelOut, Quiet};
pub use recipe::RecipeFlag;
pub use sim::SimFlags;
pub use training::{JobFlags, TrainingFlags};

/// Layer sizes from one `64,64` argument. A named type, so clap's derive takes one value
/// for it instead of reading `Vec` as "the flag repeats".
pub type LayerSizes = Vec<usize>;

/// The most `--threads` a subcommand takes.
pub const MAX_THREADS: usize = 256;

/// Parse `--threads`: a whole number in 1..=[`MAX_THREADS`] (a typo such as 100000 would
/// otherwise spawn that many threads before any output).
pub fn parse_threads(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(0) => Err("must be at least 1".to_string()),
        Ok(n) if n <= MAX_THREADS => Ok(n),
        Ok(n) => {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            Err(format!("{n} threads is more than the most, {MAX_THREADS} (this machine has {cores} cores)"))
        }
        Err(_) => Err(format!("a whole number of threads, got {text:?}")),
    }
}

/// Parse "64,64" into layer sizes (the flags' value parser).
pub use lfrl_rl::parse_hidden;
