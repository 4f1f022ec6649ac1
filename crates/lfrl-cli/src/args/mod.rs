//! The flags, declared once: groups of flags as `clap::Args` structs, flattened
//! (`#[command(flatten)]`) into the subcommands that take them, and the parsers of flag
//! values. [`Flags`] maps the config fields they set back to their names for errors.
//!
//! - `training.rs`: [`TrainingFlags`] (`train`, `transfer`; `--resume` refuses the group) and
//!   [`JobFlags`].
//! - `sim.rs`: [`SimFlags`] (`train`, `eval`, `rollout`).
//! - `admission.rs`: [`AdmitFlags`] (`cloud evolve|run`, `lifelong`, `reproduce`).
//! - `fusion.rs`: [`FusionFlags`] (`fuse`, `cloud evolve|run`, `lifelong`, `reproduce`).
//! - `output.rs`: [`Json`], [`Quiet`], [`ModelOut`], [`McapOut`].
//! - `recipe.rs`: [`RecipeFlag`] (in [`TrainingFlags`] and [`FusionFlags`]).
//! - `names.rs`: [`Flags`].

mod admission;
mod fusion;
mod names;
mod output;
mod recipe;
mod sim;
mod training;

pub use admission::AdmitFlags;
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

/// Parse a step count: `250000`, `250_000`, `10k`, `1.5M` (k = 1,000, M = 1,000,000, G =
/// 1,000,000,000), at least 1.
pub fn parse_steps(text: &str) -> Result<u64, String> {
    let bad = || format!("a whole number of steps such as 250000, 250_000, 10k or 1.5M, got {text:?}");
    let clean: String = text.trim().chars().filter(|&c| c != '_').collect();
    let (number, scale) = match clean.chars().last() {
        Some('k' | 'K') => (&clean[..clean.len() - 1], 1e3),
        Some('m' | 'M') => (&clean[..clean.len() - 1], 1e6),
        Some('g' | 'G') => (&clean[..clean.len() - 1], 1e9),
        _ => (clean.as_str(), 1.0),
    };
    let steps = if scale == 1.0 {
        number.parse::<u64>().map_err(|_| bad())?
    } else {
        let value: f64 = number.parse().map_err(|_| bad())?;
        let steps = value * scale;
        if !(steps.is_finite() && steps >= 0.0 && steps.fract() == 0.0 && steps <= u64::MAX as f64) {
            return Err(bad());
        }
        steps as u64
    };
    if steps == 0 {
        return Err("must be at least 1: 0 steps train nothing".to_string());
    }
    Ok(steps)
}

/// Parse "64,64" into layer sizes (the flags' value parser).
pub use lfrl_rl::parse_hidden;

#[cfg(test)]
mod tests {
    #[test]
    fn steps_take_suffixes_and_separators() {
        for (text, steps) in
            [("250000", 250_000), ("250_000", 250_000), ("10k", 10_000), ("1.5M", 1_500_000), ("2G", 2_000_000_000)]
        {
            assert_eq!(super::parse_steps(text), Ok(steps), "{text}");
        }
        for text in ["0", "1.5", "abc", "-3k", "1.0001k", "k"] {
            assert!(super::parse_steps(text).is_err(), "{text}");
        }
    }
}
