//! One module per subcommand, plus shared helpers.

pub mod arenas;
pub mod bench;
pub mod cloud;
pub mod download;
pub mod eval;
pub mod fuse;
pub mod fuse_options;
pub mod inspect;
pub mod lifelong;
pub mod plot;
pub mod reproduce;
pub mod rollout;
pub mod store;
pub mod train;
pub mod transfer;
pub mod upload;

use std::path::Path;

use anyhow::{Context, Result, bail};
use lfrl_rl::ModelFile;
use lfrl_sim::{ArenaSpec, SimConfig};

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

/// Which flags set which config fields, so a config error names the flag the user typed:
/// `--start-e must be in [0, 1], got 2` rather than `invalid config: start_e must be in ..`.
/// The libraries check the values (`DqnConfig::validate` and the like); the CLI only renames.
#[derive(Default)]
pub struct Flags(Vec<(&'static str, &'static str)>);

impl Flags {
    /// Record that `flag` set `field`, when it was given.
    pub fn set(&mut self, given: bool, field: &'static str, flag: &'static str) {
        if given {
            self.0.push((field, flag));
        }
    }

    /// The flag that set `field`, if one did.
    pub fn flag_of(&self, field: &str) -> Option<&'static str> {
        self.0.iter().rev().find(|(f, _)| *f == field).map(|(_, flag)| *flag)
    }

    /// A DQN or evaluation config error, named after its flag.
    pub fn rl(&self, error: lfrl_rl::Error) -> anyhow::Error {
        if let lfrl_rl::Error::InvalidConfig { field, reason } = &error
            && let Some(flag) = self.flag_of(field)
        {
            return anyhow::anyhow!("{flag} {reason}");
        }
        error.into()
    }

    /// A simulator config error, named after its flag.
    pub fn sim(&self, error: lfrl_sim::Error) -> anyhow::Error {
        if let lfrl_sim::Error::InvalidConfig { field, reason } = &error
            && let Some(flag) = self.flag_of(field)
        {
            return anyhow::anyhow!("{flag} {reason}");
        }
        error.into()
    }

    /// A fusion config error, named after its flag.
    pub fn fusion(&self, error: lfrl_fusion::Error) -> anyhow::Error {
        if let lfrl_fusion::Error::InvalidConfig { field, reason } = &error
            && let Some(flag) = self.flag_of(field)
        {
            return anyhow::anyhow!("{flag} {reason}");
        }
        error.into()
    }
}

/// Apply `--laser-noise` and `--step-limit` to `sim` and check it; errors name the flags.
pub fn sim_with_flags(mut sim: SimConfig, laser_noise: Option<f32>, step_limit: Option<u32>) -> Result<SimConfig> {
    let mut flags = Flags::default();
    flags.set(laser_noise.is_some(), "laser_noise_std", "--laser-noise");
    flags.set(step_limit.is_some(), "step_limit", "--step-limit");
    if let Some(sigma) = laser_noise {
        sim.laser_noise_std = sigma;
    }
    if step_limit.is_some() {
        sim.step_limit = step_limit;
    }
    sim.validate().map_err(|e| flags.sim(e))?;
    Ok(sim)
}

/// `runs/<name>`, or `runs/<name>-2`, `-3`, .. when it exists (runs started in the same second).
pub fn fresh_run_dir(name: &str) -> std::path::PathBuf {
    (1..)
        .map(|k| Path::new("runs").join(if k == 1 { name.to_string() } else { format!("{name}-{k}") }))
        .find(|dir| !dir.exists())
        .expect("an unused folder name")
}

/// Refuse an output file that is one of `inputs` (by any path to it): it would be overwritten.
pub fn check_not_an_input(what: &str, out: &Path, inputs: &[&Path]) -> Result<()> {
    let Ok(out_canonical) = std::fs::canonicalize(out) else {
        return Ok(()); // not there yet, so not an input
    };
    if let Some(input) = inputs.iter().find(|i| std::fs::canonicalize(i).is_ok_and(|c| c == out_canonical)) {
        bail!("{what} {} is also an input ({}); write to another file", out.display(), input.display());
    }
    Ok(())
}

/// A model file's `kind` metadata entry: `shared` for a fused model, `private` for a trained one.
pub fn kind(model: &ModelFile) -> Option<&str> {
    model.meta.provenance.kind()
}

/// `1 seed`, `3 seeds`.
pub fn count(n: usize, noun: &str) -> String {
    if n == 1 { format!("1 {noun}") } else { format!("{n} {noun}s") }
}

/// A built-in arena name or a TOML file (the error names the file, line and field).
pub fn load_arena(name_or_path: &str) -> Result<ArenaSpec> {
    Ok(ArenaSpec::load(name_or_path)?)
}

/// Load a model and check it fits the simulator.
pub fn load_model(path: &Path, sim: &SimConfig) -> Result<ModelFile> {
    let model = ModelFile::load(path)?;
    let obs = lfrl_rl::obs_spec(sim);
    // Of the simulator settings, only the laser range reaches the observation spec.
    let hint = if model.meta.obs.range_max != obs.range_max {
        " (the simulator settings give another laser range than it was trained with: pass its run's config.toml \
         with --config)"
    } else {
        ""
    };
    model
        .check_compatible(&obs, &lfrl_rl::action_spec())
        .with_context(|| format!("cannot use model {}{hint}", path.display()))?;
    Ok(model)
}

/// The simulator settings of `--config` (a run's `config.toml`; its `[dqn]` table is parsed,
/// unknown keys refused, but not used), or the defaults.
pub fn sim_config(config: Option<&Path>) -> Result<SimConfig> {
    let sim = match config {
        Some(path) => read_toml::<train::RunConfig>("config", path)?.sim,
        None => SimConfig::default(),
    };
    Ok(sim)
}

/// The folder a file goes into (`.` for a bare file name).
pub use crate::output::{check_target, check_writable, write_atomic};
/// Parse "64,64" into layer sizes (the flags' value parser).
pub use lfrl_rl::parse_hidden;

/// Refuse a run or output folder that holds anything, unless `force` (`--force`): a second run
/// would overwrite some of the first one's files and leave others, a mix of two runs. `what`
/// names the flag, e.g. `--run-dir`.
pub fn check_fresh_folder(what: &str, dir: &Path, force: bool) -> Result<()> {
    let metadata = match std::fs::metadata(dir) {
        Ok(metadata) => metadata,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(error) => bail!("{what} {}: {error}", dir.display()),
    };
    if !metadata.is_dir() {
        bail!("{what} {} is a file, not a folder", dir.display());
    }
    let mut entries = std::fs::read_dir(dir).with_context(|| format!("cannot read folder {}", dir.display()))?;
    if !force && entries.next().is_some() {
        bail!(
            "{what} {} is not empty (a previous run's files?); give a new folder, or --force to write into it",
            dir.display()
        );
    }
    Ok(())
}

/// A TOML file deserialized into `T`; errors are one line naming the file, line, column and key,
/// e.g. `config file c.toml, line 3, column 1: unknown field `learnin_rate`, expected one of ..`.
pub fn read_toml<T: serde::de::DeserializeOwned>(kind: &str, path: &Path) -> Result<T> {
    let text = lfrl_sim::read_capped_to_string(path, MAX_TEXT_FILE_BYTES, &format!("a {kind} file"))
        .with_context(|| format!("cannot read {kind} file {}", path.display()))?;
    toml::from_str(&text).map_err(|error| {
        let (line, column, mut message) = lfrl_sim::describe_toml_error(&text, &error);
        if let Some(field) = message.strip_prefix("unknown field `").and_then(|rest| rest.split('`').next())
            && optimizer_fields().iter().any(|known| known == field)
        {
            message = format!("{message}; `{field}` is an optimizer setting: it goes in the [dqn.optimizer] table");
        }
        anyhow::anyhow!("{kind} file {}, line {line}, column {column}: {message}", path.display())
    })
}

/// Largest `--config` TOML or `--fusion-config` JSON file read: 1 MiB.
pub const MAX_TEXT_FILE_BYTES: u64 = 1 << 20;

/// The keys of `[dqn.optimizer]`, for the hint when one is given in `[dqn]`.
fn optimizer_fields() -> Vec<String> {
    match serde_json::to_value(lfrl_rl::network::OptimizerConfig::default()) {
        Ok(serde_json::Value::Object(fields)) => fields.keys().cloned().collect(),
        _ => Vec::new(),
    }
}
